"""The noise models' filters in NumPy (core/diagnose/arfilter.py) against scipy.signal.lfilter, to the last bit.

The diagnosis' numbers (noise models, score-test thresholds) were computed with lfilter; the NumPy
filters must not move them, so equality is exact (``array_equal``), not a tolerance.
"""

import subprocess
import sys

import numpy as np
import pytest

from semidae.core.diagnose import arfilter

signal = pytest.importorskip("scipy.signal")


def _taps(phi, k):
    """Row-grid taps of A(q^k) = 1 − Σ φ_j q^{−jk}."""
    t = np.zeros(len(phi) * k + 1)
    t[0] = 1.0
    t[k::k] = -np.asarray(phi)
    return t


@pytest.mark.parametrize("k", [1, 2, 5])
@pytest.mark.parametrize("p", [1, 2, 5])
def test_filters_equal_lfilter_bit_for_bit(p, k):
    rng = np.random.default_rng(100 * p + k)
    n, c = 203, 4
    phis = rng.normal(size=(p, c)) * 0.3
    x = rng.normal(size=(n, c)) * 10.0 ** rng.uniform(-2, 2, size=c)
    # AR 1/A, a model per column, and one model for every column; one column on its own
    ref = np.stack([signal.lfilter([1.0], _taps(phis[:, j], k), x[:, j]) for j in range(c)], axis=1)
    assert np.array_equal(arfilter.ar(phis, x, k), ref)
    assert np.array_equal(arfilter.ar(phis[:, 0], x, k), signal.lfilter([1.0], _taps(phis[:, 0], k), x, axis=0))
    assert np.array_equal(arfilter.ar(phis[:, 1], x[:, 1], k), ref[:, 1])
    # ARMA B/A with a shared numerator
    bh = rng.normal(size=p) * 0.3
    ref = np.stack([signal.lfilter(_taps(bh, k), _taps(phis[:, j], k), x[:, j]) for j in range(c)], axis=1)
    assert np.array_equal(arfilter.arma(np.concatenate([[1.0], -bh]), phis, x, k), ref)
    # FIR A: a series exactly; a matrix exactly from the first full stencil on, zero before it
    L = p * k
    assert np.array_equal(arfilter.fir(_taps(bh, k), x[:, 2]), signal.lfilter(_taps(bh, k), [1.0], x[:, 2]))
    y = arfilter.fir(_taps(bh, k), x)
    assert np.array_equal(y[L:], signal.lfilter(_taps(bh, k), [1.0], x, axis=0)[L:])
    assert not y[:L].any()


def test_filters_are_the_recursions():
    """Independent of scipy: the AR(1) impulse response is φ^t, A(q) undoes 1/A(q), and B/A is B after 1/A."""
    imp = np.zeros(50)
    imp[0] = 1.0
    assert np.allclose(arfilter.ar(np.array([0.8]), imp), 0.8 ** np.arange(50), rtol=1e-13, atol=0)
    rng = np.random.default_rng(3)
    x = rng.normal(size=(300, 3))
    phi = np.array([0.5, -0.2, 0.1])
    for k in (1, 5):
        y = arfilter.ar(phi, x, k)
        assert np.allclose(arfilter.fir(_taps(phi, k), y)[3 * k:], x[3 * k:], rtol=0, atol=1e-12)
        b = np.array([1.0, 0.4])
        assert np.allclose(arfilter.arma(b, phi, x, k)[k:], (y[k:] + 0.4 * y[:-k]), rtol=0, atol=1e-12)


def test_diagnosis_does_not_import_scipy_signal():
    """scipy.signal (and the scipy.stats it imports) cost ~0.45 s of CPU at a command's start; the
    noise models' filters and the spike scores' binomial tail need neither."""
    code = ("import sys\nimport numpy as np\nfrom semidae.core.diagnose.noise import fit_ar, Prewhitener\n"
            "x = np.random.default_rng(0).normal(size=300)\nx[1:] += 0.8 * x[:-1]\n"
            "m = fit_ar('H_m', [(x, np.ones(300, bool))], 1.0, 1.0, 'auto')\n"
            "assert m.p >= 1, m.p\nm.summary(); m.whiten(x)\n"
            "pw = Prewhitener([(0, 'H_m')], [300], {'H_m': m})\npw.gain_scale_log_moments(np.ones(300))\n"
            "from semidae.core.learning.robust import _binomial_tail\n_binomial_tail(3, 10, 0.1)\n"
            "print('scipy.signal' in sys.modules, 'scipy.stats' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False", "False"]


def test_binomial_tail_is_scipy_stats_bit_for_bit():
    """The spike scores' binomial tail without scipy.stats (core/learning/robust.py)."""
    from scipy import stats

    from semidae.core.learning.robust import _binomial_tail

    rng = np.random.default_rng(11)
    for _ in range(300):
        n = int(rng.integers(3, 2000))
        k = int(rng.integers(1, n + 1))
        p = float(rng.choice([rng.uniform(1e-4, 0.5), 1.0, 0.05]))
        assert _binomial_tail(k, n, p) == float(stats.binom.sf(k - 1, n, p))
