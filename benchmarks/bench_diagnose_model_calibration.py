"""False alarms of the model-file diagnosis under coloured noise and spikes (issue 13, item 4).

Null recordings of tests/support/heater.toml (the nominal file is the truth; 400 samples of
10 s, heater power in random steps held 30 samples, :mod:`semidae.core.data.model_truth` noise
free), corrupted by :mod:`benchmarks._corrupt`'s AR(1) noise of the file's declared σ with lag-1
correlation ρ, or white noise with 1 % of the samples replaced by ±20 σ spikes; ``--recordings``
per condition (default 50), each diagnosed by
:func:`semidae.core.diagnose.model_diagnosis.diagnose_model` with ``noise_model="auto"``,
``robust="huber"``. The mismatch test's nominal family level is 3 × 0.001; a
condition passes when its alarm count is within the binomial 99 % upper bound of n recordings at
that level. The white-noise-only pipeline (``noise_model="white", robust="none"``, what the
model-file diagnosis was before) runs on the first ``--peer-recordings`` (default 10).

**Parameter σ under coloured noise** (``--coverage``): null recordings with AR(1) noise of ρ
:data:`COVERAGE_RHO` (``--coverage-recordings``, default 20), the heat transfer coefficient h
calibrated as part of the nominal fit (``calibrate=("h",)``); z = (ĥ − h)/σ̂ with σ̂ the report's
``fit.calibrated_std``: the RMS of z (1 when σ̂ is right),
the share of |z| ≤ 2 (95 % when right; its binomial 99 % interval printed), with ``auto``
(the output-error correction for coloured residuals, :meth:`semidae.core.diagnose.model_fit.HypFit.std`)
and with ``white`` (the Fisher σ that assumes white residuals) on the same recordings.

**The choice between hypotheses under coloured noise** (``--selection``): the output-error
iteration of :func:`semidae.core.diagnose.model_diagnosis.output_error_selection` (the plain BIC
first, then the BIC on residuals prewhitened by the noise models of the selected correction's
residual, until the selection repeats) against its round 0 alone (the plain BIC, what there was
before), on the same recordings with AR(1) noise of ρ :data:`COVERAGE_RHO`,
``--selection-recordings`` seeds (default 20). (a) The heater with h = :data:`SELECTION_H` W/K
(nominal 2), diagnosed with ``auto`` and a holdout recording: the first hypothesis named, any
named after it (extra), h within 3σ, the holdout error. (b) Nulls with the selection forced
(``force_selection=True``: the choice made although no test rejects): a seed counts when any
hypothesis is accepted.

Usage: python benchmarks/bench_diagnose_model_calibration.py [--quick] [--recordings N]
       [--peer-recordings N] [--conditions NAME ...] [--coverage] [--coverage-recordings N] [--no-null]
       [--selection] [--selection-recordings N]
Prints a table on stderr and one JSON line on stdout.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from _common import ROOT, emit
from _corrupt import ar1_noise
from bench_diagnose_calibration import LEVEL, binomial_bound

from semidae.core.data.model_truth import random_steps, recording
from semidae.core.diagnose.model_diagnosis import diagnose_model
from semidae.core.models.model_builder import load_model

MODEL = ROOT / "tests" / "support" / "heater.toml"
#: name -> (AR(1) ρ, spike fraction)
CONDITIONS = {"white": (0.0, 0.0), "ar1_0.3": (0.3, 0.0), "ar1_0.7": (0.7, 0.0), "ar1_0.9": (0.9, 0.0),
              "spikes_1pct": (0.0, 0.01)}
#: ``--quick`` (the suite's smoke run: the plumbing): white noise, the strongest colour and spikes
QUICK_CONDITIONS = ("white", "ar1_0.9", "spikes_1pct")
STEPS, HOLD = 400, 30
#: lag-1 correlation of the AR(1) noise of the σ-coverage recordings (and of ``--selection``'s)
COVERAGE_RHO = 0.7
#: the heat transfer coefficient of ``--selection``'s effect truth (W/K; nominal 2)
SELECTION_H = 2.4


def null_recording(fm, rho: float, spikes: float, seed: int, truth=None):
    """A null recording of the heater with AR(1) noise (marginal σ the file's) and spikes
    (``truth``: another model file to record instead of the nominal)."""
    u = random_steps(fm, STEPS, seed, hold=HOLD)
    rec = recording(fm.spec if truth is None else truth, fm, u, seed, f"null{seed}", noise=0.0)
    rng = np.random.default_rng(seed + 90001)
    injected = 0
    for c, sigma in fm.sigma.items():
        x = rec.columns[c] + sigma * ar1_noise(len(rec.columns[c]), rho, rng)
        if spikes:
            k = rng.choice(len(x), size=int(round(spikes * len(x))), replace=False)
            x[k] += rng.choice([-1.0, 1.0], size=len(k)) * 20.0 * sigma
            injected += len(k)
        rec.columns[c] = x
    return rec, injected


def runs(fm, name: str, rho: float, spikes: float, n: int, peer: int) -> dict:
    alarms, peer_alarms, named, cpu, peer_cpu, outl, orders, lag1, injected = 0, 0, [], [], [], [], [], [], 0
    for k in range(n):
        rec, inj = null_recording(fm, rho, spikes, 3000 + k)
        injected += inj
        c0 = time.process_time()
        rep = diagnose_model(fm, [rec], noise_model="auto")
        cpu.append(time.process_time() - c0)
        alarms += bool(rep["mismatch_detected"])
        named += [e.get("id", "") for e in rep["explanation"]]
        outl.append(rep["noise"]["n_outliers"])
        ch = list(rep["noise"]["channels"].values())
        orders += [v["order"] for v in ch]
        lag1 += [v["lag1_correlation"] for v in ch]
        if k < peer:
            c0 = time.process_time()
            rp = diagnose_model(fm, [rec], noise_model="white", robust="none")
            peer_cpu.append(time.process_time() - c0)
            peer_alarms += bool(rp["mismatch_detected"])
    bound = binomial_bound(n, LEVEL)
    row = {"condition": name, "rho": rho, "spike_fraction": spikes, "recordings": n, "alarms": alarms,
           "rate": alarms / n, "bound_99": bound, "within_level": alarms <= bound, "named_as_physics": sorted(set(named)),
           "mean_outliers": float(np.mean(outl)), "injected_spikes_per_recording": injected / n,
           "mean_ar_order": float(np.mean(orders)), "mean_lag1_correlation": float(np.mean(lag1)),
           "cpu_s_median": float(np.median(cpu))}
    if peer:
        row.update(white_only_recordings=min(peer, n), white_only_alarms=peer_alarms,
                   white_only_cpu_s_median=float(np.median(peer_cpu)))
    return row


def coverage(fm, n: int) -> dict:
    """z of the calibrated h against its reported σ over ``n`` null recordings with AR(1) noise."""
    h_true = float(fm.spec.constants["h"].value)
    recs = [null_recording(fm, COVERAGE_RHO, 0.0, 4000 + k)[0] for k in range(n)]
    out = {}
    for mode in ("auto", "white"):
        z = []
        for rec in recs:
            rep = diagnose_model(fm, [rec], noise_model=mode, calibrate=("h",))
            sd = rep["fit"]["calibrated_std"]["h"]
            if sd:
                z.append((rep["fit"]["calibrated"]["h"] - h_true) / sd)
        z = np.asarray(z)
        inside = int(np.sum(np.abs(z) <= 2))
        lo, hi = stats_binom_interval(len(z)) if len(z) else (None, None)
        out[mode] = {"recordings": n, "with_sigma": len(z), "rms_z": float(np.sqrt(np.mean(z**2))) if len(z) else None,
                     "within_2_sigma": f"{inside}/{len(z)}", "coverage_2_sigma": inside / len(z) if len(z) else None,
                     "coverage_99pct_interval_if_calibrated": [lo, hi], "z": [round(float(v), 3) for v in z]}
    return {"truth": f"the nominal heater, h = {h_true:g} W/K calibrated (--calibrate h)", "rho": COVERAGE_RHO, **out}


class _PlainBIC:
    """Within the block, the output-error iteration stops at its round 0: the plain BIC's choice."""

    def __enter__(self):
        from semidae.core.diagnose import model_diagnosis

        self.saved, model_diagnosis.OE_ROUNDS = model_diagnosis.OE_ROUNDS, 0

    def __exit__(self, *exc):
        from semidae.core.diagnose import model_diagnosis

        model_diagnosis.OE_ROUNDS = self.saved


def _diagnosed(label: str, fm, rec, hold, **kw) -> dict:
    if label == "plain":
        with _PlainBIC():
            return diagnose_model(fm, [rec], [hold], noise_model="auto", **kw)
    return diagnose_model(fm, [rec], [hold], noise_model="auto", **kw)


def selection(fm, n: int) -> dict:
    """``--selection`` (module docstring): the effect truth and the forced selection on nulls."""
    from semidae.core.models import model_edit as me

    truth = me.set_constants(fm.spec, {"h": SELECTION_H})
    labels = ("iterated", "plain")
    effect = {lab: [] for lab in labels}
    for k in range(n):
        rec = null_recording(fm, COVERAGE_RHO, 0.0, 5000 + k, truth)[0]
        hold = null_recording(fm, COVERAGE_RHO, 0.0, 5500 + k, truth)[0]
        for lab in labels:
            rep = _diagnosed(lab, fm, rec, hold)
            named = [e["effect"] for e in rep["explanation"]]
            first = rep["explanation"][0] if rep["explanation"] else None
            p = first["parameters"].get("h") if first else None
            oe = rep["noise"]["output_error"]
            effect[lab].append({"detected": bool(rep["mismatch_detected"]), "named": named,
                                "h": None if p is None else p["value"], "h_std": None if p is None else p["std"],
                                "h_within_3_sigma": bool(p and p["std"] and abs(p["value"] - SELECTION_H) < 3 * p["std"]),
                                "holdout_corrected_sigma": (rep["fit"]["holdout_summary"] or {}).get("rms_noise_units_corrected"),
                                "rounds": None if oe is None else [r["selected"] for r in oe["rounds"]]})
    nulls = {lab: [] for lab in labels}
    for k in range(n):
        rec = null_recording(fm, COVERAGE_RHO, 0.0, 6000 + k)[0]
        hold = null_recording(fm, COVERAGE_RHO, 0.0, 6500 + k)[0]
        for lab in labels:
            rep = _diagnosed(lab, fm, rec, hold, force_selection=True)
            oe = rep["noise"]["output_error"]
            nulls[lab].append({"accepted": [e["effect"] for e in rep["explanation"]],
                               "rounds": None if oe is None else [r["selected"] for r in oe["rounds"]]})

    def summary(rows):
        hs = [r["holdout_corrected_sigma"] for r in rows if r["holdout_corrected_sigma"] is not None]
        return {"detected": f"{sum(r['detected'] for r in rows)}/{len(rows)}",
                "first_constant_h": f"{sum(bool(r['named']) and r['named'][0] == 'constant:h' for r in rows)}/{len(rows)}",
                "extra_hypotheses": f"{sum(len(r['named']) > 1 for r in rows)}/{len(rows)}",
                "h_within_3_sigma": f"{sum(r['h_within_3_sigma'] for r in rows)}/{len(rows)}",
                "holdout_corrected_median_sigma": float(np.median(hs)) if hs else None}

    return {"rho": COVERAGE_RHO, "effect_truth": f"h = {SELECTION_H} W/K (nominal 2)", "recordings": n,
            "effect": {lab: {**summary(rows), "runs": rows} for lab, rows in effect.items()},
            "null_forced_selection": {lab: {"accepted": f"{sum(bool(r['accepted']) for r in rows)}/{n}", "runs": rows}
                                      for lab, rows in nulls.items()}}


def stats_binom_interval(n: int, p: float = 0.9545, q: float = 0.99) -> tuple[int, int]:
    """The central ``q`` interval of Binomial(n, p): the count of |z| ≤ 2 a calibrated σ gives."""
    from scipy import stats

    return int(stats.binom.ppf((1 - q) / 2, n, p)), int(stats.binom.ppf(1 - (1 - q) / 2, n, p))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="1 recording of each of QUICK_CONDITIONS, the white-only pipeline on it too")
    ap.add_argument("--recordings", type=int, default=None)
    ap.add_argument("--peer-recordings", type=int, default=None)
    ap.add_argument("--conditions", nargs="*", choices=list(CONDITIONS))
    ap.add_argument("--coverage", action="store_true", help="the parameter σ under AR(1) noise (see above)")
    ap.add_argument("--coverage-recordings", type=int, default=20)
    ap.add_argument("--no-null", action="store_true")
    ap.add_argument("--selection", action="store_true", help="the choice between hypotheses under AR(1) noise (see above)")
    ap.add_argument("--selection-recordings", type=int, default=20)
    a = ap.parse_args(argv)
    n = a.recordings or (1 if a.quick else 50)
    peer = a.peer_recordings if a.peer_recordings is not None else min(n, 1 if a.quick else 10)
    fm = load_model(MODEL)
    t0 = time.perf_counter()
    rows = []
    wanted = a.conditions or (QUICK_CONDITIONS if a.quick else None)
    for name, (rho, spk) in CONDITIONS.items():
        if a.no_null or (wanted and name not in wanted):
            continue
        row = runs(fm, name, rho, spk, n, peer)
        rows.append(row)
        print(f"{name:12s} alarms {row['alarms']:3d}/{n} (99% bound {row['bound_99']}) white-only pipeline "
              f"{row.get('white_only_alarms', '-')}/{row.get('white_only_recordings', 0)}  outliers/rec "
              f"{row['mean_outliers']:.1f} (spikes {row['injected_spikes_per_recording']:.1f})  AR order "
              f"{row['mean_ar_order']:.2f}, lag-1 {row['mean_lag1_correlation']:.2f}  named {row['named_as_physics']}",
              file=sys.stderr, flush=True)
    cov = None
    if a.coverage:
        cov = coverage(fm, a.coverage_recordings)
        for mode in ("auto", "white"):
            c = cov[mode]
            print(f"coverage {mode:5s}: h with a σ {c['with_sigma']}/{c['recordings']}, RMS z "
                  f"{c['rms_z'] if c['rms_z'] is None else round(c['rms_z'], 2)}, |z| <= 2: {c['within_2_sigma']} "
                  f"(calibrated: {c['coverage_99pct_interval_if_calibrated']} of that many, 99 %)", file=sys.stderr)
    sel = None
    if a.selection:
        sel = selection(fm, 2 if a.quick else a.selection_recordings)
        for lab, d in sel["effect"].items():
            print(f"selection {lab:8s}, h = {SELECTION_H}: detected {d['detected']}, first constant:h "
                  f"{d['first_constant_h']}, extra hypotheses {d['extra_hypotheses']}, h within 3σ {d['h_within_3_sigma']}, "
                  f"median corrected holdout {d['holdout_corrected_median_sigma']}", file=sys.stderr)
        for lab, d in sel["null_forced_selection"].items():
            print(f"selection {lab:8s}, forced on nulls: a hypothesis accepted {d['accepted']}", file=sys.stderr)
    emit({"benchmark": "diagnose_model_calibration", "issue": 13, "model": "tests/support/heater.toml",
          "quick": a.quick, "level": LEVEL,
          "summary": {"conditions_within_level": f"{sum(r['within_level'] for r in rows)}/{len(rows)}",
                      "alarms": {r["condition"]: f"{r['alarms']}/{r['recordings']}" for r in rows},
                      "white_only_alarms": {r["condition"]: f"{r['white_only_alarms']}/{r['white_only_recordings']}"
                                            for r in rows if "white_only_alarms" in r}},
          "null": rows, "coverage": cov, "selection": sel, "wall_s": time.perf_counter() - t0})
    return 0


if __name__ == "__main__":
    sys.exit(main())
