"""Issue 2, the integrator's accuracy figures of README's "Integrator" table, measured.

The same experiments the tests assert (``tests/test_radau.py``, ``tests/test_reentry.py``), here
printed as numbers (one JSON object) for ``scripts/readme_tables.py --integrator``:

- measured global orders of the fixed-step Radau IIA (s = 1, 2, 3) on the closed-form index-2
  problem (``test_problems.closed_form_index2``), index-2 form and after 0 = 2g' + g: log2 of the
  max-error ratio of the last two step halvings, for y and z (theory, Hairer, Lubich & Roche
  1989: index 2 -> y 2s-1, z s; index 1 -> 2s-1 both);
- adaptive mode: Robertson (rtol 1e-10, atol 1e-14; max relative error at t = 40 and 4e5
  against the published 10-digit solution), Chemical Akzo Nobel (rtol 1e-9, atol 1e-12; t = 180
  against the published solution), and the closed-form problem at rtol = atol 1e-5, 1e-7, 1e-9
  (max relative error over every step, y and z);
- the reentry vehicle against an independent ODE form (``benchmarks/_common.py``: γ = γ_ref
  prescribed, β in closed form) integrated by scipy's DOP853 at rtol 1e-11 per hold interval,
  400 random steps (seed 7), both DAE forms: max abs error of ξ, λ, γ, A (deg), β (deg), H (m),
  V (m/s) at every sample;
- β0 solved from the constraint at t0 with α = 40° held, and |G| of the model's default form
  (0 = 2g' + g, g = γ − γ_ref) at the paper's β0 = 62.0399°.

No timings: every figure is deterministic (a few seconds of CPU).
"""

from __future__ import annotations

import argparse

import numpy as np

from _common import D2R, T0, emit, gamma_ref, integrate_zoh, lift_nominal, machine, outputs

from semidae.core.data.signals import random_steps
from semidae.core.flayer.simulate import simulate
from semidae.core.models.reentry import PAPER_BETA0_DEG, build_reentry, initial_state_si
from semidae.core.models.test_problems import (
    AKZO_REFERENCE_T180, AKZO_Y0, AKZO_Z0, ROBERTSON_REFERENCE, chemical_akzo_nobel, closed_form_index2,
    closed_form_index2_solution, robertson,
)
from semidae.core.numerics.adaptive import integrate_adaptive
from semidae.core.numerics.radau import NewtonSettings

#: (form, stages, step counts of the last three halvings) as in tests/test_radau.py
ORDER_CASES = [("index2", 1, (160, 320, 640)), ("index2", 2, (40, 80, 160)), ("index2", 3, (20, 40, 80)),
               ("baumgarte", 1, (160, 320, 640)), ("baumgarte", 2, (20, 40, 80)), ("baumgarte", 3, (10, 20, 40))]


def measured_order(form: str, s: int, Ns) -> dict:
    m = closed_form_index2()
    errs = []
    for N in Ns:
        tr = simulate(m, np.zeros((N + 1, 0)), np.array([1.0, 1.0]), t0=0.0, h=1.0 / N, stages=s, form=form,
                      z0_guess=np.array([[1.0]]), newton=NewtonSettings(rtol=1e-13, atol=1e-13))
        ye, ze = closed_form_index2_solution(tr.t_s)
        errs.append((np.abs(tr.y[0] - ye).max(), np.abs(tr.z[0] - ze).max()))
    errs = np.array(errs)
    oy, oz = np.log2(errs[-2] / errs[-1])
    return {"form": form, "stages": s, "steps": list(Ns), "order_y": float(oy), "order_z": float(oz)}


def adaptive_errors() -> dict:
    rob = integrate_adaptive(robertson(), (0.0, 4e5), np.array([1.0, 0.0]), np.array([0.0]),
                             rtol=1e-10, atol=1e-14, t_eval=[40.0, 4e5])
    rob_err = [float(np.max(np.abs(np.concatenate([rob.y[k], rob.z[k]]) - ROBERTSON_REFERENCE[t])
                            / np.array(ROBERTSON_REFERENCE[t]))) for k, t in enumerate(rob.t)]
    akzo = integrate_adaptive(chemical_akzo_nobel(), (0.0, 180.0), AKZO_Y0, AKZO_Z0, rtol=1e-9, atol=1e-12,
                              t_eval=[180.0])
    akzo_err = float(np.max(np.abs(np.concatenate([akzo.y[-1], akzo.z[-1]]) - AKZO_REFERENCE_T180)
                            / AKZO_REFERENCE_T180))
    tolerance = []
    for tol in (1e-5, 1e-7, 1e-9):
        res = integrate_adaptive(closed_form_index2(), (0.0, 1.0), np.array([1.0, 1.0]), np.array([1.0]),
                                 rtol=tol, atol=tol)
        ye, ze = closed_form_index2_solution(res.t)
        err = max(np.max(np.abs(res.y - ye) / np.abs(ye)), np.max(np.abs(res.z - ze) / ze))
        tolerance.append({"tolerance": tol, "status": res.status, "max_relative_error": float(err)})
    return {"robertson": {"status": rob.status, "t": [float(t) for t in rob.t], "max_relative_error": rob_err},
            "akzo_nobel": {"status": akzo.status, "t": 180.0, "max_relative_error": akzo_err},
            "closed_form_tolerance": tolerance}


def reentry_against_dop853(steps: int) -> dict:
    alpha_deg = random_steps(steps, seed=7)
    a = alpha_deg * D2R
    X, _ = integrate_zoh(a, lift_nominal, method="DOP853", rtol=1e-11)
    ref = outputs(X, a, lift_nominal)
    tau = 0.2 * np.arange(X.shape[1])
    ref_cols = {"H_m": X[0, :, 0], "xi_deg": X[0, :, 1] / D2R, "lambda_deg": X[0, :, 2] / D2R, "V_mps": X[0, :, 3],
                "gamma_deg": gamma_ref(tau) / D2R, "A_deg": ref["A_deg"][0], "beta_deg": ref["beta_deg"][0]}
    model = build_reentry()
    out = {}
    for form in ("baumgarte", "index2"):
        got = simulate(model, a, initial_state_si(), t0=T0, h=0.2, form=form).columns()
        out[form] = {col: float(np.max(np.abs(np.asarray(got[col]) - v))) for col, v in ref_cols.items()}
    return {"steps": steps, "seed": 7, "reference": "DOP853 rtol 1e-11 on the gamma-prescribed ODE form",
            "max_abs_error": out}


def bank_angle_at_start() -> dict:
    model = build_reentry()
    y0 = initial_state_si()[None]
    beta0 = float(model.solve_algebraic(np.array([T0]), y0, np.array([[40 * D2R]]))[0, 0] / D2R)
    ev = model.evaluate(np.array([T0]), y0, np.array([[PAPER_BETA0_DEG * D2R]]), np.array([[40 * D2R]]))
    return {"alpha_deg": 40.0, "beta0_deg": beta0, "paper_beta0_deg": PAPER_BETA0_DEG,
            "constraint_residual_at_paper_beta0": float(abs(ev.G[0, 0]))}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one order case and a 40-step vehicle run (CI smoke run)")
    args = ap.parse_args(argv)
    cases = ORDER_CASES[-1:] if args.quick else ORDER_CASES
    result = {"benchmark": "integrator", "quick": args.quick,
              "orders": [measured_order(*c) for c in cases],
              "adaptive": adaptive_errors(),
              "reentry": reentry_against_dop853(40 if args.quick else 400),
              "bank_angle": bank_angle_at_start(),
              "machine": machine()}
    emit(result)
    return result


if __name__ == "__main__":
    main()
