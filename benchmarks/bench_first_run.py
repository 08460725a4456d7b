"""The first run on a machine (issue 14): what the one-time cost is made of, and the compiler flags.

In a fresh, empty ``$SEMIDAE_CACHE_DIR``: building the paper's model (SymPy expressions), the
kernels (SymPy Jacobians + common sub-expressions, printed as NumPy), pretraining the 1–5–1
C_L module on the nominal law (as ``semidae train`` does), the C source (the same
expressions printed as C) and gcc, each timed apart. Then, per flag set (-O0, -O1, -O2, the
default -O2 last), the compile of the same source alone and the loop it gives: an RTRL pass over
3 × 400 steps with the 16 weights of the 1–5–1 module (what one training iteration costs), the
median of several runs. A flag pays when compile + (training's ~15 passes) × pass is smallest.

    python benchmarks/bench_first_run.py [--quick]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time

import numpy as np

from _common import emit, machine


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="60 steps, -O1 only, 2 runs")
    args = ap.parse_args(argv)
    os.environ["SEMIDAE_CACHE_DIR"] = tempfile.mkdtemp(prefix="semidae-first-run-")
    saved_flags = os.environ.pop("SEMIDAE_CFLAGS", None)
    t = time.perf_counter()
    from semidae.core.data.signals import random_steps
    from semidae.core.flayer import native
    from semidae.core.flayer.simulate import simulate
    from semidae.core.models.description import build_model, default_description
    from semidae.core.learning.training_run import neural_module
    from semidae.core.numerics.dae import DEG
    t_import = time.perf_counter() - t

    steps = 60 if args.quick else 400
    t = time.perf_counter()
    model, setup = build_model(default_description())
    t_build = time.perf_counter() - t
    t = time.perf_counter()
    (low, high), = model.slot("lift_coefficient").input_ranges
    model.modules["lift_coefficient"] = neural_module("mlp", 5, model.modules["lift_coefficient"], low, high, 0)
    t_pretrain = time.perf_counter() - t
    t = time.perf_counter()
    model._kernels_for(setup.form)
    t_kernels = time.perf_counter() - t
    t = time.perf_counter()
    native.source(model, setup.form)
    t_source = time.perf_counter() - t
    sel = model.select(modules=["lift_coefficient"])
    u = np.stack([random_steps(steps, seed=s) for s in (101, 102, 103)])[:, :, None] * DEG
    kw = dict(t0=setup.t0_s, h=setup.dt_s, stages=setup.stages, form=setup.form, backend="native")
    flags = ("-O1",) if args.quick else ("-O0", "-O1", "-Os", "-O2")
    runs = 2 if args.quick else 7
    rows = []
    try:
        for f in flags:
            os.environ["SEMIDAE_CFLAGS"] = f
            t = time.perf_counter()
            native.library(model, setup.form)
            t_compile = time.perf_counter() - t
            simulate(model, u, setup.y0, parameters=sel, **kw)
            times = []
            for _ in range(runs):
                t = time.perf_counter()
                simulate(model, u, setup.y0, parameters=sel, **kw)
                times.append(time.perf_counter() - t)
            rows.append({"flags": f, "compile_seconds": t_compile, "rtrl_pass_seconds": statistics.median(times),
                         "runs": times, "compile_plus_15_passes": t_compile + 15 * statistics.median(times)})
    finally:
        os.environ.pop("SEMIDAE_CFLAGS", None)
        if saved_flags is not None:
            os.environ["SEMIDAE_CFLAGS"] = saved_flags
    result = {"benchmark": "first_run", "issue": 14, "quick": args.quick, "steps": steps,
              "import_seconds": t_import, "model_build_seconds": t_build, "pretraining_seconds": t_pretrain,
              "kernel_generation_seconds": t_kernels, "c_source_seconds": t_source,
              "compilers": rows, "best": min(rows, key=lambda r: r["compile_plus_15_passes"])["flags"],
              "loadavg_1min": os.getloadavg()[0], "machine": machine()}
    emit(result)
    return result


if __name__ == "__main__":
    main()
