"""Readable labels for report.html (core/diagnose/labels.py): no internal ids shown to a reader."""

from __future__ import annotations

from semidae.core.diagnose.labels import candidate_title, holdout_label


def test_candidate_ids_read_as_the_explanations_are_titled():
    assert candidate_title("lift_coefficient:ripple") == "lift coefficient (ripple)"
    assert candidate_title("sensor_bias:T_meas") == "sensor bias (T_meas)"
    assert candidate_title("aero_force_scale") == "aero force scale"


def test_a_stored_recordings_hex_id_becomes_a_number():
    assert holdout_label("de5786abe3dcb1b", 0) == "holdout 1"
    assert holdout_label(None, 2) == "holdout 3"
    assert holdout_label("val_tanks", 0) == "holdout val_tanks"
