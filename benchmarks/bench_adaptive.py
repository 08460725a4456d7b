"""Issue 2, adaptive mode: ``semidae.core.numerics.adaptive.integrate_adaptive`` (Radau IIA s = 3) on Van der Pol
(μ = 1000, t in [0, 3000], y0 = (2, 0)) against scipy's ``solve_ivp(method="Radau")`` at equal
rtol = atol (1e-6 and 1e-8).

Peer settings: the analytic 2x2 Jacobian is given to scipy (``jac=``; ours uses its symbolic
Jacobian, so both have exact Jacobians), everything else default. Reported per tolerance: steps
(accepted; scipy does not count rejections), function evaluations, Jacobians, LU
factorisations, the error at t = 3000 against scipy Radau at rtol = atol = 1e-12 (analytic
Jacobian), the max-norm of that error relative to |y(3000)|, and the time ratio ours/scipy.

Prints one JSON object. Timings: median of 7 runs of each, ours and the peer's interleaved, wall
and CPU time of this process (the CPU ratio is less sensitive to the other jobs of a shared machine).
"""

from __future__ import annotations

import argparse
import statistics

import numpy as np

from _common import emit, machine, median_time

from semidae.core.numerics.adaptive import integrate_adaptive
from semidae.core.models.test_problems import van_der_pol

MU = 1000.0
STAGES = 3
Y0 = np.array([2.0, 0.0])


def f(t, y):
    return [y[1], MU * (1 - y[0] ** 2) * y[1] - y[0]]


def jac(t, y):
    return [[0.0, 1.0], [-2 * MU * y[0] * y[1] - 1.0, MU * (1 - y[0] ** 2)]]


def main(argv=None) -> dict:
    from scipy.integrate import solve_ivp

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short interval, one tolerance, one run")
    args = ap.parse_args(argv)
    quick = args.quick
    t_end = 300.0 if quick else 3000.0
    tols = (1e-6,) if quick else (1e-6, 1e-8)
    repeats = 1 if quick else 7
    ref_tol = 1e-10 if quick else 1e-12

    model = van_der_pol(MU)
    ref = solve_ivp(f, (0.0, t_end), Y0, method="Radau", rtol=ref_tol, atol=ref_tol, jac=jac)
    y_ref = ref.y[:, -1]
    integrate_adaptive(model, (0.0, 1.0), Y0)           # warm: kernels loaded
    rows = []
    for tol in tols:
        runs_ours, runs_peer, cpu_ours, cpu_peer = [], [], [], []
        for _ in range(repeats):                        # interleaved, so both see the same machine
            _, w, r = median_time(lambda: integrate_adaptive(model, (0.0, t_end), Y0, rtol=tol, atol=tol), 1, cpu_ours)
            runs_ours += w
            _, w, s = median_time(lambda: solve_ivp(f, (0.0, t_end), Y0, method="Radau", rtol=tol, atol=tol,
                                                    jac=jac), 1, cpu_peer)
            runs_peer += w
        t_ours, t_peer = statistics.median(runs_ours), statistics.median(runs_peer)
        c = r.counters
        # f at single points, as scipy counts them: s per Newton iteration (the stages), one per
        # other call (step start, error refinement; a Jacobian call also gives f at its point)
        f_points = (STAGES * c["newton_iterations"] + c["function_evaluations"] - c["newton_iterations"]
                    + c["jacobian_evaluations"])
        err_o = r.y[-1] - y_ref
        err_p = s.y[:, -1] - y_ref
        rows.append({
            "rtol": tol, "atol": tol,
            "ours": {"status": r.status, "steps": c["steps"], "rejected": c["rejected"],
                     "function_evaluations": c["function_evaluations"], "f_point_evaluations": f_points,
                     "jacobians": c["jacobian_evaluations"], "lu": c["factorizations"],
                     "newton_iterations": c["newton_iterations"],
                     "y_end": r.y[-1], "error_end": err_o,
                     "error_end_rel": float(np.max(np.abs(err_o)) / np.max(np.abs(y_ref))),
                     "seconds": t_ours, "runs": runs_ours, "cpu_seconds": statistics.median(cpu_ours)},
            "peer": {"status": s.message, "steps": len(s.t) - 1, "function_evaluations": s.nfev,
                     "jacobians": s.njev, "lu": s.nlu, "y_end": s.y[:, -1], "error_end": err_p,
                     "error_end_rel": float(np.max(np.abs(err_p)) / np.max(np.abs(y_ref))),
                     "seconds": t_peer, "runs": runs_peer, "cpu_seconds": statistics.median(cpu_peer)},
            "time_ratio": t_ours / t_peer,
            "cpu_time_ratio": statistics.median(cpu_ours) / statistics.median(cpu_peer),
            "steps_ratio": c["steps"] / max(1, len(s.t) - 1),
            "f_point_evaluations_ratio": f_points / max(1, s.nfev),
        })
    result = {
        "benchmark": "adaptive_van_der_pol",
        "issue": 2,
        "quick": quick,
        "problem": {"mu": MU, "t_span": [0.0, t_end], "y0": Y0},
        "ours": {"method": "semidae.core.numerics.adaptive.integrate_adaptive, Radau IIA s=3 (RADAU5-style control, "
                           "Jacobian and LU reuse, transformed stage matrix)",
                 "counts": "function_evaluations: batched calls (one per Newton iteration covers the 3 stages); "
                           "f_point_evaluations: f at single points, as scipy's nfev counts them; lu: inverses "
                           "made, one real and one complex (n+m)x(n+m) per new Jacobian or h (the real one is "
                           "also the error matrix), as scipy's nlu counts its LU_real and LU_complex"},
        "peer": {"method": "scipy solve_ivp Radau (order 5), analytic jac, default options otherwise"},
        "reference": f"scipy Radau rtol=atol={ref_tol:g}, analytic jac", "y_ref": y_ref,
        "runs": rows,
        "timing": f"median of {repeats} runs each",
        "machine": machine(),
    }
    emit(result)
    return result


if __name__ == "__main__":
    main()
