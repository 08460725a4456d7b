"""The harness of the live deployment tests (tests/deploy): one compose project of a checkout's
compose file, run under a name of its own, and its REST API on a free loopback port.

:func:`why_not` says why a machine cannot run them (no root, no engine, no docker-compose, no
base image and no way to make it); :func:`build_images` builds what a compose file builds,
tagged per run (two checkouts at once never mix) and kept under a cache tag so the engine's
layer cache serves the next run; :class:`Deployment` starts, inspects and stops the project;
:func:`figure` prints a measured figure past pytest's capture and again in the terminal
summary (tests/deploy/conftest.py).
"""
from __future__ import annotations

import json
import os
import secrets
import shutil
import socket
import subprocess
import sys
import time

import httpx

from tests.support import compose_rules, stand_in
from tests.support.jobs import TERMINAL

ROOT = compose_rules.ROOT
HEALTHY_TIMEOUT_S = 600.0
JOB_TIMEOUT_S = 420.0
BUILD_TIMEOUT_S = 1800.0
#: figures printed in the terminal summary (tests/deploy/conftest.py) and as they are taken
FIGURES: list[str] = []
#: the key of the figures on the tests' reports (``user_properties``: tests/deploy/conftest.py puts
#: them there, tests/conftest.py prints them in the terminal summary)
FIGURE_KEY = "deploy figure"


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


def _image_id(tag: str) -> str:
    return subprocess.run(["docker", "image", "inspect", "-f", "{{.Id}}", tag], capture_output=True,
                          text=True).stdout.strip()


class Deployment:
    """One compose project of the checkout's ``compose_file``, and its REST API.

    ``images`` maps each image variable of the compose file (``SEMIDAE_IMAGE``, ...) to the
    cache tag its builds are kept under; the run's own tags derive from the project name.
    """

    def __init__(self, config, compose_file: str = compose_rules.COMPOSE_FILE,
                 images: dict[str, str] | None = None) -> None:
        self.config = config
        self.compose_file = compose_file
        self.project = f"semidaetest{os.getpid()}{secrets.token_hex(3)}"
        self.port = free_port()
        self.token = secrets.token_urlsafe(16)
        self.cache_tags = images or {"SEMIDAE_IMAGE": "semidae:deploy-test"}
        self.images = {var: f"{tag}-{self.project}" for var, tag in self.cache_tags.items()}
        self.env = {**os.environ, **self.images, "SEMIDAE_PORT": str(self.port), "SEMIDAE_API_TOKEN": self.token}
        self.base = f"http://127.0.0.1:{self.port}"
        self.http = httpx.Client(base_url=self.base, timeout=30.0)
        self.services = sorted(compose_rules.load(name=compose_file)["services"])
        #: every volume a container of the project mounted (named or anonymous), for ``down -v``
        self.volumes: set[str] = set()

    # -- docker
    def compose(self, *args: str, timeout: float = 600.0, check: bool = True) -> subprocess.CompletedProcess:
        cmd = [*compose_command(), "-p", self.project, "-f", str(ROOT / self.compose_file), *args]
        run = subprocess.run(cmd, cwd=ROOT, env=self.env, capture_output=True, text=True, timeout=timeout)
        if check and run.returncode != 0:
            raise AssertionError(f"{' '.join(cmd)} exited {run.returncode}:\n{run.stdout[-3000:]}\n{run.stderr[-3000:]}")
        return run

    def build(self) -> list[str]:
        """Build every image the compose file builds; one line per image: time, cached or not, size.

        The previous build under each cache tag is removed once retagged (refused while a
        container uses it: fine), so runs do not pile up images.
        """
        before = {var: _image_id(tag) for var, tag in self.cache_tags.items()}
        t0 = time.monotonic()
        self.compose("build", timeout=BUILD_TIMEOUT_S)
        build_s = time.monotonic() - t0
        lines = []
        for var, image in self.images.items():
            after, size = subprocess.run(["docker", "image", "inspect", "-f", "{{.Id}} {{.Size}}", image],
                                         capture_output=True, text=True, check=True).stdout.split()
            lines.append(f"{image.split(':')[0]}: {'layers cached' if before[var] == after else 'rebuilt'}, "
                         f"{int(size) / 1e6:.0f} MB")
            subprocess.run(["docker", "tag", image, self.cache_tags[var]], check=True)
            if before[var] and before[var] != after:
                subprocess.run(["docker", "image", "rm", before[var]], capture_output=True)
        return [f"images built from the checkout in {build_s:.0f} s ({'; '.join(lines)})"]

    def remove_images(self) -> None:
        """The run's own tags (the cache tags stay)."""
        subprocess.run(["docker", "image", "rm", *self.images.values()], capture_output=True)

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

    def exec(self, service: str, *command: str, env: dict[str, str] | None = None) -> str:
        """Run ``command`` in ``service``'s container (``docker exec``: a fraction of a second,
        against about one for ``docker-compose exec``); its stdout."""
        opts = [arg for k, v in (env or {}).items() for arg in ("-e", f"{k}={v}")]
        run = subprocess.run(["docker", "exec", *opts, self.containers()[service]["Id"], *command],
                             capture_output=True, text=True, timeout=120)
        assert run.returncode == 0, f"{service}: {command} exited {run.returncode}: {run.stderr[-2000:]}"
        return run.stdout

    def exec_python(self, service: str, code: str) -> str:
        """Run Python ``code`` in ``service``'s container; its stdout."""
        return self.exec(service, "python", "-c", code)

    def worker_count(self) -> int:
        """How many workers the scheduler counts (its own JSON endpoint, read inside its container)."""
        return json.loads(self.exec_python(
            "scheduler",
            "import urllib.request as u; print(u.urlopen('http://127.0.0.1:8787/json/counts.json').read().decode())"
        ))["workers"]

    def mounts(self) -> dict[str, set[str]]:
        """Service name -> the volume names its container mounts."""
        return {name: {m["Name"] for m in c["Mounts"] if m["Type"] == "volume"}
                for name, c in self.containers().items()}

    # -- REST
    def request(self, method: str, path: str, auth: bool = True, **kw) -> httpx.Response:
        headers = {**({"Authorization": f"Bearer {self.token}"} if auth else {}), **kw.pop("headers", {})}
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
            r = self.request("GET", f"/api/jobs/{job_id}")
            assert r.status_code == 200, (job_id, r.status_code, r.text[:300])
            job = r.json()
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

    def assert_nothing_left(self) -> None:
        """No container, volume or network of the project, and none of the volumes it mounted."""
        label = f"label=com.docker.compose.project={self.project}"
        for what in (["ps", "-aq"], ["volume", "ls", "-q"], ["network", "ls", "-q"]):
            left = subprocess.run(["docker", *what, "--filter", label], capture_output=True, text=True, check=True)
            assert left.stdout.split() == [], (what, left.stdout)
        names = subprocess.run(["docker", "volume", "ls", "-q"], capture_output=True, text=True,
                               check=True).stdout.split()
        assert not [n for n in names if n.startswith(self.project)], names
        # anonymous volumes carry no label: every one a container mounted during the run must be gone
        assert self.volumes and not self.volumes & set(names), self.volumes & set(names)


def start(config, compose_file: str = compose_rules.COMPOSE_FILE, images: dict[str, str] | None = None):
    """Make the base, build, ``up -d`` and wait healthy (figures printed); a generator for a
    module fixture: yields the :class:`Deployment` and takes everything down afterwards."""
    t0 = time.monotonic()
    how = stand_in.ensure_base_image(log=lambda line: figure(config, line))
    figure(config, f"base image {stand_in.BASE_IMAGE}: {how} ({time.monotonic() - t0:.0f} s)")
    dep = Deployment(config, compose_file, images)
    for line in dep.build():
        figure(config, line)
    try:
        dep.compose("up", "-d", timeout=600)
        figure(config, f"{compose_file}: up -d, then every container healthy in {dep.wait_healthy():.0f} s "
                       f"(project {dep.project}, services {', '.join(dep.services)})")
        yield dep
    finally:
        dep.compose("down", "-v", "--remove-orphans", timeout=300, check=False)
        dep.remove_images()
        dep.http.close()


def timed(config, what: str, t0: float) -> None:
    figure(config, f"check passed: {what} ({time.monotonic() - t0:.0f} s)")
