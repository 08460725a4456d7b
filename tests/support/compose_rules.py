"""What the deployment must be, read off docker-compose.yml and the Dockerfile without an engine.

:func:`problems` lists, in words, every way the compose file breaks the deployment's contract:

- health: every service has a health check of its own, probing the port that service serves
  (the api its ``/api/health`` and its ``"ok"`` status, the scheduler and each worker Dask's
  ``/health`` on their own ``--dashboard-address``), never the image's API probe where no API runs;
- volumes: the api and every worker mount the same data volume at the image's
  ``SEMIDAE_DATA_DIR`` and the kernel cache at the semidae user's cache folder, both declared;
- token: the api takes ``SEMIDAE_API_TOKEN`` from the environment of ``docker compose``;
- wiring: every worker connects to the address the api submits to (``SEMIDAE_DASK_SCHEDULER``),
  which is the scheduler service on its ``--port``; at least two workers with distinct names.

tests/deploy/test_compose_rules.py runs these on the real files and on copies broken on purpose;
tests/deploy/test_compose.py runs them before building anything.
"""
from __future__ import annotations

import re
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[2]
DATA_VOLUME, CACHE_VOLUME = "semidae-data", "semidae-cache"
CACHE_PATH = "/home/semidae/.cache/semidae"


def load(root: Path = ROOT) -> dict:
    """docker-compose.yml as a dict (YAML anchors and merge keys resolved)."""
    return yaml.safe_load((root / "docker-compose.yml").read_text())


def dockerfile_env(root: Path = ROOT) -> dict[str, str]:
    """The ``ENV`` settings of the Dockerfile (``KEY=value`` form, continuation lines joined)."""
    text = (root / "Dockerfile").read_text().replace("\\\n", " ")
    env: dict[str, str] = {}
    for line in text.splitlines():
        if line.startswith("ENV "):
            env.update(re.findall(r"(\w+)=(\S+)", line))
    return env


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


def problems(doc: dict, env: dict[str, str] | None = None) -> list[str]:
    """Every broken property of the compose file ``doc`` (empty when the deployment is sound)."""
    env = dockerfile_env() if env is None else env
    data_dir = env.get("SEMIDAE_DATA_DIR")
    services = doc.get("services") or {}
    found: list[str] = []
    api = services.get("api")
    scheduler = services.get("scheduler")
    if api is None or scheduler is None:
        return ["the compose file must define the services 'api' and 'scheduler'"]
    workers = {name: s for name, s in services.items()
               if isinstance(s.get("command"), list) and s["command"][:2] == ["dask", "worker"]}

    # health checks fit each service
    for name, service in services.items():
        if not _probe(service):
            found.append(f"{name}: no health check of its own (the image's probes the API on port 8000)")
    probe = _probe(api)
    if "127.0.0.1:8000/api/health" not in probe or "'ok'" not in probe:
        found.append("api: the health check must probe /api/health on port 8000 and require status 'ok'")
    dash = _port(_option(scheduler.get("command") or [], "--dashboard-address"))
    if dash is None or f"127.0.0.1:{dash}/health" not in _probe(scheduler):
        found.append(f"scheduler: the health check must probe Dask's /health on its dashboard port ({dash})")
    for name, w in workers.items():
        port = _port(_option(w["command"], "--dashboard-address"))
        if port is None or f"127.0.0.1:{port}/health" not in _probe(w):
            found.append(f"{name}: the health check must probe Dask's /health on the worker's own "
                         f"--dashboard-address ({port})")

    # the shared volumes
    declared = doc.get("volumes") or {}
    for vol in (DATA_VOLUME, CACHE_VOLUME):
        if vol not in declared:
            found.append(f"the named volume {vol!r} is not declared")
    for name, service in {"api": api, **workers}.items():
        mounts = _mounts(service)
        if not data_dir or mounts.get(DATA_VOLUME) != data_dir:
            found.append(f"{name}: must mount {DATA_VOLUME!r} at the image's SEMIDAE_DATA_DIR ({data_dir}), "
                         f"mounts {mounts}")
        if mounts.get(CACHE_VOLUME) != CACHE_PATH:
            found.append(f"{name}: must mount {CACHE_VOLUME!r} at {CACHE_PATH} (compiled kernels), mounts {mounts}")

    # the token comes from the environment
    api_env = api.get("environment") or {}
    if isinstance(api_env, list):
        api_env = dict(e.split("=", 1) if "=" in e else (e, "${" + e + "}") for e in api_env)
    if not re.fullmatch(r"\$\{SEMIDAE_API_TOKEN(:?-[^}]*)?\}", str(api_env.get("SEMIDAE_API_TOKEN", ""))):
        found.append("api: SEMIDAE_API_TOKEN must be passed from the environment of docker compose "
                     f"(got {api_env.get('SEMIDAE_API_TOKEN')!r})")

    # the workers' wiring
    address = api_env.get("SEMIDAE_DASK_SCHEDULER")
    sched_port = _option(scheduler.get("command") or [], "--port")
    if address != f"tcp://scheduler:{sched_port}":
        found.append(f"api: SEMIDAE_DASK_SCHEDULER is {address!r}, the scheduler listens at tcp://scheduler:{sched_port}")
    if len(workers) < 2:
        found.append(f"at least two Dask workers are needed (a job must survive one), found {sorted(workers)}")
    names = [_option(w["command"], "--name") for w in workers.values()]
    if len(set(names)) != len(names) or None in names:
        found.append(f"the workers need distinct --name values, got {names}")
    for name, w in workers.items():
        if w["command"][2] != address:
            found.append(f"{name}: connects to {w['command'][2]!r}, the api submits to {address!r}")
    return found
