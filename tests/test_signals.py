"""Tests of semidae.core.data.signals: shapes, bounds, seeds, hold times, doublet shape, multisine spectrum."""
from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from semidae.core.data.recordings import from_arrays
from semidae.core.data.signals import (
    SIGNAL_KINDS,
    doublet,
    make_signal,
    polyharmonic,
    random_steps,
    signal_options,
    signal_times,
)


def runs(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(values, lengths) of the constant runs of x."""
    starts = np.flatnonzero(np.r_[True, x[1:] != x[:-1]])
    lengths = np.diff(np.r_[starts, x.size])
    return x[starts], lengths


def test_signal_times_paper_grid():
    t = signal_times(400)
    assert t.shape == (401,)
    assert t[0] == 419.0
    assert t[-1] == pytest.approx(499.0, rel=1e-15)
    np.testing.assert_allclose(np.diff(t), 0.2, rtol=1e-12)
    np.testing.assert_array_equal(signal_times(3, t0_s=0.0, dt_s=0.5), [0.0, 0.5, 1.0, 1.5])
    with pytest.raises(ValueError, match="dt_s"):
        signal_times(3, dt_s=0.0)


@pytest.mark.parametrize("kind", SIGNAL_KINDS)
def test_shape_bounds_last_row_and_seeds(kind):
    a = make_signal(kind, 400, seed=11)
    assert a.shape == (401,) and a.dtype == np.float64
    assert a[-1] == a[-2]
    assert a.min() >= 38.0 and a.max() <= 65.0
    np.testing.assert_array_equal(a, make_signal(kind, 400, seed=11))
    assert not np.array_equal(a, make_signal(kind, 400, seed=12))
    low, high = -10.0, 5.0
    b = make_signal(kind, 120, seed=3, low_deg=low, high_deg=high,
                    **({"center_deg": 0.0} if kind == "doublet" else {}))
    assert b.min() >= low and b.max() <= high


@pytest.mark.parametrize("kind", SIGNAL_KINDS)
def test_signal_makes_a_valid_recording(kind):
    alpha = make_signal(kind, 400, seed=0)
    rec = from_arrays(signal_times(400), {"alpha_deg": alpha})
    assert rec.n_steps == 400 and rec.dt_s == pytest.approx(0.2, rel=1e-12)


def test_single_step_sequences():
    a = random_steps(1, seed=0)
    assert a.shape == (2,) and a[0] == a[1]
    d = doublet(1, seed=0)
    assert d.shape == (2,)


def test_random_steps_hold_times_within_limits():
    # holds of U[1, 5] s rounded to 0.2 s steps: 5..25 steps; only the last run may be cut short
    for seed in range(5):
        a = random_steps(2000, seed=seed)
        _, lengths = runs(a[:-1])
        assert lengths[:-1].min() >= 5 and lengths[:-1].max() <= 25
        assert lengths[-1] <= 25
        # the holds are spread over the range, not pinned at one value
        assert lengths[:-1].min() <= 7 and lengths[:-1].max() >= 23


def test_random_steps_fixed_and_short_holds():
    _, lengths = runs(random_steps(100, seed=1, hold_min_s=1.0, hold_max_s=1.0)[:-1])
    assert np.all(lengths == 5)
    _, lengths = runs(random_steps(200, seed=1, hold_min_s=0.01, hold_max_s=0.05)[:-1])
    assert np.all(lengths == 1)  # rounds to zero steps -> at least one step


def test_random_steps_levels_uniform():
    levels, _ = runs(random_steps(60000, seed=5)[:-1])
    assert levels.size > 3000
    res = stats.kstest((levels - 38.0) / 27.0, "uniform")
    assert res.pvalue > 1e-3  # fixed seed: deterministic, guards the level law


def test_doublet_structure():
    center, amp, jitter = 51.5, 10.0, 0.3
    a = doublet(400, seed=4, center_deg=center, amplitude_deg=amp, amplitude_jitter=jitter)
    values, lengths = runs(a[:-1])
    off = np.flatnonzero(values != center)
    assert off.size >= 4
    # pulses come in mirrored pairs of 4 s = 20 steps (the last pair may be cut by the end)
    for i in off[::2]:
        if i + 1 < values.size and lengths[i + 1] == 20:
            assert lengths[i] == 20
            assert values[i] + values[i + 1] == pytest.approx(2 * center, abs=1e-12)
            assert (1 - jitter) * amp - 1e-12 <= abs(values[i] - center) <= amp + 1e-12
    signs = np.sign(values[off[::2]] - center)
    assert set(signs.tolist()) == {-1.0, 1.0}


def test_doublet_clipped_to_bounds():
    a = doublet(400, seed=1, amplitude_deg=30.0, amplitude_jitter=0.0)
    assert set(np.unique(a)) <= {38.0, 51.5, 65.0}
    assert a.min() == 38.0 and a.max() == 65.0


def test_polyharmonic_spans_range_and_holds_spectrum():
    n, K = 400, 8
    a = polyharmonic(n, seed=9, n_harmonics=K)
    assert a.min() == pytest.approx(38.0, abs=1e-12) and a.max() == pytest.approx(65.0, abs=1e-12)
    # the n step samples cover one period exactly: all non-DC energy sits in DFT bins 1..K
    spec = np.abs(np.fft.rfft(a[:-1])) ** 2
    inband = spec[1 : K + 1]
    assert spec[K + 1 :].sum() <= 1e-20 * inband.sum()
    np.testing.assert_allclose(inband, inband.mean(), rtol=1e-9)  # flat amplitude spectrum
    # Schroeder phases keep the crest factor low; in-phase cosines would reach sqrt(2K) = 4
    u = a[:-1] - a[:-1].mean()
    assert np.abs(u).max() / np.sqrt(np.mean(u**2)) < 2.0


def test_polyharmonic_nyquist_limit():
    with pytest.raises(ValueError, match="n_harmonics"):
        polyharmonic(16, seed=0, n_harmonics=8)
    assert polyharmonic(17, seed=0, n_harmonics=8).shape == (18,)


def test_make_signal_dispatch_and_errors():
    np.testing.assert_array_equal(make_signal("steps", 50, seed=2, hold_max_s=2.0),
                                  random_steps(50, seed=2, hold_max_s=2.0))
    np.testing.assert_array_equal(make_signal("doublet", 50, seed=2), doublet(50, seed=2))
    np.testing.assert_array_equal(make_signal("polyharmonic", 50, seed=2), polyharmonic(50, seed=2))
    with pytest.raises(ValueError, match="allowed: steps, doublet, polyharmonic"):
        make_signal("chirp", 10, seed=0)
    with pytest.raises(ValueError, match=r"'amplitude_deg'.*allowed: low_deg"):
        make_signal("steps", 10, seed=0, amplitude_deg=3.0)
    assert "pulse_s" in signal_options("doublet")
    bad = [
        dict(n_steps=0),
        dict(n_steps=2.5),
        dict(n_steps=True),
        dict(seed=-1),
        dict(seed=1.5),
        dict(low_deg=50.0, high_deg=50.0),
        dict(low_deg=60.0, high_deg=40.0),
        dict(high_deg=91.0),
        dict(low_deg=-95.0),
        dict(low_deg=float("nan")),
        dict(hold_min_s=3.0, hold_max_s=2.0),
        dict(hold_min_s=0.0),
        dict(dt_s=-0.2),
    ]
    for case in bad:
        args = dict(n_steps=10, seed=0) | case
        n = args.pop("n_steps")
        with pytest.raises(ValueError) as err:
            make_signal("steps", n, **args)
        named = [k for k in case if k in str(err.value)]
        assert named, (case, str(err.value))
    with pytest.raises(ValueError, match="center_deg"):
        make_signal("doublet", 10, seed=0, center_deg=70.0)
    with pytest.raises(ValueError, match="amplitude_jitter"):
        make_signal("doublet", 10, seed=0, amplitude_jitter=1.5)
