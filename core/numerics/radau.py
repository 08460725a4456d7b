"""Radau IIA implicit Runge–Kutta: the tableau for any s, the stage Newton solve, one step.

This is the network's F-layer. For the semi-explicit DAE y' = f, 0 = G (or 0 = g) the stage
equations at step n are, for i = 1..s,

    R_Y,i = Y_i − y_n − h Σ_j a_ij f(t_n + c_j h, Y_j, Z_j, u_n) = 0
    R_Z,i = G(t_n + c_i h, Y_i, Z_i, u_n) = 0        (index-1 / "baumgarte" form)
       or   g(t_n + c_i h, Y_i) = 0                   ("index2" form)

and, the method being stiffly accurate, y_{n+1} = Y_s, z_{n+1} = Z_s (Hairer & Wanner,
*Solving ODEs II*, §IV.5 and §VI.1). Orders: y 2s−1; z 2s−1 (index 1), s (index 2).

Newton uses a stage matrix built from Jacobians f_y, f_z, G_y, G_z at each stage point
(``stage_matrix``); it is reused while the iteration contracts well and refreshed when it
does not. The convergence test needs two iterates to estimate the contraction rate θ and stops
when θ/(1−θ)·‖ΔW‖ ≤ 1 in a scaled norm (Hairer & Wanner IV.8, eq. 8.10), unless the increment
is already at round-off level, so it cannot stop early on a lucky first step.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from numpy.polynomial import legendre

from semidae.core.numerics.dae import Evaluation, NewtonError

#: largest contraction rate accepted before the stage matrix is refreshed
THETA_REFRESH = 0.5
#: machine epsilon; increments below ~100 eps in the scaled norm are round-off
EPS = np.finfo(float).eps


@dataclass(frozen=True)
class Tableau:
    """Radau IIA coefficients for s stages.

    Attributes
    ----------
    s : int
    c : ndarray, shape (s,)     nodes, zeros of P_s(2x−1) − P_{s−1}(2x−1); c_s = 1
    A : ndarray, shape (s, s)   Σ_j a_ij c_j^{k−1} = c_i^k / k, k = 1..s (collocation)
    b : ndarray, shape (s,)     weights = last row of A (stiffly accurate)
    gamma0 : float              weight of f(t_n, y_n) in the embedded error estimate
    e : ndarray, shape (s,)     err = γ0 h f_n + Σ e_j (Y_j − y_n) before filtering
    """

    s: int
    c: np.ndarray
    A: np.ndarray
    b: np.ndarray
    gamma0: float
    e: np.ndarray


@lru_cache(maxsize=None)
def radau_tableau(s: int) -> Tableau:
    """Radau IIA tableau of s stages (order 2s − 1), computed, not typed in.

    The embedded estimate of order s uses nodes (0, c_1..c_s) with weight γ0 at 0, γ0 the
    inverse of the real eigenvalue of A⁻¹ for odd s (as RADAU5, Hairer & Wanner IV.8), the
    inverse of the smallest eigenvalue modulus otherwise.
    """
    if not isinstance(s, (int, np.integer)) or s < 1 or s > 7:
        raise ValueError(f"stages must be an integer in 1..7, not {s!r}")
    s = int(s)
    # Radau right nodes: roots of P_s(x) - P_{s-1}(x) on [-1, 1], mapped to [0, 1]
    coef = np.zeros(s + 1)
    coef[s], coef[s - 1] = 1.0, -1.0
    roots = np.sort(np.real(legendre.legroots(coef)))
    c = (roots + 1.0) / 2.0
    c[-1] = 1.0
    k = np.arange(1, s + 1)
    V = c[None, :] ** (k[:, None] - 1)  # V[k, j] = c_j^(k-1)
    rhs = c[None, :] ** k[:, None] / k[:, None]  # rhs[k, i] = c_i^k / k
    A = np.linalg.solve(V, rhs).T
    b = A[-1].copy()
    eig = np.linalg.eigvals(np.linalg.inv(A))
    real = eig[np.abs(eig.imag) < 1e-10].real
    gamma0 = 1.0 / (real.max() if len(real) else np.abs(eig).min())
    # embedded weights: gamma0 * p(0) + sum bh_i p(c_i) exact for degree <= s-1
    rhs_e = 1.0 / k - gamma0 * (k == 1)
    bh = np.linalg.solve(V, rhs_e)
    e = np.linalg.solve(A.T, bh - b)
    return Tableau(s, c, A, b, float(gamma0), e)


@dataclass(frozen=True)
class StageSolution:
    """Converged stages of one step.

    Y (B, s, n), Z (B, s, m): stage values; iterations: Newton iterations used;
    matrix_inverse (B, N, N): inverse of the stage matrix used last; exact says whether it
    was evaluated at the converged stages (then it serves the sensitivities); rate: the last
    estimated contraction rate θ of the iteration (None after a single iteration).
    """

    Y: np.ndarray
    Z: np.ndarray
    iterations: int
    matrix_inverse: np.ndarray
    exact: bool
    evaluation: Evaluation | None = None
    rate: float | None = None


@dataclass
class Counters:
    """Cost counters that tests and benchmarks read."""

    steps: int = 0
    rejected: int = 0
    newton_iterations: int = 0
    function_evaluations: int = 0
    jacobian_evaluations: int = 0
    factorizations: int = 0
    algebraic_solves: int = 0

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def stage_points(tab: Tableau, t_n: np.ndarray, h: float, Y: np.ndarray, Z: np.ndarray, u: np.ndarray):
    """Flatten stages to M = B*s evaluation points: t (M,), Y (M, n), Z (M, m), u (M, n_u)."""
    B, s, n = Y.shape
    t = np.asarray(t_n, dtype=float).reshape(-1, 1) + h * tab.c
    if t.shape[0] != B:
        t = np.broadcast_to(t, (B, s))
    return t.reshape(-1), Y.reshape(B * s, n), Z.reshape(B * s, -1), np.repeat(u, s, axis=0)


def stage_matrix(tab: Tableau, h: float, ev: Evaluation, B: int, n: int, m: int) -> np.ndarray:
    """∂R/∂W for the stage equations, shape (B, s(n+m), s(n+m)), stage-major [Y_i, Z_i].

    ``ev`` holds Jacobians at the B*s stage points (f_y (B*s, n, n), ...).
    """
    s, p = tab.s, n + m
    f_y = ev.f_y.reshape(B, s, n, n)
    f_z = ev.f_z.reshape(B, s, n, m)
    G_y = ev.G_y.reshape(B, s, m, n)
    G_z = ev.G_z.reshape(B, s, m, m)
    J = np.zeros((B, s, p, s, p))
    J[:, :, :n, :, :n] = -h * np.einsum("ij,bjrc->birjc", tab.A, f_y)
    J[:, :, :n, :, n:] = -h * np.einsum("ij,bjrc->birjc", tab.A, f_z)
    ar = np.arange(s)
    J[:, ar, :n, ar, :n] += np.eye(n)
    J[:, ar, n:, ar, :n] = G_y.transpose(1, 0, 2, 3)
    J[:, ar, n:, ar, n:] = G_z.transpose(1, 0, 2, 3)
    return J.reshape(B, s * p, s * p)


def stage_residual(model, tab: Tableau, form: str, points, h: float, y_n, W, counters: Counters):
    """R (B, s, n+m) of the stage equations at the stages W = (Y, Z) (B, s, n+m).

    ``points``: (t (B*s,), u (B*s, n_u)) of :func:`stage_points` (they stay over the iteration).
    """
    B, s, p = W.shape
    n = y_n.shape[1]
    t, u = points
    ev = model.evaluate(t, W[:, :, :n].reshape(B * s, n), W[:, :, n:].reshape(B * s, p - n), u, form=form)
    counters.function_evaluations += 1
    R = np.empty_like(W)
    R[:, :, :n] = W[:, :, :n] - y_n[:, None, :] - h * np.einsum("ij,bjn->bin", tab.A, ev.f.reshape(B, s, n))
    R[:, :, n:] = ev.G.reshape(B, s, p - n)
    return R


def newton_solve(matrix, R: np.ndarray) -> np.ndarray:
    """x (B, s, p) with S x = R for R (B, s, p): ``matrix`` is S⁻¹ (B, s p, s p) or an object
    with ``solve(R)`` (:class:`semidae.core.numerics.transformed.TransformedStageMatrix`)."""
    if isinstance(matrix, np.ndarray):
        B = R.shape[0]
        return np.einsum("bij,bj->bi", matrix, R.reshape(B, -1)).reshape(R.shape)
    return matrix.solve(R)


@dataclass
class NewtonSettings:
    """Stage Newton tolerances: increments are scaled by atol·typical + rtol·|W|."""

    rtol: float = 1e-12
    atol: float = 1e-12
    max_iterations: int = 12
    typical: np.ndarray | None = field(default=None, repr=False)


def solve_stages(
    model,
    tab: Tableau,
    form: str,
    t_n: np.ndarray,
    h: float,
    y_n: np.ndarray,
    z_n: np.ndarray,
    u: np.ndarray,
    settings: NewtonSettings,
    counters: Counters,
    matrix_inverse: np.ndarray | None = None,
    predictor: tuple[np.ndarray, np.ndarray] | np.ndarray | None = None,
    exact: bool = False,
    parameters=None,
    step: int | None = None,
) -> StageSolution:
    """Solve the stage equations of one step by (simplified) Newton.

    Parameters
    ----------
    t_n : ndarray, shape (B,)     step start times
    y_n : ndarray, shape (B, n)   states at t_n
    z_n : ndarray, shape (B, m)   algebraic variables at t_n (Newton start for Z)
    u : ndarray, shape (B, n_u)   control held over the step (zero-order hold)
    matrix_inverse : ndarray (B, N, N), TransformedStageMatrix or None
        A stage-matrix inverse to reuse (refreshed when θ > THETA_REFRESH or on divergence); see
        :func:`newton_solve`.
    predictor : (Y0, Z0), W0 (B, s, n+m) or None
        Starting stages; default Y_i = y_n, Z_i = z_n.
    exact : bool
        Re-evaluate the stage matrix at the converged stages (for sensitivities).
    parameters : ParameterSelection or None
        With ``exact``, also f_θ and G_θ at the converged stages (``solution.evaluation``).

    Raises
    ------
    NewtonError
        Naming the time and step when the iteration diverges or does not converge.
    """
    B, n = y_n.shape
    m = z_n.shape[1]
    s = tab.s
    if predictor is None:
        W = np.repeat(np.concatenate([y_n, z_n], axis=1)[:, None, :], s, axis=1)
    elif isinstance(predictor, np.ndarray):
        W = predictor                       # never written to: each update makes a new array
    else:
        W = np.concatenate([predictor[0], predictor[1]], axis=2)
    typ = settings.typical if settings.typical is not None else np.ones(n + m)
    t_st, _, _, u_st = stage_points(tab, t_n, h, W[:, :, :n], W[:, :, n:], u)

    def refresh(W):
        ev = model.evaluate(t_st, W[:, :, :n].reshape(B * s, n), W[:, :, n:].reshape(B * s, m), u_st,
                            form=form, jacobian=True)
        counters.jacobian_evaluations += 1
        counters.factorizations += 1
        try:
            return np.linalg.inv(stage_matrix(tab, h, ev, B, n, m))
        except np.linalg.LinAlgError:  # a non-finite or singular Jacobian: the step cannot be taken
            t_w = float(np.ravel(t_n)[0])
            where = f" step {step}," if step is not None else ""
            raise NewtonError(f"stage Newton iteration failed at{where} t = {t_w:.6g} s (h = {h:.3g} s): singular "
                              "stage matrix; try a smaller step (integrator.substeps), check the controls and the "
                              "model", t=t_w, step=step) from None

    fresh = matrix_inverse is None
    Minv = refresh(W) if fresh else matrix_inverse
    atol_typ, count = settings.atol * typ, s * (n + m)
    refreshes = 0
    err_prev = None
    k = 0
    while True:
        k += 1
        counters.newton_iterations += 1
        R = stage_residual(model, tab, form, (t_st, u_st), h, y_n, W, counters)
        dW = -newton_solve(Minv, R)
        sc = atol_typ + settings.rtol * np.abs(W)
        err = np.sqrt(np.add.reduce((dW / sc) ** 2, axis=(1, 2)) / count)  # (B,), the scaled RMS norm
        err_max = err.max()
        finite = bool(np.isfinite(err).all())
        theta = None if err_prev is None else (err / np.maximum(err_prev, 1e-300)).max()
        # increments within ~1e4 eps of the values are round-off: stagnation there is convergence
        noise = err_max <= 1e4 * EPS / settings.rtol
        if theta is not None and theta >= 1.0 and noise and finite:
            break
        diverging = (not finite) or (theta is not None and theta >= 1.0)
        slow = theta is not None and theta > THETA_REFRESH and err_max > 1.0
        if diverging or (slow and not fresh) or k > settings.max_iterations:
            if refreshes >= 6 or (not finite and fresh):
                worst = int(np.nanargmax(np.where(np.isfinite(err), err, np.inf)))
                t_w = float(np.ravel(t_n)[worst if np.size(t_n) > 1 else 0])
                where = f" step {step}," if step is not None else ""
                raise NewtonError(
                    f"stage Newton iteration failed at{where} t = {t_w:.6g} s (trajectory {worst}, "
                    f"h = {h:.3g} s): {'non-finite values' if not finite else f'contraction rate {theta:.3g}'}"
                    f" after {k} iterations; try a smaller step (integrator.substeps), check the controls and the model",
                    t=t_w, step=step)
            Minv = refresh(W)
            fresh, refreshes, err_prev, k = True, refreshes + 1, None, 0
            continue
        W = W + dW
        at_roundoff = err_max <= 100 * EPS / settings.rtol
        if at_roundoff or (theta is not None and theta < 1.0 and (theta / (1.0 - theta) * err).max() <= 1.0):
            break
        err_prev = err
    Y, Z = W[:, :, :n].copy(), W[:, :, n:].copy()
    ev = None
    if exact:
        ev = model.evaluate(*stage_points(tab, t_n, h, Y, Z, u), form=form, jacobian=True, parameters=parameters)
        counters.jacobian_evaluations += 1
        counters.factorizations += 1
        Minv = np.linalg.inv(stage_matrix(tab, h, ev, B, n, m))
    return StageSolution(Y, Z, k, Minv, exact, ev, None if theta is None else float(theta))
