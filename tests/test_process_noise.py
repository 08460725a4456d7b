"""The report says when the residual left looks like process noise (issue 13, item 4).

:mod:`semidae.core.diagnose.process_noise`: a disturbance estimated from the other sensors predicts
each sensor's residual through the model's dynamics under process noise, and not under sensor
noise of any colour. Truth: a random disturbance in dV/dt simulated through the nonlinear model
(``benchmarks/bench_process_noise.py``, which counts over 10 seeds per condition); null: AR(1)
sensor noise of lag-1 correlation 0.9 on every channel.
"""

import sys
from pathlib import Path

import numpy as np
import pytest

from semidae.core.diagnose.api import diagnose
from semidae.core.diagnose.process_noise import _ml_q

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from bench_process_noise import case  # noqa: E402


def test_the_disturbance_variance_is_found_by_maximum_likelihood():
    """r = G w + ε, w ~ N(0, q I) with q = 0.04, ε ~ N(0, 1), K = 2000 rows, m = 80: q̂ within the
    likelihood's resolution. The Fisher information of ln q is ½ Σ (qλ/(1 + qλ))² (≈ m/2 = 40
    when qλ ≫ 1), so sd(ln q̂) ≈ 0.16; 4 sd allowed. And q̂ ≈ 0 (a gain below the χ²₁ 0.1 %
    point, 10.8) on pure noise."""
    rng = np.random.default_rng(3)
    K, m, q = 2000, 80, 0.04
    G = rng.standard_normal((K, m)) * 2.0
    r = G @ (np.sqrt(q) * rng.standard_normal(m)) + rng.standard_normal(K)
    q_hat, gain = _ml_q(G, r)
    lam = np.linalg.eigvalsh(G.T @ G)
    sd = 1.0 / np.sqrt(0.5 * np.sum((q * lam / (1 + q * lam)) ** 2))
    assert abs(np.log(q_hat / q)) < 4 * sd, (q_hat, sd)
    assert gain > 100
    _, gain0 = _ml_q(G, rng.standard_normal(K))
    assert gain0 < 10.8


@pytest.mark.slow  # two diagnoses with holdouts: ~12 s
def test_process_noise_in_the_speed_equation_is_reported_and_coloured_sensor_noise_is_not(tmp_path):
    from semidae.core.diagnose.report import write_outputs

    rec, hold = case("process", 201, 0.1)
    rep = diagnose([rec], [hold])
    pn = rep["process_noise"]
    assert pn["detected"] and pn["equation"] == "V", pn
    assert "process noise entering the V equation" in pn["verdict"]
    write_outputs(rep, tmp_path / "out", [hold.name])
    page = (tmp_path / "out" / "report.html").read_text()
    assert "Process noise?" in page and "process noise entering the V equation" in page

    rec, hold = case("0.9", 201, 0.1)
    rep = diagnose([rec], [hold])
    assert not rep["process_noise"]["detected"], rep["process_noise"]
