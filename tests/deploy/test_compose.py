"""The deployment users run, for real: the image built from this checkout, ``docker-compose up``.

Needs root, a Docker engine and docker-compose (skipped with the reason otherwise). Without a
registry the base ``python:3.11-slim`` is a local stand-in (:mod:`tests.support.stand_in`).
The module's fixture builds the image (build time printed), starts a compose project of its
own (name unique per run, API on a free loopback port, a random ``SEMIDAE_API_TOKEN``) and
waits until every container reports healthy (time printed); the tests then check, in order:

1. every container is healthy, the scheduler counts both workers, and no worker mounts the
   data volume or any volume another container mounts (so every job below ran on workers
   that share no disk with the api: its inputs and outputs travelled through Dask);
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
fails naming it with its last probe output; a worker given the data volume (workers are
stateless) fails (1), which reads the running containers' mounts; a token not passed to the
api gives 202 where 401 is asserted (2); a worker wired to another scheduler is not counted (1)
and its jobs never run (the polls time out); a data volume not kept loses the jobs at (5); an
anonymous volume (a ``VOLUME`` in the Dockerfile on a container without that mount) outlives
``down -v`` when ``down``/``up`` orphaned it (6).
"""
from __future__ import annotations

import json
import os
import signal
import time
from datetime import datetime, timezone

import pytest

from tests.support import compose_rules, deploy
from tests.support.deploy import timed
from tests.support.jobs import TERMINAL

pytestmark = pytest.mark.docker


@pytest.fixture(scope="module")
def deployment(request):
    reason = deploy.why_not()
    if reason:
        pytest.skip(f"deployment test: {reason}")
    problems = compose_rules.problems(compose_rules.load())
    assert problems == [], problems
    yield from deploy.start(request.config)


def test_every_container_is_healthy_and_both_workers_join(deployment, request):
    t0 = time.monotonic()
    assert set(deployment.health().values()) == {"healthy"}, deployment.health()
    health = deployment.request("GET", "/api/health").json()
    assert health["status"] == "ok" and health["executor"] == "dask" and health["auth_required"], health
    assert deployment.worker_count() == 2
    mounts = deployment.mounts()
    workers = sorted(name for name in mounts if name.startswith("worker"))
    assert len(workers) == 2, mounts
    for name in workers:
        others = set().union(*(m for other, m in mounts.items() if other != name))
        assert mounts[name] and not mounts[name] & others, (name, mounts)
        assert not [m for m in deployment.containers()[name]["Mounts"] if m["Destination"] == "/data"], name
    timed(request.config, "every container healthy, the scheduler counts 2 workers, which share no volume "
                          "with the api or each other", t0)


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
    # the workers ran them without writing a data folder of their own either (the image's /data,
    # in each worker's own file system, is still empty): the jobs' files came back through Dask
    for worker in ("worker-1", "worker-2"):
        assert deployment.exec(worker, "ls", "-A", "/data") == "", worker

    # the image computes what the checkout computes
    import numpy as np

    from semidae.core.interfaces import tasks

    here = tasks.run_task("simulate", {"steps": 50}, str(tmp_path / "sim"), lambda *a: None)
    there = deployment.request("GET", f"/api/jobs/{jobs['simulate']}/result").json()["result"]
    for channel in ("t", "A_deg", "alpha_deg"):
        np.testing.assert_allclose(there["columns"][channel], here["columns"][channel], rtol=1e-9, atol=1e-12)
    timed(request.config, "synth, simulate, train, reproduce quick, diagnose succeeded; every file downloaded; "
                          "the workers' /data still empty", t0)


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
    deployment.assert_nothing_left()
    timed(request.config, "down -v: no container, volume or network of the project left", t0)
