"""The diagnosis on recordings of the independent simulator of benchmarks/bench_diagnose_foreign.py.

That simulator shares no model code with core (NumPy right-hand side, scipy DOP853, γ on its path
with β in closed form), so these tests check the diagnosis on data it has not generated itself:

- the simulator flies the nominal model as core does (else every other check here is void);
- a nominal flight (initial state off by ~2 σ, noise at SPEC.md's levels) raises no alarm;
- a 3 % lift loss and a 5 % drag rise are detected, named first, their size recovered.

Tolerances come from the noise model, see each test.
"""

import importlib.util
import sys
from pathlib import Path

import pytest

#: subprocesses, servers and whole benchmark scripts: outside the quick loop (pytest -m 'not slow')
pytestmark = pytest.mark.slow

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_diagnose_foreign.py"
STEPS = 250


@pytest.fixture(scope="module")
def foreign():
    spec = importlib.util.spec_from_file_location("bench_diagnose_foreign", BENCH)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses resolve their module while the file executes
    spec.loader.exec_module(mod)
    return mod


def _case(mod, name):
    return next(c for c in mod.CASES if c.name == name)


def test_simulator_reproduces_the_nominal_model(foreign):
    # both integrate to ~1e-10 relative (DOP853 rtol 1e-10; Radau IIA order 5 at h = 0.2 s); a
    # physics term written differently would differ at the size of the effects studied (>= 0.1 σ)
    r = foreign.check_nominal(steps=100)
    worst = max(r["max_abs_diff_noise_units"].values())
    assert worst < 1e-5, r["max_abs_diff_noise_units"]


def test_simulator_does_not_import_the_model_code():
    import ast

    tree = ast.parse(BENCH.read_text())
    forbidden = ("semidae.core.models.reentry", "semidae.core.flayer", "semidae.core.data.synth", "semidae.core.kernels")
    for node in ast.walk(tree):
        names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
            [node.module or ""] if isinstance(node, ast.ImportFrom) else []
        for n in names:
            assert not n.startswith(forbidden), n


# Holdout bound for a model of the right form: its prediction error against the noise-free truth is
# the estimation error of its few parameters (5 initial states on the holdout, 0–3 effect parameters
# from training), RMS ≈ √(p / n) ≈ √(8 / 251) ≈ 0.18 σ per channel at worst; 0.3 σ leaves margin.
HOLDOUT_RIGHT_MODEL = 0.3


def test_nominal_flight_raises_no_alarm(foreign, tmp_path):
    row = foreign.run_case(_case(foreign, "null_a"), tmp_path, STEPS)
    assert row["detected"] is False, row["test"]
    assert row["explanation"] == []
    assert row["holdout_rms_nominal"] <= HOLDOUT_RIGHT_MODEL


@pytest.mark.parametrize("name, effect", [("lift_scale_0.97", "lift_coefficient"),
                                          ("drag_scale_1.05", "drag_coefficient")])
def test_clear_coefficient_change_is_detected_named_and_sized(foreign, tmp_path, name, effect):
    row = foreign.run_case(_case(foreign, name), tmp_path, STEPS)
    assert row["detected"] is True, row["test"]
    assert row["explanation"][0].split(":")[0] == effect, row["explanation"]
    assert len(row["explanation"]) == 1, row["explanation"]  # the truth is in the library: nothing else
    fitted = row["params"][row["explanation"][0]]
    for k, v in foreign.TRUE_PARAMS[name].items():  # C_L × 0.97; C_D0 and k_D × 1.05
        value, std = fitted[k]
        assert abs(value - v) <= 4 * std, (k, value, std, v)  # 4 Fisher standard deviations
    assert row["holdout_rms_nominal"] > 3.0  # the effect is visible on the holdout
    assert row["holdout_rms_corrected"] <= HOLDOUT_RIGHT_MODEL


def test_a_density_profile_outside_the_library_gets_a_neural_density(foreign, tmp_path):
    """The truth flies the US76 atmosphere, which no library law is: the diagnosis must put the
    missing shape where it is, a neural ρ(H) in the density slot (not patches on C_L, C_D or a
    constant aero scale), and predict the holdout far better than the nominal model. Bound: a
    right-form model of ~30 fitted parameters on 251 samples errs by ≈ √(30/251) ≈ 0.35 σ."""
    row = foreign.run_case(_case(foreign, "atmosphere_us76"), tmp_path, STEPS)
    assert row["detected"] is True, row["test"]
    # the neural ρ(H), or the formula it became when that predicts the holdout no worse
    assert row["explanation"] in (["atmosphere_density:neural"], ["atmosphere_density:formula"]), row["explanation"]
    assert row["holdout_rms_nominal"] > 3.0
    assert row["holdout_rms_corrected"] <= 0.5
