"""A built model kept on disk (semidae.core.kernels.stored): a warm process gets a ready model
without SymPy, with the numbers of a cold build; anything that changes the structure is a miss."""

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from semidae.core.data.signals import random_steps
from semidae.core.flayer import native
from semidae.core.flayer.simulate import simulate
from semidae.core.kernels import codegen, dae_model, stored
from semidae.core.kernels.symbolic import SymbolicDAE
from semidae.core.models.description import build_model, default_description
from semidae.core.models.model_builder import load_model
from semidae.core.models.reentry import ReentryPhysics, initial_state_si, paper_model, reentry_model
from semidae.core.modules.laws import ExpressionLaw
from semidae.core.numerics.dae import DEG

ROOT = Path(__file__).resolve().parents[1]


def _forget_in_memory(monkeypatch):
    """What a fresh process would not have: every in-memory kernel cache."""
    for mod, name in ((dae_model, "_KERNEL_CACHE"), (dae_model, "_SLOT_CACHE"), (codegen, "_CACHE"),
                      (codegen, "_REDUCED"), (native, "_SOURCES"), (native, "_LIBRARIES")):
        monkeypatch.setattr(mod, name, {})


@pytest.fixture()
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("SEMIDAE_CACHE_DIR", str(tmp_path))
    _forget_in_memory(monkeypatch)
    return tmp_path


def _run(model, backend):
    u = random_steps(40, seed=3)[:, None] * DEG
    sel = model.select(modules=["lift_coefficient"], constants=["mass"])
    return simulate(model, u, initial_state_si(), t0=419.0, h=0.2, parameters=sel, backend=backend)


def test_a_second_build_is_stored_and_gives_the_cold_numbers(cache, monkeypatch):
    lift = {"C_L0": 2.5}
    cold = reentry_model(modules={"lift_coefficient": ExpressionLaw("lift_nominal", lift)}, constants={"mass": 9e4})
    assert isinstance(cold, SymbolicDAE)  # a miss: the symbolic model itself
    first = {b: _run(cold, b) for b in ("numpy", "native")}
    _forget_in_memory(monkeypatch)
    warm = reentry_model(modules={"lift_coefficient": ExpressionLaw("lift_nominal", lift)}, constants={"mass": 9e4})
    assert isinstance(warm, stored.StoredDAE)
    assert warm.structure_key() == cold.structure_key() and warm.forms() == cold.forms()
    assert [c.name for c in warm.constants] == [c.name for c in cold.constants]
    assert np.array_equal(warm.constant_values, cold.constant_values)
    assert warm.variables == cold.variables and [s.input_ranges for s in warm.slots] == [s.input_ranges for s in cold.slots]
    for b, tr in first.items():  # the same kernel sources: the same numbers, sensitivities included
        again = _run(warm, b)
        assert np.array_equal(tr.y, again.y) and np.array_equal(tr.z, again.z)
        assert np.array_equal(tr.dy_dp, again.dy_dp)


def test_other_constants_and_weights_are_not_structure(cache):
    reentry_model()
    warm = reentry_model(modules={"lift_coefficient": ExpressionLaw("lift_nominal", {"C_L0": 2.0})},
                         constants={"mass": 8e4})
    assert isinstance(warm, stored.StoredDAE)
    assert warm.constant("mass") == 8e4 and warm.modules["lift_coefficient"].get_params()[0] == 2.0
    with pytest.raises(ValueError, match="unknown constant"):
        reentry_model(constants={"masss": 1.0})


def test_a_change_of_structure_is_a_miss(cache):
    reentry_model()
    for physics in (ReentryPhysics(gravity="j2"), ReentryPhysics(corrections=(("V", ("alpha",)),)),
                    ReentryPhysics(actuator_lag=True)):
        assert isinstance(reentry_model(physics), SymbolicDAE)
        assert isinstance(reentry_model(physics), stored.StoredDAE)
    assert len(list((cache / stored.KIND).glob("*.json"))) == 4


def test_the_paper_model_is_the_default_description(cache):
    model, setup = paper_model()
    ref, ref_setup = build_model(default_description())
    assert np.array_equal(model.constant_values, ref.constant_values)
    assert {k: m.to_dict() for k, m in model.modules.items()} == {k: m.to_dict() for k, m in ref.modules.items()}
    for f in ("t0_s", "dt_s", "stages", "form", "observation_offsets"):
        assert getattr(setup, f) == getattr(ref_setup, f)
    assert np.array_equal(setup.y0, ref_setup.y0) and np.array_equal(setup.z0_guess, ref_setup.z0_guess)


TANK = """
schema_version = 1
name = "tank"
[states.h]
unit = "m"
derivative = "-k*sqrt(max(h, 0)) + u"
[controls.u]
unit = "m/s"
[outputs.level_m]
unit = "m"
equation = "h"
[constants]
k = { value = 0.3, unit = "m^0.5/s" }
[initial_state]
h = { value = 2.0 }
[integrator]
dt_s = 0.5
"""


def _tank(text):
    """A model file's model through the model cache, keyed by the file's text."""
    build = lambda: load_model(text, "toml").model  # noqa: E731
    probe = build()
    return stored.cached_model(("file", text), build, probe.modules,
                               constants={c.name: c.value for c in probe.constants},
                               depends_on=("models/model_builder.py", "kernels/expressions.py"))


def test_editing_an_equation_of_a_model_file_is_a_miss_with_the_cold_numbers(cache, monkeypatch):
    u = np.full((1, 21, 1), 0.2)
    y0 = np.array([2.0])
    first = _tank(TANK)
    assert isinstance(first, SymbolicDAE)
    assert isinstance(_tank(TANK), stored.StoredDAE)
    edited = TANK.replace("-k*sqrt(max(h, 0)) + u", "-k*h + u")
    _forget_in_memory(monkeypatch)
    model = _tank(edited)
    assert isinstance(model, SymbolicDAE)  # the edit changed the key
    again = _tank(edited)
    assert isinstance(again, stored.StoredDAE)
    a, b = (simulate(m, u, y0, t0=0.0, h=0.5, backend="numpy").y for m in (model, again))
    assert np.array_equal(a, b)
    # and the edit took effect: h' = -k h + u has the closed form h(t) = u/k + (h0 - u/k) e^{-kt}
    t = 0.5 * np.arange(21)
    exact = 0.2 / 0.3 + (2.0 - 0.2 / 0.3) * np.exp(-0.3 * t)
    assert np.max(np.abs(b[0, :, 0] - exact)) < 1e-6  # Radau IIA order 5 at h = 0.5: ~ (kh)^5 / 5!


@pytest.mark.slow
def test_a_warm_simulate_imports_neither_sympy_nor_pydantic(tmp_path):
    env = dict(os.environ, SEMIDAE_CACHE_DIR=str(tmp_path / "cache"))
    cli = [sys.executable, "-m", "semidae.core.interfaces.cli"]
    subprocess.run(cli + ["signal", "--steps", "50", "--out", "a.csv"], cwd=tmp_path, env=env, check=True,
                   capture_output=True)
    outs = []
    for k, extra in enumerate(([], ["-X", "importtime"])):
        r = subprocess.run([sys.executable, *extra, *cli[1:], "simulate", "--alpha", "a.csv", "--out", f"o{k}.csv"],
                           cwd=tmp_path, env=env, check=True, capture_output=True, text=True)
        outs.append((tmp_path / f"o{k}.csv").read_text())
    imported = set(re.findall(r"\|\s+(\S+)$", r.stderr, re.M))
    assert "numpy" in imported and not {"sympy", "pydantic"} & imported
    assert outs[0] == outs[1]  # the cold and the warm run wrote the same file


def test_a_model_file_loaded_twice_is_stored_and_an_edit_is_a_miss(cache, monkeypatch):
    """load_model(stored=True): the second load is the stored model with the cold numbers; any
    edit of the text is a miss; the equations of a stored one are still there when asked for."""
    u = np.full((1, 21, 1), 0.2)
    cold = load_model(TANK, "toml", stored=True)
    assert isinstance(cold.model, SymbolicDAE)
    _forget_in_memory(monkeypatch)
    warm = load_model(TANK, "toml", stored=True)
    assert isinstance(warm.model, stored.StoredDAE)
    assert warm.setup.dt_s == cold.setup.dt_s and np.array_equal(warm.setup.y0, cold.setup.y0)
    assert warm.sigma == cold.sigma and warm.estimated == cold.estimated
    assert warm.output_columns == cold.output_columns == ["level_m_m"]
    for backend in ("numpy", "native"):
        a, b = (simulate(fm.model, u, fm.setup.y0, t0=0.0, h=0.5, backend=backend) for fm in (cold, warm))
        assert a.h is not None and np.array_equal(a.y, b.y) and np.array_equal(a.h, b.h)  # the same kernel sources
    assert str(warm.equations["states.h.derivative"]) == str(cold.equations["states.h.derivative"])
    _forget_in_memory(monkeypatch)
    edited = load_model(TANK.replace("value = 0.3", "value = 0.4"), "toml", stored=True)
    assert isinstance(edited.model, SymbolicDAE)  # a constant's value is part of the text: a miss
    assert edited.model.constant("k") == 0.4


def _model_command(tmp_path, *args, importtime=False):
    env = dict(os.environ, SEMIDAE_CACHE_DIR=str(tmp_path / "cache"))
    extra = ["-X", "importtime"] if importtime else []
    r = subprocess.run([sys.executable, *extra, "-m", "semidae.core.interfaces.cli", *args], cwd=tmp_path, env=env,
                       check=True, capture_output=True, text=True)
    return set(re.findall(r"\|\s+(\S+)$", r.stderr, re.M))


def test_a_warm_simulate_and_train_of_a_model_file_import_no_sympy(tmp_path):
    """``semidae simulate|train --model FILE`` in a fresh process with warm caches: no SymPy, and
    the files written are those of the cold run."""
    (tmp_path / "tank.toml").write_text(TANK.replace('[outputs.level_m]\nunit = "m"\n',
                                                     '[outputs.level_m]\nunit = "m"\nsigma = 0.01\n'))
    t = 0.5 * np.arange(41)
    (tmp_path / "u.csv").write_text("t,u_mps\n" + "".join(f"{a:g},{0.1 + 0.1 * (a > 5):g}\n" for a in t))
    _model_command(tmp_path, "synth", "--model", "tank.toml", "--controls", "u.csv", "--out", "rec.csv")
    for k in range(2):
        imported = _model_command(tmp_path, "simulate", "--model", "tank.toml", "--controls", "u.csv",
                                  "--out", f"sim{k}.csv", importtime=True)
    assert "numpy" in imported and "sympy" not in imported
    assert (tmp_path / "sim0.csv").read_text() == (tmp_path / "sim1.csv").read_text()
    for k in range(2):
        imported = _model_command(tmp_path, "train", "--model", "tank.toml", "rec.csv", "--constants", "k",
                                  "--max-iterations", "3", "--out", f"fit{k}", importtime=True)
    assert "sympy" not in imported
    assert (tmp_path / "fit0" / "model.json").read_text() == (tmp_path / "fit1" / "model.json").read_text()


def test_a_warm_train_of_the_vehicle_imports_no_model_stack(tmp_path):
    """``semidae train`` of the paper's setup with warm caches: the stored model, the cached
    kernels, library, pretraining, default description and CLI options; nothing of SymPy, pydantic,
    MINPACK, plotting, statistics or the app."""
    _model_command(tmp_path, "synth", "--effect", "lift_coefficient=failure", "--seed", "101", "--steps", "40",
                   "--channels", "A_deg", "--out", "r.csv")
    for k in range(2):
        imported = _model_command(tmp_path, "train", "r.csv", "--observe", "A_deg", "--max-iterations", "2",
                                  "--out", f"fit{k}", importtime=True)
    assert "numpy" in imported
    assert not {"sympy", "pydantic", "scipy.optimize", "plotly", "statsmodels", "semidae.app"} & imported
    assert (tmp_path / "fit0" / "model.json").read_text() == (tmp_path / "fit1" / "model.json").read_text()
