"""The deployments' contract checked on the files, fast and without an engine, and the checks
shown to catch each breakage on purpose (the test of tests/deploy/test_compose.py and
tests/deploy/test_compose_postgres.py).

The live tests fail on the same breakages by running them: a probe of the wrong port keeps a
container ``unhealthy`` (the wait for healthy fails), a token not passed answers 202 where 401
is expected, a worker wired to another scheduler never takes the jobs (they stay queued past
the timeout), an API replica on another database does not see the other's jobs, a proxy
upstream missing a replica leaves it without requests (the spread check fails). A worker that
mounts the data volume would still work, which is why the rule, not a run, catches it: the live
tests assert the same on the running containers' mounts.
"""
from __future__ import annotations

import copy
from pathlib import Path

import pytest

from tests.support import compose_rules, stand_in

ROOT = compose_rules.ROOT


@pytest.fixture(scope="module")
def doc():
    return compose_rules.load()


@pytest.fixture(scope="module")
def pg_doc():
    return compose_rules.load(name=compose_rules.POSTGRES_COMPOSE_FILE)


@pytest.fixture(scope="module")
def nginx_conf():
    return (ROOT / compose_rules.NGINX_CONF).read_text()


def test_the_compose_file_keeps_the_contract(doc):
    assert compose_rules.problems(doc) == []


def test_the_postgres_compose_file_keeps_the_contract(pg_doc, nginx_conf):
    assert compose_rules.postgres_problems(pg_doc, nginx_conf) == []


def test_the_dockerfile_keeps_the_image_small_and_unprivileged():
    text = (ROOT / "Dockerfile").read_text().replace("\\\n", " ")
    lines = [ln.strip() for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    assert lines[0] == "ARG BASE_IMAGE=python:3.11-slim" and lines[1] == "FROM ${BASE_IMAGE}"
    user = [ln.split()[1] for ln in lines if ln.startswith("USER ")]
    assert user and user[-1] not in ("root", "0")
    assert "127.0.0.1:8000/api/health" in next(ln for ln in lines if ln.startswith("HEALTHCHECK"))
    assert compose_rules.dockerfile_env()["SEMIDAE_DATA_DIR"] == "/data"
    # a VOLUME would leave an anonymous volume behind for every scheduler container
    assert not [ln for ln in lines if ln.startswith("VOLUME")]
    ignored = (ROOT / ".dockerignore").read_text().split()
    for entry in (".git", ".venv", "tests", "benchmarks", "**/__pycache__"):
        assert entry in ignored


@pytest.mark.parametrize("folder, user", [("deploy/postgres", "postgres"), ("deploy/proxy", "www-data")])
def test_the_postgres_and_proxy_images_need_no_registry_and_run_unprivileged(folder, user):
    """Built on the same base as the semidae image (a user who has python:3.11-slim needs
    nothing else), as an unprivileged user, with a health check of their own."""
    text = (ROOT / folder / "Dockerfile").read_text().replace("\\\n", " ")
    lines = [ln.strip() for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    assert lines[0] == "ARG BASE_IMAGE=python:3.11-slim" and lines[1] == "FROM ${BASE_IMAGE}"
    assert [ln for ln in lines if ln.startswith("FROM ")] == ["FROM ${BASE_IMAGE}"]
    assert [ln.split()[1] for ln in lines if ln.startswith("USER ")][-1] == user
    assert any(ln.startswith("HEALTHCHECK ") for ln in lines)
    assert not [ln for ln in lines if ln.startswith("VOLUME")]


def _break(doc, how):
    d = copy.deepcopy(doc)
    s = d["services"]
    if how == "worker probes the API":
        s["worker-2"]["healthcheck"]["test"] = s["api"]["healthcheck"]["test"]
    elif how == "scheduler without a probe":
        del s["scheduler"]["healthcheck"]
    elif how == "api probe ignores the status":
        s["api"]["healthcheck"]["test"] = ["CMD", "python", "-c", "import urllib.request as u; "
                                           "u.urlopen('http://127.0.0.1:8000/api/health')"]
    elif how == "worker mounts the data volume":
        s["worker-1"]["volumes"] = [*s["worker-1"]["volumes"], "semidae-data:/data"]
    elif how == "worker binds a host folder at /data":
        s["worker-2"]["volumes"] = [*s["worker-2"]["volumes"], "./semidae-data:/data"]
    elif how == "workers share a kernel cache":
        s["worker-2"]["volumes"] = list(s["worker-1"]["volumes"])
    elif how == "worker without a kernel cache":
        s["worker-2"]["volumes"] = []
    elif how == "api data elsewhere":
        s["api"]["volumes"][0] = "semidae-data:/srv/data"
    elif how == "no kernel cache":
        del d["volumes"]["semidae-cache"]
    elif how == "token not passed":
        del s["api"]["environment"]["SEMIDAE_API_TOKEN"]
    elif how == "token hard-coded":
        s["api"]["environment"]["SEMIDAE_API_TOKEN"] = "change-me"
    elif how == "worker wired to another scheduler":
        s["worker-2"]["command"][2] = "tcp://localhost:8786"
    elif how == "one worker":
        del s["worker-2"]
    elif how == "api submits elsewhere":
        s["api"]["environment"]["SEMIDAE_DASK_SCHEDULER"] = "tcp://scheduler:8787"
    return d


BREAKAGES = {
    "worker probes the API": "worker-2: the health check",
    "scheduler without a probe": "scheduler: no health check",
    "api probe ignores the status": "api: the health check",
    "worker mounts the data volume": "worker-1: mounts the data volume",
    "worker binds a host folder at /data": "worker-2: mounts the data volume",
    "workers share a kernel cache": "worker-2: shares ['semidae-cache-worker-1']",
    "worker without a kernel cache": "worker-2: must mount a kernel cache of its own",
    "api data elsewhere": "api: must mount 'semidae-data'",
    "no kernel cache": "'semidae-cache' is not declared",
    "token not passed": "SEMIDAE_API_TOKEN must be passed",
    "token hard-coded": "SEMIDAE_API_TOKEN must be passed",
    "worker wired to another scheduler": "worker-2: connects to 'tcp://localhost:8786'",
    "one worker": "at least two Dask workers",
    "api submits elsewhere": "api: SEMIDAE_DASK_SCHEDULER",
}


@pytest.mark.parametrize("how", sorted(BREAKAGES))
def test_each_breakage_is_caught(doc, how):
    found = compose_rules.problems(_break(doc, how))
    assert any(BREAKAGES[how] in p for p in found), found


def _break_pg(doc, conf, how):
    d = copy.deepcopy(doc)
    s = d["services"]
    if how == "one replica":
        del s["api-2"]
        s["proxy"]["depends_on"].pop("api-2")
    elif how == "replicas share a server id":
        s["api-2"]["environment"]["SEMIDAE_SERVER_ID"] = "api-1"
    elif how == "replica on another database":
        s["api-2"]["environment"]["SEMIDAE_DATABASE_URL"] = "postgresql://semidae:semidae@postgres:5432/other"
    elif how == "replica with a wrong password":
        s["api-1"]["environment"]["SEMIDAE_DATABASE_URL"] = "postgresql://semidae:nope@postgres:5432/semidae"
    elif how == "replica token not passed":
        del s["api-2"]["environment"]["SEMIDAE_API_TOKEN"]
    elif how == "replica with a volume":
        s["api-1"]["volumes"] = ["semidae-pg:/data"]
    elif how == "postgres without a volume":
        del s["postgres"]["volumes"]
    elif how == "postgres probe missing":
        del s["postgres"]["healthcheck"]
    elif how == "replica publishes its port":
        s["api-1"]["ports"] = ["127.0.0.1:8001:8000"]
    elif how == "proxy misses a replica":
        s["api-2"].pop("networks")
    elif how == "proxy resolves once":
        conf = conf.replace("proxy_pass http://$semidae_api:8000", "proxy_pass http://semidae-api:8000")
    elif how == "proxy to another port":
        conf = conf.replace("proxy_pass http://$semidae_api:8000", "proxy_pass http://$semidae_api:8080")
    elif how == "proxy listens elsewhere":
        conf = conf.replace("listen 8080", "listen 8081")
    elif how == "worker mounts the data volume":
        s["worker-2"]["volumes"] = [*s["worker-2"]["volumes"], "semidae-data:/data"]
    elif how == "replica submits elsewhere":
        s["api-1"]["environment"]["SEMIDAE_DASK_SCHEDULER"] = "tcp://other:8786"
    return d, conf


PG_BREAKAGES = {
    "one replica": "at least two API replicas",
    "replicas share a server id": "distinct SEMIDAE_SERVER_ID",
    "replica on another database": "api-2: SEMIDAE_DATABASE_URL must name",
    "replica with a wrong password": "api-1: the password",
    "replica token not passed": "api-2: SEMIDAE_API_TOKEN must be passed",
    "replica with a volume": "api-1: mounts ['semidae-pg']",
    "postgres without a volume": "postgres: must keep its cluster",
    "postgres probe missing": "postgres: no health check",
    "replica publishes its port": "api-1: publishes a port",
    "proxy misses a replica": "(carried by ['api-1'], replicas ['api-1', 'api-2'])",
    "proxy resolves once": "proxy: nginx.conf must resolve the replicas at run time",
    "proxy to another port": "proxy: nginx.conf proxies to semidae-api:8080",
    "proxy listens elsewhere": "proxy: publishes ['8080'], nginx listens on ['8081']",
    "worker mounts the data volume": "worker-2: mounts the data volume",
    "replica submits elsewhere": "api-1: SEMIDAE_DASK_SCHEDULER",
}


@pytest.mark.parametrize("how", sorted(PG_BREAKAGES))
def test_each_postgres_breakage_is_caught(pg_doc, nginx_conf, how):
    found = compose_rules.postgres_problems(*_break_pg(pg_doc, nginx_conf, how))
    assert any(PG_BREAKAGES[how] in p for p in found), found


def test_apt_mirror_is_read_from_both_source_formats(tmp_path: Path):
    apt = tmp_path / "etc/apt"
    (apt / "sources.list.d").mkdir(parents=True)
    (apt / "sources.list").write_text("# nothing here\n")
    (apt / "sources.list.d/other.list").write_text("deb [arch=amd64] https://example.org/x stable main\n")
    (apt / "sources.list.d/debian.sources").write_text(
        "Types: deb\n# a comment\nURIs: http://mirror.example/debian\nSuites: bookworm bookworm-updates\n"
        "Components: main\n\nTypes: deb\nURIs: http://mirror.example/security\nSuites: bookworm-security\n")
    (apt / "sources.list.d/off.sources.disabled").write_text("Types: deb\nURIs: http://no/\nSuites: bookworm\n")
    assert stand_in.apt_mirror(str(tmp_path)) == "http://mirror.example/debian"
    (apt / "sources.list").write_text("deb http://one-line.example/debian bookworm main contrib\n")
    assert stand_in.apt_mirror(str(tmp_path)) == "http://one-line.example/debian"
    (apt / "sources.list").write_text("")
    (apt / "sources.list.d/debian.sources").write_text("Types: deb\nEnabled: no\nURIs: http://x/\nSuites: bookworm\n")
    with pytest.raises(RuntimeError, match="bookworm"):
        stand_in.apt_mirror(str(tmp_path))


def test_pip_conf_carries_only_what_a_build_can_reach(monkeypatch):
    class Run:
        stdout = ("global.extra-index-url='file:///opt/pypi/simple https://mirror.example/simple'\n"
                  "global.find-links='/opt/wheels'\n:env:.default-timeout='180'\n"
                  "global.index-url='file:///only/local'\n")

    monkeypatch.setattr(stand_in.subprocess, "run", lambda *a, **k: Run())
    settings = stand_in.pip_settings()
    assert settings == {"extra-index-url": "https://mirror.example/simple", "default-timeout": "180"}
    conf = stand_in.pip_conf(settings)
    assert conf.splitlines()[:2] == ["[global]", f"cert = {stand_in.IMAGE_CA}"]
    assert "extra-index-url = https://mirror.example/simple" in conf and "file://" not in conf


def test_the_live_test_skips_with_the_reason_where_it_cannot_run(monkeypatch):
    from tests.support import deploy

    monkeypatch.setattr(deploy.os, "geteuid", lambda: 1000)
    assert "needs root" in deploy.why_not()
    monkeypatch.setattr(deploy.os, "geteuid", lambda: 0)
    monkeypatch.setattr(deploy.shutil, "which", lambda name: None)
    assert "no docker client" in deploy.why_not()
