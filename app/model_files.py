"""Model files at the service boundary: validating an upload, the built-in file, summaries.

An uploaded model file (TOML or JSON text) is parsed and built by the core
(:mod:`semidae.core.models.model_file`, :mod:`semidae.core.models.model_builder`): parsed,
never executed. The stored body is ``{"model_file": {"format", "text", "name"}, "summary": ...}``;
a job's ``model`` id is replaced by the ``model_file`` part (what
:func:`semidae.core.interfaces.model_ref.resolve_model` reads). Every problem is a
:class:`ModelFileUploadError` carrying the key path, line and column in the file.
"""
from __future__ import annotations

from functools import lru_cache

from semidae.core.interfaces.model_ref import FILE_KEY, REENTRY_ID, builtin_file_ref, file_ref
from semidae.core.models.model_builder import load_model
from semidae.core.models.model_file import ModelFileError
from semidae.core.models.summary import model_summary

REENTRY_NAME = "Reentry vehicle as a model file (core/models/reentry.toml)"


class ModelFileUploadError(ValueError):
    """A model file that does not parse, validate or build: ``path``, ``line``, ``column`` in the file."""

    def __init__(self, exc: ModelFileError):
        super().__init__(str(exc))
        self.path, self.line, self.column, self.message = exc.path, exc.line, exc.column, exc.message

    def detail(self, loc: list) -> list[dict]:
        where = {k: v for k, v in (("path", self.path), ("line", self.line), ("column", self.column)) if v is not None}
        return [{"loc": loc, "msg": str(self), "type": "model_file", **where}]


def stored_body(text: str, format: str) -> dict:
    """The body to store for an uploaded file: its text and its summary; raises ModelFileUploadError."""
    try:
        fm = load_model(text, format)
    except ModelFileError as exc:
        raise ModelFileUploadError(exc) from None
    return {**file_ref(text, format, fm.model.name), "summary": model_summary(fm)}


def job_model(body: dict) -> dict:
    """What a job's ``model`` becomes for a stored body: the file part (its summary stays behind)."""
    return {FILE_KEY: body[FILE_KEY]} if FILE_KEY in body else body


def check_inline(model: dict) -> dict:
    """An inline ``{"model_file": {...}}`` of a job, validated; raises ModelFileUploadError."""
    part = model.get(FILE_KEY)
    if not isinstance(part, dict) or not isinstance(part.get("text"), str) or part.get("format", "toml") not in (
            "toml", "json"):
        raise ModelFileUploadError(ModelFileError(f"{FILE_KEY} must be {{format: 'toml'|'json', text: '...'}}"))
    stored_body(part["text"], part.get("format", "toml"))
    return {FILE_KEY: part}


@lru_cache(maxsize=1)
def reentry_body() -> dict:
    """The built-in vehicle model file's body (text and summary)."""
    ref = builtin_file_ref(REENTRY_ID)[FILE_KEY]
    return stored_body(ref["text"], ref["format"])


def recording_schema(model: dict | None):
    """The recording schema of a job's ``model`` object: a model file's columns, units and ranges;
    None (the vehicle's) for a description or no model."""
    from semidae.core.data.recordings import model_schema
    from semidae.core.interfaces.model_ref import load_file_ref

    if not isinstance(model, dict) or FILE_KEY not in model:
        return None
    fm = load_file_ref(model)
    return model_schema(fm.model, fm.sigma)
