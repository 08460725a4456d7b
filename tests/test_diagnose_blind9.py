"""What the blind checks of issue 12's tenth stop (systems written for the check: a two-compartment
pharmacokinetic model, a buck converter, a two-mass drivetrain, a mixing tank with an index-1
outflow, a trammel (two sliders and a rod, index 2)) found, on small synthetic truths of
tests/support/motor.toml (a DC motor, current and speed measured, 50 ms samples).

- **A saturating sensor on a recording with lost samples** was never tried: the saturation's level
  starts at the recorded extreme, taken with ``np.min``/``np.max`` over a channel holding NaN at
  every lost cell, so its bounds were [nan, nan] and both saturation fits of every output failed
  ("bounds must be [low, high] with finite low < high, got [nan, nan]", listed only under
  ``failed_fits``) on four of the five systems. On this motor with 25 % of the speed readings
  clipped at 15 rad/s: before, ``state_limit_high:w`` + ``constant:J`` (holdout 5.2 noise units);
  now the saturation alone (0.86). Clipped at 25 rad/s (10 % of the readings, up to 40 σ) the
  nominal residual's AR(2) noise model (lag-1 0.97) took the clipping for colour and the diagnosis
  said "no significant mismatch"; now a channel the nominal predicts beyond its recorded range
  more often than its noise model allows keeps a white noise model
  (:func:`semidae.core.diagnose.model_noise.beyond_recorded_range`, eleventh stop).
- **An actuator that saturates** (the trammel's motor force limited to ±5 N under commands to
  ±6.4 N) had no hypothesis: ``constant:m1`` from an onset plus two neural terms were named
  (holdout 49.5 → 5.6 noise units). ``control_saturation_high:u`` / ``_low:u`` (the system sees
  min(u, level) / max(u, level), the level starting inside the commands) are now hypotheses of
  every control among the mismatch's located drivers, probed by a fit like a sensor's saturation.
- **A time column in hours** for a file written in seconds (the PK record at 0.1 h against
  ``dt_s = 360``) ran, integrated on the recording's grid, and named additive terms; now
  report.json ``warnings`` and the command line name the recording and the two steps.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from semidae.core.data.model_truth import random_steps, recording
from semidae.core.data.recordings import from_arrays
from semidae.core.diagnose.hypotheses import actuator_limits, library
from semidae.core.diagnose.model_diagnosis import command_extremes, diagnose_model, recorded_extremes
from semidae.core.learning.train import recorded_from
from semidae.core.models import model_edit as me

SUPPORT = Path(__file__).parent / "support"
N = 400
LEVEL = 15.0  # rad/s: where the truth's tachometer saturates (the speed spans about ±45; ~25 % of the samples clipped)
LOST = 0.08


@pytest.fixture(scope="module")
def motor(built):
    return built.model_file(SUPPORT / "motor.toml")


def _saturated(fm, seed: int, name: str, level: float | None = LEVEL):
    """The tachometer reads min(w, level) + noise; 8 % of each channel's cells are empty."""
    rec = recording(fm.spec, fm, random_steps(fm, N, seed, hold=20), seed, name, noise=0.0)
    rng = np.random.default_rng(seed + 3)
    for c, s in fm.sigma.items():
        x = rec.columns[c]
        if c == "w_meas_radps" and level is not None:
            x = np.minimum(x, level)
        x = x + rng.normal(0.0, s, len(x))
        x[rng.random(len(x)) < LOST] = np.nan
        rec.columns[c] = x
    return rec


def test_the_recorded_extremes_leave_lost_samples_out(motor):
    rec = _saturated(motor, 1, "r")
    got = recorded_extremes(motor, [recorded_from(rec, model=motor.model)])
    w = rec.columns["w_meas_radps"]
    assert np.isnan(w).any()
    assert got["w_meas"] == (np.nanmin(w), np.nanmax(w))
    hyps = {h.id: h for h in library(motor.spec, motor.setup.dt_s, extremes=got)}
    (p,) = hyps["sensor_saturation_high:w_meas"].params
    assert np.isfinite(p.bounds).all() and p.bounds[0] < p.neutral < p.bounds[1]


def test_a_saturating_sensor_is_named_on_a_recording_with_gaps(motor):
    """End to end: before, the saturation fits failed and a neural term / constants were left to
    explain the clipped speed; now the saturation is named alone, its level within 3σ."""
    rep = diagnose_model(motor, [_saturated(motor, 2, "est")], [_saturated(motor, 3, "hold")])
    assert not rep["failed_fits"], rep["failed_fits"][:2]
    assert [e["effect"] for e in rep["explanation"]] == ["sensor_saturation_high:w_meas"], rep["selection_path"]
    (par,) = rep["explanation"][0]["parameters"].values()
    assert abs(par["value"] - LEVEL) < 3 * par["std"] + 1e-9, par
    assert rep["fit"]["holdout_summary"]["rms_noise_units_corrected"] < 1.3


V_LIMIT = 5.0  # V: the drive's highest output under commands up to ~9.6 V


def test_an_actuator_saturation_is_named_with_its_level(motor):
    """The drive delivers min(V, 5 V): named alone, the level within 3σ; its holdout to the noise."""
    truth = me.substitute(motor.spec, {"V": f"min(V, {V_LIMIT})"})

    def rec(seed, name):
        return recording(truth, motor, random_steps(motor, N, seed, hold=20), seed, name)

    est = rec(4, "est")
    lo, hi, span = command_extremes(motor, [recorded_from(est, model=motor.model)])["V"]
    u = est.columns["V_V"][:-1]
    assert lo == pytest.approx(np.quantile(u, 0.1)) and hi == pytest.approx(np.quantile(u, 0.9))
    assert span == pytest.approx(u.max() - u.min()) and hi > V_LIMIT
    rep = diagnose_model(motor, [est], [rec(5, "hold")])
    assert [e["effect"] for e in rep["explanation"]] == ["control_saturation_high:V"], rep["selection_path"]
    (par,) = rep["explanation"][0]["parameters"].values()
    assert abs(par["value"] - V_LIMIT) < 3 * par["std"], par
    assert rep["fit"]["holdout_summary"]["rms_noise_units_corrected"] < 1.3
    assert [h.id for h in actuator_limits(motor.spec, {"V": (lo, hi, span)}, ["V", "w"])] == [
        "control_saturation_high:V", "control_saturation_low:V"]
    assert actuator_limits(motor.spec, {"V": (lo, hi, span)}, ["w", "i"]) == []  # not a located driver
    assert actuator_limits(motor.spec, {"V": (lo, hi, span)}, ["V"], exclude=("control_saturation",)) == []
    r = recorded_from(est, model=motor.model)
    held = replace(r, controls=np.full_like(r.controls, 2.0))
    assert command_extremes(motor, [held]) == {}  # a held command shows no limit
    two = replace(r, controls=np.where(np.arange(N + 1) < 300, 2.0, 4.0)[:, None])
    assert command_extremes(motor, [two])["V"] == (4.0, 2.0, 2.0)  # a quantile at an extreme: the next level


def test_a_recording_sampled_off_the_files_step_is_warned_of(motor):
    """A recording whose time column is in hours (or minutes) for a file written in seconds is
    integrated on its own grid and nothing fails: now the report says so, naming the recording."""
    from semidae.core.diagnose.model_diagnosis import sample_step_warnings

    rec = _saturated(motor, 6, "ok", None)
    in_minutes = from_arrays(rec.t_s / 60.0, rec.columns, name="in_minutes", schema=rec.schema)
    assert sample_step_warnings(motor, {"recordings": [rec], "holdouts": []}) == []
    (w,) = sample_step_warnings(motor, {"recordings": [rec], "holdouts": [in_minutes]})
    assert w.startswith("holdouts: recording 'in_minutes' is sampled every 0.000833333 s, 60× smaller than "
                        "the model file's integrator.dt_s = 0.05 s"), w
    assert "in seconds" in w


def _ar_noise(fm, rec, seed: int, rho: float = 0.8):
    """Each channel's declared σ as AR(1) noise of lag-1 correlation ``rho`` (marginal σ kept)."""
    rng = np.random.default_rng(seed)
    for c, sg in fm.sigma.items():
        e = np.zeros(len(rec.columns[c]))
        w = rng.normal(0.0, sg * np.sqrt(1 - rho**2), len(e))
        e[0] = rng.normal(0.0, sg)
        for k in range(1, len(e)):
            e[k] = rho * e[k - 1] + w[k]
        rec.columns[c] = rec.columns[c] + e
    return rec


def test_a_sensor_clipped_on_a_tenth_of_its_readings_is_not_taken_for_coloured_noise(motor):
    """Clipped at 25 rad/s (10 % of the readings): before, AR(2) noise (lag-1 0.97) and "no
    significant mismatch"; now the tachometer keeps a white noise model, for the reason the report
    gives, and the saturation is named alone, its level within 3σ."""
    from semidae.core.diagnose import model_noise

    level = 25.0
    rep = diagnose_model(motor, [_saturated(motor, 3, "est", level)], [_saturated(motor, 4, "hold", level)])
    assert rep["mismatch_detected"], rep["noise"]["channels"]
    why = rep["noise"]["kept_white"]["w_meas_radps"]["note"]
    assert "beyond the recorded range" in why, why
    assert [e["effect"] for e in rep["explanation"]] == ["sensor_saturation_high:w_meas"], rep["selection_path"]
    (par,) = rep["explanation"][0]["parameters"].values()
    assert abs(par["value"] - level) < 3 * par["std"], par
    # the rule alone: the clipped tachometer is beyond its range, the current sensor is not
    f = rep["_internal"]["nominal_fit"]
    recs = f.objective.recordings
    rows = [(i, c) for i, r in enumerate(recs) for c in sorted(r.observed)]
    n_rows = [len(recs[i].observed[c]) for i, c in rows]
    used = np.concatenate([np.isfinite(recs[i].observed[c]) for i, c in rows])
    from semidae.core.diagnose.model_fit import data_residual
    from semidae.core.diagnose.noise import NoiseModel

    white = {c: NoiseModel(c, np.zeros(0), 1.0, f.objective.sigma[c], 0.05, 400) for c in ("i_meas_A", "w_meas_radps")}
    starts = np.cumsum([0] + n_rows[:-1]).astype(int)
    got = model_noise.beyond_recorded_range(data_residual(f), rows, starts, n_rows, recs, f.objective.sigma, used,
                                            white)
    assert set(got) == {"w_meas_radps"} and got["w_meas_radps"] > 0.03, got


def test_a_null_with_coloured_noise_keeps_its_ar_models_and_stays_quiet(motor):
    """The truth is the nominal model, the noise AR(1) with lag-1 0.8: no channel is predicted
    beyond its recorded range (the rule's false-alarm rate is below its binomial level), the AR
    models stay, no alarm."""
    recs = [_ar_noise(motor, recording(motor.spec, motor, random_steps(motor, N, s, hold=20), s, n, noise=0.0), s + 9)
            for s, n in ((21, "est"), (22, "hold"))]
    rep = diagnose_model(motor, recs[:1], recs[1:])
    assert not rep["mismatch_detected"], rep["test"]
    assert rep["noise"]["kept_white"] == {}
    assert all(v["order"] >= 1 for v in rep["noise"]["channels"].values()), rep["noise"]["channels"]
