"""Spikes: a local spike score and Huber weights, shared by training and the diagnosis.

A spike is a single sample far from its neighbours; model error is smooth between control
switches (it is a trajectory error). Each sample's spike score is

    z_t = (r_t − median(r_{t−2}, r_{t−1}, r_{t+1}, r_{t+2})) / s,

r the residual (noise units), s = 1.4826 · MAD of the deviations over the series (robust to the
spikes themselves); a second pass leaves the samples found in the first out of their neighbours'
medians (two spikes two rows apart do not make the row between them one). With missing samples
the neighbours are the adjacent *present* samples (the series is scored on its own sub-grid, so
a sensor at one fifth of the rate has neighbours five rows apart). Model error can be sharp
right after a control switch (an actuator lag leaves a transient in β there): when a series' large
scores gather in the first SWITCH_ROWS samples after the switches (at least 3 of them, and more
than the share those samples have of the series allows: binomial tail probability below 0.001 for
spikes placed at random), those samples are not scored (physics, not spikes).

Weights (IRLS of a Huber loss, Huber 1964; Holland & Welsch 1977): w_t = min(1, k / |z_t|) with
k = HUBER_K = 2.0 (≈ 99 % efficiency at the Gaussian; a 20 σ spike weighs 1/10 of a sample).
Samples with |z_t| > OUTLIER_Z = 4.5 (Gaussian noise: ~7e-6 of the samples) are *outliers*.
The weights are frozen for one least-squares run and recomputed between runs (iteratively
reweighted least squares): the residual vector's data rows are multiplied by √w.
"""

from __future__ import annotations

import numpy as np

HUBER_K = 2.0
OUTLIER_Z = 4.5
SWITCH_ROWS = 4
ROBUST = ("huber", "none")


def _deviation(r: np.ndarray, flagged: np.ndarray) -> np.ndarray:
    """r_t − median of its (up to four) neighbours t±1, t±2 that are not ``flagged``."""
    m = len(r)
    x = np.where(flagged, np.nan, r)
    pad = np.pad(x, 2, mode="reflect")
    nb = np.stack([pad[0:m], pad[1:m + 1], pad[3:m + 3], pad[4:m + 4]], axis=1)
    allnan = np.all(np.isnan(nb), axis=1)
    nb[allnan] = np.pad(r, 2, mode="reflect")[np.arange(m)[allnan, None] + np.array([0, 1, 3, 4])]
    return r - np.nanmedian(nb, axis=1)


def switches(u: np.ndarray) -> np.ndarray:
    """(m,) bool: a control switch between row t−1 and t (u (m,) or (m, n_u))."""
    a = np.asarray(u)
    a = a.reshape(len(a), -1)
    sw = np.zeros(len(a), bool)
    sw[1:] = np.any(a[1:] != a[:-1], axis=1)
    return sw


def spike_scores(r: np.ndarray, u: np.ndarray, present: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(z (m,), deviation (m,)) of one residual series on the time grid; z = 0 where not scored
    (and at missing samples: ``present`` (m,) bool, None for all)."""
    r = np.asarray(r, float)
    m = len(r)
    sw = switches(u)
    if present is not None and not np.all(present):
        idx = np.flatnonzero(present)
        # a switch anywhere since the previous present sample counts for this one
        csw = np.cumsum(sw)
        sub_sw = np.zeros(len(idx), bool)
        sub_sw[1:] = csw[idx[1:]] > csw[idx[:-1]]
        z_s, d_s = _scores(r[idx], sub_sw)
        z, dev = np.zeros(m), np.zeros(m)
        z[idx], dev[idx] = z_s, d_s
        return z, dev
    return _scores(r, sw)


def _scores(r: np.ndarray, sw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    m = len(r)
    if m < 7:
        return np.zeros(m), np.zeros(m)
    dev = _deviation(r, np.zeros(m, bool))
    s = 1.4826 * np.median(np.abs(dev - np.median(dev)))
    if not s > 0:
        return np.zeros(m), dev
    dev = _deviation(r, np.abs(dev / s) > OUTLIER_Z)  # second pass: spikes are no sample's neighbours
    after = np.convolve(sw.astype(float), np.ones(SWITCH_ROWS))[:m] > 0  # t within SWITCH_ROWS after one
    z = dev / s
    big = np.abs(z) > OUTLIER_Z
    n_after = int((big & after).sum())
    if n_after >= 3 and _binomial_tail(n_after, int(big.sum()), after.mean()) < 1e-3:
        z[after] = 0.0  # sharp residuals gather at the switches: the dynamics, not the sensor
    return z, dev


def _binomial_tail(k: int, n: int, p: float) -> float:
    """P(X >= k) for X ~ Binomial(n, p), 1 ≤ k ≤ n, 0 ≤ p ≤ 1.

    ``scipy.stats.binom.sf(k − 1, n, p)`` evaluates the ufunc ``scipy.special._ufuncs._binom_sf``
    (Boost's binomial, scipy 1.17); called directly, the same bits without importing scipy.stats
    (~0.6 s of CPU at a command's start, paid by a diagnosis whose spikes sit after control switches)."""
    try:
        from scipy.special._ufuncs import _binom_sf
    except ImportError:  # another SciPy's layout: the public route
        from scipy import stats

        return float(stats.binom.sf(k - 1, n, p))
    return float(_binom_sf(float(k - 1), n, p))


def huber_weight(z: np.ndarray) -> np.ndarray:
    """w = min(1, HUBER_K / |z|) (the Huber loss' IRLS weight of a standardised residual)."""
    return np.minimum(1.0, HUBER_K / np.maximum(np.abs(z), 1e-300))


def outlier_entry(name: str, t0_s: float, dt_s: float, row: int, channel: str, z: float, dev: float) -> dict:
    """One listed outlier: recording, row (0-based sample), t, channel, size in σ, score, weight.

    r = prediction − recorded, so the recorded sample stands −dev σ off its neighbours."""
    return {"recording": name, "row": int(row), "t": float(t0_s + row * dt_s), "channel": channel,
            "size_sigma": float(-dev), "score": float(abs(z)), "weight": float(huber_weight(np.array([z]))[0])}
