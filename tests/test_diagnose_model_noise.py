"""The model-file diagnosis on coloured noise and spikes (issue 13): the vehicle's noise models.

A null recording of tests/support/heater.toml (the file is the truth) with AR(1) sensor noise of
lag-1 correlation 0.7: the white-noise-only pipeline alarms (its whiteness test sees the colour
as structure), ``noise_model="auto"`` fits an AR(1) noise model, tests the whitened
residual and says "no significant mismatch" (``auto`` is the default, as for the vehicle). Spikes are found, listed with their size, and
raise no alarm. The false-alarm rate over 50 nulls per condition is
benchmarks/bench_diagnose_model_calibration.py's. The choice among hypotheses under coloured noise
(the output-error iteration) is tested at the end.
"""

import sys
from pathlib import Path

import numpy as np
import pytest

from semidae.core.data.model_truth import random_steps, recording
from semidae.core.diagnose import hypotheses as hy
from semidae.core.diagnose import model_diagnosis as md
from semidae.core.diagnose.model_diagnosis import diagnose_model
from semidae.core.diagnose.model_fit import Setting, Term, data_residual, fit_terms, recorded_residual
from semidae.core.models import model_edit as me

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from _corrupt import ar1_noise  # noqa: E402

SUPPORT = Path(__file__).parent / "support"
N = 400


@pytest.fixture(scope="module")
def heater(built):
    return built.model_file(SUPPORT / "heater.toml")


def _null(fm, seed: int, rho: float = 0.0):
    u = random_steps(fm, N, 1, hold=30)
    rec = recording(fm.spec, fm, u, seed, "null", noise=0.0)
    rec.columns["y_K"] = rec.columns["y_K"] + fm.sigma["y_K"] * ar1_noise(N + 1, rho, np.random.default_rng(seed))
    return rec


@pytest.mark.slow  # two full diagnoses with the AR order search: ~7 s
def test_coloured_noise_null_does_not_alarm_where_white_only_does(heater):
    rec = _null(heater, 502, rho=0.7)
    white = diagnose_model(heater, [rec], noise_model="white", robust="none")
    assert white["mismatch_detected"] is True  # the colour taken for structure
    rep = diagnose_model(heater, [rec], noise_model="auto")
    assert rep["mismatch_detected"] is False, rep["test"]
    assert rep["explanation"] == []
    ch = rep["noise"]["channels"]["y_K"]
    assert rep["noise"]["model"] == "auto" and ch["order"] >= 1
    # lag-1 correlation of the fitted model: 0.7 within 4 standard errors √((1 − ρ²)/n) of AR(1)
    assert abs(ch["lag1_correlation"] - 0.7) < 4 * np.sqrt((1 - 0.7**2) / N)
    # σ of the noise, K: the declared 0.05 within 4 standard errors of a variance estimate
    # from n samples of AR(1) noise (relative sd √((1 + ρ²)/(1 − ρ²) / (2n)))
    assert abs(ch["sigma"] / 0.05 - 1) < 4 * np.sqrt((1 + 0.49) / (1 - 0.49) / (2 * N))
    assert ch["bandwidth_hz"] < 0.5 / 10.0  # below Nyquist: the spectrum is not flat
    assert rep["test"]["whiteness"]["statistic"] < rep["test"]["whiteness"]["threshold"]


def test_calibrated_constant_sigma_corrected_for_coloured_residuals(heater):
    """h calibrated on a ρ = 0.7 null: with ``auto`` its σ is the output-error correction for the
    AR(1) residual (HypFit.std). A slow column's least-squares variance under AR(1) noise is
    (1 + ρ)/(1 − ρ) times the white one in the limit of a constant column: 2.38× in σ at ρ = 0.7,
    2.77× at ρ̂ four standard errors above; h's column (the response to the heater's steps, held
    30 samples) is slower than the noise but not constant, so the ratio is below that (2.04–2.70
    over the 20 recordings of ``bench_diagnose_model_calibration.py --coverage``, RMS z 0.91 with
    the correction against 2.02 without). Bounds: (1.6, 2.8)."""
    rec = _null(heater, 502, rho=0.7)
    auto = diagnose_model(heater, [rec], noise_model="auto", calibrate=("h",))
    white = diagnose_model(heater, [rec], noise_model="white", calibrate=("h",))
    sa, sw = auto["fit"]["calibrated_std"]["h"], white["fit"]["calibrated_std"]["h"]
    assert 1.6 < sa / sw < 2.8, (sa, sw)
    assert auto["fit"]["calibrated"]["h"] == pytest.approx(white["fit"]["calibrated"]["h"], abs=2 * sw)


def test_spikes_are_listed_with_their_size_and_raise_no_alarm(heater):
    rec = _null(heater, 503)
    rows = [40, 155, 222, 283]  # in the first three quarters (the last is the holdout), off the switches
    signs = [1.0, -1.0, 1.0, -1.0]
    for k, s in zip(rows, signs):
        rec.columns["y_K"][k] += s * 20 * heater.sigma["y_K"]
    rep = diagnose_model(heater, [rec], noise_model="auto")
    assert rep["mismatch_detected"] is False, rep["test"]
    listed = {o["row"]: o for o in rep["noise"]["outliers"]}
    assert sorted(listed) == rows
    for k, s in zip(rows, signs):
        # size in σ of the noise: 20 σ, less the deviation's own noise (a few σ at most)
        assert abs(abs(listed[k]["size_sigma"]) - 20) < 4 and np.sign(listed[k]["size_sigma"]) == s
        # Huber: k / |z|, k = 2; the score z is the deviation from the neighbours' median over its
        # robust scale (≈ 1.2 σ: the median of four noisy neighbours is noisy itself), so |z| > 8
        assert listed[k]["weight"] == pytest.approx(2 / listed[k]["score"]) and listed[k]["score"] > 8
    with pytest.raises(ValueError, match="noise_model"):
        diagnose_model(heater, [rec], noise_model="pink")

# ------------------------------------------------------------------------------ the choice among hypotheses
# The model-file choice among hypotheses under coloured noise: the output-error iteration
# (core/diagnose/model_diagnosis.py: output_error_selection; docs/diagnosis-any-model.md).
#
# Round 0 chooses by the plain BIC; then each channel's noise model is estimated from the residual
# of the selected correction and the choice is made again by the BIC on residuals prewhitened by it
# (one noise model for every hypothesis) until the selection repeats. The cases are those that broke
# the two simpler rules: the plain BIC under AR(1) ρ = 0.7 noise takes a neural term (or extra
# constants) for the heater's h = 2.4 W/K and accepts terms on nulls; whitening by the *nominal*
# residual's noise model turned the heater's missing bump into constant:T_amb.


def _recording(fm, truth, seed: int, rho: float, controls_seed: int | None = None):
    """``truth`` recorded with the controls of seed ``controls_seed`` (default ``seed``) and AR(1)
    noise of lag-1 correlation ρ, marginal σ the file's (the benchmark's recordings)."""
    u = random_steps(fm, N, seed if controls_seed is None else controls_seed, hold=30)
    rec = recording(truth, fm, u, seed, f"r{seed}", noise=0.0)
    rng = np.random.default_rng(seed + 90001)
    rec.columns["y_K"] = rec.columns["y_K"] + fm.sigma["y_K"] * ar1_noise(N + 1, rho, rng)
    return rec


def test_h_is_named_alone_under_ar1_noise(heater):
    """h = 2.4 W/K (nominal 2) under AR(1) ρ = 0.7 noise, seed 5001 with holdout 5501 of
    ``bench_diagnose_model_calibration.py --selection``: the plain BIC takes a neural term of T
    for it (the noise's slow wander rewards slow columns); the whitened rounds name h alone,
    within 3σ, and the selection repeats. The noise model of the kept selection's residual is the
    sensor's: lag-1 0.7 within 4 standard errors √((1 − ρ²)/n)."""
    truth = me.set_constants(heater.spec, {"h": 2.4})
    rec, hold = _recording(heater, truth, 5001, 0.7), _recording(heater, truth, 5501, 0.7)
    rep = diagnose_model(heater, [rec], [hold], noise_model="auto")
    oe = rep["noise"]["output_error"]
    assert [e["effect"] for e in rep["explanation"]] == ["constant:h"], oe["rounds"]
    p = rep["explanation"][0]["parameters"]["h"]
    assert abs(p["value"] - 2.4) < 3 * p["std"], p
    assert oe["rounds"][0]["selected"] != "constant:h"  # the plain BIC's choice (what there was before)
    assert oe["converged"] and oe["chosen_round"] >= 1
    assert [r["selected"] for r in oe["rounds"][oe["chosen_round"]:]] == ["constant:h"] * (len(oe["rounds"]) - oe["chosen_round"])
    ch = oe["noise_of_selection"]["channels"]["y_K"]
    n = N - 30  # the valid rows: all but a few
    assert abs(ch["lag1_correlation"] - 0.7) < 4 * np.sqrt((1 - 0.7**2) / n), ch
    # the holdout in σ of the noise itself: RMSE / the noise model's marginal σ. The corrected model
    # predicts to the noise level, so it reads 1 within the sampling error of two AR(1) variance
    # estimates (holdout and fit, sd of s/σ ≈ √((1 + ρ²) / (2 (1 − ρ²) n)) ≈ 0.06 each; 4 sd of both).
    # The second-difference σ reads σ √(1 − 4ρ/3 + ρ²/3) = 0.48 σ for AR(1): about 2.1 "noise units".
    hs = rep["fit"]["holdout_summary"]
    sd = np.sqrt((1 + 0.7**2) / (2 * (1 - 0.7**2) * n))
    assert abs(hs["rms_noise_sigma_corrected"] - 1.0) < 4 * np.sqrt(2) * sd, hs
    assert hs["rms_noise_units_corrected"] > 1.5 and "σ of the estimated noise itself" in hs["verdict"], hs
    h0 = rep["fit"]["holdouts"][0]
    assert h0["errors_noise_sigma"]["y_K"]["corrected"] == pytest.approx(
        h0["rmse"]["y_K"]["corrected"] / ch["sigma"], rel=1e-9)
    # the nominal was kept white by the loud-channel rule, and the report says so
    kw = rep["noise"]["kept_white"]["y_K"]
    assert kw["nominal_residual_rms_sigma"] > md.MODEL_ERROR_RMS and "noise model kept white" in kw["note"]
    from semidae.core.diagnose.report import render_html

    page = render_html(rep)
    assert "output-error iteration" in page and "noise model kept white" in page
    # the evidence of the kept fit is the whitened χ²: ‖A(q) r / σ_e‖² on the valid rows, plus the prior rows
    final = rep["_internal"]["final"]
    pw = final.whiten
    assert pw is not None and pw.models["y_K"].p >= 1
    e = pw(data_residual(final))
    assert final.evidence_chi2 == pytest.approx(float(e @ e + final.r[e.size:] @ final.r[e.size:]), rel=1e-12)


@pytest.mark.slow  # two diagnoses, each choosing with neural steps on a null: ~10 s quiet
def test_a_forced_choice_on_a_coloured_null_accepts_nothing(heater, monkeypatch):
    """A null (the file is the truth) under AR(1) ρ = 0.7 noise, the choice forced although no test
    rejects: the plain BIC alone (no whitened round) accepts terms that follow the noise; the
    iteration accepts nothing (seed 6000 of the benchmark's forced selection)."""
    rec, hold = _recording(heater, heater.spec, 6000, 0.7), _recording(heater, heater.spec, 6500, 0.7)
    rep = diagnose_model(heater, [rec], [hold], noise_model="auto", force_selection=True)
    assert rep["mismatch_detected"] is False
    assert rep["explanation"] == [], rep["noise"]["output_error"]["rounds"]
    assert rep["noise"]["output_error"]["converged"]
    monkeypatch.setattr(md, "OE_ROUNDS", 0)
    plain = diagnose_model(heater, [rec], [hold], noise_model="auto", force_selection=True)
    assert plain["explanation"] != []  # the test can fail: the plain BIC accepts something here


@pytest.mark.slow  # one diagnosis with the neural step and the formula: ~3 s quiet, as the file test's bump
def test_the_missing_bump_stays_a_function_of_t(heater):
    """The heater's missing bump −3e-3 exp(−((T − 330)/8)²) in T' (white noise, the file test's
    recording): the nominal residual (19 σ) is kept white; the neural term (or its formula) is
    chosen by round 0 and the noise model of its residual is white, so the choice stands, holdout
    within ~1σ (what whitening by the nominal's AR(3) turned into constant:T_amb at 7.5 σ)."""
    truth = me.add_term(heater.spec, "T", "-3e-3*exp(-((T - 330)/8)**2)")
    rec = recording(truth, heater, random_steps(heater, N, 1, hold=30), 7, "est")
    rep = diagnose_model(heater, [rec])
    assert [e["effect"] for e in rep["explanation"]] in (["formula:T"], ["additive_neural:T"])
    assert rep["fit"]["holdout_summary"]["rms_noise_units_corrected"] < 1.2
    oe = rep["noise"]["output_error"]
    assert oe["chosen_round"] == 0 and oe["converged"]
    assert oe["noise_of_selection"]["channels"]["y_K"]["order"] == 0


def test_the_whitened_evidence_of_a_sensor_delay_is_on_the_readings_as_recorded(heater):
    """A sensor a quarter sample late (the readings y(t) = h(t − d) + e, h the file's output
    interpolated linearly, white e of the file's σ). The fit compares the interpolated readings
    y'(t) = y(t + d) = 0.75 y(t) + 0.25 y(t + dt) with h(t), which takes
    1 − 0.75² − 0.25² = 37.5 % of the noise's variance away: its own residual has variance 0.625;
    the residual against the readings as recorded (h(t − d) against y(t)) that of the noise, 1 —
    each within 4 standard errors √(2/n) of a variance estimate."""
    from semidae.core.learning.train import recorded_from

    rec = recording(heater.spec, heater, random_steps(heater, N, 41, hold=30), 41, "late", noise=0.0)
    dt = float(rec.t_s[1] - rec.t_s[0])
    h = rec.columns["y_K"]
    late = np.interp(rec.t_s - 0.25 * dt, rec.t_s, h)
    rec.columns["y_K"] = late + heater.sigma["y_K"] * np.random.default_rng(41).standard_normal(len(h))
    recs = [recorded_from(rec, ["y_K"], heater.model)]
    setting = Setting(heater.spec, recs, {"y_K": float(heater.sigma["y_K"])})
    hyp = next(x for x in hy.library(heater.spec, dt) if x.id == "sensor_delay:y")
    f = fit_terms(setting, [Term(hyp, delay_s=0.25 * dt)])
    nominal = fit_terms(setting, [])
    se = 4 * np.sqrt(2 / (N + 1))
    assert abs(np.var(data_residual(f)) / 0.625 - 1) < se
    assert abs(np.var(recorded_residual(f)) - 1) < se
    assert np.array_equal(recorded_residual(nominal), data_residual(nominal))  # no delay: the residual itself
