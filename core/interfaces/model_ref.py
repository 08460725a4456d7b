"""What a job's ``model`` parameter names, resolved: the vehicle's description or a model file.

A :data:`~semidae.core.interfaces.job_params.ModelRef` reaches the core as one of

- ``None`` or ``"paper"``: the paper's vehicle description (the default scenario);
- ``"reentry"``: the vehicle's shipped model file (``core/models/reentry.toml``);
- a path ending in ``.toml`` or ``.json``: a model file on disk (the CLI's way);
- ``{"model_file": {"format": "toml"|"json", "text": "...", "name": "..."}}``: a model file's
  text (what the service puts in place of a stored model file's id; uploads are never files
  on disk);
- any other object: an inline vehicle description (``semidae.core.models.description``).

:func:`resolve_model` turns it into a :class:`~semidae.core.models.description.ModelDescription`
or a :class:`~semidae.core.models.model_builder.FileModel`; every problem is a
:class:`~semidae.core.interfaces.job_params.ParamsError` naming ``params.model`` (and, for a
model file, the line and column in the file). Nothing here runs a model.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

from semidae.core.interfaces.job_params import ParamsError

#: the key of a model file's text inside a ``model`` object
FILE_KEY = "model_file"
#: the built-in model file's id
REENTRY_ID = "reentry"


def is_file_ref(ref: Any) -> bool:
    """Whether ``ref`` names a model file (not the vehicle's description)."""
    if isinstance(ref, dict):
        return FILE_KEY in ref
    if isinstance(ref, str):
        return ref == REENTRY_ID or ref.lower().endswith((".toml", ".json"))
    return False


def file_ref(text: str, format: str = "toml", name: str | None = None) -> dict:
    """The ``model`` object that carries a model file's text."""
    return {FILE_KEY: {"format": format, "text": text, **({"name": name} if name else {})}}


def builtin_file_ref(model_id: str = REENTRY_ID) -> dict:
    """The ``model`` object of a model file shipped with the package."""
    from semidae.core.models.model_builder import BUILTIN

    path = BUILTIN[model_id]
    return file_ref(path.read_text(), "toml", model_id)


def load_file_ref(ref: Any, alternatives: Sequence[str] = (), field: str = "params.model"):
    """The :class:`~semidae.core.models.model_builder.FileModel` of a model-file reference."""
    from semidae.core.models.model_builder import load_model
    from semidae.core.models.model_file import ModelFileError

    if isinstance(ref, str):
        ref = builtin_file_ref() if ref == REENTRY_ID else ref
    try:
        if isinstance(ref, str):
            if not Path(ref).is_file():
                raise ParamsError(field, f"no such model file {ref}")
            return load_model(Path(ref), alternatives=alternatives)
        body = ref.get(FILE_KEY)
        if not isinstance(body, dict) or not isinstance(body.get("text"), str):
            raise ParamsError(field, f"{FILE_KEY} must be an object with the file's 'text' and its 'format'")
        fmt = body.get("format", "toml")
        if fmt not in ("toml", "json"):
            raise ParamsError(f"{field}.{FILE_KEY}.format", f"must be 'toml' or 'json', not {fmt!r}")
        return load_model(body["text"], fmt, alternatives=alternatives)
    except ModelFileError as exc:
        raise ParamsError(field, f"model file {exc}") from None


def resolve_model(ref: Any, alternatives: Sequence[str] = (), field: str = "params.model"):
    """A vehicle description or a FileModel for the reference (see the module docstring)."""
    from semidae.core.models.description import DescriptionError, default_description, parse_description

    if is_file_ref(ref):
        return load_file_ref(ref, alternatives, field)
    if alternatives:
        raise ParamsError("params.alternatives", "alternatives are a model file's; the vehicle description "
                          "switches its physics in 'physics'")
    if ref is None or ref == "paper":
        return default_description()
    if not isinstance(ref, dict):
        raise ParamsError(field, "must be 'paper', 'reentry', a model file or a model description object")
    try:
        return parse_description(ref)
    except DescriptionError as exc:
        raise ParamsError(f"{field}.{exc.field}" if exc.field else field, str(exc)) from None


def channel_info(fm) -> dict[str, dict]:
    """CSV column -> {name, unit, kind, description} of every variable of a file model, for labels."""
    states, algebraic, controls = fm.model.variables
    out = {"t": {"name": "t", "unit": "s", "kind": "time", "description": "time"}}
    for kind, vs in (("control", controls), ("state", states), ("algebraic", algebraic),
                     ("output", fm.model.output_variables)):
        for v in vs:
            out[v.column] = {"name": v.name, "unit": v.unit, "kind": kind, "description": v.description}
    return out
