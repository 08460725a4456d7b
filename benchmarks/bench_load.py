"""Load (issue 6): a real server on loopback, 50 clients for 60 s mixing status polls, job
lists, uploads and small simulation jobs while the quick paper experiment trains.

Starts ``uvicorn semidae.app.main:create_app --factory`` on a free loopback port with a temporary data
directory, runs :func:`tests.support.loadtest.run_load` and prints one JSON object (latency percentiles
of ``GET /api/jobs/{id}``, errors, how the jobs ended). ``--quick``: 10 clients for 10 s.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import tempfile

from tests.support.loadtest import free_port, run_load, start_server


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--clients", type=int, default=50)
    ap.add_argument("--seconds", type=float, default=60.0)
    args = ap.parse_args()
    clients, seconds = (10, 10.0) if args.quick else (args.clients, args.seconds)
    port = free_port()
    with tempfile.TemporaryDirectory() as data:
        try:
            proc = start_server(data, port, timeout_s=60)
        except RuntimeError as exc:
            raise SystemExit(f"the server did not start: {exc}")
        try:
            summary = asyncio.run(run_load(f"http://127.0.0.1:{port}", clients, seconds))
        finally:
            proc.terminate()
            proc.wait(timeout=30)
    summary["benchmark"] = "load"
    summary["machine_load_1min"] = os.getloadavg()[0]
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
