"""Two long diagnosis studies of issue 12, moved out of the test suite for its time (2–3 minutes
each on 2 cores): each prints the checks the test made, pass or fail, with the numbers.

* ``extra_drag`` (the sweep's aircraft additive case, seed 1; examples/aircraft/aircraft.toml):
  the truth adds −2e-3 (V − 50)² to the speed equation. The network's drivers are derived
  quantities (the dynamic pressure, the drag); the formula must be the quadratic in the speed
  they are made of (the library "a quadratic in the drivers' own variables",
  :func:`semidae.core.diagnose.model_neural.formula_of`), c0 + a1 V + a2 V², each coefficient
  within 3 reported σ of −5, 0.2, −2e-3, and the corrected holdout RMS below 1.2 noise units.
* ``ignition`` (tests/support/cstr.toml, 4 Radau substeps per sample, 400 samples, coolant
  temperature in random steps held 40 samples): the reactor ignites at UA = 800 W/K, not at the
  nominal 833.3. ``constant:UA`` must be named alone, within 3σ of 800, and the holdout improve.
  The suite keeps the blind CLI-made ignition (tests/test_diagnose_bifurcation.py).

    python benchmarks/bench_diagnose_studies.py [--only extra_drag|ignition ...] [--quick]

``--quick`` (``semidae bench --quick``: the plumbing) runs both on a third of the samples; the
checks are printed but are not the studies' statements.

Prints one JSON line: per study the checks (name → true/false), the figures and CPU seconds;
``all_pass`` is their conjunction.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

from _common import ROOT, emit  # noqa: E402

from semidae.core.data.model_truth import random_steps, recording  # noqa: E402
from semidae.core.diagnose.model_diagnosis import diagnose_model  # noqa: E402
from semidae.core.models import model_edit as me  # noqa: E402
from semidae.core.models.model_builder import build_file_model, load_model  # noqa: E402

AIRCRAFT = ROOT / "examples" / "aircraft" / "aircraft.toml"
CSTR = ROOT / "tests" / "support" / "cstr.toml"


def _within(p: dict, truth: float) -> bool:
    return p.get("std") is not None and abs(p["value"] - truth) < 3 * p["std"]


def extra_drag(n: int = 600) -> dict:
    fm = load_model(AIRCRAFT)
    truth = me.add_term(fm.spec, "V", "-2e-3*(V - 50)**2")

    def rec(seed, name):
        rng = np.random.default_rng(seed)
        u = np.repeat(1.35 + rng.uniform(-2.5, 2.5, n // 20 + 2), 20)[:n + 1, None]
        return recording(truth, fm, u, seed + 1000, name)

    rep = diagnose_model(fm, [rec(1, "est")], [rec(501, "holdout")])
    effects = [e["effect"] for e in rep["explanation"]]
    checks = {"named_formula_V_alone": effects == ["formula:V"]}
    out = {"explanation": effects, "selection_path": rep.get("selection_path")}
    formula = rep.get("formula") or {}
    out["library"] = formula.get("library")
    checks["library_quadratic_in_own_variables"] = out["library"] == "a quadratic in the drivers' own variables"
    if checks["named_formula_V_alone"]:
        e = rep["explanation"][0]
        expression = e["description"].split("as the formula delta_V = ")[1].split(":")[0]
        powers = {}  # coefficient -> power of V
        for term in expression.split(" + "):
            name, _, rest = term.partition("*")
            powers[name] = 0 if not rest else 2 if rest == "V**2" else 1 if rest == "V" else None
        out["formula"] = expression
        checks["powers_0_1_2"] = sorted(powers.values(), key=str) == [0, 1, 2]
        truth_by_power = {0: -5.0, 1: 0.2, 2: -2e-3}  # -2e-3 (V - 50)^2 expanded
        out["coefficients"] = {}
        for name, k in powers.items():
            v = e["parameters"][f"delta_V_{name}"]
            out["coefficients"][name] = {"power": k, "value": v["value"], "std": v["std"],
                                         "truth": truth_by_power.get(k)}
        checks["coefficients_within_3sigma"] = checks["powers_0_1_2"] and all(
            _within(c, c["truth"]) for c in out["coefficients"].values())
        err = rep["fit"]["holdouts"][0]["errors_noise_units"]
        out["holdout_rms_noise_units"] = float(np.sqrt(np.mean([c["corrected"] ** 2 for c in err.values()])))
        checks["holdout_below_1.2"] = out["holdout_rms_noise_units"] < 1.2
    return {"checks": checks, **out}


def ignition(n: int = 400) -> dict:
    fm0 = load_model(CSTR)
    fm = build_file_model(fm0.spec.model_copy(update={
        "integrator": fm0.spec.integrator.model_copy(update={"substeps": 4})}))
    truth = me.set_constants(fm.spec, {"UA": 800.0})
    est = recording(truth, fm, random_steps(fm, n, 1, hold=40), 7, "est")
    hold = recording(truth, fm, random_steps(fm, n, 11, hold=40), 8, "hold")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # trial fits that run the reactor away
        rep = diagnose_model(fm, [est], [hold])
    effects = [e["effect"] for e in rep["explanation"]]
    checks = {"detected": bool(rep["mismatch_detected"]), "named_constant_UA_alone": effects == ["constant:UA"]}
    out = {"explanation": effects, "selection_path": rep.get("selection_path")}
    if checks["named_constant_UA_alone"]:
        p = rep["explanation"][0]["parameters"]["UA"]
        out["UA"] = {"value": p["value"], "std": p["std"], "truth": 800.0}
        checks["UA_within_3sigma"] = _within(p, 800.0)
    checks["holdout_improves"] = bool(rep["fit"]["holdout_summary"]["improves"])
    return {"checks": checks, **out}


#: name -> (the study, its samples, ``--quick``'s)
STUDIES = {"extra_drag": (extra_drag, 600, 200), "ignition": (ignition, 400, 130)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--only", nargs="*", choices=list(STUDIES))
    ap.add_argument("--quick", action="store_true", help="a third of the samples (plumbing, not the studies)")
    a = ap.parse_args(argv)
    rows = {}
    for name in a.only or list(STUDIES):
        c0 = time.process_time()
        study, n, n_quick = STUDIES[name]
        rows[name] = {"samples": n_quick if a.quick else n, **study(n_quick if a.quick else n)}
        rows[name]["cpu_s"] = time.process_time() - c0
        print(f"{name}: {rows[name]['checks']} ({rows[name]['cpu_s']:.0f} CPU s)", file=sys.stderr, flush=True)
    emit({"benchmark": "diagnose_studies", "issue": 12, "quick": a.quick, "studies": rows,
          "all_pass": all(all(r["checks"].values()) for r in rows.values())})
    return 0


if __name__ == "__main__":
    sys.exit(main())
