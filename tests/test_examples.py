"""The examples' model files against independent references (examples/*/README sections)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from semidae.core.flayer.simulate import simulate
from semidae.core.models.model_builder import load_model

ROOT = Path(__file__).resolve().parents[1]
PENDULUM = ROOT / "examples" / "pendulum" / "pendulum.toml"

#: the pendulum run: 20 force holds of 0.1 s from the bottom with 1 m/s
HOLD_S, N_HOLDS = 0.1, 20
FORCES_N = np.random.default_rng(0).uniform(-5.0, 5.0, N_HOLDS)


def _pendulum_reference(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """θ(t) and the rod tension T(t) from the angle ODE θ'' = −(g/L) sin θ + F cos θ/(m L)
    (m = L = 1), integrated hold by hold with DOP853 at rtol 1e-13; T = m L θ'² + m g cos θ + F sin θ."""
    g = 9.81
    state = np.array([0.0, 1.0])
    theta, tension = np.empty_like(t), np.empty_like(t)
    for k in range(N_HOLDS):
        a, b = k * HOLD_S, (k + 1) * HOLD_S
        inside = (t >= a - 1e-9) & ((t < b - 1e-9) if k < N_HOLDS - 1 else (t <= b + 1e-9))
        F = FORCES_N[k]
        sol = solve_ivp(lambda _, s: [s[1], -g * np.sin(s[0]) + F * np.cos(s[0])], (a, b), state,
                        method="DOP853", rtol=1e-13, atol=1e-13, dense_output=True)
        th, om = sol.sol(t[inside])
        theta[inside] = th
        tension[inside] = om**2 + g * np.cos(th) + F * np.sin(th)
        state = sol.y[:, -1]
    return theta, tension


def _pendulum_errors(h: float, form: str) -> tuple[float, float]:
    fm = load_model(PENDULUM)
    per = int(round(HOLD_S / h))
    u = np.concatenate([np.repeat(FORCES_N, per), FORCES_N[-1:]])
    tr = simulate(fm.model, u, fm.setup.y0, h=h, form=form)
    theta, tension = _pendulum_reference(tr.t_s)
    # after a force switch the tension jumps: compare the samples carrying the value for the new hold
    e_theta = np.max(np.abs(np.radians(tr.channel("angle_deg")[0]) - theta))
    e_force = np.max(np.abs(tr.channel("rod_force_N")[0] - tension))
    return float(e_theta), float(e_force)


@pytest.mark.parametrize("form, force_order", [("index2", 3), ("baumgarte", 5)])
def test_pendulum_index2_model_file_matches_the_angle_ode(form, force_order):
    """Radau IIA with s = 3: the positions and velocities converge with order 2s − 1 = 5 in both
    forms; the rod force with order s = 3 when the constraint is imposed at every stage ("index2")
    and with order 5 in the reduced index-1 form 0 = 2g' + g ("baumgarte") (Hairer & Wanner,
    Solving ODE II, VI.7 and VII.4). Halving h from 0.05 s must cut each error by at least
    2^(order − 0.5); at h = 0.025 s the angle error is then below 2e-9 rad."""
    e1 = _pendulum_errors(0.05, form)
    e2 = _pendulum_errors(0.025, form)
    assert e2[0] < 2e-9
    assert e1[0] / e2[0] > 2 ** 4.5
    assert e1[1] / e2[1] > 2 ** (force_order - 0.5)
