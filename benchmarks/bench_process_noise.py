"""Process noise against coloured sensor noise: the report's cross-sensor test (issue 13, item 4).

Truth with process noise: the paper's vehicle with a random disturbance d(t) added to dV/dt
(a ``correction_V`` slot whose formula, in the time since the first sample, is a random Fourier
series: :data:`N_SINES` sines of frequencies uniform in (0, :data:`F_MAX_HZ`) Hz, random phases,
RMS ``--amplitude`` m/s²: a flat-spectrum force up to 1 Hz, a random walk in V), simulated through
the nonlinear model with white sensor noise (:func:`semidae.core.data.synth.synthesize`); a new
realisation for the holdout. Nulls: the nominal model with AR(1) sensor noise of lag-1
correlation 0.7 and 0.9 on every channel (marginal σ the sensors'), and white noise. Each is
diagnosed with the defaults (``auto``, ``huber``) and a holdout;
``process_noise.detected`` / ``equation`` are counted (the test's level 0.001, Bonferroni over
the six equations: the 99 % binomial bound on n nulls is printed).

Usage: python benchmarks/bench_process_noise.py [--recordings N] [--amplitude A] [--quick]
Prints a table on stderr and one JSON line on stdout.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from _common import emit
from _corrupt import ar1_noise
from bench_diagnose_calibration import binomial_bound

from semidae.core.data.synth import synthesize
from semidae.core.diagnose.api import diagnose
from semidae.core.diagnose.process_noise import LEVEL
from semidae.core.learning.train import SENSOR_SIGMA
from semidae.core.models.description import default_description, parse_description

N_SINES = 60
F_MAX_HZ = 1.0


def disturbed(seed: int, amplitude: float, state: str = "V"):
    """The nominal description with a random disturbance (RMS ``amplitude``, SI/s) added to d``state``/dt."""
    rng = np.random.default_rng(seed)
    f = rng.uniform(0.0, F_MAX_HZ, N_SINES)
    phase = rng.uniform(0.0, 2 * np.pi, N_SINES)
    a = amplitude / np.sqrt(N_SINES / 2)
    parts = [f"{a:.6g}*sin({2 * np.pi * fk:.6g}*s + {pk:.6g})" for fk, pk in zip(f, phase)]
    while len(parts) > 1:  # a balanced sum (the grammar's nesting limit)
        parts = [f"({parts[k]} + {parts[k + 1]})" if k + 1 < len(parts) else parts[k] for k in range(0, len(parts), 2)]
    d = default_description().model_dump(mode="json")
    d["corrections"] = [{"state": state, "inputs": ["tau"]}]
    d["modules"][f"correction_{state}"] = {"kind": "formula", "expression": parts[0], "inputs": ["s"], "params": {}}
    return parse_description(d)


def case(kind: str, seed: int, amplitude: float):
    """(recording, holdout) of a condition: ``process`` or an AR(1) ρ given as text ("0.7", "0.0")."""
    if kind == "process":
        return (synthesize([], seed, description=disturbed(seed + 777, amplitude))[0],
                synthesize([], seed + 100, description=disturbed(seed + 877, amplitude))[0])
    rho = float(kind)
    rng = np.random.default_rng(seed + 31)
    out = []
    for s in (seed, seed + 100):
        rec = synthesize([], s, noise=0.0)[0]
        for c in list(rec.columns):
            if c in SENSOR_SIGMA:
                rec.columns[c] = rec.columns[c] + SENSOR_SIGMA[c] * ar1_noise(len(rec.columns[c]), rho, rng)
        out.append(rec)
    return tuple(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--recordings", type=int, default=None, help="per condition (default 10; quick 2)")
    ap.add_argument("--amplitude", type=float, default=0.1, help="RMS of the disturbance in dV/dt, m/s^2")
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args(argv)
    n = a.recordings or (2 if a.quick else 10)
    t0 = time.perf_counter()
    rows = []
    for kind in ("process", "0.7", "0.9", "0.0"):
        hits, eqs, z, cpu, named, det = 0, [], [], [], [], 0
        for k in range(n):
            rec, hold = case(kind, 200 + k, a.amplitude)
            c0 = time.process_time()
            rep = diagnose([rec], [hold])
            cpu.append(time.process_time() - c0)
            pn = rep["process_noise"]
            hits += bool(pn["detected"])
            det += bool(rep["mismatch_detected"])
            eqs.append(pn["equation"])
            z.append(max((v["Z"] for v in pn["equations"].values()), default=None))
            named.append([e["effect"] for e in rep["explanation"]])
        row = {"condition": "process noise in dV/dt" if kind == "process" else f"AR(1) sensor noise rho {kind}",
               "recordings": n, "process_noise_reported": hits, "equations": eqs, "max_Z": z,
               "mismatch_detected": det, "named": named, "cpu_s_median": float(np.median(cpu))}
        if kind != "process":
            row["bound_99"] = binomial_bound(n, LEVEL)
        rows.append(row)
        print(f"{row['condition']:34s} process noise reported {hits}/{n} in {sorted(set(e for e in eqs if e))}  "
              f"mismatch detected {det}/{n}  max Z {[round(v, 1) for v in z if v is not None]}", file=sys.stderr, flush=True)
    emit({"benchmark": "process_noise", "issue": 13, "amplitude_mps2": a.amplitude, "level": LEVEL,
          "summary": {r["condition"]: f"{r['process_noise_reported']}/{r['recordings']}" for r in rows},
          "rows": rows, "wall_s": time.perf_counter() - t0})
    return 0


if __name__ == "__main__":
    sys.exit(main())
