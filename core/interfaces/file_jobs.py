"""The service's simulate, train and synth jobs on a model file (any controlled DAE).

:mod:`semidae.core.interfaces.tasks` sends a job here when its ``model`` names a model file
(:func:`semidae.core.interfaces.model_ref.is_file_ref`). The jobs do what the CLI's
``simulate|train|synth --model FILE`` do, with the same core functions:

- recordings are read against the model's own schema (its control, state, algebraic and output
  columns and units), so a recording without the model's controls or with a value outside a
  declared range is refused naming the column and row;
- a generated control sequence drives every control over its declared range (random steps,
  doublets or a polyharmonic signal, one seed per control);
- every result carries ``channels`` (CSV column -> name, unit, kind, description), so a client
  labels plots from the result alone.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from semidae.core.common.files import write_json
from semidae.core.common.progress import Progress
from semidae.core.interfaces.job_params import ParamsError
from semidae.core.interfaces.model_ref import channel_info


def read_for_model(fm, path: str, field: str):
    """A recording validated against the model's columns; ParamsError naming ``field``, row and column."""
    from semidae.core.data.recordings import RecordingError, model_schema, read_recording

    try:
        rec = read_recording(Path(path), name=Path(path).stem, require_alpha=bool(fm.model.variables[2]),
                             schema=model_schema(fm.model, fm.sigma))
    except RecordingError as exc:
        raise ParamsError(field, f"{exc} (model {fm.model.name} records {', '.join(fm.control_columns)} as "
                                 f"controls; outputs {', '.join(fm.output_columns) or 'none'})") from None
    except OSError as exc:
        raise ParamsError(field, f"cannot read the recording: {exc}") from None
    return rec


def control_signals(fm, kind: str, steps: int, seed: int, dt_s: float) -> np.ndarray:
    """Generated controls, shape (steps + 1, n_u), SI: each control over its declared range
    (else ±its typical magnitude), from :func:`semidae.core.data.signals.make_signal` mapped
    affinely from the vehicle's [38°, 65°]; control k uses seed + k."""
    from semidae.core.data.signals import HIGH_DEG, LOW_DEG, make_signal

    cols = []
    for k, v in enumerate(fm.model.variables[2]):
        lo, hi = (v.low, v.high) if np.isfinite(v.low) and np.isfinite(v.high) else (-v.typical, v.typical)
        raw = make_signal(kind, steps, seed=seed + k, dt_s=dt_s)
        cols.append(lo + (raw - LOW_DEG) / (HIGH_DEG - LOW_DEG) * (hi - lo))
    return np.stack(cols, axis=1) if cols else np.zeros((steps + 1, 0))


def _controls(fm, p: dict) -> tuple[np.ndarray, float, float, str]:
    """(u (N+1, n_u) SI, t0, dt, source) from a recording or a generated signal."""
    if p.get("alpha_deg") is not None:
        raise ParamsError("params.alpha_deg", f"alpha_deg drives the vehicle; model {fm.model.name} takes its "
                          f"controls ({', '.join(fm.control_columns) or 'none'}) from a recording or a signal")
    if p.get("recording") is not None:
        rec = read_for_model(fm, p["recording"], "params.recording")
        u = [rec.columns[v.column] / v.scale for v in fm.model.variables[2]]
        u = np.stack(u, axis=1) if u else np.zeros((len(rec.t_s), 0))
        return u, float(rec.t_s[0]), float(rec.dt_s), f"recording {rec.name}"
    sig = p.get("signal") or {"kind": "steps", "seed": 1}
    extra = sorted(k for k in sig if k not in ("kind", "seed"))
    if extra:
        raise ParamsError("params.signal", f"options {extra} are the vehicle's; a model file's signal takes "
                          "kind and seed (each control spans its declared range)")
    dt = float(p["dt"]) if p.get("dt") is not None else fm.setup.dt_s
    try:
        u = control_signals(fm, sig["kind"], p["steps"], sig["seed"], dt)
    except ValueError as exc:
        raise ParamsError("params.signal", str(exc)) from None
    return u, fm.setup.t0_s, dt, f"{sig['kind']} signal, seed {sig['seed']}"


def _run(fm, u: np.ndarray, t0: float, dt: float, p: dict):
    from semidae.core.flayer.simulate import simulate

    return simulate(fm.model, u[None], fm.setup.y0, t0=t0, h=dt, stages=p.get("stages") or fm.setup.stages,
                    form=p.get("reduction") or fm.setup.form,
                    z0_guess=fm.setup.z0_guess[None] if fm.model.n_z else None)


def _lists(cols: dict) -> dict:
    return {k: np.asarray(v).tolist() for k, v in cols.items()}


def simulate_job(fm, p: dict, out_dir: str, progress: Progress) -> dict:
    """Simulate a model file on a recording's controls or a generated signal; writes simulation.csv."""
    from semidae.core.data.recordings import model_schema, write_recording

    u, t0, dt, source = _controls(fm, p)
    progress(0.05, f"simulating {len(u) - 1} steps of {fm.model.name} ({source})", None)
    tr = _run(fm, u, t0, dt, p)
    cols = tr.columns(0)
    write_recording(Path(out_dir) / "simulation.csv", cols["t"], {k: v for k, v in cols.items() if k != "t"},
                    precision=15, schema=model_schema(fm.model, fm.sigma, bounds=False))
    progress(1.0, "simulated", None)
    return {"columns": _lists(cols), "files": ["simulation.csv"], "model": fm.model.name, "source": source,
            "steps": len(u) - 1, "stages": p.get("stages") or fm.setup.stages,
            "reduction": p.get("reduction") or fm.setup.form, "channels": channel_info(fm),
            "alternatives": list(fm.alternatives), "extrapolation": list(tr.extrapolation)}


def train_job(fm, p: dict, out_dir: str, progress: Progress) -> dict:
    """Train neural slots and/or constants of a model file on recordings (``train_model_file``),
    then simulate the trained model on the first training recording for the plots."""
    from semidae.core.learning.training_run import train_model_file

    module = p.get("module")
    modules = [] if module is None else [module] if isinstance(module, str) else list(module)
    recs = [read_for_model(fm, x, f"params.recordings[{i}]") for i, x in enumerate(_list(p["recordings"]))]
    vals = [read_for_model(fm, x, f"params.validation[{i}]") for i, x in enumerate(_list(p.get("validation")))]
    observe = list(p["observe"]) if p.get("observe") is not None else []
    observe = [observe] if isinstance(observe, str) else observe
    for r in recs + vals:
        missing = [c for c in (observe or [c for c in fm.output_columns if c in fm.sigma]) if c not in r.columns]
        if missing:
            raise ParamsError("params.observe", f"recording {r.name} does not record {missing}; it has {r.channels}")
    try:
        res = train_model_file(fm, recs, vals, out_dir=out_dir, modules=modules, constants=p.get("constants") or (),
                               observe=observe, max_iterations=p["max_iterations"], ridge=p["ridge"],
                               restarts=p["restarts"], seed=p["seed"], optimizer=p["optimizer"], progress=progress)
    except ValueError as exc:
        text = str(exc)
        field = ("params.module" if text.startswith("--module") or text.startswith("nothing") else
                 "params.constants" if text.startswith("--constants") else
                 "params.observe" if text.startswith("--observe") else "params")
        raise ParamsError(field, text.replace("--module", "module").replace("--constants", "constants")
                          .replace("--observe", "observe").replace("give module SLOT", "give module")) from None
    first = recs[0]
    u = [first.columns[v.column] / v.scale for v in fm.model.variables[2]]
    u = np.stack(u, axis=1) if u else np.zeros((len(first.t_s), 0))
    fitted = res["initial_states"].get(first.name) or {}
    for k in fm.estimated:  # start from the fitted initial state of that recording
        v = fm.model.variables[0][k]
        if v.column in fitted:
            fm.setup.y0[k] = fitted[v.column] / v.scale
    sim = _run(fm, u, float(first.t_s[0]), float(first.dt_s), {}).columns(0)
    plots = {"recording": first.name, "t": sim["t"].tolist(), "model": _lists(sim),
             "recorded": {c: np.asarray(first.columns[c]).tolist() for c in first.channels if c in sim},
             "errors": {c: (sim[c] - np.asarray(first.columns[c])).tolist() for c in res["observe"]}}
    result = {**res, "plots": plots, "channels": channel_info(fm), "alternatives": list(fm.alternatives),
              "history": _history(out_dir)}
    write_json(Path(out_dir) / "results.json", {k: v for k, v in result.items() if k != "plots"})
    return result


def _history(out_dir: str) -> list:
    import json

    return json.loads((Path(out_dir) / "history.json").read_text())


def _list(v) -> list:
    return [] if v is None else [v] if isinstance(v, str) else list(v)


def synth_job(fm, p: dict, out_dir: str, progress: Progress) -> dict:
    """A recording of a model file's truth: ``effects`` are alternatives to switch on (``NAME``)
    or constants to change (``NAME=VALUE``, file units); every channel with a σ gets Gaussian
    noise of σ × ``noise``. Writes recording.csv (noisy) and truth.csv."""
    from semidae.core.data.recordings import model_schema, write_recording
    from semidae.core.interfaces.model_ref import load_file_ref
    from semidae.core.models.model_file import unit_scale

    alternatives = [e for e in p.get("effects", []) if "=" not in e]
    sets = [e for e in p.get("effects", []) if "=" in e]
    unknown = [a for a in alternatives if a not in fm.spec.alternatives]
    if unknown:
        raise ParamsError("params.effects", f"{unknown}: not alternatives of {fm.model.name} (alternatives: "
                          f"{list(fm.spec.alternatives) or 'none'}; change a constant with NAME=VALUE)")
    truth = load_file_ref(p["model"], [*fm.alternatives, *alternatives]) if alternatives else fm
    constants = {c.name: c for c in truth.model.constants}
    for item in sets:
        name, _, value = item.partition("=")
        const = constants.get(name.strip())
        try:
            number = float(value)
        except ValueError:
            number = None
        if const is None or number is None or not np.isfinite(number):
            raise ParamsError("params.effects", f"{item!r}: write CONSTANT=VALUE with a constant of "
                              f"{truth.model.name} ({', '.join(constants)}) and a finite number")
        truth.model.set_constant(const.name, number / unit_scale(const.unit))
    u, t0, dt, source = _controls(truth, p)
    progress(0.05, f"simulating the truth ({len(u) - 1} steps)", None)
    tr = _run(truth, u, t0, dt, p)
    cols = tr.columns(0)
    rng = np.random.default_rng(p["seed"])
    keep = p.get("channels")
    noisy = {v.column: cols[v.column] for v in truth.model.variables[2]}
    for c, sigma in truth.sigma.items():
        if keep is None or c in keep:
            noisy[c] = cols[c] + rng.normal(0.0, sigma * p["noise"], len(cols["t"]))
    schema = model_schema(truth.model, truth.sigma, bounds=False)
    write_recording(Path(out_dir) / "recording.csv", cols["t"], noisy, precision=None, schema=schema)
    write_recording(Path(out_dir) / "truth.csv", cols["t"], {k: v for k, v in cols.items() if k != "t"},
                    precision=None, schema=schema)
    progress(1.0, "synthesised", None)
    return {"files": ["recording.csv", "truth.csv"], "recordings": ["recording.csv"], "model": truth.model.name,
            "effects": list(p.get("effects", [])), "source": source, "seed": p["seed"], "noise": p["noise"],
            "channels": channel_info(truth), "columns": list(noisy)}
