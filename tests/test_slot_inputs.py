"""Slot modules of several inputs: RBF networks on a tensor grid and MLPs, each input scaled by
its declared range, in the NumPy path and in the compiled loop, with RTRL sensitivities.

Model: the Torricelli two tanks (core/models/test_problems.cascaded_tanks) whose upper outflow
√x1 is a slot of (x1, u) — the rig's overflow depends on both. Checks: module derivatives against
central differences; the compiled loop against NumPy (trajectories ≤ 1e-10, sensitivities ≤ 1e-7
relative, as tests/test_native.py); RTRL against Richardson-extrapolated central differences of
whole simulations (as tests/test_sensitivity.py).
"""

import numpy as np
import pytest

from semidae.core.flayer import native
from semidae.core.flayer.simulate import simulate
from semidae.core.models.test_problems import cascaded_tanks
from semidae.core.modules.laws import CorrectedLaw, ExpressionLaw, NeuralModule, module_from_dict
from semidae.core.modules.mlp import MLP
from semidae.core.modules.rbf import RBFNetwork
from semidae.core.numerics.radau import NewtonSettings

TIGHT = NewtonSettings(rtol=1e-13, atol=1e-13)
LOW, HIGH = [0.0, 0.0], [10.0, 10.0]


def _rbf(seed, scale=0.2, offset=1.5, n=(5, 4)):
    net = RBFNetwork(n, LOW, HIGH, output_scale=scale, output_offset=offset)
    net.set_params(np.random.default_rng(seed).normal(size=net.n_params))
    return net


def _modules():
    mlp = MLP(2, (4,), "tanh", input_low=LOW, input_high=HIGH, output_scale=0.3, output_offset=1.5, seed=2)
    return {
        "rbf_2_inputs": NeuralModule(_rbf(1)),
        "mlp_2_inputs": NeuralModule(mlp),
        "sqrt_plus_rbf_2_inputs": CorrectedLaw(ExpressionLaw("sqrt_level", n_inputs=2), NeuralModule(_rbf(3, 0.05, 0.0))),
    }


def _controls():
    rng = np.random.default_rng(7)
    return np.stack([np.repeat(rng.uniform(2, 8, 9), 5)[:41] for _ in range(2)])[:, :, None]


def test_rbf_grid_scaling_and_derivatives():
    net = _rbf(5, n=(4, 3))
    assert net.n_params == 12 and net.center_grid.shape == (12, 2)
    assert np.allclose(net.widths, [10 / 3, 10 / 2])  # the grid spacing along each input's own range
    x = np.random.default_rng(0).uniform(0, 10, (7, 2))
    v, dx, dw = net.value_and_grads(x)
    for i in range(2):
        e = np.zeros(2)
        e[i] = 1e-6
        fd = (net.value(x + e) - net.value(x - e)) / 2e-6
        assert np.max(np.abs(dx[:, i] - fd)) <= 1e-7 * max(1.0, np.max(np.abs(fd)))
    w = net.get_params()
    for k in range(net.n_params):  # linear in the weights: dv/dw is exact for any step
        e = np.zeros_like(w)
        e[k] = 1.0
        assert np.allclose(net.value(x, w + e) - net.value(x, w), dw[:, k], rtol=0, atol=1e-14)
    # second differences along each axis: 2 per line of 4 along input 0 (3 lines), 1 per line of 3 (4 lines)
    D = net.smoothness_matrix()
    assert D.shape == (3 * 2 + 4 * 1, 12) and np.allclose(D.sum(axis=1), 0)
    back = module_from_dict(NeuralModule(net).to_dict())
    assert np.array_equal(back.value(x), net.value(x))


def test_rbf_rejects_mismatched_ranges():
    with pytest.raises(ValueError, match="same length"):
        RBFNetwork(4, [0.0, 0.0], [1.0])
    with pytest.raises(ValueError, match="n_centers"):
        RBFNetwork((4, 3, 2), [0.0, 0.0], [1.0, 1.0])


@pytest.mark.skipif(native._compiler() is None, reason="no C compiler (cc) on this machine")
@pytest.mark.parametrize("name", list(_modules()))
def test_compiled_loop_equals_numpy_for_two_input_slots(name):
    model = cascaded_tanks(outflow_slot=True, slot_inputs=("x1", "u"), module=_modules()[name])
    sel = model.select(modules=["upper_outflow"], constants=["k1", "k3"])
    y0 = np.array([[4.0, 3.0], [6.0, 2.0]])
    ev = model.evaluate(np.array([0.0]), y0[:1], np.zeros((1, 0)), np.array([[5.0]]), jacobian=True, parameters=sel)
    got = native.evaluate_point(model, model.index1_form, 0, 0.0, y0[0], np.zeros(0), np.array([5.0]), sel)
    for key in ("f", "f_y", "f_p"):
        ref = getattr(ev, key)[0]
        assert np.max(np.abs(got[key] - ref)) <= 1e-13 * (np.max(np.abs(ref)) or 1.0), key
    kw = dict(h=4.0, stages=3, newton=TIGHT, parameters=sel, initial_state_parameters=(0,))
    a = simulate(model, _controls(), y0, backend="native", **kw)
    b = simulate(model, _controls(), y0, backend="numpy", **kw)
    assert a.counters["backend"] == "native"
    assert np.max(np.abs(a.y - b.y)) <= 1e-10 * np.max(np.abs(b.y))
    scale = np.maximum(np.max(np.abs(b.dy_dp), axis=(0, 1, 2)), 1e-300)
    assert np.all(np.max(np.abs(a.dy_dp - b.dy_dp), axis=(0, 1, 2)) <= 1e-7 * scale)


@pytest.mark.parametrize("name", ["rbf_2_inputs", "mlp_2_inputs"])
@pytest.mark.parametrize("backend", ["native", pytest.param("numpy", marks=pytest.mark.slow)])
def test_rtrl_through_two_input_slots_matches_finite_differences(name, backend):
    if backend == "native" and native._compiler() is None:
        pytest.skip("no C compiler (cc) on this machine")
    model = cascaded_tanks(outflow_slot=True, slot_inputs=("x1", "u"), module=_modules()[name])
    sel = model.select(modules=["upper_outflow"], constants=["k2"])
    theta0 = model.parameter_vector(sel)
    u = _controls()[:1]
    y0 = np.array([4.0, 3.0])

    def run(theta, **kw):
        model.set_parameter_vector(sel, theta)
        return simulate(model, u, y0, h=4.0, stages=3, newton=TIGHT, backend=backend, **kw)

    exact = run(theta0, parameters=sel).dy_dp[0]  # (N+1, 2, P)
    for j in range(sel.size):
        step = 1e-3 * max(1.0, abs(theta0[j]))

        def at(delta):
            th = theta0.copy()
            th[j] += delta
            return run(th).y[0]
        fd = (4 * (at(step / 2) - at(-step / 2)) / step - (at(step) - at(-step)) / (2 * step)) / 3
        scale = np.max(np.abs(fd))
        assert np.max(np.abs(exact[:, :, j] - fd)) <= 1e-6 * scale + 1e-12, (j, np.max(np.abs(exact[:, :, j] - fd)), scale)
    model.set_parameter_vector(sel, theta0)
