"""The Dask executor on a real dask.distributed LocalCluster (worker processes, not threads):
the same job semantics as the local backend - progress events, results, files, failures,
cancellation, a killed worker - on both stores (SQLite; PostgreSQL when a test server is
configured). The workers never touch the store: inputs and outputs travel through Dask
(tests/test_app_dask_isolated.py proves it with a worker that cannot see the data directory)."""
from __future__ import annotations

import contextlib
import json
import os
import time

import pytest

distributed = pytest.importorskip("distributed")

from fastapi.testclient import TestClient  # noqa: E402

from semidae.app.config import Settings  # noqa: E402
from semidae.app.main import create_app  # noqa: E402
from tests.support.jobs import TERMINAL, wait_job
from tests.support import postgres
from tests.support.postgres import fresh_database

#: a cluster, a property-based fuzzer or fresh processes: outside the quick loop (pytest -m 'not slow')
pytestmark = pytest.mark.slow

TIMEOUT_S = 60.0
KINDS = {"sleep": "tests.support.fakes:sleep", "fail": "tests.support.fakes:fail", "crash": "tests.support.fakes:crash",
         "synth": "tests.support.fakes:synth_like", "read_input": "tests.support.fakes:read_input"}


@pytest.fixture(scope="module")
def cluster():
    import dask

    # a task that kills its worker fails at once instead of being retried on restarted workers
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                      dashboard_address=None, worker_dashboard_address=None) as c:
            yield c


@pytest.fixture(params=["sqlite", "postgres"])
def client(cluster, tmp_path, request):
    with contextlib.ExitStack() as stack:
        url = stack.enter_context(fresh_database()) if request.param == "postgres" else None
        settings = Settings(data_dir=tmp_path / "data", dask_scheduler=cluster.scheduler_address, extra_kinds=KINDS,
                            database_url=url)
        yield stack.enter_context(TestClient(create_app(settings), base_url="http://localhost"))


def wait(client, job_id, until=TERMINAL):
    return wait_job(client.get, job_id, until, TIMEOUT_S)


def submit(client, kind, **params):
    r = client.post("/api/jobs", json={"kind": kind, "params": params})
    assert r.status_code == 202, r.text
    return r.json()["id"]


def test_job_runs_on_the_cluster_end_to_end(client):
    assert client.get("/api/health").json()["executor"] == "dask"
    job_id = submit(client, "sleep", seconds=0.2, ticks=2)
    job = wait(client, job_id)
    assert job["status"] == "succeeded", job
    assert client.get(f"/api/jobs/{job_id}/result").json()["result"]["ticks"] == 2
    assert client.get(f"/api/jobs/{job_id}/files/table.csv").text.startswith("t,alpha_deg")
    events = client.get(f"/api/jobs/{job_id}/events", params={"format": "json"}).json()
    assert [e["iteration"] for e in events if e["type"] == "loss"] == [1, 2]
    assert [e["status"] for e in events if e["type"] == "status"] == ["queued", "running", "succeeded"]


def test_failure_on_the_cluster_is_reported_in_words(client):
    job = wait(client, submit(client, "fail", message="dt: must be positive"))
    assert job["status"] == "failed" and job["error"] == "dt: must be positive"


def test_killed_dask_worker_fails_only_its_job(cluster, tmp_path):
    # once per cluster (a worker restart is slow on a busy machine): on PostgreSQL when a test
    # server is configured; tests/test_app_dask_isolated.py kills a worker on SQLite
    with contextlib.ExitStack() as stack:
        url = stack.enter_context(fresh_database()) if os.environ.get(postgres.ENV) else None
        settings = Settings(data_dir=tmp_path / "data", dask_scheduler=cluster.scheduler_address, extra_kinds=KINDS,
                            database_url=url)
        client = stack.enter_context(TestClient(create_app(settings), base_url="http://localhost"))
        job = wait(client, submit(client, "crash", delay=0.1))
        assert job["status"] == "failed" and "KilledWorker" in job["error"], job
        # the nanny restarts the worker; the cluster and the server keep going
        job = wait_job(client.get, submit(client, "sleep", seconds=0.05), TERMINAL, 3 * TIMEOUT_S)
        assert job["status"] == "succeeded"


def test_cancel_stops_the_cluster_task(client):
    slow = submit(client, "sleep", seconds=60, ticks=600)
    wait(client, slow, until=("running",))
    deadline = time.monotonic() + TIMEOUT_S
    while client.get(f"/api/jobs/{slow}").json()["progress"] == 0:
        assert time.monotonic() < deadline
        time.sleep(0.05)
    r = client.delete(f"/api/jobs/{slow}")
    assert r.status_code == 200 and r.json()["status"] == "cancelled"
    # one worker thread: the next job can only run once the cancelled one has really stopped
    nxt = wait(client, submit(client, "sleep", seconds=0.05))
    assert nxt["status"] == "succeeded"
    assert wait(client, slow)["status"] == "cancelled"


def test_synthetic_recording_from_a_cluster_worker(client):
    r = client.post("/api/recordings/synthetic", json={"rows": 5})
    job = wait(client, r.json()["id"])
    assert job["status"] == "succeeded", job
    ids = client.get(f"/api/jobs/{job['id']}/result").json()["result"]["recording_ids"]
    assert json.loads(json.dumps(client.get(f"/api/recordings/{ids[0]}").json()))["rows"] == 5


def test_unreachable_scheduler_keeps_jobs_queued(tmp_path):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # nothing listens here once the socket is closed
    settings = Settings(data_dir=tmp_path / "data", dask_scheduler=f"tcp://127.0.0.1:{port}", extra_kinds=KINDS)
    with TestClient(create_app(settings), base_url="http://localhost") as c:
        health = c.get("/api/health").json()
        assert health["status"] == "degraded" and "cannot reach the Dask scheduler" in health["problem"]
        job_id = submit(c, "sleep", seconds=0.01)
        time.sleep(0.5)
        assert c.get(f"/api/jobs/{job_id}").json()["status"] == "queued"


def test_wall_time_limit_stops_the_cluster_task(cluster, tmp_path):
    settings = Settings(data_dir=tmp_path / "data", dask_scheduler=cluster.scheduler_address, extra_kinds=KINDS,
                        job_wall_time_s=1.0)
    with TestClient(create_app(settings), base_url="http://localhost") as c:
        job = wait(c, submit(c, "sleep", seconds=60, ticks=600))
        assert job["status"] == "failed" and "wall-time limit of 1 s" in job["error"], job
        # the flag reached the task: the single worker thread is free for the next job
        assert wait(c, submit(c, "sleep", seconds=0.05))["status"] == "succeeded"


@pytest.mark.parametrize("scatter", [False, True], ids=["inside-the-task", "scattered"])
def test_recordings_travel_to_the_worker_as_bytes(client, monkeypatch, scatter):
    from semidae.app.jobs import dask_executor

    if scatter:
        monkeypatch.setattr(dask_executor, "SCATTER_MIN_BYTES", 0)
    csv = "t,alpha_deg,A_deg\n" + "".join(f"{419 + 0.2 * k!r},{40 + k % 3},{10 + 0.1 * k!r}\n" for k in range(50))
    rec = client.post("/api/recordings", files={"file": ("r.csv", csv.encode(), "text/csv")}).json()["id"]
    job = wait(client, submit(client, "read_input", recording=rec))
    assert job["status"] == "succeeded", job
    assert client.get(f"/api/jobs/{job['id']}/result").json()["result"] == {
        "bytes": len(csv.encode()), "first_line": "t,alpha_deg,A_deg"}
