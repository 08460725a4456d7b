"""Concealed-effect generator: effect parsing, onsets, offsets, noise and channel selection."""

import numpy as np
import pytest

from semidae.core.data.synth import EffectError, parse_effect, synthesize
from semidae.core.learning.train import DEFAULT_SIGMA


def test_parse_effect_forms():
    e = parse_effect("lift_coefficient=scale:0.9@onset_s=30")
    assert (e.id, e.params, e.onset_s) == ("lift_coefficient", {"scale": 0.9}, 30.0)
    assert parse_effect("lift_coefficient=failure").flags == ("failure",)
    assert parse_effect("aero_force_scale=0.95").params == {"scale": 0.95}
    assert parse_effect("sensor_bias=A_deg:0.01,V_mps=0.2").params == {"A_deg": 0.01, "V_mps": 0.2}
    assert parse_effect("gravity_j2").params == {}


@pytest.mark.parametrize("text, word", [
    ("bogus", "unknown id"), ("lift_coefficient=size:2", "unknown parameter"),
    ("gravity_j2@onset_s=10", "onset is allowed only"), ("sensor_bias", "name a channel"),
    ("drag_coefficient=scale:-1", "positive"), ("lift_coefficient=scale:x", "must be a number"),
    ("lift_coefficient=scale:0.9@t=3", "onset_s=SECONDS"),
])
def test_parse_effect_errors_name_the_problem(text, word):
    with pytest.raises(EffectError, match=word):
        parse_effect(text)


def test_onset_truth_equals_nominal_before_and_differs_after():
    _, nominal, _ = synthesize([], seed=2, noise=0.0, steps=150)
    _, truth, info = synthesize(["lift_coefficient=scale:0.9@onset_s=10"], seed=2, noise=0.0, steps=150)
    k = 50  # 10 s / 0.2 s
    for c in ("H_m", "V_mps", "A_deg", "beta_deg"):
        np.testing.assert_array_equal(truth[c][:k], nominal[c][:k])
    # β is re-solved at the onset sample with the new lift: it jumps there
    assert abs(truth["beta_deg"][k] - nominal["beta_deg"][k]) > 0.1
    assert np.max(np.abs(truth["A_deg"][k:] - nominal["A_deg"][k:])) > 10 * DEFAULT_SIGMA["A_deg"]
    assert info["onsets_s"] == {"lift_coefficient": 10.0}


def test_sensor_bias_is_an_exact_offset_and_noise_has_the_stated_sigma():
    _, nominal, _ = synthesize([], seed=3, noise=0.0, steps=400)
    rec, truth, info = synthesize(["sensor_bias=A_deg:0.01"], seed=3, noise=2.0, steps=400,
                                  channels=["V_mps", "A_deg"])
    np.testing.assert_allclose(truth["A_deg"] - nominal["A_deg"], 0.01, atol=1e-12)
    assert rec.channels == ["V_mps", "A_deg"]
    for c in rec.channels:
        e = (rec.columns[c] - truth[c]) / (2.0 * DEFAULT_SIGMA[c])
        # 401 samples: the sample std of unit white noise is within 5 of its std errors (0.035) of 1
        assert abs(np.std(e) - 1.0) < 5 * 0.035
        assert abs(np.mean(e)) < 5 / np.sqrt(401)


def test_synth_is_deterministic_per_seed():
    a, _, _ = synthesize(["drag_coefficient=scale:1.1"], seed=5, steps=60)
    b, _, _ = synthesize(["drag_coefficient=scale:1.1"], seed=5, steps=60)
    c, _, _ = synthesize(["drag_coefficient=scale:1.1"], seed=6, steps=60)
    np.testing.assert_array_equal(a.columns["V_mps"], b.columns["V_mps"])
    assert not np.array_equal(a.columns["V_mps"], c.columns["V_mps"])


def test_cli_synth_writes_csv_and_rejects_bad_effect(tmp_path):
    from semidae.core.interfaces.cli import main
    from semidae.core.data.recordings import read_recording

    out = tmp_path / "rec.csv"
    assert main(["synth", "--effect", "gravity_j2", "--steps", "30", "--channels", "V_mps,A_deg",
                 "--out", str(out), "--truth-out", str(tmp_path / "t.csv")]) == 0
    rec = read_recording(out)
    assert rec.channels == ["V_mps", "A_deg"] and rec.n_steps == 30
    assert len(read_recording(tmp_path / "t.csv").channels) == 7
    assert main(["synth", "--effect", "warp_drive", "--out", str(out)]) == 2
    assert main(["synth", "--channels", "Q_deg", "--out", str(out)]) == 2
