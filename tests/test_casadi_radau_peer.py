"""The like-for-like CasADi peer of ``benchmarks/bench_training.py`` computes our discrete map.

``benchmarks/_casadi_radau_peer.py`` writes the vehicle's Baumgarte DAE in CasADi SX and solves
the Radau IIA s = 3 stage equations with CasADi's rootfinder; its sensitivities come from the
implicit function theorem. If it is the same map as the core's F-layer, its residuals of the
paper's training objective at the pretrained start equal ours up to the Newton tolerance and
round-off over 3 × 400 steps (both solved to 1e-12: measured 4e-11 relative; bound 1e-9), and
its Jacobian equals our RTRL Jacobian (measured 4e-14; bound 1e-7). At h = 0.2 s every accurate
integrator is within ~1e-10 of the flow, so the same holds at h = 2 s, where the RK4 peer, another
map (one explicit step on the γ-prescribed ODE), fails the comparison: it can fail.
Evaluated in CasADi's virtual machine: the same expression graph the benchmark compiles to C.
"""

import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("casadi")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import _casadi_peer as rk4  # noqa: E402
import _casadi_radau_peer as radau  # noqa: E402

from semidae.core.data.signals import random_steps  # noqa: E402
from semidae.core.flayer.simulate import simulate  # noqa: E402
from semidae.core.learning.train import Objective, Recorded  # noqa: E402
from semidae.core.models.description import build_model, default_description  # noqa: E402
from semidae.core.modules.laws import ExpressionLaw, NeuralModule  # noqa: E402
from semidae.core.modules.mlp import MLP, lift_coefficient_nominal  # noqa: E402
from semidae.core.numerics.dae import DEG  # noqa: E402

SIGMA_A = 1e-3


def _relative(a, b) -> float:
    return float(np.linalg.norm(np.ravel(a) - np.ravel(b)) / np.linalg.norm(np.ravel(b)))


@pytest.fixture(scope="module")
def network():
    """The benchmark's 1-5-1 network, pretrained on the nominal C_L, and its weights θ0."""
    mlp = MLP(1, (5,), "tanh", input_low=[38 * DEG], input_high=[65 * DEG], seed=0)
    mlp.pretrain(lambda x: lift_coefficient_nominal(x[:, 0]))
    return mlp, mlp.get_params()


def _ours(mlp, theta0, h: float, steps: int):
    """The benchmark's training objective at step h (3 random-step sequences, seeds 101-103,
    truth the failure law), Newton to 1e-12: ((α (3, N+1), A_obs), r, J) at θ0."""
    model, setup = build_model(default_description())
    alpha = np.stack([random_steps(steps, seed=s) for s in (101, 102, 103)]) * DEG
    model.modules["lift_coefficient"] = ExpressionLaw("lift_failure")
    truth = simulate(model, alpha[:, :, None], setup.y0, t0=setup.t0_s, h=h, stages=setup.stages,
                     form=setup.form).channel("A_deg")
    model.modules["lift_coefficient"] = NeuralModule(mlp)
    sel = model.select(modules=["lift_coefficient"])
    recs = [Recorded(f"r{i}", setup.t0_s, h, alpha[i], {"A_deg": truth[i]}) for i in range(3)]
    obj = Objective(model, setup, sel, recs, sigma={"A_deg": SIGMA_A}, newton_tolerance=1e-12)
    r, J = obj.residuals(theta0, jacobian=True)
    return (alpha, truth), r, J


def _peer(module, mlp, theta0, data, h: float):
    funcs = {f.name(): f for f in module.build(mlp, {"train": data}, SIGMA_A, h=h)}
    r, J = (np.asarray(x) for x in funcs["train_rJ"](theta0))
    return np.asarray(funcs["train_r"](theta0)).ravel(), r.ravel(), J


@pytest.mark.parametrize("h, steps", [(0.2, 400), (2.0, 40)])
def test_radau_peer_is_our_discrete_map(network, h, steps):
    """At the benchmark's h = 0.2 s and at 2 s, where the maps of other methods part (below)."""
    mlp, theta0 = network
    data, r_ours, J_ours = _ours(mlp, theta0, h, steps)
    r_only, r_peer, J_peer = _peer(radau, mlp, theta0, data, h)
    assert r_peer.size == r_ours.size == 3 * (steps + 1) and J_peer.shape == J_ours.shape == (3 * (steps + 1), 16)
    assert _relative(r_only, r_ours) <= 1e-9
    assert _relative(r_peer, r_ours) <= 1e-9
    assert _relative(J_peer, J_ours) <= 1e-7


def test_the_comparison_tells_another_map_apart(network):
    """The RK4 peer (order 4, on the γ-prescribed ODE) agrees with ours to 3e-10 at h = 0.2 s,
    as both are near the exact flow there; at h = 2 s its local error (~h⁵) shows: 1.1e-6
    measured, against 5e-11 for the Radau peer. The bound 1e-7 is 100× the one the Radau peer meets."""
    mlp, theta0 = network
    data, r_ours, _ = _ours(mlp, theta0, 2.0, 40)
    _, r_peer, _ = _peer(rk4, mlp, theta0, data, 2.0)
    assert _relative(r_peer, r_ours) > 1e-7
