"""A constant change across a bifurcation (tests/support/cstr.toml: the reactor ignites at UA = 800 W/K
and not at the nominal 833.3 W/K, at the same coolant temperatures).

The score test's linearisation at the nominal value misjudges such a change (it ranks the
reactor volume and the feed temperature above UA), and Levenberg–Marquardt from the nominal value
can end in a poor local minimum; the model-file diagnosis ranks constant changes by a
four-iteration fit and starts from the best point of a χ² profile
(core/diagnose/model_fit.py: constant_quick_gain, constant_profile). The right constant must be
named alone, its value within 3 of its reported σ of the truth, and the holdout must improve.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from semidae.core.data.model_truth import random_steps, recording
from semidae.core.diagnose.model_diagnosis import diagnose_model
from semidae.core.models import model_edit as me
from semidae.core.models.model_builder import build_file_model, load_model

CSTR = Path(__file__).parent / "support" / "cstr.toml"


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
