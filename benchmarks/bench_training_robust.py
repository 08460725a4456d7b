"""Training with spikes and lost samples: the Huber loss (IRLS) against plain least squares.

The paper's task (a 1-5-1 MLP for C_L(α) trained through the dynamics on A, the failure law as the
truth), two 200-step training recordings with Gaussian noise σ_A = 0.001° and a noise-free 200-step
test recording. Per seed (``--seeds``, default 5) four trainings of 40 LM iterations at most:
clean data with ``robust="none"`` (the reference) and ``"huber"``; the same data with 1 % of the samples
replaced by ±20 σ spikes, ``"none"`` and ``"huber"``; and, with ``--lost``, the spiked data with 5 % of
the samples missing as well (Huber). Reported per run: test RMSE of A (deg) and its ratio to the clean
fit's, outliers listed and how many of them were injected spikes, IRLS rounds, CPU seconds. The cost
of the robust loss is the CPU ratio huber/none on the clean data (its IRLS rounds are extra LM runs).

Usage: python benchmarks/bench_training_robust.py [--quick] [--seeds N] [--lost]
Prints a table on stderr and one JSON line on stdout.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace

import numpy as np

from _common import emit

from semidae.core.data.signals import random_steps
from semidae.core.learning.experiment import lift_module, make_recordings
from semidae.core.learning.train import Objective, train
from semidae.core.models.description import build_model, default_description

SIGMA_A_DEG = 1e-3


def with_spikes(recs, fraction: float, size_sigma: float, seed: int, lost: float = 0.0):
    """Copies of Recorded ``recs`` with ``fraction`` of A replaced by ±``size_sigma`` σ spikes and
    ``lost`` of A missing (NaN); returns (recordings, {(name, row) of every spike})."""
    rng = np.random.default_rng(seed)
    out, rows = [], set()
    for r in recs:
        x = r.observed["A_deg"].copy()
        k = rng.choice(len(x), size=int(round(fraction * len(x))), replace=False)
        x[k] += rng.choice([-1.0, 1.0], size=len(k)) * size_sigma * SIGMA_A_DEG
        rows |= {(r.name, int(j)) for j in k}
        if lost:
            gone = rng.choice(len(x), size=int(round(lost * len(x))), replace=False)
            x[gone] = np.nan
            rows -= {(r.name, int(j)) for j in gone}
        out.append(replace(r, observed={"A_deg": x}))
    return out, rows


def fit(recs, test, robust: str, max_iterations: int) -> dict:
    model, setup = build_model(default_description())
    model.modules["lift_coefficient"] = lift_module("mlp", 5)
    sel = model.select(modules=["lift_coefficient"])
    c0 = time.process_time()
    res = train(Objective(model, setup, sel, recs), max_iterations=max_iterations, robust=robust)
    cpu = time.process_time() - c0
    return {"test_rmse_deg": Objective(model, setup, sel, test).errors(res.theta)["A_deg"]["rmse"], "cpu_s": cpu,
            "outliers": [(o["recording"], o["row"]) for o in res.outliers], "rounds": res.robust_rounds}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="one seed, 60 steps, 5 iterations (smoke run)")
    ap.add_argument("--seeds", type=int, default=None)
    ap.add_argument("--lost", action="store_true", help="also the spiked data with 5 %% of the samples lost")
    a = ap.parse_args(argv)
    n_seeds = a.seeds or (1 if a.quick else 5)
    steps, its = (60, 5) if a.quick else (200, 40)
    t0 = time.perf_counter()
    rows = []
    for s in range(n_seeds):
        alphas = [random_steps(steps, seed=10 * s + k) for k in (1, 2, 3)]
        clean = make_recordings(alphas[:2], ["a", "b"], noise_A_deg=SIGMA_A_DEG, seed=3 + s)
        test = make_recordings(alphas[2:], ["test"])
        spiked, spikes = with_spikes(clean, 0.01, 20.0, 7 + s)
        runs = {"clean_none": (clean, "none", set()), "clean_huber": (clean, "huber", set()),
                "spiked_none": (spiked, "none", spikes), "spiked_huber": (spiked, "huber", spikes)}
        if a.lost:
            lost, lost_spikes = with_spikes(clean, 0.01, 20.0, 7 + s, lost=0.05)
            runs["spiked_lost_huber"] = (lost, "huber", lost_spikes)
        row = {"seed": s, "spikes": len(spikes)}
        for name, (recs, robust, injected) in runs.items():
            r = fit(recs, test, robust, its)
            found = set(map(tuple, r["outliers"]))
            row[name] = {"test_rmse_deg": r["test_rmse_deg"], "cpu_s": round(r["cpu_s"], 2), "rounds": r["rounds"],
                         "outliers": len(found), "outliers_injected": len(found & injected)}
        ref = row["clean_none"]["test_rmse_deg"]
        for name in runs:
            row[name]["ratio_to_clean"] = row[name]["test_rmse_deg"] / ref
        rows.append(row)
        print(f"seed {s}: " + "  ".join(f"{k} {v['ratio_to_clean']:.2f}x ({v['outliers_injected']}/{v['outliers']})"
                                         for k, v in row.items() if isinstance(v, dict)), file=sys.stderr, flush=True)
    names = [k for k, v in rows[0].items() if isinstance(v, dict)]
    summary = {f"{k}_ratio_median": float(np.median([r[k]["ratio_to_clean"] for r in rows])) for k in names}
    summary.update({f"{k}_ratio_max": float(np.max([r[k]["ratio_to_clean"] for r in rows])) for k in names})
    summary["huber_cpu_ratio_clean"] = float(np.sum([r["clean_huber"]["cpu_s"] for r in rows])
                                             / np.sum([r["clean_none"]["cpu_s"] for r in rows]))
    summary["spikes_listed"] = f"{sum(r['spiked_huber']['outliers_injected'] for r in rows)}/" \
                               f"{sum(r['spikes'] for r in rows)}"
    summary["false_outliers"] = int(sum(r["spiked_huber"]["outliers"] - r["spiked_huber"]["outliers_injected"]
                                        + r["clean_huber"]["outliers"] for r in rows))
    emit({"benchmark": "training_robust", "issue": 13, "quick": a.quick, "summary": summary, "seeds": rows,
          "wall_s": time.perf_counter() - t0})
    return 0


if __name__ == "__main__":
    sys.exit(main())
