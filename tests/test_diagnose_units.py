"""Pieces of the diagnosis: noise estimate, whiteness test calibration and power, onset columns."""

import numpy as np
import pytest

from semidae.core.models.description import default_description
from semidae.core.diagnose import detect, locate
from semidae.core.diagnose.effects import library
from semidae.core.diagnose.residuals import HypothesisObjective, Term, estimate_noise, fit
from semidae.core.data.signals import make_signal
from semidae.core.data.synth import synthesize
from semidae.core.learning.train import DEFAULT_SIGMA, recorded_from


def test_noise_estimate_from_second_differences():
    rec, _, _ = synthesize([], seed=7, noise=2.0)
    est = estimate_noise(recorded_from(rec))
    for c, s in est.items():
        # median-of-squares estimator on ~370 overlapping differences: relative sd about 0.08
        assert abs(s / (2.0 * DEFAULT_SIGMA[c]) - 1) < 0.25, (c, s)


@pytest.mark.slow  # a false-alarm rate from 60 Monte Carlo nulls of 1000 draws each
def test_whiteness_test_false_alarm_rate_and_power():
    rng = np.random.default_rng(0)
    alpha = make_signal("steps", 400, seed=1)
    level, trials = 0.05, 60
    rejections = sum(detect.whiteness_test([(rng.standard_normal(401), alpha) for _ in range(3)], level=level,
                                           draws=1000, seed=k)["reject"] for k in range(trials))
    # binomial(60, 0.05): mean 3, sd 1.7; 11 is beyond 4.6 sd
    assert rejections <= 11
    t = np.linspace(-1, 1, 401)
    structured = [(rng.standard_normal(401) + 0.8 * np.sqrt(3) * t, alpha)]  # slow drift of 0.8 σ RMS
    assert detect.whiteness_test(structured, level=1e-3)["reject"]
    assert detect.variance_ratio(structured[0][0], alpha)[0] > 1.3


@pytest.fixture(scope="module")
def clean_fit():
    nom = default_description()
    rec, truth, _ = synthesize([], seed=4, noise=0.0, steps=200)
    R = recorded_from(rec)
    sigma = {c: DEFAULT_SIGMA[c] for c in R.observed}
    f = fit(HypothesisObjective(nom, [], [R], sigma), max_iterations=4)
    return nom, R, sigma, f


def test_a_hypothesis_objective_leaves_its_model_as_it_was(clean_fit):
    """Evaluating a hypothesis with an onset (segments with different parameters) leaves the
    model's parameters where they were; ``set_theta`` puts the fitted ones in."""
    nom, R, sigma, f = clean_fit
    cand = next(c for c in library(nom, list(R.observed)) if c.key == "lift_coefficient:scale")
    obj = HypothesisObjective(nom, [Term(cand, 12.0)], [R], sigma)
    before = obj.model.parameter_vector(obj.sel).copy()
    th = obj.initial_theta(f.theta[f.objective.init_slice()])
    th[0] *= 1.05
    obj.residuals(th, jacobian=True)
    assert np.array_equal(obj.model.parameter_vector(obj.sel), before)
    obj.set_theta(th)
    assert np.array_equal(obj.model.parameter_vector(obj.sel), th[: obj.n_model])


def test_onset_column_matches_a_simulated_change(clean_fit):
    """The linearised signature of a C_L0 change switching on at 12 s equals the simulated one."""
    nom, R, sigma, f = clean_fit
    lib = library(nom, list(R.observed))
    sc = locate.screen(f, lib)
    cand = next(c for c in lib if c.key == "lift_coefficient:scale")
    col = locate._onset_cols(sc, ["C_L0"], [], 12.0)[:, 0]
    obj = HypothesisObjective(nom, [Term(cand, 12.0)], [R], sigma)
    th = obj.initial_theta(f.theta[f.objective.init_slice()])
    r0, _ = obj.residuals(th)
    d = 1e-4 * th[0]
    th[0] += d
    r1, _ = obj.residuals(th)
    sim = ((r1 - r0) / d)[: obj.n_data]  # data rows (the initial-state prior rows follow)
    # first-order agreement: the remainder is O(d) relative (d = 1e-4 of C_L0)
    assert np.linalg.norm(sim - col) < 2e-3 * np.linalg.norm(sim)
    k = 60  # 12 s at 0.2 s: nothing before the onset
    for (i, c), m, s in zip(sc.rows, sc.n_rows, np.cumsum([0] + sc.n_rows[:-1])):
        assert np.all(col[s:s + k] == 0.0)


def test_clean_data_nominal_fit_has_no_residual(clean_fit):
    _, R, _, f = clean_fit
    # noise-free data from the same model: residual is integrator round-off, far below 1 σ
    assert np.sqrt(np.mean(f.residual**2)) < 1e-3


def test_initial_state_prior_rows_and_what_they_prevent():
    """The prior rows follow the data rows, with Jacobian diag(1/σ0); with A alone they keep an
    initial state the data cannot see (V0) at its navigation value, where the unregularised fit
    lets it wander by many σ0 while trading off a 3 % lift loss against H0."""
    from semidae.core.diagnose.residuals import EST_STATES, INIT_PRIOR_SIGMA, first_row_state
    from semidae.core.models.reentry import STATES

    rec, _, _ = synthesize(["lift_coefficient=scale:0.97"], seed=3, channels=["A_deg"], steps=250)
    R = recorded_from(rec)
    nom = default_description()
    sigma = {"A_deg": DEFAULT_SIGMA["A_deg"]}
    obj = HypothesisObjective(nom, [], [R], sigma)
    th = obj.initial_theta()
    r, J = obj.residuals(th, jacobian=True)
    assert len(r) == obj.n_data + len(EST_STATES) == 251 + 5
    sd = np.array([INIT_PRIOR_SIGMA[STATES[k].column] / STATES[k].scale for k in EST_STATES])
    assert np.allclose(np.diag(J[obj.n_data:, obj.init_slice()]), 1.0 / sd)
    assert np.all(r[obj.n_data:] == 0.0)  # the start guess is the prior mean
    shifts = {}
    for label, prior in (("prior", None), ("none", {})):
        o = HypothesisObjective(nom, [], [R], sigma, **({} if prior is None else {"init_prior_sigma": prior}))
        f = fit(o, max_iterations=8)
        shifts[label] = f.theta[o.init_slice()] - first_row_state(R, nom)[list(EST_STATES)]
    V = EST_STATES.index(3)
    assert abs(shifts["prior"][V]) <= 3 * sd[V], shifts  # within 3 σ0 = 3 m/s
    assert abs(shifts["none"][V]) > 5 * sd[V], shifts    # without: unconstrained by A alone


def test_a_constant_of_nature_far_from_its_value_is_flagged():
    from semidae.core.diagnose.effects import J2_EARTH, _implausible

    assert _implausible(2.2e-3, 1e-5, J2_EARTH, "J2") != ""           # twice Earth's: another force
    assert _implausible(1.09e-3, 1e-5, J2_EARTH, "J2") == ""          # within 25 %
    assert _implausible(1.5e-3, 1e-4, J2_EARTH, "J2") == ""           # 39 % off but only 4 σ
