"""The like-for-like CasADi training peer: our discrete map (Radau IIA s = 3 on the index-1 DAE),
its stage equations solved by CasADi's rootfinder, exact sensitivities by the implicit function theorem.

The vehicle's DAE in the form and variables of ``core/models/reentry.py`` (reentry.toml):
states y = (H, ξ, λ, V, γ, A) (SI, radians), algebraic z = (β), control α held over each
interval, and the prescribed flight path g = γ − γ_ref(t − t0) = 0 reduced to the index-1
Baumgarte form G = 2 g' + g = 0, g' = f_γ − γ_ref'(τ). Radau IIA with s = 3 stages of h = 0.2 s:

    R_Y,i = Y_i − y_n − h Σ_j a_ij f(t_n + c_j h, Y_j, Z_j, α_n) = 0,   R_Z,i = G(t_n + c_i h, Y_i, Z_i, α_n) = 0,

y_{n+1} = Y_s, z_{n+1} = Z_s (Hairer & Wanner, *Solving ODEs II*, §VI.1) — the map ``semidae``'s
F-layer computes. The model is written here with CasADi SX, independently of the core (its
constants from ``_common``). The unknowns are the scaled stage increments
X_i = (Y_i − y_n)/typical (H 1e5 m, V 1e4 m/s, angles 1 rad: the core's ``typical``) and Z_i,
the residuals R_Y,i/typical and R_Z,i, so CasADi's absolute tolerances act in the core's norm.

The stage equations are solved by ``casadi.rootfinder`` (plugin ``fast_newton``: full Newton,
the Jacobian and its sparse QR at every iterate, the plugin CasADi generates as C), started from the core's
predictor (the previous step's collocation polynomial extrapolated, Z from z_n; zero increments
at the first step), and the sensitivities S = ∂y/∂θ (6 x P) go forward as

    S_{n+1} = ∂y_{n+1}/∂y_n · S_n + ∂y_{n+1}/∂θ

by CasADi's forward mode through the rootfinder, which is the implicit function theorem at
the converged stages (one factorisation of the exact stage Jacobian, P right-hand sides) —
the exact sensitivities of the discrete map, the same notion as the core's RTRL. The residual
functions are assembled and compiled as the RK4 peer's (``_casadi_peer.shooting_functions``,
``_casadi_peer.compile_functions``). The tableau and the predictor's coefficients are the
core's (``radau_tableau``, the extrapolation matrix of ``semidae.core.flayer.simulate``):
numbers, not the model.
"""

from __future__ import annotations

import numpy as np

import _casadi_peer as rk4
import _common as c

from semidae.core.flayer.simulate import _extrapolation_matrix as extrapolation  # E (s, s+1)
from semidae.core.numerics.radau import radau_tableau

#: the core's typical magnitudes of y = (H, ξ, λ, V, γ, A) (the Newton norm's scale floor)
TYPICAL_Y = np.array([1e5, 1.0, 1.0, 1e4, 1.0, 1.0])
#: y0 (SI) of SPEC.md: the RK4 peer's x0 with γ0 = γ_ref(0) = −1°
Y0 = np.array([c.X0[0], c.X0[1], c.X0[2], c.X0[3], c.gamma_ref(0.0), c.X0[4]])
#: Newton start for the bank angle at the first step (the paper's β0; SPEC.md)
BETA0_GUESS = 62.0399 * c.D2R
BAUMGARTE = 2.0
#: settings of the headline run: the fastest of ``bench_training.py --radau-settings`` whose map is
#: at least as close to the exact discrete map as ours at its training tolerance. Only the
#: ``fast_newton`` plugin can be generated as C (``newton``: "cannot be code generated", CasADi
#: 3.8.2), and only the ``qr`` linear solver of the IFT solve (``csparse``, ``symbolicqr``,
#: ``lapacklu`` do not compile; ``lsqr`` does, 8× slower). The test is on the Newton step only
#: (max |ΔW| in the scaled unknowns, after the step): a residual test (``abstol``) stops where the
#: Baumgarte residual is small but β is not (‖G‖∞ ≤ 1e-10 leaves β ~1e-7 rad off, the residuals
#: 5e-6 relative from ours); Newton converging quadratically, a last step of 1e-6 leaves ~1e-12.
DEFAULT = {"plugin": "fast_newton", "linear_solver": "qr", "abstol": 0.0, "abstolStep": 1e-6, "predictor": True,
           "sensitivity": "forward"}


def dae(t, y, z, CL, CD, ca):
    """f (6) and the Baumgarte residual G (1) of the vehicle (reentry.toml's equations), SX."""
    H, lat, V, gam, A = y[0], y[2], y[3], y[4], y[5]
    beta = z[0]
    r = H + c.AE
    g = c.MU / r**2
    q = 0.5 * c.RHO0 * ca.exp(-H / c.HS) * V**2
    L, D = q * c.S * CL, q * c.S * CD
    Om = c.OMEGA
    cl_, sl_, cA, sA, cg, sg = ca.cos(lat), ca.sin(lat), ca.cos(A), ca.sin(A), ca.cos(gam), ca.sin(gam)
    f = ca.vertcat(
        V * sg, V * cg * sA / (r * cl_), V * cg * cA / r,
        -D / c.MASS - g * sg - Om**2 * r * cl_ * (sl_ * cA * cg - cl_ * sg),
        L * ca.cos(beta) / (c.MASS * V) + (V / r - g / V) * cg + 2 * Om * cl_ * sA
        + Om**2 * r * cl_ / V * (sl_ * cA * sg + cl_ * cg),
        L * ca.sin(beta) / (c.MASS * V * cg) + V / r * cg * sA * ca.tan(lat) - 2 * Om * (cl_ * cA * ca.tan(gam) - sl_)
        + Om**2 * r * cl_ * sl_ * sA / (V * cg))
    tau = t - c.T0
    G = BAUMGARTE * (f[4] - c.gamma_ref_dot(tau)) + (gam - c.gamma_ref(tau))
    return f, G


def stage_rootfinder(mlp, h: float, plugin: str = "fast_newton", linear_solver: str | None = "qr",
                     abstol: float = 0.0, abstolStep: float = 1e-6, max_iter: int = 50, s: int = 3, **extra):
    """casadi.rootfinder (W0 (7 s), p = (y_n (6), t_n, α, θ (P))) -> W (7 s), W = (X_i, Z_i) per
    stage, of the scaled stage equations; ``abstol`` (‖R‖∞, 0: off), ``abstolStep`` (‖ΔW‖∞) and
    ``max_iter`` are the plugin's options, ``linear_solver`` the one of its derivatives."""
    import casadi as ca

    tab = radau_tableau(s)
    A, nodes = tab.A, tab.c
    P = mlp.n_params
    W, y, t, al, th = ca.SX.sym("W", 7 * s), ca.SX.sym("y", 6), ca.SX.sym("t"), ca.SX.sym("alpha"), ca.SX.sym("th", P)
    CL = rk4._mlp(al, th, mlp, ca)
    CD = c.CD0 + c.KD * ca.fabs(ca.sin(al)) ** 3
    fs, Gs = [], []
    for i in range(s):
        Yi = y + TYPICAL_Y * W[7 * i:7 * i + 6]
        f, G = dae(t + nodes[i] * h, Yi, W[7 * i + 6], CL, CD, ca)
        fs.append(f)
        Gs.append(G)
    R = []
    for i in range(s):
        R.append(W[7 * i:7 * i + 6] - h * sum(A[i, j] * fs[j] for j in range(s)) / TYPICAL_Y)
        R.append(Gs[i])
    oracle = ca.Function("radau_stages", [W, ca.vertcat(y, t, al, th)], [ca.vertcat(*R)])
    opts = {"abstol": abstol, "abstolStep": abstolStep, "max_iter": max_iter, **extra}
    if linear_solver is not None:
        opts["linear_solver"] = linear_solver
    return ca.rootfinder("stages", plugin, oracle, opts)


def step_functions(mlp, h: float = 0.2, predictor: bool = True, sensitivity: str = "forward", s: int = 3,
                   **rootfinder_options):
    """(step, step_s, w0, w0_s) of one Radau IIA interval for :func:`_casadi_peer.shooting_functions`.

    w = (y (6), z (1), y_{n-1} (6), Y_1..Y_s of the previous step (6 s)) — the last two only to
    start Newton from the predictor; w_s = (w, vec(S)), S = ∂y/∂θ (6 x P), column-major.
    ``sensitivity``: "forward" (P directional derivatives, ``jtimes``) or "jacobian" (the
    6 + P columns of ∂y_{n+1}/∂(y_n, θ), then the product).
    """
    import casadi as ca

    rf = stage_rootfinder(mlp, h, s=s, **rootfinder_options)
    E = extrapolation(radau_tableau(s).c)
    P = mlp.n_params
    y, z, y_prev = ca.MX.sym("y", 6), ca.MX.sym("z"), ca.MX.sym("y_prev", 6)
    Y_prev = [ca.MX.sym(f"Y{j + 1}_prev", 6) for j in range(s)]
    w = ca.vertcat(y, z, y_prev, *Y_prev)
    t, al, th = ca.MX.sym("t"), ca.MX.sym("alpha"), ca.MX.sym("th", P)
    guess = []
    for i in range(s):
        if predictor:  # the core's predictor: the previous collocation polynomial at t_n + c_i h
            Yg = E[i, 0] * y_prev + sum(E[i, j + 1] * Y_prev[j] for j in range(s))
            guess.append((Yg - y) / TYPICAL_Y)
        else:
            guess.append(ca.MX.zeros(6))
        guess.append(z)
    Wsol = rf(ca.vertcat(*guess), ca.vertcat(y, t, al, th))
    Y = [y + TYPICAL_Y * Wsol[7 * i:7 * i + 6] for i in range(s)]
    y_next, z_next = Y[-1], Wsol[7 * (s - 1) + 6]
    w_next = ca.vertcat(y_next, z_next, y, *Y)
    S = ca.MX.sym("S", 6, P)
    # forward mode through the rootfinder: the implicit function theorem at the converged stages
    if sensitivity == "forward":
        Sn = ca.jtimes(y_next, ca.vertcat(y, th), ca.vertcat(S, ca.MX.eye(P)))
    elif sensitivity == "jacobian":
        Sn = ca.jacobian(y_next, y) @ S + ca.jacobian(y_next, th)
    else:
        raise ValueError(f"sensitivity must be 'forward' or 'jacobian', not {sensitivity!r}")
    step = ca.Function("radau", [w, t, al, th], [w_next])
    step_s = ca.Function("radau_sens", [ca.vertcat(w, ca.vec(S)), t, al, th], [ca.vertcat(w_next, ca.vec(Sn))])
    w0 = np.concatenate([Y0, [BETA0_GUESS], Y0, np.tile(Y0, s)])  # the first guess: zero increments
    return step, step_s, w0, np.concatenate([w0, np.zeros(6 * P)])


def build(mlp, sequences: dict[str, tuple[np.ndarray, np.ndarray]], sigma: float, h: float = 0.2, **settings):
    """CasADi functions for each named group of sequences, as :func:`_casadi_peer.build` gives them.

    Parameters
    ----------
    mlp : semidae.core.modules.mlp.MLP   shape and fixed input/output maps of the network (1-H-1, tanh)
    sequences : name -> (alpha_rad (B, N+1), A_obs_deg (B, N+1))
    sigma : residual weight (deg)
    settings : rootfinder plugin, linear_solver, abstol, abstolStep, predictor (default :data:`DEFAULT`)

    Returns
    -------
    list of casadi.Function: ``<name>_r(θ) -> r`` and ``<name>_rJ(θ) -> (r, J)`` per group
    """
    step, step_s, w0, w0_s = step_functions(mlp, h, **{**DEFAULT, **settings})
    nw, P = len(w0), mlp.n_params
    return rk4.shooting_functions(step, step_s, w0, w0_s, 5, [nw + 5 + 6 * j for j in range(P)], sequences,
                                  sigma, h, P)


def newton_iterations(mlp, theta: np.ndarray, alpha_rad: np.ndarray, h: float = 0.2, predictor: bool = True,
                      abstolStep: float = DEFAULT["abstolStep"]) -> dict:
    """Newton iterations per step of the peer's stage solve along the sequences ``alpha_rad`` (B, N+1).

    Counted with the ``newton`` plugin (which reports them; ``fast_newton`` does not) without its
    line search, so the same full Newton iteration as ``fast_newton``, at the same step test,
    step by step in CasADi's virtual machine. Returns {"mean", "histogram" (count per iterations)}.
    """
    rf = stage_rootfinder(mlp, h, plugin="newton", linear_solver=None, abstol=0.0, abstolStep=abstolStep,
                          line_search=False)
    E = extrapolation(radau_tableau(3).c)
    its = []
    for a in np.atleast_2d(alpha_rad):
        y, z = Y0.copy(), BETA0_GUESS
        y_prev, Y_prev = y.copy(), [y.copy()] * 3
        for k in range(a.size - 1):
            guess = []
            for i in range(3):
                Yg = E[i, 0] * y_prev + sum(E[i, j + 1] * Y_prev[j] for j in range(3)) if predictor else y
                guess += [*((Yg - y) / TYPICAL_Y), z]
            W = np.asarray(rf(guess, np.r_[y, c.T0 + h * k, a[k], theta])).ravel()
            its.append(rf.stats()["iter_count"])
            Y = [y + TYPICAL_Y * W[7 * i:7 * i + 6] for i in range(3)]
            y_prev, Y_prev, y, z = y, Y, Y[-1], W[-1]
    return {"mean": float(np.mean(its)), "histogram": np.bincount(its).tolist()}
