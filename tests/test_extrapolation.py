"""Extrapolation: a neural slot knows the input range its training data visited, a simulation that
leaves it is flagged (Trajectory.extrapolation, TrainingResult.extrapolation), and a law plus a
correction fades the correction out beyond it (core/modules/laws.fade_window).

Two tanks (core/models/test_problems.cascaded_tanks) with the upper outflow a slot of x1 filled
by √x1 + an RBF correction; the data come from a known smooth correction. Training drives the
pump over [2, 4] V only, the validation record over [2, 8] V, so its upper level climbs beyond
every level the training visited.
"""

import numpy as np
import pytest

from semidae.core.flayer import native
from semidae.core.flayer.simulate import extrapolation_flags, simulate
from semidae.core.learning.train import Objective, Recorded, train
from semidae.core.models.description import Setup
from semidae.core.models.test_problems import cascaded_tanks
from semidae.core.modules.laws import CorrectedLaw, ExpressionLaw, NeuralModule, VisitedRange, fade_window, module_from_dict
from semidae.core.modules.rbf import RBFNetwork
from semidae.core.numerics.radau import NewtonSettings

TIGHT = NewtonSettings(rtol=1e-13, atol=1e-13)
Y0 = np.array([1.0, 0.5])


def _corrected(weights=None, fade=0.1):
    net = RBFNetwork(8, 0.0, 10.0, output_scale=0.1)
    if weights is not None:
        net.set_params(weights)
    return CorrectedLaw(ExpressionLaw("sqrt_level"), NeuralModule(net), fade=fade)


def _model(module):
    m = cascaded_tanks(outflow_slot=True, slot_inputs=("x1",), module=module)
    for k, v in {"k1": 0.05, "k2": 0.04, "k3": 0.05, "k4": 0.03}.items():
        m.set_constant(k, v)
    return m


def _pump(lo, hi, seed, n=301):
    rng = np.random.default_rng(seed)
    return np.repeat(rng.uniform(lo, hi, n // 15 + 1), 15)[:n]


@pytest.fixture(scope="module")
def trained():
    truth_w = 0.5 * np.sin(np.arange(8.0))
    truth = _model(_corrected(truth_w, fade=None))
    u_train, u_val = _pump(2, 4, 1), _pump(2, 8, 2)
    y_train = simulate(truth, u_train, Y0, h=4.0).channel("x2_V")[0]
    y_val = simulate(truth, u_val, Y0, h=4.0).channel("x2_V")[0]
    model = _model(_corrected())
    setup = Setup(0.0, Y0.copy(), 4.0, 3, "index1", np.zeros(0), {})
    sel = model.select(modules=["upper_outflow"])
    obj = Objective(model, setup, sel, [Recorded("train", 0.0, 4.0, u_train, {"x2_V": y_train})], sigma={"x2_V": 0.01})
    val = Objective(model, setup, sel, [Recorded("val", 0.0, 4.0, u_val, {"x2_V": y_val})], sigma={"x2_V": 0.01})
    res = train(obj, validation=val, max_iterations=15, patience=15)
    return model, res, u_train, u_val, val


def test_the_window_carries_the_fit_to_unvisited_levels(trained):
    """The issue's failure: an unregularised RBF correction fits the training record and ruins the
    validation record beyond the visited levels. Faded, the same correction beats the nominal law there."""
    model, res, _, _, val = trained
    nominal = res.history[0]["validation_rmse"]  # iteration 0: the correction is zero, the law alone
    assert res.validation_errors["x2_V"]["rmse"] < 0.9 * nominal
    mod = model.modules["upper_outflow"]
    fade, mod.fade = mod.fade, None
    try:
        unfaded = val.errors(res.theta)["x2_V"]["rmse"]
    finally:
        mod.fade = fade
    assert unfaded > 5 * nominal, (unfaded, nominal)


def test_fade_window_is_one_inside_smooth_and_small_outside():
    x = np.linspace(-3, 13, 161)[:, None]
    w, dw = fade_window(x, np.array([2.0]), np.array([8.0]), np.array([1.0]))
    assert np.all(w[(x[:, 0] >= 2) & (x[:, 0] <= 8)] == 1.0)
    assert w[np.argmin(np.abs(x[:, 0] - 11.0))] == pytest.approx(np.exp(-4.5), rel=1e-12)  # 3 ℓ beyond
    fd = (fade_window(x + 1e-6, [2.0], [8.0], [1.0])[0] - fade_window(x - 1e-6, [2.0], [8.0], [1.0])[0]) / 2e-6
    # C¹ only: at the box edges w'' jumps by 1/ℓ², so central differences err by up to h/(2ℓ²)
    assert np.max(np.abs(dw[:, 0] - fd)) <= 1e-6


def test_training_records_the_visited_range_and_flags_the_validation_record(trained):
    model, res, u_train, u_val, _ = trained
    mod = model.modules["upper_outflow"]
    x1_train = simulate(model, u_train, Y0, h=4.0).y[0, :, 0]
    low, high = res.visited_ranges["upper_outflow"]["x1"]
    assert (low, high) == (pytest.approx(x1_train.min(), rel=1e-9), pytest.approx(x1_train.max(), rel=1e-9))
    assert np.allclose(mod.visited.low, [low]) and np.allclose(mod.visited.high, [high])
    assert module_from_dict(mod.to_dict()).visited.to_dict() == mod.visited.to_dict()
    tr = simulate(model, u_val, Y0, h=4.0)
    x1 = tr.y[0, :, 0]
    assert x1.max() > high + 1.0  # the validation record climbs well beyond the visited levels
    (flag,) = [f for f in tr.extrapolation if f["input"] == "x1" and x1.max() > f["visited_high"]]
    first = int(np.flatnonzero(x1 > high + 1e-9 * max(1, high))[0])
    assert flag["slot"] == "upper_outflow" and flag["first_time_s"] == pytest.approx(4.0 * first)
    assert flag["max_excess"] == pytest.approx(x1.max() - high, rel=1e-9)
    (named,) = [f for f in res.extrapolation if f["input"] == "x1" and f["worst_value"] > high]
    assert named["recording"] == "val" and named["max_excess"] == pytest.approx(flag["max_excess"], rel=1e-6)
    assert not simulate(model, u_train, Y0, h=4.0).extrapolation  # the training record stays inside


def test_correction_fades_beyond_the_visited_range(trained):
    model, res, _, _, _ = trained
    mod = model.modules["upper_outflow"]
    (low,), (high,) = mod.visited.low, mod.visited.high
    ell = 0.1 * 10.0
    x = np.linspace(0.05, 10.0, 200)[:, None]
    c = mod.correction.value(x)
    assert np.max(np.abs(c)) > 5.0  # unregularised, the correction is wild where no data were
    delta = mod.value(x) - mod.base.value(x)
    inside = (x[:, 0] >= low) & (x[:, 0] <= high)
    assert np.array_equal(mod.value(x)[inside], (mod.base.value(x) + c)[inside])  # untouched where the data were
    far = x[:, 0] >= high + 3 * ell
    assert far.any() and np.all(np.abs(delta[far]) <= np.exp(-4.5) * np.abs(c[far]) * (1 + 1e-12))
    v, dv, dw = mod.value_and_grads(x)
    fd = (mod.value(x + 1e-6) - mod.value(x - 1e-6)) / 2e-6
    assert np.max(np.abs(dv[:, 0] - fd)) <= 1e-6 * max(1.0, np.max(np.abs(c)))  # h/(2ℓ²)·|c| at the edges


@pytest.mark.skipif(native._compiler() is None, reason="no C compiler (cc) on this machine")
def test_compiled_loop_applies_the_window_like_numpy(trained):
    model, res, _, u_val, _ = trained
    sel = model.select(modules=["upper_outflow"], constants=["k2"])
    kw = dict(h=4.0, stages=3, newton=TIGHT, parameters=sel, initial_state_parameters=(0,))
    a = simulate(model, u_val, Y0, backend="native", **kw)
    b = simulate(model, u_val, Y0, backend="numpy", **kw)
    assert a.counters["backend"] == "native" and a.extrapolation  # the run leaves the window's box
    assert np.max(np.abs(a.y - b.y)) <= 1e-10 * np.max(np.abs(b.y))
    scale = np.maximum(np.max(np.abs(b.dy_dp), axis=(0, 1, 2)), 1e-300)
    assert np.all(np.max(np.abs(a.dy_dp - b.dy_dp), axis=(0, 1, 2)) <= 1e-7 * scale)
    # and the window changed the run: without it the same weights give another trajectory
    plain = _model(_corrected(model.modules["upper_outflow"].get_params(), fade=None))
    c = simulate(plain, u_val, Y0, h=4.0, newton=TIGHT)
    assert np.max(np.abs(c.y - b.y)) > 1e-3


def test_flags_name_every_trajectory_of_a_batch():
    model = _model(_corrected(np.zeros(8)))
    model.modules["upper_outflow"].visited = VisitedRange([0.5], [1.5])
    u = np.stack([_pump(0.8, 1.0, 3), _pump(5, 8, 4)])[:, :, None]
    tr = simulate(model, u, Y0, h=4.0)
    flags = {f["trajectory"]: f for f in extrapolation_flags(model, np.broadcast_to(tr.t_s, (2, 301)), tr.y, tr.z, tr.u)}
    assert flags == {f["trajectory"]: f for f in tr.extrapolation}
    assert set(flags) == {0, 1}  # one drains below 0.5 V, one fills beyond 1.5 V
    assert flags[0]["worst_value"] < 0.5 and flags[1]["worst_value"] > 1.5
