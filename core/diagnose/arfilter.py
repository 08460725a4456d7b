"""The linear filters of the noise models in NumPy: FIR A(q), AR 1/A(q) and ARMA B(q)/A(q), many columns at once.

The noise models (:mod:`semidae.core.diagnose.noise`) filter with A(q^k) = 1 − Σ_j φ_j q^{−jk}
(a channel sampled every k rows) and its inverse. ``scipy.signal.lfilter`` did this one series at
a time, and importing scipy.signal (which imports scipy.stats) costs ~0.45 s of CPU at the start of
a command. These functions give the same numbers to the last bit (tested against it in
tests/test_diagnose_noise_filters.py) and take a matrix of columns, each with its own model:

- :func:`fir` is ``np.convolve(b, column)[:n]`` per column, as ``lfilter(b, [1], x, axis=0)``
  computes it. For a matrix the columns are laid end to end with ``len(b) − 1`` zeros between
  them and convolved once; rows t ≥ len(b) − 1 (a full stencil) are the same dot products and
  hence the same bits, the rows before them are set to zero (no caller uses them: they are not
  valid whitened rows).
- :func:`ar` and :func:`arma` run lfilter's recursion (direct form II transposed, Oppenheim &
  Schafer, *Discrete-Time Signal Processing*, 3rd ed., §6.5) with the same operations in the same
  order, one time step at a time over all columns (for a stride k the k interleaved series, which
  the zero taps keep apart, are columns of their own). A single column runs on Python floats
  (IEEE doubles as in C, no fused multiply–add), where NumPy's per-call overhead would dominate.
"""

from __future__ import annotations

import numpy as np


def fir(b: np.ndarray, x: np.ndarray) -> np.ndarray:
    """y_t = Σ_j b_j x_{t−j} along axis 0 of x (n,) or (n, c); for a matrix, rows t < len(b) − 1 are zero."""
    b = np.asarray(b, float)
    x = np.asarray(x, float)
    n = x.shape[0]
    if x.ndim == 1:
        return np.convolve(b, x)[:n]
    L = len(b) - 1
    c = x.shape[1]
    if L == 0:
        return x * b[0]
    flat = np.zeros((c, n + L))
    flat[:, L:] = x.T
    y = np.convolve(b, flat.ravel())[: c * (n + L)].reshape(c, n + L)[:, L:].T.copy()
    y[:L] = 0.0
    return y


def _interleave(x: np.ndarray, k: int) -> tuple[np.ndarray, int]:
    """(n, c) -> (ceil(n/k), k·c): row r holds times r·k .. r·k + k − 1 (zero-padded at the end)."""
    n, c = x.shape
    nk = -(-n // k)
    xp = np.zeros((nk * k, c))
    xp[:n] = x
    return xp.reshape(nk, k * c), n


def _columns(phi: np.ndarray, c: int) -> np.ndarray:
    """(p, c): one model for every column, or the models given per column."""
    phi = np.asarray(phi, float)
    return np.repeat(phi[:, None], c, axis=1) if phi.ndim == 1 else phi


def ar(phi: np.ndarray, x: np.ndarray, stride: int = 1) -> np.ndarray:
    """y_t = x_t + Σ_j φ_j y_{t−j·stride} from rest, along axis 0: ``lfilter([1], A, x, axis=0)``.

    x (n,) or (n, c); phi (p,) (every column) or (p, c) (a model per column)."""
    x = np.asarray(x, float)
    one = x.ndim == 1
    X = x[:, None] if one else x
    P = _columns(phi, X.shape[1])
    if P.shape[0] == 0:
        return x.copy()
    k = int(stride)
    if k > 1:
        Xs, n = _interleave(X, k)
        Y = _ar_rows(np.tile(P, (1, k)), Xs).reshape(-1, X.shape[1])[:n]
    else:
        Y = _ar_rows(P, X)
    return Y[:, 0] if one else Y


def _ar_rows(P: np.ndarray, X: np.ndarray) -> np.ndarray:
    """The recursion on consecutive rows: lfilter's order, the deepest lag first, x added last."""
    n, c = X.shape
    p = P.shape[0]
    if c == 1:
        ph = [float(v) for v in P[:, 0]]
        y = [0.0] * n
        for t, xt in enumerate(X[:, 0].tolist()):
            acc = None
            for j in range(min(p, t), 0, -1):
                term = ph[j - 1] * y[t - j]
                acc = term if acc is None else acc + term
            y[t] = xt if acc is None else acc + xt
        return np.array(y)[:, None]
    Y = np.empty((n, c))
    rows = [P[j] for j in range(p)]
    for t in range(n):
        acc = None
        for j in range(min(p, t), 0, -1):
            term = rows[j - 1] * Y[t - j]
            acc = term if acc is None else acc + term
        Y[t] = X[t] if acc is None else acc + X[t]
    return Y


def arma(b: np.ndarray, phi: np.ndarray, x: np.ndarray, stride: int = 1) -> np.ndarray:
    """B(q^stride)/A(q^stride) x from rest along axis 0 (``lfilter(B, A, x, axis=0)``): ``b`` the
    numerator's coefficients at lags 0, stride, 2·stride, … (shared), ``phi`` (p,) or (p, c) as in :func:`ar`."""
    x = np.asarray(x, float)
    one = x.ndim == 1
    X = x[:, None] if one else x
    c = X.shape[1]
    P = _columns(phi, c)
    b = np.asarray(b, float)
    L = max(P.shape[0], len(b) - 1)
    B = np.zeros(L + 1)
    B[: len(b)] = b
    A = np.zeros((L, c))
    A[: P.shape[0]] = -P
    k = int(stride)
    if k > 1:
        Xs, n = _interleave(X, k)
        Y = _df2t_rows(B, np.tile(A, (1, k)), Xs).reshape(-1, c)[:n]
    else:
        Y = _df2t_rows(B, A, X)
    return Y[:, 0] if one else Y


def _df2t_rows(B: np.ndarray, A: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Direct form II transposed as lfilter runs it: y = z_0 + b_0 x; z_j = (z_{j+1} + x b_{j+1}) − y a_{j+1}."""
    n, c = X.shape
    L = len(B) - 1
    if L == 0:
        return X * B[0]
    z = [np.zeros(c) for _ in range(L)]
    Y = np.empty((n, c))
    for t in range(n):
        xt = X[t]
        yt = z[0] + B[0] * xt
        for j in range(L - 1):
            z[j] = z[j + 1] + xt * B[j + 1] - yt * A[j]
        z[L - 1] = xt * B[L] - yt * A[L - 1]
        Y[t] = yt
    return Y
