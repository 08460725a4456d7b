"""Calibration of the mismatch test under coloured noise and spikes, and the effect suite on them.

1. **False alarms.** Null recordings (the nominal model is the truth; :func:`semidae.core.data.synth.synthesize`
   noise-free, then corrupted by :mod:`benchmarks._corrupt`), ``--recordings`` per condition (default 50),
   ``--steps`` steps (default 150, every channel), each diagnosed with ``noise_model="auto"`` (the default;
   ``robust="huber"``). Conditions: white noise, AR(1) noise with lag-1 correlation 0.3, 0.6, 0.7 and 0.9 (SPEC.md's
   marginal σ), white noise with 1 % of the samples of every channel replaced by ±20 σ spikes; lost and slow
   samples (:func:`semidae.core.data.synth.lose_samples`): 5 % of every channel's cells missing with H at one
   fifth of the rate, 10 % missing, and H, V, ξ, λ at one fifth of the rate. The mismatch
   test's nominal family level is 3 × 0.001 (:mod:`semidae.core.diagnose.detect`); a condition passes when its
   alarm count is within the binomial 99 % upper bound of n recordings at that level.
   The white-noise-only pipeline (``noise_model="white", robust="none"``) is run on the first
   ``--peer-recordings`` (default 10) of the same recordings, for comparison (the false-alarm rate it
   had before) and for the cost.
2. **Effects.** The cases of benchmarks/bench_diagnose.py under ``--effect-condition`` (recording and
   holdout): ``coloured`` AR(1) ρ = 0.5 noise and 1 % ±20 σ spikes (default); ``gaps`` white noise, 5 % of
   the cells lost and H at one fifth of the rate; ``telemetry`` all of it at the issue's levels (ρ = 0.5,
   1 % spikes, 10 % lost, H, V, ξ, λ at one fifth). Scored as there (detected_ok, ranked_ok, onset_ok,
   holdout_ok vs the noise-free truth in the diagnosis' noise units).
3. **Cost.** CPU seconds of the diagnosis with the noise model and robust loss against the white-noise-only
   pipeline, on the white-noise effect cases (:data:`COST_CASES`) and the white null recordings. The
   two pipelines alternate on each case (auto first on odd cases, white first on even ones, so a drift
   of the machine's speed falls on both), after one white-only diagnosis that is not counted (the
   imports and caches both pipelines share go to neither; what only the noise model needs is
   counted). The benchmark itself imports scipy.stats (the binomial bound) only for the null
   runs, so with ``--no-null --no-effects`` a pipeline pays for what it imports.
   ``cost.load_avg`` holds the 1-minute load before and after.

Usage: python benchmarks/bench_diagnose_calibration.py [--quick] [--recordings N] [--steps N]
       [--peer-recordings N] [--conditions NAME ...] [--effect-condition coloured|gaps|telemetry]
       [--no-null] [--no-effects] [--no-cost]
Prints a table on stderr and one JSON line on stdout.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

from _common import emit
from _corrupt import corrupt
import bench_diagnose as BD

from semidae.core.data.synth import lose_samples, synthesize
from semidae.core.diagnose.api import diagnose
from semidae.core.learning.train import DEFAULT_SIGMA

LEVEL = 3e-3  # family level of the mismatch test (three tests at 0.001, Bonferroni)
SLOW_H = {"H_m": 5}
SLOW_4 = {"H_m": 5, "V_mps": 5, "xi_deg": 5, "lambda_deg": 5}
#: name -> (AR(1) ρ, spike fraction, lost fraction, slow channels {column: rate divisor})
CONDITIONS = {"white": (0.0, 0.0, 0.0, {}), "ar1_0.3": (0.3, 0.0, 0.0, {}), "ar1_0.6": (0.6, 0.0, 0.0, {}),
              "ar1_0.7": (0.7, 0.0, 0.0, {}), "ar1_0.9": (0.9, 0.0, 0.0, {}), "spikes_1pct": (0.0, 0.01, 0.0, {}),
              "lost_5pct_slow_H": (0.0, 0.0, 0.05, SLOW_H), "lost_10pct": (0.0, 0.0, 0.10, {}),
              "slow_H_V_xi_lambda": (0.0, 0.0, 0.0, SLOW_4)}
EFFECT_CONDITIONS = {"coloured": (0.5, 0.01, 0.0, {}), "gaps": (0.0, 0.0, 0.05, SLOW_H),
                     "telemetry": (0.5, 0.01, 0.10, SLOW_4)}
EFFECT_RHO, EFFECT_SPIKES = EFFECT_CONDITIONS["coloured"][:2]
COST_CASES = ["lift_scale_0.97", "drag_onset_50", "bias_A_0.01", "two_lift_bias", "actuator_lag_0.3"]


def corrupted(rho: float, spikes: float, steps: int | None = None, lost: float = 0.0, slow: dict | None = None):
    """A ``make`` for :func:`bench_diagnose.run_case`: noise-free truth, then AR(1) noise, spikes, and
    lost and slow samples."""
    def make(effects, seed, noise=1.0, channels=None, description=None):
        kw = {"steps": steps} if steps else {}
        _, truth, info = synthesize(effects, seed, noise=0.0, channels=channels, description=description, **kw)
        chans = [c for c in DEFAULT_SIGMA if c in truth and (channels is None or c in channels)]
        sig = {c: DEFAULT_SIGMA[c] * noise for c in chans}
        rec, _ = corrupt(truth, chans, sig, seed + 50021, rho, spikes, name=f"seed{seed}")
        if lost or slow:
            rec.columns = lose_samples(rec.columns, chans, lost, {c: k for c, k in (slow or {}).items() if c in chans},
                                       seed + 70001)
        return rec, truth, info
    return make


def binomial_bound(n: int, level: float, q: float = 0.99) -> int:
    """The q quantile of Binomial(n, level): more alarms than this happen with probability < 1 − q."""
    from scipy import stats  # here, not at the top: the cost section runs without scipy.stats imported

    return int(stats.binom.ppf(q, n, level))


def null_runs(name: str, rho: float, spikes: float, n: int, steps: int, peer: int, lost: float = 0.0,
              slow: dict | None = None) -> dict:
    make = corrupted(rho, spikes, steps, lost, slow)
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
    row = {"condition": name, "rho": rho, "spike_fraction": spikes, "lost_fraction": lost, "slow": dict(slow or {}),
           "recordings": n, "steps": steps,
           "alarms": alarms, "rate": alarms / n, "bound_99": bound, "within_level": alarms <= bound,
           "named_as_physics": sorted(set(named)), "mean_outliers": float(np.mean(outl)),
           "injected_spikes": int(round(spikes * (steps + 1))) * len(DEFAULT_SIGMA), "mean_ar_order": float(np.mean(orders)),
           "cpu_s_median": float(np.median(cpu))}
    if peer:
        row.update(white_only_recordings=min(peer, n), white_only_alarms=peer_alarms,
                   white_only_cpu_s_median=float(np.median(peer_cpu)),
                   cpu_s_median_same_recordings=float(np.median(cpu[:peer])))
    return row


def cost_runs(cases: list[str]) -> dict:
    """CPU seconds of each cost case with ``auto``/``huber`` and with ``white``/``none``, alternating."""
    load0 = os.getloadavg()[0]
    if cases:  # not counted: what both pipelines load on a first diagnosis
        name, eff, kw = next(c for c in BD.CASES if c[0] == cases[0])
        BD.run_case(name, eff, kw, noise_model="white", robust="none")
    ours, peer = [], []
    for j, (name, eff, kw) in enumerate(c for c in BD.CASES if c[0] in cases):
        pair = [("auto", {"noise_model": "auto"}), ("white", {"noise_model": "white", "robust": "none"})]
        for label, kwargs in (pair if j % 2 == 0 else pair[::-1]):
            (ours if label == "auto" else peer).append(BD.run_case(name, eff, kw, **kwargs)["cpu_s"])
    return {"effect_cases": cases, "cpu_s": ours, "white_only_cpu_s": peer,
            "load_avg": [load0, os.getloadavg()[0]]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="2 recordings per condition, 100 steps, one effect case, cost on the nulls only")
    ap.add_argument("--recordings", type=int, default=None)
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--peer-recordings", type=int, default=None)
    ap.add_argument("--conditions", nargs="*", choices=list(CONDITIONS), help="null conditions to run (default all)")
    ap.add_argument("--effect-condition", choices=list(EFFECT_CONDITIONS), default="coloured")
    ap.add_argument("--no-null", action="store_true")
    ap.add_argument("--no-effects", action="store_true")
    ap.add_argument("--no-cost", action="store_true")
    a = ap.parse_args(argv)
    n = a.recordings or (2 if a.quick else 50)
    steps = a.steps or (100 if a.quick else 150)
    t0 = time.perf_counter()
    null = []
    peer = a.peer_recordings if a.peer_recordings is not None else (n if a.quick else 10)
    chosen = {k: v for k, v in CONDITIONS.items() if not a.conditions or k in a.conditions}
    for name, (rho, spk, lost, slow) in ({} if a.no_null else chosen).items():
        row = null_runs(name, rho, spk, n, steps, peer, lost, slow)
        null.append(row)
        print(f"{name:12s} alarms {row['alarms']:3d}/{n} (99% bound {row['bound_99']}) white-only pipeline "
              f"{row.get('white_only_alarms', '-')}/{row.get('white_only_recordings', 0)}  outliers/rec {row['mean_outliers']:.1f} "
              f"(spikes {row['injected_spikes']})  mean AR order {row['mean_ar_order']:.2f}", file=sys.stderr,
              flush=True)
    effects = []
    if not a.no_effects:
        cases = BD.QUICK[1:2] if a.quick else [c[0] for c in BD.CASES]
        rho, spk, lost, slow = EFFECT_CONDITIONS[a.effect_condition]
        make = corrupted(rho, spk, None, lost, slow)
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
        cost = cost_runs([] if a.quick else COST_CASES)
        w = next((r for r in null if r["condition"] == "white"), {})
        ours, peer = cost["cpu_s"], cost["white_only_cpu_s"]
        cost.update({"effect_cpu_ratio": float(np.sum(ours) / np.sum(peer)) if peer else None,
                     "null_cpu_ratio": (float(w["cpu_s_median_same_recordings"] / w["white_only_cpu_s_median"])
                                        if w.get("white_only_cpu_s_median") else None)})
        print(f"cost: effect cases {np.sum(ours):.2f} s vs white-only {np.sum(peer):.2f} s "
              f"(x{cost['effect_cpu_ratio'] or float('nan'):.2f}); null x{cost['null_cpu_ratio'] or float('nan'):.2f}", file=sys.stderr)
    ok = lambda k: [r.get(k) for r in effects if r.get(k) is not None]
    summary = {"level": LEVEL, "conditions_within_level": f"{sum(r['within_level'] for r in null)}/{len(null)}",
               "alarms": {r["condition"]: f"{r['alarms']}/{r['recordings']}" for r in null},
               "white_only_alarms": {r["condition"]: f"{r['white_only_alarms']}/{r['white_only_recordings']}" for r in null
                                     if "white_only_alarms" in r},
               **{f"effects_{k}": f"{sum(map(bool, ok(k)))}/{len(ok(k))}" for k in
                  ("detected_ok", "ranked_ok", "onset_ok", "holdout_ok")}}
    emit({"benchmark": "diagnose_calibration", "issue": 13, "quick": a.quick, "summary": summary, "null": null,
          "effects": effects, "cost": cost,
          "effect_noise": dict(zip(("condition", "rho", "spike_fraction", "lost_fraction", "slow"),
                                   (a.effect_condition, *EFFECT_CONDITIONS[a.effect_condition]))),
          "wall_s": time.perf_counter() - t0})
    return 0


if __name__ == "__main__":
    sys.exit(main())
