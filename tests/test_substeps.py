"""Integrator substeps (simulate(substeps=m), a model file's integrator.substeps): m Radau IIA steps of
h/m per sample interval with the control held, returned at the samples.

Tolerances from the mathematics: on the exothermic CSTR (tests/support/cstr.toml, which ignites
between two 2-s samples) the error against a tight scipy Radau reference must fall by
2^(2s-1) = 32 per doubling of m for s = 3 (order 5; measured 31-52 while the error is above
the reference's 1e-9), and sensitivities through substeps must match central differences.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from semidae.core.data.model_truth import random_steps
from semidae.core.flayer.simulate import simulate
from semidae.core.models import model_edit as me
from semidae.core.models.model_builder import build_file_model, load_model
from semidae.core.numerics.dae import SemidaeError

CSTR = Path(__file__).parent / "support" / "cstr.toml"


@pytest.fixture(scope="module")
def reactor():
    fm = load_model(CSTR)
    return fm, build_file_model(me.set_constants(fm.spec, {"UA": 800.0}))


def _reference(u: np.ndarray, n: int) -> np.ndarray:
    """The CSTR at UA = 800 W/K written out in NumPy, scipy Radau at rtol 1e-11 (states at the samples)."""
    def f(t, x):
        CA, T = x
        Tc = u[min(int(t // 2.0), len(u) - 1), 0]
        r = 1.2e9 * np.exp(-8750.0 / T) * CA
        return [1.6667 / 100 * (1 - CA) - r,
                1.6667 / 100 * (350 - T) + 5e4 / 239 * r + 800.0 / (100 * 239) * (Tc - T)]
    ts = np.arange(n + 1) * 2.0
    return solve_ivp(f, (0, ts[-1]), [0.5, 350.0], method="Radau", rtol=1e-11, atol=1e-10, t_eval=ts,
                     max_step=0.5).y.T


def test_substeps_converge_at_radau_order(reactor):
    fm, truth = reactor
    n = 300
    u = random_steps(fm, n, 1, hold=40)
    ref = _reference(u, n)
    err = [np.abs(simulate(truth.model, u, truth.setup.y0, h=2.0, substeps=m).y[0, :, 1] - ref[:, 1]).max()
           for m in (2, 4, 8)]
    orders = np.log2(np.array(err[:-1]) / np.array(err[1:]))
    assert err[-1] < 1e-4
    assert np.all(orders > 5 - 0.5), (err, orders)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # the failing one-step run
def test_substeps_integrate_an_ignition_one_step_per_sample_cannot(reactor):
    fm, truth = reactor
    u = random_steps(fm, 500, 11, hold=40)
    with pytest.raises(SemidaeError):
        simulate(truth.model, u, truth.setup.y0, h=2.0)
    tr = simulate(truth.model, u, truth.setup.y0, h=2.0, substeps=4)
    assert tr.y.shape == (1, 501, 2) and np.all(np.isfinite(tr.y))
    assert tr.counters["substeps"] == 4
    ref = _reference(u, 500)
    assert np.abs(tr.y[0, :, 1] - ref[:, 1]).max() < 0.05  # K; error of h/4 = 0.5 s at order 5


def test_the_file_setting_is_the_default_and_sensitivities_are_exact(reactor):
    fm, _ = reactor
    spec = fm.spec.model_copy(update={"integrator": fm.spec.integrator.model_copy(update={"substeps": 3})})
    fm3 = build_file_model(spec)
    assert fm3.model.substeps == 3
    u = random_steps(fm, 60, 2, hold=10)
    a = simulate(fm3.model, u, fm3.setup.y0, h=2.0)
    b = simulate(fm.model, u, fm.setup.y0, h=2.0, substeps=3)
    np.testing.assert_array_equal(a.y, b.y)
    sel = fm3.model.select(constants=["UA"])
    tr = simulate(fm3.model, u, fm3.setup.y0, h=2.0, parameters=sel)
    c = fm3.model.constant("UA")
    d = 1e-4 * c
    ys = []
    for v in (c + d, c - d):
        fm3.model.set_constant("UA", v)
        ys.append(simulate(fm3.model, u, fm3.setup.y0, h=2.0).y)
    fm3.model.set_constant("UA", c)
    fd = (ys[0] - ys[1]) / (2 * d)
    scale = np.abs(fd).max(axis=(0, 1))
    assert np.abs(tr.dy_dp[..., 0] - fd).max(axis=(0, 1)).max() / scale.max() < 1e-5
