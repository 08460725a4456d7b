"""Trained constants stay inside their declared bounds, and the written model file says so.

The pendulum of examples/pendulum with g bounded to [9.0, 9.7] m/s² is fitted to exact angle
data of a truth with g = 9.9: the least-squares optimum lies outside the box, so the fit must
stop at the upper bound (inside by the optimizer's margin), report it in ``clamped_constants``
and write a model file that validates (a value outside its bounds would not)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from semidae.core.data.recordings import from_arrays, model_schema
from semidae.core.flayer.simulate import simulate
from semidae.core.learning.training_run import train_model_file
from semidae.core.models.model_builder import load_model

PENDULUM = (Path(__file__).resolve().parents[1] / "examples" / "pendulum" / "pendulum.toml").read_text()
BOUNDED = PENDULUM.replace('g = { value = 9.81,', 'g = { value = 9.5, bounds = [9.0, 9.7],')


def _recording(g: float):
    truth = load_model(BOUNDED.replace("bounds = [9.0, 9.7]", "bounds = [0.0, 20.0]"), "toml")
    truth.model.set_constant("g", g)
    force = np.repeat(np.array([0.5, -1.0, 1.5, 0.0, -0.5]), 20)[:81]
    tr = simulate(truth.model, force[None, :, None], truth.setup.y0, h=truth.setup.dt_s, form=truth.setup.form,
                  z0_guess=truth.setup.z0_guess[None])
    cols = tr.columns(0)
    return from_arrays(cols["t"], {"force_N": force, "angle_deg": cols["angle_deg"]}, name="rec",
                       schema=model_schema(truth.model, truth.sigma, bounds=False))


def test_bounds_enter_the_model():
    g = {c.name: c for c in load_model(BOUNDED, "toml").model.constants}["g"]
    assert (g.low, g.high) == (9.0, 9.7)


def test_a_constant_the_data_push_past_its_bound_stops_there(tmp_path):
    fm = load_model(BOUNDED, "toml")
    res = train_model_file(fm, [_recording(9.9)], [], out_dir=tmp_path, constants=["g"], observe=["angle_deg"],
                           max_iterations=30)
    g = res["constants"]["g"]
    assert 9.7 * (1 - 1e-5) <= g < 9.7
    assert res["clamped_constants"] == {"g": {"side": "upper", "bound": 9.7}}
    doc = json.loads((tmp_path / "model.json").read_text())
    assert doc["constants"]["g"]["value"] <= 9.7
    load_model(tmp_path / "model.json")  # validates: the value lies inside its bounds


def test_inside_the_box_nothing_is_clamped(tmp_path):
    fm = load_model(BOUNDED, "toml")
    res = train_model_file(fm, [_recording(9.6)], [], out_dir=tmp_path, constants=["g"], observe=["angle_deg"],
                           max_iterations=30)
    assert res["constants"]["g"] == pytest.approx(9.6, rel=1e-6)
    assert res["clamped_constants"] == {}
