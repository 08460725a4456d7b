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
from typing import Any, Callable

import numpy as np

from semidae.core.common.files import write_json
KINDS = ("simulate", "train", "reproduce", "diagnose", "synth")
Progress = Callable[[float, str, "dict | None"], None]


class TaskInputError(ValueError):
    """Bad job parameters; ``field`` is a dotted path such as ``params.steps``."""

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


# ----------------------------------------------------------------------------- helpers
def _get(params: dict, key: str, default, kind: type | tuple, *, low=None, high=None):
    v = params.get(key, default)
    if v is None:
        return default
    if kind is float and isinstance(v, int) and not isinstance(v, bool):
        v = float(v)
    if isinstance(v, bool) and kind is not bool:
        raise TaskInputError(f"params.{key}", f"must be {getattr(kind, '__name__', kind)}, not a boolean")
    if not isinstance(v, kind):
        raise TaskInputError(f"params.{key}", f"must be {getattr(kind, '__name__', kind)}, got {type(v).__name__}")
    if isinstance(v, float) and not np.isfinite(v):
        raise TaskInputError(f"params.{key}", "must be finite")
    if low is not None and v < low:
        raise TaskInputError(f"params.{key}", f"must be >= {low}, got {v}")
    if high is not None and v > high:
        raise TaskInputError(f"params.{key}", f"must be <= {high}, got {v}")
    return v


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
SIGNAL_KINDS = ("steps", "doublet", "polyharmonic")


def validate_params(kind: str, params: dict) -> dict:
    """Check and complete the parameters of a job (no numerics); raises TaskInputError."""
    if kind not in KINDS:
        raise TaskInputError("kind", f"unknown kind {kind!r}; kinds: {', '.join(KINDS)}")
    if not isinstance(params, dict):
        raise TaskInputError("params", "must be an object")
    p = dict(params)
    if kind == "simulate":
        _description(p)
        sources = [k for k in ("alpha_deg", "recording", "signal") if p.get(k) is not None]
        if len(sources) > 1:
            raise TaskInputError("params", f"give one control source, not {sources}")
        p["steps"] = _get(p, "steps", 400, int, low=1, high=1_000_000)
        p["dt"] = _get(p, "dt", 0.2, float, low=1e-6, high=60.0)
        p["stages"] = _get(p, "stages", 3, int, low=1, high=7)
        red = p.get("reduction") or "baumgarte"
        if red not in ("baumgarte", "index2"):
            raise TaskInputError("params.reduction", f"must be 'baumgarte' or 'index2', not {red!r}")
        p["reduction"] = red
        if p.get("alpha_deg") is not None:
            a = p["alpha_deg"]
            if not isinstance(a, list) or len(a) < 2:
                raise TaskInputError("params.alpha_deg", "must be a list of at least 2 numbers (one per row)")
            for i, x in enumerate(a):
                if isinstance(x, bool) or not isinstance(x, (int, float)) or not np.isfinite(x) or abs(x) > 90:
                    raise TaskInputError(f"params.alpha_deg[{i}]", f"must be a finite angle in [-90, 90] deg, got {x!r}")
        elif p.get("recording") is not None:
            _paths(p, "recording")
        else:
            sig = p.get("signal") or {"kind": "steps", "seed": 1}
            if not isinstance(sig, dict):
                raise TaskInputError("params.signal", "must be an object {kind, seed}")
            if sig.get("kind", "steps") not in SIGNAL_KINDS:
                raise TaskInputError("params.signal.kind", f"must be one of {SIGNAL_KINDS}")
            seed = sig.get("seed", 1)
            if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
                raise TaskInputError("params.signal.seed", "must be a non-negative integer")
            p["signal"] = {"kind": sig.get("kind", "steps"), "seed": seed,
                           **{k: v for k, v in sig.items() if k not in ("kind", "seed")}}
    elif kind == "train":
        _description(p)
        _paths(p, "recordings", required=True)
        _paths(p, "validation")
        p["module"] = _get(p, "module", "lift_coefficient", str)
        if p["module"] not in ("lift_coefficient", "drag_coefficient"):
            raise TaskInputError("params.module", "must be 'lift_coefficient' or 'drag_coefficient'")
        p["hidden"] = _get(p, "hidden", 5, int, low=1, high=200)
        p["module_kind"] = _get(p, "module_kind", "mlp", str)
        if p["module_kind"] not in ("mlp", "correction", "rbf"):
            raise TaskInputError("params.module_kind",
                                 "must be 'mlp' (replace the law), 'correction' (law + MLP) or 'rbf' (law + RBF network)")
        obs = p.get("observe") or ["A_deg"]
        obs = [obs] if isinstance(obs, str) else obs
        from semidae.core.learning.train import DEFAULT_SIGMA

        if not isinstance(obs, list) or not obs or any(o not in DEFAULT_SIGMA for o in obs):
            raise TaskInputError("params.observe", f"must be a list of channels from {sorted(DEFAULT_SIGMA)}")
        p["observe"] = obs
        p["max_iterations"] = _get(p, "max_iterations", 30, int, low=1, high=1000)
        p["seed"] = _get(p, "seed", 0, int, low=0)
        p["restarts"] = _get(p, "restarts", 0, int, low=0, high=20)
        p["ridge"] = _get(p, "ridge", 0.0, float, low=0.0)
        p["optimizer"] = p.get("optimizer", "lm")
        if p["optimizer"] not in ("lm", "minpack"):
            raise TaskInputError("params.optimizer", "must be 'lm' (Nielsen-damped LM) or 'minpack' (MINPACK's LM)")
    elif kind == "reproduce":
        p["quick"] = _get(p, "quick", False, bool)
        p["seed"] = _get(p, "seed", 0, int, low=0)
    elif kind == "diagnose":
        _description(p)
        _paths(p, "recordings", required=True)
        _paths(p, "holdout")
        if p.get("initial_state_sigma") is not None:
            from semidae.core.diagnose.residuals import initial_state_prior

            if not isinstance(p["initial_state_sigma"], dict):
                raise TaskInputError("params.initial_state_sigma", "must be an object {channel: sigma}")
            try:
                initial_state_prior(p["initial_state_sigma"])
            except ValueError as exc:
                field, _, msg = str(exc).partition(": ")
                raise TaskInputError(f"params.{field}", msg) from None
    elif kind == "synth":
        eff = p.get("effects") or []
        if not isinstance(eff, list) or not all(isinstance(e, str) for e in eff):
            raise TaskInputError("params.effects", "must be a list of 'id=params' strings")
        p["effects"] = eff
        p["seed"] = _get(p, "seed", 0, int, low=0)
        p["noise"] = _get(p, "noise", 1.0, float, low=0.0, high=100.0)
        p["steps"] = _get(p, "steps", 400, int, low=1, high=100_000)
    return p


# ----------------------------------------------------------------------------- runners
def run_task(kind: str, params: dict, out_dir: str, progress: Progress) -> dict:
    """Run one job; returns the JSON-able result (files written into ``out_dir``)."""
    p = validate_params(kind, params)
    Path(out_dir).mkdir(parents=True, exist_ok=True)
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
                               progress=lambda f: progress(0.05 + 0.9 * f, "simulating", None))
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
                                 ridge=p["ridge"], optimizer=p["optimizer"], progress=progress)


def _reproduce(p: dict, out_dir: str, progress: Progress) -> dict:
    from semidae.core.learning.reproduce import reproduce_to_dir

    return reproduce_to_dir(out_dir, quick=p["quick"], seed=p["seed"], progress=progress)


def _diagnose(p: dict, out_dir: str, progress: Progress) -> dict:
    from semidae.core.diagnose.api import diagnose_task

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
