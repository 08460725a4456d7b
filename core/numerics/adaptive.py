"""Adaptive Radau IIA for general DAE use, in the manner of Hairer's RADAU5.

The step is the same stage solve as the fixed-step F-layer (:func:`semidae.core.numerics.radau.solve_stages`),
with the Newton matrix built from one Jacobian at the step start and reused across stages; the
Jacobian itself is kept over steps while Newton converges fast (as RADAU5 does).
Local error: with M = diag(I_n, 0_m) and J = ∂(f, G)/∂(y, z) at (t_n, y_n, z_n),

    err = (M / (γ0 h) − J)⁻¹ [F(t_n, y_n, z_n) + M Σ_j e_j (W_j − w_n) / (γ0 h)]

(Hairer & Wanner, *Solving ODEs II*, §IV.8, eq. 8.19-8.20, with the embedded weights of
:func:`semidae.core.numerics.radau.radau_tableau`); on a first or a rejected step a large estimate is improved by
one more solve with F at w_n + err. In the "index2" form the algebraic components' scale is
divided by h (RADAU5's index-2 scaling). Step-size control: the standard controller with the
Newton-iteration safety factor and Gustafsson's predictive correction.

RADAU5's economy (Hairer & Wanner, §IV.8, and the code's THET, QUOT1, QUOT2): the Jacobian is
kept over steps while the last Newton iteration contracted by θ ≤ THET (it is then still a good
one); the Newton matrices are kept while h does not change; and after an accepted step with a
kept Jacobian a proposed step-size change h_new/h ≤ QUOT2 is not made, so that nothing is
refactored for a gain below 20 % (QUOT1 = 0: a proposed decrease is not made either, as scipy's
Radau does; the error test of the next step still rejects a step that is too large). The Newton
iteration starts from the collocation polynomial of the last accepted step, extrapolated
(RADAU5's STARTN = false).

Linear algebra: the stage matrix with one Jacobian for all stages is solved through the
eigen-decomposition of A⁻¹ (:mod:`semidae.core.numerics.transformed`): for s = 3 one real and one
complex (n+m)×(n+m) inverse — these are the "LU" counted — instead of a 3(n+m)×3(n+m) one, and
the real one is the error matrix (M/(γ0 h) − J)⁻¹.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Callable

import numpy as np

from semidae.core.numerics.dae import Evaluation, NewtonError
from semidae.core.numerics.transformed import TransformedStageMatrix
from semidae.core.numerics.radau import (
    Counters, NewtonSettings, StageSolution, Tableau, radau_tableau, solve_stages,
)

SAFETY = 0.9
FAC_MIN, FAC_MAX = 0.2, 8.0  # bounds of h_new / h
THET = 1e-3                  # keep the Jacobian while Newton contracts by at most this
QUOT1, QUOT2 = 0.0, 1.2      # keep h (and the matrices) while h_new / h lies in [QUOT1, QUOT2]


@dataclass(frozen=True)
class AdaptiveResult:
    """t (K,), y (K, n), z (K, m) at the output times; counters; status "success" or a message."""

    t: np.ndarray
    y: np.ndarray
    z: np.ndarray
    counters: dict
    status: str
    message: str


def _error_matrix_inverse(ev: Evaluation, h: float, gamma0: float, n: int, m: int) -> np.ndarray:
    """(M / (γ0 h) − J)⁻¹ with M = diag(I_n, 0_m) and J = ∂(f, G)/∂(y, z) of ``ev`` (point 0)."""
    E = np.empty((n + m, n + m))
    E[:n, :n] = -ev.f_y[0]
    E[:n, n:] = -ev.f_z[0]
    E[n:, :n] = -ev.G_y[0]
    E[n:, n:] = -ev.G_z[0]
    E[np.arange(n), np.arange(n)] += 1.0 / (gamma0 * h)
    return np.linalg.inv(E)


def _extrapolation(c: np.ndarray, ratio: float) -> np.ndarray:
    """L (s, s+1): the stages' values at τ_j = 1 + ratio·c_j from the collocation polynomial
    through the nodes (0, c_1, ..., c_s) of the last step (time in units of its h); Lagrange
    basis L_jk = Π_{i≠k} (τ_j − x_i)/(x_k − x_i), and τ_j > 1 ≥ every node, so no factor is zero."""
    key = (tuple(c), ratio)
    L = _LAST_EXTRAPOLATION.get(key)
    if L is None:                        # h was held (ratio 1) or repeats: most steps hit
        nodes, denominators = _lagrange_nodes(key[0])
        diff = (1.0 + ratio * c)[:, None] - nodes[None, :]      # (s, s+1), all > 0
        L = diff.prod(axis=1, keepdims=True) / diff / denominators
        if len(_LAST_EXTRAPOLATION) > 16:
            _LAST_EXTRAPOLATION.clear()
        _LAST_EXTRAPOLATION[key] = L
    return L


_LAST_EXTRAPOLATION: dict[tuple, np.ndarray] = {}


@lru_cache(maxsize=None)
def _lagrange_nodes(c: tuple) -> tuple[np.ndarray, np.ndarray]:
    """Nodes (0, c_1..c_s) and the Lagrange denominators Π_{i≠k} (x_k − x_i), shape (1, s+1)."""
    nodes = np.concatenate([[0.0], c])
    gaps = nodes[:, None] - nodes[None, :]
    np.fill_diagonal(gaps, 1.0)
    return nodes, np.prod(gaps, axis=1)[None, :]


class StepSizeController:
    """h_new from the error norm: the standard controller with the Newton-iteration safety factor,
    Gustafsson's predictive correction after accepted steps, and RADAU5's QUOT1/QUOT2 hold
    (Hairer & Wanner, §IV.8, eqs. 8.21–8.25).

    State: the last accepted h and its error (for Gustafsson), whether no step was accepted yet
    (``first``) and whether the last attempt was rejected.
    """

    def __init__(self, stages: int, max_newton_iterations: int):
        self.exponent = 1.0 / (stages + 1)
        self.max_newton = max_newton_iterations
        self.h_acc = self.err_acc = None
        self.first, self.last_rejected = True, False

    def _quotient(self, err_norm: float, iterations: int) -> float:
        """h / h_new proposed by the error alone, within [1/FAC_MAX, 1/FAC_MIN]."""
        k = self.max_newton
        fac = min(SAFETY, SAFETY * (2 * k + 1) / (2 * k + iterations))
        return min(1 / FAC_MIN, max(1 / FAC_MAX, max(err_norm, 1e-10) ** self.exponent / fac))

    def accepted(self, h: float, h_full: float, err_norm: float, iterations: int, fast: bool) -> float:
        """The next h after an accepted step of size h (h_full: the size before clipping to an
        output time); ``fast``: Newton contracted fast, so the matrices are worth keeping."""
        quot = self._quotient(err_norm, iterations)
        if self.h_acc is not None and not self.first:
            facgus = (self.h_acc / h) * (err_norm**2 / self.err_acc) ** self.exponent / SAFETY
            quot = max(quot, min(1 / FAC_MIN, max(1 / FAC_MAX, facgus)))
        self.h_acc, self.err_acc = h, max(1e-2, err_norm)
        self.first = False
        h_new = h / quot
        if self.last_rejected:
            h_new = min(h_new, h)
        self.last_rejected = False
        if fast and h == h_full and QUOT1 <= h_new / h <= QUOT2:
            h_new = h                   # not worth a new factorisation
        return h_new

    def rejected(self, h: float, err_norm: float, iterations: int) -> float:
        """The retried h after a step rejected by its error."""
        self.last_rejected = True
        return h / self._quotient(err_norm, iterations)

    def newton_failed(self, h: float) -> float:
        """The retried h after the stage Newton iteration failed: half."""
        self.last_rejected = True
        return 0.5 * h


class NewtonMatrices:
    """The Jacobian of the step start and the matrices built from it, with RADAU5's reuse policy.

    The Jacobian J = ∂(f, G)/∂(y, z) is kept over steps until :meth:`keep_jacobian` says the
    last Newton iteration contracted slowly (θ > THET) or a step failed; the stage-matrix inverse
    (s(n+m), s(n+m)) and the error-matrix inverse (n+m, n+m) are rebuilt when J or h changes.
    """

    def __init__(self, model, tab: Tableau, form: str, counters: Counters):
        self.model, self.tab, self.form, self.counters = model, tab, form, counters
        self.n, self.m = model.n_y, model.n_z
        self.jac = None              # Evaluation with the Jacobian, at the point where it was taken
        self.need_jacobian = True
        self.stage_inverse = self.error_inverse = None
        self.h_lu = None             # the h the inverses were built for (None: stale)

    def at_step_start(self, t: float, y: np.ndarray, z: np.ndarray, uk: np.ndarray, h: float):
        """(ev0, fresh): f and G at (t, y, z) (with the Jacobian when a new one is taken) and
        whether it is new; the inverses are brought up to date for h."""
        model, c = self.model, self.counters
        fresh = self.need_jacobian or self.jac is None
        if fresh:
            ev0 = self.jac = model.evaluate(np.array([t]), y, z, uk, form=self.form, jacobian=True)
            c.jacobian_evaluations += 1
            self.h_lu = None
        else:
            # the Jacobian is still good: only the values at the new point are needed (error estimate)
            ev0 = model.evaluate(np.array([t]), y, z, uk, form=self.form)
            c.function_evaluations += 1
        if self.h_lu != h:
            tab, jac, n, m = self.tab, self.jac, self.n, self.m
            self.stage_inverse = TransformedStageMatrix(tab, h, jac, n, m)
            c.factorizations += self.stage_inverse.factorizations
            if self.stage_inverse.error_inverse is not None:    # odd s: the real eigenvalue's system
                self.error_inverse = self.stage_inverse.error_inverse[0]
            else:
                self.error_inverse = _error_matrix_inverse(jac, h, tab.gamma0, n, m)
                c.factorizations += 1
            self.h_lu = h
        return ev0, fresh

    def after_solve(self, sol: StageSolution) -> None:
        """Take over the stage matrix the stage solve refreshed at the stages (then J is stale)."""
        if sol.matrix_inverse is not self.stage_inverse:
            self.stage_inverse, self.h_lu, self.need_jacobian = sol.matrix_inverse, None, True

    def keep_jacobian(self, keep: bool) -> None:
        """Keep J for the next step, or take a new one there."""
        self.need_jacobian = not keep


def local_error(model, tab: Tableau, form: str, t: float, h: float, y: np.ndarray, z: np.ndarray,
                uk: np.ndarray, ev0: Evaluation, sol: StageSolution, error_inverse: np.ndarray,
                atol_v: np.ndarray, rtol: float, refine: bool, counters: Counters) -> float:
    """Scaled RMS norm of the embedded error estimate (eq. 8.19–8.20 in the module docstring);
    ``refine``: improve a large estimate by one more solve with F at w_n + err (first or
    rejected steps). y (1, n), z (1, m), ev0 at (t, y, z)."""
    n = model.n_y
    dY = sol.Y[0] - y[0][None, :]
    corr = tab.e @ dY / (tab.gamma0 * h)
    err = error_inverse @ np.concatenate([ev0.f[0] + corr, ev0.G[0]])
    w_old = np.concatenate([y[0], z[0]])
    w_new = np.concatenate([sol.Y[0, -1], sol.Z[0, -1]])
    sc = atol_v + rtol * np.maximum(np.abs(w_old), np.abs(w_new))
    if form == "index2":
        sc = sc.copy()
        sc[n:] /= h
    err_norm = _rms(err / sc)
    if err_norm >= 1.0 and refine:
        ev1 = model.evaluate(np.array([t]), (y[0] + err[:n])[None], (z[0] + err[n:])[None], uk, form=form)
        counters.function_evaluations += 1
        err = error_inverse @ np.concatenate([ev1.f[0] + corr, ev1.G[0]])
        err_norm = _rms(err / sc)
    return err_norm


def _rms(q: np.ndarray) -> float:
    """Root mean square of a vector (the same sum and division as np.mean, fewer calls)."""
    return float(np.sqrt(np.add.reduce(q ** 2) / q.size))


class OutputGrid:
    """Where the solution is recorded: every accepted step, or the times of ``t_eval`` (steps are
    clipped to land on them)."""

    def __init__(self, t0: float, y: np.ndarray, z: np.ndarray, t_eval):
        self.every_step = t_eval is None
        self.pending = [] if t_eval is None else list(np.sort(np.asarray(t_eval, dtype=float)))
        self.t, self.y, self.z = [], [], []
        if self.every_step or (self.pending and np.isclose(self.pending[0], t0)):
            self._record(t0, y, z)
            if not self.every_step:
                self.pending.pop(0)

    def _record(self, t, y, z):
        self.t.append(t), self.y.append(y[0].copy()), self.z.append(z[0].copy())

    def target(self, t_end: float) -> float:
        """The time the next step must not pass."""
        return self.pending[0] if self.pending else t_end

    def step_accepted(self, t: float, y: np.ndarray, z: np.ndarray) -> float:
        """Record (t, y, z) if it is an output time; returns t, snapped onto that output time."""
        if self.pending and abs(t - self.pending[0]) <= 1e-12 * max(1.0, abs(t)):
            t = self.pending.pop(0)
            self._record(t, y, z)
        elif self.every_step:
            self._record(t, y, z)
        return t

    def result(self, n: int, m: int, counters: Counters, status: str, message: str) -> AdaptiveResult:
        K = len(self.t)
        return AdaptiveResult(np.array(self.t), np.array(self.y).reshape(K, n), np.array(self.z).reshape(K, m),
                              counters.as_dict(), status, message)


def integrate_adaptive(
    model,
    t_span: tuple[float, float],
    y0: np.ndarray,
    z0: np.ndarray | None = None,
    *,
    u: np.ndarray | Callable[[float], np.ndarray] | None = None,
    stages: int = 3,
    form: str | None = None,
    rtol: float = 1e-6,
    atol: float | np.ndarray = 1e-6,
    h0: float | None = None,
    t_eval: np.ndarray | None = None,
    max_steps: int = 200_000,
) -> AdaptiveResult:
    """Integrate one trajectory with error control.

    Parameters
    ----------
    model : SymbolicDAE
    t_span : (t0, t_end)
    y0 : ndarray, shape (n,)
    z0 : ndarray, shape (m,) or None
        Consistent algebraic start; solved from the index-1 equation when None.
    u : ndarray (n_u,) or callable t -> (n_u,), optional
        Controls (piecewise constant over each step, taken at the step start).
    rtol, atol : tolerances of the scaled error norm; atol may be a vector (n + m,).
    t_eval : ndarray or None
        Output times (steps are clipped to hit them); default every accepted step.
    """
    tab = radau_tableau(stages)
    form = form or model.index1_form
    n, m, nu = model.n_y, model.n_z, model.n_u
    t0, t_end = map(float, t_span)
    if not t_end > t0:
        raise ValueError(f"t_span must be increasing, got {t_span}")
    u_none = np.zeros(nu)
    u_of = (lambda t: u_none) if u is None else (u if callable(u) else (lambda t, _u=np.asarray(u, float): _u))
    y = np.asarray(y0, dtype=float).reshape(1, n)
    if z0 is None:
        z = model.solve_algebraic(np.array([t0]), y, u_of(t0)[None])
    else:
        z = np.asarray(z0, dtype=float).reshape(1, m)
    atol_v = np.broadcast_to(np.asarray(atol, dtype=float), (n + m,))
    fnewt = max(10 * np.finfo(float).eps / rtol, min(0.03, rtol**0.5))
    newton = NewtonSettings(rtol=fnewt * rtol, atol=1.0, max_iterations=7, typical=fnewt * atol_v)
    counters = Counters()
    out = OutputGrid(t0, y, z, t_eval)
    control = StepSizeController(tab.s, newton.max_iterations)
    matrices = NewtonMatrices(model, tab, form, counters)
    h = h0 or min(1e-6 * max(1.0, abs(t_end - t0)), abs(t_end - t0))
    t = t0
    last_step = None                       # (h, W at nodes 0, c_1..c_s (s+1, n+m)) of the last accepted step
    while t < t_end - 1e-14 * max(1.0, abs(t_end)):
        if counters.steps + counters.rejected >= max_steps:
            return out.result(n, m, counters, "max_steps",
                              f"stopped at t = {t:.6g} after {max_steps} steps; raise max_steps")
        h_full = h
        h = min(h, out.target(t_end) - t)
        uk = u_of(t)[None]
        ev0, fresh_jacobian = matrices.at_step_start(t, y, z, uk, h)
        predictor = None
        if last_step is not None:
            predictor = (_extrapolation(tab.c, h / last_step[0]) @ last_step[1])[None]
        try:
            sol = solve_stages(model, tab, form, np.array([t]), h, y, z, uk, newton, counters,
                               matrix_inverse=matrices.stage_inverse, predictor=predictor)
        except NewtonError:
            counters.rejected += 1
            h = control.newton_failed(h)
            matrices.keep_jacobian(False)
            if h < 1e-14 * max(1.0, abs(t)):
                return out.result(n, m, counters, "newton_failure", f"Newton failed with h = {h:.3g} at t = {t:.6g}")
            continue
        matrices.after_solve(sol)
        err_norm = local_error(model, tab, form, t, h, y, z, uk, ev0, sol, matrices.error_inverse, atol_v, rtol,
                               control.first or control.last_rejected, counters)
        fast = sol.rate is None or sol.rate <= THET
        if err_norm < 1.0:
            last_step = (h, np.concatenate([np.concatenate([y, z], axis=1),
                                            np.concatenate([sol.Y[0], sol.Z[0]], axis=1)]))
            y, z = sol.Y[:, -1].copy(), sol.Z[:, -1].copy()
            t = out.step_accepted(t + h, y, z)
            counters.steps += 1
            matrices.keep_jacobian(fast)
            h = control.accepted(h, h_full, err_norm, sol.iterations, fast)
        else:
            counters.rejected += 1
            matrices.keep_jacobian(fast or fresh_jacobian)
            h = control.rejected(h, err_norm, sol.iterations)
    return out.result(n, m, counters, "success", "reached the end of the interval")
