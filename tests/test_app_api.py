"""REST API over every endpoint, errors included, with fake job kinds (no numerics needed).

Fake kinds (tests.support.fakes) run in real spawned worker processes, so these tests exercise the
same executor, supervisor and store as production; only the CPU work is a stand-in.
"""
from __future__ import annotations

import json
import os
import re
import time
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from semidae.app.config import Settings
from semidae.app.jobs import registry
from tests.support import fakes
from semidae.app.main import create_app
from tests.support.jobs import TERMINAL, wait_job

TIMEOUT_S = 30.0

CSV = "t,alpha_deg,A_deg,beta_deg\n" + "".join(
    f"{round(419 + 0.2 * k, 6)!r},{40 + (k % 4) * 5},{10.0 + 0.5 * k},{30.0 - k}\n" for k in range(6)
)


@pytest.fixture(autouse=True)
def fake_kinds():
    for name, fn in (("sleep", fakes.sleep), ("fail", fakes.fail), ("crash", fakes.crash),
                     ("bad_file", fakes.bad_file)):
        registry.register_kind(name, fn)
    registry.EXTRA["synth"] = fakes.synth_like
    yield
    for name in ("sleep", "fail", "crash", "bad_file", "synth", "strict"):
        registry.unregister_kind(name)


def make_client(tmp_path: Path, **overrides) -> TestClient:
    settings = Settings(data_dir=tmp_path / "data", **overrides)
    return TestClient(create_app(settings), base_url="http://localhost")


@pytest.fixture
def client(tmp_path):
    with make_client(tmp_path) as c:
        yield c


def wait(client, job_id, until=TERMINAL, timeout=TIMEOUT_S):
    return wait_job(client.get, job_id, until, timeout)


def submit(client, kind, **params):
    r = client.post("/api/jobs", json={"kind": kind, "params": params})
    assert r.status_code == 202, r.text
    return r.json()


def loc_of(response):
    detail = response.json()["detail"]
    assert isinstance(detail, list), detail
    return detail[0]["loc"], detail[0]["msg"]


def upload(client, text=CSV, name="run1.csv"):
    return client.post("/api/recordings", files={"file": (name, text.encode(), "text/csv")})


# ---------------------------------------------------------------- health, docs


def test_health_reports_executor_and_counts(client):
    body = client.get("/api/health").json()
    assert body["status"] == "ok" and body["executor"] == "local"
    assert body["queued"] == 0 and body["running"] == 0 and body["auth_required"] is False


def test_openapi_lists_every_resource(client):
    paths = client.get("/openapi.json").json()["paths"]
    for p in ("/api/models", "/api/models/{model_id}", "/api/recordings", "/api/recordings/{rec_id}/csv",
              "/api/recordings/synthetic", "/api/jobs", "/api/jobs/{job_id}", "/api/jobs/{job_id}/result",
              "/api/jobs/{job_id}/files/{name}", "/api/jobs/{job_id}/events", "/api/health"):
        assert p in paths
    docs = client.get("/docs")
    assert docs.status_code == 200
    # every script, style and icon of the API docs from this server (no CDN), and each one served
    urls = re.findall(r'(?:src|href)="([^"]+)"', docs.text)
    assert len(urls) == 3 and all(u.startswith("/vendor/api-docs/") for u in urls), urls
    for u in urls:
        assert client.get(u).status_code == 200 and int(client.get(u).headers["content-length"]) > 500


def test_unknown_api_path_is_json_404(client):
    r = client.get("/api/nothing-here")
    assert r.status_code == 404 and "detail" in r.json()


# ---------------------------------------------------------------- models


def test_paper_model_is_built_in_and_undeletable(client):
    models = client.get("/api/models").json()
    assert models[0]["id"] == "paper" and models[0]["builtin"] is True
    assert isinstance(client.get("/api/models/paper").json()["description"], dict)
    r = client.delete("/api/models/paper")
    assert r.status_code == 409 and "paper" in r.json()["detail"]


def test_model_create_read_list_delete(client):
    body = client.get("/api/models/paper").json()["description"]
    r = client.post("/api/models", json={"name": "copy of paper", "description": body})
    assert r.status_code == 201, r.text
    mid = r.json()["id"]
    assert client.get(f"/api/models/{mid}").json()["description"] == body
    assert [m["id"] for m in client.get("/api/models").json()] == ["paper", "reentry", mid]
    assert client.delete(f"/api/models/{mid}").status_code == 204
    assert client.get(f"/api/models/{mid}").status_code == 404
    assert client.delete(f"/api/models/{mid}").status_code == 404


@pytest.mark.parametrize("payload, field", [
    ({"description": {}}, ["body", "name"]),
    ({"name": "x"}, ["body", "description"]),
    ({"name": "x", "description": [1, 2]}, ["body", "description"]),
    ({"name": "", "description": {}}, ["body", "name"]),
    ({"name": "x", "description": {}, "extra": 1}, ["body", "extra"]),
])
def test_model_create_rejects_bad_bodies(client, payload, field):
    r = client.post("/api/models", json=payload)
    assert r.status_code == 422
    assert loc_of(r)[0] == field
    assert [m["id"] for m in client.get("/api/models").json()] == ["paper", "reentry"]


def test_model_create_reports_core_validation_with_the_field(client, monkeypatch):
    from semidae.app.descriptions import DescriptionError
    from semidae.app.routers import models as models_router

    def reject(body):
        raise DescriptionError([{"loc": ["modules", 0, "hidden"], "msg": "must be >= 1", "type": "greater_than"}])

    monkeypatch.setattr(models_router, "validate_description", reject)
    r = client.post("/api/models", json={"name": "x", "description": {"modules": [{"hidden": 0}]}})
    assert r.status_code == 422
    assert loc_of(r) == (["body", "description", "modules", 0, "hidden"], "must be >= 1")


def test_malformed_json_is_422_not_500(client):
    r = client.post("/api/models", content=b"{not json", headers={"Content-Type": "application/json"})
    assert r.status_code == 422


# ---------------------------------------------------------------- recordings


def test_recording_upload_list_read_download_delete(client):
    r = upload(client)
    assert r.status_code == 201, r.text
    rec = r.json()
    assert rec["name"] == "run1" and rec["rows"] == 6
    assert rec["columns"] == ["t", "alpha_deg", "A_deg", "beta_deg"]
    assert rec["dt_s"] == pytest.approx(0.2, rel=1e-9) and rec["t0_s"] == pytest.approx(419.0)
    assert [x["id"] for x in client.get("/api/recordings").json()] == [rec["id"]]
    data = client.get(f"/api/recordings/{rec['id']}").json()["data"]
    assert data["alpha_deg"] == [40, 45, 50, 55, 40, 45]
    assert data["A_deg"] == pytest.approx([10.0 + 0.5 * k for k in range(6)], abs=1e-12)
    dl = client.get(f"/api/recordings/{rec['id']}/csv")
    assert dl.status_code == 200 and dl.content == CSV.encode()
    assert dl.headers["content-type"].startswith("text/csv")
    assert client.delete(f"/api/recordings/{rec['id']}").status_code == 204
    assert client.get(f"/api/recordings/{rec['id']}").status_code == 404
    assert client.get(f"/api/recordings/{rec['id']}/csv").status_code == 404
    assert client.delete(f"/api/recordings/{rec['id']}").status_code == 404


@pytest.mark.parametrize("text, where", [
    ("", None),
    ("t,alpha_deg\n419,40\n", None),                           # a single row
    ("t,alpha_deg\n419,40\n419.2,abc\n", "line 3"),            # non-numeric cell
    ("t,alpha_deg,foo\n419,40,1\n419.2,41,2\n", "foo"),        # unknown column
    ("t,alpha_deg\n419,40\n419.2,nan\n", "line 3"),            # NaN
    ("t,alpha_deg\n419,40\n419.2,41\n419.3,42\n", None),       # non-uniform t
    ("t,alpha_deg,H_m\n419,40,-5\n419.2,41,-5\n", "H_m"),      # negative altitude
    ("t,alpha_deg\n419,0.7\n419.2,0.8\n", "alpha_deg"),        # radians in a _deg column
])
def test_bad_uploads_are_422_naming_the_defect_and_store_nothing(client, text, where):
    r = upload(client, text)
    assert r.status_code == 422, r.text
    loc, msg = loc_of(r)
    assert loc == ["body", "file"]
    if where:
        assert where in msg
    assert client.get("/api/recordings").json() == []


def test_upload_without_file_field_is_422(client):
    r = client.post("/api/recordings", data={"name": "x"})
    assert r.status_code == 422 and loc_of(r)[0] == ["body", "file"]


def test_upload_over_the_size_limit_is_413(tmp_path):
    with make_client(tmp_path, max_upload_bytes=200) as c:
        big = "t,alpha_deg\n" + "".join(f"{419 + k},{40 + k % 3}\n" for k in range(100))
        r = upload(c, big)
        assert r.status_code == 413 and "200 bytes" in json.dumps(r.json()["detail"])
        assert c.get("/api/recordings").json() == []


def test_unknown_recording_ids_are_404(client):
    for path in ("/api/recordings/0123456789abcdef", "/api/recordings/not-an-id", "/api/recordings/x/csv"):
        assert client.get(path).status_code == 404


def test_synthetic_recording_runs_a_job_and_stores_its_csv(client):
    r = client.post("/api/recordings/synthetic", json={"rows": 7})
    assert r.status_code == 202 and r.json()["kind"] == "synth"
    job = wait(client, r.json()["id"])
    assert job["status"] == "succeeded", job
    result = client.get(f"/api/jobs/{job['id']}/result").json()["result"]
    ids = result["recording_ids"]
    assert len(ids) == 1  # the truth table has no alpha_deg: a plain file, not a recording
    assert "alpha_deg" in result["unregistered"]["truth.csv"]
    rec = client.get(f"/api/recordings/{ids[0]}").json()
    assert rec["rows"] == 7 and rec["source_job"] == job["id"] and rec["name"] == "synthetic"
    assert client.get(f"/api/jobs/{job['id']}/files/truth.csv").status_code == 200


# ---------------------------------------------------------------- jobs: happy path


def test_job_lifecycle_result_files_and_events(client):
    r = client.post("/api/jobs", json={"kind": "sleep", "params": {"seconds": 0.3, "ticks": 3}})
    assert r.status_code == 202 and r.headers["location"] == f"/api/jobs/{r.json()['id']}"
    job = r.json()
    assert job["status"] == "queued" and job["progress"] == 0
    done = wait(client, job["id"])
    assert done["status"] == "succeeded" and done["progress"] == 1.0 and done["error"] is None
    assert done["files"] == ["echo.json", "table.csv"]
    assert done["started_at"] <= done["finished_at"]
    result = client.get(f"/api/jobs/{job['id']}/result").json()
    assert result["result"]["ticks"] == 3
    f = client.get(f"/api/jobs/{job['id']}/files/table.csv")
    assert f.status_code == 200 and f.text.startswith("t,alpha_deg") and f.headers["content-type"].startswith("text/csv")
    assert json.loads(client.get(f"/api/jobs/{job['id']}/files/echo.json").text) == {"seconds": 0.3, "ticks": 3}

    stream = client.get(f"/api/jobs/{job['id']}/events")
    assert stream.headers["content-type"].startswith("text/event-stream")
    events = [e for e in (json.loads(line[6:]) for line in stream.text.splitlines() if line.startswith("data: {"))
              if "seq" in e]
    seqs = [e["seq"] for e in events]
    assert seqs == list(range(1, len(seqs) + 1))
    assert [e["iteration"] for e in events if e["type"] == "loss"] == [1, 2, 3]
    statuses = [e["status"] for e in events if e["type"] == "status"]
    assert statuses == ["queued", "running", "succeeded"]
    assert "event: end" in stream.text

    later = client.get(f"/api/jobs/{job['id']}/events", params={"after": seqs[-2], "format": "json"}).json()
    assert [e["seq"] for e in later] == [seqs[-1]]
    resumed = client.get(f"/api/jobs/{job['id']}/events", headers={"Last-Event-ID": str(seqs[-2])})
    assert f"id: {seqs[-1]}" in resumed.text and f"id: {seqs[-2]}\n" not in resumed.text


def test_job_list_filters_by_kind_and_status(client):
    a = submit(client, "sleep", seconds=0.05)
    b = submit(client, "fail")
    wait(client, a["id"]), wait(client, b["id"])
    ids = lambda **q: [j["id"] for j in client.get("/api/jobs", params=q).json()]  # noqa: E731
    assert ids() == [b["id"], a["id"]]
    assert ids(kind="sleep") == [a["id"]]
    assert ids(status="failed") == [b["id"]]
    assert ids(kind="sleep", status="failed") == []
    r = client.get("/api/jobs", params={"status": "exploded"})
    assert r.status_code == 422 and loc_of(r)[0] == ["query", "status"]


def test_ids_are_translated_before_the_job_runs(client):
    rec = upload(client).json()
    job = submit(client, "sleep", seconds=0.01, recording=rec["id"], recordings=[rec["id"]], model="paper")
    assert job["params"]["recording"] == rec["id"]  # the job shows what was asked
    wait(client, job["id"])
    seen = client.get(f"/api/jobs/{job['id']}/result").json()["result"]["params"]
    assert Path(seen["recording"]).read_text() == CSV and os.path.isabs(seen["recording"])
    assert seen["recordings"] == [seen["recording"]]
    assert seen["model"] == client.get("/api/models/paper").json()["description"]


# ---------------------------------------------------------------- jobs: bad input


@pytest.mark.parametrize("body, loc", [
    ({"kind": "teleport"}, ["body", "kind"]),
    ({"params": {}}, ["body", "kind"]),
    ({"kind": "sleep", "params": []}, ["body", "params"]),
    ({"kind": "sleep", "params": {"steps": 10**9}}, ["body", "params", "steps"]),
    ({"kind": "sleep", "params": {"steps": 0}}, ["body", "params", "steps"]),
    ({"kind": "sleep", "params": {"steps": -5}}, ["body", "params", "steps"]),
    ({"kind": "sleep", "params": {"steps": "many"}}, ["body", "params", "steps"]),
    ({"kind": "sleep", "params": {"alpha_deg": [40.0] * 20002}}, ["body", "params", "alpha_deg"]),
    ({"kind": "sleep", "params": {"recording": "0123456789abcdef"}}, ["body", "params", "recording"]),
    ({"kind": "sleep", "params": {"recordings": ["../../etc/passwd"]}}, ["body", "params", "recordings", 0]),
    ({"kind": "sleep", "params": {"recording": 5}}, ["body", "params", "recording"]),
    ({"kind": "sleep", "params": {"model": "no-such-model"}}, ["body", "params", "model"]),
    ({"kind": "sleep", "params": {"model": 3}}, ["body", "params", "model"]),
    ({"kind": "sleep", "params": {"trajectories": 1000}}, ["body", "params"]),
])
def test_bad_job_submissions_are_422_naming_the_field(client, body, loc):
    r = client.post("/api/jobs", json=body)
    assert r.status_code == 422, r.text
    assert loc_of(r)[0] == loc
    assert client.get("/api/jobs").json() == []


def test_kind_validator_errors_name_the_field(client):
    class TaskInputError(ValueError):
        def __init__(self, field, message):
            super().__init__(message)
            self.field, self.message = field, message

    def strict(params):
        if params.get("dt", 0.2) <= 0:
            raise TaskInputError("params.dt", "must be positive (seconds)")
        return {**params, "dt": params.get("dt", 0.2)}

    registry.register_kind("strict", fakes.sleep, validate=strict)
    r = client.post("/api/jobs", json={"kind": "strict", "params": {"dt": -1}})
    assert r.status_code == 422 and loc_of(r) == (["body", "params", "dt"], "must be positive (seconds)")
    ok = submit(client, "strict", seconds=0.01)
    wait(client, ok["id"])
    assert client.get(f"/api/jobs/{ok['id']}/result").json()["result"]["params"]["dt"] == 0.2


def test_unknown_job_ids_are_404(client):
    for path in ("/api/jobs/0123456789abcdef", "/api/jobs/zz", "/api/jobs/0123456789abcdef/result",
                 "/api/jobs/0123456789abcdef/events", "/api/jobs/0123456789abcdef/files/x.csv"):
        assert client.get(path).status_code == 404, path
    assert client.delete("/api/jobs/0123456789abcdef").status_code == 404


# ---------------------------------------------------------------- jobs: faults and limits


def test_failed_job_reports_the_error_and_has_no_result(client):
    job = wait(client, submit(client, "fail", message="alpha_deg[3]: out of range")["id"])
    assert job["status"] == "failed" and job["error"] == "alpha_deg[3]: out of range"
    r = client.get(f"/api/jobs/{job['id']}/result")
    assert r.status_code == 409 and "out of range" in r.json()["detail"]
    assert client.get(f"/api/jobs/{job['id']}/files/table.csv").status_code == 409


def test_killed_worker_fails_only_its_job(client):
    crash = submit(client, "crash", delay=0.2)
    other = submit(client, "sleep", seconds=1.0, ticks=4)
    crashed = wait(client, crash["id"])
    assert crashed["status"] == "failed" and "SIGKILL" in crashed["error"]
    assert wait(client, other["id"])["status"] == "succeeded"
    assert client.get("/api/health").json()["status"] == "ok"


def test_job_declaring_a_file_it_did_not_write_fails(client):
    job = wait(client, submit(client, "bad_file")["id"])
    assert job["status"] == "failed" and "did not write" in job["error"]


def test_cancel_queued_running_and_finished_jobs(tmp_path):
    with make_client(tmp_path, max_concurrent_jobs=1) as c:
        running = submit(c, "sleep", seconds=30, ticks=300)
        queued = submit(c, "sleep", seconds=0.01)
        wait(c, running["id"], until=("running",))
        r = c.delete(f"/api/jobs/{queued['id']}")
        assert r.status_code == 200 and r.json()["status"] == "cancelled"
        r = c.delete(f"/api/jobs/{running['id']}")
        assert r.status_code == 200 and r.json()["status"] == "cancelled"
        assert c.get(f"/api/jobs/{running['id']}/result").status_code == 409
        after = submit(c, "sleep", seconds=0.01)  # the slot was freed
        assert wait(c, after["id"])["status"] == "succeeded"
        r = c.delete(f"/api/jobs/{after['id']}")
        assert r.status_code == 409 and "succeeded" in r.json()["detail"]
        assert c.get(f"/api/jobs/{queued['id']}").json()["started_at"] is None


def test_wall_time_limit_stops_and_marks_the_job(tmp_path):
    with make_client(tmp_path, job_wall_time_s=0.5) as c:
        job = wait(c, submit(c, "sleep", seconds=30, ticks=300)["id"])
        assert job["status"] == "failed" and "wall-time limit of 0.5 s" in job["error"]


def test_queue_limit_is_429(tmp_path):
    with make_client(tmp_path, max_queued_jobs=2, max_concurrent_jobs=1) as c:
        first = submit(c, "sleep", seconds=30, ticks=300)
        wait(c, first["id"], until=("running",))
        submit(c, "sleep", seconds=0.01)
        submit(c, "sleep", seconds=0.01)
        r = c.post("/api/jobs", json={"kind": "sleep", "params": {}})
        assert r.status_code == 429 and "limit 2" in r.json()["detail"] and r.headers["retry-after"]
        assert len(c.get("/api/jobs").json()) == 3


def test_concurrency_limit_holds(tmp_path):
    with make_client(tmp_path, max_concurrent_jobs=1) as c:
        jobs = [submit(c, "sleep", seconds=0.2, ticks=2) for _ in range(3)]
        ids = {j["id"] for j in jobs}
        peak = 0
        while True:
            # one request, one snapshot of the store: three GETs in a row can see a job still
            # running and the next one already started (observed on a loaded CI machine)
            states = [j["status"] for j in c.get("/api/jobs").json() if j["id"] in ids]
            assert len(states) == 3
            peak = max(peak, states.count("running"))
            if all(s == "succeeded" for s in states):
                break
            assert not any(s in ("failed", "cancelled") for s in states), states
            time.sleep(0.02)
        assert peak == 1


def test_hostile_event_types_cannot_break_the_stream(client):
    store = client.app.state.store
    job = submit(client, "sleep", seconds=0.01)
    wait(client, job["id"])
    store.add_event(job["id"], {"type": "loss\ndata: forged", "seq": 999, "train": 1.0})
    text = client.get(f"/api/jobs/{job['id']}/events").text
    assert "\ndata: forged" not in text and "event: message\n" in text
    last = client.get(f"/api/jobs/{job['id']}/events", params={"format": "json"}).json()[-1]
    assert last["seq"] != 999 and last["train"] == 1.0


def listed_bad_recording(params, out_dir, progress):
    """A recording-producing kind that names a file that is not a valid recording."""
    (Path(out_dir) / "rec.csv").write_text("t,alpha_deg\n419,abc\n419.2,41\n")
    return {"files": ["rec.csv"], "recordings": ["rec.csv"]}


def test_explicitly_listed_recordings_must_be_valid(client):
    registry.register_kind("strict", listed_bad_recording, registers_recordings=True)
    job = wait(client, submit(client, "strict")["id"])
    assert job["status"] == "failed" and "rec.csv is not a valid recording" in job["error"]
    assert "line 2" in job["error"] and client.get("/api/recordings").json() == []
