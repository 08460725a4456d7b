"""The model description document as plain data: what a run on the paper's model needs of it
without pydantic.

:mod:`semidae.core.models.description` validates description documents with pydantic, whose
import and first validation cost a command 0.2-0.4 s. ``semidae train`` on the paper's model
(no ``--model``) validates nothing it did not make itself: it starts from the default document
and writes it back with the trained module, constants and initial state. This module gives that
default document from the cache (:mod:`semidae.core.kernels.kernel_cache`, folder
``descriptions``; keyed by the code that defines it and pydantic's version, read from pydantic's
models on a miss), fills in a trained model (:func:`trained_document`, also the body of
``description.describe_model``) and writes it (:func:`write_document`, also the body of
``description.save_description``), so both paths write the same bytes.
"""

from __future__ import annotations

import copy
import json
from functools import lru_cache
from pathlib import Path

#: boundary names (with units) of the reentry constants -> internal names
CONSTANT_FIELDS = {
    "reference_area_m2": "reference_area",
    "mass_kg": "mass",
    "earth_radius_m": "earth_radius",
    "earth_rotation_rate_radps": "earth_rotation_rate",
    "gravitational_parameter_m3ps2": "gravitational_parameter",
    "J2": "J2",
    "actuator_time_constant_s": "actuator_time_constant",
}
#: code the default document depends on (relative to ``core/``)
_CODE = ("models/description.py", "models/description_data.py", "models/reentry.py")


@lru_cache(maxsize=1)
def _pydantic_version() -> str:
    """pydantic's version file, read without importing pydantic."""
    from importlib.util import find_spec

    spec = find_spec("pydantic")
    version = Path(spec.origin).with_name("version.py") if spec and spec.origin else None
    return version.read_text() if version is not None and version.is_file() else "unknown"


def default_document() -> dict:
    """``default_description().model_dump(mode="json")``: the paper's scenario as a new dict."""
    from semidae.core.kernels import kernel_cache

    def dump() -> dict:
        from semidae.core.models.description import default_description

        return default_description().model_dump(mode="json")

    key = kernel_cache.fingerprint("description", kernel_cache.code_version(*_CODE), _pydantic_version())
    return kernel_cache.cached_json(key, "descriptions", dump)


def trained_document(model, setup, *, name: str, description: str = "", base: dict) -> dict:
    """The document ``base`` (a dumped description) with ``model`` as it is now: every slot's
    module (weights included), the constants and the initial state of ``setup``; a new dict."""
    d = copy.deepcopy(base)
    d["name"] = name
    if description:
        d["description"] = description
    d["modules"] = {k: v.to_dict() for k, v in model.modules.items()}
    for field_name, internal in CONSTANT_FIELDS.items():
        d["constants"][field_name] = model.constant(internal)
    from semidae.core.models.reentry import STATES

    for v, val in zip(STATES, setup.y0):
        d["initial_state"][v.column] = float(val * v.scale)
    d["initial_state"]["t0_s"] = float(setup.t0_s)
    d["observation_offsets"] = dict(setup.observation_offsets)
    return d


def write_document(doc: dict, path: str | Path) -> Path:
    """Write JSON atomically (floats with repr precision, so weights round-trip exactly)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(doc, indent=1))
    tmp.replace(path)
    return path
