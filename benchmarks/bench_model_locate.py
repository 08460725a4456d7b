"""Issue 12, localisation on any model file (core/diagnose/model_locate.py): conditioning and hit rates.

1. **Conditioning** against a peer formulation. The output column of an additive error switched
   on for the last fifth of a record, in the lower tank's equation of the Torricelli tanks
   (tests/support/torricelli.toml; slow modes) and in the pitch-rate equation of the aircraft
   (examples/aircraft; a short-period mode decaying in ~0.5 s), computed (a) by the per-step chain
   x_{k+1} = A_k x_k + B_k w_k of model_locate and (b) the peer way of locate.py,
   Φ(t) Σ_s Φ(s+1)⁻¹ B_s w_s with Φ from one full RTRL run (dy/dy0): both are exact in exact
   arithmetic. Reported: the largest error of each against central differences of simulations with
   the term written into the file (relative to the column's largest entry), and the condition
   number of Φ at the end, for records of N samples.
2. **Hit rates** over seeds of synthetic records (pump staircases, σ = 0.05 V, the nominal file
   fitted to each record's initial states): a term ±0.002 max(x1 − 4, 0) V/s in one equation,
   located by rank_equations (which equation) and rank_drivers (x1 first in the true equation);
   a 0.003 V/s inflow into the lower tank from t = 1000 s, located by onset_profile (|error| ≤ 2
   onset_std); and the largest onset gain on null records (no term).

Prints one JSON object.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from _common import ROOT, emit, machine

from semidae.core.diagnose import model_locate as ml
from semidae.core.flayer.simulate import simulate
from semidae.core.learning.train import Objective, Recorded, levenberg_marquardt
from semidae.core.models.model_builder import load_model
from semidae.core.numerics.radau import NewtonSettings

TORRICELLI = ROOT / "tests" / "support" / "torricelli.toml"
X1 = 'derivative = "-outflow + k4*u"'
X2 = 'derivative = "k2*sqrt(x1) - k3*sqrt(x2)"'
TIGHT = NewtonSettings(rtol=1e-13, atol=1e-13)


def pump(n: int, hold: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.repeat(rng.uniform(1.0, 5.5, n // hold + 1), hold)[: n + 1, None]


def with_term(old: str, term: str, constants: str = "") -> str:
    text = TORRICELLI.read_text().replace(old, old[:-1] + f" + {term}\"")
    return text.replace("[constants]\n", "[constants]\n" + constants, 1) if constants else text


def screening(fm, truth_text: str | None, n: int, hold: int, seed: int, noise: float = 0.05):
    truth = load_model(truth_text, "toml").model if truth_text else fm.model
    u = pump(n, hold, seed)
    tr = simulate(truth, u, fm.setup.y0, h=fm.setup.dt_s, stages=3)
    obs = tr.channel("y_V")[0] + noise * np.random.default_rng(100 + seed).standard_normal(n + 1)
    obj = Objective(fm.model, fm.setup, fm.model.select(), [Recorded("r", 0.0, fm.setup.dt_s, None, {"y_V": obs}, u)],
                    sigma={"y_V": 0.05}, initial_states=fm.estimated, initial_prior_sigma=fm.prior_sigma)
    theta = levenberg_marquardt(obj, obj.initial_theta(), max_iterations=20).theta if noise else obj.initial_theta()
    return obj, ml.screen_model(fm, obj, theta), u


AIRCRAFT = ROOT / "examples" / "aircraft" / "aircraft.toml"
Q_EQ = 'derivative = "dynamic_pressure*wing_area*chord*(pitching_moment + C_mde*elevator)/inertia"'


def conditioning(system: str, n: int) -> dict:
    """Column of an additive error over the last fifth of the record, chain vs inverse transitions,
    each against central differences of the file with the term written out."""
    path, state, old, unit, hold, lo, hi = {
        "tanks": (TORRICELLI, "x2", X2, "V/s", 4, 1.0, 5.5),
        "aircraft": (AIRCRAFT, "q", Q_EQ, "rad/s^2", 20, -0.03, 0.03)}[system]
    fm = load_model(path)
    m0, h = fm.model, fm.setup.dt_s
    rng = np.random.default_rng(1)
    u = np.repeat(rng.uniform(lo, hi, n // hold + 1), hold)[: n + 1, None]
    chans = sorted(fm.sigma)
    base = simulate(m0, u, fm.setup.y0, h=h, stages=3, newton=TIGHT)
    obj = Objective(m0, fm.setup, m0.select(), [Recorded("r", 0.0, h, None, {c: base.channel(c)[0] for c in chans}, u)],
                    sigma=fm.sigma)
    sc = ml.screen_model(fm, obj, obj.initial_theta())
    ka = int(0.8 * n)
    w = np.zeros(n + 1)
    w[ka:] = 1.0
    e = sc.states.index(state)
    chain = ml.additive_columns(sc, state, w)
    # peer: inverse transitions of one full run (the form locate.py uses)
    full = simulate(m0, u, fm.setup.y0, h=h, stages=3, initial_state_parameters=tuple(range(m0.n_y)), newton=TIGHT)
    Phi = full.dy_dp[0]  # (N+1, n, n)
    st = sc.steps[0]
    acc = np.zeros(m0.n_y)
    X = np.zeros((n + 1, m0.n_y))
    singular = False
    for k in range(n):
        try:
            acc = acc + np.linalg.solve(Phi[k + 1], st.B[k, :, e] * w[k])
        except np.linalg.LinAlgError:  # Φ(t) numerically singular: the peer cannot go on
            singular = True
            X[k + 1:] = np.nan
            break
        X[k + 1] = Phi[k + 1] @ acc
    prev = np.concatenate([X[:1], X[:-1]])
    ws = np.concatenate([w[:1], w[:-1]])  # the step that produced each sample (see StepJacobians)
    peer = np.concatenate([(np.einsum("kn,kn->k", st.C[c], prev) + st.D[c][:, e] * ws) / fm.sigma[c] for c in chans])
    text = path.read_text().replace(old, old[:-1] + f" + eps*where(t > {ka * h + 0.01 * h}, 1, 0)\"")
    text = text.replace("[constants]\n", f'[constants]\neps = {{ value = 0.0, unit = "{unit}" }}\n', 1)
    m = load_model(text, "toml").model
    eps = 1e-5 * float(np.max(np.abs(base.y[0]))) / (n * h)
    outs = []
    for sgn in (1.0, -1.0):
        m.set_constant("eps", sgn * eps)
        tr = simulate(m, u, fm.setup.y0, h=h, stages=3, newton=TIGHT)
        outs.append(np.concatenate([tr.channel(c)[0] / fm.sigma[c] for c in chans]))
    fd = (outs[0] - outs[1]) / (2 * eps)
    scale = np.abs(fd).max()
    peer_err = float(np.abs(peer - fd).max() / scale) if np.all(np.isfinite(peer)) else float("inf")
    return {"system": system, "equation": state, "N": n, "record_s": n * h,
            "chain_rel_error": float(np.abs(chain - fd).max() / scale), "inverse_transition_rel_error": peer_err,
            "inverse_transition_singular": singular,
            "cond_Phi_end": float(np.linalg.cond(Phi[-1]))}


def hit_rates(fm, seeds: range, n: int, hold: int) -> dict:
    out = {"N": n, "hold_samples": hold, "seeds": len(seeds)}
    for eq, old, sign in (("x1", X1, -1.0), ("x2", X2, 1.0)):
        text = with_term(old, f"{sign * 0.002}*max(x1 - 4, 0)")
        right_eq = right_driver = 0
        time_map_right = 0
        for seed in seeds:
            _, sc, _ = screening(fm, text, n, hold, seed)
            right_eq += ml.rank_equations(sc)[0]["equation"] == eq
            right_driver += ml.rank_drivers(sc, eq)[0]["driver"] == "x1"
            g = ml.equation_map(sc, drivers=False)["gain"]
            time_map_right += sc.states[int(np.argmax(g))] == eq
        out[f"term_in_{eq}"] = {"equation_first": right_eq, "x1_first_in_true_equation": right_driver,
                                "time_map_largest_on_true_equation": time_map_right}
    text = with_term(X2, f"0.003*where(t > {250 * 4.0 + 0.04}, 1, 0)")
    errors, covered, null_max = [], 0, []
    for seed in seeds:
        if n <= 250:
            break
        _, sc, _ = screening(fm, text, n, hold, seed)
        prof = ml.onset_profile(sc, ml.additive_fn(sc, "x2"))
        err = prof["onset_s"] - 1000.0
        errors.append(err)
        covered += abs(err) <= 2 * prof["onset_std_s"] + 1e-9
        _, sc0, _ = screening(fm, None, n, hold, seed)
        null_max.append(max(ml.onset_profile(sc0, ml.additive_fn(sc0, "x2"))["gain"]))
    out["onset"] = {"errors_s": errors, "within_2_std": covered, "null_max_gain": null_max}
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    fm = load_model(TORRICELLI)
    t0 = time.perf_counter()
    sizes = (50, 150) if args.quick else (100, 300, 1000)
    seeds = range(2) if args.quick else range(8)
    configs = ((300, 4),) if args.quick else ((1000, 4), (500, 6))
    out = {"benchmark": "model_locate", "quick": args.quick, "machine": machine(),
           "conditioning": [conditioning(system, n) for system in ("tanks", "aircraft") for n in sizes],
           "hit_rates": [hit_rates(fm, seeds, n, hold) for n, hold in configs]}
    out["seconds"] = time.perf_counter() - t0
    emit(out)


if __name__ == "__main__":
    main()
