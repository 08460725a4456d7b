"""The vehicle diagnosed by both engines (issue 12 part 2): the vehicle's own engine
(:mod:`semidae.core.diagnose.api`, its eight effect ids) and the generic model-file engine
(:func:`semidae.core.diagnose.model_diagnosis.diagnose_model`) on ``core/models/reentry.toml``,
whose hypotheses are the generic ones (constants, additive terms, sensors of the recorded states,
the α control) plus the file's declared alternatives (J2, Earth rotation, US76 atmosphere, aero
force scale, actuator lag, lift ripple).

Cases: a subset of benchmarks/bench_diagnose.py's effect suite, the same recordings for both
engines (:func:`semidae.core.data.synth.synthesize`, seed s, holdout seed s + 100). The generic
engine's ids are mapped to the vehicle's effect ids by :data:`EFFECT_OF` (``constant:C_L0`` and
``alternative:lift_ripple`` are ``lift_coefficient``, ...). Lift and drag scaled together, ρ0,
the reference area and the mass are one exactly confounded direction on this data (the vehicle
engine flags it as ambiguous); the generic engine's pick among them counts as
``aero_force_scale`` or ``atmosphere_density`` alike (:data:`CONFOUNDED`).

Per case: the first effect of each engine, whether they agree and equal the truth, the generic
engine's fitted parameter against the truth (within 3 reported σ), and each engine's holdout RMS
in noise units as its report gives it (vehicle: against the noise-free truth; generic: against
the noisy holdout recording, so ≈ 1 is perfect). ``--quick``: one case on a short record.

    python benchmarks/bench_diagnose_vehicle_generic.py [--quick] [--only CASE ...]
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from _common import emit

from semidae.core.data.synth import synthesize
from semidae.core.diagnose.model_diagnosis import diagnose_model
from semidae.core.models.model_builder import BUILTIN, load_model

import bench_diagnose as vehicle  # noqa: E402  (benchmarks/ is on the path when run as a script)

S, MASS, CL0, RHO0 = 249.9092, 87045.283, 2.7705917645, 1.2255708

#: generic hypothesis id (prefix before ':' and the target) -> the vehicle's effect id
EFFECT_OF = {
    "constant:C_L0": "lift_coefficient", "alternative:lift_ripple": "lift_coefficient",
    "slot:lift_coefficient": "lift_coefficient", "formula:lift_coefficient": "lift_coefficient",
    "constant:C_D0": "drag_coefficient", "constant:k_D": "drag_coefficient",
    "slot:drag_coefficient": "drag_coefficient", "formula:drag_coefficient": "drag_coefficient",
    "constant:rho0": "atmosphere_density", "constant:scale_height": "atmosphere_density",
    "alternative:us76_atmosphere": "atmosphere_density", "slot:density": "atmosphere_density",
    "alternative:j2": "gravity_j2",
    "alternative:earth_rotation": "earth_rotation", "constant:earth_rotation_rate": "earth_rotation",
    "alternative:actuator_lag": "actuator_lag", "control_lag:alpha": "actuator_lag",
    "alternative:aero_force_scale": "aero_force_scale", "constant:reference_area": "aero_force_scale",
    "constant:mass": "aero_force_scale",
}
CONFOUNDED = {"aero_force_scale", "atmosphere_density"}


def effect_of(hyp_id: str) -> str:
    if hyp_id.startswith("sensor_bias:"):
        return "sensor_bias"
    return EFFECT_OF.get(hyp_id, hyp_id)


#: case name (bench_diagnose.CASES) -> generic parameter name -> true value (any one may match)
TRUTH = {
    "null_s1": {},
    "lift_scale_0.97": {"C_L0": 0.97 * CL0},
    "density_Hs_7800": {"scale_height": 7800.0},
    "gravity_j2": {"J2": 1.08263e-3},
    "actuator_lag_0.3": {"actuator_time_constant": 0.3, "lag_alpha": 0.3},
    "bias_V_0.5": {"bias_V": 0.5},
    "aero_0.95": {"aero_scale": 0.95, "reference_area": 0.95 * S, "mass": MASS / 0.95, "rho0": 0.95 * RHO0},
}
QUICK = ["bias_V_0.5"]


def same_effect(a: str | None, b: str | None) -> bool:
    return a == b or (a in CONFOUNDED and b in CONFOUNDED)


def generic_case(name: str, effects: list[str], kw: dict, steps: int) -> dict:
    seed = kw.get("seed", 11)
    args = {"noise": kw.get("noise", 1.0), "channels": kw.get("channels"), "steps": steps}
    rec, _, info = synthesize(effects, seed, **args)
    hold, _, _ = synthesize(effects, seed + 100, **args)
    fm = load_model(BUILTIN["reentry"])
    t0, c0 = time.perf_counter(), time.process_time()
    rep = diagnose_model(fm, [rec], [hold])
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    got = [e["effect"] for e in rep["explanation"]]
    truth_ids = sorted(set(info["ids"]))
    first = effect_of(got[0]) if got else None
    row = {"case": name, "detected": rep["mismatch_detected"], "detected_ok": rep["mismatch_detected"] == bool(effects),
           "explanation": got, "first_effect": first,
           "named_ok": (not got) if not truth_ids else any(same_effect(first, t) if t in CONFOUNDED else first == t
                                                            for t in truth_ids),
           "parameter": None, "within_3sigma": None}
    if got and TRUTH.get(name):
        for p, v in rep["explanation"][0]["parameters"].items():
            if p in TRUTH[name] and v.get("std"):
                row["parameter"] = {"name": p, "value": v["value"], "std": v["std"], "truth": TRUTH[name][p]}
                row["within_3sigma"] = bool(abs(v["value"] - TRUTH[name][p]) <= 3 * v["std"])
                break
    h = rep["fit"]["holdouts"][0]["errors_noise_units"] if rep["fit"]["holdouts"] else {}
    rms = lambda k: float(np.sqrt(np.mean([e[k] ** 2 for e in h.values()]))) if h else None  # noqa: E731
    row.update(holdout_rms_nominal=rms("nominal"), holdout_rms_corrected=rms("corrected"),
               wall_s=round(wall, 1), cpu_s=round(cpu, 1))
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--only", nargs="*")
    a = ap.parse_args(argv)
    names = a.only or (QUICK if a.quick else list(TRUTH))
    steps = 80 if a.quick else 400
    cases = {c[0]: c for c in vehicle.CASES}
    rows = []
    for name in names:
        _, effects, kw = cases[name]
        try:
            if a.quick:  # the generic engine only, on a short record (plumbing)
                veh = None
            else:
                veh = vehicle.run_case(name, effects, kw)
            gen = generic_case(name, effects, kw, steps)
        except Exception as exc:  # a benchmark row, not a crash of the table
            rows.append({"case": name, "error": f"{type(exc).__name__}: {exc}"})
            continue
        truth = sorted({e.split("=")[0].split("@")[0] for e in effects})
        row = {"case": name, "effects": effects, "truth_ids": truth, "generic": gen}
        if veh is not None:
            vfirst = veh["explanation"][0].split(":")[0] if veh["explanation"] else None
            row["vehicle"] = {k: veh[k] for k in ("detected", "detected_ok", "explanation", "ranked_ok", "params",
                                                  "holdout_rms_nominal", "holdout_rms_corrected", "wall_s", "cpu_s")}
            row["vehicle"]["first_effect"] = vfirst
            row["named_first_agree"] = same_effect(vfirst, gen["first_effect"])
        rows.append(row)
        print(row, file=sys.stderr, flush=True)
    ok = [r for r in rows if "error" not in r]
    count = lambda f: f"{sum(1 for r in ok if f(r))}/{len(ok)}"  # noqa: E731
    summary = {"cases": len(rows), "errors": len(rows) - len(ok),
               "generic_detected_ok": count(lambda r: r["generic"]["detected_ok"]),
               "generic_named_ok": count(lambda r: r["generic"]["named_ok"]),
               "generic_within_3sigma": f"{sum(1 for r in ok if r['generic']['within_3sigma'])}/"
                                        f"{sum(1 for r in ok if r['generic']['within_3sigma'] is not None)}"}
    if not a.quick:
        summary["named_first_agree"] = count(lambda r: r.get("named_first_agree"))
        summary["vehicle_ranked_ok"] = count(lambda r: r["vehicle"]["ranked_ok"])
    emit({"benchmark": "diagnose_vehicle_generic", "issue": 12, "quick": a.quick, "steps": steps,
          "summary": summary, "cases": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
