"""The ``formula`` slot module and the diagnosis' route from a neural term to a formula.

- FormulaLaw: value and derivatives (inputs, parameters) against central differences; carried
  by a model description; a formula equal to the paper's failure law simulates like the law.
- The proof of issue 12: recordings with the paper's failure, the failure law taken out of the
  library; the diagnosis must find ΔC_L = a sin(ω α) by the general route (a neural module, its
  formula, the formula refitted through the dynamics) with a and ω within 3 stated σ of
  τ = 0.0128 and 80 /rad.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from semidae.core.data.recordings import write_recording
from semidae.core.data.synth import synthesize
from semidae.core.learning.train import SENSOR_SIGMA
from semidae.core.flayer.simulate import simulate
from semidae.core.models.description import build_model, default_description, parse_description
from semidae.core.models.reentry import initial_state_si
from semidae.core.modules.laws import ExpressionLaw, FormulaLaw, module_from_dict
from semidae.core.numerics.dae import DEG

RIPPLE = {"kind": "formula", "expression": "a1*sin(omega*alpha)", "inputs": ["alpha"],
          "params": {"a1": 0.0128, "omega": 80.0}, "units": {"a1": "1", "omega": "1/rad"},
          "base": {"kind": "law", "law": "lift_nominal", "params": {}}}


def test_formula_values_and_derivatives_against_differences():
    f = FormulaLaw("c0 + a1*max(0, x - knee)*exp(rate*z) + a2*x*z", ["x", "z"],
                   {"c0": 0.1, "a1": 2.0, "knee": 0.3, "rate": -0.7, "a2": 0.5})
    x = np.array([[0.1, 0.2], [0.5, -1.0], [0.9, 0.4]])
    v, dx, dp = f.value_and_grads(x)
    expect = 0.1 + 2.0 * np.maximum(0, x[:, 0] - 0.3) * np.exp(-0.7 * x[:, 1]) + 0.5 * x[:, 0] * x[:, 1]
    np.testing.assert_allclose(v, expect, rtol=1e-14)
    h = 1e-6  # central differences: error O(h²) ~ 1e-12 relative, away from the knee
    for j in range(2):
        e = np.zeros(2)
        e[j] = h
        np.testing.assert_allclose(dx[:, j], (f.value(x + e) - f.value(x - e)) / (2 * h), rtol=1e-7, atol=1e-9)
    p0 = f.get_params()
    for k in range(len(p0)):
        f.set_params(p0 + h * np.eye(len(p0))[k])
        up = f.value(x)
        f.set_params(p0 - h * np.eye(len(p0))[k])
        dn = f.value(x)
        np.testing.assert_allclose(dp[:, k], (up - dn) / (2 * h), rtol=1e-7, atol=1e-9)
    f.set_params(p0)
    assert f.param_names == ["c0", "a1", "knee", "rate", "a2"]


def test_formula_module_is_carried_by_descriptions_and_equals_the_failure_law(built):
    m = module_from_dict(RIPPLE, 1)
    assert module_from_dict(json.loads(json.dumps(m.to_dict())), 1).to_dict() == m.to_dict()
    a = np.linspace(38, 65, 30)[:, None] * DEG
    np.testing.assert_allclose(m.value(a), ExpressionLaw("lift_failure").value(a), rtol=1e-14, atol=1e-15)
    d = default_description().model_dump(mode="json")
    d["modules"]["lift_coefficient"] = RIPPLE
    model, setup = build_model(parse_description(d))
    truth, _ = built.paper()
    truth.modules["lift_coefficient"] = ExpressionLaw("lift_failure")
    u = np.linspace(40, 60, 81)[None, :, None] * DEG
    a_f = simulate(model, u, initial_state_si(), t0=setup.t0_s, h=0.2).channel("A_deg")
    a_t = simulate(truth, u, initial_state_si(), t0=setup.t0_s, h=0.2).channel("A_deg")
    np.testing.assert_allclose(a_f, a_t, rtol=0, atol=1e-10)


@pytest.mark.parametrize("change, words", [
    ({"expression": "a1*sin(omega*alpha"}, "column"),
    ({"expression": "a1*__import__('os')"}, "unknown function"),
    ({"expression": "a1*beta"}, "unknown name 'beta'"),
    ({"params": {"sin": 1.0}}, "not a usable name"),
    ({"inputs": ["alpha", "H"]}, "the slot has 1 input"),
    ({"base": {"kind": "mlp"}}, "base must be a law"),
])
def test_bad_formulas_are_refused_naming_the_problem(change, words):
    with pytest.raises(ValueError, match=words):
        module_from_dict({**RIPPLE, **change}, 1)
    d = default_description().model_dump(mode="json")
    d["modules"]["lift_coefficient"] = {**RIPPLE, **change}
    with pytest.raises(ValueError, match="modules.lift_coefficient"):
        parse_description(d)


def test_an_unknown_exclusion_is_refused_by_name(tmp_path, capsys):
    from semidae.core.interfaces.cli import main
    from semidae.core.interfaces.job_params import DiagnoseParams

    rec, _, _ = synthesize([], 1, steps=60)
    write_recording(tmp_path / "rec.csv", rec.t_s, rec.columns)
    code = main(["diagnose", str(tmp_path / "rec.csv"), "--exclude", "lift_ripple", "--quiet",
                 "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code != 0 and "--exclude: unknown candidate(s) 'lift_ripple'" in err and "lift_coefficient:ripple" in err
    assert not (tmp_path / "out" / "report.json").exists()
    assert DiagnoseParams(recordings=["r.csv"], exclude=["lift_coefficient:ripple"]).exclude == [
        "lift_coefficient:ripple"]


@pytest.mark.slow
def test_paper_failure_recovered_as_a_formula_with_the_failure_law_excluded(tmp_path):
    """Issue 12's proof: the general route recovers τ sin(ω α) within its stated uncertainties."""
    from semidae.core.diagnose.api import diagnose
    from semidae.core.diagnose.report import write_outputs

    rec, truth, _ = synthesize(["lift_coefficient=failure"], 11)
    hold, htruth, _ = synthesize(["lift_coefficient=failure"], 111)
    rep = diagnose([rec], [hold], truths=[truth], holdout_truths=[htruth], exclude=("lift_coefficient:ripple",))
    assert rep["mismatch_detected"]
    first = rep["explanation"][0]
    assert (first["effect"], first["variant"]) == ("lift_coefficient", "formula"), first["description"]
    f = rep["neural"]["formula"]
    assert f["kept"] and f["expression"] == "a1*sin(omega*alpha)", f
    p = first["parameters"]
    for name, true in (("a1", 0.0128), ("omega", 80.0)):
        assert p[name]["std"] is not None and abs(p[name]["value"] - true) < 3 * p[name]["std"], (name, p[name])
    assert p["omega"]["unit"] == "1/rad"
    # the formula predicts the holdout better than the network it came from, and better than nominal
    h = f["holdout_rms_noise_units"]
    assert h["formula"] <= h["network"]
    assert rep["fit"]["holdout_summary"]["improves"]
    # the noise models (auto, the default) come again from the correction's residual: the sensors' σ
    # (σ̂/σ has sd 1/√(2n) ≈ 0.036 on 400 samples; 0.15 ≈ 4 sd), not the failure passing for coloured
    # noise in the nominal residual (β there: AR(3), σ 3× the sensor's)
    assert rep["noise"]["model"] == "auto" and "channels_nominal" in rep["noise"]
    for c, m in rep["noise"]["channels"].items():
        assert abs(m["sigma"] / SENSOR_SIGMA[c] - 1.0) < 0.15, (c, m["sigma"], SENSOR_SIGMA[c])
    out = write_outputs(rep, tmp_path / "out", [hold.name])
    page = (tmp_path / "out" / "report.html").read_text()
    assert "ΔC_L = a1 sin(ω α)" in page and "From the neural term to a formula" in page
    saved = json.loads((tmp_path / "out" / "report.json").read_text())
    assert saved["neural"]["formula"]["expression"] == "a1*sin(omega*alpha)"
    assert out["explanation"][0]["variant"] == "formula"
    # the corrected model carries the formula with its refitted values, and loads again
    model = json.loads((tmp_path / "out" / "model.json").read_text())
    mod = model["modules"]["lift_coefficient"]
    assert mod["kind"] == "formula" and mod["params"]["omega"] == pytest.approx(p["omega"]["value"], rel=1e-12)
    build_model(parse_description(model))
