"""Load (issue 6): a real server on loopback, 50 clients for 60 s mixing status polls, job
lists, uploads and small simulation jobs while the quick paper experiment trains.

Starts ``uvicorn app.main:create_app --factory`` on a free loopback port with a temporary data
directory, runs :func:`app.loadtest.run_load` and prints one JSON object (latency percentiles
of ``GET /api/jobs/{id}``, errors, how the jobs ended). ``--quick``: 10 clients for 10 s.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx

from app.loadtest import run_load

ROOT = Path(__file__).resolve().parent.parent


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--clients", type=int, default=50)
    ap.add_argument("--seconds", type=float, default=60.0)
    args = ap.parse_args()
    clients, seconds = (10, 10.0) if args.quick else (args.clients, args.seconds)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with tempfile.TemporaryDirectory() as data:
        env = {**os.environ, "SEMIDAE_DATA_DIR": data, "PYTHONPATH": str(ROOT)}
        proc = subprocess.Popen([sys.executable, "-m", "uvicorn", "app.main:create_app", "--factory", "--host",
                                 "127.0.0.1", "--port", str(port), "--log-level", "warning"], cwd=ROOT, env=env)
        try:
            url = f"http://127.0.0.1:{port}"
            deadline = time.monotonic() + 60
            while True:
                try:
                    if httpx.get(f"{url}/api/health", timeout=2).status_code == 200:
                        break
                except httpx.HTTPError:
                    pass
                if time.monotonic() > deadline or proc.poll() is not None:
                    raise SystemExit("the server did not start")
                time.sleep(0.3)
            summary = asyncio.run(run_load(url, clients, seconds))
        finally:
            proc.terminate()
            proc.wait(timeout=30)
    summary["benchmark"] = "load"
    summary["machine_load_1min"] = os.getloadavg()[0]
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
