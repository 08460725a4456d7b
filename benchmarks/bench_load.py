"""Load (issues 6 and 16): a real server on loopback, 50 clients for 60 s mixing status polls,
job lists, uploads and small simulation jobs while the quick paper experiment trains - once on
the SQLite store, then once on the PostgreSQL store, in the same script on the same machine.

Starts ``uvicorn semidae.app.main:create_app --factory`` on a free loopback port with a temporary data
directory, runs :func:`tests.support.loadtest.run_load` and prints one JSON object: per store the
latency percentiles of ``GET /api/jobs/{id}``, errors and how the jobs ended, and the p99s side
by side. PostgreSQL: a fresh database on the server of ``--database-url`` (default
``$SEMIDAE_TEST_DATABASE_URL``, e.g. from ``eval "$(bash .ci/postgres-start)"``), dropped
afterwards; without one that half is reported as skipped. ``--quick``: 10 clients for 10 s.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import secrets
import tempfile
from urllib.parse import urlsplit, urlunsplit

from tests.support.loadtest import free_port, run_load, start_server


def run_once(clients: int, seconds: float, env: dict[str, str]) -> dict:
    port = free_port()
    with tempfile.TemporaryDirectory() as data:
        try:
            proc = start_server(data, port, env, timeout_s=60)
        except RuntimeError as exc:
            raise SystemExit(f"the server did not start: {exc}")
        try:
            return asyncio.run(run_load(f"http://127.0.0.1:{port}", clients, seconds))
        finally:
            proc.terminate()
            proc.wait(timeout=30)


def run_postgres(clients: int, seconds: float, server: str) -> dict:
    import psycopg

    name = f"semidae_bench_{secrets.token_hex(4)}"
    with psycopg.connect(server, autocommit=True) as admin:
        admin.execute(f'CREATE DATABASE "{name}"')
    try:
        url = urlunsplit(urlsplit(server)._replace(path=f"/{name}"))
        return run_once(clients, seconds, {"SEMIDAE_DATABASE_URL": url})
    finally:
        with psycopg.connect(server, autocommit=True) as admin:
            admin.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--clients", type=int, default=50)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--database-url", default=os.environ.get("SEMIDAE_TEST_DATABASE_URL"),
                    help="a PostgreSQL server to create the benchmark's database on")
    args = ap.parse_args()
    clients, seconds = (10, 10.0) if args.quick else (args.clients, args.seconds)
    summary = {"benchmark": "load", "clients": clients, "seconds": seconds}
    summary["sqlite"] = run_once(clients, seconds, {})
    if args.database_url:
        summary["postgres"] = run_postgres(clients, seconds, args.database_url)
    else:
        summary["postgres"] = {"skipped": "no PostgreSQL server: pass --database-url or set SEMIDAE_TEST_DATABASE_URL"}
    summary["poll_p99_ms"] = {store: summary[store].get("poll_latency_ms", {}).get("p99")
                              for store in ("sqlite", "postgres")}
    summary["machine_load_1min"] = os.getloadavg()[0]
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
