"""An onset located again with the selection's other terms in place
(``model_diagnosis.reprofiled_onsets``): an onset is no LM parameter, and one located alone was
located against the record of the effects selected after it. Here the heater
(tests/support/heater.toml: 10 s samples, σ 0.05 K) with h 2 → 2.5 W/K from t = 2000 s and its
sensor 0.3 K high from the start; the selection handed over has the onset 5 samples late.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from semidae.core.data.model_truth import random_steps, recording
from semidae.core.diagnose import hypotheses as hy
from semidae.core.diagnose.model_diagnosis import reprofiled_onsets
from semidae.core.diagnose.model_fit import Setting, Term, fit_terms
from semidae.core.learning.train import recorded_from
from semidae.core.models import model_edit as me

SUPPORT = Path(__file__).parent / "support"


def test_a_late_onset_of_a_joint_selection_is_located_again(built):
    fm = built.model_file(SUPPORT / "heater.toml")
    truth = me.add_parameter(fm.spec, "dh", 0.5, "W/K")
    truth = me.substitute(truth, {"h": "(h + dh*where(t >= 2000, 1, 0))"})
    rec = recording(truth, fm, random_steps(fm, 400, 8, hold=30), 8, "est")
    rec.columns["y_K"] = rec.columns["y_K"] + 0.3
    dt = fm.setup.dt_s
    setting = Setting(fm.spec, [recorded_from(rec, ["y_K"], fm.model)], {"y_K": float(fm.sigma["y_K"])})
    lib = {h.id: h for h in hy.library(fm.spec, dt)}
    late = fit_terms(setting, [Term(lib["constant:h"], onset_s=2050.0), Term(lib["sensor_bias:y"])])
    path: list[dict] = []
    best = reprofiled_onsets(setting, late, path)
    (row,) = path
    assert row["step"] == "onset again" and row["onset_s_before"] == 2050.0 and row["accepted"], row
    (onset,) = [t.onset_s for t in best.terms if t.onset_s is not None]
    # h's change moves the temperature by kelvins against σ 0.05 K: its onset is found to the sample
    assert onset == pytest.approx(2000.0, abs=dt), path
    assert best.chi2 < late.chi2 and {t.hyp.id for t in best.terms} == {"constant:h", "sensor_bias:y"}
    assert best.profile["term"] == "constant:h" and best.profile["std_white_s"] < dt
