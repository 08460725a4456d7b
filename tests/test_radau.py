"""Radau IIA: tableau, measured orders on the closed-form index-2 problem, adaptive mode on
Robertson and Chemical Akzo Nobel against their published solutions."""

import sys
from pathlib import Path

import numpy as np
import pytest

from semidae.core.numerics.adaptive import integrate_adaptive
from semidae.core.models.test_problems import (
    AKZO_REFERENCE_T180, AKZO_Y0, AKZO_Z0, ROBERTSON_REFERENCE, chemical_akzo_nobel,
    closed_form_index2, closed_form_index2_solution, robertson,
)
from semidae.core.numerics.radau import NewtonSettings, radau_tableau

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from bench_integrator import ORDER_CASES, measured_order  # noqa: E402  (the figures README's integrator table prints)


@pytest.mark.parametrize("s", [1, 2, 3, 4])
def test_tableau_is_collocation_of_order_2s_minus_1(s):
    tab = radau_tableau(s)
    assert tab.c[-1] == 1.0 and np.all(np.diff(tab.c) > 0)
    # B(2s-1): quadrature exact for polynomials of degree <= 2s-2
    for q in range(1, 2 * s):
        assert abs(tab.b @ tab.c ** (q - 1) - 1.0 / q) < 1e-13
    # C(s): sum_j a_ij c_j^(q-1) = c_i^q / q
    for q in range(1, s + 1):
        np.testing.assert_allclose(tab.A @ tab.c ** (q - 1), tab.c**q / q, atol=1e-13)
    np.testing.assert_allclose(tab.A[-1], tab.b)


def test_tableau_matches_radau5_constants():
    # Hairer's RADAU5 (and scipy's radau.py): c = (4 - sqrt 6)/10, (4 + sqrt 6)/10, 1 and the
    # error-estimate weights E = (-13 - 7 sqrt6, -13 + 7 sqrt6, -1)/3 scaled by gamma0 = 1/MU_REAL.
    tab = radau_tableau(3)
    np.testing.assert_allclose(tab.c, [(4 - 6**0.5) / 10, (4 + 6**0.5) / 10, 1.0], atol=1e-15)
    mu_real = 3 + 3 ** (2 / 3) - 3 ** (1 / 3)
    assert abs(tab.gamma0 - 1 / mu_real) < 1e-14
    E = np.array([-13 - 7 * 6**0.5, -13 + 7 * 6**0.5, -1]) / 3
    np.testing.assert_allclose(tab.e, E / mu_real, rtol=1e-12)


def test_bad_stage_count_is_rejected():
    with pytest.raises(ValueError, match="stages"):
        radau_tableau(0)


#: Theory (Hairer, Lubich & Roche 1989): index 2 -> y 2s-1, z s; index 1 (after 0 = 2g' + g) -> 2s-1 both
EXPECTED_ORDERS = {("index2", 1): (1, 1), ("index2", 2): (3, 2), ("index2", 3): (5, 3),
                   ("baumgarte", 1): (1, 1), ("baumgarte", 2): (3, 3), ("baumgarte", 3): (5, 5)}


@pytest.mark.parametrize("form,s,Ns", ORDER_CASES)
def test_measured_global_orders_match_theory(form, s, Ns):
    expected = EXPECTED_ORDERS[form, s]
    measured = measured_order(form, s, Ns)
    order_y, order_z = measured["order_y"], measured["order_z"]
    assert abs(order_y - expected[0]) <= 0.3, (order_y, expected)
    assert abs(order_z - expected[1]) <= 0.3, (order_z, expected)


def test_robertson_adaptive_matches_reference():
    res = integrate_adaptive(robertson(), (0.0, 4e5), np.array([1.0, 0.0]), np.array([0.0]),
                             rtol=1e-10, atol=1e-14, t_eval=[40.0, 4e5])
    assert res.status == "success"
    for k, t in enumerate(res.t):
        ref = np.array(ROBERTSON_REFERENCE[t])
        got = np.concatenate([res.y[k], res.z[k]])
        # the reference has 10 significant digits: relative error <= 1e-6 is the requirement
        assert np.max(np.abs(got - ref) / ref) <= 1e-6
    assert res.counters["rejected"] < res.counters["steps"]


def test_chemical_akzo_nobel_adaptive_matches_reference():
    res = integrate_adaptive(chemical_akzo_nobel(), (0.0, 180.0), AKZO_Y0, AKZO_Z0, rtol=1e-9, atol=1e-12,
                             t_eval=[180.0])
    assert res.status == "success"
    got = np.concatenate([res.y[-1], res.z[-1]])
    assert np.max(np.abs(got - AKZO_REFERENCE_T180) / AKZO_REFERENCE_T180) <= 1e-6


def test_adaptive_index2_form_follows_exact_solution():
    res = integrate_adaptive(closed_form_index2(), (0.0, 1.0), np.array([1.0, 1.0]), np.array([1.0]),
                             form="index2", rtol=1e-8, atol=1e-10)
    ye, ze = closed_form_index2_solution(res.t)
    assert np.max(np.abs(res.y - ye) / np.abs(ye)) < 1e-6
    assert np.max(np.abs(res.z - ze) / ze) < 1e-4


def test_models_satisfy_the_dae_contract(built):
    """Every model the integrators are given offers what the DAE protocol promises."""
    import inspect

    from semidae.core.models import test_problems
    from semidae.core.numerics.dae import DAE

    models = [built.paper()[0], test_problems.robertson(), test_problems.closed_form_index2()]
    for model in models:
        assert isinstance(model, DAE), model.name
        assert model.index1_form in model.forms()
        assert [len(v) for v in model.variables] == [model.n_y, model.n_z, model.n_u]
        assert "step" in inspect.signature(model.solve_algebraic).parameters
        assert "form" in inspect.signature(model.evaluate).parameters


def test_adaptive_error_follows_the_tolerance():
    """Tolerance proportionality on the smooth closed-form problem (index-1 form): the global
    error stays below the requested tolerance and falls with it (by >= 100x over 4 decades)."""
    errors = []
    for tol in (1e-5, 1e-7, 1e-9):
        res = integrate_adaptive(closed_form_index2(), (0.0, 1.0), np.array([1.0, 1.0]), np.array([1.0]),
                                 rtol=tol, atol=tol)
        assert res.status == "success"
        ye, ze = closed_form_index2_solution(res.t)
        err = max(np.max(np.abs(res.y - ye) / np.abs(ye)), np.max(np.abs(res.z - ze) / ze))
        assert err <= tol, (tol, err)
        errors.append(err)
    assert errors[2] <= 1e-2 * errors[0], errors


@pytest.mark.parametrize("s", [1, 2, 3, 4, 5])
def test_transformed_stage_matrix_solves_the_direct_system(s):
    """The eigen-decomposed solve (both its routes) equals the direct 3n×3n solve to round-off,
    for a random DAE Jacobian; for odd s its real system is the error matrix (M/(γ0 h) − J)."""
    from dataclasses import replace

    from semidae.core.numerics.dae import Evaluation
    from semidae.core.numerics.radau import stage_matrix
    from semidae.core.numerics.transformed import TransformedStageMatrix

    rng = np.random.default_rng(s)
    tab, n, m, B, h = radau_tableau(s), 3, 2, 2, 0.37
    jac = Evaluation(f=None, G=None, f_y=rng.normal(size=(B, n, n)), f_z=rng.normal(size=(B, n, m)),
                     G_y=rng.normal(size=(B, m, n)), G_z=rng.normal(size=(B, m, m)))
    rep = replace(jac, f_y=np.repeat(jac.f_y, s, 0), f_z=np.repeat(jac.f_z, s, 0),
                  G_y=np.repeat(jac.G_y, s, 0), G_z=np.repeat(jac.G_z, s, 0))
    S = stage_matrix(tab, h, rep, B, n, m)
    R = rng.normal(size=(B, s, n + m))
    x = np.linalg.solve(S, R.reshape(B, -1)[..., None])[..., 0].reshape(B, s, n + m)
    bound = 100 * np.finfo(float).eps * np.max(np.linalg.cond(S)) * np.max(np.abs(x))
    for dense in (True, False):
        T = TransformedStageMatrix(tab, h, jac, n, m, dense=dense)
        assert np.max(np.abs(T.solve(R) - x)) <= bound
        assert T.factorizations == (s + 1) // 2        # one per real eigenvalue or conjugate pair
    if s % 2:
        E = np.block([[np.eye(n) / (tab.gamma0 * h) - jac.f_y, -jac.f_z], [-jac.G_y, -jac.G_z]])
        assert np.allclose(T.error_inverse, np.linalg.inv(E), rtol=0, atol=bound)


def test_transformed_newton_iterates_equal_the_direct_ones():
    """Chemical Akzo Nobel (5 + 1 equations, stiff): the stage Newton iteration of one adaptive
    step from the same start, once with the direct inverse of the 18×18 stage matrix and once
    with the transformed one, gives the same iterates to round-off (relative to the increment,
    scaled by the stage matrix's condition number) and the same converged stages and count."""
    from dataclasses import replace

    from semidae.core.numerics.radau import (
        Counters, newton_solve, solve_stages, stage_matrix, stage_points, stage_residual,
    )
    from semidae.core.numerics.transformed import TransformedStageMatrix

    model, tab, h = chemical_akzo_nobel(), radau_tableau(3), 1e-3
    n, m = model.n_y, model.n_z
    y, z = AKZO_Y0[None], AKZO_Z0[None]
    u = np.zeros((1, model.n_u))
    jac = model.evaluate(np.array([0.0]), y, z, u, jacobian=True)
    rep = replace(jac, f_y=np.repeat(jac.f_y, 3, 0), f_z=np.repeat(jac.f_z, 3, 0),
                  G_y=np.repeat(jac.G_y, 3, 0), G_z=np.repeat(jac.G_z, 3, 0))
    S = stage_matrix(tab, h, rep, 1, n, m)
    direct = np.linalg.inv(S)
    for transformed in (TransformedStageMatrix(tab, h, jac, n, m, dense=True),
                        TransformedStageMatrix(tab, h, jac, n, m, dense=False)):
        W_d = W_t = np.repeat(np.concatenate([y, z], axis=1)[:, None, :], 3, axis=1)
        t_st, _, _, u_st = stage_points(tab, np.array([0.0]), h, W_d[..., :n], W_d[..., n:], u)
        # round-off of a solve: ~eps·cond(S) relative to the increment; the iterates carry the sum
        amplification, moved = 100 * np.finfo(float).eps * np.linalg.cond(S[0]), 0.0
        for _ in range(4):
            c = Counters()
            dW_d = -newton_solve(direct, stage_residual(model, tab, model.index1_form, (t_st, u_st), h, y, W_d, c))
            dW_t = -newton_solve(transformed, stage_residual(model, tab, model.index1_form, (t_st, u_st), h, y, W_t, c))
            W_d, W_t = W_d + dW_d, W_t + dW_t
            moved += np.max(np.abs(dW_d))
            assert np.max(np.abs(W_t - W_d)) <= amplification * moved
        settings = NewtonSettings(rtol=1e-8, atol=1.0, max_iterations=7, typical=1e-10 * np.ones(n + m))
        sol_d = solve_stages(model, tab, model.index1_form, np.array([0.0]), h, y, z, u, settings, Counters(),
                             matrix_inverse=direct)
        sol_t = solve_stages(model, tab, model.index1_form, np.array([0.0]), h, y, z, u, settings, Counters(),
                             matrix_inverse=transformed)
        assert sol_t.iterations == sol_d.iterations
        scale = np.max(np.abs(np.concatenate([sol_d.Y, sol_d.Z], axis=2)))
        assert np.max(np.abs(sol_t.Y - sol_d.Y)) <= 1e-12 * scale
        assert np.max(np.abs(sol_t.Z - sol_d.Z)) <= 1e-12 * scale
