"""The deployment for several API servers, for real: ``docker-compose.postgres.yml`` built from
this checkout and run - PostgreSQL, two API replicas on it behind one port (nginx), the Dask
scheduler and two stateless workers.

Needs what tests/deploy/test_compose.py needs (skipped with the reason otherwise). The images
are built from the checkout (the semidae image, ``deploy/postgres`` and ``deploy/proxy``, all on
the same ``python:3.11-slim`` base, so no registry is needed); the build time and the time to
healthy are printed. Then, in order, every request going through the one published port:

1. every container is healthy, the scheduler counts both workers, requests are spread over
   both replicas (the proxy's ``X-Semidae-Upstream`` header names who answered), the replicas
   mount no volume and the workers only a kernel cache of their own;
2. the token is enforced by both replicas;
3. jobs submitted through the port (the submissions landing on both replicas) all succeed, and
   each job, its files and the recording they read are visible from *each* replica asked
   directly (inside its container), byte for byte the same, whichever replica ran the job;
4. a replica killed mid-job (SIGKILL of the replica that does not run the job): the proxy
   stops sending it requests, every poll is answered by the other, and the job's result and
   files are served through the port; started again, the replica gets requests again (the
   proxy finds it by name, on whatever address it now has);
5. the replica running a job killed mid-job: the other marks the job ``interrupted`` with the
   reason once the dead one's heartbeat is 30 s old (app/store.py SERVER_STALE_S), and the same
   job submitted again through the port succeeds - the job is never left ``running``;
6. the dashboard through the proxy: the page, every file it loads, the offline API docs, a job's
   progress as a server-sent event stream that arrives while the job runs (not buffered by the
   proxy), and the page in Chromium (when installed) with Plotly loaded and health ok;
7. ``down -v`` leaves no container, volume or network behind.

How a broken deployment fails here (and in tests/deploy/test_compose_rules.py on the files): a
replica on another database does not see the other's jobs (3); the proxy missing a replica
never sends it a request (1); a replica without the token answers 202 (2); a proxy that does
not retry on a dead replica answers 502 to a poll (4, :meth:`Deployment.wait` asserts 200);
a proxy buffering the event stream delivers the events only at the job's end (6).
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import subprocess
import time
from datetime import datetime

import pytest

from tests.support import compose_rules, deploy
from tests.support.deploy import timed

pytestmark = pytest.mark.docker

IMAGES = {"SEMIDAE_IMAGE": "semidae:deploy-test", "SEMIDAE_PROXY_IMAGE": "semidae-proxy:deploy-test",
          "SEMIDAE_POSTGRES_IMAGE": "semidae-postgres:deploy-test"}
REPLICAS = ("api-1", "api-2")
#: the database password docker-compose.postgres.yml defaults to (the test sets none)
PG_PASSWORD = "semidae"
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"


@pytest.fixture(scope="module")
def deployment(request):
    reason = deploy.why_not()
    if reason:
        pytest.skip(f"deployment test: {reason}")
    doc = compose_rules.load(name=compose_rules.POSTGRES_COMPOSE_FILE)
    problems = compose_rules.postgres_problems(doc, (compose_rules.ROOT / compose_rules.NGINX_CONF).read_text())
    assert problems == [], problems
    yield from deploy.start(request.config, compose_rules.POSTGRES_COMPOSE_FILE, IMAGES)


def addresses(dep) -> dict[str, str]:
    """A replica's address inside the project's network -> its service name."""
    out = {}
    for name, c in dep.containers().items():
        if name in REPLICAS:
            for net in c["NetworkSettings"]["Networks"].values():
                out[net["IPAddress"]] = name
    return out


def answered_by(dep, response, where: dict[str, str] | None = None) -> str:
    """The replica that answered ``response`` (the last address of the proxy's header)."""
    upstream = response.headers.get("x-semidae-upstream", "")
    assert upstream, f"the proxy named no upstream: {dict(response.headers)}"
    return (where or addresses(dep))[upstream.split(",")[-1].strip().rsplit(":", 1)[0]]


def both_answer(dep, tries: int = 60) -> int:
    """Poll ``/api/health`` through the port until both replicas have answered (each answer
    ``ok``); how many requests it took. The proxy spreads requests at random over the addresses
    Docker's DNS gives, so 60 requests miss a replica with probability 2**-59; after a restart
    the proxy may keep the old answer for its 5 s (nginx.conf), hence the pause between polls."""
    where, seen = addresses(dep), set()
    for n in range(1, tries + 1):
        r = dep.request("GET", "/api/health")
        assert r.status_code == 200 and r.json()["status"] == "ok", (r.status_code, r.text[:300])
        seen.add(answered_by(dep, r, where))
        if seen == set(REPLICAS):
            return n
        time.sleep(0.2)
    raise AssertionError(f"only {sorted(seen)} answered {tries} requests through the port")


def psql(dep, sql: str) -> list[list[str]]:
    """Rows of ``sql`` run in the postgres container (fields split on ``|``)."""
    out = dep.exec("postgres", "psql", "-h", "127.0.0.1", "-U", "semidae", "-d", "semidae", "-Atc", sql,
                   env={"PGPASSWORD": PG_PASSWORD})
    return [line.split("|") for line in out.splitlines() if line]


def owner(dep, job_id: str) -> str:
    assert re.fullmatch(r"[0-9a-f]{16}", job_id)
    return psql(dep, f"SELECT owner FROM jobs WHERE id = '{job_id}'")[0][0]


#: run inside a replica's container: GET each path of argv[1:] of the replica itself
DIRECT = """import hashlib, json, sys, urllib.error as e, urllib.request as u
out = {}
for path in sys.argv[1:]:
    try:
        r = u.urlopen('http://127.0.0.1:8000' + path, timeout=30); s, b = r.status, r.read()
    except e.HTTPError as x:
        s, b = x.code, x.read()
    try:
        j = json.loads(b)
    except ValueError:
        j = None
    out[path] = {'status': s, 'sha256': hashlib.sha256(b).hexdigest(), 'json': j}
print(json.dumps(out))
"""


def direct(dep, replica: str, *paths: str) -> dict[str, dict]:
    """``GET`` each of ``paths`` asked of one replica itself, inside its container: path ->
    status, sha256 of the body and the body as JSON (None when it is not)."""
    return json.loads(dep.exec(replica, "python", "-c", DIRECT, *paths))


def test_every_container_is_healthy_and_the_proxy_spreads_over_both_replicas(deployment, request):
    t0 = time.monotonic()
    assert set(deployment.health().values()) == {"healthy"}, deployment.health()
    assert deployment.worker_count() == 2
    health = deployment.request("GET", "/api/health").json()
    assert health["status"] == "ok" and health["executor"] == "dask" and health["auth_required"], health
    both_answer(deployment)
    mounts = deployment.mounts()
    for name in REPLICAS:
        assert mounts[name] == set(), (name, mounts[name])
    for name in ("worker-1", "worker-2"):
        others = set().union(*(m for other, m in mounts.items() if other != name))
        assert len(mounts[name]) == 1 and not mounts[name] & others, (name, mounts)
    timed(request.config, "postgres: every container healthy, 2 workers counted, /api/health answered by "
                          "both replicas through the one port, no replica mounts a volume", t0)


def test_the_token_is_enforced_by_both_replicas(deployment, request):
    t0 = time.monotonic()
    where = addresses(deployment)
    refused = set()
    for _ in range(20):
        r = deployment.request("POST", "/api/jobs", auth=False, json={"kind": "simulate", "params": {"steps": 5}})
        assert r.status_code == 401, r.text
        refused.add(answered_by(deployment, r, where))
    assert refused == set(REPLICAS), refused  # all 20 on one replica: probability 2**-19
    timed(request.config, "postgres: SEMIDAE_API_TOKEN enforced by both replicas (401 without it)", t0)


#: a recording made through the port, for the later checks
STATE: dict[str, str] = {}


def test_jobs_submitted_through_the_port_are_visible_from_both_replicas(deployment, request):
    t0 = time.monotonic()
    where = addresses(deployment)
    r = deployment.request("POST", "/api/recordings/synthetic", json={"steps": 300, "seed": 5})
    assert r.status_code == 202, r.text
    synth = deployment.wait(r.json()["id"])
    assert synth["status"] == "succeeded", synth
    rec = deployment.request("GET", f"/api/jobs/{synth['id']}/result").json()["result"]["recording_ids"][0]
    STATE["recording"] = rec

    accepted, jobs = set(), [synth["id"]]
    for i in range(12):  # at least 4, and until both replicas have accepted one (2**-11 to fail)
        r = deployment.request("POST", "/api/jobs", json={"kind": "simulate", "params": {"steps": 40 + i}})
        assert r.status_code == 202, r.text
        accepted.add(answered_by(deployment, r, where))
        jobs.append(r.json()["id"])
        if i >= 3 and accepted == set(REPLICAS):
            break
    r = deployment.request("POST", "/api/jobs", json={"kind": "diagnose", "params": {"recordings": [rec]}})
    assert r.status_code == 202, r.text
    accepted.add(answered_by(deployment, r, where))
    jobs.append(r.json()["id"])
    assert accepted == set(REPLICAS), accepted

    done = {job_id: deployment.wait(job_id) for job_id in jobs}
    assert {j["status"] for j in done.values()} == {"succeeded"}, done
    owners = {job_id: owner(deployment, job_id) for job_id in jobs}
    assert set(owners.values()) <= set(REPLICAS), owners
    files = [f"/api/jobs/{job_id}/files/{name}" for job_id, job in done.items() for name in job["files"]]
    here = {path: hashlib.sha256(deployment.request("GET", path).content).hexdigest()
            for path in [*files, f"/api/recordings/{rec}/csv"]}
    for replica in REPLICAS:
        there = direct(deployment, replica, "/api/jobs?limit=1000", *here)
        listed = {j["id"]: j for j in there.pop("/api/jobs?limit=1000")["json"]}
        for job_id, job in done.items():
            assert listed[job_id]["status"] == "succeeded" and listed[job_id]["files"] == job["files"], (replica, job_id)
        for path, digest in here.items():
            assert there[path]["status"] == 200 and there[path]["sha256"] == digest, (replica, path, there[path])
    ran = {r: sorted(j for j, o in owners.items() if o == r) for r in REPLICAS}
    timed(request.config, f"postgres: {len(jobs)} jobs submitted through the port (accepted by both replicas, "
                          f"run by {', '.join(f'{r}: {len(v)}' for r, v in ran.items())}) succeeded; every job, "
                          f"its {len(files)} files and the recording identical from each replica", t0)


def _kill(dep, service: str) -> None:
    """SIGKILL ``service``'s container; ``docker kill`` also keeps the restart policy off it."""
    subprocess.run(["docker", "kill", dep.containers()[service]["Id"]], check=True, capture_output=True)


def _running_job(dep) -> tuple[str, str] | None:
    """A diagnose job submitted through the port, once it runs: (job id, the replica running it);
    None when it ended before it was seen running (then the caller tries again)."""
    job_id = dep.submit("diagnose", recordings=[STATE["recording"]])
    job = dep.wait(job_id, until=("running", "succeeded", "failed", "cancelled", "interrupted"))
    if job["status"] == "succeeded":
        return None
    assert job["status"] == "running", job
    return job_id, owner(dep, job_id)


def _ended_after(job: dict, moment: float) -> bool:
    return datetime.fromisoformat(job["finished_at"].replace("Z", "+00:00")).timestamp() > moment


def _restart(dep, service: str) -> None:
    """Start a killed replica again; the proxy finds it (maybe on a new address) and sends it requests."""
    dep.compose("start", service)
    dep.wait_healthy()
    both_answer(dep)


def test_a_replica_killed_mid_job_the_other_serves_the_result(deployment, request):
    assert STATE, "needs the recording of the earlier check"
    t0 = time.monotonic()
    for _attempt in range(3):  # a job that ends in the instant before the kill proves nothing: again
        where = addresses(deployment)  # a replica started again may have a new address
        started = _running_job(deployment)
        if started is None:
            continue
        job_id, runner = started
        victim = next(r for r in REPLICAS if r != runner)
        _kill(deployment, victim)
        killed_at = time.time()
        answered = set()
        while True:  # every poll must get 200: the proxy skips the dead replica
            r = deployment.request("GET", f"/api/jobs/{job_id}")
            assert r.status_code == 200, (r.status_code, r.text[:300])
            answered.add(answered_by(deployment, r, where))
            if r.json()["status"] != "running":
                break
            time.sleep(0.3)
        job = r.json()
        assert job["status"] == "succeeded", job
        assert deployment.containers()[victim]["State"]["Running"] is False, f"{victim} was restarted meanwhile"
        assert answered == {runner}, answered
        assert json.loads(deployment.file(job_id, "report.json"))
        _restart(deployment, victim)
        if _ended_after(job, killed_at):
            break
    else:
        pytest.fail("three diagnose jobs ended before a replica could be killed")
    timed(request.config, f"postgres: {victim} killed while {runner} ran a diagnose job; every poll answered by "
                          f"{runner}, the job succeeded and its report downloaded through the port", t0)


def test_the_replica_running_a_job_killed_the_other_marks_it_and_a_resubmission_succeeds(deployment, request):
    t0 = time.monotonic()
    for _attempt in range(3):
        started = _running_job(deployment)
        if started is None:
            continue
        job_id, runner = started
        _kill(deployment, runner)
        killed = time.monotonic()
        job = deployment.wait(job_id, timeout_s=120)
        noticed_s = time.monotonic() - killed
        if job["status"] == "succeeded":  # only its runner publishes: it ended before the kill, again
            _restart(deployment, runner)
            continue
        break
    else:
        pytest.fail("three diagnose jobs ended before their replica could be killed")
    assert job["status"] == "interrupted" and "stopped answering" in (job["error"] or ""), job
    again = deployment.wait(deployment.submit("diagnose", recordings=[STATE["recording"]]))
    assert again["status"] == "succeeded", again
    timed(request.config, f"postgres: {runner} killed while running a job; the other replica marked it interrupted "
                          f"{noticed_s:.0f} s later (heartbeat 30 s old), the resubmitted job succeeded", t0)
    _restart(deployment, runner)


def _assets(html: str) -> list[str]:
    """The same-origin files a page loads (script src and link href, data: URLs left out)."""
    found = re.findall(r"""<(?:script|link)\b[^>]*?\b(?:src|href)=["']([^"']+)["']""", html)
    return ["/" + a.lstrip("/") for a in found if not a.startswith(("data:", "http:", "https:", "#"))]


def test_the_dashboard_is_served_through_the_proxy(deployment, request):
    t0 = time.monotonic()
    page = deployment.request("GET", "/", auth=False)
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html"), page.status_code
    assert "script-src 'self'" in page.headers.get("content-security-policy", "")
    assets = _assets(page.text)
    assert "/vendor/plotly.min.js" in assets and any(a.endswith(".js") and "main" in a for a in assets), assets
    for path in assets:
        r = deployment.request("GET", path, auth=False)
        assert r.status_code == 200 and r.content, (path, r.status_code)
    docs = deployment.request("GET", "/docs", auth=False)
    assert docs.status_code == 200, docs.status_code
    for path in re.findall(r"""(?:src|href)=["'](/[^"']+)["']""", docs.text):
        assert deployment.request("GET", path, auth=False).status_code == 200, path

    # a job's events arrive while it runs: the proxy passes the stream on unbuffered
    job_id = deployment.submit("diagnose", recordings=[STATE["recording"]])
    arrivals = []
    with deployment.http.stream("GET", f"/api/jobs/{job_id}/events", timeout=120) as stream:
        assert stream.headers["content-type"].startswith("text/event-stream")
        for line in stream.iter_lines():
            if line.startswith("event:"):
                arrivals.append((time.time(), line.split(":", 1)[1].strip()))
                if arrivals[-1][1] == "end":
                    break
    job = deployment.wait(job_id)
    assert job["status"] == "succeeded", job
    finished = datetime.fromisoformat(job["finished_at"].replace("Z", "+00:00")).timestamp()
    assert arrivals[-1][1] == "end" and len(arrivals) >= 3, arrivals
    assert arrivals[0][0] < finished - 0.5, (arrivals[0], finished)
    browser = "not run (no Chromium)"
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        sync_playwright = None
        browser = "not run (no playwright)"
    if sync_playwright is not None and os.access(CHROMIUM, os.X_OK):
        with sync_playwright() as p:
            b = p.chromium.launch(executable_path=CHROMIUM, args=["--headless", "--no-sandbox", "--disable-gpu"])
            try:
                tab = b.new_page()
                errors = []
                tab.on("console", lambda m: m.type == "error" and errors.append(m.text))
                tab.on("pageerror", lambda e: errors.append(f"uncaught: {e}"))
                tab.set_default_timeout(45_000)
                tab.goto(f"{deployment.base}/#jobs")
                tab.wait_for_selector("body[data-ready='1']")
                tab.wait_for_selector("#health.ok")
                assert tab.evaluate("() => typeof window.Plotly === 'object'")
                assert not errors, errors
            finally:
                b.close()
        browser = "Chromium loaded it with Plotly and health ok, no console errors"
    timed(request.config, f"postgres: dashboard, its {len(assets)} files and /docs through the proxy; "
                          f"{len(arrivals)} events streamed, the first {finished - arrivals[0][0]:.1f} s before "
                          f"the job ended; browser: {browser}", t0)


def test_down_v_leaves_nothing_behind(deployment, request):
    t0 = time.monotonic()
    deployment.down("-v", "--remove-orphans")
    deployment.assert_nothing_left()
    timed(request.config, "postgres: down -v: no container, volume or network of the project left", t0)
