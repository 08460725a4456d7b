"""The stage Newton matrix of Radau IIA solved through the eigen-decomposition of A⁻¹.

With one Jacobian J = ∂(f, G)/∂(y, z) for all s stages (the simplified Newton iteration of the
adaptive mode), the stage matrix of :func:`semidae.core.numerics.radau.stage_matrix` is

    S = I_s ⊗ [I_n 0] − h A ⊗ [f_y f_z]   (rows of the differential equations)
        I_s ⊗ [G_y G_z]                     (rows of the algebraic equations).

Multiplying the first rows by (hA)⁻¹ ⊗ I and the second by −1 gives (hA)⁻¹ ⊗ M − I_s ⊗ J with
M = diag(I_n, 0_m); with A⁻¹ = V Λ V⁻¹ and x = (V ⊗ I) w it falls apart into s systems

    (λ_k / h · M − J) w_k = [(V⁻¹ ⊗ I) r']_k,   r' = ((hA)⁻¹ R_Y, −R_Z),

one per eigenvalue λ_k of A⁻¹ (Hairer & Wanner, *Solving ODEs II*, §IV.8, eqs. 8.15–8.17;
RADAU5's transformation T). For s = 3 that is one real and one complex pair: one real
(n+m)×(n+m) inverse and one complex (n+m)×(n+m) inverse (the conjugate eigenvalue's system is
the conjugate one) instead of one real 3(n+m)×3(n+m) inverse, and the real one, with
λ = 1/γ0, is the error-estimate matrix M/(γ0 h) − J itself.

Solving S x = R then costs the transformed solves (:meth:`TransformedStageMatrix.solve`); for a
small system the product S⁻¹ is formed once from the same pieces and applied as one matrix
(fewer NumPy calls per Newton iteration); both give the direct inverse's iterates to round-off
(``tests/test_radau.py``).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from semidae.core.numerics.dae import Evaluation

#: s(n+m) up to which S⁻¹ is formed and applied as one matrix (cheaper in NumPy calls)
DENSE_LIMIT = 48


@dataclass(frozen=True)
class Eigen:
    """A⁻¹ = V diag(lam) V⁻¹ reduced to one eigenvalue per conjugate pair.

    lam (K,): the kept eigenvalues (real ones as float, those with positive imaginary part as
    complex);
    V (s, K), Vinv (K, s): their eigenvectors and the matching rows of V⁻¹ (real for real
    eigenvalues); weight (K,): 1 for a real eigenvalue, 2 for a pair (x = Σ weight·Re(V w));
    A_inv (s, s); Q (K, s, s) = weight_k V[:, k] V⁻¹[k, :] (A⁻¹'s spectral projectors, a pair's
    counted twice) and QA = Q A⁻¹ (K, s, s), from which S⁻¹ is assembled; lam_complex (K,)
    complex, real (K,) bool; error_index: the k with λ_k = 1/γ0 (odd s), else None.
    """

    lam: np.ndarray
    V: np.ndarray
    Vinv: np.ndarray
    weight: np.ndarray
    A_inv: np.ndarray
    Q: np.ndarray
    QA: np.ndarray
    lam_complex: np.ndarray
    real: np.ndarray
    error_index: int | None


@lru_cache(maxsize=None)
def _eigen_cached(A_bytes: bytes, s: int, gamma0: float) -> Eigen:
    A = np.frombuffer(A_bytes).reshape(s, s)
    A_inv = np.linalg.inv(A)
    lam, V = np.linalg.eig(A_inv)
    V = V.astype(complex)
    real = np.abs(lam.imag) <= 1e-10 * np.abs(lam)
    for k in np.flatnonzero(real):           # a real eigenvector, up to its phase
        j = np.argmax(np.abs(V[:, k]))
        V[:, k] = (V[:, k] * (abs(V[j, k]) / V[j, k])).real
        lam[k] = lam[k].real
    Vinv = np.linalg.inv(V)
    keep = real | (lam.imag > 0)
    lam = [complex(v) if v.imag != 0 else float(v.real) for v in lam[keep]]
    weight = np.where(real[keep], 1.0, 2.0)
    Q = weight[:, None, None] * np.einsum("ik,kj->kij", V[:, keep], Vinv[keep])
    lam_c = np.array(lam, dtype=complex)
    is_real = np.array([isinstance(v, float) for v in lam])
    hits = [k for k, v in enumerate(lam) if isinstance(v, float) and abs(v * gamma0 - 1.0) <= 1e-12]
    return Eigen(np.array(lam, dtype=object), V[:, keep], Vinv[keep], weight, A_inv, Q, Q @ A_inv, lam_c, is_real,
                 hits[0] if hits else None)


def eigen(tab) -> Eigen:
    """The decomposition of A⁻¹ for a Radau tableau (A (s, s) and γ0), cached per tableau."""
    key = id(tab)
    if key not in _EIGEN:
        A = np.ascontiguousarray(tab.A, dtype=float)
        _EIGEN[key] = (tab, _eigen_cached(A.tobytes(), A.shape[0], float(tab.gamma0)))
    return _EIGEN[key][1]


_EIGEN: dict[int, tuple] = {}   # id(tableau) -> (tableau, kept alive so the id stays its own; Eigen)


class TransformedStageMatrix:
    """S⁻¹ for the stage equations of B points with one Jacobian each, in transformed form.

    Parameters
    ----------
    tab : Tableau
    h : float
    jac : Evaluation with f_y (B, n, n), f_z (B, n, m), G_y (B, m, n), G_z (B, m, m)
    n, m : int

    Attributes
    ----------
    inverses : list of ndarray (B, p, p), p = n + m
        (λ_k/h M − J)⁻¹ per kept eigenvalue (complex for a pair).
    error_inverse : ndarray (B, p, p)
        (M/(γ0 h) − J)⁻¹, the real eigenvalue's inverse (for odd s), the error-estimate matrix.
    factorizations : int
        Inverses made (one per kept eigenvalue; a complex one counts once).
    """

    def __init__(self, tab, h: float, jac: Evaluation, n: int, m: int, dense: bool | None = None):
        self.s, self.n, self.m, self.h = tab.s, n, m, h
        p = n + m
        if m:
            J = np.concatenate([np.concatenate([jac.f_y, jac.f_z], axis=2),
                                np.concatenate([jac.G_y, jac.G_z], axis=2)], axis=1)
        else:
            J = jac.f_y
        self.eig = eig = eigen(tab)
        self.hA_inv = eig.A_inv / h
        mass = np.diag((np.arange(p) < n).astype(float))
        use_dense = dense if dense is not None else self.s * p <= DENSE_LIMIT
        if use_dense:
            # small: λ_k/h M − J for all kept k in one batch (K, B, p, p), inverted in one call
            # (complex; a real λ_k's inverse keeps a zero imaginary part, its arithmetic being real)
            inv = np.linalg.inv((eig.lam_complex / h)[:, None, None, None] * mass - J)
            self.inverses = [inv[k].real.copy() if eig.real[k] else inv[k] for k in range(len(eig.lam))]
        else:
            # large: each system on its own, a real λ_k's in real arithmetic
            self.inverses = [np.linalg.inv((lam / h) * mass - J) for lam in eig.lam]
        self.error_inverse = None if eig.error_index is None else self.inverses[eig.error_index]
        self.factorizations = len(self.inverses)
        self.dense = self._dense(inv) if use_dense else None

    def _transform_rhs(self, R: np.ndarray) -> np.ndarray:
        """r' (B, s, p) from R (B, s, p): (hA)⁻¹ on the differential rows, −1 on the algebraic."""
        n = self.n
        r = np.empty_like(R)
        r[:, :, :n] = np.einsum("ij,bjc->bic", self.hA_inv, R[:, :, :n])
        r[:, :, n:] = -R[:, :, n:]
        return r

    def solve(self, R: np.ndarray) -> np.ndarray:
        """x (B, s, p) with S x = R, R (B, s, p)."""
        if self.dense is not None:
            B = R.shape[0]
            return np.einsum("bij,bj->bi", self.dense, R.reshape(B, -1)).reshape(R.shape)
        return self._solve_transformed(R)

    def _solve_transformed(self, R: np.ndarray) -> np.ndarray:
        eig = self.eig
        r = self._transform_rhs(R)
        x = np.zeros(R.shape)
        for k, inv in enumerate(self.inverses):
            q = np.einsum("i,bic->bc", eig.Vinv[k], r)                  # (B, p), complex for a pair
            if isinstance(eig.lam[k], float):
                q = q.real
            w = np.einsum("bcd,bd->bc", inv, q)
            x += eig.weight[k] * np.einsum("i,bc->bic", eig.V[:, k], w).real
        return x

    def _dense(self, inv: np.ndarray) -> np.ndarray:
        """S⁻¹ (B, s p, s p) from the per-eigenvalue inverses inv (K, B, p, p):
        S⁻¹ = Σ_k Re(Q_k ⊗ inv_k) times the right-hand-side transformation, i.e. Q_k (hA)⁻¹ on
        the differential columns and −Q_k on the algebraic ones."""
        eig, n, s, h = self.eig, self.n, self.s, self.h
        B, p = inv.shape[1:3]
        D = np.empty((B, s, p, s, p))
        D[..., :n] = np.einsum("kij,kbcd->bicjd", eig.QA / h, inv[..., :n]).real
        if p > n:
            D[..., n:] = -np.einsum("kij,kbcd->bicjd", eig.Q, inv[..., n:]).real
        return D.reshape(B, s * p, s * p)
