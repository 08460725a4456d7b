"""Is the nominal model inconsistent with the data beyond noise? Two stated tests.

After the initial states are re-estimated (:mod:`semidae.core.diagnose.residuals`), the residual of a
correct model is white noise. Two tests, each at level α (default 0.001), reject the nominal
model when either does (family level ≤ 2α):

1. **Variance-ratio (von Neumann) whiteness test**, scale free, so it needs no noise level:
   per channel R = mean(r²) / (mean(Δr²)/2), differences across α switches left out (β jumps
   there). White noise gives R ≈ 1; a model error adds slow structure and raises R. The pooled
   statistic T = Σ_c √n_c (R_c − 1) is referred to its null distribution, computed by Monte Carlo
   on white Gaussian noise with the same sample counts and switch masks (4000 draws, seeded).
2. **Score (Lagrange-multiplier) likelihood-ratio test** against the effect library
   (:mod:`semidae.core.diagnose.locate`): the χ² gain of the best candidate, against the χ²_p quantile at
   α / (number of candidates) (Bonferroni); candidates scanned over onset times are referred to
   α / (candidates × onset positions). Weights are the noise levels estimated from the data.
"""

from __future__ import annotations

import numpy as np
from scipy import stats


def variance_ratio(r: np.ndarray, alpha: np.ndarray) -> tuple[float, float]:
    """(R, √n (R − 1)) of one residual series (any scale)."""
    r = np.asarray(r, float)
    keep = np.asarray(alpha)[1:] == np.asarray(alpha)[:-1]
    d = np.diff(r)[keep] if keep.sum() > 10 else np.diff(r)
    R = float(np.mean(r**2) / max(np.mean(d**2) / 2, 1e-300))
    return R, float(np.sqrt(len(r)) * (R - 1))


def whiteness_test(series: list[tuple[np.ndarray, np.ndarray]], level: float = 1e-3, draws: int = 4000,
                   seed: int = 12345) -> dict:
    """Pooled variance-ratio test over (residual, α) series; Monte Carlo null distribution."""
    T = 0.0
    rng = np.random.default_rng(seed)
    null = np.zeros(draws)
    for r, a in series:
        T += variance_ratio(r, a)[1]
        keep = np.asarray(a)[1:] == np.asarray(a)[:-1]
        if keep.sum() <= 10:
            keep = np.ones_like(keep)
        w = rng.standard_normal((draws, len(r)))
        d = np.diff(w, axis=1)[:, keep]
        R = np.mean(w**2, axis=1) / (np.mean(d**2, axis=1) / 2)
        null += np.sqrt(len(r)) * (R - 1)
    threshold = float(np.quantile(null, 1 - level))
    p = float((1 + np.sum(null >= T)) / (draws + 1))
    return {"name": "variance-ratio (von Neumann) whiteness test, pooled over channels",
            "statistic": float(T), "threshold": threshold, "p_value": p, "level": level,
            "reject": bool(T > threshold)}


def score_test(scores, n_onsets: int, level: float = 1e-3) -> dict:
    """Best library candidate's χ² gain against its Bonferroni χ²_p threshold."""
    m = max(len(scores), 1)
    best = None
    for s in scores:
        p_all = s.n_params
        g = s.gain if s.onset_s is not None else s.gain_from_start
        k = m * (n_onsets if s.onset_s is not None else 1)
        thr = float(stats.chi2.ppf(1 - level / k, p_all))
        excess = g - thr
        if best is None or excess > best["excess"]:
            best = {"candidate": s.cand.key, "statistic": float(g), "threshold": thr, "dof": p_all, "excess": excess,
                    "p_value": float(min(1.0, stats.chi2.sf(g, p_all) * k))}
    best = best or {"candidate": None, "statistic": 0.0, "threshold": np.inf, "dof": 0, "excess": -np.inf,
                    "p_value": 1.0}
    best.pop("excess")
    best.update(name="score (Lagrange-multiplier) χ² test of the effect library, Bonferroni", level=level,
                reject=bool(best["statistic"] > best["threshold"]))
    return best
