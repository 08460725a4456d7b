"""The CasADi training peer: single shooting on the γ-prescribed ODE form, RK4, exact sensitivities.

One RK4 step of h per hold interval (C_L from the 1-5-1 tanh MLP at the held α, C_D nominal,
β in closed form), written in CasADi SX. The sensitivity recursion of the discrete map is
explicit: for w = (x, S), S = ∂x/∂θ (5 x P),

    x_{k+1} = Φ(x_k, θ),   S_{k+1} = ∂Φ/∂x · S_k + ∂Φ/∂θ

(∂Φ by CasADi's SX differentiation of the RK4 step, so exact for the discrete map, the same
notion as the core's RTRL). ``mapaccum`` runs it over N intervals in C; the functions
``peer_r(θ) -> r`` and ``peer_rJ(θ) -> (r, J)`` (r = (A_pred − A_obs)/σ over every sample of
every sequence) are generated as C and compiled with gcc into a shared library, or, without
a compiler, evaluated by CasADi's SX/MX virtual machine.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
import time

import numpy as np

import _common as c


def _mlp(alpha, th, mlp, ca):
    mid = 0.5 * (mlp.input_low[0] + mlp.input_high[0])
    half = 0.5 * (mlp.input_high[0] - mlp.input_low[0])
    H = mlp.hidden[0]
    s = (alpha - mid) / half
    W1, b1, W2, b2 = th[0:H], th[H:2 * H], th[2 * H:3 * H], th[3 * H]
    return mlp.output_offset + mlp.output_scale * (ca.dot(W2, ca.tanh(W1 * s + b1)) + b2)


def _rhs(t, x, CL, CD, ca):
    H, lat, V, A = x[0], x[2], x[3], x[4]
    tau = t - c.T0
    gam = -(1 + 9 * (tau / 200) ** 2) * c.D2R
    gdot = -(18 * tau / 40000) * c.D2R
    r = H + c.AE
    g = c.MU / r**2
    q = 0.5 * c.RHO0 * ca.exp(-H / c.HS) * V**2
    L, D = q * c.S * CL, q * c.S * CD
    cl_, sl_, ca_, sa_ = ca.cos(lat), ca.sin(lat), ca.cos(A), ca.sin(A)
    cg, sg = ca.cos(gam), ca.sin(gam)
    rest = ((V / r - g / V) * cg + 2 * c.OMEGA * cl_ * sa_
            + c.OMEGA**2 * r * cl_ / V * (sl_ * ca_ * sg + cl_ * cg))
    cb = (gdot - rest) * c.MASS * V / L
    sb = ca.sqrt(1 - cb * cb)
    return ca.vertcat(
        V * sg, V * cg * sa_ / (r * cl_), V * cg * ca_ / r,
        -D / c.MASS - g * sg - c.OMEGA**2 * r * cl_ * (sl_ * ca_ * cg - cl_ * sg),
        L * sb / (c.MASS * V * cg) + V / r * cg * sa_ * ca.tan(lat) - 2 * c.OMEGA * (cl_ * ca_ * ca.tan(gam) - sl_)
        + c.OMEGA**2 * r * cl_ * sl_ * sa_ / (V * cg))


def build(mlp, sequences: dict[str, tuple[np.ndarray, np.ndarray]], sigma: float, h: float = 0.2):
    """CasADi functions for each named group of sequences.

    Parameters
    ----------
    mlp : semidae.core.modules.mlp.MLP   shape and fixed input/output maps of the network (1-H-1, tanh)
    sequences : name -> (alpha_rad (B, N+1), A_obs_deg (B, N+1))
    sigma : residual weight (deg)

    Returns
    -------
    list of casadi.Function: ``<name>_r(θ) -> r`` and ``<name>_rJ(θ) -> (r, J)`` per group
    """
    import casadi as ca

    P = mlp.n_params
    x, t, al, th = ca.SX.sym("x", 5), ca.SX.sym("t"), ca.SX.sym("alpha"), ca.SX.sym("th", P)
    CL = _mlp(al, th, mlp, ca)
    CD = c.CD0 + c.KD * ca.fabs(ca.sin(al)) ** 3
    k1 = _rhs(t, x, CL, CD, ca)
    k2 = _rhs(t + h / 2, x + h / 2 * k1, CL, CD, ca)
    k3 = _rhs(t + h / 2, x + h / 2 * k2, CL, CD, ca)
    k4 = _rhs(t + h, x + h * k3, CL, CD, ca)
    xn = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    S = ca.SX.sym("S", 5, P)
    Sn = ca.jacobian(xn, x) @ S + ca.jacobian(xn, th)
    step = ca.Function("rk4", [x, t, al, th], [xn])
    step_s = ca.Function("rk4_sens", [ca.vertcat(x, ca.vec(S)), t, al, th], [ca.vertcat(xn, ca.vec(Sn))])
    return shooting_functions(step, step_s, c.X0, np.concatenate([c.X0, np.zeros(5 * P)]), 4,
                              [5 + 4 + 5 * j for j in range(P)],  # vec(S) is column-major: S[4, j]
                              sequences, sigma, h, P)


def shooting_functions(step, step_s, x0, w0, row_A: int, rows_dA: list[int],
                       sequences: dict[str, tuple[np.ndarray, np.ndarray]], sigma: float, h: float, P: int):
    """Single-shooting residual functions of a one-step map, shared by the CasADi peers.

    Parameters
    ----------
    step : casadi.Function (x, t, α, θ) -> x_next       the discrete map of one hold interval
    step_s : casadi.Function (w, t, α, θ) -> w_next     the same map carrying its sensitivities
    x0, w0 : ndarray   start of ``step``'s and ``step_s``'s state (w0 with the sensitivities 0)
    row_A : index of the azimuth A (rad) in x; rows_dA : indices of ∂A/∂θ_j in w, j = 0..P-1
    sequences : name -> (alpha_rad (B, N+1), A_obs_deg (B, N+1)); sigma : residual weight (deg)

    Returns
    -------
    list of casadi.Function: ``<name>_r(θ) -> r`` and ``<name>_rJ(θ) -> (r, J)`` per group, each
    ``mapaccum`` over the N intervals of every sequence; r = (A_pred − A_obs)/σ at every sample
    (the start included), J = ∂r/∂θ (B (N+1), P).
    """
    import casadi as ca

    TH = ca.MX.sym("th", P)
    funcs = []
    for name, (alpha, A_obs) in sequences.items():
        alpha = np.atleast_2d(alpha)
        B, N1 = alpha.shape
        N = N1 - 1
        acc, acc_s = step.mapaccum(f"{name}_acc", N), step_s.mapaccum(f"{name}_acc_s", N)
        tg = ca.DM(c.T0 + h * np.arange(N)).T
        rs, rJs, Js = [], [], []
        for b in range(B):
            u = ca.DM(alpha[b, :N]).T
            X = acc(x0, tg, u, ca.repmat(TH, 1, N))
            rs.append(((ca.horzcat(x0[row_A], X[row_A, :]) / c.D2R - A_obs[b][None, :]) / sigma).T)
            W = acc_s(w0, tg, u, ca.repmat(TH, 1, N))
            rJs.append(((ca.horzcat(x0[row_A], W[row_A, :]) / c.D2R - A_obs[b][None, :]) / sigma).T)
            Js.append(ca.vertcat(ca.DM.zeros(1, P), W[rows_dA, :].T) / (c.D2R * sigma))
        funcs.append(ca.Function(f"{name}_r", [TH], [ca.vertcat(*rs)]))
        funcs.append(ca.Function(f"{name}_rJ", [TH], [ca.vertcat(*rJs), ca.vertcat(*Js)]))
    return funcs


def compile_functions(funcs, opt: str = "-O1", workdir: str | None = None):
    """Generate C for ``funcs``, compile with gcc ``opt`` and load it.

    Returns (dict name -> callable casadi.Function, seconds for codegen + compile + load, how).
    Without gcc the functions are returned as they are (CasADi's virtual machine).
    """
    import casadi as ca

    t = time.perf_counter()
    gcc = shutil.which("gcc")
    if gcc is None:
        return {f.name(): f for f in funcs}, time.perf_counter() - t, "casadi virtual machine (no gcc found)"
    d = workdir or tempfile.mkdtemp(prefix="casadi_peer_")
    gen = ca.CodeGenerator("peer.c", {"with_header": False})
    for f in funcs:
        gen.add(f)
    gen.generate(d + os.sep)
    so = os.path.join(d, f"peer{opt.replace('-', '_')}.so")
    subprocess.run([gcc, opt, "-shared", "-fPIC", os.path.join(d, "peer.c"), "-o", so, "-lm"], check=True,
                   capture_output=True)
    loaded = {f.name(): ca.external(f.name(), so) for f in funcs}
    return loaded, time.perf_counter() - t, f"C code compiled with gcc {opt}"
