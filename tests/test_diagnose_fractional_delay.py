"""A control delayed by a fraction of a sample (``hypotheses.delayed``, ``within_steps``,
``held_average``; ``Recorded.controls_within``).

A command held over each sample interval (zero-order hold) and delayed by 2.5 samples switches in
the middle of an interval. Held at its interval average it has the right impulse but not the
right timing; the simulation of a delayed control steps on a grid fine enough for the switch.
The truth here is the model driven by the command shifted by exactly 2.5 samples, simulated on a
grid of half samples; tests/support/oscillator.toml (20 samples per period, σ 0.01 m).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from semidae.core.data.model_truth import random_steps
from semidae.core.diagnose import hypotheses as hy
from semidae.core.diagnose.model_fit import Setting, Term, fit_terms
from semidae.core.flayer.simulate import held_controls, simulate
from semidae.core.learning.train import Recorded

SUPPORT = Path(__file__).parent / "support"


@pytest.mark.parametrize("samples, m", [(0.0, 1), (3.0, 1), (0.5, 2), (2.5, 2), (0.25, 4), (1.75, 4), (0.37, 4),
                                        (1 / 3, 4)])
def test_the_grid_within_a_sample_is_the_one_the_delayed_command_switches_on(samples, m):
    assert hy.within_steps(samples) == m


@pytest.mark.parametrize("samples", [0.25, 0.5, 2.5, 0.37, 4.0])
def test_the_held_average_is_the_mean_of_the_delayed_command_over_each_step(samples):
    """Against a brute-force mean (2000 points per step) of the held command shifted by d: exact
    to rounding where d is a whole number of steps, and to the midpoint rule's 1/2000 elsewhere."""
    rng = np.random.default_rng(1)
    u, dt = rng.normal(size=12), 0.1
    m = hy.within_steps(samples)
    got = hy.held_average(u, dt, dt / m, samples * dt)
    tau = (np.arange(len(got))[:, None] + (np.arange(2000) + 0.5)[None, :] / 2000) * dt / m - samples * dt
    ref = u[np.clip(np.floor(tau / dt + 1e-12).astype(int), 0, len(u) - 1)].mean(axis=1)
    np.testing.assert_allclose(got, ref, atol=2 * np.abs(u).max() / 2000)
    # one step per sample: the command linearly interpolated at t − d, the representation before
    t = dt * np.arange(len(u))
    np.testing.assert_allclose(hy.held_average(u, dt, dt, samples * dt), np.interp(t - samples * dt, t, u),
                               atol=1e-12)


def test_two_delayed_controls_keep_each_ones_grid():
    """Two controls delayed by 0.5 and 0.25 samples: the second delay refines the first one's
    grid (2 → 4 steps per sample) and each column is its own delayed command's averages."""
    rng = np.random.default_rng(2)
    u, dt = rng.normal(size=(10, 2)), 0.1
    model = SimpleNamespace(variables=[[], [], [SimpleNamespace(name="a"), SimpleNamespace(name="b")]])
    rec = Recorded("r", 0.0, dt, None, {}, u)
    rec = hy.delayed(rec, SimpleNamespace(kind="control_delay", target="a"), 0.5 * dt, model)
    assert rec.within == 2
    rec = hy.delayed(rec, SimpleNamespace(kind="control_delay", target="b"), 0.25 * dt, model)
    assert rec.within == 4 and rec.controls_within.shape == (9 * 4 + 1, 2)
    for k, d in enumerate((0.5 * dt, 0.25 * dt)):
        np.testing.assert_allclose(rec.controls_within[:, k], hy.held_average(u[:, k], dt, dt / 4, d), atol=1e-12)
    seg = rec.rows(3, 6)  # a segment keeps its part of the grid within the samples
    assert seg.n_steps == 3 and seg.within == 4
    np.testing.assert_array_equal(seg.controls_within, rec.controls_within[12:25])


def test_a_fractional_control_delay_is_fitted_to_the_noise(built):
    """χ² of the fit with the true delay (initial states free) is the noise's, K ± 4√(2K); with
    the command held at its interval averages instead (the representation before) it is not."""
    fm = built.model_file(SUPPORT / "oscillator.toml")
    dt, d = fm.setup.dt_s, 2.5 * fm.setup.dt_s
    u = random_steps(fm, 400, 4, hold=6)[:, 0]
    fine = held_controls(u, 2)
    fine = np.concatenate([np.full(5, u[0]), fine[:-5]])  # exactly 2.5 samples late, first value before
    tr = simulate(fm.model, fine[None, :, None], fm.setup.y0[None], t0=0.0, h=dt / 2, stages=fm.setup.stages)
    x = tr.channel("x_meas_m")[0][::2]
    sigma = float(fm.sigma["x_meas_m"])
    y = x + sigma * np.random.default_rng(5).standard_normal(len(x))
    rec = Recorded("late", 0.0, dt, None, {"x_meas_m": y}, u[:, None])
    setting = Setting(fm.spec, [rec], {"x_meas_m": sigma})
    hyp = next(h for h in hy.library(fm.spec, dt) if h.id == "control_delay:F")
    f = fit_terms(setting, [Term(hyp, delay_s=d)])
    K = len(y)
    assert abs(f.chi2 - K) < 4 * np.sqrt(2 * K), f.chi2
    averaged = hy.delayed(rec, hyp, d, fm.model)
    assert averaged.within == 2
    before = replace(averaged, controls_within=None)
    g = fit_terms(Setting(fm.spec, [before], {"x_meas_m": sigma}), [])
    assert g.chi2 > K + 5 * np.sqrt(2 * K), g.chi2  # measured: 673 against K = 401
