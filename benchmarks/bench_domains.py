"""Issue 11, item 4: random starts on the real Cascaded Tanks data, before and after domain handling.

The Torricelli model (``semidae.core.models.test_problems.cascaded_tanks``: x1' = −k1 √x1 + k4 u,
x2' = k2 √x1 − k3 √x2, y = x2, Radau IIA s = 3, h = Ts = 4 s) is fitted to the estimation
record (uEst, yEst; σ = 0.05 V) for k1..k4 and both initial levels, from 8 random starts
(seed 0: k_i log-uniform in [10^−2.5, 10^−0.5], levels uniform in [1, 9] V), max 60 iterations.
The data are read from ``../shared/data/cascaded_tanks.csv`` beside the checkout (never copied);
without them the script prints ``{"skipped": reason}``.

Each optimizer runs twice on the same starts:

- "before": the behaviour before domain handling — the core LM without the parameter box,
  MINPACK without the fallback (its status names the collapse now; its path is the old one:
  an infeasible trial gave 1e8 residuals then and 100× the current ones now, both make MINPACK
  reject with the same tenfold shrink);
- "after": the defaults — the projected LM in the box k > 0, levels > 0
  (:func:`semidae.core.learning.train.levenberg_marquardt`) and MINPACK that hands a collapse
  on infeasible trials to it.

Reported per start: final ½‖r‖², status, whether it claims convergence, infeasible trials; per
run: starts that reach the optimum (½‖r‖² within 1e-6 relative of the best over all runs),
starts that claim convergence away from any stationary point found by another run ("false
claims": claimed, but cost more than 1e-6 relative away from every converged cost of the "after"
runs; for "minpack_before" a collapse counts as the claim the old code made), and starts that cannot be simulated at all (the simulation fails at θ0).
The model has one exact symmetry (x1 → a x1, k1 → √a k1, k2 → k2/√a, k4 → a k4), so the
constants are not unique; the optimum is judged by the cost.
"""

from __future__ import annotations

import argparse
import csv
import time
import warnings
from pathlib import Path

import numpy as np

from _common import emit
from semidae.core.learning.train import Objective, Recorded, levenberg_marquardt, minpack
from semidae.core.models.description import Setup
from semidae.core.models.test_problems import cascaded_tanks


def data_file() -> Path | None:
    """``shared/data/cascaded_tanks.csv`` beside the checkout or beside its parent folder, if present."""
    root = Path(__file__).resolve().parents[1]
    for base in (root.parent, root.parent.parent):
        p = base / "shared" / "data" / "cascaded_tanks.csv"
        if p.is_file():
            return p
    return None


def read_tanks(path: Path) -> dict[str, np.ndarray]:
    """Columns uEst, uVal, yEst, yVal (V), 1024 rows each (the rows end with a comma)."""
    with open(path, newline="") as fh:
        rows = [r for r in csv.reader(fh) if r]
    header = [h.strip() for h in rows[0]]
    cols = {name: np.array([float(r[header.index(name)]) for r in rows[1:]]) for name in ("uEst", "uVal", "yEst", "yVal")}
    return cols


def arguments_and_data(benchmark: str, quick_help: str):
    """(parsed --quick arguments, data path, columns) — or (args, None, None) after printing
    ``{"benchmark", "skipped"}`` when the data are absent."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help=quick_help)
    args = ap.parse_args()
    path = data_file()
    if path is None:
        emit({"benchmark": benchmark, "skipped": "../shared/data/cascaded_tanks.csv not found"})
        return args, None, None
    return args, path, read_tanks(path)


def main() -> None:
    args, path, d = arguments_and_data("domains_cascaded_tanks", "3 starts, 20 iterations")
    if d is None:
        return
    model = cascaded_tanks()
    setup = Setup(0.0, np.array([d["yEst"][0]] * 2), 4.0, 3, "index1", np.zeros(0), {})
    obj = Objective(model, setup, model.select(constants=["k1", "k2", "k3", "k4"]),
                    [Recorded("estimation", 0.0, 4.0, d["uEst"], {"x2_V": d["yEst"]})],
                    sigma={"x2_V": 0.05}, initial_states=(0, 1))
    n_starts, iterations = (3, 20) if args.quick else (8, 60)
    rng = np.random.default_rng(0)
    starts = []
    for _ in range(n_starts):
        th = obj.initial_theta()
        th[:4] = 10 ** rng.uniform(-2.5, -0.5, 4)
        th[4:] = rng.uniform(1, 9, 2)
        starts.append(th)
    configs = {
        "lm_before": lambda th: levenberg_marquardt(obj, th, max_iterations=iterations, bounds=None),
        "lm_after": lambda th: levenberg_marquardt(obj, th, max_iterations=iterations),
        "minpack_before": lambda th: minpack(obj, th, max_iterations=iterations, bounds=None, fallback=False),
        "minpack_after": lambda th: minpack(obj, th, max_iterations=iterations),
    }
    runs = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # √ of negative levels in rejected trials
        for name, fit in configs.items():
            rows = []
            for k, th in enumerate(starts):
                t = time.perf_counter()
                try:
                    res = fit(th.copy())
                    rows.append({"start": k, "cost": res.cost, "status": res.status, "converged": res.converged,
                                 "iterations": res.iterations, "infeasible_trials": res.infeasible_trials,
                                 "seconds": time.perf_counter() - t})
                except Exception as exc:  # the old code let a failing start raise
                    rows.append({"start": k, "cost": float("nan"), "status": f"raised {type(exc).__name__}",
                                 "converged": False, "iterations": 0, "infeasible_trials": None,
                                 "seconds": time.perf_counter() - t})
            runs[name] = rows
    costs = [r["cost"] for rows in runs.values() for r in rows if np.isfinite(r["cost"])]
    best = min(costs)
    stationary = [r["cost"] for n in ("lm_after", "minpack_after") for r in runs[n] if r["converged"]]
    summary = {}
    for name, rows in runs.items():
        reach = [r["start"] for r in rows if np.isfinite(r["cost"]) and r["cost"] <= best * (1 + 1e-6)]
        # before the change MINPACK's collapse was reported as "converged (MINPACK status k)"
        claimed = [r for r in rows if r["converged"] or (name == "minpack_before" and r["status"].startswith("minpack:"))]
        false_claims = [r["start"] for r in claimed if all(abs(r["cost"] - c) > 1e-6 * c for c in stationary)]
        unsimulable = [r["start"] for r in rows if r["status"] == "infeasible_start" or r["status"].startswith("raised")]
        summary[name] = {"reach_optimum": len(reach), "of": len(rows), "starts_reaching": reach,
                         "false_convergence_claims": len(false_claims), "starts_with_false_claims": false_claims,
                         "infeasible_starts": len(unsimulable)}
    emit({"benchmark": "domains_cascaded_tanks", "quick": args.quick, "data": str(path), "best_cost": best,
          "best_rmse_V": float(np.sqrt(2 * best / len(d["yEst"])) * 0.05), "summary": summary, "runs": runs})


if __name__ == "__main__":
    main()
