"""RTRL: the exact sensitivities of the discrete Radau map against central finite differences of
the whole simulation, for both reductions, s = 1, 2, 3 and both backends (compiled and NumPy);
the paper's h·I approximation differs."""

import numpy as np
import pytest

from semidae.core.numerics.dae import DEG
from semidae.core.modules.laws import NeuralModule
from semidae.core.models.reentry import initial_state_si
from semidae.core.modules.mlp import MLP, lift_coefficient_nominal
from semidae.core.numerics.radau import NewtonSettings
from semidae.core.data.signals import random_steps
from semidae.core.flayer.simulate import simulate

T0 = 419.0
TIGHT = NewtonSettings(rtol=1e-14, atol=1e-14)


@pytest.fixture(scope="module")
def model(built):
    mlp = MLP(1, (3,), input_low=[38 * DEG], input_high=[65 * DEG], seed=3)
    mlp.pretrain(lambda x: lift_coefficient_nominal(x[:, 0]), restarts=1, max_nfev=300)
    return built.reentry(modules={"lift_coefficient": NeuralModule(mlp)})


def _run(model, sel, theta, u, form, s, backend="auto", **kw):
    model.set_parameter_vector(sel, theta)
    return simulate(model, u, initial_state_si(), t0=T0, h=0.2, stages=s, form=form, newton=TIGHT, backend=backend, **kw)


@pytest.mark.parametrize("backend", ["native", pytest.param("numpy", marks=pytest.mark.slow)])
@pytest.mark.parametrize("form", ["baumgarte", "index2"])
@pytest.mark.parametrize("s", [1, 2, 3])
def test_exact_rtrl_matches_finite_differences(model, form, s, backend):
    u = random_steps(40, seed=5, hold_min_s=0.6, hold_max_s=1.6) * DEG  # several control switches
    sel = model.select(modules=["lift_coefficient"], constants=["mass"])
    theta0 = model.parameter_vector(sel)
    tr = _run(model, sel, theta0, u, form, s, backend, parameters=sel, initial_state_parameters=(3,))
    exact = np.concatenate([tr.dy_dp[0], tr.dz_dp[0]], axis=1)  # (N+1, n+m, P)
    P = exact.shape[2]
    for j in range(P):
        if j < sel.size:
            step = 1e-3 * max(1.0, abs(theta0[j]))

            def at(delta):
                th = theta0.copy()
                th[j] += delta
                t = _run(model, sel, th, u, form, s, backend)
                return np.concatenate([t.y[0], t.z[0]], axis=1)
        else:
            step = 0.1  # initial velocity, m/s

            def at(delta):
                y0 = initial_state_si()
                y0[3] += delta
                model.set_parameter_vector(sel, theta0)
                t = simulate(model, u, y0, t0=T0, h=0.2, stages=s, form=form, newton=TIGHT, backend=backend)
                return np.concatenate([t.y[0], t.z[0]], axis=1)
        # Richardson-extrapolated central differences: truncation O(step^4)
        d1 = (at(step) - at(-step)) / (2 * step)
        d2 = (at(step / 2) - at(-step / 2)) / step
        fd = (4 * d2 - d1) / 3
        model.set_parameter_vector(sel, theta0)
        # Compare each variable where finite differences can resolve it: its sensitivity must stand
        # 1e7 above the round-off floor eps*|x|/step (for H and V, which C_L barely moves, it
        # does not: they are excluded rather than compared against noise).
        ref = np.concatenate([tr.y[0], tr.z[0]], axis=1)
        floor = np.finfo(float).eps * np.max(np.abs(ref), axis=0) / step
        scale = np.max(np.abs(fd), axis=0)
        resolvable = scale > 1e7 * floor
        assert resolvable[5] and resolvable[6], "A and beta must be checked"
        rel = np.max(np.abs(exact[:, :, j] - fd), axis=0) / np.maximum(scale, 1e-300)
        assert np.all(rel[resolvable] <= 1e-6), (j, rel, resolvable)


def test_h_identity_approximation_differs_from_exact(model):
    u = random_steps(60, seed=2) * DEG
    sel = model.select(modules=["lift_coefficient"])
    exact = simulate(model, u, initial_state_si(), t0=T0, h=0.2, parameters=sel)
    approx = simulate(model, u, initial_state_si(), t0=T0, h=0.2, parameters=sel, sensitivity_mode="h_identity")
    dA_exact = exact.channel_sensitivity("A_deg")[0]
    dA_approx = approx.channel_sensitivity("A_deg")[0]
    rel = np.linalg.norm(dA_approx - dA_exact) / np.linalg.norm(dA_exact)
    # the h*I Jacobian is an explicit-Euler-like recursion: first order in h, not the discrete
    # map's derivative. Its error is far above the 1e-6 of the exact mode but it still points
    # the same way (it is a consistent approximation of the continuous sensitivity).
    assert 1e-4 < rel < 0.5, rel
    cos = np.sum(dA_approx * dA_exact) / (np.linalg.norm(dA_approx) * np.linalg.norm(dA_exact))
    assert cos > 0.9
