"""A delay's σ under coloured noise (``model_fit.profiled_std``).

A delay is profiled, not differentiated: its σ comes from the curvature of its χ² profile, which
assumes white residuals (the onset's had the same defect: ``test_diagnose_onset_sigma.py``). A
delay moves a response by its slope; for a response slow against the sample time that is a slow
column, and under AR(1) noise of lag-1 ρ the white σ is too small by up to √((1 + ρ)/(1 − ρ))
(2.4 at ρ = 0.7; Morelli & Klein, *Aircraft System Identification*, §6.6).
Here: tests/support/heater.toml (a thermal RC, 10 s samples, time constant C/h = 1000 s), the
heater's power applied 3 samples (30 s) late, the sensor noise AR(1) with ρ = 0.7.
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from semidae.core.data.model_truth import random_steps, recording
from semidae.core.diagnose import hypotheses as hy
from semidae.core.diagnose.model_diagnosis import diagnose_model
from semidae.core.diagnose.model_fit import Setting, Term, _sensor_delay_column, fit_terms, profiled_std, recorded_residual
from semidae.core.learning.train import recorded_from

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from _corrupt import ar1_noise  # noqa: E402

SUPPORT = Path(__file__).parent / "support"
RHO = 0.7
DELAY_S = 30.0


@pytest.fixture(scope="module")
def heater(built):
    return built.model_file(SUPPORT / "heater.toml")


def _late_power(fm, seed: int, name: str):
    """The heater driven by u(t − 30 s) while the log holds u(t); AR(1) sensor noise of the file's σ."""
    u = random_steps(fm, 400, seed, hold=30)
    t = fm.setup.dt_s * np.arange(len(u))
    late = u.copy()
    late[:, 0] = np.interp(t - DELAY_S, t, u[:, 0])  # 3 whole samples: the zero-order hold exactly
    rec = recording(fm.spec, fm, late, seed, name, noise=0.0)
    rec.columns["P_W"] = u[:, 0]
    rng = np.random.default_rng(seed + 70)
    for c, sg in fm.sigma.items():
        rec.columns[c] = rec.columns[c] + sg * ar1_noise(len(rec.columns[c]), RHO, rng)
    return rec


@pytest.mark.slow
@pytest.mark.parametrize("seed", [5, 21])
def test_a_control_delay_sigma_under_ar1_noise_is_the_coloured_one(heater, seed):
    rep = diagnose_model(heater, [_late_power(heater, seed, "est")], [_late_power(heater, seed + 1, "hold")])
    assert [e["effect"] for e in rep["explanation"]] == ["control_delay:P"], rep["selection_path"][:12]
    delay = rep["explanation"][0]["parameters"]["delay_s"]
    final = rep["_internal"]["final"]
    white = final.profile["std_white_s"]
    assert white and delay["std"], (white, delay)
    # a column constant over the record would give √((1 + ρ)/(1 − ρ)) = 2.38; the delay's decays
    # with the heater's time constant (100 samples) after each step (every 30), so near it;
    # below 1.3 the correction is missing (without it the factor is 1)
    factor = delay["std"] / white
    assert 1.3 < factor < 1.1 * np.sqrt((1 + RHO) / (1 - RHO)), (factor, delay, white)
    assert abs(delay["value"] - DELAY_S) <= 3 * delay["std"], delay
    # a fit whose profile is another term's (a joint fit, a refit) gives the linearised σ: the
    # Fisher σ of the same column, the profile's curvature to first order
    untagged = replace(final, profile={k: v for k, v in final.profile.items() if k != "term"})
    assert profiled_std(untagged, final.terms[-1]) == pytest.approx(delay["std"], rel=0.1)


def test_a_sensor_delays_column_is_the_derivative_of_the_recorded_side_residual(heater):
    """The sensor delay's column (−h′(t − d)/σ, the model's side) is the central difference, half a
    sample either side, of the residual (h(t − d) − y)/σ its χ² is taken on (``recorded_residual``),
    on every row, lost samples included, θ held."""
    rec = recording(heater.spec, heater, random_steps(heater, 200, 3, hold=20), 3, "late", noise=1.0)
    rec.columns["y_K"][[17, 18, 90]] = np.nan
    recs = [recorded_from(rec, ["y_K"], heater.model)]
    dt = heater.setup.dt_s
    setting = Setting(heater.spec, recs, {"y_K": float(heater.sigma["y_K"])})
    hyp = next(x for x in hy.library(heater.spec, dt) if x.id == "sensor_delay:y")
    d = 1.3 * dt
    f = fit_terms(setting, [Term(hyp, delay_s=d)])
    col = _sensor_delay_column(f, f.terms[0], dt)
    shifted = [recorded_residual(replace(f, terms=[Term(hyp, delay_s=d + s)], _recorded_chi2=None))
               for s in (-0.5 * dt, 0.5 * dt)]
    expected = (shifted[1] - shifted[0]) / dt
    assert col.shape == f.r.shape and np.all(col[f.n_data:] == 0.0)
    np.testing.assert_allclose(col[:f.n_data], expected, rtol=0, atol=1e-9 * np.abs(expected).max())
    assert np.all(col[[17, 18, 90]] == 0.0) and np.abs(expected).max() > 0
