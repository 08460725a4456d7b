"""Durability: the real server as a subprocess, SIGKILLed mid-job and restarted.

Checks that the store opens again, the job that was running is marked interrupted with a
reason (never left "running"), the queued job is run by the new server, a finished job's
result and files are intact, and the orphaned worker neither survives nor writes.
"""
from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from tests.support import loadtest
from tests.support.loadtest import free_port
from tests.support.jobs import wait_job

#: subprocesses, servers and whole benchmark scripts: outside the quick loop (pytest -m 'not slow')
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parent.parent
TIMEOUT_S = 30.0


def start_server(data_dir: Path, port: int) -> subprocess.Popen:
    return loadtest.start_server(data_dir, port, {"SEMIDAE_MAX_CONCURRENT_JOBS": "1",
                                                  "SEMIDAE_EXTRA_KINDS": json.dumps({"sleep": "tests.support.fakes:sleep"})},
                                 timeout_s=TIMEOUT_S, capture_output=True)


def wait(base, job_id, until):
    return wait_job(lambda path: httpx.get(base + path), job_id, until, TIMEOUT_S)


def children(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        text = (task / "children").read_text().split()
        out.extend(int(x) for x in text)
    return out


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False
    return state not in ("Z", "X")


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs Linux /proc")
def test_sigkill_mid_job_then_restart(tmp_path):
    data = tmp_path / "data"
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    server = start_server(data, port)
    try:
        done = httpx.post(f"{base}/api/jobs", json={"kind": "sleep", "params": {"seconds": 0.1, "ticks": 2}}).json()
        wait(base, done["id"], ("succeeded",))
        before = httpx.get(f"{base}/api/jobs/{done['id']}/result").json()
        table = httpx.get(f"{base}/api/jobs/{done['id']}/files/table.csv").content

        slow = httpx.post(f"{base}/api/jobs", json={"kind": "sleep", "params": {"seconds": 60, "ticks": 600}}).json()
        queued = httpx.post(f"{base}/api/jobs", json={"kind": "sleep", "params": {"seconds": 0.1}}).json()
        deadline = time.monotonic() + TIMEOUT_S
        while httpx.get(f"{base}/api/jobs/{slow['id']}").json()["progress"] == 0:
            assert time.monotonic() < deadline
            time.sleep(0.05)
        workers = children(server.pid)
        assert workers, "the running job should have a worker process"
    finally:
        server.send_signal(signal.SIGKILL)
        server.wait()

    deadline = time.monotonic() + 10
    while any(alive(w) for w in workers):
        assert time.monotonic() < deadline, "an orphaned worker outlived its server"
        time.sleep(0.1)
    # the dead server left the job "running": nothing has corrected it yet
    with sqlite3.connect(data / "semidae.sqlite3") as db:
        assert db.execute("SELECT status FROM jobs WHERE id=?", (slow["id"],)).fetchone()[0] == "running"

    server = start_server(data, port)
    try:
        job = httpx.get(f"{base}/api/jobs/{slow['id']}").json()
        assert job["status"] == "interrupted"
        assert "server stopped" in job["error"] and job["finished_at"] is not None
        assert httpx.get(f"{base}/api/jobs/{slow['id']}/result").status_code == 409
        assert not (data / "jobs" / slow["id"] / "out").exists()

        assert httpx.get(f"{base}/api/jobs/{done['id']}/result").json() == before
        assert httpx.get(f"{base}/api/jobs/{done['id']}/files/table.csv").content == table

        assert wait(base, queued["id"], ("succeeded", "failed"))["status"] == "succeeded"
        again = httpx.post(f"{base}/api/jobs", json={"kind": "sleep", "params": {"seconds": 0.05}}).json()
        assert wait(base, again["id"], ("succeeded", "failed"))["status"] == "succeeded"
        assert httpx.get(f"{base}/api/jobs/{slow['id']}").json()["status"] == "interrupted"
    finally:
        server.send_signal(signal.SIGTERM)
        server.wait(20)
    with sqlite3.connect(data / "semidae.sqlite3") as db:
        assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        assert db.execute("SELECT COUNT(*) FROM jobs WHERE status IN ('running')").fetchone()[0] == 0


def test_semidae_serve_and_orderly_shutdown(tmp_path):
    pytest.importorskip("semidae.core.interfaces.cli")
    data = tmp_path / "data"
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    env = {**os.environ, "SEMIDAE_EXTRA_KINDS": json.dumps({"sleep": "tests.support.fakes:sleep"}),
           "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.Popen([sys.executable, "-m", "semidae.core.interfaces.cli", "serve", "--port", str(port), "--data-dir", str(data)],
                            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + TIMEOUT_S
        while True:
            assert proc.poll() is None, proc.stdout.read().decode()
            try:
                if httpx.get(f"{base}/api/health", timeout=1).json()["status"] == "ok":
                    break
            except httpx.HTTPError:
                pass
            assert time.monotonic() < deadline, "semidae serve did not start"
            time.sleep(0.1)
        slow = httpx.post(f"{base}/api/jobs", json={"kind": "sleep", "params": {"seconds": 60, "ticks": 600}}).json()
        wait(base, slow["id"], ("running",))
    finally:
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(30)
    assert code in (0, -signal.SIGTERM)  # uvicorn re-raises the signal after a graceful shutdown
    with sqlite3.connect(data / "semidae.sqlite3") as db:
        status, error = db.execute("SELECT status, error FROM jobs WHERE id=?", (slow["id"],)).fetchone()
    assert status == "interrupted" and "shut down" in error


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs Linux /proc")
def test_sigkill_during_uploads_leaves_nothing_half_written(tmp_path):
    import threading

    data = tmp_path / "data"
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    csv = ("t,alpha_deg,A_deg\n" + "".join(f"{419 + k * 0.25!r},{40 + k % 7},{10 + k / 8!r}\n"
                                            for k in range(4000))).encode()
    server = start_server(data, port)
    stop = threading.Event()
    accepted: list[str] = []

    def uploader():
        with httpx.Client(base_url=base, timeout=10) as c:
            while not stop.is_set():
                try:
                    r = c.post("/api/recordings", files={"file": ("burst.csv", csv, "text/csv")})
                except httpx.HTTPError:
                    return
                if r.status_code == 201:
                    accepted.append(r.json()["id"])

    threads = [threading.Thread(target=uploader) for _ in range(4)]
    for t in threads:
        t.start()
    try:
        deadline = time.monotonic() + TIMEOUT_S
        while len(accepted) < 8:
            assert time.monotonic() < deadline, "uploads did not go through"
            time.sleep(0.02)
    finally:
        server.send_signal(signal.SIGKILL)
        server.wait()
        stop.set()
        for t in threads:
            t.join()

    server = start_server(data, port)
    try:
        listed = httpx.get(f"{base}/api/recordings").json()
        ids = {r["id"] for r in listed}
        assert set(accepted) <= ids  # an acknowledged upload is never lost
        for rec in listed:           # and every listed one is whole
            assert httpx.get(f"{base}/api/recordings/{rec['id']}/csv").content == csv
        leftovers = [p.name for p in (data / "recordings").iterdir() if not p.name.endswith(".csv")]
        assert leftovers == []
        assert {p.stem for p in (data / "recordings").glob("*.csv")} >= ids
    finally:
        server.send_signal(signal.SIGTERM)
        server.wait(20)
