"""Is the nominal model inconsistent with the data beyond noise? Three stated tests.

After the initial states are re-estimated (:mod:`semidae.core.diagnose.residuals`), the residual of a
correct model is sensor noise. Its noise model (:mod:`semidae.core.diagnose.noise`: AR(p) per
channel, white where the data do not support more) gives the prewhitening filter; samples treated
as outliers (:mod:`semidae.core.diagnose.outliers`) and the p rows after each are left out. On the
whitened residual e (white, unit variance for a correct model) three tests, each at level α
(default 0.001), reject the nominal model when any does (family level ≤ 3α by Bonferroni):

1. **Variance-ratio (von Neumann) whiteness test**, scale free: per series
   R = mean(e²) / (mean(Δe²)/2) over the valid rows, differences across α switches left out (β
   jumps there); for a slow sensor Δ is taken on the channel's own grid (e_t − e_{t−k}, every k-th
   row), and missing samples are not valid rows. White noise gives R ≈ 1; a model error the noise model does not explain adds slow
   structure and raises R. The pooled statistic T = Σ √n_b (R_b − 1) is referred to its null
   distribution by Monte Carlo on white Gaussian noise with the same masks (4000 draws, seeded)
   (von Neumann 1941; with estimated AR coefficients the test is conservative: the filter is fitted
   to the same residual).
2. **Score (Lagrange-multiplier) test** against the effect library (:mod:`semidae.core.diagnose.locate`):
   the χ² gain of the best candidate in the generalised least squares of the whitened residual on
   the whitened candidate columns (⟂ the whitened initial-state columns), against the χ²_p quantile
   at α / (number of candidates) (Bonferroni); candidates scanned over onset times are referred to
   α / (candidates × onset positions). With an estimated noise model the gain's scale is itself
   uncertain (most for slow columns under strongly coloured noise, where 1 − Σφ is small and
   poorly known): the quantile is that of χ²_p times a lognormal scale with the log-moments of the
   candidate's scale under noise models drawn around the estimate
   (:func:`semidae.core.diagnose.chi2.scaled_ppf`,
   :meth:`semidae.core.diagnose.noise.Prewhitener.gain_scale_log_moments`); plain χ² for ``white``.
3. **Input cross-correlation (portmanteau) test**, what model error does and sensor noise does not:
   model error follows the control; noise is independent of it. Per series the whitened residual
   is regressed on the control prefiltered by the same filter, A(q)(α − ᾱ), at lags
   :data:`INPUT_LAGS` samples; the regression χ² with the residual variance estimated from the
   series, S_b = eᵀP e / (eᵀ(I − P)e / (n − q)), is ≈ χ²_q under the null (the transfer-function
   identification of Box & Jenkins, *Time Series Analysis*, ch. 11, after Haugh 1976: both series
   prewhitened by the noise filter), pooled Σ_b S_b ~ χ²_{qB}. Ljung & Box (1978) is the
   portmanteau form of this for the residual's own autocorrelations; test 1 takes that role here.

The level holds when the noise model holds (Gaussian AR(p ≤ 5) sensor noise, independent between
channels and of the control, spikes beyond :data:`semidae.core.diagnose.outliers.OUTLIER_Z`); the
calibration benchmark (benchmarks/bench_diagnose_calibration.py) measures it on null recordings.
"""

from __future__ import annotations

import numpy as np
from semidae.core.diagnose import chi2


#: lags (samples) of the prefiltered control in the input cross-correlation test: 0 to 3 s at 0.2 s
INPUT_LAGS = (0, 1, 2, 4, 8, 15)


def _masks(alpha: np.ndarray, valid: np.ndarray | None, stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(rows used (m,), differences used (m − stride,)) of one series; difference t is
    r[t + stride] − r[t] (the channel's own grid: ``stride`` rows)."""
    a = np.asarray(alpha)
    v = np.ones(len(a), bool) if valid is None else np.asarray(valid, bool)
    k = int(stride)
    if k == 1:
        keep = (a[1:] == a[:-1]) & v[1:] & v[:-1]
        if keep.sum() <= 10:
            keep = v[1:] & v[:-1]
        return v, keep
    csw = np.concatenate([[0], np.cumsum(a[1:] != a[:-1])])
    both = v[k:] & v[:-k]
    keep = both & (csw[k:] == csw[:-k])
    if keep.sum() <= 10:
        keep = both
    return v, keep


def _diff(r: np.ndarray, stride: int = 1, axis: int = -1) -> np.ndarray:
    """Differences at ``stride`` rows along ``axis``."""
    if stride == 1:
        return np.diff(r, axis=axis)
    r = np.moveaxis(np.asarray(r), axis, -1)
    return np.moveaxis(r[..., stride:] - r[..., :-stride], -1, axis)


def variance_ratio(r: np.ndarray, alpha: np.ndarray, valid: np.ndarray | None = None,
                   stride: int = 1) -> tuple[float, float]:
    """(R, √n (R − 1)) of one residual series (any scale); ``valid`` rows only when given;
    differences at ``stride`` rows (a slow sensor's own grid)."""
    r = np.asarray(r, float)
    v, keep = _masks(alpha, valid, stride)
    d = _diff(r, stride)[keep]
    R = float(np.mean(r[v]**2) / max(np.mean(d**2) / 2, 1e-300))
    return R, float(np.sqrt(v.sum()) * (R - 1))


#: rows of Monte Carlo draws handled at once by :func:`whiteness_test` (256 × 400 doubles: 0.8 MB)
_NULL_BLOCK = 256


def whiteness_test(series: list[tuple], level: float = 1e-3, draws: int = 4000,
                   seed: int = 12345) -> dict:
    """Pooled variance-ratio test over (residual, α[, valid[, stride]]) series; Monte Carlo null distribution."""
    T = 0.0
    rng = np.random.default_rng(seed)
    null = np.zeros(draws)
    for item in series:
        r, a = item[0], item[1]
        valid = item[2] if len(item) > 2 else None
        stride = item[3] if len(item) > 3 else 1
        v, keep = _masks(a, valid, stride)
        if not v.any() or not keep.any():
            continue
        T += variance_ratio(r, a, valid, stride)[1]
        # the null draws in blocks of rows that stay in the cache: the same stream of normals
        # (the generator fills rows in order) and the same row means as one (draws, m) array
        for b0 in range(0, draws, _NULL_BLOCK):
            w = rng.standard_normal((min(_NULL_BLOCK, draws - b0), len(r)))
            d = _diff(w, stride, axis=1)[:, keep]
            R = np.mean(w[:, v]**2, axis=1) / (np.mean(d**2, axis=1) / 2)
            null[b0:b0 + len(w)] += np.sqrt(v.sum()) * (R - 1)
    threshold = float(np.quantile(null, 1 - level))
    p = float((1 + np.sum(null >= T)) / (draws + 1))
    return {"name": "variance-ratio (von Neumann) whiteness test, pooled over channels",
            "statistic": float(T), "threshold": threshold, "p_value": p, "level": level,
            "reject": bool(T > threshold)}


def score_test(scores, n_onsets: int, level: float = 1e-3) -> dict:
    """Best library candidate's χ² gain against its Bonferroni χ²_p threshold (a candidate from an
    onset counts once per onset searched: ``n_onsets``, or its own ``n_onsets`` where it has one)."""
    m = max(len(scores), 1)
    best = None
    for s in scores:
        p_all = s.n_params
        g = s.gain if s.onset_s is not None else s.gain_from_start
        k = m * ((getattr(s, "n_onsets", None) or n_onsets) if s.onset_s is not None else 1)
        mu, v = getattr(s, "scale_log", (0.0, 0.0))
        thr = float(chi2.scaled_ppf(1 - level / k, p_all, v, mu))
        excess = g - thr
        if best is None or excess > best["excess"]:
            best = {"candidate": s.cand.key, "statistic": float(g), "threshold": thr, "dof": p_all, "excess": excess,
                    "p_value": float(min(1.0, chi2.scaled_sf(g, p_all, v, mu) * k)),
                    "noise_scale_log_mean": float(mu), "noise_scale_log_var": float(v)}
    best = best or {"candidate": None, "statistic": 0.0, "threshold": np.inf, "dof": 0, "excess": -np.inf,
                    "p_value": 1.0}
    best.pop("excess")
    best.update(name="score (Lagrange-multiplier) χ² test of the effect library, Bonferroni", level=level,
                reject=bool(best["statistic"] > best["threshold"]))
    return best


def input_correlation_test(series: list[tuple], level: float = 1e-3) -> dict:
    """Pooled regression χ² of whitened residuals on their prefiltered, lagged control (test 3).

    ``series``: (e (m,), valid (m,), u (m,)) with e the whitened residual and u the control
    prefiltered by the same filter."""
    S, dof = 0.0, 0
    for e, valid, u in series:
        m = len(e)
        lags = [k for k in INPUT_LAGS if k < m // 4]
        t = np.arange(max(lags), m)
        t = t[np.asarray(valid, bool)[t]]
        q = len(lags)
        if len(t) < 4 * q + 10:
            continue
        U = np.stack([u[t - k] for k in lags], axis=1)
        U = U - U.mean(axis=0)
        if not np.all(np.ptp(U, axis=0) > 0):
            continue
        y = e[t]
        coef, *_ = np.linalg.lstsq(U, y, rcond=1e-10)
        fitted = U @ coef
        rss = float((y - fitted) @ (y - fitted))
        S += float(fitted @ fitted) / max(rss / (len(t) - q), 1e-300)
        dof += q
    if dof == 0:
        return {"name": "input cross-correlation (prefiltered control, lags " + str(list(INPUT_LAGS)) + ")",
                "statistic": 0.0, "threshold": float("inf"), "dof": 0, "p_value": 1.0, "level": level,
                "reject": False}
    thr = float(chi2.ppf(1 - level, dof))
    return {"name": f"input cross-correlation: whitened residual on the prefiltered control at lags "
                    f"{list(INPUT_LAGS)} samples, pooled χ²",
            "statistic": float(S), "threshold": thr, "dof": int(dof), "p_value": float(chi2.sf(S, dof)),
            "level": level, "reject": bool(S > thr)}
