"""The model-file holdout verdict in σ of a coloured noise model (core/diagnose/model_report.py).

A holdout predicted by a fitted model cannot beat its sensor noise, so an RMS well below 1 σ of
the estimated noise says the noise model's σ is too large (its AR model took up model error):
the verdict then says to read the noise units instead."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from semidae.core.diagnose.model_report import NOISE_SIGMA_FLOOR, holdout_summary, noise_sigma_errors


def _ar(marginal_units: float, sigma_units: float = 0.01, p: int = 1):
    return SimpleNamespace(p=p, marginal_sigma_units=lambda: marginal_units, sigma_units=sigma_units)


NOM = {"y": {"rms_noise_units": 10.0, "rmse": 0.1}, "w": {"rms_noise_units": 5.0, "rmse": 0.5}}


def test_coloured_channels_in_sigma_of_the_noise_white_ones_in_noise_units():
    cor = {"y": {"rms_noise_units": 2.0, "rmse": 0.02}, "w": {"rms_noise_units": 1.2, "rmse": 0.12}}
    noise = {"y": _ar(2.0), "w": _ar(1.0, 0.1, p=0)}  # y: σ of the noise 0.02; w white
    assert noise_sigma_errors(cor, noise) == {"y": pytest.approx(1.0)}
    out = holdout_summary(NOM, cor, noise)
    assert out["rms_noise_sigma_corrected"] == pytest.approx(((1.0**2 + 1.2**2) / 2) ** 0.5)
    assert "σ of the estimated noise itself, coloured on y)" in out["verdict"] and out["improves"]
    assert "holds model error" not in out["verdict"]
    # white noise models only: nothing added
    assert "rms_noise_sigma_corrected" not in holdout_summary(NOM, cor, {"y": _ar(1.0, p=0)})


def test_below_the_floor_the_noise_model_is_no_yardstick():
    cor = {"y": {"rms_noise_units": 1.0, "rmse": 0.01}}
    out = holdout_summary({"y": NOM["y"]}, cor, {"y": _ar(2.0)})
    assert out["rms_noise_sigma_corrected"] == pytest.approx(0.5) and 0.5 < NOISE_SIGMA_FLOOR
    assert "holds model error: read the noise units" in out["verdict"]


def test_the_robust_figure_is_not_inflated_by_the_recordings_spikes():
    """White N(0, σ²) errors with 3 % spikes of 20 σ: the RMS reads about 3.6 σ, 1.4826 × median
    |e| reads σ within its sampling error (sd ≈ 1.17 σ / √n for Gaussian errors; 4 sd allowed,
    plus the spikes' shift of the median, < 0.04 σ at 3 %)."""
    import numpy as np

    from semidae.core.diagnose.model_diagnosis import _errors, robust_rmse

    rng = np.random.default_rng(5)
    n, sigma = 4000, 0.02
    y = rng.normal(0.0, sigma, n + 1)
    spikes = rng.random(n + 1) < 0.03
    y[spikes] += 20 * sigma * rng.choice([-1.0, 1.0], spikes.sum())
    y[7] = np.nan  # a lost sample is no error
    obj = SimpleNamespace(channels=["y"], recordings=[SimpleNamespace(observed={"y": y})], sigma={"y": sigma})
    (err,) = _errors(obj, [{"y": np.zeros(n + 1)}], [0]).values()
    assert err["samples"] == n and err["rms_noise_units"] > 3.0
    assert abs(err["robust_noise_units"] - 1.0) < 4 * 1.17 / np.sqrt(n) + 0.04, err
    assert err["robust_rmse"] == pytest.approx(robust_rmse(-y[np.isfinite(y)]))
    out = holdout_summary({"y": {"rms_noise_units": 10.0, "rmse": 0.2}}, {"y": err}, None)
    assert out["robust_noise_sigma_corrected"] == pytest.approx(err["robust_noise_units"])
    assert "robust to spikes" in out["verdict"]
    # a bias counts (not centred): errors of 2 σ everywhere read 1.4826 × 2 σ, the scale of a Gaussian's median
    assert robust_rmse(np.full(100, 2.0)) == pytest.approx(2.0 * 1.482602218505602)
