"""Trial steps outside a function's domain: rejected, retried with more damping, never called converged.

The Torricelli two-tank model (core/models/test_problems.cascaded_tanks) on synthetic data with
known constants: x1' = −k1 √x1 + k4 u, x2' = k2 √x1 − k3 √x2, y = x2 (k4 known, so k1..k3 and
both initial levels are identifiable). From poor starts the optimizers' trial steps drain a tank
below zero (√ of a negative level: NaN, the stage Newton fails); the fits must still reach the
least-squares optimum found from the truth, and the constants must lie within the uncertainty
the Jacobian gives (σ_j = √((JᵀJ)⁻¹)_jj, residuals already weighted by 1/σ_noise).
"""

import numpy as np
import pytest

from semidae.core.flayer.simulate import simulate
from semidae.core.learning.train import Objective, Recorded, levenberg_marquardt, minpack, train
from semidae.core.models.description import Setup
from semidae.core.models.test_problems import cascaded_tanks
from semidae.core.numerics.dae import NewtonError

TRUE_K = {"k1": 0.05, "k2": 0.04, "k3": 0.05, "k4": 0.02}
TRUE_Y0 = (3.0, 2.0)
NOISE_V = 0.02


@pytest.fixture(scope="module")
def tanks():
    model = cascaded_tanks()
    for name, value in TRUE_K.items():
        model.set_constant(name, value)
    rng = np.random.default_rng(3)
    u = np.repeat(rng.uniform(2, 8, 21), 20)[:401]
    y = simulate(model, u, np.array(TRUE_Y0), h=4.0).channel("x2_V")[0] + NOISE_V * rng.standard_normal(401)
    setup = Setup(0.0, np.array([5.0, 5.0]), 4.0, 3, "index1", np.zeros(0), {})
    obj = Objective(model, setup, model.select(constants=["k1", "k2", "k3"]),
                    [Recorded("synthetic", 0.0, 4.0, u, {"x2_V": y})], sigma={"x2_V": NOISE_V}, initial_states=(0, 1))
    truth = np.array([TRUE_K["k1"], TRUE_K["k2"], TRUE_K["k3"], *TRUE_Y0])
    ref = levenberg_marquardt(obj, truth)
    assert ref.converged
    _, J = obj.residuals(ref.theta, jacobian=True)
    sd = np.sqrt(np.diag(np.linalg.inv(J.T @ J)))
    return obj, truth, ref, sd


def _check_optimum(res, truth, ref, sd):
    assert res.converged, res.status
    assert res.cost == pytest.approx(ref.cost, rel=1e-7)
    # the same minimum: within a hundredth of the statistical uncertainty of the reference
    assert np.all(np.abs(res.theta - ref.theta) <= 1e-2 * sd), (res.theta - ref.theta) / sd
    # and the constants recovered within 4 σ of the truth
    assert np.all(np.abs(res.theta - truth) <= 4 * sd), (res.theta - truth) / sd


def test_core_lm_rejects_steps_that_drain_a_tank_and_reaches_the_optimum(tanks):
    obj, truth, ref, sd = tanks
    res = levenberg_marquardt(obj, np.array([0.088, 0.044, 0.128, 2.346, 3.179]), max_iterations=60)
    assert res.infeasible_trials >= 1  # some trial steps made a level negative
    _check_optimum(res, truth, ref, sd)


def test_minpack_collapse_on_infeasible_trials_is_named_and_continued_by_lm(tanks):
    obj, truth, ref, sd = tanks
    start = np.array([0.016, 0.075, 0.018, 8.162, 2.346])
    res = minpack(obj, start, max_iterations=60)
    assert res.status.startswith("minpack collapsed at iteration") and res.infeasible_trials >= 1, res.status
    _check_optimum(res, truth, ref, sd)
    bare = minpack(obj, start, max_iterations=60, fallback=False)
    assert bare.status == "minpack: trust region collapsed on infeasible trials" and not bare.converged


class _OnlyStartFeasible:
    """An objective whose every point but θ0 leaves the domain (a trial from a hopeless start)."""

    def __init__(self, obj, theta0):
        self.obj, self.theta0 = obj, np.asarray(theta0, dtype=float)

    def residuals(self, theta, jacobian=False):
        if not np.array_equal(theta, self.theta0):
            raise NewtonError("non-finite values (test: every trial drains a tank)")
        return self.obj.residuals(theta, jacobian)


def test_nothing_moved_is_never_reported_as_converged(tanks):
    obj, truth, _, _ = tanks
    start = truth * 1.5
    hopeless = _OnlyStartFeasible(obj, start)
    lm = levenberg_marquardt(hopeless, start)
    assert lm.status == "no_progress" and lm.iterations == 0 and not lm.converged
    assert np.array_equal(lm.theta, start) and lm.infeasible_trials > 10
    mp = minpack(hopeless, start)
    assert mp.iterations == 0 and not mp.converged, mp.status
    assert mp.status == "minpack collapsed at iteration 0; lm: no_progress"


def test_nan_residuals_without_an_exception_are_rejected(tanks):
    """A trial whose residuals are NaN although the simulation raised nothing is infeasible too."""
    obj, truth, ref, sd = tanks

    class NaNBeyond:
        def residuals(self, theta, jacobian=False):
            r, J = obj.residuals(theta, jacobian)
            return (r * np.nan, J) if theta[0] > 0.06 else (r, J)

    res = levenberg_marquardt(NaNBeyond(), np.array([0.059, 0.045, 0.06, 2.9, 2.1]), max_iterations=60)
    assert res.converged and res.cost == pytest.approx(ref.cost, rel=1e-7)
    assert np.all(np.isfinite(res.theta)) and res.theta[0] <= 0.06


def test_train_reports_an_infeasible_start_and_keeps_going(tanks):
    obj, truth, ref, sd = tanks
    starts = {1: np.array([0.3, 0.3, 0.01, 9.0, 0.5]), 2: truth.copy()}  # start 1 cannot be simulated
    res = train(obj, restarts=2, initializer=lambda k: starts[k], max_iterations=30)
    by_restart = {r["restart"]: r for r in res.restarts}
    assert by_restart[1]["status"] == "infeasible_start" and not by_restart[1]["converged"]
    assert by_restart[2]["converged"]
    assert res.train_errors["x2_V"]["rmse"] == pytest.approx(np.sqrt(2 * ref.cost / 401) * NOISE_V, rel=1e-6)


def test_fitted_initial_states_and_offsets_by_name_and_continued_training_keeps_them(tanks):
    """Public fitted quantities; continuing from a fitted model keeps its initial states, and the
    validation record (same unknown start as the estimation record) starts from them."""
    obj, truth, ref, sd = tanks
    model, rec = obj.model, obj.recordings[0]
    rng = np.random.default_rng(8)
    u_val = np.repeat(rng.uniform(2, 8, 21), 20)[:401]
    model.set_parameter_vector(obj.selection, truth[:3])
    y_val = simulate(model, u_val, np.array(TRUE_Y0), h=4.0).channel("x2_V")[0] + NOISE_V * rng.standard_normal(401)
    fit_obj = Objective(model, obj.setup, obj.selection, [rec], sigma={"x2_V": NOISE_V}, initial_states=(0, 1),
                        offsets=("x2_V",))
    val = Objective(model, obj.setup, obj.selection, [Recorded("validation", 0.0, 4.0, u_val, {"x2_V": y_val})],
                    sigma={"x2_V": NOISE_V}, initial_states=(0, 1))
    starts = {"validation": "synthetic"}
    first = train(fit_obj, validation=val, validation_starts=starts, theta0=np.r_[truth * 1.1, 0.0],
                  max_iterations=30, patience=30)
    x1, x2 = first.initial_states["synthetic"]["x1_V"], first.initial_states["synthetic"]["x2_V"]
    assert set(first.initial_states["synthetic"]) == {"x1_V", "x2_V"} and set(first.offsets) == {"x2_V"}
    assert first.theta[3:5] == pytest.approx([x1, x2], rel=1e-15) and first.offsets["x2_V"] == first.theta[5]
    assert abs(x2 - TRUE_Y0[1]) < 0.1 and abs(first.offsets["x2_V"]) < 5 * NOISE_V
    assert set(first.parameters) == {"k1", "k2", "k3"}
    # the validation record ran from the fitted start: its error is the noise level, not the misfit of Setup.y0
    assert first.validation_errors["x2_V"]["rmse"] < 1.5 * NOISE_V
    assert val.errors(val.initial_theta())["x2_V"]["rmse"] > 10 * NOISE_V
    again = train(fit_obj, validation=val, validation_starts=starts, theta0=first.theta, max_iterations=5, patience=2)
    row0 = again.history[0]
    assert row0["train_rmse"] == pytest.approx(first.train_errors["x2_V"]["rmse"], rel=1e-9)
    assert row0["validation_rmse"] == pytest.approx(first.validation_errors["x2_V"]["rmse"], rel=1e-9)
    assert again.validation_errors["x2_V"]["rmse"] <= row0["validation_rmse"] * (1 + 1e-12)
    with pytest.raises(ValueError, match="not fitted"):
        train(fit_obj, validation=val, validation_starts={"validation": "nope"}, max_iterations=1)
