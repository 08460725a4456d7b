"""Which Levenberg-Marquardt variant ``semidae train`` should use by default (issue 14): the core's
Nielsen-damped LM (``--optimizer lm``) or MINPACK's trust region (``--optimizer minpack``), both
on the exact RTRL Jacobian, measured as a user runs them (the CLI, a new process, warm caches).

Problems:

- ``paper``: the paper's setup, as ``bench_end_to_end.py`` runs it (3 × 400 steps of A_deg with
  the failure law, seeds 101-103, validation seed 201; 1–5–1 C_L module, patience 6), the test
  error of the trained model file on three noise-free sequences (seeds 301-303, as in
  ``bench_training.py``, whose ``--ours-only`` run gives the same comparison in one process);
- ``tanks_constants``: the Cascaded Tanks rig (real data, ``shared/data/cascaded_tanks.csv`` beside the
  checkout or its parent),
  ``examples/cascaded_tanks/tanks.toml`` with the overflow alternative, 7 constants and both
  initial levels fitted, 80 iterations, free-run RMSE on the validation record (``--test``);
- ``tanks_neural``: the two RBF outflow corrections (ridge 10, 30 iterations) on top of the
  constants that optimizer fitted.

Each problem is run ``repeats`` times per optimizer, the two alternating; Jacobians (RTRL passes),
final errors (deterministic) and the median wall and CPU seconds are printed with the load.

    python benchmarks/bench_optimizer.py [--repeats 3] [--only paper|tanks]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
from pathlib import Path

import numpy as np

from _common import ROOT, emit, machine, run_command
from bench_domains import data_file

TANKS_DATA = data_file() or ROOT.parent / "shared" / "data" / "cascaded_tanks.csv"
TANKS_MODEL = ROOT / "examples" / "cascaded_tanks" / "tanks.toml"
OPTIMIZERS = ("lm", "minpack")
TEST_SEEDS = (301, 302, 303)  # bench_training.py's test sequences


def _run(argv, env, cwd) -> tuple[float, float]:
    """(wall, CPU) seconds of one command; raises with its stderr when it fails."""
    return run_command(argv, env, cwd)[:2]


def _column(path: Path, name: str = "A_deg") -> np.ndarray:
    """One column of a recording CSV."""
    return np.genfromtxt(path, delimiter=",", names=True)[name]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--only", choices=["paper", "tanks"])
    args = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="semidae-opt-"))
    env = dict(os.environ, SEMIDAE_CACHE_DIR=str(tmp / "cache"),
               PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    cli = [sys.executable, "-m", "semidae.core.interfaces.cli"]
    problems: dict[str, callable] = {}
    if args.only in (None, "paper"):
        for name, seed in (("r1.csv", 101), ("r2.csv", 102), ("r3.csv", 103), ("v.csv", 201)):
            _run(cli + ["synth", "--effect", "lift_coefficient=failure", "--seed", str(seed), "--steps", "400",
                        "--channels", "A_deg", "--out", name], env, tmp)
        for k, seed in enumerate(TEST_SEEDS):  # noise-free test sequences, scored by the trained model files
            _run(cli + ["synth", "--effect", "lift_coefficient=failure", "--seed", str(seed), "--steps", "400",
                        "--noise", "0", "--channels", "A_deg", "--out", f"test{k}.csv"], env, tmp)
        problems["paper"] = lambda opt, out: cli + ["train", "r1.csv", "r2.csv", "r3.csv", "--val", "v.csv",
                                                    "--observe", "A_deg", "--optimizer", opt, "--out", out]
    if args.only in (None, "tanks") and TANKS_DATA.is_file():
        for part, cols in (("est", ("uEst", "yEst")), ("val", ("uVal", "yVal"))):
            _run(cli + ["convert", str(TANKS_DATA), "--model", str(TANKS_MODEL), "--column", f"u_V={cols[0]}",
                        "--column", f"y_V={cols[1]}", "--dt", "4", "--out", f"{part}.csv"], env, tmp)
        problems["tanks_constants"] = lambda opt, out: cli + [
            "train", "--model", str(TANKS_MODEL), "--alternative", "overflow", "est.csv", "--test", "val.csv",
            "--constants", "k1", "k2", "k3", "k4", "offset", "x1_max", "overflow_share", "--max-iterations", "80",
            "--optimizer", opt, "--out", out]
        # on the constants this optimizer fitted in the same round (the warm-up: the lm warm-up's)
        problems["tanks_neural"] = lambda opt, out: cli + [
            "train", "--model", str(tmp / out.replace("tanks_neural", "tanks_constants")
                                    / "model.json"), "est.csv", "--test", "val.csv",
            "--module", "upper_outflow", "lower_outflow", "--ridge", "10", "--max-iterations", "30",
            "--optimizer", opt, "--out", out]
    # fill the kernel and library caches (untimed), so every timed run is a warm one
    for name, cmd in problems.items():
        _run(cmd("lm", f"{name}_warmup"), env, tmp)

    results: dict = {}
    loads = []
    for k in range(args.repeats):
        loads.append(os.getloadavg()[0])
        for name, cmd in problems.items():
            for opt in OPTIMIZERS if k % 2 == 0 else OPTIMIZERS[::-1]:
                wall, cpu = _run(cmd(opt, f"{name}_{opt}_{k}"), env, tmp)
                row = results.setdefault(name, {}).setdefault(opt, {"wall_s": [], "cpu_s": []})
                row["wall_s"].append(wall)
                row["cpu_s"].append(cpu)
    for name, by_opt in results.items():
        for opt, row in by_opt.items():
            out = tmp / f"{name}_{opt}_0"
            row["median_wall_s"] = statistics.median(row["wall_s"])
            row["median_cpu_s"] = statistics.median(row["cpu_s"])
            if name == "paper":
                hist = json.loads((out / "history.json").read_text())
                row["validation_rmse_A_deg"] = min(r["validation_rmse_deg"] for r in hist
                                                   if r["validation_rmse_deg"] is not None)
                row["iterations"] = max(r["iteration"] for r in hist)
                row["train_rmse_A_deg_at_kept"] = next(r["train_rmse_deg"] for r in hist
                                                       if r["validation_rmse_deg"] == row["validation_rmse_A_deg"])
                sq = []
                for k in range(len(TEST_SEEDS)):
                    _run(cli + ["simulate", "--model", str(out / "model.json"), "--alpha", f"test{k}.csv",
                                "--out", f"sim_{opt}_{k}.csv"], env, tmp)
                    sq.append((_column(tmp / f"sim_{opt}_{k}.csv") - _column(tmp / f"test{k}.csv")) ** 2)
                row["test_rmse_A_deg"] = float(np.sqrt(np.mean(np.concatenate(sq))))
            else:
                res = json.loads((out / "results.json").read_text())
                row.update(status=res["status"], jacobians=res["jacobians"],
                           train_rmse_V=res["metrics"]["train"]["y_V"]["rmse"],
                           test_rmse_V=res["metrics"]["test"]["y_V"]["rmse"])
    emit({
        "benchmark": "optimizer_default",
        "issue": 14,
        "repeats": args.repeats,
        "results": results,
        "tanks_data_found": TANKS_DATA.is_file(),
        "loadavg_1min": loads,
        "machine": machine(),
    })


if __name__ == "__main__":
    main()
