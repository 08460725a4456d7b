"""Diagnosis sweep on the example model files (issue 12): does ``diagnose_model`` find and name a
known mismatch on systems other than the reentry vehicle, and stay quiet when there is none?

Systems: examples/pendulum/pendulum.toml (index-2 DAE; outputs angle and rod force) and
examples/aircraft/aircraft.toml (longitudinal flight; α, q, V, θ recorded directly). For each,
the truth is the nominal file edited by one effect (:mod:`semidae.core.models.model_edit`):

* ``null``: the right model, only the declared sensor noise;
* ``constant``: one physical constant changed by 10 %;
* ``additive``: a smooth function of a state added to one state equation;
* ``sensor_bias``: a constant bias of 5 σ on one recorded channel;
* ``control_lag``: the control reaches the system through a first-order lag of 5 samples.

Each case runs on 2 seeds with an independent holdout recording (other controls, other noise).
Per case: detected (``mismatch_detected`` equals the truth), named (the first explanation's id
is one the truth allows), the fitted parameter within 3 reported σ of the truth (where the
hypothesis has a parameter equal to the truth's), the holdout RMS in noise units (nominal →
corrected) and CPU seconds. ``--quick``: the pendulum, null and sensor bias, one seed, short
records. Prints one JSON line.

    python benchmarks/bench_diagnose_models.py [--quick]
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import dataclass, field
from typing import Callable

# BLAS single-threaded as ``semidae diagnose`` runs it (core/interfaces/cli.py) unless set: with
# OpenBLAS's threads spinning on a busy 2-core machine one case took 8.2 CPU s instead of 1.9
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

from _common import ROOT, emit  # noqa: F401  (ROOT puts the source checkout on sys.path)

from semidae.core.data.model_truth import recording  # noqa: E402
from semidae.core.diagnose.model_diagnosis import diagnose_model  # noqa: E402
from semidae.core.models import model_edit as me  # noqa: E402
from semidae.core.models.model_builder import load_model  # noqa: E402


@dataclass
class Case:
    """One truth: ``edit(spec, u)`` -> the truth's ModelFile; ``named``: ids that name it right;
    ``param``: (parameter name in the explanation, true value) or None; ``column_bias``: a bias
    added to a recorded column after simulation (a channel the file measures as a state)."""
    name: str
    edit: Callable
    named: tuple[str, ...] = ()
    param: tuple[str, float] | None = None
    column_bias: dict = field(default_factory=dict)


def lag(spec, control: str, T_s: float, u0: float, unit: str):
    """The truth of a first-order actuator lag: ``control`` replaced by a state following it."""
    s = me.add_parameter(spec, "T_true_lag", T_s, "s")
    s = me.substitute(s, {control: f"{control}_true_lag"})
    return me.add_state(s, f"{control}_true_lag", f"({control} - {control}_true_lag)/T_true_lag", u0, unit=unit)


@dataclass
class System:
    path: str
    control: str          # control column (file units)
    trim: float           # centre of the control steps (file units)
    amplitude: float      # half-width of the uniform step levels
    hold: int             # samples each level is held
    n: int                # samples of a full-length record
    cases: list


def _systems() -> dict[str, System]:
    pend_dt, air_dt = 0.01, 0.05
    pendulum = System(
        "examples/pendulum/pendulum.toml", "force_N", 0.0, 3.0, 20, 600, [
            Case("null", lambda s, u: s),
            Case("constant", lambda s, u: me.set_constants(s, {"g": 9.81 * 1.1}), ("constant:g",), ("g", 9.81 * 1.1)),
            # viscous drag on the bob, a smooth function of the state vx (m/s^2)
            Case("additive", lambda s, u: me.add_term(s, "vx", "-0.3*vx"),
                 ("additive:vx", "additive_neural:vx", "formula:vx")),
            # expressions are in SI (rad); the fitted bias is reported in the file's unit (deg)
            Case("sensor_bias", lambda s, u: me.add_term(s, "angle", f"{np.radians(0.5):.17g}"), ("sensor_bias:angle",),
                 ("bias_angle", 0.5)),
            Case("control_lag", lambda s, u: lag(s, "force", 5 * pend_dt, float(u[0, 0]), "N"), ("control_lag:force",),
                 ("lag_force", 5 * pend_dt)),
        ])
    aircraft = System(
        "examples/aircraft/aircraft.toml", "elevator_deg", 1.35, 2.5, 20, 600, [
            Case("null", lambda s, u: s),
            Case("constant", lambda s, u: me.set_constants(s, {"C_mde": -1.1 * 1.1}), ("constant:C_mde",),
                 ("C_mde", -1.1 * 1.1)),
            # an extra speed-dependent drag, quadratic about the trim speed (m/s^2)
            Case("additive", lambda s, u: me.add_term(s, "V", "-2e-3*(V - 50)**2"),
                 ("additive:V", "additive_neural:V", "formula:V")),
            # α is measured as a state (no [outputs] entry): the bias is added to the recorded column
            Case("sensor_bias", lambda s, u: s, ("sensor_bias:alpha",), ("bias_alpha", 0.25),
                 column_bias={"alpha_deg": 0.25}),
            Case("control_lag", lambda s, u: lag(s, "elevator", 5 * air_dt, float(np.radians(u[0, 0])), "rad"),
                 ("control_lag:elevator",), ("lag_elevator", 5 * air_dt)),
        ])
    return {"pendulum": pendulum, "aircraft": aircraft}


def steps(system: System, n: int, seed: int) -> np.ndarray:
    """(n + 1, 1) control levels trim ± amplitude (uniform), each held ``hold`` samples."""
    rng = np.random.default_rng(seed)
    levels = system.trim + rng.uniform(-system.amplitude, system.amplitude, n // system.hold + 2)
    return np.repeat(levels, system.hold)[: n + 1, None]


def _record(truth, fm, system: System, case: Case, n: int, seed: int, name: str):
    u = steps(system, n, seed)
    rec = recording(truth(u), fm, u, seed + 1000, name)
    for c, b in case.column_bias.items():
        rec.columns[c] = rec.columns[c] + b
    return rec


def _rms(errors: dict, key: str) -> float:
    return float(np.sqrt(np.mean([v[key] ** 2 for v in errors.values()])))


def run_case(fm, system: System, case: Case, seed: int, n: int) -> dict:
    truth = lambda u: case.edit(fm.spec, u)  # noqa: E731
    est = _record(truth, fm, system, case, n, seed, "est")
    hold = _record(truth, fm, system, case, n, seed + 500, "holdout")
    c0, w0 = time.process_time(), time.perf_counter()
    rep = diagnose_model(fm, [est], [hold])
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    effects = [e["effect"] for e in rep["explanation"]]
    row = {"case": case.name, "seed": seed, "detected": rep["mismatch_detected"] == (case.name != "null"),
           "mismatch_detected": rep["mismatch_detected"], "effects": effects,
           "named": effects == [] if case.name == "null" else bool(effects) and effects[0] in case.named,
           "value": None, "std": None, "truth": None, "within_3sigma": None}
    if case.param is not None and rep["explanation"]:
        p = rep["explanation"][0]["parameters"].get(case.param[0])
        if p is not None:
            row.update(value=p["value"], std=p["std"], truth=case.param[1],
                       within_3sigma=bool(p["std"]) and abs(p["value"] - case.param[1]) <= 3 * p["std"])
    (h,) = rep["fit"]["holdouts"]
    row.update(holdout_rms_nominal=_rms(h["errors_noise_units"], "nominal"),
               holdout_rms_corrected=_rms(h["errors_noise_units"], "corrected"),
               cpu_s=cpu, wall_s=wall)
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--systems", nargs="*", default=None, help="pendulum, aircraft (default both)")
    args = ap.parse_args()
    systems = _systems()
    chosen = ["pendulum"] if args.quick else (args.systems or list(systems))
    seeds = [1] if args.quick else [1, 2]
    rows, totals = [], {}
    for name in chosen:
        system = systems[name]
        fm = load_model(ROOT / system.path)
        cases = [c for c in system.cases if c.name in ("null", "sensor_bias")] if args.quick else system.cases
        n = 200 if args.quick else system.n
        sys_rows = [{"system": name, **run_case(fm, system, c, s, n)} for c in cases for s in seeds]
        rows += sys_rows
        params = [r for r in sys_rows if r["within_3sigma"] is not None]
        totals[name] = {"cases": len(sys_rows), "detected": sum(r["detected"] for r in sys_rows),
                        "named": sum(r["named"] for r in sys_rows),
                        "within_3sigma": f"{sum(r['within_3sigma'] for r in params)}/{len(params)}",
                        "cpu_s": sum(r["cpu_s"] for r in sys_rows)}
    emit({"benchmark": "diagnose_models", "quick": args.quick, "systems": chosen, "seeds": seeds,
          "rows": rows, "totals": totals})


if __name__ == "__main__":
    main()
