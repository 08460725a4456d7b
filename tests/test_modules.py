"""Tests for semidae.core.modules.mlp: MLP values, exact derivatives, scaling, persistence, pretraining."""

from __future__ import annotations

import json

import numpy as np
import pytest

from semidae.core.modules.mlp import (
    ACTIVATIONS,
    MLP,
    lift_coefficient_failure,
    lift_coefficient_nominal,
)

ALPHA_LO = np.deg2rad(38.0)
ALPHA_HI = np.deg2rad(65.0)
SMOOTH = [a for a in ACTIVATIONS if a != "relu"]


def make(n_inputs: int, hidden=(5,), activation="tanh", seed=0, **kw) -> MLP:
    low = np.linspace(-2.0, 0.5, n_inputs)
    high = low + np.linspace(1.0, 4.0, n_inputs)
    return MLP(n_inputs, hidden, activation, input_low=low, input_high=high, seed=seed, **kw)


def random_inputs(m: MLP, n: int, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return m.input_low + rng.uniform(-0.1, 1.1, (n, m.n_inputs)) * (m.input_high - m.input_low)


def perturb_params(m: MLP, seed: int = 2) -> None:
    # nonzero biases so every bias derivative path is exercised
    rng = np.random.default_rng(seed)
    m.set_params(m.get_params() + 0.3 * rng.standard_normal(m.n_params))


def rel_err(approx: np.ndarray, exact: np.ndarray) -> float:
    """Norm-wise relative error (entries near zero make elementwise ratios meaningless)."""
    return float(np.max(np.abs(approx - exact)) / np.max(np.abs(exact)))


# ------------------------------------------------------------------ C_L laws
def test_lift_laws_match_spec_checks():
    # SPEC.md: C_L(40 deg) = 0.8769230769; the ripple has period 4.5 deg and is zero at 45 deg
    assert lift_coefficient_nominal(np.deg2rad(40.0)) == pytest.approx(0.8769230769, abs=1e-10)
    a = np.deg2rad(np.array([45.0, 45.0 + 4.5, 45.0 + 9.0]))
    np.testing.assert_allclose(lift_coefficient_failure(a), lift_coefficient_nominal(a),
                               atol=1e-14)
    peak = np.deg2rad(45.0 + 4.5 / 4)
    assert lift_coefficient_failure(peak) - lift_coefficient_nominal(peak) == pytest.approx(
        0.0128, rel=1e-12)
    # odd symmetry of |sin a| sin a cos a
    assert lift_coefficient_nominal(-0.7) == pytest.approx(-lift_coefficient_nominal(0.7))


# ------------------------------------------------------------------ structure
def test_layout_and_init():
    m = MLP(1, (5,), input_low=[ALPHA_LO], input_high=[ALPHA_HI], seed=3)
    assert m.n_params == 5 + 5 + 5 + 1
    th = m.get_params()
    W1, b1, W2, b2 = th[0:5], th[5:10], th[10:15], th[15]
    assert np.all(b1 == 0.0) and b2 == 0.0
    assert np.all(np.abs(W1) <= np.sqrt(6.0 / 6.0)) and np.all(np.abs(W2) <= np.sqrt(6.0 / 6.0))
    assert np.any(W1 != 0.0)
    # same seed -> same weights, different seed -> different weights
    assert np.array_equal(th, MLP(1, (5,), input_low=[0], input_high=[1], seed=3).get_params())
    assert not np.array_equal(th, MLP(1, (5,), input_low=[0], input_high=[1], seed=4).get_params())
    # the documented layout: value = b2 + W2 . tanh(W1 s + b1)
    perturb_params(m)
    th = m.get_params()
    x = np.linspace(ALPHA_LO, ALPHA_HI, 7)
    s = (x - 0.5 * (ALPHA_LO + ALPHA_HI)) / (0.5 * (ALPHA_HI - ALPHA_LO))
    manual = th[15] + np.tanh(np.outer(s, th[0:5]) + th[5:10]) @ th[10:15]
    np.testing.assert_allclose(m.value(x), manual, rtol=1e-13, atol=1e-14)


def test_input_scaling_maps_declared_range_to_unit_interval():
    m = make(3)
    corners = np.vstack([m.input_low, m.input_high, 0.5 * (m.input_low + m.input_high)])
    s = m.scale_inputs(corners)
    np.testing.assert_allclose(s, [[-1.0] * 3, [1.0] * 3, [0.0] * 3], atol=1e-15)
    # the trained weights only see scaled inputs: a module on [0, 1]^3 with the same params
    # gives the same value at the mapped point
    unit = MLP(3, (5,), input_low=[0, 0, 0], input_high=[1, 1, 1])
    perturb_params(m)
    unit.set_params(m.get_params())
    x = random_inputs(m, 11)
    u = (x - m.input_low) / (m.input_high - m.input_low)
    np.testing.assert_allclose(m.value(x), unit.value(u), rtol=1e-13, atol=1e-13)


def test_output_map_is_affine():
    base = make(2, (4,), "sigmoid", seed=5)
    mapped = make(2, (4,), "sigmoid", seed=5, output_scale=-2.5, output_offset=0.75)
    x = random_inputs(base, 9)
    np.testing.assert_allclose(mapped.value(x), 0.75 - 2.5 * base.value(x), rtol=1e-14)


def test_input_shapes():
    m = MLP(1, (5,), input_low=[ALPHA_LO], input_high=[ALPHA_HI])
    x = np.linspace(ALPHA_LO, ALPHA_HI, 6)
    assert m.value(x).shape == (6,)
    np.testing.assert_array_equal(m.value(x), m.value(x[:, None]))
    v, dx, dth = m.value_and_grads(x)
    assert v.shape == (6,) and dx.shape == (6, 1) and dth.shape == (6, m.n_params)
    m3 = make(3)
    with pytest.raises(ValueError, match=r"\(M, 3\)"):
        m3.value(np.zeros(4))
    with pytest.raises(ValueError, match=r"\(M, 3\)"):
        m3.value(np.zeros((4, 2)))


def test_constructor_rejects_bad_ranges_and_activation():
    with pytest.raises(ValueError, match="input_high must exceed"):
        MLP(1, input_low=[1.0], input_high=[1.0])
    with pytest.raises(ValueError, match="input_low must have length n_inputs=2"):
        MLP(2, input_low=[0.0], input_high=[1.0, 1.0])
    with pytest.raises(ValueError, match="activation"):
        MLP(1, activation="gelu", input_low=[0], input_high=[1])
    with pytest.raises(ValueError, match="required"):
        MLP(1)


# ------------------------------------------------------------------ derivatives
@pytest.mark.parametrize("activation", SMOOTH)
@pytest.mark.parametrize("n_inputs", [1, 3])
@pytest.mark.parametrize("hidden", [(5,), (4, 3)])
def test_grads_match_central_differences(activation, n_inputs, hidden):
    m = make(n_inputs, hidden, activation, seed=7, output_scale=1.7, output_offset=0.2)
    perturb_params(m)
    x = random_inputs(m, 8)
    theta = m.get_params()
    v, dx, dth = m.value_and_grads(x)
    np.testing.assert_allclose(v, m.value(x), rtol=1e-14, atol=1e-15)

    # central differences: truncation ~h^2 |f'''|/6 ~ 1e-12, rounding ~eps/h ~ 1e-10,
    # both far below the 1e-6 bound on the relative error
    h = 1e-6
    fd_th = np.empty_like(dth)
    for j in range(m.n_params):
        e = np.zeros(m.n_params)
        e[j] = h
        fd_th[:, j] = (m.value(x, theta + e) - m.value(x, theta - e)) / (2 * h)
    assert rel_err(fd_th, dth) <= 1e-6

    fd_x = np.empty_like(dx)
    for i in range(n_inputs):
        hi = h * (m.input_high[i] - m.input_low[i])
        e = np.zeros(n_inputs)
        e[i] = hi
        fd_x[:, i] = (m.value(x + e) - m.value(x - e)) / (2 * hi)
    assert rel_err(fd_x, dx) <= 1e-6
    # evaluating at perturbed theta never touched the stored parameters
    assert np.array_equal(m.get_params(), theta)


def test_relu_grads_away_from_kinks():
    # relu is non-smooth only where a pre-activation is 0; with 8 seeded points none lies
    # within the 1e-6 difference step of a kink, so the derivatives are exact there too
    m = make(3, (6, 4), "relu", seed=11)
    perturb_params(m)
    x = random_inputs(m, 8)
    theta = m.get_params()
    _, dx, dth = m.value_and_grads(x)
    h = 1e-6
    fd = np.array([(m.value(x, theta + h * e) - m.value(x, theta - h * e)) / (2 * h)
                   for e in np.eye(m.n_params)]).T
    assert rel_err(fd, dth) <= 1e-6
    fd_x = np.array([(m.value(x + h * e) - m.value(x - h * e)) / (2 * h) for e in np.eye(3)]).T
    assert rel_err(fd_x, dx) <= 1e-6


# ------------------------------------------------------------------ parameters
def test_value_with_theta_does_not_mutate():
    m = make(1, (5,), seed=1)
    before = m.get_params()
    x = random_inputs(m, 5)
    v0 = m.value(x)
    other = before + 0.5
    v_other = m.value(x, other)
    _, _, d_other = m.value_and_grads(x, other)
    assert np.array_equal(m.get_params(), before)
    np.testing.assert_array_equal(m.value(x), v0)
    assert not np.allclose(v_other, v0)
    m.set_params(other)
    np.testing.assert_allclose(m.value(x), v_other, rtol=1e-15)
    np.testing.assert_allclose(m.value_and_grads(x)[2], d_other, rtol=1e-15)
    # get_params is a copy
    p = m.get_params()
    p[:] = 0.0
    assert np.array_equal(m.get_params(), other)


def test_set_params_rejects_wrong_length_and_nan():
    m = make(1, (5,))
    with pytest.raises(ValueError, match=r"1-5-1 tanh.*\(16,\)"):
        m.set_params(np.zeros(15))
    bad = m.get_params()
    bad[3] = np.nan
    with pytest.raises(ValueError, match=r"length 16.*finite.*\[3\]"):
        m.set_params(bad)
    bad[3] = np.inf
    with pytest.raises(ValueError, match="length 16"):
        m.set_params(bad)
    with pytest.raises(ValueError, match=r"\(16,\)"):
        m.value(np.zeros(3), np.zeros(17))


def test_dict_round_trip_is_bit_identical():
    m = make(3, (4, 2), "softplus", seed=9, output_scale=0.3, output_offset=1.1)
    perturb_params(m)
    d = json.loads(json.dumps(m.to_dict()))
    m2 = MLP.from_dict(d)
    assert np.array_equal(m2.get_params(), m.get_params())
    assert m2.describe() == m.describe() == "3-4-2-1 softplus"
    x = random_inputs(m, 20)
    np.testing.assert_array_equal(m2.value(x), m.value(x))
    for a, b in zip(m2.value_and_grads(x), m.value_and_grads(x)):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="missing keys"):
        MLP.from_dict({"n_inputs": 1})


# ------------------------------------------------------------------ pretraining
def cl_module(hidden, seed=0) -> MLP:
    return MLP(1, hidden, "tanh", input_low=[ALPHA_LO], input_high=[ALPHA_HI], seed=seed)


@pytest.mark.slow
def test_pretrain_1_5_1_on_nominal_lift():
    m = cl_module((5,))
    info = m.pretrain(lambda x: lift_coefficient_nominal(x[:, 0]))
    # Measured: max |error| 2.4e-7, RMSE 5.5e-8 on the 400-point grid (seeds 0-2: 1.5e-7 to
    # 2.4e-7). The brief asks for < 1e-3; 1e-5 keeps a 40x margin and still catches a fit
    # that merely gets the trend (a 1-5-1 net that stalls typically sits at 1e-3 or worse).
    assert info["max_abs_error"] < 1e-5
    assert info["rmse"] <= info["max_abs_error"]
    # the module now holds the fit, and it generalises between the grid points
    a = np.linspace(ALPHA_LO, ALPHA_HI, 3001)
    assert np.max(np.abs(m.value(a) - lift_coefficient_nominal(a))) < 1e-5


@pytest.mark.slow
def test_pretrain_capacity_on_failure_lift():
    law = lambda x: lift_coefficient_failure(x[:, 0])  # noqa: E731
    small = cl_module((5,))
    big = cl_module((10,))
    e5 = small.pretrain(law)["max_abs_error"]
    e10 = big.pretrain(law)["max_abs_error"]
    # Measured (3 restarts, seeds 0/1/2): 1-5-1 leaves 1.7e-2 / 1.5e-2 / 1.4e-2, more than the
    # ripple amplitude tau = 0.0128 it cannot represent (SPEC.md: 2.4e-2); 1-10-1 reaches
    # 4.8e-5 / 1.8e-4 / 1.5e-4 (SPEC.md: 6e-5). Seed 0 is asserted with wide margins.
    assert e5 > 0.5 * 0.0128
    assert e10 < 1e-3
    assert e10 < e5 / 20


def test_pretrain_keeps_best_restart_and_starts_from_current_weights():
    law = lambda x: lift_coefficient_nominal(x[:, 0])  # noqa: E731
    m = cl_module((5,))
    first = m.pretrain(law, restarts=1)
    # restart 0 starts from the converged weights and LM never accepts a step that raises the
    # sum of squares, so keeping the best restart cannot make the fit worse; the fresh restart
    # with 20 evaluations is far from converged and must lose
    again = m.pretrain(law, restarts=2, max_nfev=20)
    assert len(again["restart_max_abs_errors"]) == 2
    assert again["best_restart"] == 0
    assert again["rmse"] <= first["rmse"] * (1 + 1e-12)
    assert again["restart_max_abs_errors"][1] > 10 * again["max_abs_error"]


def test_pretrain_several_inputs_uses_space_filling_grid():
    m = MLP(3, (2,), "linear", input_low=[0, -1, 10], input_high=[1, 1, 20], seed=0)
    X = m.fit_grid(256, seed=0)
    assert X.shape == (256, 3)
    assert np.all(X >= m.input_low) and np.all(X <= m.input_high)
    # a scrambled Sobol set fills every half of every axis evenly
    mid = 0.5 * (m.input_low + m.input_high)
    assert np.all(np.sum(X < mid, axis=0) == 128)
    # an affine law is exactly representable by a linear-activation network
    target = lambda x: 0.5 + 2.0 * x[:, 0] - 0.3 * x[:, 1] + 0.05 * x[:, 2]  # noqa: E731
    info = m.pretrain(target, n_points=100, restarts=1)
    assert info["max_abs_error"] < 1e-9
    with pytest.raises(ValueError, match="n_points must be >= n_params"):
        m.pretrain(target, n_points=5)


def test_pretrain_result_is_kept_per_law_architecture_and_start(tmp_path, monkeypatch):
    monkeypatch.setenv("SEMIDAE_CACHE_DIR", str(tmp_path))
    law = lambda x: lift_coefficient_nominal(x[:, 0])  # noqa: E731
    first = cl_module((3,), seed=4)
    info = first.pretrain(law, restarts=2, max_nfev=200, seed=4)
    # restart 1 draws from default_rng(4), as the constructor did: the same start is run once
    assert info["cached"] is False and info["nfev"] <= 200
    assert info["restart_max_abs_errors"][0] == info["restart_max_abs_errors"][1]
    again = cl_module((3,), seed=4)
    stored = again.pretrain(law, restarts=2, max_nfev=200, seed=4)
    assert stored["cached"] is True
    np.testing.assert_array_equal(again.get_params(), first.get_params())
    assert stored["max_abs_error"] == info["max_abs_error"]
    # another law, start or setting is another entry
    other = cl_module((3,), seed=4)
    assert other.pretrain(lambda x: 1.01 * law(x), restarts=2, max_nfev=200, seed=4)["cached"] is False
    # a corrupt entry is ignored (refitted), never trusted
    for f in (tmp_path / "pretrain").glob("*.json"):
        f.write_text('{"result": "{\\"params\\": [1, 2]}"}')
    fresh = cl_module((3,), seed=4)
    assert fresh.pretrain(law, restarts=2, max_nfev=200, seed=4)["cached"] is False
    np.testing.assert_array_equal(fresh.get_params(), first.get_params())
