"""A constant change across a bifurcation (tests/support/cstr.toml: the reactor ignites at UA = 800 W/K
and not at the nominal 833.3 W/K, at the same coolant temperatures).

The score test's linearisation at the nominal value misjudges such a change (it ranks the
reactor volume and the feed temperature above UA), and Levenberg–Marquardt from the nominal value
can end in a poor local minimum; the model-file diagnosis ranks constant changes by a
four-iteration fit and starts from the best point of a χ² profile
(core/diagnose/model_fit.py: constant_quick_gain, constant_profile). The right constant must be
named alone, its value within 3 of its reported σ of the truth, and the holdout must improve.
The first such case (400 samples, 4 Radau substeps per sample, coolant in random steps; about
2 minutes) is a study in ``benchmarks/bench_diagnose_studies.py`` (``ignition``).

The case here is a recording made blind, by the CLI (600 samples of 2 s, one Radau step per
sample, tests/support/cstr_coolant*.csv): there the four-iteration fits rank the heat capacity
first with gains ~10 times the linearised ones, UA is not among the four fitted singles, and the
heat of reaction with the heat capacity (an exact reparametrisation of the UA change, one
parameter too many) was named; fitting further candidates when the fitted gains dwarf the
ranking's, then the backward step, names UA alone.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from semidae.core.interfaces.cli import main
from semidae.core.interfaces.cli_model import read_model_recording
from semidae.core.diagnose.model_diagnosis import diagnose_model
from semidae.core.models.model_builder import load_model

SUPPORT = Path(__file__).parent / "support"
CSTR = SUPPORT / "cstr.toml"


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
