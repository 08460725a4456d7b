"""A model file's law + neural correction can fade the correction out beyond the input range its
training visited (``neural.fade``), and a trained model file keeps that range (``neural.visited``):
the same window as the Python API's CorrectedLaw, in the NumPy path and the compiled loop, and
the trained file's simulations flag where they leave it."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from semidae.core.flayer import native
from semidae.core.flayer.simulate import simulate
from semidae.core.models.model_builder import load_model
from semidae.core.models.model_file import ModelFileError
from semidae.core.modules.laws import fade_window

TANKS = (Path(__file__).resolve().parents[1] / "examples" / "cascaded_tanks" / "tanks.toml").read_text()
WEIGHTS = [round(0.3 * float(np.sin(k)), 12) for k in range(10)]
UPPER = 'neural = { type = "rbf", centers = 10, scale = 0.01 }'


def _faded(fade="0.1", visited="{ low = [2.0], high = [4.0] }"):
    spec = f'neural = {{ type = "rbf", centers = 10, scale = 0.01, weights = {WEIGHTS}, fade = {fade}, visited = {visited} }}'
    return TANKS.replace(UPPER, spec, 1)


def test_the_correction_fades_beyond_the_visited_range():
    fm = load_model(_faded(), "toml")
    unfaded = load_model(_faded().replace("fade = 0.1, ", ""), "toml")
    x = np.array([[1.0], [2.0], [3.0], [4.0], [5.0], [8.0]])
    c = unfaded.model.modules["upper_outflow"].value(x)
    w, _ = fade_window(x, np.array([2.0]), np.array([4.0]), np.array([0.1 * 12.0]))
    np.testing.assert_allclose(fm.model.modules["upper_outflow"].value(x), w * c, rtol=1e-14, atol=1e-16)
    assert np.all(w[1:4] == 1.0)  # one inside the visited levels
    assert w[-1] == pytest.approx(np.exp(-0.5 * (4.0 / 1.2) ** 2), rel=1e-14)  # 4 V beyond, width 1.2 V: 0.004
    assert unfaded.model.modules["upper_outflow"].visited.low.tolist() == [2.0]


@pytest.mark.skipif(not native.available(), reason="no C compiler")
def test_compiled_loop_applies_the_same_window():
    fm = load_model(_faded(), "toml")
    u = np.repeat(np.array([1.0, 6.0, 9.0, 3.0]), 25)[:, None]  # drives x1 well beyond [2, 4] V
    runs = [simulate(fm.model, u[None], fm.setup.y0, h=4.0, form="index1", backend=b) for b in ("numpy", "native")]
    np.testing.assert_allclose(runs[1].y, runs[0].y, rtol=1e-10, atol=1e-12)
    assert runs[0].extrapolation and runs[0].extrapolation[0]["slot"] == "upper_outflow"


def test_fade_needs_a_law_and_visited_one_pair_per_input():
    with pytest.raises(ModelFileError, match="give the slot a law"):
        load_model(_faded().replace('law = "k1*sqrt(max(x1, 0))"\n', "", 1), "toml")
    with pytest.raises(ModelFileError, match="finite low <= high"):
        load_model(_faded(visited="{ low = [4.0], high = [2.0] }"), "toml")


def test_training_writes_the_visited_range_and_the_trained_file_flags_leaving_it(tmp_path):
    import json

    from semidae.core.data.recordings import from_arrays, model_schema
    from semidae.core.learning.training_run import train_model_file

    text = TANKS.replace(UPPER, 'neural = { type = "rbf", centers = 10, scale = 0.01, fade = 0.1 }', 1)
    truth = load_model(text, "toml")
    u = np.repeat(np.array([2.0, 4.0, 3.0, 2.5, 3.5]), 20)[:, None]
    y = simulate(truth.model, u[None], truth.setup.y0, h=4.0, form="index1").columns(0)
    rec = from_arrays(y["t"], {"u_V": u[:, 0], "y_V": y["y_V"]}, name="est",
                      schema=model_schema(truth.model, truth.sigma, bounds=False))
    fm = load_model(text, "toml")
    res = train_model_file(fm, [rec], [], out_dir=tmp_path, modules=["upper_outflow"], max_iterations=2)
    low, high = res["visited_ranges"]["upper_outflow"]["x1"]
    written = json.loads((tmp_path / "model.json").read_text())["slots"]["upper_outflow"]["neural"]["visited"]
    assert written == {"low": [low], "high": [high]} and 0.0 < low < high < 12.0
    trained = load_model(tmp_path / "model.json")
    assert trained.model.modules["upper_outflow"].fade == 0.1
    pump = np.full((60, 1), 9.0)  # fills the upper tank far beyond the levels the training saw
    flags = simulate(trained.model, pump[None], trained.setup.y0, h=4.0, form="index1").extrapolation
    assert flags and flags[0]["slot"] == "upper_outflow" and flags[0]["worst_value"] > high
