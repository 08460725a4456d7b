"""Model files through the service: upload (parsed, never executed; errors with line and column;
nothing stored on a bad upload), list and read with their summaries, delete, and simulate,
synth and train jobs on an uploaded model, checked against the core run directly."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from semidae.app.config import Settings
from semidae.app.main import create_app
from tests.support.jobs import wait_job

ROOT = Path(__file__).resolve().parents[1]
TANKS = (ROOT / "examples" / "cascaded_tanks" / "tanks.toml").read_text()
PENDULUM = (ROOT / "examples" / "pendulum" / "pendulum.toml").read_text()
TIMEOUT_S = 180.0


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    settings = Settings(data_dir=tmp_path_factory.mktemp("models") / "data", max_model_bytes=20_000)
    with TestClient(create_app(settings), base_url="http://localhost") as c:
        yield c


def ids(client) -> list[str]:
    return [m["id"] for m in client.get("/api/models").json()]


def upload(client, text: str, **extra) -> dict:
    r = client.post("/api/models", json={"file": text, **extra})
    assert r.status_code == 201, r.text
    return r.json()


def run(client, kind: str, params: dict) -> dict:
    r = client.post("/api/jobs", json={"kind": kind, "params": params})
    assert r.status_code == 202, r.text
    return wait_job(client.get, r.json()["id"], timeout_s=TIMEOUT_S)


def result(client, job: dict) -> dict:
    assert job["status"] == "succeeded", job
    return client.get(f"/api/jobs/{job['id']}/result").json()["result"]


def test_builtins_list_the_vehicle_file_with_units(client):
    models = {m["id"]: m for m in client.get("/api/models").json()}
    assert models["paper"]["kind"] == "description" and models["reentry"]["kind"] == "file"
    reentry = models["reentry"]["summary"]
    assert [c["column"] for c in reentry["controls"]] == ["alpha_deg"]
    assert {s["name"]: s["unit"] for s in reentry["states"]}["V"] == "m/s"
    assert models["paper"]["summary"] == reentry  # the same vehicle, described twice
    full = client.get("/api/models/reentry").json()
    assert full["file"].startswith("#") or "schema_version" in full["file"]
    assert client.delete("/api/models/reentry").status_code == 409


def test_upload_read_list_delete_a_model_file(client):
    before = ids(client)
    m = upload(client, TANKS)
    assert m["name"] == "cascaded_tanks" and m["kind"] == "file" and m["file"] is None
    s = m["summary"]
    assert [(c["name"], c["unit"], c["column"]) for c in s["controls"]] == [("u", "V", "u_V")]
    assert [(o["column"], o["sigma"]) for o in s["outputs"]] == [("y_V", 0.05)]
    assert {c["name"]: c["bounds"] for c in s["constants"]}["k1"] == [0.0, 1.0]
    assert [x["name"] for x in s["slots"] if x["trainable"]] == ["upper_outflow", "lower_outflow"]
    assert s["slots"][0]["inputs"] == [{"name": "x1", "expression": "x1", "range": [0.0, 12.0]}]
    assert [a["name"] for a in s["alternatives"]] == ["overflow"]
    got = client.get(f"/api/models/{m['id']}").json()
    assert got["file"] == TANKS and got["format"] == "toml" and got["summary"] == s
    assert ids(client) == before + [m["id"]]
    assert client.delete(f"/api/models/{m['id']}").status_code == 204
    assert ids(client) == before


@pytest.mark.parametrize("text, line, column, words", [
    # a hostile expression: a call of a name the grammar does not know
    (TANKS.replace('derivative = "-upper_outflow + k4*u"', 'derivative = "__import__(\'os\')"'), 14, 15, "__import__"),
    # attribute access
    (TANKS.replace('derivative = "-upper_outflow + k4*u"', 'derivative = "u.__class__"'), 14, 15, "attribute"),
    # not TOML at all
    (TANKS.replace("[states.x1]", "[states.x1"), 10, None, "TOML"),
    # a key the schema does not know
    (TANKS.replace('unit = "V"\ndescription = "upper tank level"', 'unit = "V"\ncolour = "blue"'), 12, None,
     "colour"),
], ids=["import", "attribute", "toml", "unknown-key"])
def test_a_bad_model_file_is_refused_with_its_line_and_nothing_is_stored(client, text, line, column, words):
    before = client.get("/api/models").json()
    r = client.post("/api/models", json={"file": text})
    assert r.status_code == 422, r.text
    err = r.json()["detail"][0]
    assert err["loc"] == ["body", "file"] and err["type"] == "model_file"
    assert err["line"] == line and words.lower() in err["msg"].lower(), err
    if column is not None:
        assert err["column"] >= column, err
    assert client.get("/api/models").json() == before


def test_size_limit_and_one_source(client):
    before = ids(client)
    r = client.post("/api/models", json={"file": TANKS + "#" * 20_000})
    assert r.status_code == 413 and r.json()["detail"][0]["loc"] == ["body", "file"]
    r = client.post("/api/models", json={"name": "x", "file": TANKS, "description": {}})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "file"]
    assert ids(client) == before


def test_simulate_job_on_an_uploaded_model_equals_the_core(client):
    from semidae.core.flayer.simulate import simulate
    from semidae.core.interfaces.file_jobs import control_signals
    from semidae.core.models.model_builder import load_model

    m = upload(client, TANKS)
    res = result(client, run(client, "simulate", {"model": m["id"], "signal": {"kind": "steps", "seed": 3},
                                                  "steps": 50}))
    cols = res["columns"]
    assert list(cols) == ["t", "u_V", "x1_V", "x2_V", "y_V"]
    assert res["channels"]["y_V"] == {"name": "y", "unit": "V", "kind": "output",
                                      "description": "measured lower tank level: offset included, the sensor clips at 10 V"}
    fm = load_model(TANKS, "toml")
    u = control_signals(fm, "steps", 50, 3, fm.setup.dt_s)
    assert 0.0 <= u.min() < u.max() <= 10.0  # the pump's declared range
    tr = simulate(fm.model, u[None], fm.setup.y0, t0=0.0, h=4.0, stages=3, form=fm.setup.form)
    np.testing.assert_allclose(cols["y_V"], tr.columns(0)["y_V"], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.diff(cols["t"]), 4.0)  # the model's own step, not the vehicle's 0.2 s


def test_a_recording_without_the_models_controls_is_refused_by_column(client):
    m = upload(client, TANKS)
    csv = "t,alpha_deg,A_deg\n0,40,1\n4,41,2\n8,42,3\n"
    rec = client.post("/api/recordings", files={"file": ("vehicle.csv", csv, "text/csv")}).json()
    job = run(client, "simulate", {"model": m["id"], "recording": rec["id"]})
    assert job["status"] == "failed"
    assert "u_V" in job["error"] and "alpha_deg" in job["error"], job["error"]


def test_job_parameters_are_checked_against_the_model(client):
    m = upload(client, TANKS)
    csv = "t,u_V,y_V\n" + "".join(f"{4 * k},{5.0},{5.0}\n" for k in range(5))
    r = client.post("/api/recordings", files={"file": ("tanks.csv", csv, "text/csv")})
    assert r.status_code == 422 and "form field 'model'" in r.json()["detail"][0]["msg"]  # not the vehicle's
    bad = csv.replace("\n8,5.0", "\n8,11.0")  # the pump's declared range is [0, 10] V
    r = client.post("/api/recordings", files={"file": ("tanks.csv", bad, "text/csv")}, data={"model": m["id"]})
    assert r.status_code == 422 and "u_V" in r.text and "line 4" in r.text, r.text
    rec = client.post("/api/recordings", files={"file": ("tanks.csv", csv, "text/csv")}, data={"model": m["id"]}).json()
    for params, loc, words in [
        ({"module": ["no_such_slot"]}, ["body", "params", "module"], "upper_outflow"),
        ({"constants": ["k9"]}, ["body", "params", "constants"], "k1"),
        ({}, ["body", "params", "module"], "nothing to train"),
        ({"constants": ["k1"], "observe": ["x9_V"]}, ["body", "params", "observe"], "y_V"),
        ({"constants": ["k1"], "alternatives": ["flood"]}, ["body", "params", "model"], "overflow"),
    ]:
        r = client.post("/api/jobs", json={"kind": "train", "params": {"model": m["id"], "recordings": rec["id"],
                                                                       **params}})
        assert r.status_code == 422, r.text
        err = r.json()["detail"][0]
        assert err["loc"] == loc and words in err["msg"], err


@pytest.mark.slow
def test_synth_then_train_recovers_a_constant_and_the_kept_model_simulates_it(client):
    """A noise-free pendulum truth with g = 9.5 (the file says 9.81), synthesised by a job; a train
    job fitting g alone from the recorded angle must find it (the data are exact: to 1e-5 relative).
    Then the dashboard's "Keep model.json as a model" (static/js/ui.js keepModel): the job's
    model.json posted back as a JSON model file is stored, listed with the trained constant, and a
    simulate job on it follows the recording the training fitted."""
    import json

    m = upload(client, PENDULUM.replace("g = { value = 9.81", "g = { value = 9.81, bounds = [5.0, 15.0]"))
    synth = result(client, run(client, "synth", {"model": m["id"], "effects": ["g=9.5"], "noise": 0.0, "steps": 40,
                                                 "seed": 2}))
    rec_id = synth["recording_ids"][0]
    job = run(client, "train", {"model": m["id"], "recordings": rec_id, "constants": ["g"], "observe": ["angle_deg"],
                                "max_iterations": 20})
    trained = result(client, job)
    assert trained["constants"]["g"] == pytest.approx(9.5, rel=1e-5)
    assert trained["history"][0]["train_rmse"] > 100 * trained["history"][-1]["train_rmse"]
    assert set(trained["plots"]["errors"]) == {"angle_deg"} and trained["channels"]["angle_deg"]["unit"] == "deg"
    assert "model.json" in trained["files"]
    r = client.get(f"/api/jobs/{job['id']}/files/model.json")
    assert r.status_code == 200
    doc = r.json()
    # what keepModel sends: the file as JSON text, a name made from the job id
    kept = upload(client, json.dumps(doc), format="json", name=f"trained {job['id'][:8]} ({doc['name']})")
    assert kept["id"] in ids(client)
    summary = client.get(f"/api/models/{kept['id']}").json()["summary"]
    g = next(c for c in summary["constants"] if c["name"] == "g")
    assert g["value"] == pytest.approx(trained["constants"]["g"], rel=1e-12)
    rec = client.get(f"/api/recordings/{rec_id}").json()
    assert {"t", "force_N", "angle_deg", "rod_force_N"} <= set(rec["columns"])
    sim = result(client, run(client, "simulate", {"model": kept["id"], "recording": rec_id}))
    # the truth (g = 9.5, noise-free) is followed to the training's accuracy (g to 1e-5 relative)
    angle = np.asarray(rec["data"]["angle_deg"])
    np.testing.assert_allclose(sim["columns"]["angle_deg"], angle, atol=1e-3 * np.max(np.abs(angle)))
    nominal = result(client, run(client, "simulate", {"model": m["id"], "recording": rec_id}))
    assert np.max(np.abs(np.asarray(nominal["columns"]["angle_deg"]) - angle)) > 30 * np.max(
        np.abs(np.asarray(sim["columns"]["angle_deg"]) - angle))


@pytest.mark.slow
def test_diagnose_job_on_an_uploaded_model_names_the_changed_constant(client):
    """The service's diagnose job on a model file: a heater truth with h = 2.4 W/K (the file says
    2.0), synthesised by a job with the declared sensor noise; the report must name constant:h with
    2.4 inside 3 of its reported σ, in the file's own names and units. A calibrate name that is no
    constant of the file is refused by name before any numerics."""
    m = upload(client, (ROOT / "tests" / "support" / "heater.toml").read_text())
    synth = result(client, run(client, "synth", {"model": m["id"], "effects": ["h=2.4"], "steps": 300, "seed": 3}))
    rec_id = synth["recording_ids"][0]
    rep = result(client, run(client, "diagnose", {"model": m["id"], "recordings": rec_id}))
    assert rep["mismatch_detected"] and [e["effect"] for e in rep["explanation"]] == ["constant:h"]
    h = rep["explanation"][0]["parameters"]["h"]
    assert abs(h["value"] - 2.4) < 3 * h["std"] and "W/K" in rep["explanation"][0]["description"]
    r = client.post("/api/jobs", json={"kind": "diagnose", "params": {"model": m["id"], "recordings": rec_id,
                                                                      "calibrate": ["k9"]}})
    assert r.status_code == 422 and "k9" in r.text and "calibrate" in r.text


def test_openapi_documents_model_files(client):
    spec = client.get("/openapi.json").json()
    schemas = spec["components"]["schemas"]
    assert {"file", "format", "description", "name"} <= set(schemas["ModelCreate"]["properties"])
    assert {"kind", "summary", "file", "format"} <= set(schemas["ModelOut"]["properties"])
    upload = spec["paths"]["/api/recordings"]["post"]["requestBody"]["content"]["multipart/form-data"]["schema"]
    ref = upload["$ref"].rsplit("/", 1)[-1]
    assert "model" in schemas[ref]["properties"]
    train = schemas["TrainParams"]["properties"]
    assert "constants" in train and "alternatives" in train
