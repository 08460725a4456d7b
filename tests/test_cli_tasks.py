"""The CLI and the job facade: options, errors naming the field or row, outputs in the schema."""

import json
import subprocess
import sys

import numpy as np
import pytest

from semidae.core.interfaces import tasks
from semidae.core.interfaces.cli import main
from semidae.core.data.recordings import read_recording


def _run(*args):
    return main([str(a) for a in args])


def test_signal_and_simulate_round_trip(tmp_path):
    a = tmp_path / "a.csv"
    assert _run("signal", "--kind", "doublet", "--seed", 2, "--steps", 50, "--out", a) == 0
    out = tmp_path / "o.csv"
    assert _run("simulate", "--alpha", a, "--out", out, "--stages", 2, "--reduction", "index2") == 0
    rec = read_recording(out)
    assert set(rec.columns) == {"alpha_deg", "H_m", "xi_deg", "lambda_deg", "V_mps", "gamma_deg", "A_deg", "beta_deg"}
    assert len(rec.t_s) == 51
    np.testing.assert_allclose(rec.columns["alpha_deg"], read_recording(a).columns["alpha_deg"], rtol=1e-11)


def test_malformed_csv_names_row_and_column(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("t,alpha_deg\n419,40\n419.2,oops\n419.4,41\n")
    assert _run("simulate", "--alpha", bad, "--out", tmp_path / "o.csv") == 2
    err = capsys.readouterr().err
    assert "line 3" in err and "alpha_deg" in err and "Traceback" not in err


def test_infeasible_model_exits_3_with_time(tmp_path, capsys):
    a = tmp_path / "a.csv"
    _run("signal", "--steps", 10, "--out", a)
    d = tasks._description({}).model_dump(mode="json")
    d["constants"]["mass_kg"] = 87045.283 * 6
    m = tmp_path / "heavy.json"
    m.write_text(json.dumps(d))
    assert _run("simulate", "--alpha", a, "--model", m, "--out", tmp_path / "o.csv") == 3
    assert "cos β" in capsys.readouterr().err


def test_bad_model_json_names_field(tmp_path, capsys):
    m = tmp_path / "m.json"
    m.write_text(json.dumps({"schema_version": 1, "physics": {"gravity": "flat"}}))
    a = tmp_path / "a.csv"
    _run("signal", "--steps", 5, "--out", a)
    assert _run("simulate", "--alpha", a, "--model", m, "--out", tmp_path / "o.csv") == 2
    assert "physics.gravity" in capsys.readouterr().err


def test_help_explains_every_option():
    out = subprocess.run([sys.executable, "-m", "semidae.core.interfaces.cli", "simulate", "--help"], capture_output=True, text=True)
    for opt in ("--alpha", "--out", "--model", "--stages", "--reduction"):
        assert opt in out.stdout
    out = subprocess.run([sys.executable, "-m", "semidae.core.interfaces.cli", "train", "--help"], capture_output=True, text=True)
    for opt in ("--val", "--module", "--hidden", "--observe", "--out"):
        assert opt in out.stdout


def test_train_cli_writes_loadable_model(tmp_path):
    recs = []
    for s in (3, 4):
        a = tmp_path / f"a{s}.csv"
        _run("signal", "--seed", s, "--steps", 60, "--out", a)
        r = tmp_path / f"r{s}.csv"
        _run("simulate", "--alpha", a, "--out", r)
        recs.append(r)
    out = tmp_path / "trained"
    assert _run("train", recs[0], "--val", recs[1], "--hidden", 3, "--max-iterations", 2, "--optimizer", "minpack",
                "--out", out) == 0
    hist = json.loads((out / "history.json").read_text())
    assert hist[0]["iteration"] == 0
    assert _run("simulate", "--alpha", recs[0], "--model", out / "model.json", "--out", tmp_path / "s.csv") == 0


@pytest.mark.parametrize("kind,params,field", [
    ("simulate", {"steps": 0}, "params.steps"),
    ("simulate", {"stages": 9}, "params.stages"),
    ("simulate", {"alpha_deg": [40, "x"]}, "params.alpha_deg[1]"),
    ("simulate", {"reduction": "index3"}, "params.reduction"),
    ("simulate", {"signal": {"kind": "chirp"}}, "params.signal.kind"),
    ("simulate", {"model": {"physics": {"gravity": "flat"}}}, "params.model.physics.gravity"),
    ("train", {}, "params.recordings"),
    ("train", {"recordings": ["x.csv"], "hidden": -1}, "params.hidden"),
    ("train", {"recordings": ["x.csv"], "optimizer": "adam"}, "params.optimizer"),
    ("reproduce", {"quick": "yes"}, "params.quick"),
    ("diagnose", {"recordings": ["x.csv"], "initial_state_sigma": {"H_m": -1}}, "params.initial_state_sigma.H_m"),
    ("diagnose", {"recordings": ["x.csv"], "initial_state_sigma": {"gamma_deg": 1}},
     "params.initial_state_sigma.gamma_deg"),
    ("diagnose", {"recordings": ["x.csv"], "initial_state_sigma": [50]}, "params.initial_state_sigma"),
    ("nope", {}, "kind"),
])
def test_task_validation_names_the_field(kind, params, field):
    with pytest.raises(tasks.TaskInputError) as info:
        tasks.validate_params(kind, params)
    assert info.value.field == field


def test_simulate_task_defaults_to_the_paper(tmp_path):
    events = []
    res = tasks.run_task("simulate", {"steps": 20}, str(tmp_path), lambda f, m, e=None: events.append(f))
    assert res["files"] == ["simulation.csv"] and (tmp_path / "simulation.csv").exists()
    assert len(res["columns"]["A_deg"]) == 21 and abs(res["beta0_deg"] - 77.18) < 0.5
    # progress is a fraction that never runs backwards and reaches the end of the simulation
    assert events and all(0.0 <= f <= 1.0 for f in events) and events == sorted(events)
    assert events[-1] == pytest.approx(0.95)


@pytest.mark.slow
def test_reproduce_quick_writes_results(tmp_path):
    res = tasks.run_task("reproduce", {"quick": True}, str(tmp_path), lambda f, m, e=None: None)
    results = json.loads((tmp_path / "results.json").read_text())
    for key in ("paper", "semi_empirical_5", "semi_empirical_best", "nominal", "narx"):
        assert key in results
        for s in ("train", "validation", "test"):
            if s in results[key]:
                assert results[key][s]["mse_deg2"] == pytest.approx(results[key][s]["rmse_deg"] ** 2, rel=1e-9)
    assert "<script>" in (tmp_path / "report.html").read_text()[:5_000_000]
    assert res["files"] == ["results.json", "model.json", "report.html"]
