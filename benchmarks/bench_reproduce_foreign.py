"""Issue 3, accuracy on a simulator outside the model: the best trained model of ``semidae
reproduce`` predicting test sequences made by an independent simulator.

``semidae reproduce`` trains on recordings of the project's own simulator (Radau IIA, the DAE
form). Here the test truth comes from ``_common.integrate_zoh``: the γ-prescribed ODE form
written separately from SPEC.md (β in closed form), integrated by scipy's DOP853 at rtol 1e-11
per hold interval, with the paper's failure law — no project model code. The sequences (random
steps, seeds 7001-7005) were seen by no stage of training or model selection.

Reported: RMSE(A) in degrees of the best model and of the nominal model, per sequence and over
all; the goal of issue 3 is ≤ 2.5e-4°. ``--model`` evaluates an existing model.json instead of
running the experiment (``--quick`` runs the quick experiment).
"""

from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np

from _common import D2R, emit, integrate_zoh, lift_failure, machine

from semidae.core.models.description import build_model, default_description, parse_description
from semidae.core.data.runs import simulate_model
from semidae.core.data.signals import random_steps

SEEDS = (7001, 7002, 7003, 7004, 7005)


def _rmse_A(model, setup, alpha_deg: np.ndarray, A_ref: np.ndarray) -> tuple[float, list[float]]:
    sim = simulate_model(model, setup, alpha_deg)
    A = np.stack([c["A_deg"] for c in sim.columns])
    per = np.sqrt(np.mean((A - A_ref) ** 2, axis=1))
    return float(np.sqrt(np.mean((A - A_ref) ** 2))), per.tolist()


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the quick experiment and 2 sequences of 100 steps")
    ap.add_argument("--model", metavar="MODEL.json", help="evaluate this model instead of running the experiment")
    args = ap.parse_args(argv)
    steps, seeds = (100, SEEDS[:2]) if args.quick else (400, SEEDS)
    t = time.perf_counter()
    if args.model:
        model_path, experiment = args.model, None
    else:
        from semidae.core.learning.reproduce import reproduce_to_dir

        tmp = tempfile.mkdtemp(prefix="semidae-reproduce-")
        out = reproduce_to_dir(tmp, quick=args.quick)
        model_path = f"{tmp}/model.json"
        experiment = {"test_rmse_deg_own_simulator": out["semi_empirical_best"]["test"]["rmse_deg"],
                      "seconds": time.perf_counter() - t}
    alpha_deg = np.stack([random_steps(steps, seed=s) for s in seeds])
    X, _ = integrate_zoh(alpha_deg * D2R, lift_failure, method="DOP853", rtol=1e-11)
    A_ref = X[:, :, 4] / D2R
    best, best_per = _rmse_A(*build_model(parse_description(model_path)), alpha_deg, A_ref)
    nominal, nominal_per = _rmse_A(*build_model(default_description()), alpha_deg, A_ref)
    result = {
        "benchmark": "reproduce_on_a_foreign_simulator",
        "issue": 3,
        "quick": args.quick,
        "truth": "benchmarks/_common.integrate_zoh: SPEC.md's ODE form (β closed form), scipy DOP853 rtol 1e-11 "
                 "per hold interval, failure law; no project model code",
        "sequences": {"seeds": list(seeds), "steps": steps},
        "experiment": experiment,
        "best_model": {"rmse_A_deg": best, "per_sequence": best_per},
        "nominal_model": {"rmse_A_deg": nominal, "per_sequence": nominal_per},
        "goal_rmse_A_deg": 2.5e-4,
        "machine": machine(),
    }
    emit(result)
    return result


if __name__ == "__main__":
    main()
