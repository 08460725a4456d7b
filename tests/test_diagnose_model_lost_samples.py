"""The model-file diagnosis on recordings with lost samples (issue 13, item 1, for any model).

tests/support/motor.toml is a DC motor (current i and speed w measured); the truth doubles the
viscous friction b. Before, a recording with empty cells crashed the diagnosis (its rows were the
present samples while the screening read them on the time grid), and once it ran, a sensor delay
interpolated the recorded series through the gaps (a NaN spreads to its neighbours), so the
delayed hypothesis was judged on ~10 % fewer samples and its χ² looked better: a half-sample
``sensor_delay`` and a torque-constant change were named beside b. Now the fits keep every row on
the grid with weight zero at a lost sample (``Objective.missing = "zero"``), the delay keeps the
recorded rows, and the recording with 10 % of its cells lost names what the complete one names.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from semidae.core.data.model_truth import random_steps, recording
from semidae.core.diagnose.hypotheses import delayed, library
from semidae.core.diagnose.model_diagnosis import diagnose_model
from semidae.core.learning.train import Objective, recorded_from
from semidae.core.models import model_edit as me

SUPPORT = Path(__file__).parent / "support"
N = 599
B_TRUE = 0.004  # N·m·s, twice the file's


@pytest.fixture(scope="module")
def motor(built):
    return built.model_file(SUPPORT / "motor.toml")


def _recording(fm, seed: int, name: str, lost: float, b: float = B_TRUE):
    truth = me.set_constants(fm.spec, {"b": b})
    rec = recording(truth, fm, random_steps(fm, N, seed, hold=40), seed, name)
    rng = np.random.default_rng(seed + 100)
    for c in ("i_meas_A", "w_meas_radps"):
        x = rec.columns[c].copy()
        x[rng.random(len(x)) < lost] = np.nan
        rec.columns[c] = x
    return rec


def test_rows_on_the_grid_give_the_same_fit_as_rows_dropped(motor):
    """``missing="zero"`` keeps a row per sample (residual and Jacobian 0 where lost): the same
    χ², JᵀJ, Jᵀr and errors as leaving the rows out, to rounding."""
    rec = recorded_from(_recording(motor, 3, "r", 0.1), model=motor.model)
    sel = motor.model.select(constants=["b", "K"])
    kw = dict(sigma=motor.sigma, initial_states=motor.estimated, initial_prior_sigma=motor.prior_sigma)
    drop = Objective(motor.model, motor.setup, sel, [rec], **kw)
    zero = Objective(motor.model, motor.setup, sel, [rec], missing="zero", **kw)
    th = drop.initial_theta()
    rd, Jd = drop.residuals(th, jacobian=True)
    rz, Jz = zero.residuals(th, jacobian=True)
    assert zero.data_rows() == 2 * (N + 1) and drop.data_rows() == sum(np.isfinite(rec.observed[c]).sum()
                                                                        for c in rec.observed)
    assert len(rz) == len(rd) + zero.data_rows() - drop.data_rows()
    assert rz @ rz == pytest.approx(rd @ rd, rel=1e-12)
    np.testing.assert_allclose(Jz.T @ Jz, Jd.T @ Jd, rtol=1e-12)
    np.testing.assert_allclose(Jz.T @ rz, Jd.T @ rd, rtol=1e-12)
    for c, e in drop.errors(th, rd).items():
        assert zero.errors(th, rz)[c]["rmse"] == pytest.approx(e["rmse"], rel=1e-12)
        assert zero.errors(th)[c]["rmse"] == pytest.approx(e["rmse"], rel=1e-12)


def test_a_sensor_delay_keeps_the_recorded_rows(motor):
    rec = recorded_from(_recording(motor, 4, "r", 0.1), model=motor.model)
    hyp = next(h for h in library(motor.spec, motor.setup.dt_s) if h.id == "sensor_delay:w_meas")
    x = rec.observed["w_meas_radps"]
    for d in (0.25, 0.5, 2.0):
        y = delayed(rec, hyp, d * motor.setup.dt_s, motor.model).observed["w_meas_radps"]
        np.testing.assert_array_equal(np.isfinite(y), np.isfinite(x))
    # between present samples the reading is the linear interpolation of the present ones
    k = next(k for k in range(1, N - 2) if np.isfinite(x[k - 1:k + 2]).all())
    y = delayed(rec, hyp, 0.5 * motor.setup.dt_s, motor.model).observed["w_meas_radps"]
    assert y[k] == pytest.approx(0.5 * (x[k] + x[k + 1]), rel=1e-12)


def test_lost_samples_name_what_the_complete_recording_names(motor):
    lost = diagnose_model(motor, [_recording(motor, 5, "est", 0.1)], [_recording(motor, 6, "hold", 0.1)])
    full = diagnose_model(motor, [_recording(motor, 5, "est", 0.0)], [_recording(motor, 6, "hold", 0.0)])
    for rep in (lost, full):
        assert rep["mismatch_detected"]
        assert [e["effect"] for e in rep["explanation"]] == ["constant:b"], rep["selection_path"]
        b = rep["explanation"][0]["parameters"]["b"]
        assert abs(b["value"] - B_TRUE) < 3 * b["std"], b
        h = rep["fit"]["holdout_summary"]
        assert h["improves"] and np.isfinite(h["rms_noise_units_corrected"])
        # white noise of the declared σ: RMS of the holdout about 1 noise unit (σ estimated from the data)
        assert 0.6 < h["rms_noise_units_corrected"] < 1.4, h
    samples = lost["fit"]["holdouts"][0]
    assert samples["errors_noise_units"]["w_meas_radps"]["corrected"] < 1.4
