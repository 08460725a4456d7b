"""Job parameters at submit time: limits, and translating stored ids into what core takes.

REST clients name stored objects by id; core takes file paths and inline dicts only. The keys
``recording``, ``recordings``, ``validation`` and ``holdout`` hold recording ids (a string or
a list) and become absolute CSV paths; ``model`` may be a stored model id (or ``"paper"``,
``"reentry"``), replaced by its description dict or model file object, or an inline description
or ``{"model_file": {format, text}}``, validated here. Everything else
passes through to ``validate_params`` of the kind.

Every problem is a :class:`ParamError` whose ``loc`` names the field (``["params", "steps"]``).
"""
from __future__ import annotations

import re
from pathlib import Path
from typing import Any, Callable

from semidae.app.config import Settings
from semidae.app.descriptions import DescriptionError, validate_description
from semidae.app.model_files import ModelFileUploadError, check_inline
from semidae.core.interfaces.model_ref import FILE_KEY
from semidae.app.store import SqlStore, is_id

RECORDING_KEYS = ("recording", "recordings", "validation", "holdout", "test")


class ParamError(ValueError):
    """Bad job parameters: ``loc`` is the path of the field, ``status`` the HTTP status to answer."""

    def __init__(self, loc: list, msg: str, status: int = 422, type_: str = "value_error"):
        super().__init__(f"{'.'.join(map(str, loc))}: {msg}")
        self.loc, self.msg, self.status, self.type = list(loc), msg, status, type_


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def check_limits(params: dict, settings: Settings) -> None:
    """Enforce the per-job limits of the settings on raw or validated parameters."""
    if "steps" in params and params["steps"] is not None:
        steps = params["steps"]
        if not _is_int(steps):
            raise ParamError(["params", "steps"], f"must be a whole number of steps, got {steps!r}", type_="int_type")
        if steps < 1:
            raise ParamError(["params", "steps"], f"must be at least 1, got {steps}")
        if steps > settings.max_steps_per_job:
            raise ParamError(["params", "steps"], f"at most {settings.max_steps_per_job} steps per job "
                             f"(setting SEMIDAE_MAX_STEPS_PER_JOB), got {steps}")
    alpha = params.get("alpha_deg")
    if isinstance(alpha, list) and len(alpha) > settings.max_steps_per_job + 1:
        raise ParamError(["params", "alpha_deg"], f"at most {settings.max_steps_per_job + 1} values "
                         f"(setting SEMIDAE_MAX_STEPS_PER_JOB), got {len(alpha)}")
    count = 0
    for key in RECORDING_KEYS:
        v = params.get(key)
        count += len(v) if isinstance(v, list) else (1 if v is not None else 0)
    for key in ("trajectories", "n_trajectories"):
        if _is_int(params.get(key)):
            count = max(count, params[key])
    if count > settings.max_trajectories_per_job:
        raise ParamError(["params"], f"the job uses {count} trajectories; at most "
                         f"{settings.max_trajectories_per_job} are allowed (setting SEMIDAE_MAX_TRAJECTORIES_PER_JOB)")


def _recording_path(store: SqlStore, value: Any, loc: list) -> str:
    if not isinstance(value, str):
        raise ParamError(loc, f"must be a recording id (a string), got {type(value).__name__}", type_="string_type")
    if not (is_id(value) and store.get_recording(value) is not None):
        raise ParamError(loc, f"no recording with id {value!r}; upload one with POST /api/recordings")
    return str(store.recording_path(value))


def translate(store: SqlStore, params: dict, lookup_model) -> dict:
    """Replace recording and model ids by paths and descriptions (``lookup_model(id) -> dict | None``)."""
    out = dict(params)
    for key in RECORDING_KEYS:
        v = params.get(key)
        if v is None:
            continue
        if isinstance(v, list):
            out[key] = [_recording_path(store, x, ["params", key, i]) for i, x in enumerate(v)]
        else:
            out[key] = _recording_path(store, v, ["params", key])
    model = params.get("model")
    if isinstance(model, str):
        body = lookup_model(model)
        if body is None:
            raise ParamError(["params", "model"], f"no model with id {model!r}; 'paper' and 'reentry' are built in, "
                             "others come from POST /api/models")
        out["model"] = body
    elif isinstance(model, dict) and FILE_KEY in model:
        try:
            out["model"] = check_inline(model)
        except ModelFileUploadError as exc:
            raise ParamError(["params", "model", FILE_KEY, "text"], str(exc), type_="model_file") from None
    elif isinstance(model, dict):
        try:
            out["model"] = validate_description(model)
        except DescriptionError as exc:
            e = exc.errors[0]
            raise ParamError(["params", "model", *e["loc"]], e["msg"], type_=e["type"]) from None
    elif model is not None:
        raise ParamError(["params", "model"], "must be a model id or an inline model description (object)",
                         type_="model_type")
    return out


def map_recordings(params: dict, fn: Callable[[str], str]) -> dict:
    """``params`` with every recording path (under :data:`RECORDING_KEYS`) replaced by ``fn(path)``."""
    out = dict(params)
    for key in RECORDING_KEYS:
        v = params.get(key)
        if isinstance(v, str):
            out[key] = fn(v)
        elif isinstance(v, list):
            out[key] = [fn(x) if isinstance(x, str) else x for x in v]
    return out


def recording_id(path: str) -> str:
    """The stored recording a translated path names (its file stem is the id)."""
    rec_id = Path(path).stem
    if not is_id(rec_id):
        raise ValueError(f"{path!r} does not name a stored recording")
    return rec_id


def localize(store: SqlStore, params: dict) -> dict:
    """Translated params with each recording at a path on this host: the claiming server's own
    copy (with PostgreSQL the job may have been submitted to another server)."""
    return map_recordings(params, lambda p: str(store.recording_path(recording_id(p))))


def field_loc(field: str | None) -> list:
    """``"params.alpha_deg[3]"`` -> ``["params", "alpha_deg", 3]``; bare names go under params."""
    if not field:
        return ["params"]
    loc: list = []
    for part in str(field).split("."):
        m = re.fullmatch(r"([^\[\]]*)((?:\[\d+\])*)", part)
        if m is None:
            loc.append(part)
            continue
        if m.group(1):
            loc.append(m.group(1))
        loc.extend(int(i) for i in re.findall(r"\[(\d+)\]", m.group(2)))
    if loc and loc[0] not in ("params", "kind"):
        loc = ["params", *loc]
    return loc


def validate(kind, params: dict) -> dict:
    """Run the kind's own validator; its errors become :class:`ParamError` naming the field."""
    if kind.validate is None:
        return params
    try:
        validated = kind.validate(params)
    except (ValueError, TypeError, KeyError) as exc:
        field = getattr(exc, "field", None)
        msg = getattr(exc, "message", None) or str(exc) or type(exc).__name__
        raise ParamError(field_loc(field), msg) from None
    if not isinstance(validated, dict):
        return params
    return validated
