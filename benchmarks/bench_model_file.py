"""Issue 11, model files: a model file compiles and simulates at the cost of the same model
written with the Python API.

Two systems, each both ways: the Cascaded Tanks Torricelli model with a law + RBF slot (2 states,
tests/support/torricelli.toml against semidae.core.models.test_problems.torricelli_tanks) and the reentry vehicle (6 states + 1 algebraic, core/models/reentry.toml against
semidae.core.models.reentry.build_reentry). Timed: building the model object (parsing the file
vs running the Python builder), and simulating B trajectories of N steps with the compiled loop
(kernels and libraries warm: the first call of each is excluded). Reported: the median CPU time
per step of each and their ratio (file / API; 1 means the same cost), and the largest relative
difference of the trajectories.

Prints one JSON object. Interleaved rounds (file, API, file, ...), CPU time of this process per
run (less sensitive than wall time to the other jobs of a shared machine), median over rounds.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from _common import ROOT, emit, machine, median_time

from semidae.core.data.signals import make_signal
from semidae.core.flayer.simulate import simulate
from semidae.core.models.model_builder import BUILTIN, load_model
from semidae.core.models.reentry import PAPER_BETA0_DEG, build_reentry, initial_state_si
from semidae.core.models.test_problems import torricelli_tanks


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    B, N, rounds = (4, 100, 3) if args.quick else (32, 400, 9)
    tanks_file = ROOT / "tests" / "support" / "torricelli.toml"
    alpha = np.radians(np.stack([make_signal("steps", N, seed=s, low_deg=38, high_deg=65, hold_min_s=1,
                                             hold_max_s=5, dt_s=0.2) for s in range(B)]))
    rng = np.random.default_rng(0)
    pump = np.repeat(rng.uniform(2, 8, (B, N // 10 + 1)), 10, axis=1)[:, :N + 1]
    reentry_laws_only = "\n".join(line for line in BUILTIN["reentry"].read_text().splitlines()
                                   if not line.startswith("neural ="))
    systems = {
        "cascaded_tanks": dict(file=lambda: load_model(tanks_file).model, api=torricelli_tanks,
                               run=lambda m: simulate(m, pump[:, :, None], [5.0, 4.0], h=4.0)),
        # the shipped file's lift and drag slots carry (zero) MLP corrections for training; the
        # Python model has plain laws there, so the file is compared without them
        "reentry": dict(file=lambda: load_model(reentry_laws_only, "toml").model, api=build_reentry,
                        run=lambda m: simulate(m, alpha[:, :, None], initial_state_si(), t0=419.0, h=0.2,
                                               z0_guess=np.radians([[PAPER_BETA0_DEG]]))),
    }
    out = {"benchmark": "model_file_vs_python_api", "quick": args.quick, "B": B, "N": N, "systems": {},
           "machine": machine()}
    for name, s in systems.items():
        t = time.perf_counter()
        mf = s["file"]()
        first_file = s["run"](mf)  # kernels generated and compiled here (not timed per step)
        setup_file = time.perf_counter() - t
        t = time.perf_counter()
        ma = s["api"]()
        first_api = s["run"](ma)
        setup_api = time.perf_counter() - t
        per_step = {"file": [], "api": []}
        for _ in range(rounds):
            for key, m in (("file", mf), ("api", ma)):
                cpu: list = []
                median_time(lambda: s["run"](m), 1, cpu)
                per_step[key].append(cpu[0] / N)
        med = {k: float(np.median(v)) for k, v in per_step.items()}
        out["systems"][name] = {
            "states": mf.n_y, "algebraic": mf.n_z,
            "cpu_per_step_s": med, "per_step_ratio_file_over_api": med["file"] / med["api"],
            "build_and_first_run_s": {"file": setup_file, "api": setup_api},
            "backend": first_file.counters.get("backend", "numpy"),
            "max_relative_difference_y": float(np.max(np.abs(first_file.y - first_api.y)
                                                      / np.maximum(np.abs(first_api.y), 1e-300)))}
    emit(out)


if __name__ == "__main__":
    main()
