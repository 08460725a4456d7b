"""Spikes in the recordings: found by a local score, down-weighted by a Huber loss.

A spike is a single sample far from its neighbours; model error is smooth between α switches
(it is a trajectory error). Each sample's spike score is

    z_t = (r_t − median(r_{t−2}, r_{t−1}, r_{t+1}, r_{t+2})) / s,

r the residual of the nominal fit (noise units), s = 1.4826 · MAD of the deviations over the
channel's block (robust to the spikes themselves); a second pass leaves the samples found in the
first out of their neighbours' medians (two spikes two rows apart do not make the row between
them one). Model error can be sharp right after an α switch
(an actuator lag leaves a transient in β there): when a channel's large scores gather in the first
SWITCH_ROWS samples after the switches (at least 3 of them, and more than the share those samples
have of the block allows: binomial tail probability below 0.001 for spikes placed at random), those
samples are not scored for that channel (physics, not spikes).

Weights (IRLS of a Huber loss, Huber 1964; Holland & Welsch 1977): w_t = min(1, k / |z_t|) with
k = HUBER_K = 2.0 (≈ 99 % efficiency at the Gaussian, a 20 σ spike weighs 1/10 of a sample); the
square roots multiply the data rows of every hypothesis' residual (weights frozen at the nominal fit, so
χ² and BIC of the hypotheses compare). Samples with |z_t| > OUTLIER_Z = 4.5 (Gaussian noise: ~7e-6 of
the samples) are *outliers*: listed in the report with their size in σ, and left out of the mismatch
tests (:mod:`semidae.core.diagnose.detect`), so a spike can neither raise an alarm nor be named as
physics.
"""

from __future__ import annotations

import numpy as np
from scipy import stats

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


def spike_scores(r: np.ndarray, alpha: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(z (m,), deviation (m,)) of one residual series; z = 0 where not scored."""
    r = np.asarray(r, float)
    m = len(r)
    if m < 7:
        return np.zeros(m), np.zeros(m)
    dev = _deviation(r, np.zeros(m, bool))
    s = 1.4826 * np.median(np.abs(dev - np.median(dev)))
    if not s > 0:
        return np.zeros(m), dev
    dev = _deviation(r, np.abs(dev / s) > OUTLIER_Z)  # second pass: spikes are no sample's neighbours
    a = np.asarray(alpha)
    sw = np.zeros(m, bool)
    sw[1:] = a[1:] != a[:-1]  # a switch between t−1 and t
    after = np.convolve(sw.astype(float), np.ones(SWITCH_ROWS))[:m] > 0  # t within SWITCH_ROWS after one
    z = dev / s
    big = np.abs(z) > OUTLIER_Z
    n_after = int((big & after).sum())
    if n_after >= 3 and stats.binom.sf(n_after - 1, int(big.sum()), after.mean()) < 1e-3:
        z[after] = 0.0  # sharp residuals gather at the switches: the dynamics, not the sensor
    return z, dev


def find_outliers(residual: np.ndarray, rows, n_rows, recs, names=None) -> tuple[np.ndarray, np.ndarray, list[dict]]:
    """Huber √weights (K,), outlier mask (K,) and the list for the report, over stacked blocks."""
    K = len(residual)
    sw = np.ones(K)
    mask = np.zeros(K, bool)
    listed = []
    s = 0
    for (i, c), m in zip(rows, n_rows):
        z, dev = spike_scores(residual[s:s + m], recs[i].alpha_rad)
        w = np.minimum(1.0, HUBER_K / np.maximum(np.abs(z), 1e-300))
        sw[s:s + m] = np.sqrt(w)
        big = np.abs(z) > OUTLIER_Z
        mask[s:s + m] = big
        for k in np.where(big)[0]:
            rec = recs[i]
            listed.append({"recording": rec.name, "row": int(k), "t": float(rec.t0_s + k * rec.dt_s), "channel": c,
                           # r = prediction − recorded: the recorded sample stands −dev σ off its neighbours
                           "size_sigma": float(-dev[k]), "score": float(abs(z[k])), "weight": float(w[k])})
        s += m
    return sw, mask, listed
