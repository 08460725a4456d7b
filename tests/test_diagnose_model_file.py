"""Diagnosis of a model file (core/diagnose/model_diagnosis.py) on synthetic recordings whose truth
is known: the nominal file edited by one hypothesis, simulated, Gaussian noise of the declared σ.

Each case must be named by its hypothesis id, with the fitted parameter within 3 of its reported
standard deviations of the truth (a correct σ makes a 3σ miss a 0.3 % event); the null case
(the right model, noise only) must say "no significant mismatch". The model is a thermal RC
(tests/support/heater.toml): one state T, one control P, one output y = T.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from semidae.core.diagnose.model_diagnosis import diagnose_model
from semidae.core.models import model_edit as me
from semidae.core.models.model_builder import build_file_model, load_model
from semidae.core.models.model_file import validate_model_file
from semidae.core.data.model_truth import random_steps, recording

SUPPORT = Path(__file__).parent / "support"


@pytest.fixture(scope="module")
def heater(built):
    return built.model_file(SUPPORT / "heater.toml")


@pytest.fixture(scope="module")
def controls(heater):
    return random_steps(heater, 400, 1, hold=30)


def _diagnose(heater, controls, truth, **kw):
    rec = recording(truth, heater, controls, 7, "est")
    return diagnose_model(heater, [rec], **kw)


def _within(entry: dict, name: str, truth: float, k: float = 3.0) -> tuple[float, float]:
    p = entry["parameters"][name]
    assert p["std"] is not None and p["std"] > 0
    assert abs(p["value"] - truth) < k * p["std"], (name, p, truth)
    return p["value"], p["std"]


def test_null_case_says_no_significant_mismatch(heater, controls):
    rep = _diagnose(heater, controls, heater.spec)
    assert rep["verdict"] == "no significant mismatch" and rep["explanation"] == []
    assert not any(rep["test"][k]["reject"] for k in ("whiteness", "score", "input_correlation"))
    # the corrected model of a null case is the nominal file, valid
    validate_model_file(rep["corrected_model"])


def test_a_constant_change_is_named_with_its_value(heater, controls):
    rep = _diagnose(heater, controls, me.set_constants(heater.spec, {"h": 2.4}))
    assert rep["mismatch_detected"] and [e["effect"] for e in rep["explanation"]] == ["constant:h"]
    _within(rep["explanation"][0], "h", 2.4)
    # tables show the file's own description of the constant, not only its symbol
    assert rep["explanation"][0]["parameters"]["h"]["label"] == "h: heat transfer coefficient to the ambient"
    assert rep["fit"]["holdout_summary"]["improves"]
    assert "W/K" in rep["explanation"][0]["description"]  # the model's own units


def test_a_sensor_bias_is_named_and_written_into_the_corrected_file(heater, controls, tmp_path):
    rep = _diagnose(heater, controls, me.add_term(heater.spec, "y", "0.5"))
    assert [e["effect"] for e in rep["explanation"]] == ["sensor_bias:y"]
    value, _ = _within(rep["explanation"][0], "bias_y", 0.5)
    assert rep["explanation"][0]["parameters"]["bias_y"]["label"] == "bias of the y sensor"
    # the corrected model file carries the bias as ordinary content, and loads
    path = tmp_path / "model.json"
    path.write_text(json.dumps(rep["corrected_model"]))
    fixed = load_model(path)
    assert "bias_y" in fixed.spec.outputs["y"].equation
    assert fixed.model.constant("bias_y") == pytest.approx(value, rel=1e-12)


def test_a_control_lag_is_named_with_its_time_constant(heater, controls):
    truth = me.add_parameter(heater.spec, "T_lag", 120.0, "s")
    truth = me.add_state(me.substitute(truth, {"P": "P_lag"}), "P_lag", "(P - P_lag)/T_lag", float(controls[0, 0]),
                         unit="W")
    rep = _diagnose(heater, controls, truth)
    assert [e["effect"] for e in rep["explanation"]] == ["control_lag:P"]
    _within(rep["explanation"][0], "lag_P", 120.0)
    built = build_file_model(validate_model_file(rep["corrected_model"]))
    assert "P_f" in [v.name for v in built.model.variables[0]]  # the lag is a state of the corrected file


@pytest.mark.slow
def test_a_change_from_an_onset_is_timed(heater, controls):
    truth = me.add_parameter(heater.spec, "dh", 0.5, "W/K")
    truth = me.substitute(truth, {"h": "(h + dh*where(t >= 2000, 1, 0))"})
    rep = _diagnose(heater, controls, truth)
    assert [e["effect"] for e in rep["explanation"]] == ["constant:h"]
    _within(rep["explanation"][0], "d_h", 0.5)
    onset = rep["explanation"][0]["parameters"]["onset_s"]
    assert abs(onset["value"] - 2000.0) <= max(3 * (onset["std"] or 0.0), 10.0)  # within a sample (dt 10 s)
    assert rep["located"]["onset_s"] == onset["value"]


@pytest.mark.slow
def test_an_unknown_function_is_learnt_by_a_neural_term_of_the_located_drivers(heater, controls):
    bump = "-3e-3*exp(-((T - 330)/8)**2)"
    truth_file = me.add_term(heater.spec, "T", bump)
    rec = recording(truth_file, heater, controls, 7, "est")
    rep = diagnose_model(heater, [rec])
    kinds = [e["effect"] for e in rep["explanation"]]
    # the network, or the formula that replaced it when it predicts the holdout as well
    assert kinds == ["additive_neural:T"] or kinds == ["formula:T"], kinds
    assert "T" in rep["located"]["drivers"]
    assert rep["fit"]["holdout_summary"]["improves"]
    # what the corrected file adds to T', along the temperatures visited (not beyond: a learnt term
    # is not defined there), at P = 100 W, follows the truth to a fraction of its peak
    fixed = build_file_model(validate_model_file(rep["corrected_model"]))
    y = rec.columns["y_K"]
    T = np.linspace(max(315.0, y.min()), min(345.0, y.max() - 3.0), 31)

    def rhs(fm):
        m = fm.model
        y = np.tile(fm.setup.y0, (len(T), 1))
        y[:, 0] = T
        return m.evaluate(np.zeros(len(T)), y, np.zeros((len(T), 0)), np.full((len(T), 1), 100.0)).f[:, 0]

    learnt = rhs(fixed) - rhs(heater)
    truth = -3e-3 * np.exp(-((T - 330) / 8) ** 2)
    assert np.max(np.abs(learnt - truth)) < 0.5 * 3e-3


def test_a_bad_calibrate_name_is_refused_naming_it(heater, tmp_path, capsys):
    from semidae.core.data.recordings import write_recording
    from semidae.core.interfaces.cli import main

    rec = recording(heater.spec, heater, random_steps(heater, 60, 2, hold=10), 3, "est")
    csv = tmp_path / "est.csv"
    write_recording(csv, rec.t_s, rec.columns, schema=rec.schema)
    code = main(["diagnose", "--model", str(SUPPORT / "heater.toml"), str(csv), "--calibrate", "h", "nope",
                 "--out", str(tmp_path / "d"), "--quiet"])
    err = capsys.readouterr().err
    assert code != 0 and "--calibrate" in err and "'nope'" in err and "C, h, T_amb" in err
    with pytest.raises(ValueError, match="calibrate: 'nope'"):
        diagnose_model(heater, [rec], calibrate=["nope"])
