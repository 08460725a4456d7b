"""The model-file diagnosis on coloured noise and spikes (issue 13): the vehicle's noise models.

A null recording of tests/support/heater.toml (the file is the truth) with AR(1) sensor noise of
lag-1 correlation 0.7: the white-noise-only pipeline alarms (its whiteness test sees the colour
as structure), ``noise_model="auto"`` fits an AR(1) noise model, tests the whitened
residual and says "no significant mismatch" (``auto`` is the default, as for the vehicle). Spikes are found, listed with their size, and
raise no alarm. The false-alarm rate over 50 nulls per condition is
benchmarks/bench_diagnose_model_calibration.py's.
"""

import sys
from pathlib import Path

import numpy as np
import pytest

from semidae.core.data.model_truth import random_steps, recording
from semidae.core.diagnose.model_diagnosis import diagnose_model

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from _corrupt import ar1_noise  # noqa: E402

SUPPORT = Path(__file__).parent / "support"
N = 400


@pytest.fixture(scope="module")
def heater(built):
    return built.model_file(SUPPORT / "heater.toml")


def _null(fm, seed: int, rho: float = 0.0):
    u = random_steps(fm, N, 1, hold=30)
    rec = recording(fm.spec, fm, u, seed, "null", noise=0.0)
    rec.columns["y_K"] = rec.columns["y_K"] + fm.sigma["y_K"] * ar1_noise(N + 1, rho, np.random.default_rng(seed))
    return rec


@pytest.mark.slow  # two full diagnoses with the AR order search: ~7 s
def test_coloured_noise_null_does_not_alarm_where_white_only_does(heater):
    rec = _null(heater, 502, rho=0.7)
    white = diagnose_model(heater, [rec], noise_model="white", robust="none")
    assert white["mismatch_detected"] is True  # the colour taken for structure
    rep = diagnose_model(heater, [rec], noise_model="auto")
    assert rep["mismatch_detected"] is False, rep["test"]
    assert rep["explanation"] == []
    ch = rep["noise"]["channels"]["y_K"]
    assert rep["noise"]["model"] == "auto" and ch["order"] >= 1
    # lag-1 correlation of the fitted model: 0.7 within 4 standard errors √((1 − ρ²)/n) of AR(1)
    assert abs(ch["lag1_correlation"] - 0.7) < 4 * np.sqrt((1 - 0.7**2) / N)
    # σ of the noise, K: the declared 0.05 within 4 standard errors of a variance estimate
    # from n samples of AR(1) noise (relative sd √((1 + ρ²)/(1 − ρ²) / (2n)))
    assert abs(ch["sigma"] / 0.05 - 1) < 4 * np.sqrt((1 + 0.49) / (1 - 0.49) / (2 * N))
    assert ch["bandwidth_hz"] < 0.5 / 10.0  # below Nyquist: the spectrum is not flat
    assert rep["test"]["whiteness"]["statistic"] < rep["test"]["whiteness"]["threshold"]


def test_calibrated_constant_sigma_corrected_for_coloured_residuals(heater):
    """h calibrated on a ρ = 0.7 null: with ``auto`` its σ is the output-error correction for the
    AR(1) residual (HypFit.std). A slow column's least-squares variance under AR(1) noise is
    (1 + ρ)/(1 − ρ) times the white one in the limit of a constant column: 2.38× in σ at ρ = 0.7,
    2.77× at ρ̂ four standard errors above; h's column (the response to the heater's steps, held
    30 samples) is slower than the noise but not constant, so the ratio is below that (2.04–2.70
    over the 20 recordings of ``bench_diagnose_model_calibration.py --coverage``, RMS z 0.91 with
    the correction against 2.02 without). Bounds: (1.6, 2.8)."""
    rec = _null(heater, 502, rho=0.7)
    auto = diagnose_model(heater, [rec], noise_model="auto", calibrate=("h",))
    white = diagnose_model(heater, [rec], noise_model="white", calibrate=("h",))
    sa, sw = auto["fit"]["calibrated_std"]["h"], white["fit"]["calibrated_std"]["h"]
    assert 1.6 < sa / sw < 2.8, (sa, sw)
    assert auto["fit"]["calibrated"]["h"] == pytest.approx(white["fit"]["calibrated"]["h"], abs=2 * sw)


def test_spikes_are_listed_with_their_size_and_raise_no_alarm(heater):
    rec = _null(heater, 503)
    rows = [40, 155, 222, 283]  # in the first three quarters (the last is the holdout), off the switches
    signs = [1.0, -1.0, 1.0, -1.0]
    for k, s in zip(rows, signs):
        rec.columns["y_K"][k] += s * 20 * heater.sigma["y_K"]
    rep = diagnose_model(heater, [rec], noise_model="auto")
    assert rep["mismatch_detected"] is False, rep["test"]
    listed = {o["row"]: o for o in rep["noise"]["outliers"]}
    assert sorted(listed) == rows
    for k, s in zip(rows, signs):
        # size in σ of the noise: 20 σ, less the deviation's own noise (a few σ at most)
        assert abs(abs(listed[k]["size_sigma"]) - 20) < 4 and np.sign(listed[k]["size_sigma"]) == s
        # Huber: k / |z|, k = 2; the score z is the deviation from the neighbours' median over its
        # robust scale (≈ 1.2 σ: the median of four noisy neighbours is noisy itself), so |z| > 8
        assert listed[k]["weight"] == pytest.approx(2 / listed[k]["score"]) and listed[k]["score"] > 8
    with pytest.raises(ValueError, match="noise_model"):
        diagnose_model(heater, [rec], noise_model="pink")
