"""A sensor that starts reading off in the middle of a record (a knocked mount, a drifted
reference): ``sensor_bias:y`` from an onset, on tests/support/heater.toml (a thermal RC, 10 s
samples, one temperature sensor of σ 0.05 K).

Before: the sensor bias had no onset. A bias of 1 K (20 σ) from sample 160 of 400 came out as a
network of T that did not carry over to the holdout (15.6 → 16 noise units); with the onset but
the screening's 12-point onset grid, a 0.3 K step under AR(1) noise lost its ranking to constant
changes from the nearest grid onset (30 samples off) and a formula of sines was selected, because
the noise model fitted to the nominal residual took the step for colour. Now the bias's onset is
scanned on every sample (its column from an onset is its column from the start with the earlier
rows zeroed: ``model_fit.sample_onset_profiles``, Bonferroni over every onset scanned), and the
hypotheses' columns at their best onsets are removed before the noise model is fitted
(``model_noise.noise_of``).
"""

from __future__ import annotations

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
ONSET = 160  # the sample from which the sensor reads off
RHO = 0.7  # lag-1 correlation of the sensor noise


@pytest.fixture(scope="module")
def heater(built):
    return built.model_file(SUPPORT / "heater.toml")


def _faulty(fm, seed: int, name: str, bias: float, channel: str = "y_K", n: int = N, onset: int = ONSET,
            every: dict | None = None):
    """The nominal model's outputs read with AR(1) noise (the declared σ as marginal σ), ``bias``
    added to ``channel`` from sample ``onset``, 2 % spikes of 10 σ and 6 % lost samples; ``every``
    {column: k}: a slow sensor read on every k-th row only."""
    rec = recording(fm.spec, fm, random_steps(fm, n, seed, hold=30), seed, name, noise=0.0)
    rng = np.random.default_rng(seed + 50)
    for c in fm.sigma:
        y = rec.columns[c]
        sg = fm.sigma[c]
        y += sg * ar1_noise(len(y), RHO, rng)
        if c == channel:
            y[onset:] += bias
        spikes = rng.random(len(y)) < 0.02
        y[spikes] += rng.choice([-1.0, 1.0], spikes.sum()) * 10 * sg
        y[rng.random(len(y)) < 0.06] = np.nan
        if every and c in every:
            y[np.arange(len(y)) % every[c] != 0] = np.nan
    return rec


def test_a_sensor_that_reads_off_from_mid_record_is_named_with_its_onset(heater):
    bias = 0.3  # 6 σ of the sensor
    rep = diagnose_model(heater, [_faulty(heater, 1, "est", bias)], [_faulty(heater, 2, "hold", bias)])
    assert rep["mismatch_detected"]
    assert [e["effect"] for e in rep["explanation"]] == ["sensor_bias:y"], rep["selection_path"][:12]
    p = rep["explanation"][0]["parameters"]
    assert abs(p["bias_y"]["value"] - bias) < 3 * p["bias_y"]["std"], p
    t_on = ONSET * heater.setup.dt_s
    assert abs(p["onset_s"]["value"] - t_on) <= heater.setup.dt_s, p  # within one sample
    summary = rep["fit"]["holdout_summary"]
    assert summary["improves"] and summary["robust_noise_sigma_corrected"] < 1.5, summary


def test_a_step_on_one_of_two_sensors_is_ranked_by_its_plain_gain(built):
    """A greenhouse (tests/support/greenhouse.toml: air temperature and humidity, the humidity
    read every 4th row), its thermometer 0.3 K (6 σ) high from 60 % of the record, under AR(1)
    noise. The whitened score test gives the step a small gain (the noise model of the nominal
    residual takes the step for colour), while the constants are ranked by their short fits' plain
    χ² reductions: the bias ranked sixth and was never fitted, and a network of Ta and its formula
    ran for more than 400 s. Ranked by its plain score gain (as large as its fit's), it is named."""
    fm = built.model_file(SUPPORT / "greenhouse.toml")
    n, onset = 1000, 600
    kw = dict(channel="T_air_degC", n=n, onset=onset, every={"H_air_gpm3": 4})
    rep = diagnose_model(fm, [_faulty(fm, 11, "est", 0.3, **kw)], [_faulty(fm, 12, "hold", 0.3, **kw)])
    assert [e["effect"] for e in rep["explanation"]] == ["sensor_bias:T_air"], rep["selection_path"][:12]
    p = rep["explanation"][0]["parameters"]
    assert abs(p["bias_T_air"]["value"] - 0.3) < 3 * p["bias_T_air"]["std"], p
    # within one sample of the truth, or on the lost samples just before it (indistinguishable)
    assert onset * fm.setup.dt_s - p["onset_s"]["value"] <= 3 * fm.setup.dt_s, p
    assert p["onset_s"]["value"] - onset * fm.setup.dt_s <= fm.setup.dt_s, p


def test_no_alarm_on_the_same_sensor_without_the_fault(heater):
    """Every onset of the bias is scanned (about 400): the score test's Bonferroni factor counts
    them, so the nulls stay quiet (6/6 seeds here before this test was written)."""
    rep = diagnose_model(heater, [_faulty(heater, 3, "est", 0.0)], [_faulty(heater, 4, "hold", 0.0)])
    assert not rep["mismatch_detected"], rep["test"]


def test_the_masked_column_is_the_onset_files_column(heater):
    """The one-pass scan's premise: the bias's Jacobian column from an onset (RTRL through the
    file edited with the onset) equals its column from the start with the rows before the onset
    zeroed."""
    from semidae.core.diagnose import hypotheses as hy
    from semidae.core.diagnose.model_fit import Setting, _augmented_columns, fit_terms, row_times
    from semidae.core.learning.train import recorded_from

    recs = [recorded_from(_faulty(heater, 5, "est", 0.3), ["y_K"], heater.model)]
    setting = Setting(heater.spec, recs, {"y_K": float(heater.sigma["y_K"])})
    nominal = fit_terms(setting, [])
    h = hy.sensor_bias(heater.spec, "y")
    t_on = 1234.0
    _, _, start, obj, _ = _augmented_columns(setting, nominal, [h], None)
    _, _, onset, _, _ = _augmented_columns(setting, nominal, [h], t_on)
    t = row_times(obj, len(start[h.id]))
    masked = np.where((t >= t_on)[:, None], start[h.id], 0.0)
    assert np.abs(onset[h.id]).max() > 0
    np.testing.assert_allclose(onset[h.id], masked, rtol=1e-9, atol=1e-12 * np.abs(masked).max())
