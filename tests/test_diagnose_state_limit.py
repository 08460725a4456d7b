"""The ``state_limit_high:x`` hypothesis (core/diagnose/state_limits.py): a state that cannot rise
above a level, found by the model-file diagnosis on a synthetic truth of a model that has none.

The model is the thermal RC of tests/support/heater.toml (T' = (P − h (T − T_amb))/C); the truth
adds a body that cannot heat beyond 350 K (a phase change: T' −= 1/s · max(T − 350 K, 0)),
integrated with 10 substeps. The hypothesis drains the excess more gently (1/dt = 0.1 /s), so at
the limit its steady excess is the net heat inflow / 0.1 /s instead of / 1 /s: the fitted level
lies below 350 K by at most the largest net inflow there × (1/0.1 − 1/1) s, the bound asserted.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from semidae.core.data.model_truth import random_steps, recording
from semidae.core.diagnose.model_diagnosis import diagnose_model
from semidae.core.diagnose.state_limits import START_QUANTILE, state_limit
from semidae.core.models import model_edit as me
from semidae.core.models.model_file import validate_model_file

SUPPORT = Path(__file__).parent / "support"
LIMIT_K = 350.0
TRUE_RATE = 1.0  # 1/s


@pytest.fixture(scope="module")
def heater(built):
    return built.model_file(SUPPORT / "heater.toml")


def _truth(heater):
    s = me.add_term(heater.spec, "T", f"-{TRUE_RATE}*max(T - {LIMIT_K}, 0)")
    doc = s.model_dump(mode="json", exclude_none=True)
    doc["integrator"]["substeps"] = 10  # the kink with a 1/s drain at 10 s steps
    return validate_model_file(doc)


def test_the_edit_is_the_nominal_model_above_the_visited_range(heater):
    """The level starts at the visited values' quantile, bounded to their range; at a level above
    every value the trajectory visits the edited file simulates exactly as the nominal one."""
    u = random_steps(heater, 200, 3, hold=40)
    a = recording(heater.spec, heater, u, 5, "a", noise=0.0)
    vals = a.columns["y_K"]
    h = state_limit(heater.spec, "T", vals, heater.setup.dt_s)
    assert h.params[0].neutral == pytest.approx(np.quantile(vals, START_QUANTILE))
    assert h.params[0].bounds == (pytest.approx(vals.min()), pytest.approx(vals.max()))
    top = me.set_constants(h.edit(heater.spec, None), {h.params[0].name: float(vals.max()) + 1.0})
    b = recording(top, heater, u, 5, "b", noise=0.0)
    assert np.max(np.abs(a.columns["y_K"] - b.columns["y_K"])) < 1e-9
    # below the visited maximum the drain acts: the record is lowered where it was above
    low = me.set_constants(h.edit(heater.spec, None), {h.params[0].name: h.params[0].neutral})
    c = recording(low, heater, u, 5, "c", noise=0.0)
    assert c.columns["y_K"].max() < vals.max() - 0.5


def test_a_temperature_that_cannot_rise_beyond_a_level_is_named_with_it(heater):
    u = random_steps(heater, 600, 1, hold=60)
    rec = recording(_truth(heater), heater, u, 7, "est")
    assert rec.columns["y_K"].max() > LIMIT_K  # the record reaches the limit
    rep = diagnose_model(heater, [rec])
    assert rep["mismatch_detected"]
    assert [e["effect"] for e in rep["explanation"]] == ["state_limit_high:T"]
    p = rep["explanation"][0]["parameters"]["T_limit"]
    # the largest net heat inflow at the limit (K/s) sets the hypothesis' steady excess
    C, h, T_amb = (heater.model.constant(c) for c in ("C", "h", "T_amb"))
    inflow = (float(u.max()) - h * (LIMIT_K - T_amb)) / C
    bias_bound = inflow * (heater.setup.dt_s - 1.0 / TRUE_RATE)
    assert LIMIT_K - bias_bound - 3 * p["std"] < p["value"] < LIMIT_K + 3 * p["std"], (p, bias_bound)
    assert rep["fit"]["holdout_summary"]["rms_noise_units_corrected"] < 1.5
