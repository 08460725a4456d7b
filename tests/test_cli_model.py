"""The CLI doors with a model file: model check/show, simulate --controls, convert, train."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from semidae.core.data.recordings import model_schema, read_recording, write_recording
from semidae.core.flayer.simulate import simulate
from semidae.core.interfaces.cli import main
from semidae.core.models.model_builder import load_model

ROOT = Path(__file__).resolve().parents[1]
TANKS = ROOT / "tests" / "support" / "torricelli.toml"


def _run(*args):
    return main([str(a) for a in args])


def _controls(tmp_path: Path, n: int = 120, seed: int = 0) -> Path:
    rng = np.random.default_rng(seed)
    u = np.repeat(rng.uniform(2.0, 6.0, n // 10 + 1), 10)[:n]
    path = tmp_path / "u.csv"
    write_recording(path, 4.0 * np.arange(n), {"u_V": u}, schema=model_schema(load_model(TANKS).model))
    return path


def test_model_check_lists_variables_equations_index_and_kernels(capsys):
    assert _run("model", "check", TANKS) == 0
    out = capsys.readouterr().out
    for words in ("state      x1", "[V]  column x1_V", "output     y", "sigma 0.05", "dx2/dt = k2*sqrt(x1) - k3*sqrt(x2)",
                  "y = offset + x2   (output)", "index: ODE", "kernels:", "model check: ok", "overflow:"):
        assert words in out, words


def test_model_check_refuses_a_hostile_file_naming_the_line(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(TANKS.read_text().replace('law = "k1*sqrt(x1)"', 'law = "k1*sqrt(x1).__class__"'))
    assert _run("model", "check", bad) == 2
    err = capsys.readouterr().err
    line = next(i + 1 for i, s in enumerate(bad.read_text().splitlines()) if "__class__" in s)
    assert f"line {line}, column 11" in err and "slots.outflow.law" in err and "attribute access" in err


def test_model_check_reports_an_inconsistent_index2_initial_state(tmp_path, capsys):
    pendulum = ROOT / "examples" / "pendulum" / "pendulum.toml"
    bad = tmp_path / "p.toml"
    bad.write_text(pendulum.read_text().replace("vy = 0.0", "vy = 0.5"))
    assert _run("model", "check", pendulum) == 0
    assert "index: index 2" in capsys.readouterr().out
    assert _run("model", "check", bad) == 2
    assert "violates the constraint" in capsys.readouterr().err


def test_simulate_with_a_model_file_writes_its_columns_as_the_api_does(tmp_path):
    u = _controls(tmp_path)
    out = tmp_path / "sim.csv"
    assert _run("simulate", "--model", TANKS, "--controls", u, "--out", out) == 0
    fm = load_model(TANKS)
    rec = read_recording(out, schema=model_schema(fm.model, bounds=False))
    assert list(rec.columns) == ["u_V", "x1_V", "x2_V", "y_V"]
    tr = simulate(fm.model, rec.columns["u_V"], fm.setup.y0, h=4.0)
    np.testing.assert_allclose(rec.columns["y_V"], tr.channel("y_V")[0], rtol=1e-14)  # written with 15 digits


@pytest.mark.parametrize("header, rows, words", [
    ("t,alpha_deg", "0,40\n4,41\n", "unknown column 'alpha_deg'; allowed: t, u_V, x1_V, x2_V, y_V"),
    ("t,y_V", "0,4\n4,5\n", "no control column 'u_V'"),
    ("t,u_V", "0,4\n4,-1\n", "line 3, column u_V: -1.0 V is physically impossible; must be >= 0"),
])
def test_recordings_are_validated_against_the_models_columns(tmp_path, capsys, header, rows, words):
    bad = tmp_path / "bad.csv"
    bad.write_text(f"{header}\n{rows}")
    assert _run("simulate", "--model", TANKS, "--controls", bad, "--out", tmp_path / "o.csv") == 2
    assert words in capsys.readouterr().err


def test_convert_reads_a_side_by_side_layout(tmp_path, capsys):
    src = tmp_path / "bench.csv"
    src.write_text('"uEst","yEst","Ts",\n3.25,5.2,4,\n3.5,5.3,,\n3.0,5.1,,\n')
    out = tmp_path / "est.csv"
    assert _run("convert", src, "--model", TANKS, "--column", "u_V=uEst", "--column", "y_V=yEst", "--dt", 4,
                "--out", out) == 0
    rec = read_recording(out, schema=model_schema(load_model(TANKS).model))
    np.testing.assert_array_equal(rec.t_s, [0.0, 4.0, 8.0])
    np.testing.assert_array_equal(rec.columns["y_V"], [5.2, 5.3, 5.1])
    src.write_text('"uEst","yEst"\n3.25,5.2\n3.5,x\n')
    assert _run("convert", src, "--model", TANKS, "--column", "u_V=uEst", "--column", "y_V=yEst", "--dt", 4,
                "--out", out) == 2
    assert "line 3, column yEst" in capsys.readouterr().err


def test_train_recovers_constants_and_initial_state_from_a_simulated_record(tmp_path, capsys):
    """Noise-free truth with k1 = 0.06, x1(0) = 6; training from the file's 0.05 and 5 recovers them
    to the Newton tolerance's level (the data are the model's own output); a prior's pull is the
    subject of test_initial_state_prior_pulls_towards_its_mean."""
    fm = load_model(TANKS)
    u_path = _controls(tmp_path, n=150, seed=4)
    u = read_recording(u_path, schema=model_schema(fm.model)).columns["u_V"]
    fm.model.set_constant("k1", 0.06)
    tr = simulate(fm.model, u, [6.0, 5.0], h=4.0)
    rec = tmp_path / "rec.csv"
    write_recording(rec, tr.t_s, {"u_V": u, "y_V": tr.channel("y_V")[0]}, precision=None,
                    schema=model_schema(fm.model, bounds=False))
    out = tmp_path / "run"
    no_prior = tmp_path / "tanks.toml"  # a prior would rightly pull x1(0) towards 5
    no_prior.write_text(TANKS.read_text().replace(", sigma = 2.0", ""))
    assert _run("train", "--model", no_prior, rec, "--constants", "k1", "--observe", "y_V", "--max-iterations", 30,
                "--out", out) == 0
    res = json.loads((out / "results.json").read_text())
    assert abs(res["constants"]["k1"] - 0.06) < 1e-7
    assert abs(res["initial_states"]["rec"]["x1_V"] - 6.0) < 1e-5
    assert res["metrics"]["train"]["y_V"]["rmse"] < 1e-6
    trained = load_model(out / "model.json")  # the written model file loads and carries the fit
    assert abs(trained.model.constant("k1") - 0.06) < 1e-7


def test_train_refuses_what_the_model_does_not_have(tmp_path, capsys):
    u = tmp_path / "rec.csv"
    u.write_text("t,u_V,y_V\n0,3,5\n4,3,5.1\n8,3,5.2\n")
    assert _run("train", "--model", TANKS, u, "--module", "lift_coefficient", "--out", tmp_path / "r") == 2
    assert "not a neural slot" in capsys.readouterr().err
    assert _run("train", "--model", TANKS, u, "--constants", "k9", "--out", tmp_path / "r") == 2
    assert "not constants" in capsys.readouterr().err
    assert _run("train", "--model", TANKS, u, "--module", "outflow", "--hidden", 7, "--out", tmp_path / "r") == 2
    assert "declares its slots' neural modules" in capsys.readouterr().err


def test_initial_state_prior_pulls_towards_its_mean(tmp_path):
    """With the prior N(5, 2²) on x1(0) the fit is the MAP: between the truth 6 and the prior mean."""
    from semidae.core.learning.train import Objective, Recorded, train

    fm = load_model(TANKS)
    u = np.repeat([3.0, 5.0, 4.0, 6.0], 10)
    fm.model.set_constant("k1", 0.06)
    y = simulate(fm.model, u, [6.0, 5.0], h=4.0).channel("y_V")[0]
    fm.model.set_constant("k1", 0.05)
    rec = Recorded("r", 0.0, 4.0, None, {"y_V": y}, u[:, None])
    sel = fm.model.select(constants=["k1"])
    fits = {}
    for prior in ({}, {0: 2.0}, {0: 0.01}):
        obj = Objective(fm.model, fm.setup, sel, [rec], sigma=fm.sigma, initial_states=(0, 1),
                        initial_prior_sigma=prior)
        fits[len(prior) and prior[0]] = train(obj, max_iterations=40).theta[1]
    assert abs(fits[0] - 6.0) < 1e-5
    assert 5.0 < fits[0.01] < fits[2.0] < 6.0 and abs(fits[0.01] - 5.0) < 0.1


def test_synth_with_a_model_file_conceals_an_alternative_and_a_constant(tmp_path):
    """synth --model FILE: the truth with overflow switched on and k4 changed; the noise-free
    truth equals the API's simulation of that truth; the recording's noise has the declared σ."""
    model = ROOT / "examples" / "cascaded_tanks" / "tanks.toml"
    fm = load_model(model, alternatives=["overflow"])
    u = np.repeat(np.random.default_rng(2).uniform(3.0, 9.0, 40), 10)
    controls = tmp_path / "u.csv"
    write_recording(controls, 4.0 * np.arange(len(u)), {"u_V": u}, schema=model_schema(fm.model))
    out, truth = tmp_path / "rec.csv", tmp_path / "truth.csv"
    assert _run("synth", "--model", model, "--controls", controls, "--alternative", "overflow", "--set", "k4=0.05",
                "--seed", 3, "--out", out, "--truth-out", truth) == 0
    schema = model_schema(fm.model, fm.sigma, bounds=False)
    rec, tru = read_recording(out, schema=schema), read_recording(truth, schema=schema)
    fm.model.set_constant("k4", 0.05)
    u = read_recording(controls, schema=schema).columns["u_V"]  # as written (12 digits)
    expected = simulate(fm.model, u, fm.setup.y0, h=4.0).channel("y_V")[0]
    np.testing.assert_array_equal(tru.columns["y_V"], expected)
    noise = rec.columns["y_V"] - expected
    # 400 samples of N(0, 0.05²): the sample σ lies within ±15 % with probability > 0.999
    assert abs(np.std(noise) / 0.05 - 1) < 0.15 and abs(np.mean(noise)) < 4 * 0.05 / np.sqrt(len(u))
    assert _run("synth", "--model", model, "--controls", controls, "--set", "k9=1", "--out", out) == 2
