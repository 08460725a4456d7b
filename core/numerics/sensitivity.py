"""RTRL: forward sensitivities of the F-layer map with respect to parameters.

Exact mode ("exact", the default). At the converged stages W of step n the stage equations
R(W; y_n, θ) = 0 hold, so by the implicit function theorem

    ∂R/∂W · dW/dθ = −(∂R/∂y_n · S_n + ∂R/∂θ),     S_n = dy_n/dθ,

with ∂R_Y,i/∂y_n = −I, ∂R_Y,i/∂θ = −h Σ_j a_ij f_θ(stage j), ∂R_Z,i/∂θ = G_θ(stage i). The
inverse of ∂R/∂W at the converged stages is the one the step computed (one factorisation
serves Newton's last refresh and all P parameter directions). S_{n+1} = dY_s/dθ.

After a control switch the algebraic variable is re-solved from G(t, y, z, u) = 0, hence
dz/dθ = −G_z⁻¹ (G_y S + G_θ).

The paper's approximation ("h_identity", its eq. 3d: ∂y_{n+1}/∂F = h·I) ignores the
coupling of the Radau stages: S_{n+1} = S_n + h (f_y S_n + f_z S^z_n + f_θ) at (t_n, y_n, z_n).
It is offered for comparison; it is not the derivative of the discrete map.
"""

from __future__ import annotations

import numpy as np

from semidae.core.numerics.dae import Evaluation
from semidae.core.numerics.radau import StageSolution, Tableau

MODES = ("exact", "h_identity")


def step_sensitivity(
    tab: Tableau, h: float, sol: StageSolution, ev_p: Evaluation, S_y: np.ndarray, n: int, m: int
) -> tuple[np.ndarray, np.ndarray]:
    """Exact sensitivities after one step.

    Parameters
    ----------
    sol : StageSolution
        Converged stages with ``exact=True`` (matrix inverse at the converged stages).
    ev_p : Evaluation
        At the B*s stage points, with f_p (B*s, n, P) and G_p (B*s, m, P).
    S_y : ndarray, shape (B, n, P)
        dy_n/dθ.

    Returns
    -------
    S_y_next : ndarray, shape (B, n, P)
    S_z_end : ndarray, shape (B, m, P)
        dZ_s/dθ (the algebraic variable at the step end, before any control switch).
    """
    B, _, P = S_y.shape
    s = tab.s
    f_p = ev_p.f_p.reshape(B, s, n, P)
    G_p = ev_p.G_p.reshape(B, s, m, P)
    rhs_Y = S_y[:, None, :, :] + h * np.einsum("ij,bjnp->binp", tab.A, f_p)
    rhs = np.concatenate([rhs_Y, -G_p], axis=2).reshape(B, s * (n + m), P)
    dW = np.matmul(sol.matrix_inverse, rhs).reshape(B, s, n + m, P)
    return dW[:, -1, :n, :], dW[:, -1, n:, :]


def algebraic_sensitivity(ev: Evaluation, S_y: np.ndarray) -> np.ndarray:
    """dz/dθ of a re-solved algebraic variable, shape (B, m, P).

    ``ev`` is the index-1 evaluation at (t, y, z, u) with jacobian and parameters.
    """
    rhs = np.matmul(ev.G_y, S_y) + ev.G_p
    return -np.linalg.solve(ev.G_z, rhs)


def h_identity_sensitivity(h: float, ev: Evaluation, S_y: np.ndarray, S_z: np.ndarray) -> np.ndarray:
    """The paper's F-layer Jacobian h·I: S_{n+1} = S_n + h (f_y S_n + f_z S^z_n + f_θ), (B, n, P)."""
    return S_y + h * (np.matmul(ev.f_y, S_y) + np.matmul(ev.f_z, S_z) + ev.f_p)
