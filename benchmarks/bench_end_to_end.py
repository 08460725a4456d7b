"""Whole commands as their user waits (issue 14): ``semidae train`` against the CasADi peer, and
``semidae diagnose``, each a new process from the interpreter's start to its exit.

Training, the paper's setup: 3 recordings × 400 steps of A_deg with the failure law
(``semidae synth --effect lift_coefficient=failure``, seeds 101-103) and one validation
recording (seed 201); ``semidae train r1.csv r2.csv r3.csv --val v.csv --observe A_deg``
(1–5–1 tanh C_L module pretrained on the nominal law, defaults otherwise).

- ours, warm: the kernel, library and pretraining caches filled by an earlier run; also with
  ``--optimizer minpack`` (MINPACK's trust region instead of the default Nielsen LM, ``bench_optimizer.py``);
- ours, cold: a fresh, empty ``$SEMIDAE_CACHE_DIR`` (SymPy Jacobians and CSE, C generation, gcc,
  pretraining — what the first run on a machine pays);
- peer: ``python bench_end_to_end.py --peer DIR`` in a new process: imports (CasADi, NumPy,
  scipy), reading the same CSV files, the CasADi model (RK4 + exact sensitivity recursion,
  ``benchmarks/_casadi_peer.py``), C generation and gcc -O0 (its best variant in
  ``bench_training.py``), and scipy's LM with the same validation early stopping (patience 6,
  at most 40 Jacobians), from the weights our run pretrained (the peer does not pay
  pretraining). The peer compiles in every run (its user has no cache), so warm = cold for it.
  It runs with one BLAS thread, as our CLI does by default (``semidae.core.interfaces.cli``).

Diagnosis: ``semidae diagnose rec.csv --holdout hold.csv`` of a 400-step all-channel recording
(``semidae synth --effect drag_coefficient=scale:1.05``, seeds 7 and 107), warm caches.

Each timed command runs ``repeats`` times interleaved with its peer; medians and the load
average (1 min) at each round are printed. Figures are wall seconds on a shared machine.

    python benchmarks/bench_end_to_end.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
SIGMA_A = 1e-3
PATIENCE, MAX_JACOBIANS = 6, 40


def peer(folder: str) -> None:
    """The CasADi peer end to end (run in a new process by :func:`main`)."""
    import numpy as np

    import _casadi_peer as cp
    from _common import Watch, least_squares_watched

    d = Path(folder)
    spec = json.loads((d / "peer.json").read_text())

    def read(name):
        data = np.genfromtxt(d / name, delimiter=",", names=True)
        return np.radians(data["alpha_deg"]), data["A_deg"]

    train = [read(n) for n in spec["train"]]
    val = [read(n) for n in spec["validation"]]
    seqs = {"train": (np.stack([a for a, _ in train]), np.stack([A for _, A in train])),
            "validation": (np.stack([a for a, _ in val]), np.stack([A for _, A in val]))}

    class Net:  # the 1-5-1 network's fixed maps, as our module declares them
        input_low, input_high = np.radians([38.0]), np.radians([65.0])
        hidden, output_scale, output_offset = (5,), 1.0, 0.0
        n_params = 16

    funcs = cp.build(Net, seqs, SIGMA_A)
    loaded, _, _ = cp.compile_functions(funcs, "-O0", workdir=tempfile.mkdtemp(prefix="e2e_peer_"))
    r_tr, rJ_tr, r_val = loaded["train_r"], loaded["train_rJ"], loaded["validation_r"]

    def val_rmse(th):
        return float(np.sqrt(np.mean((np.asarray(r_val(th)).ravel() * SIGMA_A) ** 2)))

    out = least_squares_watched(lambda th: np.asarray(r_tr(th)).ravel(), lambda th: np.asarray(rJ_tr(th)[1]),
                                np.asarray(spec["theta0"], float), Watch(val_rmse, PATIENCE, MAX_JACOBIANS))
    print(json.dumps({"validation_rmse_deg": val_rmse(out["theta"]), "status": out["status"]}))


def _timed(argv, env, cwd) -> tuple[float, str]:
    from _common import run_command

    wall, LAST_CPU_S[0], out = run_command(argv, env, cwd)
    return wall, out


#: CPU seconds (user + system) of the last :func:`_timed` command
LAST_CPU_S = [0.0]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one round, 60 steps")
    ap.add_argument("--peer", metavar="DIR", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.peer:
        return peer(args.peer)
    from _common import ROOT, emit, machine

    repeats = 1 if args.quick else 5
    steps = "60" if args.quick else "400"
    py = sys.executable
    cli = [py, "-m", "semidae.core.interfaces.cli"]
    tmp = Path(tempfile.mkdtemp(prefix="semidae-e2e-"))
    warm_cache = tmp / "cache"
    env = dict(os.environ, SEMIDAE_CACHE_DIR=str(warm_cache),
               PYTHONPATH=os.pathsep.join([str(ROOT), str(HERE), os.environ.get("PYTHONPATH", "")]))
    env.pop("PYTHONDONTWRITEBYTECODE", None)  # as installed: modules load from their bytecode
    names = {"train": ["r1.csv", "r2.csv", "r3.csv"], "validation": ["v.csv"]}
    for name, seed in zip(names["train"] + names["validation"], (101, 102, 103, 201)):
        _timed(cli + ["synth", "--effect", "lift_coefficient=failure", "--seed", str(seed), "--steps", steps,
                      "--channels", "A_deg", "--out", name], env, tmp)
    _timed(cli + ["synth", "--effect", "drag_coefficient=scale:1.05", "--seed", "7", "--steps", steps,
                  "--out", "rec.csv"], env, tmp)
    _timed(cli + ["synth", "--effect", "drag_coefficient=scale:1.05", "--seed", "107", "--steps", steps,
                  "--out", "hold.csv"], env, tmp)
    train_cmd = cli + ["train", *names["train"], "--val", *names["validation"], "--observe", "A_deg"]
    # the pretrained start the peer gets: the module our train pretrains (this run fills the caches)
    _timed(train_cmd + ["--out", "first"], env, tmp)
    os.environ["SEMIDAE_CACHE_DIR"] = str(warm_cache)
    from semidae.core.learning.training_run import neural_module
    from semidae.core.models.description import build_model, default_description

    nominal, _ = build_model(default_description())
    (low, high), = nominal.slot("lift_coefficient").input_ranges
    theta0 = neural_module("mlp", 5, nominal.modules["lift_coefficient"], low, high, 0).get_params()
    (tmp / "peer.json").write_text(json.dumps({**names, "theta0": theta0.tolist()}))
    peer_cmd = [py, str(Path(__file__).resolve()), "--peer", str(tmp)]
    # the peer gets the single-threaded BLAS our CLI sets for itself (fair on a shared machine)
    peer_env = dict(env, **{v: os.environ.get(v, "1") for v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS",
                                                                  "MKL_NUM_THREADS")})

    rows: dict[str, list[float]] = {"ours_warm": [], "ours_warm_minpack": [], "ours_cold": [], "peer": [],
                                    "diagnose_warm": []}
    cpu: dict[str, list[float]] = {k: [] for k in rows}
    loads, outs = [], {}

    def timed(row: str, argv, env_) -> str:
        wall, out = _timed(argv, env_, tmp)
        rows[row].append(wall)
        cpu[row].append(LAST_CPU_S[0])
        return out

    for k in range(repeats):
        loads.append(os.getloadavg()[0])
        timed("ours_warm", train_cmd + ["--out", f"warm{k}"], env)
        outs["peer"] = timed("peer", peer_cmd, peer_env)
        timed("ours_warm_minpack", train_cmd + ["--optimizer", "minpack", "--out", f"warm_minpack{k}"], env)
        cold = tmp / f"cold{k}"
        timed("ours_cold", train_cmd + ["--out", f"coldrun{k}"], dict(env, SEMIDAE_CACHE_DIR=str(cold)))
        shutil.rmtree(cold, ignore_errors=True)
        timed("diagnose_warm", cli + ["diagnose", "rec.csv", "--holdout", "hold.csv", "--quiet", "--out", f"diag{k}"],
              env)
    med = {k: statistics.median(v) for k, v in rows.items()}
    med_cpu = {k: statistics.median(v) for k, v in cpu.items()}
    hist = json.loads((tmp / "warm0" / "history.json").read_text())
    emit({
        "benchmark": "end_to_end",
        "issue": 14,
        "quick": args.quick,
        "steps": int(steps),
        "median_wall_s": med,
        "all_wall_s": rows,
        "train_warm_over_peer": med["ours_warm"] / med["peer"],
        "train_cold_over_peer": med["ours_cold"] / med["peer"],
        "train_warm_minpack_over_peer": med["ours_warm_minpack"] / med["peer"],
        "median_cpu_s": med_cpu,
        "train_warm_over_peer_cpu": med_cpu["ours_warm"] / med_cpu["peer"],
        "train_cold_over_peer_cpu": med_cpu["ours_cold"] / med_cpu["peer"],
        "train_warm_minpack_over_peer_cpu": med_cpu["ours_warm_minpack"] / med_cpu["peer"],
        "targets": {"train_warm_over_peer": "<= 1", "train_cold_over_peer": "<= 1.5", "diagnose_warm_s": "<= 3"},
        "ours_validation_rmse_deg": min(r["validation_rmse_deg"] for r in hist if r["validation_rmse_deg"] is not None),
        "ours_minpack_validation_rmse_deg": min(r["validation_rmse_deg"] for r in json.loads(
            (tmp / "warm_minpack0" / "history.json").read_text()) if r["validation_rmse_deg"] is not None),
        "peer_result": json.loads(outs["peer"].strip().splitlines()[-1]),
        "loadavg_1min": loads,
        "machine": machine(),
    })
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
