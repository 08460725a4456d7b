"""Diagnosis benchmark: concealed effects -> diagnose -> score table (JSON on stdout).

Cases: a null case (three seeds), every library effect at two magnitudes, onsets, two effects at
once, only V, A and β recorded, and 3x the default noise. For each case a training recording
(seed s) and a holdout (seed s + 100, same effects) are synthesised (:mod:`semidae.core.data.synth`).

Scores per case:
  detected_ok   mismatch_detected equals "the truth has an effect"
  ranked_ok     the ids of the explanation (best first, as many as the truth has) equal the truth's
                ids; an exactly confounded pair (ρ0 scale vs aero_force_scale) counts when the
                report flags it ambiguous and lists the truth among the two
  onset_ok      |onset_s − truth| <= 3 s (when the truth has one)
  holdout_ok    corrected holdout RMS over channels vs the noise-free truth <= 1 σ, or >= 5x
                better than the nominal model's
Usage: python benchmarks/bench_diagnose.py [--quick] [--only NAME ...]
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from _common import emit

from semidae.core.models.description import default_description
from semidae.core.diagnose.api import diagnose
from semidae.core.data.synth import synthesize

NOROT = default_description().model_copy(update={"physics": default_description().physics.model_copy(
    update={"earth_rotation": False})})

CASES = [
    # name, effects, kwargs
    ("null_s1", [], {"seed": 1}),
    ("null_s2", [], {"seed": 2}),
    ("null_s3", [], {"seed": 3}),
    ("lift_scale_0.97", ["lift_coefficient=scale:0.97"], {}),
    ("lift_failure", ["lift_coefficient=failure"], {}),
    ("drag_scale_1.1", ["drag_coefficient=scale:1.1"], {}),
    ("drag_scale_0.98", ["drag_coefficient=scale:0.98"], {}),
    ("density_Hs_7800", ["atmosphere_density=scale_height:7800"], {}),
    ("density_Hs_7150", ["atmosphere_density=scale_height:7150"], {}),
    ("density_rho0_1.1", ["atmosphere_density=rho0:1.1"], {}),
    ("gravity_j2", ["gravity_j2"], {}),
    ("gravity_j2_half", ["gravity_j2=J2:5.4e-4"], {}),
    ("earth_rotation", ["earth_rotation"], {"description": NOROT}),
    ("earth_rotation_half", ["earth_rotation=scale:0.5"], {"description": NOROT}),
    ("actuator_lag_0.3", ["actuator_lag=time_constant_s:0.3"], {}),
    ("actuator_lag_0.8", ["actuator_lag=time_constant_s:0.8"], {}),
    ("bias_A_0.01", ["sensor_bias=A_deg:0.01"], {}),
    ("bias_V_0.5", ["sensor_bias=V_mps:0.5"], {}),
    ("aero_0.95", ["aero_force_scale=0.95"], {}),
    ("aero_1.02", ["aero_force_scale=1.02"], {}),
    ("lift_onset_30", ["lift_coefficient=scale:0.9@onset_s=30"], {}),
    ("drag_onset_50", ["drag_coefficient=scale:1.1@onset_s=50"], {}),
    ("two_lift_bias", ["lift_coefficient=scale:0.95", "sensor_bias=A_deg:0.01"], {}),
    ("two_drag_j2", ["drag_coefficient=scale:1.1", "gravity_j2"], {}),
    ("partial_VAbeta_lift", ["lift_coefficient=scale:0.95"], {"channels": ["V_mps", "A_deg", "beta_deg"]}),
    ("noise3_drag", ["drag_coefficient=scale:1.05"], {"noise": 3.0}),
    ("noise3_null", [], {"noise": 3.0, "seed": 4}),
]
QUICK = ["null_s1", "lift_scale_0.97", "lift_onset_30", "partial_VAbeta_lift", "two_lift_bias"]
CONFOUNDED = {("atmosphere_density", "aero_force_scale")}


def run_case(name: str, effects: list[str], kw: dict, make=synthesize, **diagnose_kw) -> dict:
    """One case: ``make(effects, seed, noise=, channels=, description=)`` -> (recording, truth, info)
    (default :func:`synthesize`; the calibration benchmark passes a corrupting one), then diagnose."""
    seed = kw.get("seed", 11)
    args = {"noise": kw.get("noise", 1.0), "channels": kw.get("channels"), "description": kw.get("description")}
    rec, truth, info = make(effects, seed, **args)
    hold, htruth, _ = make(effects, seed + 100, **args)
    t0 = time.perf_counter()
    c0 = time.process_time()
    rep = diagnose([rec], [hold], kw.get("description"), truths=[truth], holdout_truths=[htruth], **diagnose_kw)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    true_ids = sorted(set(info["ids"]))
    got = [e["effect"] for e in rep["explanation"]]
    ranked = sorted(set(got[: len(true_ids)])) == true_ids if true_ids else not got
    if not ranked and rep.get("ambiguous") and len(true_ids) == 1:
        pair = tuple(sorted(rep["ambiguity"]["between"][k].split(":")[0] for k in range(2)))
        ranked = any(set(pair) == set(c) for c in CONFOUNDED) and true_ids[0] in pair
    onset_true = min(info["onsets_s"].values()) if info["onsets_s"] else None
    onset_got = rep["located"]["onset_s"]
    onset_ok = None if onset_true is None else (onset_got is not None and abs(onset_got - onset_true) <= 3.0)
    h = rep["fit"]["holdouts"][0]["errors_noise_units"] if rep["fit"]["holdouts"] else {}
    nom = float(np.sqrt(np.mean([v.get("nominal_vs_truth", np.nan) ** 2 for v in h.values()])))
    cor = float(np.sqrt(np.mean([v.get("corrected_vs_truth", np.nan) ** 2 for v in h.values()])))
    hold_ok = bool(cor <= 1.0 or cor * 5 <= nom)
    return {"case": name, "effects": effects, "detected": rep["mismatch_detected"],
            "detected_ok": rep["mismatch_detected"] == bool(effects), "explanation": got,
            "ranked_ok": bool(ranked), "ambiguous": rep["ambiguous"], "onset_true": onset_true, "onset_s": onset_got,
            "onset_ok": onset_ok, "holdout_rms_nominal": nom, "holdout_rms_corrected": cor, "holdout_ok": hold_ok,
            "params": {e["effect"]: {k: round(v["value"], 6) for k, v in e["parameters"].items()}
                       for e in rep["explanation"]},
            "wall_s": round(wall, 3), "cpu_s": round(cpu, 3)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--only", nargs="*")
    a = ap.parse_args(argv)
    names = a.only or (QUICK if a.quick else [c[0] for c in CASES])
    rows = []
    for name, effects, kw in CASES:
        if name not in names:
            continue
        try:
            row = run_case(name, effects, kw)
        except Exception as exc:  # a benchmark row, not a crash of the table
            row = {"case": name, "effects": effects, "error": f"{type(exc).__name__}: {exc}"}
        rows.append(row)
        print(json.dumps(row), file=sys.stderr, flush=True)
    ok = lambda k: [r.get(k) for r in rows if r.get(k) is not None]
    summary = {k: f"{sum(map(bool, ok(k)))}/{len(ok(k))}" for k in ("detected_ok", "ranked_ok", "onset_ok", "holdout_ok")}
    summary["median_wall_s"] = float(np.median([r["wall_s"] for r in rows if "wall_s" in r] or [0]))
    summary["median_cpu_s"] = float(np.median([r["cpu_s"] for r in rows if "cpu_s" in r] or [0]))
    emit({"benchmark": "diagnose_sweep", "issue": 4, "quick": a.quick, "summary": summary, "cases": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
