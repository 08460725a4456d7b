"""The service wired to the real core: a small simulation job end to end, and core's own
parameter and model validation surfacing as 422s that name the field."""
from __future__ import annotations

import time

import pytest
from fastapi.testclient import TestClient

tasks = pytest.importorskip("semidae.core.interfaces.tasks")

from semidae.app.config import Settings  # noqa: E402
from semidae.app.main import create_app  # noqa: E402
from tests.support.jobs import wait_job

TIMEOUT_S = 120.0


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    with TestClient(create_app(Settings(data_dir=tmp_path_factory.mktemp("core") / "data")), base_url="http://localhost") as c:
        yield c


def wait(client, job_id):
    return wait_job(client.get, job_id, timeout_s=TIMEOUT_S)


def test_core_kinds_are_offered(client):
    assert client.get("/api/health").json()["core"] is True
    r = client.post("/api/jobs", json={"kind": "nope"})
    assert set(tasks.KINDS) <= set(r.json()["detail"][0]["msg"].split(": ", 1)[1].split(", "))


def test_small_simulation_end_to_end(client):
    from semidae.core.data.recordings import read_recording

    alpha = [40.0, 45.0, 50.0, 50.0, 45.0, 40.0]
    r = client.post("/api/jobs", json={"kind": "simulate", "params": {"alpha_deg": alpha, "model": "paper"}})
    assert r.status_code == 202, r.text
    job = wait(client, r.json()["id"])
    assert job["status"] == "succeeded", job
    assert "simulation.csv" in job["files"]
    result = client.get(f"/api/jobs/{job['id']}/result").json()["result"]
    cols = result["columns"]
    assert len(cols["t"]) == len(alpha) and cols["alpha_deg"] == pytest.approx(alpha)
    csv = client.get(f"/api/jobs/{job['id']}/files/simulation.csv").content
    rec = read_recording(csv)
    assert rec.t_s.tolist() == pytest.approx(cols["t"], abs=1e-9)
    assert rec.columns["A_deg"].tolist() == pytest.approx(cols["A_deg"], abs=1e-9)


@pytest.mark.parametrize("params, loc", [
    ({"alpha_deg": [40.0, 400.0]}, ["body", "params", "alpha_deg", 1]),
    ({"reduction": "index9"}, ["body", "params", "reduction"]),
    ({"stages": 0}, ["body", "params", "stages"]),
    ({"dt": -0.2}, ["body", "params", "dt"]),
    ({"signal": {"kind": "square"}}, ["body", "params", "signal", "kind"]),
    ({"steps": 30000}, ["body", "params", "steps"]),
])
def test_core_validation_names_the_field(client, params, loc):
    r = client.post("/api/jobs", json={"kind": "simulate", "params": params})
    assert r.status_code == 422, r.text
    assert r.json()["detail"][0]["loc"] == loc


def test_inline_model_is_validated_by_core(client):
    r = client.post("/api/jobs", json={"kind": "simulate", "params": {"model": {"no_such_option": 1}}})
    assert r.status_code == 422
    assert r.json()["detail"][0]["loc"][:3] == ["body", "params", "model"]
    r = client.post("/api/models", json={"name": "bad", "description": {"no_such_option": 1}})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][:2] == ["body", "description"]
