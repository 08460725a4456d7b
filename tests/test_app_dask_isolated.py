"""A Dask worker that cannot see the server's data directory, nor reach anything of the
server's but the scheduler: the proof that workers are stateless.

As root: a network namespace of its own (``ip netns`` and a veth pair, addresses made here
and for this test only) so that the worker reaches the scheduler over its own link and its
127.0.0.1 is not the host's (so not PostgreSQL either), and a mount namespace of its own
(``unshare --mount``) with an empty tmpfs over the data directory. Simulate, train and
diagnose jobs run there; their results, files and progress events come back through the API;
a cancel stops a job; killing the worker fails its job with the reason. Runs on the SQLite
store (the one the worker could otherwise open). Skips where not root or without ``ip``/``unshare``.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

distributed = pytest.importorskip("distributed")
pytest.importorskip("semidae.core.interfaces.tasks")

from fastapi.testclient import TestClient  # noqa: E402

from semidae.app.config import Settings  # noqa: E402
from semidae.app.main import create_app  # noqa: E402
from tests.support.jobs import TERMINAL, wait_job  # noqa: E402

TIMEOUT_S = 120.0
KINDS = {"sleep": "tests.support.fakes:sleep", "probe": "tests.support.fakes:probe"}

pytestmark = [pytest.mark.slow, pytest.mark.skipif(
    os.geteuid() != 0 or not shutil.which("ip") or not shutil.which("unshare"),
    reason="needs root with ip (netns, veth) and unshare (mount namespace) to isolate a worker")]


def sh(*args: str) -> None:
    subprocess.run(args, check=True, capture_output=True)


class IsolatedWorker:
    """A network namespace joined to the host by a veth pair (``host_ip`` <-> ``worker_ip``)."""

    def __init__(self):
        tag = f"{os.getpid() % 10000:04d}{int(time.time() * 1000) % 100:02d}"
        self.ns, self.host_if, self.ns_if = f"semidae-{tag}", f"sdh{tag}", f"sdn{tag}"
        octet = 16 + os.getpid() % 200
        self.host_ip, self.worker_ip = f"10.251.{octet}.1", f"10.251.{octet}.2"

    def __enter__(self):
        sh("ip", "netns", "add", self.ns)
        try:
            sh("ip", "link", "add", self.host_if, "type", "veth", "peer", "name", self.ns_if)
            sh("ip", "link", "set", self.ns_if, "netns", self.ns)
            sh("ip", "addr", "add", f"{self.host_ip}/30", "dev", self.host_if)
            sh("ip", "link", "set", self.host_if, "up")
            for cmd in (["ip", "addr", "add", f"{self.worker_ip}/30", "dev", self.ns_if],
                        ["ip", "link", "set", self.ns_if, "up"], ["ip", "link", "set", "lo", "up"]):
                sh("ip", "netns", "exec", self.ns, *cmd)
        except subprocess.CalledProcessError as exc:
            self.__exit__()
            pytest.skip(f"cannot build the worker's network: {exc.stderr.decode(errors='replace').strip()}")
        return self

    def __exit__(self, *exc):
        subprocess.run(["ip", "link", "del", self.host_if], capture_output=True)
        subprocess.run(["ip", "netns", "del", self.ns], capture_output=True)

    def start_worker(self, scheduler: str, hidden: Path, log: Path) -> subprocess.Popen:
        """The worker: in the namespace, the data directory covered by an empty tmpfs."""
        script = ('mount -t tmpfs -o size=1m semidae-empty "$1" && shift && exec "$@"')
        cmd = ["ip", "netns", "exec", self.ns, "unshare", "--mount", "--propagation", "private", "--",
               "sh", "-c", script, "sh", str(hidden), sys.executable, "-m", "distributed.cli.dask_worker",
               scheduler, "--nthreads", "1", "--no-nanny", "--no-dashboard", "--name", "isolated",
               "--host", self.worker_ip]
        return subprocess.Popen(cmd, stdout=log.open("wb"), stderr=subprocess.STDOUT)


def free_port(host: str) -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def isolated(tmp_path_factory):
    """(TestClient of a server on the SQLite store, the worker process, the data directory)."""
    base = tmp_path_factory.mktemp("isolated")
    data = base / "data"
    data.mkdir()
    with IsolatedWorker() as net:
        port = free_port(net.host_ip)
        env = {**os.environ, "DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "0"}
        scheduler = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", net.host_ip,
                                      "--port", str(port), "--no-dashboard"], env=env,
                                     stdout=(base / "scheduler.log").open("wb"), stderr=subprocess.STDOUT)
        address = f"tcp://{net.host_ip}:{port}"
        worker = None
        try:
            worker = net.start_worker(address, data, base / "worker.log")
            with distributed.Client(address, timeout=60) as probe:
                probe.wait_for_workers(1, timeout=60)
                info = probe.scheduler_info()["workers"]
            assert [w.split("//")[1].split(":")[0] for w in info] == [net.worker_ip]
            settings = Settings(data_dir=data, dask_scheduler=address, extra_kinds=KINDS,
                                max_concurrent_jobs=1)
            with TestClient(create_app(settings), base_url="http://localhost") as client:
                yield client, worker, data
        finally:
            for proc in (worker, scheduler):
                if proc is not None and proc.poll() is None:
                    proc.terminate()
                    try:
                        proc.wait(10)
                    except subprocess.TimeoutExpired:
                        proc.kill()
                        proc.wait()


def submit(client, kind, **params):
    r = client.post("/api/jobs", json={"kind": kind, "params": params})
    assert r.status_code == 202, r.text
    return r.json()["id"]


def wait(client, job_id, until=TERMINAL):
    return wait_job(client.get, job_id, until, TIMEOUT_S)


def test_the_worker_sees_neither_the_data_directory_nor_the_servers_loopback(isolated):
    client, _, data = isolated
    assert (data / "semidae.sqlite3").exists()  # the server's store, right here on the host
    with socket.socket() as listener:  # something on the host's loopback, as the database would be
        listener.bind(("127.0.0.1", 0))
        listener.listen()
        job = wait(client, submit(client, "probe", path=str(data), port=listener.getsockname()[1]))
    assert job["status"] == "succeeded", job
    seen = client.get(f"/api/jobs/{job['id']}/result").json()["result"]
    assert seen["listing"] == [] and seen["device"] != os.stat(data).st_dev
    assert seen["loopback_reached"] is False


def test_simulate_train_diagnose_on_the_isolated_worker(isolated):
    client, _, _ = isolated
    sim = wait(client, submit(client, "simulate", model="paper", steps=60, signal={"kind": "doublet", "seed": 3}))
    assert sim["status"] == "succeeded", sim
    csv = client.get(f"/api/jobs/{sim['id']}/files/simulation.csv")
    assert csv.status_code == 200 and csv.text.startswith("t,")
    events = client.get(f"/api/jobs/{sim['id']}/events", params={"format": "json"}).json()
    assert [e["status"] for e in events if e["type"] == "status"] == ["queued", "running", "succeeded"]
    rec = client.post("/api/recordings", files={"file": ("sim.csv", csv.content, "text/csv")}).json()["id"]

    train = wait(client, submit(client, "train", recordings=[rec], hidden=3, max_iterations=2, model="paper"))
    assert train["status"] == "succeeded", train
    events = client.get(f"/api/jobs/{train['id']}/events", params={"format": "json"}).json()
    progress = [e["progress"] for e in events if e["type"] == "progress"]
    assert progress and progress == sorted(progress)  # progress arrived, in order
    assert train["files"] and all(client.get(f"/api/jobs/{train['id']}/files/{f}").status_code == 200
                                  for f in train["files"])

    diag = wait(client, submit(client, "diagnose", recordings=[rec], model="paper"))
    assert diag["status"] == "succeeded", diag
    assert "report.json" in diag["files"]
    report = client.get(f"/api/jobs/{diag['id']}/files/report.json")
    assert report.status_code == 200 and isinstance(json.loads(report.content), dict)


def test_cancel_then_kill_the_isolated_worker(isolated):
    client, worker, _ = isolated
    slow = submit(client, "sleep", seconds=60, ticks=600)
    wait(client, slow, until=("running",))
    deadline = time.monotonic() + TIMEOUT_S
    while client.get(f"/api/jobs/{slow}").json()["progress"] == 0:  # its progress crossed the link
        assert time.monotonic() < deadline
        time.sleep(0.05)
    assert client.delete(f"/api/jobs/{slow}").json()["status"] == "cancelled"
    # one worker thread: the next job runs only once the cancelled one has really stopped
    assert wait(client, submit(client, "sleep", seconds=0.05))["status"] == "succeeded"

    doomed = submit(client, "sleep", seconds=60, ticks=600)
    wait(client, doomed, until=("running",))
    while client.get(f"/api/jobs/{doomed}").json()["progress"] == 0:
        assert time.monotonic() < deadline
        time.sleep(0.05)
    worker.send_signal(signal.SIGKILL)
    worker.wait(10)
    job = wait(client, doomed)
    assert job["status"] == "failed" and "KilledWorker" in job["error"], job
