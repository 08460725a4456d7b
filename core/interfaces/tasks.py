"""Job entry points for the service: validate parameters, run a kind, write its files.

The service (``app``) calls :func:`validate_params` at submit time (cheap, no numerics) and
:func:`run_task` in a worker process. Recording ids and model ids have already been replaced by
file paths and description dicts (``recording``, ``recordings``, ``validation``, ``holdout``;
``model``). Every parameter is optional and defaults to the paper's scenario. Output files are
written into ``out_dir`` atomically and listed in the result under ``files``.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from semidae.core.common.files import write_json
from semidae.core.common.progress import Progress, scaled
from semidae.core.interfaces.job_params import PARAMS, ParamsError, parse_params
from semidae.core.interfaces.model_ref import is_file_ref, resolve_model
KINDS = tuple(PARAMS)


#: bad job parameters (``field`` a dotted path such as ``params.steps``): one error type for every door
TaskInputError = ParamsError


# ----------------------------------------------------------------------------- helpers
def _paths(params: dict, key: str, required: bool = False) -> list[str]:
    v = params.get(key)
    if v is None:
        if required:
            raise TaskInputError(f"params.{key}", "at least one recording is required")
        return []
    items = [v] if isinstance(v, str) else v
    if not isinstance(items, list) or not all(isinstance(p, str) for p in items):
        raise TaskInputError(f"params.{key}", "must be a recording id or a list of recording ids")
    if required and not items:
        raise TaskInputError(f"params.{key}", "at least one recording is required")
    return items


def _description(params: dict):
    from semidae.core.models.description import DescriptionError, default_description, parse_description

    m = params.get("model")
    if m is None:
        return default_description()
    if not isinstance(m, dict):
        raise TaskInputError("params.model", "must be a model id or a model description object")
    try:
        return parse_description(m)
    except DescriptionError as exc:
        raise TaskInputError(f"params.model.{exc.field}" if exc.field else "params.model", str(exc)) from None


def _read(path: str, field: str):
    from semidae.core.data.recordings import RecordingError, read_recording

    try:
        return read_recording(Path(path), name=Path(path).stem)
    except RecordingError as exc:
        raise TaskInputError(field, str(exc)) from None
    except OSError as exc:
        raise TaskInputError(field, f"cannot read the recording: {exc}") from None


def _write_json(out_dir: str, name: str, obj: Any) -> str:
    write_json(Path(out_dir) / name, obj)
    return name


def _lists(columns: dict) -> dict:
    return {k: np.asarray(v).tolist() for k, v in columns.items()}


# ----------------------------------------------------------------------------- validation
def validate_params(kind: str, params: dict) -> dict:
    """Check and complete the parameters of a job (no numerics); raises TaskInputError.

    Types, defaults and limits come from the kind's parameter model (:mod:`.job_params`); what
    depends on the model (a valid description, its slots and channels, the prior's states) is
    checked here.
    """
    p = parse_params(kind, params).model_dump(exclude_none=True)
    if kind == "diagnose" and is_file_ref(params.get("model")):
        fm = resolve_model(params["model"])
        from semidae.core.interfaces import file_jobs

        for key in ("recordings", "holdout", "test"):  # a clear error naming the row before any numerics
            for path in _paths(p, key, required=key == "recordings"):
                file_jobs.read_for_model(fm, path, f"params.{key}")
        bad = [c for c in p.get("calibrate", []) if c not in {c.name for c in fm.model.constants}]
        if bad:
            raise TaskInputError("params.calibrate", f"{bad}: not constants of {fm.model.name}; constants: "
                                 f"{[c.name for c in fm.model.constants]}")
        p["model"] = params["model"]
        return p
    if kind in ("simulate", "train", "synth") and is_file_ref(params.get("model")):
        for key in ("dt", "stages", "reduction", "observe"):  # the vehicle's defaults: the model file's own instead
            if params.get(key) is None:
                p.pop(key, None)
        _check_file_job(kind, p, resolve_model(params["model"], p["alternatives"]))
        p["model"] = params["model"]
        return p
    if kind in ("simulate", "train", "synth"):
        resolve_model(params.get("model"), p["alternatives"])
        if kind == "synth" and p.get("recording") is not None:
            raise TaskInputError("params.recording", "the vehicle's synth makes its own alpha signal; a recording "
                                 "drives a model file's truth")
    if kind == "diagnose":
        _description(params)
    if kind == "train":
        if isinstance(p["module"], list):
            p["module"] = p["module"][0] if len(p["module"]) == 1 else p["module"]
        if p["constants"]:
            raise TaskInputError("params.constants", "fitting constants needs a model file (model 'reentry' or "
                                 "an uploaded one); the vehicle description trains one module")
        if p["module"] not in ("lift_coefficient", "drag_coefficient"):
            raise TaskInputError("params.module", "must be 'lift_coefficient' or 'drag_coefficient'")
        from semidae.core.learning.train import DEFAULT_SIGMA

        bad = [o for o in p["observe"] if o not in DEFAULT_SIGMA]
        if bad:
            raise TaskInputError("params.observe", f"unknown channel(s) {bad}; channels: {sorted(DEFAULT_SIGMA)}")
    elif kind == "diagnose" and p.get("initial_state_sigma") is not None:
        from semidae.core.diagnose.residuals import initial_state_prior

        try:
            initial_state_prior(p["initial_state_sigma"])
        except ValueError as exc:
            field, _, msg = str(exc).partition(": ")
            raise TaskInputError(f"params.{field}", msg) from None
    if "model" in params and params["model"] is not None:
        p["model"] = params["model"]
    return p


def _check_file_job(kind: str, p: dict, fm) -> None:
    """What depends on a model file: trained slots and constants exist, observed channels have a σ."""
    if kind != "train":
        return
    raw_module = p["module"]
    modules = [raw_module] if isinstance(raw_module, str) else raw_module
    if modules == ["lift_coefficient"] and "lift_coefficient" not in fm.model.modules:
        modules = []  # the vehicle's default: nothing named for this model
    bad = [m for m in modules if m not in fm.model.modules]
    if bad:
        raise TaskInputError("params.module", f"{bad}: not neural slots of {fm.model.name}; neural slots: "
                             f"{sorted(fm.model.modules) or 'none'}")
    constants = [c.name for c in fm.model.constants]
    bad = [c for c in p["constants"] if c not in constants]
    if bad:
        raise TaskInputError("params.constants", f"{bad}: not constants of {fm.model.name}; constants: {constants}")
    if not modules and not p["constants"]:
        raise TaskInputError("params.module", f"nothing to train: name neural slots ({sorted(fm.model.modules) or 'none'}) "
                             "in module and/or constants in constants")
    if "observe" in p:
        bad = [c for c in p["observe"] if c not in fm.sigma]
        if bad:
            raise TaskInputError("params.observe", f"{bad}: not a channel of {fm.model.name} with a sensor sigma; "
                                 f"channels: {sorted(fm.sigma)}")
    p["module"] = modules


# ----------------------------------------------------------------------------- runners
def run_task(kind: str, params: dict, out_dir: str, progress: Progress) -> dict:
    """Run one job; returns the JSON-able result (files written into ``out_dir``)."""
    p = validate_params(kind, params)
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    if kind in ("simulate", "train", "synth") and is_file_ref(p.get("model")):
        from semidae.core.interfaces import file_jobs

        fm = resolve_model(p["model"], p["alternatives"])
        return {"simulate": file_jobs.simulate_job, "train": file_jobs.train_job,
                "synth": file_jobs.synth_job}[kind](fm, p, out_dir, progress)
    return {"simulate": _simulate, "train": _train, "reproduce": _reproduce, "diagnose": _diagnose,
            "synth": _synth}[kind](p, out_dir, progress)


def _simulate(p: dict, out_dir: str, progress: Progress) -> dict:
    from semidae.core.data.recordings import write_recording
    from semidae.core.data.runs import simulate_description
    from semidae.core.data.signals import make_signal

    desc = _description(p)
    t0, dt = desc.initial_state.t0_s, p["dt"]
    if p.get("alpha_deg") is not None:
        alpha = np.asarray(p["alpha_deg"], dtype=float)
        source = "alpha_deg"
    elif p.get("recording") is not None:
        rec = _read(_paths(p, "recording")[0], "params.recording")
        alpha, t0, dt = rec.alpha_deg, float(rec.t_s[0]), float(rec.dt_s)
        source = f"recording {rec.name}"
    else:
        sig = p["signal"]
        try:
            alpha = make_signal(sig["kind"], p["steps"], seed=sig["seed"], dt_s=dt,
                                **{k: v for k, v in sig.items() if k not in ("kind", "seed")})
        except (TypeError, ValueError) as exc:
            raise TaskInputError("params.signal", str(exc)) from None
        source = f"{sig['kind']} signal, seed {sig['seed']}"
    progress(0.05, f"simulating {len(alpha) - 1} steps ({source})", None)
    res = simulate_description(desc, alpha, t0_s=t0, dt_s=dt, stages=p["stages"], form=p["reduction"],
                               progress=scaled(progress, 0.05, 0.95))
    cols = res.columns[0]
    write_recording(Path(out_dir) / "simulation.csv", cols["t"], {k: v for k, v in cols.items() if k != "t"},
                    precision=15)
    return {"columns": _lists(cols), "files": ["simulation.csv"], "beta0_deg": res.beta0_deg[0],
            "beta0_paper_deg": res.beta0_paper_deg, "model": desc.name, "source": source,
            "steps": len(alpha) - 1, "stages": p["stages"], "reduction": p["reduction"]}


def _train(p: dict, out_dir: str, progress: Progress) -> dict:
    from semidae.core.learning.training_run import train_from_recordings

    recs = [_read(path, "params.recordings") for path in _paths(p, "recordings")]
    vals = [_read(path, "params.validation") for path in _paths(p, "validation")]
    return train_from_recordings(_description(p), recs, vals, out_dir=out_dir, module=p["module"],
                                 module_kind=p["module_kind"], hidden=p["hidden"], observe=p["observe"],
                                 max_iterations=p["max_iterations"], seed=p["seed"], restarts=p["restarts"],
                                 ridge=p["ridge"], optimizer=p["optimizer"], robust=p.get("robust", "none"),
                                 progress=progress)


def _reproduce(p: dict, out_dir: str, progress: Progress) -> dict:
    from semidae.core.learning.reproduce import reproduce_to_dir

    return reproduce_to_dir(out_dir, quick=p["quick"], seed=p["seed"], progress=progress)


def _diagnose(p: dict, out_dir: str, progress: Progress) -> dict:
    from semidae.core.diagnose.api import diagnose_task

    if is_file_ref(p.get("model")):  # recordings were checked against the file's columns in validate_params
        return diagnose_task({**p, "model": resolve_model(p["model"])}, out_dir, progress)
    for path in _paths(p, "recordings", required=True) + _paths(p, "holdout"):
        _read(path, "params.recordings")  # a clear error naming the row before any numerics
    params = {**p, "model": _description(p).model_dump(mode="json")}
    return diagnose_task(params, out_dir, progress)


def _synth(p: dict, out_dir: str, progress: Progress) -> dict:
    from semidae.core.data.synth import EffectError, synth_task

    try:
        result = synth_task(p, out_dir, progress)
    except EffectError as exc:
        raise TaskInputError("params.effects", str(exc)) from None
    # only the noisy recording becomes a stored recording; truth.csv stays a job file
    return {**result, "recordings": ["recording.csv"]}
