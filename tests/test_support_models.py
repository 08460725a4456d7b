"""The suite's shared built models (``tests/support/models.py``): a test's changes stay its own."""

import numpy as np

from semidae.core.flayer.simulate import simulate
from semidae.core.learning.experiment import lift_module
from semidae.core.models.description import build_model, default_description
from semidae.core.models.reentry import initial_state_si


def test_changes_to_a_copy_do_not_reach_the_next_copy(built):
    model, setup = built.paper()
    pristine = model.constant_values.copy()
    weights = {name: m.get_params().copy() for name, m in model.modules.items()}
    model.set_constant("mass", 2 * model.constant("mass"))
    model.modules["lift_coefficient"] = lift_module("mlp", 3)
    setup.y0[0] += 100.0
    setup.observation_offsets["A_deg"] = 1.0
    again, setup2 = built.paper()
    np.testing.assert_array_equal(again.constant_values, pristine)
    assert {name: m.get_params().tolist() for name, m in again.modules.items()} == \
        {name: w.tolist() for name, w in weights.items()}
    assert setup2.y0[0] == setup.y0[0] - 100.0 and "A_deg" not in setup2.observation_offsets


def test_a_copy_simulates_as_a_fresh_build(built):
    model, setup = built.paper()
    fresh, _ = build_model(default_description())
    u = np.linspace(40, 60, 41)[None, :, None] * np.pi / 180
    a = simulate(model, u, initial_state_si(), t0=setup.t0_s, h=setup.dt_s)
    b = simulate(fresh, u, initial_state_si(), t0=setup.t0_s, h=setup.dt_s)
    np.testing.assert_array_equal(a.y, b.y)
