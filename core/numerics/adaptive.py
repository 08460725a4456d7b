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
one); the stage matrix and the error matrix — their inverses are the "LU" here — are kept while
h does not change; and a proposed step-size change within QUOT1 ≤ h_new/h ≤ QUOT2 is not made,
so that nothing is refactored for a gain below 20 %. The Newton iteration starts from the
collocation polynomial of the last accepted step, extrapolated (RADAU5's STARTN = false).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from semidae.core.numerics.dae import Evaluation, NewtonError
from semidae.core.numerics.radau import Counters, NewtonSettings, radau_tableau, solve_stages, stage_matrix

SAFETY = 0.9
FAC_MIN, FAC_MAX = 0.2, 8.0  # bounds of h_new / h
THET = 1e-3                  # keep the Jacobian while Newton contracts by at most this
QUOT1, QUOT2 = 1.0, 1.2      # keep h (and the matrices) while h_new / h lies in [QUOT1, QUOT2]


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
    nodes = np.concatenate([[0.0], c])
    diff = (1.0 + ratio * c)[:, None] - nodes[None, :]          # (s, s+1), all > 0
    gaps = nodes[:, None] - nodes[None, :]
    np.fill_diagonal(gaps, 1.0)
    return np.prod(diff, axis=1, keepdims=True) / diff / np.prod(gaps, axis=1)[None, :]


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
    u_of = (lambda t: np.zeros(nu)) if u is None else (u if callable(u) else (lambda t, _u=np.asarray(u, float): _u))
    y = np.asarray(y0, dtype=float).reshape(1, n)
    if z0 is None:
        z = model.solve_algebraic(np.array([t0]), y, u_of(t0)[None])
    else:
        z = np.asarray(z0, dtype=float).reshape(1, m)
    atol_v = np.broadcast_to(np.asarray(atol, dtype=float), (n + m,))
    fnewt = max(10 * np.finfo(float).eps / rtol, min(0.03, rtol**0.5))
    newton = NewtonSettings(rtol=fnewt * rtol, atol=1.0, max_iterations=7, typical=fnewt * atol_v)
    counters = Counters()
    outs_t = [t0] if t_eval is None else []
    outs_y, outs_z = ([y[0].copy()], [z[0].copy()]) if t_eval is None else ([], [])
    pending = list(np.sort(np.asarray(t_eval, dtype=float))) if t_eval is not None else []
    if pending and np.isclose(pending[0], t0):
        outs_t.append(t0), outs_y.append(y[0].copy()), outs_z.append(z[0].copy())
        pending.pop(0)
    h = h0 or min(1e-6 * max(1.0, abs(t_end - t0)), abs(t_end - t0))
    t = t0
    first, last_rejected = True, False
    jac, need_jacobian = None, True        # Jacobian at the last point where it was evaluated
    Minv = Einv = h_lu = None              # stage-matrix and error-matrix inverses, built for h_lu
    last_step = None                       # (h, W at nodes 0, c_1..c_s (s+1, n+m)) of the last accepted step
    h_acc = err_acc = None
    exponent = 1.0 / (tab.s + 1)
    while t < t_end - 1e-14 * max(1.0, abs(t_end)):
        if counters.steps + counters.rejected >= max_steps:
            return AdaptiveResult(np.array(outs_t), np.array(outs_y), np.array(outs_z), counters.as_dict(),
                                  "max_steps", f"stopped at t = {t:.6g} after {max_steps} steps; raise max_steps")
        target = pending[0] if pending else t_end
        h_full = h
        h = min(h, target - t)
        uk = u_of(t)[None]
        fresh_jacobian = need_jacobian or jac is None
        if fresh_jacobian:
            ev0 = jac = model.evaluate(np.array([t]), y, z, uk, form=form, jacobian=True)
            counters.jacobian_evaluations += 1
            h_lu = None
        else:
            # the Jacobian is still good: only the values at the new point are needed (error estimate)
            ev0 = model.evaluate(np.array([t]), y, z, uk, form=form)
            counters.function_evaluations += 1
        if h_lu != h:
            ev_st = replace(jac, f_y=np.repeat(jac.f_y, tab.s, 0), f_z=np.repeat(jac.f_z, tab.s, 0),
                            G_y=np.repeat(jac.G_y, tab.s, 0), G_z=np.repeat(jac.G_z, tab.s, 0))
            Minv = np.linalg.inv(stage_matrix(tab, h, ev_st, 1, n, m))
            Einv = _error_matrix_inverse(jac, h, tab.gamma0, n, m)
            counters.factorizations += 2
            h_lu = h
        predictor = None
        if last_step is not None:
            W = _extrapolation(tab.c, h / last_step[0]) @ last_step[1]
            predictor = (W[None, :, :n].copy(), W[None, :, n:].copy())
        try:
            sol = solve_stages(model, tab, form, np.array([t]), h, y, z, uk, newton, counters,
                               matrix_inverse=Minv, predictor=predictor)
        except NewtonError:
            counters.rejected += 1
            h *= 0.5
            last_rejected = True
            need_jacobian = True
            if h < 1e-14 * max(1.0, abs(t)):
                return AdaptiveResult(np.array(outs_t), np.array(outs_y), np.array(outs_z), counters.as_dict(),
                                      "newton_failure", f"Newton failed with h = {h:.3g} at t = {t:.6g}")
            continue
        if sol.matrix_inverse is not Minv:   # the stage solve refreshed its matrix at the stages
            Minv, h_lu, need_jacobian = sol.matrix_inverse, None, True
        # local error estimate
        dY = sol.Y[0] - y[0][None, :]
        rhs = np.concatenate([ev0.f[0] + tab.e @ dY / (tab.gamma0 * h), ev0.G[0]])
        err = Einv @ rhs
        w_old = np.concatenate([y[0], z[0]])
        w_new = np.concatenate([sol.Y[0, -1], sol.Z[0, -1]])
        sc = atol_v + rtol * np.maximum(np.abs(w_old), np.abs(w_new))
        if form == "index2":
            sc = sc.copy()
            sc[n:] /= h
        err_norm = float(np.sqrt(np.mean((err / sc) ** 2)))
        if err_norm >= 1.0 and (first or last_rejected):
            ev1 = model.evaluate(np.array([t]), (y[0] + err[:n])[None], (z[0] + err[n:])[None], uk, form=form)
            counters.function_evaluations += 1
            err = Einv @ np.concatenate([ev1.f[0] + tab.e @ dY / (tab.gamma0 * h), ev1.G[0]])
            err_norm = float(np.sqrt(np.mean((err / sc) ** 2)))
        fac = min(SAFETY, SAFETY * (2 * newton.max_iterations + 1) / (2 * newton.max_iterations + sol.iterations))
        quot = min(1 / FAC_MIN, max(1 / FAC_MAX, max(err_norm, 1e-10) ** exponent / fac))
        fast = sol.rate is None or sol.rate <= THET
        if err_norm < 1.0:
            if h_acc is not None and not first:
                facgus = (h_acc / h) * (err_norm**2 / err_acc) ** exponent / SAFETY
                quot = max(quot, min(1 / FAC_MIN, max(1 / FAC_MAX, facgus)))
            h_acc, err_acc = h, max(1e-2, err_norm)
            last_step = (h, np.concatenate([np.concatenate([y, z], axis=1),
                                            np.concatenate([sol.Y[0], sol.Z[0]], axis=1)]))
            t = t + h
            y, z = sol.Y[:, -1].copy(), sol.Z[:, -1].copy()
            counters.steps += 1
            first = False
            h_new = h / quot
            if last_rejected:
                h_new = min(h_new, h)
            last_rejected = False
            if pending and abs(t - pending[0]) <= 1e-12 * max(1.0, abs(t)):
                t = pending.pop(0)
                outs_t.append(t), outs_y.append(y[0].copy()), outs_z.append(z[0].copy())
            elif t_eval is None:
                outs_t.append(t), outs_y.append(y[0].copy()), outs_z.append(z[0].copy())
            need_jacobian = not fast
            if fast and h == h_full and QUOT1 <= h_new / h <= QUOT2:
                h_new = h                   # not worth a new factorisation
            h = h_new
        else:
            counters.rejected += 1
            last_rejected = True
            need_jacobian = not (fast or fresh_jacobian)
            h = h / quot
    K = len(outs_t)
    return AdaptiveResult(np.array(outs_t), np.array(outs_y).reshape(K, n), np.array(outs_z).reshape(K, m),
                          counters.as_dict(), "success", "reached the end of the interval")
