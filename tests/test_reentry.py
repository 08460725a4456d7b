"""The reentry vehicle of SPEC.md: the DAE contract (derivatives vs finite differences), the
consistent initial bank angle, SPEC.md's table, the independent DOP853 reference, errors."""

import numpy as np
import pytest

from semidae.core.numerics.dae import DEG, ConstraintError
from semidae.core.modules.laws import CorrectedLaw, ExpressionLaw, NeuralModule
from semidae.core.models.reentry import PAPER_BETA0_DEG, ReentryPhysics, initial_state_si
from semidae.core.modules.mlp import MLP
from semidae.core.data.signals import random_steps
from semidae.core.flayer.simulate import simulate
from tests.reference_reentry import reference_trajectory

T0 = 419.0


def _point(model, alpha_deg=47.0, beta_deg=80.0, tau=13.0):
    y = initial_state_si()[None].copy()
    y[0, 4] = -1.5 * DEG
    return np.array([T0 + tau]), y, np.array([[beta_deg * DEG]]), np.array([[alpha_deg * DEG]])


def _fd(fun, x, col, eps=1e-6):
    xp, xm = x.copy(), x.copy()
    d = eps * max(1.0, abs(x[0, col]))
    xp[0, col] += d
    xm[0, col] -= d
    return (fun(xp) - fun(xm)) / (2 * d)


def _rel(a, b):
    return np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300)


MODELS = {
    "nominal": lambda built: built.reentry(),
    "j2_no_rotation": lambda built: built.reentry(ReentryPhysics(earth_rotation=False, gravity="j2")),
    "neural_lift_and_correction": lambda built: built.reentry(
        ReentryPhysics(corrections=(("A", ("alpha", "H", "beta")),)),
        modules={"lift_coefficient": CorrectedLaw(ExpressionLaw("lift_nominal"), NeuralModule(
            MLP(1, (3,), input_low=[38 * DEG], input_high=[65 * DEG], seed=1, output_scale=0.01))),
            "correction_A": NeuralModule(MLP(3, (4,), input_low=[0.6, 6e4, 1.0], input_high=[1.2, 8e4, 2.0],
                                             seed=2, output_scale=1e-4))}),
}


@pytest.mark.parametrize("name", list(MODELS))
@pytest.mark.parametrize("form", ["baumgarte", "index2"])
def test_partial_derivatives_match_finite_differences(name, form, built):
    model = MODELS[name](built)
    t, y, z, u = _point(model)
    sel = model.select(modules=[s.name for s in model.slots if model.modules[s.name].n_params > 0],
                       constants=["mass", "reference_area", "earth_rotation_rate", "gravitational_parameter"])
    ev = model.evaluate(t, y, z, u, form=form, jacobian=True, parameters=sel)

    def both(yy=y, zz=z, uu=u):
        e = model.evaluate(t, yy, zz, uu, form=form)
        return np.concatenate([e.f[0], e.G[0]])

    exact = np.concatenate([ev.f_y[0], ev.G_y[0]])
    for j in range(model.n_y):
        assert _rel(exact[:, j], _fd(lambda v: both(yy=v), y, j)) < 1e-6
    assert _rel(np.concatenate([ev.f_z[0], ev.G_z[0]])[:, 0], _fd(lambda v: both(zz=v), z, 0)) < 1e-6
    assert _rel(np.concatenate([ev.f_u[0], ev.G_u[0]])[:, 0], _fd(lambda v: both(uu=v), u, 0)) < 1e-6
    theta0 = model.parameter_vector(sel)
    exact_p = np.concatenate([ev.f_p[0], ev.G_p[0]])
    for j in range(sel.size):
        def at(v, j=j):
            th = theta0.copy()
            th[j] = v[0, 0]
            model.set_parameter_vector(sel, th)
            out = both()
            model.set_parameter_vector(sel, theta0)
            return out
        # step 1e-4: central-difference truncation ~1e-8, round-off in G (~1e-18 / step) negligible
        fd = _fd(at, np.array([[theta0[j]]]), 0, eps=1e-4)
        assert np.max(np.abs(exact_p[:, j] - fd)) <= 1e-6 * max(np.max(np.abs(fd)), 1e-12), sel.names()[j]


def test_consistent_initial_bank_angle_and_paper_value(built):
    model = built.reentry()
    y0 = initial_state_si()[None]
    beta0 = model.solve_algebraic(np.array([T0]), y0, np.array([[40 * DEG]]))[0, 0] / DEG
    assert abs(beta0 - 75.54) < 0.005
    # the paper's 62.0399 deg violates gamma' = gamma_ref' at t0 (SPEC.md)
    ev = model.evaluate(np.array([T0]), y0, np.array([[PAPER_BETA0_DEG * DEG]]), np.array([[40 * DEG]]))
    assert abs(ev.G[0, 0]) > 1e-4


def test_alpha_40_held_matches_spec_table(built):
    model = built.reentry()
    tr = simulate(model, np.full(301, 40 * DEG), initial_state_si(), t0=T0, h=0.2)
    c = tr.columns()
    table = {0: (75883.0, 7260.51, 67.6810, 75.54), 100: (73281.1, 7211.61, 69.0428, 97.58),
             200: (70250.0, 7140.06, 70.6082, 106.31), 300: (66367.4, 7026.76, 72.5401, 105.61)}
    for k, (H, V, A, beta) in table.items():
        assert abs(c["H_m"][k] - H) <= 0.05
        assert abs(c["V_mps"][k] - V) <= 0.005
        assert abs(c["A_deg"][k] - A) <= 5e-5
        assert abs(c["beta_deg"][k] - beta) <= 0.005
    k90 = np.argmax(c["beta_deg"] > 90.0)
    assert 8.0 < c["t"][k90] - T0 < 14.0  # beta passes 90 deg about 11 s in (SPEC.md)
    assert 106.0 < c["beta_deg"].max() < 108.0


def test_alpha_40_failure_law_matches_spec_table(built):
    model = built.reentry(modules={"lift_coefficient": ExpressionLaw("lift_failure")})
    tr = simulate(model, np.full(301, 40 * DEG), initial_state_si(), t0=T0, h=0.2)
    c = tr.columns()
    for k, (A, beta) in {0: (67.6810, 75.40), 100: (69.0386, 97.65), 200: (70.5978, 106.47),
                         300: (72.5197, 105.76)}.items():
        assert abs(c["A_deg"][k] - A) <= 5e-5
        assert abs(c["beta_deg"][k] - beta) <= 0.005


@pytest.mark.parametrize("form", ["baumgarte", "index2"])
def test_trajectory_matches_independent_dop853_reference(form, built):
    alpha_deg = random_steps(400, seed=7)
    tr = simulate(built.reentry(), alpha_deg * DEG, initial_state_si(), t0=T0, h=0.2, form=form)
    got = tr.columns()
    ref = reference_trajectory(alpha_deg)
    tol = {"xi_deg": 1e-7, "lambda_deg": 1e-7, "gamma_deg": 1e-7, "A_deg": 1e-7, "beta_deg": 1e-5,
           "H_m": 1e-3, "V_mps": 1e-4}
    for col, limit in tol.items():
        err = np.max(np.abs(got[col] - ref[col]))
        assert err <= limit, (col, err)


def test_batched_trajectories_equal_one_by_one(built):
    model = built.reentry()
    alphas = np.stack([random_steps(60, seed=s) for s in range(3)]) * DEG
    batch = simulate(model, alphas[:, :, None], initial_state_si(), t0=T0, h=0.2)
    for b in range(3):
        one = simulate(model, alphas[b], initial_state_si(), t0=T0, h=0.2)
        np.testing.assert_allclose(batch.y[b], one.y[0], rtol=1e-12, atol=1e-9)


def test_infeasible_constraint_names_time_and_cos_beta(built):
    model = built.reentry(constants={"mass": 87045.283 * 6})
    with pytest.raises(ConstraintError) as info:
        simulate(model, np.full(11, 40 * DEG), initial_state_si(), t0=T0, h=0.2)
    msg = str(info.value)
    assert "t = 419 s" in msg and "cos β =" in msg
    assert info.value.t == pytest.approx(419.0)
