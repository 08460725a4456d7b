"""Drivers of a neural term located far from the truth (core/diagnose/model_neural.neural_step,
core/diagnose/model_diagnosis.diagnose_model): the blind cart.

tests/support/cart.toml is a mass on a linear spring and a damper (force F in, position x out);
the truth (cart_truth.toml, never given to the diagnosis) adds a hardening spring k3 x³ with
k3 = 4000 N/m³, so v' lacks −(k3/m) x³ = −400 x³ m/s². The nominal trajectory is tens of σ out of
phase with the record (the truth is stiffer), so at the nominal fit the error in v' looks like a
function of F and v; at the selected fit (a stiffness change) it is a function of x. Both driver
sets are candidates, the BIC on the estimation record chooses, and the formula of the chosen
network holds the cubic (the sines of nearly one frequency with huge opposite amplitudes that the
formula stage also fitted leave together, model_neural._pruned). x' = v is a kinematic identity: it
gets no unknown term.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from semidae.core.diagnose.model_diagnosis import diagnose_model
from semidae.core.interfaces.cli import main
from semidae.core.interfaces.cli_model import read_model_recording
from semidae.core.models.model_builder import load_model

SUPPORT = Path(__file__).parent / "support"
K3_OVER_M = 4000.0 / 10.0  # the truth's k3 over the file's mass, m/s² per m³


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    path = tmp_path_factory.mktemp("cart") / "est.csv"
    assert main(["synth", "--model", str(SUPPORT / "cart_truth.toml"), "--controls", str(SUPPORT / "cart_force.csv"),
                 "--seed", "1", "--out", str(path)]) == 0
    fm = load_model(SUPPORT / "cart.toml")
    return diagnose_model(fm, [read_model_recording(fm, str(path), "REC.csv")])


@pytest.mark.slow
def test_the_cubic_spring_is_found_in_v_with_x_among_the_drivers(report):
    effects = [e["effect"] for e in report["explanation"]]
    assert report["mismatch_detected"] and "formula:v" in effects, report["selection_path"]
    # chosen at the selection, not the nominal fit's drivers (F, v)
    assert "x" in report["located"]["neural_drivers"]["v"]
    assert "x" in report["located"]["drivers"]
    entry = next(e for e in report["explanation"] if e["effect"] == "formula:v")
    cubic = re.search(r"\b(a\d+)\*x\*\*3\b", entry["description"])
    assert cubic is not None, entry["description"]
    # no term the recordings do not identify is left in the formula
    assert all(q["std"] is not None for q in entry["parameters"].values()), entry["parameters"]
    p = entry["parameters"][f"delta_v_{cubic.group(1)}"]
    assert p["std"] is not None and abs(p["value"] + K3_OVER_M) < 3 * p["std"], p
    # the file's linear spring is right: a change of k, selected while the network was fitted, is
    # either at the file's 1000 N/m within 3σ or dropped by the backward step after the formula
    # (model_diagnosis.after_formula_drop: at its nominal value it explains nothing)
    ks = [e["parameters"]["k"] for e in report["explanation"] if e["effect"] == "constant:k"]
    if ks:
        assert ks[0]["std"] is not None and abs(ks[0]["value"] - 1000.0) < 3 * ks[0]["std"], ks
    else:
        assert any(r.get("step") == "drop after formula" and r["candidate"] == "constant:k" and r["accepted"]
                   for r in report["selection_path"]), report["selection_path"]
    assert report["fit"]["holdout_summary"]["improves"]
    assert report["fit"]["holdout_summary"]["rms_noise_units_corrected"] < 1.5  # noise level, not 57 σ


@pytest.mark.slow
def test_the_kinematic_identity_gets_no_unknown_term(report):
    assert "additive:x" not in {h["id"] for h in report["library"]}
    tried = [r["candidate"] for r in report["selection_path"]]
    assert not any(re.search(r"(additive|additive_neural|formula):x\b", c) for c in tried), tried
    assert "x" not in report["located"]["equations"]
