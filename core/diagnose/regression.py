"""Score-test regressions shared by the localisations: the χ² gain of explaining a residual by columns.

The residual r0 (K,) is in noise units (white and unit variance for a correct model, after the
optional prewhitening ``transform``); Q (K, q) is an orthonormal basis of the nuisance columns
(estimated initial states, sensor offsets) already refitted at the nominal fit. A candidate's
linearised output columns X (K, p) are projected orthogonal to Q and r0 is regressed on them:
the χ² gain 2 r0·X̂β − ‖X̂β‖² (= r0ᵀ P r0 for least squares) is the score (Lagrange-multiplier)
statistic of the candidate, ≈ χ²_p under the null (Rao 1948; Silvey 1959).

Used by :mod:`semidae.core.diagnose.locate` (the reentry vehicle) and
:mod:`semidae.core.diagnose.model_locate` (any model file).
"""

from __future__ import annotations

from typing import Callable

import numpy as np


def nuisance_basis(J: np.ndarray) -> np.ndarray:
    """Q (K, q): an orthonormal basis of the columns of J (K, n), rank-trimmed (columns of the QR
    whose |R_jj| is below 1e-10 of the largest are dropped); (K, 0) for no columns."""
    if J.shape[1] == 0:
        return np.zeros((J.shape[0], 0))
    Q, R = np.linalg.qr(J)
    d = np.abs(np.diag(R))
    return Q[:, d > 1e-10 * max(d.max(), 1e-300)]


def _project(Q: np.ndarray, cols: np.ndarray, transform: Callable | None) -> np.ndarray:
    cols = np.atleast_2d(cols.T).T
    if transform is not None:
        cols = transform(cols)
    return cols - Q @ (Q.T @ cols)


def projected_gain(r0: np.ndarray, Q: np.ndarray, cols: np.ndarray,
                   transform: Callable | None = None) -> tuple[float, np.ndarray]:
    """χ² gain and coefficients (p,) of regressing r0 (K,) on ``cols`` (K, p) or (K,) ⟂ Q (K, q).

    Columns are scaled to unit norm first; columns of norm below 1e-9 of the largest are left
    out (coefficient 0), and the least squares uses rcond 1e-10 (collinear columns share).
    """
    Xp = _project(Q, cols, transform)
    scale = np.sqrt(np.maximum(np.einsum("ij,ij->j", Xp, Xp), 1e-300))
    keep = scale > 1e-9 * max(scale.max(), 1e-300)
    if not keep.any():
        return 0.0, np.zeros(Xp.shape[1])
    A = Xp[:, keep] / scale[keep]
    coef, *_ = np.linalg.lstsq(A, r0, rcond=1e-10)
    fitted = A @ coef
    beta = np.zeros(Xp.shape[1])
    beta[keep] = coef / scale[keep]
    return float(2 * r0 @ fitted - fitted @ fitted), beta


def ridge_fit(r0: np.ndarray, Q: np.ndarray, cols: np.ndarray,
              transform: Callable | None = None) -> tuple[float, np.ndarray, np.ndarray]:
    """(χ² gain, coefficients (p,), z-scores (p,)) of a slightly ridged regression of r0 on ``cols`` ⟂ Q.

    For many piecewise-constant columns (time bins) some of which the data barely inform: the
    ridge λ = 10⁻⁶ tr(XᵀX)/p keeps the solve defined; z = coef / √diag((XᵀX + λI)⁻¹) (unit
    noise variance: r0 in noise units).
    """
    Xp = _project(Q, cols, transform)
    p = Xp.shape[1]
    G = Xp.T @ Xp
    lam = 1e-6 * np.trace(G) / p + 1e-300
    coef = np.linalg.solve(G + lam * np.eye(p), Xp.T @ r0)
    cov = np.linalg.pinv(G + lam * np.eye(p))
    fitted = Xp @ coef
    gain = float(2 * r0 @ fitted - fitted @ fitted)
    z = coef / np.sqrt(np.maximum(np.diag(cov), 1e-300))
    return gain, coef, z


def fisher_std(J: np.ndarray, scale: float = 1.0, rcond: float = 1e-10) -> np.ndarray:
    """1σ (P,) of least-squares parameters from the Fisher information JᵀJ (J (K, P), rows in noise
    units), times √``scale`` (the residual variance factor); ``nan`` for a parameter the data do
    not identify.

    The columns are scaled to unit norm before the inverse (parameters span many orders of
    magnitude) and the inverse is taken through the singular values of the scaled J: a direction
    whose singular value is below ``rcond`` times the largest is not identified, and every parameter
    with a share in it gets ``nan`` — a pseudo-inverse would give such a parameter a variance near
    zero, the opposite of the truth (Seber and Wild 1989, §3.4 on ill-conditioned fits).
    """
    J = np.asarray(J, dtype=float)
    P = J.shape[1]
    if P == 0:
        return np.zeros(0)
    d = np.sqrt(np.einsum("ij,ij->j", J, J))
    out = np.full(P, np.nan)
    live = d > 0
    if not live.any():
        return out
    _, S, Vt = np.linalg.svd(J[:, live] / d[live], full_matrices=False)
    ok = S > rcond * S[0]
    var = (Vt[ok] ** 2 / S[ok, None] ** 2).sum(0)
    lost = (np.abs(Vt[~ok]) > 1e-6).any(0) if (~ok).any() else np.zeros(live.sum(), bool)
    sd = np.sqrt(var * scale) / d[live]
    sd[lost] = np.nan
    out[live] = sd
    return out
