"""The store's contract, run against both backends: SQLite (embedded) and PostgreSQL (shared).

Every test takes ``open_store(server_id, data_dir=None)``, which opens a store on the same
database for each call (SQLite: one data directory; PostgreSQL: one fresh database, each
server with its own data directory as a cache). PostgreSQL cases skip without a server
(``SEMIDAE_TEST_DATABASE_URL``, see tests/support/postgres.py).
"""
from __future__ import annotations

import shutil
import sqlite3
import threading
import time

import pytest

from semidae.app import store as store_mod
from semidae.app.store import (CANCELLED, FAILED, INTERRUPTED, QUEUED, RUNNING, SUCCEEDED, Store, StoreError,
                               StoreLocator, open_store)
from tests.support.postgres import fresh_database


@pytest.fixture(params=["sqlite", "postgres"])
def backend(request):
    return request.param


@pytest.fixture
def make_store(backend, tmp_path):
    opened = []
    url_cm = fresh_database() if backend == "postgres" else None
    url = url_cm.__enter__() if url_cm else None

    def make(server_id: str = "server-a", data_dir=None):
        if data_dir is None:
            data_dir = tmp_path / (server_id if url else "data")
        s = open_store(StoreLocator(str(data_dir), url, server_id)).open()
        opened.append(s)
        return s

    yield make
    for s in opened:
        s.close()
    if url_cm:
        url_cm.__exit__(None, None, None)


@pytest.fixture
def store(make_store):
    return make_store()


def staged(store, job_id, token, files: dict[str, bytes]):
    staging = store.staging_dir(job_id, token)
    staging.mkdir(parents=True)
    for name, data in files.items():
        (staging / name).write_bytes(data)
    return staging


def test_models_round_trip(store):
    a = store.add_model("a", {"states": ["A"], "k": 1.5})
    b = store.add_model("b", {"x": [1, 2]})
    assert store.get_model(a["id"]) == a
    assert [m["id"] for m in store.list_models()] == [a["id"], b["id"]]
    assert store.delete_model(a["id"]) and not store.delete_model(a["id"])
    assert store.get_model(a["id"]) is None


def test_recordings_keep_their_bytes_and_survive_a_lost_cache(store, make_store, tmp_path):
    data = b"t,alpha_deg\n0.0,40.0\n0.2,41.0\n"
    rec = store.add_recording("run1", data, {"rows": 2}, source_job=None)
    assert store.get_recording(rec["id"])["meta"] == {"rows": 2}
    assert store.recording_bytes(rec["id"]) == data
    assert [r["id"] for r in store.list_recordings()] == [rec["id"]]
    if isinstance(store, Store):
        assert store.recording_path(rec["id"]).read_bytes() == data
    else:  # another server with an empty cache reads the same bytes from the database
        other = make_store("server-b")
        assert other.recording_bytes(rec["id"]) == data
        shutil.rmtree(store.recordings_dir)
        assert store.recording_bytes(rec["id"]) == data
    assert store.delete_recording(rec["id"])
    assert store.get_recording(rec["id"]) is None
    with pytest.raises(FileNotFoundError):
        store.recording_bytes(rec["id"])


def test_job_life_with_events_and_outputs(store, make_store):
    job = store.create_job("sleep", {"seconds": 1}, {"seconds": 1.0})
    assert job["status"] == QUEUED and store.count_jobs(QUEUED) == 1
    claimed, token = store.claim_next()
    assert claimed["id"] == job["id"] and claimed["status"] == RUNNING and claimed["owner"] == "server-a"
    assert store.claim_next() is None
    assert store.report_progress(job["id"], token, 0.5, "half", {"type": "loss", "iteration": 1})
    assert not store.report_progress(job["id"], "not-the-token", 0.6, "x")
    assert store.still_mine(job["id"], token) and not store.still_mine(job["id"], "other")
    staging = staged(store, job["id"], token, {"table.csv": b"t\n0\n", "result.json": b"{}"})
    result = {"files": ["table.csv"], "value": 2.5}
    assert store.publish(job["id"], token, staging, result)
    assert not store.finish(job["id"], token, FAILED, error="late")  # terminal: a late word is ignored
    done = store.get_job(job["id"])
    assert done["status"] == SUCCEEDED and done["progress"] == 1.0 and done["result"] == result
    assert done["files"] == ["table.csv"] and done["exec_params"] == {"seconds": 1.0}
    assert store.output_file(job["id"], "table.csv").read_bytes() == b"t\n0\n"
    assert store.output_file(job["id"], "absent.csv") is None
    if not isinstance(store, Store):  # the files are in the database, not only in this server's folder
        assert make_store("server-b").output_file(job["id"], "table.csv").read_bytes() == b"t\n0\n"
    events = store.events(job["id"])
    assert [e["seq"] for e in events] == list(range(1, len(events) + 1))
    assert [e.get("status") for e in events if e["type"] == "status"] == [QUEUED, RUNNING, SUCCEEDED]
    assert [e["iteration"] for e in events if e["type"] == "loss"] == [1]
    assert store.events(job["id"], after=events[-2]["seq"]) == events[-1:]
    assert [j["id"] for j in store.list_jobs(status=SUCCEEDED)] == [job["id"]]
    assert "result" not in store.get_job(job["id"], full=False)


def test_claim_is_oldest_first_and_each_job_goes_to_one_claimer(make_store):
    stores = [make_store(f"server-{k}") for k in range(4)]
    ids = [stores[0].create_job("sleep", {"n": i}, {"n": i})["id"] for i in range(40)]
    got: list[list[str]] = [[] for _ in stores]

    def claimer(k):
        while (c := stores[k].claim_next()) is not None:
            got[k].append(c[0]["id"])

    threads = [threading.Thread(target=claimer, args=(k,)) for k in range(len(stores))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    claimed = [j for g in got for j in g]
    assert sorted(claimed) == sorted(ids) and len(set(claimed)) == len(ids)
    for k, g in enumerate(got):  # each claimer took its share oldest first
        assert g == sorted(g, key=ids.index)
        assert all(stores[0].get_job(j)["owner"] == f"server-{k}" for j in g)


def test_cancel_queued_and_running(store):
    queued = store.create_job("sleep", {}, {})
    assert store.request_cancel(queued["id"]) == CANCELLED
    job = store.create_job("sleep", {}, {})
    _, token = store.claim_next()
    assert store.request_cancel(job["id"]) == RUNNING
    assert store.get_job(job["id"])["cancel_requested"] is True
    assert not store.report_progress(job["id"], token, 0.5, "refused after the cancel")
    assert store.mark(job["id"], CANCELLED, "cancelled by request", only_from=(RUNNING,), token=token)
    assert not store.mark(job["id"], FAILED, "too late")
    assert store.request_cancel("0123456789abcdef") is None


def test_recovery_interrupts_own_and_dead_servers_jobs_only(make_store):
    a, b, c = make_store("server-a"), make_store("server-b"), make_store("server-c")
    for s in (a, b, c):
        s.heartbeat()
    jobs = {}
    for s in (a, b, c):
        jobs[s.server_id] = s.create_job("sleep", {}, {})["id"]
        s.claim_next()
    queued = a.create_job("sleep", {}, {})["id"]
    # server-c stops beating: 60 s ago as far as the others can tell
    with c._tx() as conn:
        conn.execute("UPDATE servers SET heartbeat_at=? WHERE id=?", (time.time() - 60, "server-c"))
    restarted_a = make_store("server-a", data_dir=a.data_dir)
    assert sorted(restarted_a.recover("restart")) == sorted([jobs["server-a"], jobs["server-c"]])
    assert a.get_job(jobs["server-b"])["status"] == RUNNING  # a live server's job is left alone
    assert a.get_job(jobs["server-a"])["status"] == INTERRUPTED
    assert a.get_job(queued)["status"] == QUEUED
    assert b.recover("look again", own=False) == []


def test_reopening_is_idempotent_and_records_migrations(store, make_store):
    store.create_job("sleep", {}, {})
    again = make_store("server-a", data_dir=store.data_dir)
    assert again.count_jobs(QUEUED) == 1
    versions = [r["version"] for r in again._all("SELECT version FROM schema_migrations ORDER BY version")]
    assert versions == list(range(1, len(again._MIGRATIONS) + 1))


def test_an_sqlite_store_from_before_migrations_is_upgraded(tmp_path):
    data = tmp_path / "data"
    data.mkdir()
    with sqlite3.connect(data / "semidae.sqlite3") as db:  # the schema as it was, one job running
        for sql in store_mod.SQLITE_MIGRATIONS[0]:
            db.execute(sql)
        db.execute("INSERT INTO jobs (id, kind, status, params, exec_params, created_at, run_token)"
                   " VALUES ('00000000000000aa','sleep','running','{}','{}',0,'t')")
    s = Store(data).open()
    assert s.recover("restart") == ["00000000000000aa"]
    assert s.get_job("00000000000000aa")["owner"] is None


MOUNTINFO = """\
22 28 0:21 / /proc rw,relatime - proc proc rw
28 1 8:1 / / rw,relatime - ext4 /dev/sda1 rw
40 28 0:50 / /srv/shared rw,relatime - nfs4 fileserver:/export rw,vers=4.2
41 40 8:2 / /srv/shared/local\\040disk rw,relatime - ext4 /dev/sdb1 rw
42 28 0:51 / /mnt/bucket rw,nosuid - fuse.s3fs s3fs rw,user_id=0
43 28 0:52 / /mnt/win rw - cifs //host/share rw
"""


@pytest.mark.parametrize("path, fstype", [
    ("/srv/shared/semidae", "nfs4"), ("/srv/shared/local disk/data", None), ("/mnt/bucket/x", "fuse.s3fs"),
    ("/mnt/win", "cifs"), ("/home/user/data", None), ("/srv/sharedx", None),
])
def test_network_filesystems_are_recognised(tmp_path, path, fstype):
    from semidae.app import netfs

    info = tmp_path / "mountinfo"
    info.write_text(MOUNTINFO)
    assert netfs.network_filesystem(path, str(info)) == fstype


def test_sqlite_on_a_network_filesystem_is_refused_with_the_reason(tmp_path, monkeypatch):
    from fastapi.testclient import TestClient

    from semidae.app import netfs
    from semidae.app.config import Settings
    from semidae.app.main import create_app

    data = tmp_path / "data"
    info = tmp_path / "mountinfo"
    info.write_text(f"28 1 8:1 / / rw - ext4 /dev/sda1 rw\n50 28 0:60 / {tmp_path} rw - nfs4 nas:/vol rw\n")
    monkeypatch.setattr(netfs, "MOUNTINFO", str(info))
    with pytest.raises(StoreError, match=r"network filesystem \(nfs4\).*SEMIDAE_DATABASE_URL=postgresql://"):
        Store(data).open()
    assert not (data / "semidae.sqlite3").exists()
    with pytest.raises(RuntimeError, match="network filesystem"):
        with TestClient(create_app(Settings(data_dir=data))):
            pass


def test_a_lost_database_connection_is_replaced(store, make_store):
    if isinstance(store, Store):
        pytest.skip("PostgreSQL only: SQLite has no server connection to lose")
    import psycopg

    pid = store._one("SELECT pg_backend_pid() AS pid")["pid"]
    other = make_store("server-b")
    other._one("SELECT pg_terminate_backend(?) AS done", (pid,))  # the database restarted, say
    with pytest.raises(psycopg.OperationalError):
        store.count_jobs(QUEUED)  # that request fails (the API answers 503 with the reason)
    assert store.count_jobs(QUEUED) == 0  # and the next one has a new connection
