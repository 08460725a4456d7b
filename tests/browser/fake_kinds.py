"""Stand-in job kinds for the dashboard's rendering tests: cheap, deterministic, no numerics.

Each returns the result shape the real kind documents (SPEC/issue text): the dashboard must
draw every tab from these without looking at where they came from. A server started with
``SEMIDAE_EXTRA_KINDS`` pointing here (and ``tests/browser`` on ``PYTHONPATH``) runs them in its
worker processes, so they are module-level functions (picklable).

The trajectory is a smooth made-up curve near the paper's scenario (t0 = 419 s, dt = 0.2 s), not
a solution of the equations of motion; only its shape (lengths, names, units) matters here.
"""
from __future__ import annotations

import json
import math
import time
from pathlib import Path

from semidae.app.jobs.registry import JobKind

T0_S = 419.0
CHANNELS = ("H_m", "xi_deg", "lambda_deg", "V_mps", "gamma_deg", "A_deg", "beta_deg")


def trajectory(steps: int = 400, dt: float = 0.2, seed: int = 1) -> dict[str, list[float]]:
    """Columns of a made-up recording: ``t`` and ``alpha_deg`` plus every channel, steps + 1 rows."""
    n = steps + 1
    t = [round(T0_S + k * dt, 6) for k in range(n)]
    alpha = [38.0 + 27.0 * (0.5 + 0.5 * math.sin(1.7 * seed + 0.9 * (k // 15))) for k in range(n)]
    tau = [k * dt for k in range(n)]
    return {
        "t": t,
        "alpha_deg": alpha,
        "H_m": [75883.0 - 120.0 * s for s in tau],
        "xi_deg": [183.83878 + 0.012 * s for s in tau],
        "lambda_deg": [34.413 + 0.004 * s for s in tau],
        "V_mps": [7260.512 - 3.0 * s for s in tau],
        "gamma_deg": [-(1.0 + 9.0 * (s / 200.0) ** 2) for s in tau],
        "A_deg": [67.681 + 0.08 * s + 1e-3 * math.sin(s) for s in tau],
        "beta_deg": [75.54 + 30.0 * math.sin(min(s / 30.0, math.pi / 2)) for s in tau],
    }


def _write_csv(path: Path, cols: dict[str, list[float]]) -> None:
    names = list(cols)
    rows = zip(*(cols[c] for c in names))
    path.write_text(",".join(names) + "\n" + "\n".join(",".join(repr(float(v)) for v in r) for r in rows) + "\n")


def _fig2(cols: dict[str, list[float]]) -> dict[str, list[float]]:
    model = [a + 2e-3 * math.sin(0.05 * k) for k, a in enumerate(cols["A_deg"])]
    return {"t": cols["t"], "alpha_deg": cols["alpha_deg"], "A_recorded_deg": cols["A_deg"],
            "A_model_deg": model, "beta_deg": cols["beta_deg"],
            "error_deg": [m - r for m, r in zip(model, cols["A_deg"])]}


def _metric(rmse: float) -> dict[str, float]:
    return {"mse_deg2": rmse * rmse, "rmse_deg": rmse}


def simulate(params: dict, out_dir: str, progress) -> dict:
    steps = int(params.get("steps", 400))
    seed = int((params.get("signal") or {}).get("seed", 1))
    cols = trajectory(steps, float(params.get("dt", 0.2)), seed)
    for i in range(4):
        time.sleep(0.1)
        progress((i + 1) / 4, f"integrating, step {(i + 1) * steps // 4} of {steps}", None)
    _write_csv(Path(out_dir) / "simulation.csv", cols)
    return {"columns": cols, "files": ["simulation.csv"], "beta0_deg": 75.54, "beta0_paper_deg": 62.0399}


def _train_loop(progress, iterations: int, pause_s: float, live_scale: float = 1.0) -> list[dict]:
    """Loss events while it runs; ``live_scale`` != 1 sends them in other units than the history
    (as an objective in noise units would), so the final curve must come from the result."""
    history = []
    for i in range(iterations):
        time.sleep(pause_s)
        tr, va = 3e-3 * 0.6 ** i + 2e-4, 3.5e-3 * 0.62 ** i + 3e-4
        history.append({"iteration": i, "train_rmse_deg": tr, "validation_rmse_deg": va})
        progress((i + 1) / iterations, f"iteration {i + 1} of {iterations}",
                 {"type": "loss", "iteration": i, "train": tr * live_scale, "validation": va * live_scale})
    return history


def train(params: dict, out_dir: str, progress) -> dict:
    iterations = int(params.get("max_iterations", 8))
    history = _train_loop(progress, iterations, 0.35)
    out = Path(out_dir)
    (out / "model.json").write_text(json.dumps({"model": "fake"}))
    (out / "history.json").write_text(json.dumps(history))
    robust = {"robust": "huber", "robust_rounds": 2, "huber_k": 2.0, "outlier_threshold_z": 4.5, "n_outliers": 3,
              "outliers": [{"recording": "flight", "row": k, "channel": "A_deg", "size_sigma": 20.0}
                           for k in (5, 17, 40)]} if params.get("robust") == "huber" else {"robust": "none"}
    return {"history": history, "metrics": {"train": _metric(history[-1]["train_rmse_deg"]),
                                            "validation": _metric(history[-1]["validation_rmse_deg"])},
            "files": ["model.json", "history.json"], "plots": _fig2(trajectory()), **robust}


def reproduce(params: dict, out_dir: str, progress) -> dict:
    history = _train_loop(progress, 8, 0.4, live_scale=1e5)
    out = Path(out_dir)
    for name in ("model.json", "results.json"):
        (out / name).write_text("{}")
    (out / "report.html").write_text("<!doctype html><title>report</title><p>fake report</p>")
    return {"paper": {"train": 0.0018368, "validation": 0.0021458, "test": 0.0025168},
            "semi_empirical_5": {s: _metric(r) for s, r in (("train", 1.8e-3), ("validation", 2.1e-3), ("test", 2.4e-3))},
            "semi_empirical_best": {**{s: _metric(r) for s, r in (("train", 1.9e-4), ("validation", 2.2e-4), ("test", 2.3e-4))},
                                    "chosen": "rbf_60_0.01", "hidden": 60,
                                    "label": "semi-empirical, module chosen by validation (12 sequences)"},
            "semi_empirical_shape_paper_data": {s: _metric(r) for s, r in (("train", 1e-6), ("validation", 6e-5), ("test", 2.5e-4))},
            "ratios": {"best_over_narx_test_rmse": 0.038, "best_over_paper_test_rmse": 0.091},
            "nominal": {s: _metric(3.2e-3) for s in ("train", "validation", "test")},
            "narx": {s: _metric(r) for s, r in (("train", 1e-3), ("validation", 4e-3), ("test", 6e-3))},
            "history": history, "plots": _fig2(trajectory(seed=7)),
            "files": ["report.html", "model.json", "results.json"]}


def diagnose(params: dict, out_dir: str, progress) -> dict:
    for i in range(3):
        time.sleep(0.1)
        progress((i + 1) / 3, ["detecting", "locating", "explaining"][i], None)
    cols = trajectory()
    t = cols["t"]
    eqs = ["H", "xi", "lambda", "V", "gamma", "A"]
    values = [[(4.0 * math.sin(k / 15.0) if e in ("gamma", "A") and k >= 100 else 0.3 * math.sin(7.1 * k + j))
               for k in range(len(t))] for j, e in enumerate(eqs)]
    # the correction helps beta most (nominal off by up to 0.2 deg against 0.02 on A): the overlay opens on it
    overlay = {c: {"recorded": cols[c], "nominal": [v + drift * k / 400 for k, v in enumerate(cols[c])],
                   "corrected": [v + 1e-4 for v in cols[c]]} for c, drift in (("A_deg", 0.02), ("beta_deg", 0.2))}
    report = {
        "mismatch_detected": True,
        "verdict": "the nominal model is inconsistent with the recording",
        "test": {"statistic": 912.4, "threshold": 458.3,
                 "whiteness": {"statistic": 912.4, "threshold": 458.3, "p_value": 1e-12, "reject": True},
                 "score": {"candidate": "lift_coefficient", "statistic": 401.0, "threshold": 11.3}},
        "located": {"channels": ["A_deg", "beta_deg"], "equations": ["gamma", "A"], "onset_s": 20.0,
                    "drivers": ["tau", "alpha"]},
        "explanation": [
            {"effect": "lift_coefficient", "description": "C_L(alpha) differs from the nominal law from t = 20 s",
             "parameters": {"amplitude": {"value": 0.0127, "std": 0.0004, "unit": "1", "label": "ripple amplitude τ of C_L"},
                            "onset_s": {"value": 20.2, "std": 0.3, "unit": "s", "label": "onset"}},
             "evidence": {"delta_bic": -412.0, "likelihood_ratio": 430.1}},
            {"effect": "aero_force_scale", "description": "lift and drag scaled together",
             "parameters": {"scale": {"value": 1.004, "std": 0.002, "unit": "1", "label": "lift and drag, times nominal"}},
             "evidence": {"delta_bic": -35.2, "likelihood_ratio": 51.0}},
        ],
        "alternatives": [{"effect": "drag_coefficient", "description": "C_D(alpha) differs", "parameters": {},
                          "evidence": {"lr": 12.0, "delta_bic": 3.1, "joint": False}}],
        "ambiguous": True,
        "ambiguity": {"between": ["lift_coefficient", "aero_force_scale"], "delta_bic": 4.2,
                      "experiment": {"text": "fly a doublet in alpha between 40 and 60 deg"}},
        "fit": {"recordings": {"nominal": {"A_deg": {"rms_noise_units": 6.1}, "beta_deg": {"rms_noise_units": 2.9}},
                               "corrected": {"A_deg": {"rms_noise_units": 0.97}, "beta_deg": {"rms_noise_units": 1.02}}},
                "initial_state": "re-estimated per recording",
                "holdouts": [{"name": "holdout", "errors_noise_units": {"A_deg": {"nominal": 7.0, "corrected": 1.1}}}]},
        "residuals": {"t": t, "channels": {c: {"nominal": [0.02 * k for k in range(len(t))],
                                               "corrected": [0.3 * math.sin(k) for k in range(len(t))]}
                                           for c in ("A_deg", "beta_deg")}},
        "residual_map": {"equations": eqs, "t": t, "values": values},
        "holdout_overlay": {"t": t, "channels": overlay},
    }
    out = Path(out_dir)
    (out / "report.json").write_text(json.dumps(report))
    files = ["report.json"]
    try:  # the one-page picture, as the core kind writes it when matplotlib is installed
        from semidae.core.diagnose.figures import figures_available, write_figures
        if figures_available():
            files += write_figures(report, out)
    except ImportError:
        pass
    return {**report, "files": files}


def _synth(params: dict, out_dir: str, progress) -> dict:
    steps = int(params.get("steps", 400))
    cols = trajectory(steps, 0.2, int(params.get("seed", 1)))
    channels = params.get("channels")
    if channels:
        cols = {k: v for k, v in cols.items() if k in ("t", "alpha_deg") or k in channels}
    progress(1.0, "synthesised", None)
    _write_csv(Path(out_dir) / "synthetic.csv", cols)
    return {"files": ["synthetic.csv"], "effects": params.get("effects", [])}


#: ``synth`` stores its CSV outputs as recordings, like the core kind.
synth = JobKind("synth", _synth, registers_recordings=True)

#: The SEMIDAE_EXTRA_KINDS value that replaces every dashboard kind with these stand-ins.
KINDS = {name: f"fake_kinds:{name}" for name in ("simulate", "train", "reproduce", "diagnose", "synth")}
