"""The χ² distribution's tail, CDF and quantile for the diagnosis' tests, from ``scipy.special``.

These are the functions ``scipy.stats.chi2`` evaluates (``chdtrc``, ``chdtr``, ``2 gammaincinv(k/2, p)``,
scipy 1.17), so every threshold and p-value is the same to the last bit; importing
``scipy.stats`` costs about 0.5 s of CPU more than ``scipy.special`` at a command's start.
"""

from __future__ import annotations

import numpy as np
from scipy import special


def sf(x, dof):
    """P(X > x) for X ~ χ²(dof); 1 for x ≤ 0."""
    return special.chdtrc(dof, np.maximum(x, 0.0))


def cdf(x, dof):
    """P(X ≤ x) for X ~ χ²(dof); 0 for x ≤ 0."""
    return special.chdtr(dof, np.maximum(x, 0.0))


def ppf(p, dof):
    """The p-quantile of χ²(dof) (p in [0, 1])."""
    return 2.0 * special.gammaincinv(np.asarray(dof, float) / 2.0, p)


#: Gauss–Hermite nodes of the lognormal scale in :func:`scaled_sf` (probabilists' form)
_GH = np.polynomial.hermite_e.hermegauss(48)


def scaled_sf(x, dof, log_var: float, log_mean: float = 0.0):
    """P(S X > x) for X ~ χ²(dof) and an independent scale S = exp(L), L ~ N(log_mean, log_var):
    a χ² statistic whose noise level is itself estimated (:meth:`semidae.core.diagnose.noise.Prewhitener.log_gain_variance`).
    ``log_var`` = 0 is the χ² tail. Gauss–Hermite quadrature over L (48 nodes)."""
    if log_var <= 0:
        return sf(np.asarray(x, float) * np.exp(-log_mean), dof)
    z, w = _GH
    L = log_mean + np.sqrt(log_var) * z
    x = np.asarray(x, float)
    return np.sum(w * sf(x[..., None] * np.exp(-L), dof), axis=-1) / np.sqrt(2 * np.pi)


def scaled_ppf(p, dof, log_var: float, log_mean: float = 0.0):
    """The p-quantile of :func:`scaled_sf`'s distribution (bisection on ln x, to 1e-10 relative)."""
    if log_var <= 0:
        return float(ppf(p, dof) * np.exp(log_mean))
    q = 1.0 - float(p)
    lo = np.log(max(float(ppf(p, dof)), 1e-300)) + log_mean - 12.0 * np.sqrt(log_var) - 1.0  # a bracket
    hi = np.log(max(float(ppf(p, dof)), 1e-300)) + log_mean + 12.0 * np.sqrt(log_var) + 1.0
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        if scaled_sf(np.exp(mid), dof, log_var, log_mean) > q:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-10:
            break
    return float(np.exp(0.5 * (lo + hi)))
