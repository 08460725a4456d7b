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
