"""The model-file diagnosis's last steps: a backward step after the networks became formulas, and
a CPU budget that says when it stopped a search (tests/support/motor.toml, a DC motor whose truth
has Coulomb friction 0.05 tanh(w / 1 rad/s) N·m the file leaves out).

- A term selected beside a network can lose its share of the fit once the network is a formula
  of a few terms; the blind drivetrain of issue 12's tenth stop kept two such terms, zero within
  their σ, because no step tried them away after the formulas were fitted.
- The budget is a safety valve: where it stops the single fits, the choice depends on the
  machine's speed, and report.json ``warnings`` say so.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from semidae.core.data.model_truth import random_steps, recording
from semidae.core.diagnose.hypotheses import additive_term
from semidae.core.diagnose.model_diagnosis import after_formula_drop, budget_warnings, diagnose_model
from semidae.core.diagnose.model_fit import Term, fit_terms
from semidae.core.models import model_edit as me

SUPPORT = Path(__file__).parent / "support"
N = 400
TC = 0.05  # N·m: the truth's Coulomb friction torque (5 rad/s² on J = 0.01 kg·m²)


@pytest.fixture(scope="module")
def motor(built):
    return built.model_file(SUPPORT / "motor.toml")


@pytest.fixture(scope="module")
def friction_report(motor):
    truth = me.add_term(motor.spec, "w", f"-{TC}*tanh(w/1.0)/J")

    def rec(seed, name):
        return recording(truth, motor, random_steps(motor, N, seed, hold=20), seed, name)

    return diagnose_model(motor, [rec(7, "est")], [rec(8, "hold")])


def test_the_friction_is_one_formula_and_a_spurious_term_beside_it_is_dropped(friction_report):
    rep = friction_report
    assert [e["effect"] for e in rep["explanation"]] == ["formula:w"], rep["selection_path"]
    final = rep["_internal"]["final"]
    setting = final.profile["_setting"]
    # the state the drivetrain was left in: an additive term of the same equation fitted beside the formula
    extra = fit_terms(setting, final.terms + [Term(additive_term(setting.spec, "w"))], final, max_iterations=15)
    assert extra is not None and len(extra.terms) == 2
    entry, rows = {"refitted": [{"effect": "formula:w"}, {"effect": "additive:w"}]}, []
    kept = after_formula_drop(setting, extra, entry, rows)
    assert [t.hyp.id for t in kept.terms] == ["formula:w"], rows
    assert kept.profile["_setting"] is setting  # the holdout runs read it: without, diagnose_model crashed
    assert entry["dropped_after"] == ["additive:w"]
    assert entry["refitted"] == [{"effect": "formula:w"}]
    assert {r["step"] for r in rows} == {"drop after formula"} and any(r["accepted"] for r in rows)
    # the BIC rule, not a rule about zeros: the dropped term costs P log K and explains < that
    K = setting.K
    assert kept.bic(K) < extra.bic(K)
    # the formula's plateau −TC/J = −5 rad/s² (a1·knee of a1·clip(w, −knee, knee)): within 3σ of the truth
    p = rep["explanation"][0]["parameters"]
    a1 = next(v for n, v in p.items() if n.endswith("_a1"))
    knee = next(v for n, v in p.items() if n.endswith("_knee_high"))
    plateau = a1["value"] * knee["value"]
    sd = abs(plateau) * np.hypot(a1["std"] / a1["value"], knee["std"] / knee["value"])
    assert abs(plateau + TC / 0.01) < 3 * sd, (plateau, sd)


def test_a_budget_that_stops_the_single_fits_is_warned_of(motor):
    truth = me.substitute(motor.spec, {"b": "0.004"})  # viscous friction doubled
    est = recording(truth, motor, random_steps(motor, N, 11, hold=20), 11, "est")
    rep = diagnose_model(motor, [est], budget_s=1e-9)  # stops after the first fit
    rows = [r for r in rep["selection_path"] if r.get("step") == "budget"]
    assert rows and rows[0]["stage"] == "single fits" and rows[0]["skipped"], rep["selection_path"]
    assert rep["warnings"] == budget_warnings(rep["selection_path"])
    assert "the CPU budget" in rep["warnings"][0] and "may differ" in rep["warnings"][0]
    assert rows[0]["skipped"][0] in rep["warnings"][0]
