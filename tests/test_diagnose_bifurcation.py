"""A constant change across a bifurcation (tests/support/cstr.toml: the reactor ignites at UA = 800 W/K
and not at the nominal 833.3 W/K, at the same coolant temperatures).

The score test's linearisation at the nominal value misjudges such a change (it ranks the
reactor volume and the feed temperature above UA), and Levenberg–Marquardt from the nominal value
can end in a poor local minimum; the model-file diagnosis ranks constant changes by a
four-iteration fit and starts from the best point of a χ² profile
(core/diagnose/model_fit.py: constant_quick_gain, constant_profile). The right constant must be
named alone, its value within 3 of its reported σ of the truth, and the holdout must improve.

The second case is a recording made blind, by the CLI (600 samples of 2 s, one Radau step per
sample, tests/support/cstr_coolant*.csv): there the four-iteration fits rank the heat capacity
first with gains ~10 times the linearised ones, UA is not among the four fitted singles, and the
heat of reaction with the heat capacity (an exact reparametrisation of the UA change, one
parameter too many) was named; fitting further candidates when the fitted gains dwarf the
ranking's, then the backward step, names UA alone.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from semidae.core.data.model_truth import random_steps, recording
from semidae.core.interfaces.cli import main
from semidae.core.interfaces.cli_model import read_model_recording
from semidae.core.diagnose.model_diagnosis import diagnose_model
from semidae.core.models import model_edit as me
from semidae.core.models.model_builder import build_file_model, load_model

SUPPORT = Path(__file__).parent / "support"
CSTR = SUPPORT / "cstr.toml"


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # trial fits that run the reactor away
def test_an_ignition_is_named_as_the_heat_transfer_change():
    fm0 = load_model(CSTR)
    fm = build_file_model(fm0.spec.model_copy(update={
        "integrator": fm0.spec.integrator.model_copy(update={"substeps": 4})}))
    truth = me.set_constants(fm.spec, {"UA": 800.0})
    est = recording(truth, fm, random_steps(fm, 400, 1, hold=40), 7, "est")
    hold = recording(truth, fm, random_steps(fm, 400, 11, hold=40), 8, "hold")
    rep = diagnose_model(fm, [est], [hold])
    assert rep["mismatch_detected"]
    assert [e["effect"] for e in rep["explanation"]] == ["constant:UA"]
    p = rep["explanation"][0]["parameters"]["UA"]
    assert p["std"] is not None and abs(p["value"] - 800.0) < 3 * p["std"], p
    assert rep["fit"]["holdout_summary"]["improves"]


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_a_blind_ignition_is_named_as_the_heat_transfer_change_not_a_reparametrisation(tmp_path, capsys):
    paths = {}
    for name, controls, seed in (("est", "cstr_coolant.csv", 3), ("hold", "cstr_coolant_hold.csv", 4)):
        paths[name] = tmp_path / f"{name}.csv"
        assert main(["synth", "--model", str(CSTR), "--controls", str(SUPPORT / controls), "--set", "UA=800",
                     "--seed", str(seed), "--out", str(paths[name])]) == 0
    fm = load_model(CSTR)
    rep = diagnose_model(fm, [read_model_recording(fm, str(paths["est"]), "REC.csv")],
                         [read_model_recording(fm, str(paths["hold"]), "--holdout")])
    assert [e["effect"] for e in rep["explanation"]] == ["constant:UA"], rep["selection_path"]
    p = rep["explanation"][0]["parameters"]["UA"]
    assert p["std"] is not None and abs(p["value"] - 800.0) < 3 * p["std"], p
    assert rep["fit"]["holdout_summary"]["improves"]
