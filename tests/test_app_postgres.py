"""The service on the PostgreSQL store: the API's job semantics unchanged (lifecycle, files,
events, cancellation, wall-time limit, killed worker, restart recovery), and several API
servers sharing one database and one queue, each job running exactly once.

The API tests are test_app_api's own, collected here again with ``SEMIDAE_DATABASE_URL``
pointing at a fresh database (Settings read it from the environment). Skip without a
PostgreSQL server (``SEMIDAE_TEST_DATABASE_URL``).
"""
from __future__ import annotations

import collections
import json
import signal

import httpx
import pytest

from semidae.app.store_pg import PostgresStore
from tests.support import loadtest
from tests.support.jobs import wait_job
from tests.support.postgres import fresh_database
from tests.test_app_api import (  # noqa: F401 - collected again, on PostgreSQL
    client, fake_kinds, test_cancel_queued_running_and_finished_jobs, test_failed_job_reports_the_error_and_has_no_result,
    test_ids_are_translated_before_the_job_runs, test_job_lifecycle_result_files_and_events,
    test_killed_worker_fails_only_its_job, test_synthetic_recording_runs_a_job_and_stores_its_csv,
    test_wall_time_limit_stops_and_marks_the_job)

TIMEOUT_S = 60.0


@pytest.fixture(autouse=True)
def database(monkeypatch):
    with fresh_database() as url:
        monkeypatch.setenv("SEMIDAE_DATABASE_URL", url)
        yield url


def test_the_service_runs_on_postgres(client, database):
    store = client.app.state.store
    assert isinstance(store, PostgresStore) and store.url == database
    assert not (store.data_dir / "semidae.sqlite3").exists()


def start(data_dir, port, url, server_id, **env):
    kinds = {"sleep": "tests.support.fakes:sleep", "tally": "tests.support.fakes:tally"}
    return loadtest.start_server(data_dir, port, {"SEMIDAE_DATABASE_URL": url, "SEMIDAE_SERVER_ID": server_id,
                                                  "SEMIDAE_EXTRA_KINDS": json.dumps(kinds), **env},
                                 timeout_s=TIMEOUT_S, capture_output=True)


def stop(proc, sig=signal.SIGTERM):
    proc.send_signal(sig)
    proc.wait(30)


@pytest.mark.slow
def test_two_servers_share_100_queued_jobs_each_runs_once(tmp_path, database):
    ports = [loadtest.free_port(), loadtest.free_port()]
    bases = [f"http://127.0.0.1:{p}" for p in ports]
    servers = [start(tmp_path / f"data{k}", ports[k], database, f"server-{k}",
                     SEMIDAE_MAX_QUEUED_JOBS="1000") for k in range(2)]
    tally = tmp_path / "tally.txt"
    try:
        ids = []
        for n in range(100):  # alternately to each server; either may run any of them
            r = httpx.post(f"{bases[n % 2]}/api/jobs", json={"kind": "tally", "params": {"n": n, "tally": str(tally)}})
            assert r.status_code == 202, r.text
            ids.append(r.json()["id"])
        for k, job_id in enumerate(ids):
            job = wait_job(lambda path: httpx.get(bases[k % 2] + path), job_id, timeout_s=TIMEOUT_S)
            assert job["status"] == "succeeded", job
        runs = collections.Counter(int(line.split()[0]) for line in tally.read_text().splitlines())
        assert runs == collections.Counter(range(100))  # every job ran, and only once
        store = PostgresStore(database, tmp_path / "probe").open()
        owners = collections.Counter(store.get_job(j)["owner"] for j in ids)
        assert set(owners) == {"server-0", "server-1"}, owners  # both servers took jobs from the queue
        for job_id in ids:  # claimed once: one 'running' status event each
            statuses = [e["status"] for e in store.events(job_id) if e["type"] == "status"]
            assert statuses == ["queued", "running", "succeeded"], (job_id, statuses)
        # a result is served by the server that did not run the job (bytes from the database)
        other = {"server-0": bases[1], "server-1": bases[0]}
        job_id = ids[0]
        served = httpx.get(f"{other[store.get_job(job_id)['owner']]}/api/jobs/{job_id}/result")
        assert served.json()["result"] == {"n": 0}
    finally:
        for s in servers:
            stop(s)


def test_sigkill_mid_job_then_restart_on_postgres(tmp_path, database):
    port = loadtest.free_port()
    base = f"http://127.0.0.1:{port}"
    server = start(tmp_path / "data", port, database, "server-a", SEMIDAE_MAX_CONCURRENT_JOBS="1")
    try:
        done = httpx.post(f"{base}/api/jobs", json={"kind": "sleep", "params": {"seconds": 0.1, "ticks": 2}}).json()
        wait_job(lambda p: httpx.get(base + p), done["id"], ("succeeded",), TIMEOUT_S)
        slow = httpx.post(f"{base}/api/jobs", json={"kind": "sleep", "params": {"seconds": 60, "ticks": 600}}).json()
        queued = httpx.post(f"{base}/api/jobs", json={"kind": "sleep", "params": {"seconds": 0.1}}).json()
        wait_job(lambda p: httpx.get(base + p), slow["id"], ("running",), TIMEOUT_S)
    finally:
        stop(server, signal.SIGKILL)
    # a new server, another host's data directory (empty cache), same id: its former life's job
    server = start(tmp_path / "elsewhere", port, database, "server-a")
    try:
        job = httpx.get(f"{base}/api/jobs/{slow['id']}").json()
        assert job["status"] == "interrupted" and "server stopped" in job["error"]
        assert wait_job(lambda p: httpx.get(base + p), queued["id"], timeout_s=TIMEOUT_S)["status"] == "succeeded"
        table = httpx.get(f"{base}/api/jobs/{done['id']}/files/table.csv")
        assert table.status_code == 200 and table.text.startswith("t,alpha_deg")
    finally:
        stop(server)
