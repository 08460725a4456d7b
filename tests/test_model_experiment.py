"""The separating experiment of a model-file diagnosis (core/diagnose/model_experiment.py)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from semidae.core.diagnose.model_experiment import SEPARATES, control_programs, separating_experiment
from semidae.core.learning.train import Recorded

CONTROLS = [SimpleNamespace(low=0.0, high=10.0)]


def _rec(n=101):
    u = np.repeat([[4.0], [6.0]], [n // 2, n - n // 2], axis=0)
    return Recorded("est", 0.0, 0.5, None, {"y_V": np.zeros(n)}, u)


def test_programs_stay_inside_the_declared_range_on_the_records_grid():
    progs = control_programs(_rec(), CONTROLS)
    assert set(progs) == {"random steps", "held low", "held high", "a slow ramp from low to high",
                          "a doublet about the recorded mean"}
    for u in progs.values():
        assert u.shape == (101, 1) and np.all(u >= 0.0) and np.all(u <= 10.0)
    assert np.all(progs["held low"] == 1.0) and np.all(progs["held high"] == 9.0)


def test_the_program_where_the_fits_differ_most_is_proposed():
    # fit "a" responds to the control, fit "b" to its square: they differ most where u is large
    def predict(f, rec):
        u = rec.u[:, 0]
        return {"y_V": u if f == "a" else u**2 / 5.0}

    out = separating_experiment("a", "b", _rec(), CONTROLS, {"y_V": 0.1}, predict)
    best = out["best"]
    by_name = {r["program"]: r["rms_noise_units"] for r in out["top"]}
    assert best["rms_noise_units"] == max(by_name.values()) > SEPARATES
    # held at a level the difference is constant, removed with the difference at the start
    assert "held low" not in by_name or by_name["held low"] < 1e-12
    assert out["text"].startswith(f"record y_V while the controls follow {best['program']}")


def test_confounded_fits_are_said_to_be_confounded_and_failures_skipped():
    def same(f, rec):
        return {"y_V": rec.u[:, 0] * 2.0}

    out = separating_experiment("a", "b", _rec(), CONTROLS, {"y_V": 0.1}, same)
    assert out["best"]["rms_noise_units"] < SEPARATES and "confounded" in out["text"]

    def broken(f, rec):
        return {"y_V": np.full(len(rec.u), np.nan)}

    assert "cannot both be simulated" in separating_experiment("a", "b", _rec(), CONTROLS, {"y_V": 0.1}, broken)["text"]
