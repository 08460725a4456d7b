"""The deployment users run, for real: the image built from this checkout, ``docker-compose up``.

Needs root, a Docker engine and docker-compose (skipped with the reason otherwise). Without a
registry the base ``python:3.11-slim`` is a local stand-in (:mod:`tests.support.stand_in`).
The module's fixture builds the image (build time printed), starts a compose project of its
own (name unique per run, API on a free loopback port, a random ``SEMIDAE_API_TOKEN``) and
waits until every container reports healthy (time printed); the tests then check, in order:

1. every container is healthy and the scheduler counts both workers;
2. the token is enforced: 401 without it, accepted with it;
3. one job of each kind (synth, simulate, train, reproduce quick, diagnose) succeeds and each
   declared file downloads; the simulation equals the same simulation run in this process;
4. a job survives killed workers: both workers are SIGKILLed while the job runs (so whichever
   ran it died), the job still ends ``succeeded`` (the restart policy brings the workers back and
   Dask runs the task again) and both come back healthy;
5. ``down`` then ``up`` keeps the finished jobs and their files;
6. ``down -v`` leaves no container, volume or network of the project behind.

How a broken deployment fails here (the fast checks of the same properties on the files are
tests/deploy/test_compose_rules.py, run with and without an engine): a health check probing
the wrong port or service leaves a container ``unhealthy`` and :meth:`Deployment.wait_healthy`
fails naming it with its last probe output; a worker without the data volume cannot open the
store, so its jobs fail (3, 4); a token not passed to the
api gives 202 where 401 is asserted (2); a worker wired to another scheduler is not counted (1)
and its jobs never run (the polls time out); a data volume not kept loses the jobs at (5); an
anonymous volume (a ``VOLUME`` in the Dockerfile on a container without that mount) outlives
``down -v`` when ``down``/``up`` orphaned it (6).
"""
from __future__ import annotations

import json
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import time
from datetime import datetime, timezone

import pytest

from tests.support import compose_rules, stand_in
from tests.support.jobs import TERMINAL

pytestmark = pytest.mark.docker
httpx = pytest.importorskip("httpx")

ROOT = compose_rules.ROOT
#: the latest image built by the test, kept so the engine's layer cache serves the next run;
#: each run builds and runs a tag of its own (runs from two checkouts at once never mix)
CACHE_IMAGE = "semidae:deploy-test"
HEALTHY_TIMEOUT_S = 420.0
JOB_TIMEOUT_S = 420.0
BUILD_TIMEOUT_S = 1800.0
#: figures printed in the terminal summary (tests/deploy/conftest.py) and as they are taken
FIGURES: list[str] = []


def figure(config, line: str) -> None:
    """Show ``line`` now, past pytest's output capture, and again in the terminal summary."""
    FIGURES.append(line)
    capman = config.pluginmanager.getplugin("capturemanager")
    if capman is None:
        print(f"[deploy] {line}", flush=True)
        return
    with capman.global_and_fixture_disabled():
        sys.stdout.write(f"\n[deploy] {line}\n")
        sys.stdout.flush()


def compose_command() -> list[str] | None:
    """``docker-compose`` (v1, Debian's package) or the ``docker compose`` plugin, whichever runs."""
    if shutil.which("docker-compose"):
        return ["docker-compose"]
    if shutil.which("docker") and subprocess.run(["docker", "compose", "version"], capture_output=True).returncode == 0:
        return ["docker", "compose"]
    return None


def why_not() -> str | None:
    """Why the deployment cannot be exercised on this machine (None when it can)."""
    if os.name != "posix" or os.geteuid() != 0:
        return "needs root (the Docker engine, and debootstrap for the stand-in base image)"
    if not shutil.which("docker"):
        return "no docker client (apt-get install docker.io)"
    if compose_command() is None:
        return "no docker-compose (apt-get install docker-compose) and no `docker compose` plugin"
    info = subprocess.run(["docker", "info", "--format", "{{.ServerVersion}}"], capture_output=True, text=True,
                          timeout=60)
    if info.returncode != 0:
        return f"no Docker engine answers (start dockerd): {info.stderr.strip()[:200]}"
    if not stand_in.image_exists() and not stand_in.cached_tarball().is_file() and not shutil.which("debootstrap"):
        return f"no {stand_in.BASE_IMAGE} image and no debootstrap to make the stand-in (apt-get install debootstrap)"
    return None


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Deployment:
    """One compose project of the checkout's docker-compose.yml, and its REST API."""

    def __init__(self, config) -> None:
        self.config = config
        self.project = f"semidaetest{os.getpid()}{secrets.token_hex(3)}"
        self.port = free_port()
        self.token = secrets.token_urlsafe(16)
        self.image = f"{CACHE_IMAGE}-{self.project}"
        self.env = {**os.environ, "SEMIDAE_IMAGE": self.image, "SEMIDAE_PORT": str(self.port),
                    "SEMIDAE_API_TOKEN": self.token}
        self.base = f"http://127.0.0.1:{self.port}"
        self.http = httpx.Client(base_url=self.base, timeout=30.0)
        self.services = sorted(compose_rules.load()["services"])
        #: every volume a container of the project mounted (named or anonymous), for ``down -v``
        self.volumes: set[str] = set()

    # -- docker
    def compose(self, *args: str, timeout: float = 600.0, check: bool = True) -> subprocess.CompletedProcess:
        cmd = [*compose_command(), "-p", self.project, "-f", str(ROOT / "docker-compose.yml"), *args]
        run = subprocess.run(cmd, cwd=ROOT, env=self.env, capture_output=True, text=True, timeout=timeout)
        if check and run.returncode != 0:
            raise AssertionError(f"{' '.join(cmd)} exited {run.returncode}:\n{run.stdout[-3000:]}\n{run.stderr[-3000:]}")
        return run

    def containers(self) -> dict[str, dict]:
        """Service name -> the ``docker inspect`` of its container (every container of the project)."""
        ids = subprocess.run(["docker", "ps", "-aq", "--filter", f"label=com.docker.compose.project={self.project}"],
                             capture_output=True, text=True, check=True).stdout.split()
        if not ids:
            return {}
        out = json.loads(subprocess.run(["docker", "inspect", *ids], capture_output=True, text=True,
                                        check=True).stdout)
        return {c["Config"]["Labels"]["com.docker.compose.service"]: c for c in out}

    def health(self) -> dict[str, str]:
        return {name: (c["State"].get("Health") or {}).get("Status", f"no health check, {c['State']['Status']}")
                for name, c in self.containers().items()}

    def wait_healthy(self, timeout_s: float = HEALTHY_TIMEOUT_S) -> float:
        """Poll until every service's container is running and healthy; seconds it took."""
        t0 = time.monotonic()
        while True:
            health = self.health()
            if sorted(health) == self.services and all(h == "healthy" for h in health.values()):
                self.volumes |= {m["Name"] for c in self.containers().values() for m in c["Mounts"]
                                 if m["Type"] == "volume"}
                return time.monotonic() - t0
            if time.monotonic() - t0 > timeout_s:
                probes = {name: [p.get("Output", "")[-300:] for p in (c["State"].get("Health") or {}).get("Log", [])[-2:]]
                          for name, c in self.containers().items()}
                logs = self.compose("logs", "--tail", "30", check=False).stdout[-4000:]
                raise AssertionError(f"not every container healthy after {timeout_s:.0f} s: {health}\n"
                                     f"last probes: {probes}\n{logs}")
            time.sleep(2.0)

    def scheduler(self, code: str) -> str:
        """Run Python ``code`` in the scheduler's container; its stdout."""
        return self.compose("exec", "-T", "scheduler", "python", "-c", code, timeout=120).stdout

    # -- REST
    def request(self, method: str, path: str, auth: bool = True, **kw) -> httpx.Response:
        headers = {"Authorization": f"Bearer {self.token}"} if auth else {}
        for attempt in range(5):  # the API restarting under us is not the point of any check
            try:
                return self.http.request(method, path, headers=headers, **kw)
            except httpx.TransportError:
                if attempt == 4:
                    raise
                time.sleep(2.0)

    def submit(self, kind: str, **params) -> str:
        r = self.request("POST", "/api/jobs", json={"kind": kind, "params": params})
        assert r.status_code == 202, r.text
        return r.json()["id"]

    def wait(self, job_id: str, until=TERMINAL, timeout_s: float = JOB_TIMEOUT_S) -> dict:
        deadline = time.monotonic() + timeout_s
        while True:
            job = self.request("GET", f"/api/jobs/{job_id}").json()
            if job.get("status") in until:
                return job
            if time.monotonic() > deadline:
                logs = self.compose("logs", "--tail", "40", check=False).stdout[-4000:]
                raise AssertionError(f"job {job_id} still {job.get('status')} after {timeout_s:.0f} s: {job}\n{logs}")
            time.sleep(0.5)

    def file(self, job_id: str, name: str) -> bytes:
        r = self.request("GET", f"/api/jobs/{job_id}/files/{name}")
        assert r.status_code == 200 and r.content, (job_id, name, r.status_code, r.text[:300])
        return r.content

    def down(self, *args: str) -> None:
        self.compose("down", *args, timeout=300)


@pytest.fixture(scope="module")
def deployment(request):
    reason = why_not()
    if reason:
        pytest.skip(f"deployment test: {reason}")
    problems = compose_rules.problems(compose_rules.load())
    assert problems == [], problems
    config = request.config
    t0 = time.monotonic()
    how = stand_in.ensure_base_image(log=lambda line: figure(config, line))
    figure(config, f"base image {stand_in.BASE_IMAGE}: {how} ({time.monotonic() - t0:.0f} s)")
    dep = Deployment(config)
    before = subprocess.run(["docker", "image", "inspect", "-f", "{{.Id}}", CACHE_IMAGE], capture_output=True,
                            text=True).stdout.strip()
    t0 = time.monotonic()
    dep.compose("build", "api", timeout=BUILD_TIMEOUT_S)
    build_s = time.monotonic() - t0
    after = subprocess.run(["docker", "image", "inspect", "-f", "{{.Id}} {{.Size}}", dep.image], capture_output=True,
                           text=True, check=True).stdout.split()
    figure(config, f"image built from the checkout in {build_s:.0f} s "
                   f"({'layers cached' if before == after[0] else 'rebuilt'}; {int(after[1]) / 1e6:.0f} MB)")
    subprocess.run(["docker", "tag", dep.image, CACHE_IMAGE], check=True)
    if before and before != after[0]:  # drop the image the cache tag left, so runs do not pile up
        subprocess.run(["docker", "image", "rm", before], capture_output=True)  # refused while in use: fine
    try:
        t0 = time.monotonic()
        dep.compose("up", "-d", timeout=600)
        figure(config, f"docker-compose up -d, then every container healthy in {dep.wait_healthy():.0f} s "
                       f"(project {dep.project}, services {', '.join(dep.services)})")
        yield dep
    finally:
        dep.compose("down", "-v", "--remove-orphans", timeout=300, check=False)
        subprocess.run(["docker", "image", "rm", dep.image], capture_output=True)  # the run's tag only
        dep.http.close()


def timed(config, what: str, t0: float) -> None:
    figure(config, f"check passed: {what} ({time.monotonic() - t0:.0f} s)")


def test_every_container_is_healthy_and_both_workers_join(deployment, request):
    t0 = time.monotonic()
    assert set(deployment.health().values()) == {"healthy"}, deployment.health()
    health = deployment.request("GET", "/api/health").json()
    assert health["status"] == "ok" and health["executor"] == "dask" and health["auth_required"], health
    counts = json.loads(deployment.scheduler(
        "import urllib.request as u; print(u.urlopen('http://127.0.0.1:8787/json/counts.json').read().decode())"))
    assert counts["workers"] == 2, counts
    timed(request.config, "every container healthy, the scheduler counts 2 workers", t0)


def test_the_token_is_enforced(deployment, request):
    t0 = time.monotonic()
    body = {"kind": "simulate", "params": {"steps": 5}}
    assert deployment.request("POST", "/api/jobs", auth=False, json=body).status_code == 401
    r = deployment.http.post("/api/jobs", json=body, headers={"Authorization": "Bearer wrong-token"})
    assert r.status_code == 401
    r = deployment.request("POST", "/api/jobs", json=body)
    assert r.status_code == 202, r.text
    assert deployment.wait(r.json()["id"])["status"] == "succeeded"
    timed(request.config, "SEMIDAE_API_TOKEN enforced (401 without or with a wrong token, 202 with it)", t0)


#: job ids by kind, for the restart check
DONE: dict[str, str] = {}


def test_one_job_of_each_kind_succeeds_and_its_files_download(deployment, request, tmp_path):
    t0 = time.monotonic()
    r = deployment.request("POST", "/api/recordings/synthetic", json={"steps": 100, "seed": 3})
    assert r.status_code == 202, r.text
    synth = deployment.wait(r.json()["id"])
    assert synth["status"] == "succeeded", synth
    rec = deployment.request("GET", f"/api/jobs/{synth['id']}/result").json()["result"]["recording_ids"][0]
    csv = deployment.request("GET", f"/api/recordings/{rec}/csv")
    assert csv.status_code == 200 and len(csv.text.strip().splitlines()) == 1 + 101
    jobs = {"synth": synth["id"],
            "simulate": deployment.submit("simulate", steps=50),
            "train": deployment.submit("train", recordings=[rec], hidden=3, max_iterations=2),
            "reproduce": deployment.submit("reproduce", quick=True),
            "diagnose": deployment.submit("diagnose", recordings=[rec])}
    for kind, job_id in jobs.items():
        job = deployment.wait(job_id)
        assert job["status"] == "succeeded", job
        assert job["files"], job
        for name in job["files"]:
            content = deployment.file(job_id, name)
            if name.endswith(".json"):
                json.loads(content)
    DONE.update(jobs)

    # the image computes what the checkout computes
    import numpy as np

    from semidae.core.interfaces import tasks

    here = tasks.run_task("simulate", {"steps": 50}, str(tmp_path / "sim"), lambda *a: None)
    there = deployment.request("GET", f"/api/jobs/{jobs['simulate']}/result").json()["result"]
    for channel in ("t", "A_deg", "alpha_deg"):
        np.testing.assert_allclose(there["columns"][channel], here["columns"][channel], rtol=1e-9, atol=1e-12)
    timed(request.config, "synth, simulate, train, reproduce quick, diagnose succeeded; every file downloaded", t0)


def _finished_at(job: dict) -> float:
    return datetime.fromisoformat(job["finished_at"].replace("Z", "+00:00")).timestamp()


def test_a_job_survives_killed_workers(deployment, request):
    t0 = time.monotonic()
    r = deployment.request("POST", "/api/recordings/synthetic", json={"steps": 300, "seed": 4})
    synth = deployment.wait(r.json()["id"])
    assert synth["status"] == "succeeded", synth
    rec = deployment.request("GET", f"/api/jobs/{synth['id']}/result").json()["result"]["recording_ids"][0]
    for attempt in range(3):  # a job that ends in the instant before the kill proves nothing: again
        before = {name: c for name, c in deployment.containers().items() if name.startswith("worker")}
        job_id = deployment.submit("diagnose", recordings=[rec])
        job = deployment.wait(job_id, until=("running", *TERMINAL))
        assert job["status"] in ("running", "succeeded"), job
        # both workers, whichever runs the job: a crash (SIGKILL of the container's process), not a
        # stop, so the restart policy brings them back and Dask runs the job again
        for c in before.values():
            os.kill(c["State"]["Pid"], signal.SIGKILL)
        killed_at = datetime.now(timezone.utc).timestamp()
        job = deployment.wait(job_id)
        assert job["status"] == "succeeded", job
        deployment.wait_healthy()
        after = deployment.containers()
        for name, c in before.items():
            assert after[name]["RestartCount"] > c["RestartCount"], (name, after[name]["RestartCount"])
        if _finished_at(job) > killed_at:
            break
    assert _finished_at(job) > killed_at, f"three jobs ended before the workers were killed: {job}"
    json.loads(deployment.file(job_id, "report.json"))
    DONE["diagnose after killed workers"] = job_id
    timed(request.config, f"a diagnose job running when {' and '.join(sorted(before))} were killed ended "
                          f"succeeded after they restarted (healthy again)", t0)


def test_down_then_up_keeps_the_finished_jobs(deployment, request):
    assert DONE, "needs the jobs of the earlier checks"
    t0 = time.monotonic()
    files = {job_id: {name: deployment.file(job_id, name) for name in deployment.wait(job_id)["files"]}
             for job_id in DONE.values()}
    deployment.down()
    assert deployment.containers() == {}
    deployment.compose("up", "-d")
    healthy_s = deployment.wait_healthy()
    listed = {j["id"]: j["status"] for j in deployment.request("GET", "/api/jobs", params={"limit": 100}).json()}
    for job_id, stored in files.items():
        assert listed.get(job_id) == "succeeded", (job_id, listed.get(job_id))
        for name, content in stored.items():
            assert deployment.file(job_id, name) == content, (job_id, name)
    timed(request.config, f"down, up (healthy again in {healthy_s:.0f} s): {len(files)} jobs and their files kept", t0)


def test_down_v_leaves_nothing_behind(deployment, request):
    t0 = time.monotonic()
    deployment.down("-v", "--remove-orphans")
    label = f"label=com.docker.compose.project={deployment.project}"
    for what in (["ps", "-aq"], ["volume", "ls", "-q"], ["network", "ls", "-q"]):
        left = subprocess.run(["docker", *what, "--filter", label], capture_output=True, text=True, check=True)
        assert left.stdout.split() == [], (what, left.stdout)
    names = subprocess.run(["docker", "volume", "ls", "-q"], capture_output=True, text=True, check=True).stdout.split()
    assert not [n for n in names if n.startswith(deployment.project)], names
    # anonymous volumes carry no label: every one a container mounted during the run must be gone
    assert deployment.volumes and not deployment.volumes & set(names), deployment.volumes & set(names)
    timed(request.config, "down -v: no container, volume or network of the project left", t0)
