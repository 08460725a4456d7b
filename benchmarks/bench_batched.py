"""Issue 2, batched simulation: N reentry trajectories in one ``semidae.core.flayer.simulate.simulate`` call
against scipy's Radau run trajectory by trajectory on the γ-prescribed ODE form.

Ours: the paper's model (default description: Radau IIA s = 3, Baumgarte form, h = 0.2 s),
controls (N, 401, 1) from ``semidae.core.data.signals.random_steps`` seeds 0..N-1, one call; the step loop
compiled (``semidae.core.flayer.native``) when a C compiler is present (``backend`` in the output says which).

Peer: ``solve_ivp(method="Radau", rtol=1e-8, atol=1e-8·typical)`` on the ODE form (β in closed
form), one trajectory at a time, one ``solve_ivp`` call per zero-order-hold interval — the fair
way with control switches (an integrator stepping across a switch loses order and wastes
rejected steps; restarting at each switch is what a careful user does). Best settings given:
``vectorized=True`` (its finite-difference Jacobian is one call), ``first_step`` = the whole
interval (the error test then accepts one step per interval: fastest setting found; the
alternative, starting each interval with the previous interval's last step, is also timed and
reported as ``peer_alternative``), C_L and C_D evaluated once per interval (α is held).
scipy's cost per trajectory is measured on a subset of the trajectories (it does not depend on
N: they are independent runs) and reported per trajectory.

Accuracy: max abs error in H_m, A_deg, beta_deg at every sample against DOP853 rtol 1e-12 on
the ODE form, for a subset of trajectories.

Prints one JSON object. Timings on a shared machine: interleaved rounds (ours for every N, then
scipy), ratios formed within a round, median over rounds.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from _common import D2R, emit, integrate_zoh, lift_nominal, machine, median_time, outputs

from semidae.core.numerics.dae import DEG
from semidae.core.models.description import build_model, default_description
from semidae.core.data.signals import random_steps
from semidae.core.flayer.simulate import simulate

CHANNELS = ("H_m", "A_deg", "beta_deg")


def _errors(pred: dict, ref: dict, rows: range) -> dict:
    return {c: float(max(np.max(np.abs(np.asarray(pred[c])[i] - np.asarray(ref[c])[i])) for i in rows))
            for c in CHANNELS}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="tiny sizes for CI smoke runs")
    ap.add_argument("--backend", choices=("auto", "native", "numpy"), default="auto",
                    help="our step loop: compiled when a C compiler is present (auto), or the NumPy loop")
    args = ap.parse_args(argv)
    quick = args.quick
    steps = 40 if quick else 400
    Ns = (1, 4) if quick else (1, 16, 64, 256)
    repeats = 1 if quick else 3
    n_scipy = 2 if quick else 4
    n_ref = 2 if quick else 4
    rtol = 1e-8

    model, setup = build_model(default_description())
    alpha_deg = np.stack([random_steps(steps, seed=s) for s in range(max(Ns))])
    u_all = alpha_deg[:, :, None] * DEG

    def ours(N):
        return simulate(model, u_all[:N], setup.y0, t0=setup.t0_s, h=setup.dt_s, stages=setup.stages,
                        form=setup.form, backend=args.backend)

    t = time.perf_counter()
    ours(1)  # kernels are generated and cached on first use
    warmup = time.perf_counter() - t

    def peer(carry):
        """scipy on the subset, one trajectory at a time: (seconds each, outputs, stats)."""
        times, outs, stats = [], [], []
        for b in range(n_scipy):
            a = alpha_deg[b] * D2R
            med, _, (X, st) = median_time(lambda: integrate_zoh(a, lift_nominal, method="Radau", rtol=rtol,
                                                                vectorized=True, carry_step=carry), 1)
            times.append(med)
            outs.append(outputs(X, a, lift_nominal))
            stats.append(st)
        return times, outs, stats

    # Interleaved rounds: each round times ours for every N, then the peer on its subset, so
    # both sides of a ratio see the same machine load; ratios are formed per round, then the
    # median over rounds is reported.
    ours_runs = {N: [] for N in Ns}
    ours_cpu = {N: [] for N in Ns}
    peer_cpu = []
    peer_rounds, ratio_tp, ratio_one = [], [], []
    tr_big, newton, backend = None, {}, None
    for _ in range(repeats):
        for N in Ns:
            t_N, _, tr = median_time(lambda: ours(N), 1, ours_cpu[N])
            ours_runs[N].append(t_N)
            if N == Ns[-1]:
                tr_big = tr
            newton[N] = tr.counters["newton_iterations"]
            backend = tr.counters.get("backend", "numpy")
        c0 = time.process_time()
        peer_times, peer_out, peer_stats = peer("interval")
        peer_cpu.append((time.process_time() - c0) / n_scipy)
        per = float(np.median(peer_times))
        peer_rounds.append(per)
        ratio_tp.append(per / (ours_runs[Ns[-1]][-1] / Ns[-1]))
        ratio_one.append(ours_runs[Ns[0]][-1] / per)
    alt_times, alt_out, alt_stats = peer(True)
    ours_rows = [{"N": N, "seconds": float(np.median(ours_runs[N])), "seconds_per_trajectory":
                  float(np.median(ours_runs[N])) / N, "runs": ours_runs[N], "newton_iterations": newton[N]}
                 for N in Ns]
    scipy_per_traj = float(np.median(peer_rounds))

    # reference: DOP853 rtol 1e-12
    refs = []
    for b in range(n_ref):
        a = alpha_deg[b] * D2R
        X, _ = integrate_zoh(a, lift_nominal, method="DOP853", rtol=1e-12, atol=1e-12 * np.array([1e4, 1, 1, 1e3, 1]))
        refs.append(outputs(X, a, lift_nominal))
    ref = {c: np.concatenate([r[c] for r in refs]) for c in CHANNELS}
    ours_cols = {c: tr_big.channel(c)[:n_ref] for c in CHANNELS}
    peer_cols = {c: np.concatenate([p[c] for p in peer_out[:n_ref]]) for c in CHANNELS}
    alt_cols = {c: np.concatenate([p[c] for p in alt_out[:n_ref]]) for c in CHANNELS}
    n_cmp = min(n_ref, n_scipy)

    t_one = ours_rows[0]["seconds"]
    t_big = ours_rows[-1]
    result = {
        "benchmark": "batched_simulation",
        "issue": 2,
        "quick": quick,
        "steps": steps,
        "ours": {"method": f"semidae.core.flayer.simulate.simulate, Radau IIA s={setup.stages}, form {setup.form}, h={setup.dt_s} s, "
                           "all N trajectories in one call",
                 "backend": backend, "warmup_seconds": warmup, "runs": ours_rows},
        "peer_alternative": {
            "method": "as peer, but each interval starts with the previous interval's last step size",
            "seconds_per_trajectory": float(np.median(alt_times)), "runs": alt_times,
            "nfev_per_trajectory": float(np.mean([s["nfev"] for s in alt_stats])),
            "throughput_ratio": float(np.median(alt_times)) / t_big["seconds_per_trajectory"],
            "note": "timed once after the rounds, against the median times of ours",
            "single_trajectory_time_ratio": t_one / float(np.median(alt_times)),
            "max_abs_error": _errors(alt_cols, ref, range(n_cmp))},
        "peer": {"method": f"scipy solve_ivp Radau rtol={rtol}, atol=rtol*(1e5 m, 1 rad, 1 rad, 1e4 m/s, 1 rad), "
                           "vectorized=True, one call per hold interval with first_step = the interval, one "
                           "trajectory at a time on the gamma-prescribed ODE form",
                 "trajectories_timed": n_scipy, "seconds_per_trajectory": scipy_per_traj,
                 "seconds_per_trajectory_per_round": peer_rounds, "last_round": peer_times,
                 "nfev_per_trajectory": float(np.mean([s["nfev"] for s in peer_stats])),
                 "njev_per_trajectory": float(np.mean([s["njev"] for s in peer_stats])),
                 "nlu_per_trajectory": float(np.mean([s["nlu"] for s in peer_stats]))},
        "throughput_ratio_N": t_big["N"],
        "throughput_ratio": float(np.median(ratio_tp)),
        "single_trajectory_time_ratio": float(np.median(ratio_one)),
        "ratios_per_round": {"throughput_ratio": ratio_tp, "single_trajectory_time_ratio": ratio_one},
        "cpu_time_ratios": {
            "note": "the same ratios from this process's CPU time (medians over rounds)",
            "throughput_ratio": float(np.median(peer_cpu) / (np.median(ours_cpu[Ns[-1]]) / Ns[-1])),
            "single_trajectory_time_ratio": float(np.median(ours_cpu[Ns[0]]) / np.median(peer_cpu))},
        "targets": {"throughput_ratio": ">= 20 (N=256)", "single_trajectory_time_ratio": "<= 2"},
        "accuracy": {
            "reference": "DOP853 rtol 1e-12 on the gamma-prescribed ODE form, per hold interval",
            "trajectories": n_cmp,
            "ours_max_abs_error": _errors(ours_cols, ref, range(n_cmp)),
            "peer_max_abs_error": _errors(peer_cols, ref, range(n_cmp)),
        },
        "timing": f"{repeats} interleaved rounds (ours for every N, then scipy on {n_scipy} trajectories, one run "
                  "each, per-trajectory median); ratios formed per round, median over rounds reported",
        "machine": machine(),
    }
    emit(result)
    return result


if __name__ == "__main__":
    main()
