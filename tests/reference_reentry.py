"""An independent reference for the reentry trajectory, written apart from the core.

γ is prescribed exactly, γ = γ_ref(τ), so the DAE becomes an ODE in (H, ξ, λ, V, A) with β in
closed form from γ' = γ'_ref (SPEC.md): L cos β /(m V) = γ'_ref − [the other terms of γ'].
Integrated with scipy's DOP853 at rtol 1e-11 over each zero-order-hold interval.
"""

import numpy as np
from scipy.integrate import solve_ivp

S, MASS, AE, OMEGA, MU = 249.9092, 87045.283, 6371203.92, 7.29211585e-5, 3.9860319994e14
RHO0, HS, CL0, CD0, T0 = 1.2255708, 7254.24, 2.7705917645, 0.29344667, 419.0
D2R = np.pi / 180


def gamma_ref(tau):
    return -(1 + 9 * (tau / 200) ** 2) * D2R


def gamma_ref_dot(tau):
    return -(18 * tau / 40000) * D2R


def _forces(H, V, alpha, cl_extra=0.0):
    rho = RHO0 * np.exp(-H / HS)
    q = 0.5 * rho * V**2
    sa = np.sin(alpha)
    CL = CL0 * abs(sa) * sa * np.cos(alpha) + cl_extra
    CD = CD0 + 2 * abs(sa) ** 3
    return q * S * CL, q * S * CD


def bank_angle(t, x, alpha, cl_extra=0.0):
    H, xi, lat, V, A = x
    tau = t - T0
    gam = gamma_ref(tau)
    r = H + AE
    g = MU / r**2
    L, _ = _forces(H, V, alpha, cl_extra)
    rest = ((V / r - g / V) * np.cos(gam) + 2 * OMEGA * np.cos(lat) * np.sin(A)
            + OMEGA**2 * r * np.cos(lat) / V * (np.sin(lat) * np.cos(A) * np.sin(gam) + np.cos(lat) * np.cos(gam)))
    cos_beta = (gamma_ref_dot(tau) - rest) * MASS * V / L
    return np.arccos(cos_beta)


def rhs(t, x, alpha, cl_extra=0.0):
    H, xi, lat, V, A = x
    gam = gamma_ref(t - T0)
    r = H + AE
    g = MU / r**2
    L, D = _forces(H, V, alpha, cl_extra)
    beta = bank_angle(t, x, alpha, cl_extra)
    return [
        V * np.sin(gam),
        V * np.cos(gam) * np.sin(A) / (r * np.cos(lat)),
        V * np.cos(gam) * np.cos(A) / r,
        -D / MASS - g * np.sin(gam) - OMEGA**2 * r * np.cos(lat) * (np.sin(lat) * np.cos(A) * np.cos(gam) - np.cos(lat) * np.sin(gam)),
        L * np.sin(beta) / (MASS * V * np.cos(gam)) + V / r * np.cos(gam) * np.sin(A) * np.tan(lat)
        - 2 * OMEGA * (np.cos(lat) * np.cos(A) * np.tan(gam) - np.sin(lat))
        + OMEGA**2 * r * np.cos(lat) * np.sin(lat) * np.sin(A) / (V * np.cos(gam)),
    ]


def reference_trajectory(alpha_deg, h=0.2, rtol=1e-11):
    """Columns in boundary units at every sample for control rows alpha_deg (len N+1)."""
    x = np.array([75883.0, 183.83878 * D2R, 34.413 * D2R, 7260.512, 67.681 * D2R])
    N = len(alpha_deg) - 1
    t = T0 + h * np.arange(N + 1)
    X = [x]
    for k in range(N):
        a = alpha_deg[k] * D2R
        sol = solve_ivp(rhs, (t[k], t[k + 1]), X[-1], method="DOP853", rtol=rtol, atol=1e-12 * np.maximum(1, np.abs(X[-1])), args=(a,))
        X.append(sol.y[:, -1])
    X = np.array(X)
    beta = np.array([bank_angle(t[k], X[k], alpha_deg[k] * D2R) for k in range(N + 1)])
    return {
        "t": t, "H_m": X[:, 0], "xi_deg": X[:, 1] / D2R, "lambda_deg": X[:, 2] / D2R, "V_mps": X[:, 3],
        "gamma_deg": gamma_ref(t - T0) / D2R, "A_deg": X[:, 4] / D2R, "beta_deg": beta / D2R,
    }
