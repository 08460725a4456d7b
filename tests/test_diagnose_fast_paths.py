"""The diagnosis' cheaper paths give the very numbers of the ones they replace: the χ² functions
from scipy.special against scipy.stats.chi2, and the whiteness test's blocked Monte Carlo null
against the whole (draws, m) array at once."""

import numpy as np
from scipy import stats

from semidae.core.diagnose import chi2, detect


def test_chi2_functions_are_scipy_stats_to_the_bit():
    rng = np.random.default_rng(3)
    for _ in range(500):
        k = int(rng.integers(1, 80))
        x = float(rng.uniform(-1.0, 400.0))
        p = 1.0 - float(rng.uniform(1e-12, 1.0)) ** 3
        assert chi2.sf(x, k) == stats.chi2.sf(x, k)
        assert chi2.cdf(x, k) == stats.chi2.cdf(x, k)
        assert chi2.ppf(p, k) == stats.chi2.ppf(p, k)


def _whiteness_one_block(series, level=1e-3, draws=4000, seed=12345):
    """The test as first written: every draw of a series in one array."""
    T, rng, null = 0.0, np.random.default_rng(seed), np.zeros(draws)
    for item in series:
        r, a = item[0], item[1]
        valid = item[2] if len(item) > 2 else None
        stride = item[3] if len(item) > 3 else 1
        v, keep = detect._masks(a, valid, stride)
        T += detect.variance_ratio(r, a, valid, stride)[1]
        w = rng.standard_normal((draws, len(r)))
        d = detect._diff(w, stride, axis=1)[:, keep]
        null += np.sqrt(v.sum()) * (np.mean(w[:, v]**2, axis=1) / (np.mean(d**2, axis=1) / 2) - 1)
    return T, float(np.quantile(null, 1 - level)), float((1 + np.sum(null >= T)) / (draws + 1))


def test_the_blocked_whiteness_null_is_the_whole_array_one():
    rng = np.random.default_rng(0)
    steps = lambda n: np.repeat(rng.uniform(38, 65, n // 10 + 1), 10)[:n]  # noqa: E731
    series = [(rng.standard_normal(401), steps(401)) for _ in range(3)]
    series.append((rng.standard_normal(401), steps(401), rng.uniform(size=401) > 0.2, 3))
    series.append((rng.standard_normal(1001) + np.sin(np.arange(1001) / 5), steps(1001), rng.uniform(size=1001) > 0.1))
    for draws in (4000, 1000, 300):  # a partial last block too
        out = detect.whiteness_test(series, draws=draws)
        assert (out["statistic"], out["threshold"], out["p_value"]) == _whiteness_one_block(series, draws=draws)
