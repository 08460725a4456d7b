"""What the blind checks of issue 12 (systems written for the check: a Li-ion cell, a quarter car, a
heated room, a supercapacitor node (index 1), a trolley on a rail (index 2)) found, on small
synthetic truths of tests/support/motor.toml (a DC motor, current and speed measured).

- A **delayed sensor** was evaluated against its held last reading: the sensor's reading at t + d
  is compared with the model at t, and the last d/Δt rows have no reading at t + d, so the held
  last one counted an error of about (speed × d) there. The trolley's encoder, delayed 0.1 s,
  named right, read 3.75 noise units on its holdout (2.55 without those rows), and the holdout
  overlay drew the corrected model undelayed (on top of the nominal one).
- A **holdout without outputs** (only t and the controls) ran and said "the correction does not
  carry over to the holdout (nan → nan)".
- A header cell without its unit suffix, or a file separated by semicolons, was only "unknown column".
"""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from semidae.core.data.model_truth import random_steps, recording
from semidae.core.data.recordings import RecordingError, from_arrays, read_recording
from semidae.core.diagnose.hypotheses import delayed, library
from semidae.core.diagnose.model_diagnosis import diagnose_model
from semidae.core.diagnose.model_fit import widened_delays
from semidae.core.diagnose.model_report import as_sensed
from semidae.core.learning.train import recorded_from

SUPPORT = Path(__file__).parent / "support"
N = 400
DELAY_S = 0.15  # three samples of the motor's 50 ms


@pytest.fixture(scope="module")
def motor(built):
    return built.model_file(SUPPORT / "motor.toml")


def _delayed_recording(fm, seed: int, name: str, delay_s: float = DELAY_S):
    """The tachometer reports w(t − delay_s); the drive voltage steps every 10 samples, up to the end."""
    u = random_steps(fm, N, seed, hold=10)
    rec = recording(fm.spec, fm, u, seed, name, noise=0.0)
    t = rec.t_s
    rng = np.random.default_rng(seed + 7)
    for c, s in fm.sigma.items():
        x = rec.columns[c]
        if c == "w_meas_radps":
            x = np.interp(t - delay_s, t, x)
        rec.columns[c] = x + rng.normal(0.0, s, len(t))
    return rec


def test_a_delayed_reading_past_the_record_is_left_out_of_evaluation(motor):
    rec = recorded_from(_delayed_recording(motor, 1, "r"), model=motor.model)
    hyp = next(h for h in library(motor.spec, motor.setup.dt_s) if h.id == "sensor_delay:w_meas")
    held = delayed(rec, hyp, DELAY_S, motor.model).observed["w_meas_radps"]
    left = delayed(rec, hyp, DELAY_S, motor.model, past_end="missing").observed["w_meas_radps"]
    n_past = int(round(DELAY_S / motor.setup.dt_s))  # rows whose t + d lies after the last sample
    assert np.isnan(left[-n_past:]).all() and np.isfinite(left[:-n_past]).all()
    np.testing.assert_array_equal(left[:-n_past], held[:-n_past])
    np.testing.assert_array_equal(held[-n_past:], rec.observed["w_meas_radps"][-1])  # the fits' rows: unchanged
    with pytest.raises(ValueError, match="past_end"):
        delayed(rec, hyp, DELAY_S, motor.model, past_end="drop")


def test_the_overlay_shows_a_delayed_sensor_as_it_reports(motor):
    """``as_sensed``: the corrected prediction of a delayed channel is the model's output at t − d."""
    rec = recorded_from(_delayed_recording(motor, 2, "r"), model=motor.model)
    t = rec.t0_s + rec.dt_s * np.arange(rec.n_steps + 1)
    pred = {"w_meas_radps": np.sin(t), "i_meas_A": np.cos(t)}
    term = SimpleNamespace(hyp=SimpleNamespace(kind="sensor_delay", target="w_meas"), delay_s=DELAY_S)
    f = SimpleNamespace(terms=[term], fm=motor)
    out = as_sensed(f, [pred], [rec])[0]
    k = t >= DELAY_S
    np.testing.assert_allclose(out["w_meas_radps"][k], np.sin(t[k] - DELAY_S), atol=1e-12)
    np.testing.assert_array_equal(out["i_meas_A"], pred["i_meas_A"])
    np.testing.assert_array_equal(pred["w_meas_radps"], np.sin(t))  # the input is not changed


@pytest.mark.parametrize("delay_s", [DELAY_S, 2.6 * 0.05, pytest.param(7.5 * 0.05, marks=pytest.mark.slow)])
def test_a_named_sensor_delay_predicts_its_holdout_to_the_noise(motor, delay_s):
    """End to end, white noise: the delay named alone, and its holdout error that of white noise
    of the estimated σ (1 noise unit; before, the held last reading added ~ (Δw over d)² on the last
    rows). The nominal residual's AR model is strongly coloured here (lag-1 ~0.9, the delay's
    mismatch): before, the delay's whitened score gain was compared with the constants' plain
    short-fit gains, it was never fitted, and a tachometer saturation at 15.7 rad/s was named
    (holdout 5.9 → 18.6 σ). 7.5 samples lies beyond the first grid (≤ 5 samples): the grid is
    widened (×1.5, ×2) while its longest delay fits best, and the value gets a σ. 2.6 samples lies
    between grid points: the best one's neighbourhood is refined (``model_fit.refined_delay``) on
    the χ² against the readings as recorded; before, the delay was reported as the grid's 0.15 s
    with a σ of 0.001 s, 20 σ from the truth."""
    rep = diagnose_model(motor, [_delayed_recording(motor, 3, "est", delay_s)],
                         [_delayed_recording(motor, 4, "hold", delay_s)])
    assert [e["effect"] for e in rep["explanation"]] == ["sensor_delay:w_meas"], rep["selection_path"]
    d = rep["explanation"][0]["parameters"]["delay_s"]
    assert abs(d["value"] - delay_s) < 3 * d["std"] and 0 < d["std"] < 0.1 * delay_s, d
    err = rep["fit"]["holdouts"][0]["errors_noise_units"]["w_meas_radps"]
    assert err["nominal"] > 5, err
    # the holdout's error is the sensor noise's, seen through the delay's linear interpolation
    # between two readings (fraction f of a sample: σ √(f² + (1 − f)²))
    f = delay_s / 0.05 % 1.0
    noise = motor.sigma["w_meas_radps"] * np.sqrt(f**2 + (1 - f) ** 2)
    rmse = rep["fit"]["holdouts"][0]["rmse"]["w_meas_radps"]["corrected"]
    assert 0.8 * noise < rmse < 1.2 * noise, (rmse, noise)
    ov = rep["holdout_overlay"]["channels"]["w_meas_radps"]
    y = np.array([np.nan if v is None else v for v in ov["recorded"]], float)
    cor = np.array(ov["corrected"], float)
    k = int(np.ceil(delay_s / 0.05))  # before the record, the first prediction is held
    # the curve drawn is the one judged: the readings as recorded about it by the sensor's σ
    assert np.sqrt(np.nanmean((y[k:] - cor[k:]) ** 2)) < 1.2 * motor.sigma["w_meas_radps"]


def test_a_half_sample_sensor_delay_earns_nothing_on_a_null(motor):
    """White noise, truth = model: a sensor delay of half a sample makes the fit compare readings
    averaged over two samples, whose noise variance is halved, so its plain χ² drops by about a
    quarter of the channel's samples — a chemostat's substrate sensor got a half-sample delay
    named that way. The BIC's χ² (:attr:`HypFit.evidence_chi2`, :attr:`HypFit.recorded_chi2`)
    compares h(t − d) with the readings as recorded: a delay that explains nothing gains at most
    what one free parameter gains by chance (χ²₁: below 10 with probability 0.998)."""
    from semidae.core.diagnose.model_fit import Setting, Term, fit_terms

    u = random_steps(motor, N, 30, hold=N)  # one voltage step: a slow signal, as the chemostat's
    rec = recorded_from(recording(motor.spec, motor, u, 30, "null"), model=motor.model)
    setting = Setting(motor.spec, [rec], dict(motor.sigma))
    nominal = fit_terms(setting, [], None)
    hyp = next(h for h in library(motor.spec, motor.setup.dt_s) if h.id == "sensor_delay:w_meas")
    half = fit_terms(setting, [Term(hyp, delay_s=0.5 * motor.setup.dt_s)], nominal)
    assert half.chi2 < nominal.chi2 - 0.15 * (N + 1)  # the interpolated readings: their noise averaged
    assert half.evidence_chi2 == half.recorded_chi2 > nominal.chi2 - 10.0


def test_the_delay_grid_is_widened_only_from_its_edge():
    assert widened_delays([0.1, 0.2, 0.3], 0.3, 1.0) == [pytest.approx(0.45), pytest.approx(0.6)]
    assert widened_delays([0.1, 0.2, 0.3], 0.2, 1.0) == []
    assert widened_delays([0.1, 0.2, 0.3], 0.3, 0.5) == [pytest.approx(0.45)]
    assert widened_delays([], 0.0, 1.0) == []


def test_a_holdout_without_outputs_is_refused_by_name(motor):
    est = _delayed_recording(motor, 5, "est")
    bare = from_arrays(est.t_s, {"V_V": est.columns["V_V"]}, name="bench_hold", schema=est.schema)
    with pytest.raises(ValueError, match=r"holdouts: recording 'bench_hold' has no sample .*i_meas_A"):
        diagnose_model(motor, [est], [bare])
    with pytest.raises(ValueError, match="test: recording 'bench_hold'"):
        diagnose_model(motor, [est], [], [bare])
    with pytest.raises(RecordingError, match="only 0 sample"):  # an output column with every cell empty
        from_arrays(est.t_s, {"V_V": est.columns["V_V"], "w_meas_radps": np.full(len(est.t_s), np.nan)},
                    schema=est.schema)


@pytest.mark.parametrize("header, hint", [
    ("t,V_V,w_meas", "did you mean 'w_meas_radps'? a column's name carries its unit"),
    ("t,V_V,w_mesa_radps", "did you mean 'w_meas_radps'?"),
    ("t;V_V;w_meas_radps", "separated by semicolons"),
])
def test_an_unknown_header_cell_gets_a_hint(motor, header, hint):
    from semidae.core.data.recordings import model_schema

    text = header + "\n" + "\n".join(f"{0.05 * k},1.0,2.0".replace(",", ";" if ";" in header else ",")
                                     for k in range(5)) + "\n"
    with pytest.raises(RecordingError, match="unknown column") as exc:
        read_recording(text, schema=model_schema(motor.model, motor.sigma))
    assert hint in str(exc.value) and exc.value.row == 1


def test_a_slow_sensors_sigma_comes_from_the_nominal_residual(motor):
    """The current sensor read every 4th row: the current jumps at every voltage step (L/R is one
    sample), so the recording's own second differences over 4 rows read several times the sensor's
    σ (a quarter car's travel sensor at 1/4 of the rate: 0.0044 m for 0.0005 m, its damper change
    then named with a wheel-mass change beside it). The nominal residual's second differences
    (the vehicle's rule) give the σ; no alarm on this null."""
    from semidae.core.diagnose.model_diagnosis import noise_levels

    def slow(seed, name):
        rec = recording(motor.spec, motor, random_steps(motor, N, seed, hold=10), seed, name)
        x = rec.columns["i_meas_A"].copy()
        x[np.arange(len(x)) % 4 != 0] = np.nan
        rec.columns["i_meas_A"] = x
        return rec

    est = slow(8, "est")
    raw = noise_levels([recorded_from(est, model=motor.model)], motor, "data")["i_meas_A"]
    true = motor.sigma["i_meas_A"]
    assert raw > 2 * true  # what the recording's own second differences say
    rep = diagnose_model(motor, [est], [slow(9, "hold")])
    assert not rep["mismatch_detected"], rep["explanation"]
    assert 0.75 * true < rep["noise"]["sigma"]["i_meas_A"] < 1.25 * true, rep["noise"]["sigma"]
    w = rep["noise"]["sigma"]["w_meas_radps"]  # a complete channel keeps its own estimate
    assert w == pytest.approx(noise_levels([recorded_from(est, model=motor.model)], motor, "data")["w_meas_radps"])


def test_a_fast_complete_channels_sigma_comes_from_the_nominal_residual(motor):
    """A channel recorded at every row whose signal moves within a sample: the drive voltage steps
    at every sample and the current follows within one (L/R = Δt), so the recording's own second
    differences read the current's jumps, ~150× the sensor's σ (the blind quarter car's body
    accelerometer read 0.146 m/s² for 0.05). The nominal residual's second differences give the σ
    (``model_noise.residual_sensor_sigma``): the median estimator's sampling sd at 400 rows is 7 %,
    so within 4 sd of the truth; no alarm on this null."""
    from semidae.core.diagnose.model_diagnosis import noise_levels

    def fast(seed, name):
        return recording(motor.spec, motor, random_steps(motor, N, seed, hold=1), seed, name)

    est = fast(10, "est")
    true = motor.sigma["i_meas_A"]
    assert noise_levels([recorded_from(est, model=motor.model)], motor, "data")["i_meas_A"] > 20 * true
    rep = diagnose_model(motor, [est], [fast(50, "hold")])
    assert not rep["mismatch_detected"], rep["explanation"]
    assert 0.72 * true < rep["noise"]["sigma"]["i_meas_A"] < 1.28 * true, rep["noise"]["sigma"]


def test_a_misspelt_exclusion_is_refused_by_name(motor):
    """``--exclude sensor_dealy`` excluded nothing, silently; now it is refused with the kinds."""
    with pytest.raises(ValueError, match=r"exclude: unknown hypothesis 'sensor_dealy'; .*sensor_delay"):
        library(motor.spec, motor.setup.dt_s, exclude=("sensor_dealy", "constant:b"))
    kept = library(motor.spec, motor.setup.dt_s, exclude=("sensor_delay", "constant:b"))
    assert {h.kind for h in kept} >= {"constant", "sensor_bias"} and "constant:b" not in {h.id for h in kept}
    assert not any(h.kind == "sensor_delay" for h in kept)
    # kinds made outside the library (the state limits) may be named
    library(motor.spec, motor.setup.dt_s, exclude=("state_limit_high", "state_limit_high:w"),
            also_known=("state_limit_high", "state_limit_high:w"))
