"""The model-file diagnosis says when what it leaves looks like process noise (issue 13, item 4):
the vehicle's cross-sensor test (core/diagnose/process_noise.py: cross_sensor_test) through the
model file's per-step linearisation (model_noise.process_noise_of).

tests/support/cart_sensors.toml: a cart on a spring and damper, position and velocity measured.
The truth adds a random force d to v' (N(0, 20²) N, held 5 samples of 0.02 s: process noise, not
a term a model could hold); the null has AR(1) ρ = 0.7 noise on both sensors and no disturbance.
Sensor noise is independent between the sensors, so the velocity's residual is not predicted by
a disturbance estimated from the position's; a disturbance in v' moves both in the proportions of
the dynamics. At level 0.001 (Bonferroni over the one open equation; x' = v is exact) the effect
gives Z ≈ 11 on seeds 1 and 2, the null Z 0.5 and 1.0.
"""

import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from semidae.core.data.model_truth import random_steps, recording
from semidae.core.diagnose.model_diagnosis import diagnose_model
from semidae.core.diagnose.report import render_html
from semidae.core.models.model_file import validate_model_file

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from _corrupt import ar1_noise  # noqa: E402

FILE = Path(__file__).parent / "support" / "cart_sensors.toml"
N = 500


@pytest.fixture(scope="module")
def cart(built):
    return built.model_file(FILE)


@pytest.fixture(scope="module")
def gusty():
    """The truth: cart_sensors.toml with a force d (a control the file does not know) added to v'."""
    doc = tomllib.loads(FILE.read_text())
    doc["states"]["v"]["derivative"] = "(F + d - k*x - c*v)/m"
    doc["controls"]["d"] = {"unit": "N", "description": "random disturbance", "range": [-1000.0, 1000.0]}
    return validate_model_file(doc)


def _recording(cart, truth, seed: int, force_sd_N: float, rho: float):
    u = random_steps(cart, N, seed, hold=25)
    d = np.repeat(np.random.default_rng(seed).normal(0.0, force_sd_N, N // 5 + 1), 5)[: N + 1]
    rec = recording(truth, cart, np.column_stack([u, d]), seed, f"r{seed}", noise=0.0)
    for c, s in cart.sigma.items():
        rec.columns[c] = rec.columns[c] + s * ar1_noise(N + 1, rho, np.random.default_rng(seed + 11 + len(c)))
    return rec


def test_a_random_force_in_one_equation_is_reported_as_process_noise(cart, gusty):
    rep = diagnose_model(cart, [_recording(cart, gusty, 1, 20.0, 0.0)], [_recording(cart, gusty, 51, 20.0, 0.0)])
    pn = rep["process_noise"]
    assert pn["detected"] is True and pn["equation"] == "v", pn
    assert pn["equations"]["v"]["p_bonferroni"] < pn["level"]
    assert len(pn["equations"]["v"]["channels"]) == 2  # both sensors enter the combination
    assert "process noise entering the v equation" in pn["verdict"]
    assert "Process noise?" in render_html(rep)


def test_coloured_sensor_noise_is_not_process_noise(cart, gusty):
    rep = diagnose_model(cart, [_recording(cart, gusty, 1, 0.0, 0.7)], [_recording(cart, gusty, 51, 0.0, 0.7)])
    pn = rep["process_noise"]
    assert pn["detected"] is False and pn["equation"] is None, pn
    assert pn["equations"]["v"]["p_bonferroni"] > pn["level"]
    assert rep["mismatch_detected"] is False
