"""A changed constant whose χ² valley is narrow, found by multiple shooting
(core/diagnose/model_shooting.py, used by core/diagnose/model_diagnosis.select and _fit_single).

tests/support/oscillator.toml is a lightly damped mass on a spring (1 Hz, 30 periods in the
record); the truth's spring is 15 % stiffer (k = 45.4 against 39.48 N/m), so the nominal free run
drifts by about two periods over the record. The free-run χ² in k then has a valley about one
period in thirty wide (~3 %) around the truth: the score test, a short fit from the nominal value
and the coarse profile (steps of 5–10 %) all miss it, and before, the diagnosis named the mass
with a sensor scale and the damping (m = 0.87: k/m right, the gain F/m compensated by the
scale). Cut into eight segments with states of their own, the phase cannot drift, and the
change of k is the best single explanation by far.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from semidae.core.data.model_truth import random_steps, recording
from semidae.core.diagnose import model_diagnosis as md
from semidae.core.diagnose.model_shooting import MIN_SEGMENT, SEGMENTS, segments
from semidae.core.learning.train import recorded_from
from semidae.core.models import model_edit as me

SUPPORT = Path(__file__).parent / "support"
N = 599
K_TRUE = 45.4


@pytest.fixture(scope="module")
def oscillator(built):
    return built.model_file(SUPPORT / "oscillator.toml")


def _rec(fm, seed: int, name: str):
    truth = me.set_constants(fm.spec, {"k": K_TRUE})
    return recording(truth, fm, random_steps(fm, N, seed, hold=25), seed + 10, name)


def test_segments_cover_the_record_and_meet_at_their_ends(oscillator):
    rec = recorded_from(_rec(oscillator, 1, "r"), model=oscillator.model)
    pieces = segments(rec)
    assert len(pieces) == min(SEGMENTS, N // MIN_SEGMENT)
    assert pieces[0][0] == 0 and pieces[-1][0] + pieces[-1][1].n_steps == N
    for (a, s), (b, _) in zip(pieces, pieces[1:]):
        assert a + s.n_steps == b  # the next segment starts on this one's last row
        assert s.t0_s == pytest.approx(rec.t0_s + a * rec.dt_s)
        np.testing.assert_array_equal(s.observed["x_meas_m"], rec.observed["x_meas_m"][a:b + 1])
        np.testing.assert_array_equal(s.controls, rec.controls[a:b + 1])
    assert len(segments(rec, 8, 100)) == 5  # fewer, longer pieces on a short record


@pytest.fixture(scope="module")
def recs(oscillator):
    return [_rec(oscillator, 1, "est")], [_rec(oscillator, 2, "hold")]


def test_the_stiffness_change_is_named_alone(oscillator, recs):
    rep = md.diagnose_model(oscillator, *recs)
    assert [e["effect"] for e in rep["explanation"]] == ["constant:k"], rep["selection_path"]
    k = rep["explanation"][0]["parameters"]["k"]
    assert abs(k["value"] - K_TRUE) < 3 * k["std"], k
    h = rep["fit"]["holdout_summary"]
    assert h["improves"] and h["rms_noise_units_corrected"] < 1.3, h  # white noise: ~1 noise unit


@pytest.mark.slow  # the control experiment: a second diagnosis
def test_without_shooting_the_valley_is_missed(oscillator, recs, monkeypatch):
    """The same diagnosis with the shooting ranking and start switched off does not find k alone
    (what the diagnosis named before): the test above depends on the mechanism."""
    monkeypatch.setattr(md, "shooting_gain", lambda *a, **k: 0.0)
    monkeypatch.setattr(md, "fit_constant_shooting", lambda *a, **k: None)
    rep = md.diagnose_model(oscillator, *recs)
    assert [e["effect"] for e in rep["explanation"]] != ["constant:k"]
