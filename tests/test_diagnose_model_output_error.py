"""The model-file choice among hypotheses under coloured noise: the output-error iteration
(core/diagnose/model_diagnosis.py: output_error_selection; docs/diagnosis-any-model.md).

Round 0 chooses by the plain BIC; then each channel's noise model is estimated from the residual
of the selected correction and the choice is made again by the BIC on residuals prewhitened by it
(one noise model for every hypothesis) until the selection repeats. The cases are those that broke
the two simpler rules: the plain BIC under AR(1) ρ = 0.7 noise takes a neural term (or extra
constants) for the heater's h = 2.4 W/K and accepts terms on nulls; whitening by the *nominal*
residual's noise model turned the heater's missing bump into constant:T_amb.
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
