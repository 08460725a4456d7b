"""Long and many recordings (issue 14): cost per sample against length, memory, and both cores.

Length: one reentry trajectory (the paper's model, C_L the 1–5–1 MLP pretrained on the nominal
law, compiled loop) of N = 400, 4,000, 40,000 and 100,000 samples over the paper's 80 s
(h = 80 s / N: the same flight recorded at a higher rate, since the model's flight does not go
on past it), random α steps held 1–5 s. Per N: seconds per sample of a plain simulation and of
an RTRL pass (16 sensitivities), wall and CPU of this process (CPU is what the loop costs;
wall adds whatever else the shared machine runs), Newton iterations per step (a smaller h needs fewer: the
predictor is closer) and the CPU cost per Newton iteration (the loop's cost with the step size
taken out), the share of the run that a call's fixed cost is (a 10-step call: consistent start,
checks, set-up), and the peak of Python-tracked memory (tracemalloc, NumPy arrays included) per
sample — flat when nothing grows like N². The same at one h for every N (h = 80 s / the longest
N; recordings 0.32 s … 80 s long), where the length is the only thing that changes.

Cores: a batch of 64 trajectories × 400 steps (h = 0.2 s, seeds 1–64) in one call, plain and
RTRL, with ``SEMIDAE_THREADS=1`` and ``=2`` interleaved (the batch split into two blocks run by
two threads, :mod:`semidae.core.flayer.native`); the speed-up is the ratio of medians, and the
results of both are compared (trajectories are independent: they must agree bit for bit). The
1-minute load average is printed beside each round (the machine is shared), and the work split
of a 2-thread run: each thread's trajectories, Newton iterations, CPU and wall seconds, with
the speed-up that split allows on a quiet machine (one-thread CPU over the busier thread's CPU).

Paging: the long end's extra cost was the kernel's, not the loop's — a 100,000-sample RTRL pass
writes ~90 MB of fresh memory, which NumPy advises into 2 MiB huge pages, and a fresh huge page
cost 2-4 ms of system time here (:mod:`semidae.core.common.buffers`). ``paging`` runs fresh
processes alternately with NumPy's advice ("advised", as before) and with the simulation's
outputs in ordinary pages ("withdrawn", now); each warms up with a plain pass and then times
``--paging-passes`` RTRL passes at h = 0.8 ms, each pass's result alive while the next runs (as in
the curve's medians and a training loop's trial against its current point): CPU (user + system)
and system µs per sample per pass, and the median of each process's passes.

    python benchmarks/bench_scaling.py [--quick] [--cores-only] [--paging-only] [--rounds K]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time
import tracemalloc

import numpy as np

from _common import emit, machine

from semidae.core.data.signals import random_steps
from semidae.core.flayer import native
from semidae.core.flayer.simulate import simulate
from semidae.core.learning.training_run import neural_module
from semidae.core.models.description import build_model, default_description
from semidae.core.numerics.dae import DEG

SPAN_S = 80.0


def _model():
    model, setup = build_model(default_description())
    (low, high), = model.slot("lift_coefficient").input_ranges
    model.modules["lift_coefficient"] = neural_module("mlp", 5, model.modules["lift_coefficient"], low, high, 0)
    return model, setup, model.select(modules=["lift_coefficient"])


def _median_run(fn, repeats):
    """(median wall s, median CPU s of this process, wall runs, last result)."""
    times, cpu, out = [], [], None
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        out = fn()
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return statistics.median(times), statistics.median(cpu), times, out


def fixed_call_cpu(model, setup, repeats: int = 200) -> float:
    """CPU seconds of a 10-step simulation at the paper's h: what a call costs besides its steps
    (the consistent start, argument checks, the loop's set-up); the median over ``repeats`` calls
    (a shared machine's other jobs inflate some of them)."""
    alpha = random_steps(10, seed=1)[None, :, None] * DEG
    kw = dict(t0=setup.t0_s, h=setup.dt_s, stages=setup.stages, form=setup.form)
    simulate(model, alpha, setup.y0, **kw)
    runs = []
    for _ in range(repeats):
        c = time.process_time()
        simulate(model, alpha, setup.y0, **kw)
        runs.append(time.process_time() - c)
    return statistics.median(runs)


def length_curve(model, setup, sel, lengths, repeats, h_fixed: float | None = None) -> list[dict]:
    """Per N: the costs above; per Newton iteration too (a larger h needs more iterations per
    step, so that column is the loop's cost with the step size taken out), and the share of a
    run that the fixed cost of a call is (``fixed_call_share``). With ``h_fixed`` every N uses
    that h (the recording is N·h long: the first N samples of the longest one), so the length
    is the only thing that changes."""
    fixed_cpu = fixed_call_cpu(model, setup)
    rows = []
    for N in lengths:
        h = SPAN_S / N if h_fixed is None else h_fixed
        alpha = random_steps(N, seed=1, dt_s=h)[None, :, None] * DEG
        kw = dict(t0=setup.t0_s, h=h, stages=setup.stages, form=setup.form)
        plain = lambda: simulate(model, alpha, setup.y0, **kw)  # noqa: E731
        rtrl = lambda: simulate(model, alpha, setup.y0, parameters=sel, **kw)  # noqa: E731
        plain()  # warm (library load, pools)
        # short records are run more often (~40,000 samples per point): a 2 ms run's median of
        # three is at the mercy of the machine's other jobs
        runs = max(repeats, min(100, 40000 // N)) if repeats > 1 else repeats
        t_plain, cpu_plain, runs_plain, tr = _median_run(plain, runs)
        t_rtrl, cpu_rtrl, runs_rtrl, _ = _median_run(rtrl, runs)
        peaks = {}
        for name, fn in (("plain", plain), ("rtrl", rtrl)):
            tracemalloc.start()
            fn()
            peaks[name] = tracemalloc.get_traced_memory()[1]
            tracemalloc.stop()
        c = tr.counters
        its = c["newton_iterations"] / N
        rows.append({"samples": N + 1, "h_s": h, "backend": c.get("backend"),
                     "plain_seconds": t_plain, "rtrl_seconds": t_rtrl,
                     "plain_us_per_sample": 1e6 * t_plain / (N + 1), "rtrl_us_per_sample": 1e6 * t_rtrl / (N + 1),
                     "plain_cpu_us_per_sample": 1e6 * cpu_plain / (N + 1),
                     "rtrl_cpu_us_per_sample": 1e6 * cpu_rtrl / (N + 1),
                     "newton_iterations_per_step": its,
                     "plain_cpu_us_per_newton_iteration": 1e6 * cpu_plain / (N * its),
                     "rtrl_cpu_us_per_newton_iteration": 1e6 * cpu_rtrl / (N * its),
                     "peak_bytes_per_sample": {k: v / (N + 1) for k, v in peaks.items()},
                     "plain_runs": runs_plain, "rtrl_runs": runs_rtrl})
    base = rows[0]
    for r in rows:
        r["fixed_call_share"] = fixed_cpu / (r["plain_cpu_us_per_sample"] * 1e-6 * r["samples"])
        for k in ("plain_us_per_sample", "rtrl_us_per_sample", "plain_cpu_us_per_sample", "rtrl_cpu_us_per_sample"):
            r[k.replace("us_per_sample", "per_sample_vs_400")] = r[k] / base[k]
    return rows


def cores(model, setup, sel, batch, steps, rounds) -> dict:
    """1 and 2 threads alternated (the order swapped every round), per kind of pass: medians,
    the per-round ratios, the load beside each round, and the work split of the 2-thread runs
    (per thread: trajectories, Newton iterations, that thread's CPU seconds and its wall
    seconds, from :func:`semidae.core.flayer.native.work_split`). ``cpu_bound_speedup`` is, per
    round, the one-thread CPU time over the busier thread's CPU time in the 2-thread run (median
    over rounds): the speed-up the split allows when each thread has a core to itself (a quiet
    machine); on a loaded machine thread CPU times are inflated too (shared caches)."""
    alpha = np.stack([random_steps(steps, seed=s) for s in range(1, batch + 1)])[:, :, None] * DEG
    kw = dict(t0=setup.t0_s, h=setup.dt_s, stages=setup.stages, form=setup.form)
    out = {}
    native.measure_thread_cpu()  # each thread's CPU seconds in work_split()
    saved = os.environ.get("SEMIDAE_THREADS")
    try:
        for name, params in (("plain", None), ("rtrl", sel)):
            times = {1: [], 2: []}
            cpu_one, splits, results, loads = [], [], {}, []
            os.environ["SEMIDAE_THREADS"] = "2"
            simulate(model, alpha, setup.y0, parameters=params, **kw)   # warm: the thread pool starts
            for r in range(rounds):
                loads.append(os.getloadavg()[0])
                for k in ((1, 2) if r % 2 == 0 else (2, 1)):
                    os.environ["SEMIDAE_THREADS"] = str(k)
                    t = time.perf_counter()
                    results[k] = simulate(model, alpha, setup.y0, parameters=params, **kw)
                    times[k].append(time.perf_counter() - t)
                    split = native.work_split()
                    if k == 1:
                        cpu_one.append(sum(b["cpu_seconds"] for b in split))
                    else:
                        splits.append(split)
            same = bool(np.array_equal(results[1].y, results[2].y)
                        and (params is None or np.array_equal(results[1].dy_dp, results[2].dy_dp)))
            m1, m2 = statistics.median(times[1]), statistics.median(times[2])
            bound = [c1 / max(b["cpu_seconds"] for b in sp) for c1, sp in zip(cpu_one, splits)]
            out[name] = {"one_thread_seconds": m1, "two_threads_seconds": m2, "speedup": m1 / m2,
                         "speedup_per_round": [a / b for a, b in zip(times[1], times[2])],
                         "identical_results": same, "loadavg_1min": loads,
                         "one_thread_cpu_seconds": statistics.median(cpu_one) if cpu_one else None,
                         "two_thread_split": splits[len(splits) // 2] if splits else None,
                         "cpu_bound_speedup": statistics.median(bound) if bound else None,
                         "cpu_bound_speedup_per_round": bound}
    finally:
        if saved is None:
            os.environ.pop("SEMIDAE_THREADS", None)
        else:
            os.environ["SEMIDAE_THREADS"] = saved
    return out


def paging_pass(samples: int, passes: int, advised: bool) -> dict:
    """In this (fresh) process: ``passes`` RTRL passes of ``samples`` steps at the fixed h, after a
    plain warm-up; per pass CPU and system µs per sample (``advised``: NumPy's huge-page advice
    kept on the outputs, as before :mod:`semidae.core.common.buffers`)."""
    from semidae.core.common import buffers

    if advised:
        buffers._MADVISE[:] = [None]  # output_array is then np.empty: NumPy's advice stays
    model, setup, sel = _model()
    h = SPAN_S / 100000
    alpha = random_steps(samples, seed=1, dt_s=h)[None, :, None] * DEG
    kw = dict(t0=setup.t0_s, h=h, stages=setup.stages, form=setup.form)
    simulate(model, alpha, setup.y0, **kw)
    out, cpu, sys_ = None, [], []
    for _ in range(passes):
        r0 = resource.getrusage(resource.RUSAGE_SELF)
        out = simulate(model, alpha, setup.y0, parameters=sel, **kw)  # noqa: F841 - alive during the next
        r1 = resource.getrusage(resource.RUSAGE_SELF)
        cpu.append(1e6 * (r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime) / (samples + 1))
        sys_.append(1e6 * (r1.ru_stime - r0.ru_stime) / (samples + 1))
    return {"cpu_us_per_sample": cpu, "system_us_per_sample": sys_, "median": statistics.median(cpu)}


def paging(samples: int, passes: int, rounds: int) -> dict:
    """Fresh processes, "advised" and "withdrawn" alternated (the order swapped every round):
    per side the processes' medians, their median, and the load beside each round."""
    sides = {"advised": [], "withdrawn": []}
    loads = []
    for r in range(rounds):
        loads.append(os.getloadavg()[0])
        for side in (("advised", "withdrawn") if r % 2 == 0 else ("withdrawn", "advised")):
            cmd = [sys.executable, __file__, "--paging-child", side, "--paging-samples", str(samples),
                   "--paging-passes", str(passes)]
            done = subprocess.run(cmd, capture_output=True, text=True, check=True)
            sides[side].append(json.loads(done.stdout.strip().splitlines()[-1]))
    out = {side: {"median_cpu_us_per_sample": statistics.median(p["median"] for p in runs), "processes": runs}
           for side, runs in sides.items()}
    out.update(samples=samples + 1, passes=passes, loadavg_1min=loads,
               withdrawn_over_advised=out["withdrawn"]["median_cpu_us_per_sample"]
               / out["advised"]["median_cpu_us_per_sample"])
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="400 and 4,000 samples, a batch of 8, one round")
    ap.add_argument("--cores-only", action="store_true", help="only the 1-vs-2-thread batch (no length curve)")
    ap.add_argument("--rounds", type=int, default=None, help="rounds of the 1/2-thread alternation (default 9)")
    ap.add_argument("--paging-only", action="store_true", help="only the advised/withdrawn paging comparison")
    ap.add_argument("--paging-rounds", type=int, default=None, help="process pairs of the paging comparison (default 5; 0: none)")
    ap.add_argument("--paging-samples", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--paging-passes", type=int, default=3, help=argparse.SUPPRESS)
    ap.add_argument("--paging-child", choices=("advised", "withdrawn"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    quick = args.quick
    if args.paging_child:
        res = paging_pass(args.paging_samples, args.paging_passes, args.paging_child == "advised")
        print(json.dumps(res))
        return res
    only = args.cores_only or args.paging_only
    model, setup, sel = _model()
    lengths = (400, 4000) if quick else (400, 4000, 40000, 100000)
    curve = [] if only else length_curve(model, setup, sel, lengths, 1 if quick else 5)
    fixed_h = SPAN_S / lengths[-1]
    curve_h = [] if only else length_curve(model, setup, sel, lengths, 1 if quick else 5, fixed_h)
    rounds = args.rounds or (1 if quick else 9)
    batch = {} if args.paging_only else cores(model, setup, sel, 8 if quick else 64, 60 if quick else 400, rounds)
    paging_rounds = args.paging_rounds if args.paging_rounds is not None else (1 if quick else 5)
    pages = None if args.cores_only or paging_rounds == 0 else paging(
        args.paging_samples or (40000 if quick else 100000), 1 if quick else args.paging_passes, paging_rounds)
    result = {
        "benchmark": "scaling",
        "issue": 14,
        "quick": quick,
        "compiled": native.available(),
        "length_curve": curve,
        "fixed_h_curve": {"h_s": fixed_h, "rows": curve_h,
                          "per_sample_spread": {k: max(r[k] for r in curve_h) / min(r[k] for r in curve_h)
                                                for k in ("plain_cpu_us_per_sample", "rtrl_cpu_us_per_sample",
                                                          "plain_us_per_sample", "rtrl_us_per_sample")}
                          if curve_h else None},
        "per_sample_spread": {k: max(r[k] for r in curve) / min(r[k] for r in curve)
                              for k in ("plain_us_per_sample", "rtrl_us_per_sample", "plain_cpu_us_per_sample",
                                        "rtrl_cpu_us_per_sample", "plain_cpu_us_per_newton_iteration",
                                        "rtrl_cpu_us_per_newton_iteration")} if curve else None,
        "cores": batch,
        "paging": pages,
        "targets": {"per_sample_spread": "<= 1.2", "cores.*.speedup": ">= 1.7 (batch of 64, 2 cores)"},
        "usable_cores": native.threads() if "SEMIDAE_THREADS" not in os.environ else None,
        "machine": machine(),
    }
    emit(result)
    return result


if __name__ == "__main__":
    main()
