"""What the deployments must be, read off the compose files, the Dockerfile and the proxy's
nginx.conf without an engine.

:func:`problems` lists, in words, every way ``docker-compose.yml`` (one API on SQLite) breaks
the deployment's contract, :func:`postgres_problems` the same for ``docker-compose.postgres.yml``
(PostgreSQL, API replicas behind a proxy). The rules:

- health: every service has a health check of its own, probing what that service serves (an
  API its ``/api/health`` and its ``"ok"`` status, the scheduler and each worker Dask's
  ``/health`` on their own ``--dashboard-address``, PostgreSQL ``pg_isready``, the proxy its
  ``/proxy/health``), never the image's API probe where no API runs;
- volumes: the SQLite api mounts the data volume at the image's ``SEMIDAE_DATA_DIR`` and a
  kernel cache; the workers are stateless (issue 16: a job's inputs and outputs travel through
  Dask), so a worker mounts neither the data volume nor any volume another service mounts,
  only a kernel cache of its own at the semidae user's cache folder; with PostgreSQL the API
  replicas mount no volume at all (their ``/data`` is a cache of the database) and PostgreSQL
  keeps its cluster in a declared named volume;
- token: every API takes ``SEMIDAE_API_TOKEN`` from the environment of ``docker compose``;
- wiring: every worker connects to the address every API submits to
  (``SEMIDAE_DASK_SCHEDULER``), the scheduler service on its ``--port``; at least two workers
  with distinct names; with PostgreSQL at least two API replicas with distinct
  ``SEMIDAE_SERVER_ID`` on the database the postgres service creates, found by the proxy at
  run time through a network alias only they carry (Docker's DNS, so a restarted replica on a
  new address is found again), behind the one published port.

tests/deploy/test_compose_rules.py runs these on the real files and on copies broken on purpose;
the live tests (tests/deploy/test_compose.py, test_compose_postgres.py) run them before building.
"""
from __future__ import annotations

import re
from pathlib import Path
from urllib.parse import urlsplit

import yaml

ROOT = Path(__file__).resolve().parents[2]
COMPOSE_FILE, POSTGRES_COMPOSE_FILE = "docker-compose.yml", "docker-compose.postgres.yml"
NGINX_CONF = "deploy/proxy/nginx.conf"
DATA_VOLUME, CACHE_VOLUME = "semidae-data", "semidae-cache"
CACHE_PATH = "/home/semidae/.cache/semidae"
#: where the postgres image (deploy/postgres/Dockerfile) keeps its cluster
PGDATA = "/var/lib/postgresql/data"
API_PORT = "8000"
#: Docker's embedded DNS server, inside every container on a user-defined network
DOCKER_DNS = "127.0.0.11"


def load(root: Path = ROOT, name: str = COMPOSE_FILE) -> dict:
    """A compose file as a dict (YAML anchors and merge keys resolved)."""
    return yaml.safe_load((root / name).read_text())


def dockerfile_env(root: Path = ROOT) -> dict[str, str]:
    """The ``ENV`` settings of the Dockerfile (``KEY=value`` form, continuation lines joined)."""
    text = (root / "Dockerfile").read_text().replace("\\\n", " ")
    env: dict[str, str] = {}
    for line in text.splitlines():
        if line.startswith("ENV "):
            env.update(re.findall(r"(\w+)=(\S+)", line))
    return env


def _nginx(text: str) -> str:
    return re.sub(r"#[^\n]*", "", text)


def nginx_target(text: str) -> tuple[str | None, str | None]:
    """``(host, port)`` of the nginx.conf's ``proxy_pass http://...`` (a ``$variable`` host read
    from its ``set``), (None, None) without one."""
    conf = _nginx(text)
    m = re.search(r"^\s*proxy_pass\s+http://([^\s;/]+)", conf, flags=re.M)
    if not m:
        return None, None
    host, _, port = m.group(1).partition(":")
    if host.startswith("$"):
        s = re.search(r"^\s*set\s+" + re.escape(host) + r"\s+([^\s;]+)\s*;", conf, flags=re.M)
        host = s.group(1) if s else None
    return host, port or "80"


def nginx_resolvers(text: str) -> list[str]:
    """The addresses of the nginx.conf's ``resolver`` directives."""
    return [a for line in re.findall(r"^\s*resolver\s+([^;]+);", _nginx(text), flags=re.M)
            for a in line.split() if "=" not in a]


def nginx_listen(text: str) -> list[str]:
    """The ports the nginx.conf's servers listen on."""
    return [m.split(":")[-1] for m in re.findall(r"^\s*listen\s+([^\s;]+)", _nginx(text), flags=re.M)]


def _option(command: list[str], flag: str) -> str | None:
    return command[command.index(flag) + 1] if flag in command[:-1] else None


def _port(address: str | None) -> str | None:
    m = re.search(r":(\d+)$", address or "")
    return m.group(1) if m else None


def _probe(service: dict) -> str:
    test = (service.get("healthcheck") or {}).get("test") or []
    return " ".join(test) if isinstance(test, list) else str(test)


def _mounts(service: dict) -> dict[str, str]:
    out = {}
    for v in service.get("volumes") or []:
        if isinstance(v, str) and ":" in v:
            src, dst = v.split(":")[:2]
            out[src] = dst
        elif isinstance(v, dict):
            out[v.get("source")] = v.get("target")
    return out


def _env(service: dict) -> dict[str, str]:
    env = service.get("environment") or {}
    if isinstance(env, list):
        env = dict(e.split("=", 1) if "=" in e else (e, "${" + e + "}") for e in env)
    return {k: str(v) for k, v in env.items()}


def _aliases(service: dict) -> set[str]:
    nets = service.get("networks") or {}
    if isinstance(nets, list):
        return set()
    return {a for net in nets.values() for a in ((net or {}).get("aliases") or [])}


def _workers(services: dict) -> dict[str, dict]:
    return {name: s for name, s in services.items()
            if isinstance(s.get("command"), list) and s["command"][:2] == ["dask", "worker"]}


def _apis(services: dict) -> dict[str, dict]:
    """The services that run the API (the image's default command: no ``command`` of their own)."""
    return {name: s for name, s in services.items()
            if "command" not in s and "SEMIDAE_DASK_SCHEDULER" in _env(s)}


def _api_problems(name: str, api: dict) -> list[str]:
    found = []
    probe = _probe(api)
    if f"127.0.0.1:{API_PORT}/api/health" not in probe or "'ok'" not in probe:
        found.append(f"{name}: the health check must probe /api/health on port {API_PORT} and require status 'ok'")
    token = _env(api).get("SEMIDAE_API_TOKEN", "")
    if not re.fullmatch(r"\$\{SEMIDAE_API_TOKEN(:?-[^}]*)?\}", token):
        found.append(f"{name}: SEMIDAE_API_TOKEN must be passed from the environment of docker compose "
                     f"(got {_env(api).get('SEMIDAE_API_TOKEN')!r})")
    return found


def _dask_problems(doc: dict, apis: dict[str, dict], data_dir: str | None) -> list[str]:
    """Health, wiring and statelessness of the scheduler and the workers (``data_dir``: the
    image's SEMIDAE_DATA_DIR, where no worker may mount anything)."""
    services = doc.get("services") or {}
    scheduler = services["scheduler"]
    workers = _workers(services)
    found = []
    dash = _port(_option(scheduler.get("command") or [], "--dashboard-address"))
    if dash is None or f"127.0.0.1:{dash}/health" not in _probe(scheduler):
        found.append(f"scheduler: the health check must probe Dask's /health on its dashboard port ({dash})")
    for name, w in workers.items():
        port = _port(_option(w["command"], "--dashboard-address"))
        if port is None or f"127.0.0.1:{port}/health" not in _probe(w):
            found.append(f"{name}: the health check must probe Dask's /health on the worker's own "
                         f"--dashboard-address ({port})")

    sched_port = _option(scheduler.get("command") or [], "--port")
    addresses = {_env(api).get("SEMIDAE_DASK_SCHEDULER") for api in apis.values()}
    for name, api in apis.items():
        address = _env(api).get("SEMIDAE_DASK_SCHEDULER")
        if address != f"tcp://scheduler:{sched_port}":
            found.append(f"{name}: SEMIDAE_DASK_SCHEDULER is {address!r}, the scheduler listens at "
                         f"tcp://scheduler:{sched_port}")
    if len(workers) < 2:
        found.append(f"at least two Dask workers are needed (a job must survive one), found {sorted(workers)}")
    names = [_option(w["command"], "--name") for w in workers.values()]
    if len(set(names)) != len(names) or None in names:
        found.append(f"the workers need distinct --name values, got {names}")
    for name, w in workers.items():
        if {w["command"][2]} != addresses:
            found.append(f"{name}: connects to {w['command'][2]!r}, the api submits to {sorted(map(str, addresses))}")

    # stateless: nothing a worker mounts is the data volume or mounted by another service
    declared = doc.get("volumes") or {}
    for name, w in workers.items():
        mounts = _mounts(w)
        if DATA_VOLUME in mounts or data_dir in mounts.values():
            found.append(f"{name}: mounts the data volume ({DATA_VOLUME!r} or anything at {data_dir}); workers are "
                         "stateless (a job's inputs and outputs travel through Dask), only the API holds the data")
        shared = {src for src in mounts for other, s in services.items() if other != name and src in _mounts(s)}
        if shared:
            found.append(f"{name}: shares {sorted(shared)} with another service; a worker needs no shared disk, "
                         "only a kernel cache of its own")
        cache = [src for src, dst in mounts.items() if dst == CACHE_PATH]
        if not cache:
            found.append(f"{name}: must mount a kernel cache of its own at {CACHE_PATH} (compiled F-layers), "
                         f"mounts {mounts}")
        for src in cache:
            if src not in declared:
                found.append(f"{name}: its kernel cache {src!r} is not a declared named volume")
    return found


def _every_service_probed(services: dict) -> list[str]:
    return [f"{name}: no health check of its own (the image's probes the API on port {API_PORT})"
            for name, s in services.items() if not _probe(s)]


def problems(doc: dict, env: dict[str, str] | None = None) -> list[str]:
    """Every broken property of docker-compose.yml ``doc`` (empty when the deployment is sound)."""
    env = dockerfile_env() if env is None else env
    data_dir = env.get("SEMIDAE_DATA_DIR")
    services = doc.get("services") or {}
    api = services.get("api")
    if api is None or "scheduler" not in services:
        return ["the compose file must define the services 'api' and 'scheduler'"]
    found = _every_service_probed(services) + _api_problems("api", api)

    declared = doc.get("volumes") or {}
    for vol in (DATA_VOLUME, CACHE_VOLUME):
        if vol not in declared:
            found.append(f"the named volume {vol!r} is not declared")
    mounts = _mounts(api)
    if not data_dir or mounts.get(DATA_VOLUME) != data_dir:
        found.append(f"api: must mount {DATA_VOLUME!r} at the image's SEMIDAE_DATA_DIR ({data_dir}), mounts {mounts}")
    if mounts.get(CACHE_VOLUME) != CACHE_PATH:
        found.append(f"api: must mount {CACHE_VOLUME!r} at {CACHE_PATH} (compiled kernels), mounts {mounts}")
    return found + _dask_problems(doc, {"api": api}, data_dir)


def postgres_problems(doc: dict, nginx_conf: str) -> list[str]:
    """Every broken property of docker-compose.postgres.yml ``doc`` with the proxy's ``nginx_conf``."""
    services = doc.get("services") or {}
    missing = [s for s in ("proxy", "postgres", "scheduler") if s not in services]
    if missing:
        return [f"the PostgreSQL compose file must define the services {missing}"]
    apis = _apis(services)
    found = _every_service_probed(services)
    if len(apis) < 2:
        found.append(f"at least two API replicas are needed (one must survive the other), found {sorted(apis)}")
    for name, api in apis.items():
        found += _api_problems(name, api)

    # the database
    pg = services["postgres"]
    pg_env = _env(pg)
    if "pg_isready" not in _probe(pg):
        found.append("postgres: the health check must be pg_isready")
    pg_mounts = _mounts(pg)
    kept = [src for src, dst in pg_mounts.items() if dst == PGDATA and src in (doc.get("volumes") or {})]
    if not kept:
        found.append(f"postgres: must keep its cluster in a declared named volume at {PGDATA}, mounts {pg_mounts}")
    ids = []
    for name, api in apis.items():
        env = _env(api)
        url = urlsplit(env.get("SEMIDAE_DATABASE_URL", ""))
        if (url.scheme not in ("postgresql", "postgres") or url.hostname != "postgres"
                or url.path.lstrip("/") != pg_env.get("POSTGRES_DB") or url.username != pg_env.get("POSTGRES_USER")):
            found.append(f"{name}: SEMIDAE_DATABASE_URL must name the postgres service's database "
                         f"{pg_env.get('POSTGRES_DB')!r} as {pg_env.get('POSTGRES_USER')!r}, "
                         f"got {env.get('SEMIDAE_DATABASE_URL')!r}")
        elif url.password != pg_env.get("POSTGRES_PASSWORD"):
            found.append(f"{name}: the password in SEMIDAE_DATABASE_URL is not postgres' POSTGRES_PASSWORD")
        ids.append(env.get("SEMIDAE_SERVER_ID"))
        if _mounts(api):
            found.append(f"{name}: mounts {sorted(_mounts(api))}; an API replica on PostgreSQL keeps no state "
                         "of its own (its /data is a cache of the database)")
    if None in ids or len(set(ids)) != len(ids):
        found.append(f"the API replicas need distinct SEMIDAE_SERVER_ID values (a dead one's jobs are found by "
                     f"it), got {ids}")

    # the one port
    proxy = services["proxy"]
    if "/proxy/health" not in _probe(proxy):
        found.append("proxy: the health check must probe the proxy's own /proxy/health")
    host, port = nginx_target(nginx_conf)
    holders = {name for name, s in services.items() if host in _aliases(s)}
    if port != API_PORT or not apis or holders != set(apis):
        found.append(f"proxy: nginx.conf proxies to {host}:{port}, which must be the port {API_PORT} of a network "
                     f"alias every API replica and nothing else carries (carried by {sorted(holders)}, replicas "
                     f"{sorted(apis)})")
    if DOCKER_DNS not in nginx_resolvers(nginx_conf) or not re.search(r"proxy_pass\s+http://\$", _nginx(nginx_conf)):
        found.append(f"proxy: nginx.conf must resolve the replicas at run time (a variable in proxy_pass and "
                     f"resolver {DOCKER_DNS}), else a restarted replica on a new address is lost")
    published = [str(p).rsplit(":", 1)[-1] for p in proxy.get("ports") or []]
    if not published or not set(published) <= set(nginx_listen(nginx_conf)):
        found.append(f"proxy: publishes {published}, nginx listens on {nginx_listen(nginx_conf)}")
    for name, s in services.items():
        if name != "proxy" and s.get("ports"):
            found.append(f"{name}: publishes a port of its own; only the proxy is the deployment's one port")
    depends = set(proxy.get("depends_on") or {})
    if not set(apis) <= depends:
        found.append(f"proxy: must wait for every API replica (depends_on {sorted(depends)})")
    return found + _dask_problems(doc, apis, dockerfile_env().get("SEMIDAE_DATA_DIR"))
