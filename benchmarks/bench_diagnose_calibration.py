"""Calibration of the mismatch test under coloured noise and spikes, and the effect suite on them.

1. **False alarms.** Null recordings (the nominal model is the truth; :func:`semidae.core.data.synth.synthesize`
   noise-free, then corrupted by :mod:`benchmarks._corrupt`), ``--recordings`` per condition (default 50),
   ``--steps`` steps (default 150, every channel), each diagnosed with ``noise_model="auto"`` (the default is ``white``, see README;
   ``robust="huber"``). Conditions: white noise, AR(1) noise with lag-1 correlation 0.3, 0.6 and 0.9 (SPEC.md's
   marginal σ), white noise with 1 % of the samples of every channel replaced by ±20 σ spikes. The mismatch
   test's nominal family level is 3 × 0.001 (:mod:`semidae.core.diagnose.detect`); a condition passes when its
   alarm count is within the binomial 99 % upper bound of n recordings at that level.
   The white-noise-only pipeline (``noise_model="white", robust="none"``) is run on the first
   ``--peer-recordings`` (default 10) of the same recordings, for comparison (the false-alarm rate it
   had before) and for the cost.
2. **Effects.** The cases of benchmarks/bench_diagnose.py with AR(1) ρ = 0.5 noise and 1 % ±20 σ spikes
   (recording and holdout), scored as there (detected_ok, ranked_ok, onset_ok, holdout_ok vs the noise-free
   truth in the diagnosis' noise units).
3. **Cost.** CPU seconds of the diagnosis with the noise model and robust loss against the white-noise-only
   pipeline, on the white-noise effect cases (``--cost-cases``) and the white null recordings.

Usage: python benchmarks/bench_diagnose_calibration.py [--quick] [--recordings N] [--steps N]
       [--peer-recordings N] [--no-null] [--no-effects] [--no-cost]
Prints a table on stderr and one JSON line on stdout.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
from scipy import stats

from _common import emit
from _corrupt import corrupt
import bench_diagnose as BD

from semidae.core.data.synth import synthesize
from semidae.core.diagnose.api import diagnose
from semidae.core.learning.train import DEFAULT_SIGMA

LEVEL = 3e-3  # family level of the mismatch test (three tests at 0.001, Bonferroni)
CONDITIONS = {"white": (0.0, 0.0), "ar1_0.3": (0.3, 0.0), "ar1_0.6": (0.6, 0.0), "ar1_0.9": (0.9, 0.0),
              "spikes_1pct": (0.0, 0.01)}
EFFECT_RHO, EFFECT_SPIKES = 0.5, 0.01
COST_CASES = ["lift_scale_0.97", "drag_onset_50", "bias_A_0.01", "two_lift_bias", "actuator_lag_0.3"]


def corrupted(rho: float, spikes: float, steps: int | None = None):
    """A ``make`` for :func:`bench_diagnose.run_case`: noise-free truth, then AR(1) noise and spikes."""
    def make(effects, seed, noise=1.0, channels=None, description=None):
        kw = {"steps": steps} if steps else {}
        _, truth, info = synthesize(effects, seed, noise=0.0, channels=channels, description=description, **kw)
        chans = [c for c in DEFAULT_SIGMA if c in truth and (channels is None or c in channels)]
        sig = {c: DEFAULT_SIGMA[c] * noise for c in chans}
        rec, _ = corrupt(truth, chans, sig, seed + 50021, rho, spikes, name=f"seed{seed}")
        return rec, truth, info
    return make


def binomial_bound(n: int, level: float, q: float = 0.99) -> int:
    """The q quantile of Binomial(n, level): more alarms than this happen with probability < 1 − q."""
    return int(stats.binom.ppf(q, n, level))


def null_runs(name: str, rho: float, spikes: float, n: int, steps: int, peer: int) -> dict:
    make = corrupted(rho, spikes, steps)
    alarms, peer_alarms, named, cpu, peer_cpu, outl, found = 0, 0, [], [], [], [], 0
    orders = []
    for k in range(n):
        seed = 1000 + k
        rec, _, _ = make([], seed)
        c0 = time.process_time()
        rep = diagnose([rec], [], noise_model="auto")
        cpu.append(time.process_time() - c0)
        alarms += bool(rep["mismatch_detected"])
        named += [e["effect"] for e in rep["explanation"]]
        outl.append(rep["noise"]["n_outliers"])
        orders.append(np.mean([v["order"] for v in rep["noise"]["channels"].values()]))
        if k < peer:
            c0 = time.process_time()
            rp = diagnose([rec], [], noise_model="white", robust="none")
            peer_cpu.append(time.process_time() - c0)
            peer_alarms += bool(rp["mismatch_detected"])
    bound = binomial_bound(n, LEVEL)
    row = {"condition": name, "rho": rho, "spike_fraction": spikes, "recordings": n, "steps": steps,
           "alarms": alarms, "rate": alarms / n, "bound_99": bound, "within_level": alarms <= bound,
           "named_as_physics": sorted(set(named)), "mean_outliers": float(np.mean(outl)),
           "injected_spikes": int(round(spikes * (steps + 1))) * len(DEFAULT_SIGMA), "mean_ar_order": float(np.mean(orders)),
           "cpu_s_median": float(np.median(cpu))}
    if peer:
        row.update(white_only_recordings=min(peer, n), white_only_alarms=peer_alarms,
                   white_only_cpu_s_median=float(np.median(peer_cpu)),
                   cpu_s_median_same_recordings=float(np.median(cpu[:peer])))
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="2 recordings per condition, 100 steps, one effect case, cost on the nulls only")
    ap.add_argument("--recordings", type=int, default=None)
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--peer-recordings", type=int, default=None)
    ap.add_argument("--no-null", action="store_true")
    ap.add_argument("--no-effects", action="store_true")
    ap.add_argument("--no-cost", action="store_true")
    a = ap.parse_args(argv)
    n = a.recordings or (2 if a.quick else 50)
    steps = a.steps or (100 if a.quick else 150)
    t0 = time.perf_counter()
    null = []
    peer = a.peer_recordings if a.peer_recordings is not None else (n if a.quick else 10)
    for name, (rho, spk) in ({} if a.no_null else CONDITIONS).items():
        row = null_runs(name, rho, spk, n, steps, peer)
        null.append(row)
        print(f"{name:12s} alarms {row['alarms']:3d}/{n} (99% bound {row['bound_99']}) white-only pipeline "
              f"{row.get('white_only_alarms', '-')}/{row.get('white_only_recordings', 0)}  outliers/rec {row['mean_outliers']:.1f} "
              f"(spikes {row['injected_spikes']})  mean AR order {row['mean_ar_order']:.2f}", file=sys.stderr,
              flush=True)
    effects = []
    if not a.no_effects:
        cases = BD.QUICK[1:2] if a.quick else [c[0] for c in BD.CASES]
        make = corrupted(EFFECT_RHO, EFFECT_SPIKES)
        for name, eff, kw in BD.CASES:
            if name in cases:
                try:
                    row = BD.run_case(name, eff, kw, make=make, noise_model="auto")
                except Exception as exc:  # a row of the table, not a crash
                    row = {"case": name, "effects": eff, "error": f"{type(exc).__name__}: {exc}"}
                effects.append(row)
                print(f"{name:22s} detected_ok {row.get('detected_ok')} ranked_ok {row.get('ranked_ok')} "
                      f"explanation {row.get('explanation')} holdout {row.get('holdout_rms_corrected', float('nan')):.2f}"
                      f" onset {row.get('onset_s')}", file=sys.stderr, flush=True)
    cost = None
    if not a.no_cost:
        ours, peer = [], []
        for name, eff, kw in BD.CASES:
            if name in ([] if a.quick else COST_CASES):
                ours.append(BD.run_case(name, eff, kw, noise_model="auto")["cpu_s"])
                peer.append(BD.run_case(name, eff, kw, noise_model="white", robust="none")["cpu_s"])
        w = next((r for r in null if r["condition"] == "white"), {})
        cost = {"effect_cases": [] if a.quick else COST_CASES, "cpu_s": ours, "white_only_cpu_s": peer,
                "effect_cpu_ratio": float(np.sum(ours) / np.sum(peer)) if peer else None,
                "null_cpu_ratio": (float(w["cpu_s_median_same_recordings"] / w["white_only_cpu_s_median"])
                                   if w.get("white_only_cpu_s_median") else None)}
        print(f"cost: effect cases {np.sum(ours):.1f} s vs white-only {np.sum(peer):.1f} s "
              f"(x{cost['effect_cpu_ratio'] or float('nan'):.2f}); null x{cost['null_cpu_ratio'] or float('nan'):.2f}", file=sys.stderr)
    ok = lambda k: [r.get(k) for r in effects if r.get(k) is not None]
    summary = {"level": LEVEL, "conditions_within_level": f"{sum(r['within_level'] for r in null)}/{len(null)}",
               "alarms": {r["condition"]: f"{r['alarms']}/{r['recordings']}" for r in null},
               "white_only_alarms": {r["condition"]: f"{r['white_only_alarms']}/{r['white_only_recordings']}" for r in null
                                     if "white_only_alarms" in r},
               **{f"effects_{k}": f"{sum(map(bool, ok(k)))}/{len(ok(k))}" for k in
                  ("detected_ok", "ranked_ok", "onset_ok", "holdout_ok")}}
    emit({"benchmark": "diagnose_calibration", "issue": 13, "quick": a.quick, "summary": summary, "null": null,
          "effects": effects, "cost": cost, "effect_noise": {"rho": EFFECT_RHO, "spike_fraction": EFFECT_SPIKES},
          "wall_s": time.perf_counter() - t0})
    return 0


if __name__ == "__main__":
    sys.exit(main())
