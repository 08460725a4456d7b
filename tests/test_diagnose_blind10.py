"""What the blind checks of issue 12's eleventh stop (systems written for the check: a heat
exchanger whose UA drops from an onset, a heated plate that also radiates, a two-link arm with its
joint accelerations algebraic, a ship whose rudder is late and saturates, Bergman's glucose–insulin
model with a slow, lagging, quantised CGM) found, on small synthetic truths of
tests/support/heater.toml (a thermal RC, 10 s samples).

- **The whiteness test never saw a slow sensor**: the generic engine handed the variance-ratio test
  each channel's residual without its sampling stride, so for a sensor present on every 4th row
  no two samples were neighbours and the test had no difference to use (the blind CGM: statistic
  0 against a threshold 0, on the model error as on the null). The vehicle's engine passed the
  stride; now the model-file engine does too (``model_diagnosis.whiteness``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from semidae.core.data.model_truth import random_steps, recording
from semidae.core.diagnose.model_diagnosis import diagnose_model
from semidae.core.models import model_edit as me

SUPPORT = Path(__file__).parent / "support"
N = 400
SLOW = 4  # the sensor reports every 4th row


@pytest.fixture(scope="module")
def heater(built):
    return built.model_file(SUPPORT / "heater.toml")


def _slow(heater, truth, seed: int, name: str):
    rec = recording(truth, heater, random_steps(heater, N, seed, hold=30), seed, name)
    y = rec.columns["y_K"]
    keep = np.zeros(len(y), bool)
    keep[::SLOW] = True
    y[~keep] = np.nan
    return rec


@pytest.mark.parametrize("h_truth, rejects", [(2.0, False), (2.3, True)])
def test_the_whiteness_test_uses_a_slow_sensors_own_grid(heater, h_truth, rejects):
    """Before: statistic 0 and threshold 0 whatever the residual (no two present samples adjacent).
    Now the statistic is computed on the every-4th-row grid: it rejects the wrong h far beyond its
    threshold and stays below it on the null (a 0.001-level test; seed fixed)."""
    truth = me.set_constants(heater.spec, {"h": h_truth})
    rep = diagnose_model(heater, [_slow(heater, truth, 3, "est")], [_slow(heater, truth, 4, "hold")])
    w = rep["test"]["whiteness"]
    assert w["threshold"] > 0 and w["statistic"] != 0.0, w
    assert w["reject"] is rejects, w
    if rejects:
        assert w["statistic"] > 10 * w["threshold"], w
