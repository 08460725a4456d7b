"""A bounded load test against a running server: ``python -m tests.support.loadtest --url URL``.

N concurrent clients for T seconds, each pausing ``--think`` s (mean) between requests like a
dashboard that polls, mix status polls (``GET /api/jobs/{id}``), job lists, small uploads and
small jobs while one long job runs. Each client has at most one job of its own in flight, so
the queue stays bounded and every job can finish. Prints one JSON object: request counts,
errors, latency percentiles of the status poll, and how the jobs ended.

The clients speak HTTP/1.1 over keep-alive asyncio streams directly (a few dozen lines below)
rather than through httpx: on a small machine httpx's async client spends more CPU per
request than the server does, so the load generator, not the server, would be measured.

:func:`start_server` (with :func:`free_port`) runs the real app under uvicorn in a subprocess
for the tests and benchmarks that need a live server; :func:`serving` is the same as a ``with``
block (start on a free port, stop at the end).
"""
from __future__ import annotations

import argparse
import asyncio
import contextlib
import http.client
import json
import os
import random
import socket
import subprocess
import sys
import time
import uuid
from pathlib import Path
from urllib.parse import urlencode, urlsplit

ROOT = Path(__file__).resolve().parent.parent
CSV = "t,alpha_deg,A_deg\n" + "".join(f"{round(419 + 0.2 * k, 6)!r},{40 + k % 5},{10 + 0.1 * k}\n" for k in range(51))


class HttpConnection:
    """One keep-alive HTTP/1.1 connection: ``await conn.request(method, path, body, headers)``."""

    def __init__(self, host: str, port: int):
        self.host, self.port = host, port
        self.reader = self.writer = None

    async def _open(self) -> None:
        self.reader, self.writer = await asyncio.open_connection(self.host, self.port)

    async def request(self, method: str, path: str, body: bytes = b"",
                      headers: dict[str, str] | None = None) -> tuple[int, bytes]:
        for attempt in (0, 1):  # one retry when the server closed an idle connection
            if self.writer is None:
                await self._open()
            head = [f"{method} {path} HTTP/1.1", f"Host: {self.host}:{self.port}", f"Content-Length: {len(body)}"]
            head += [f"{k}: {v}" for k, v in (headers or {}).items()]
            try:
                self.writer.write(("\r\n".join(head) + "\r\n\r\n").encode() + body)
                await self.writer.drain()
                return await self._response()
            except (ConnectionError, asyncio.IncompleteReadError):
                self.close()
                if attempt:
                    raise
        raise AssertionError("unreachable")

    async def _response(self) -> tuple[int, bytes]:
        raw = await self.reader.readuntil(b"\r\n\r\n")
        lines = raw.decode("latin-1").split("\r\n")
        status = int(lines[0].split()[1])
        fields = {k.strip().lower(): v.strip() for k, _, v in (ln.partition(":") for ln in lines[1:] if ln)}
        if fields.get("transfer-encoding", "").lower() == "chunked":
            body = b""
            while True:
                size = int((await self.reader.readuntil(b"\r\n")).split(b";")[0], 16)
                chunk = await self.reader.readexactly(size + 2)
                if size == 0:
                    break
                body += chunk[:-2]
        else:
            body = await self.reader.readexactly(int(fields.get("content-length", "0")))
        if fields.get("connection", "").lower() == "close":
            self.close()
        return status, body

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
        self.reader = self.writer = None


def percentile(values: list[float], q: float) -> float | None:
    if not values:
        return None
    s = sorted(values)
    return s[min(len(s) - 1, int(round(q / 100 * (len(s) - 1))))]


def free_port() -> int:
    """A TCP port on 127.0.0.1 that the OS reports free right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _healthy(port: int) -> bool:
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=1)
    try:
        conn.request("GET", "/api/health")
        return conn.getresponse().status == 200
    except (OSError, http.client.HTTPException):
        return False
    finally:
        conn.close()


def start_server(data_dir: str | Path, port: int, env: dict[str, str | None] | None = None,
                 timeout_s: float = 30.0, capture_output: bool = False,
                 log_path: str | Path | None = None) -> subprocess.Popen:
    """Start ``uvicorn semidae.app.main:create_app --factory`` on 127.0.0.1:``port`` in a subprocess.

    Returns once ``GET /api/health`` answers 200; the caller stops the process (:func:`stop_server`).
    ``env`` adds variables (e.g. ``SEMIDAE_EXTRA_KINDS``) to this process's environment, with
    ``SEMIDAE_DATA_DIR=data_dir``; a value None removes the variable (e.g. an inherited
    ``SEMIDAE_API_TOKEN``); a ``PYTHONPATH`` in ``env`` is kept, after the repository.
    ``capture_output`` pipes the server's stdout and stderr so that an early exit can show them;
    ``log_path`` writes them to that file instead (for servers that live long: a pipe nobody
    reads would fill up). Raises RuntimeError when the server exits first or is not healthy
    within ``timeout_s`` seconds (it is killed then).
    """
    extra = dict(env or {})
    paths = [str(ROOT), extra.pop("PYTHONPATH", None), os.environ.get("PYTHONPATH")]
    full_env = {**os.environ, "SEMIDAE_DATA_DIR": str(data_dir), **extra,
                "PYTHONPATH": os.pathsep.join(filter(None, paths))}
    full_env = {k: v for k, v in full_env.items() if v is not None}
    log = open(log_path, "wb") if log_path is not None else None
    if log is not None:
        output = {"stdout": log, "stderr": subprocess.STDOUT}
    else:
        output = {"stdout": subprocess.PIPE, "stderr": subprocess.STDOUT} if capture_output else {}
    proc = subprocess.Popen([sys.executable, "-m", "uvicorn", "semidae.app.main:create_app", "--factory",
                             "--host", "127.0.0.1", "--port", str(port), "--log-level", "warning"],
                            cwd=ROOT, env=full_env, **output)
    if log is not None:
        log.close()  # the child holds its own descriptor
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            said = ": " + proc.stdout.read().decode(errors="replace") if proc.stdout else ""
            if log_path is not None:
                said = ": " + Path(log_path).read_text(errors="replace")[-2000:]
            raise RuntimeError(f"the server exited ({proc.returncode}){said}")
        if _healthy(port):
            return proc
        time.sleep(0.1)
    proc.kill()
    proc.wait()
    raise RuntimeError(f"the server did not answer /api/health within {timeout_s} s")


def stop_server(proc: subprocess.Popen, timeout_s: float = 20.0) -> None:
    """SIGTERM, wait up to ``timeout_s`` seconds, then kill: a server that does not stop is killed."""
    proc.terminate()
    try:
        proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


@contextlib.contextmanager
def serving(data_dir: str | Path, env: dict[str, str | None] | None = None, **kwargs):
    """A running server on a free port for the ``with`` block; yields its base URL.

    ``env`` and ``kwargs`` as for :func:`start_server`; stopped with :func:`stop_server`."""
    port = free_port()
    proc = start_server(data_dir, port, env, **kwargs)
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        stop_server(proc)


def _multipart(name: str, data: bytes) -> tuple[bytes, str]:
    boundary = uuid.uuid4().hex
    body = (f"--{boundary}\r\nContent-Disposition: form-data; name=\"file\"; filename=\"{name}\"\r\n"
            "Content-Type: text/csv\r\n\r\n").encode() + data + f"\r\n--{boundary}--\r\n".encode()
    return body, f"multipart/form-data; boundary={boundary}"


async def _client(conn: HttpConnection, stop: float, job_ids: list[str], small: dict, stats: dict,
                  rng: random.Random, auth: dict, think_s: float) -> None:
    mine: str | None = None
    upload, upload_type = _multipart("load.csv", CSV.encode())
    small_body = json.dumps(small).encode()
    while time.monotonic() < stop:
        r = rng.random()
        try:
            if r < 0.7 and job_ids:
                t0 = time.perf_counter()
                status, body = await conn.request("GET", f"/api/jobs/{rng.choice(job_ids)}")
                stats["poll_ms"].append(1000 * (time.perf_counter() - t0))
                kind = "poll"
            elif r < 0.8:
                status, body = await conn.request("GET", "/api/jobs?" + urlencode({"limit": 50}))
                kind = "list"
            elif r < 0.9:
                status, body = await conn.request("POST", "/api/recordings", upload,
                                                  {"Content-Type": upload_type, **auth})
                kind = "upload"
            else:
                if mine is not None:
                    _, body = await conn.request("GET", f"/api/jobs/{mine}")
                    if json.loads(body)["status"] in ("queued", "running"):
                        await asyncio.sleep(think_s)
                        continue
                status, body = await conn.request("POST", "/api/jobs", small_body,
                                                  {"Content-Type": "application/json", **auth})
                kind = "submit"
                if status == 202:
                    mine = json.loads(body)["id"]
                    job_ids.append(mine)
            stats["requests"][kind] = stats["requests"].get(kind, 0) + 1
            if status >= 400:
                stats["errors"].append(f"{kind} {status} {body[:200]!r}")
        except (OSError, asyncio.IncompleteReadError, ValueError) as exc:
            stats["errors"].append(f"transport {type(exc).__name__}: {exc}")
            conn.close()
        await asyncio.sleep(rng.uniform(0.5, 1.5) * think_s)


async def run_load(url: str, clients: int = 50, seconds: float = 60.0, small: dict | None = None,
                   long: dict | None = None, token: str | None = None, seed: int = 0,
                   settle_s: float = 300.0, think_s: float = 0.2) -> dict:
    """Run the load and return the summary dict (see the module docstring)."""
    small = small or {"kind": "simulate", "params": {"steps": 20}}
    long = long or {"kind": "reproduce", "params": {"quick": True}}
    auth = {"Authorization": f"Bearer {token}"} if token else {}
    parts = urlsplit(url)
    host, port = parts.hostname or "127.0.0.1", parts.port or 80
    stats: dict = {"requests": {}, "errors": [], "poll_ms": []}
    control = HttpConnection(host, port)
    status, body = await control.request("POST", "/api/jobs", json.dumps(long).encode(),
                                         {"Content-Type": "application/json", **auth})
    if status != 202:
        raise RuntimeError(f"could not start the long job: {status} {body[:300]!r}")
    job_ids = [json.loads(body)["id"]]
    conns = [HttpConnection(host, port) for _ in range(clients)]
    stop = time.monotonic() + seconds
    rng = random.Random(seed)
    started = time.monotonic()
    await asyncio.gather(*(_client(c, stop, job_ids, small, stats, random.Random(rng.random()), auth, think_s)
                           for c in conns))
    elapsed = time.monotonic() - started
    for c in conns:
        c.close()
    deadline = time.monotonic() + settle_s
    final: dict[str, str] = {}
    while time.monotonic() < deadline:
        for jid in job_ids:
            if final.get(jid) in (None, "queued", "running"):
                final[jid] = json.loads((await control.request("GET", f"/api/jobs/{jid}"))[1])["status"]
        if all(s not in ("queued", "running") for s in final.values()):
            break
        await asyncio.sleep(0.25)
    control.close()
    ended: dict[str, int] = {}
    for s in final.values():
        ended[s] = ended.get(s, 0) + 1
    poll = stats["poll_ms"]
    return {"clients": clients, "seconds": seconds, "think_s": think_s, "requests": stats["requests"],
            "requests_per_s": round(sum(stats["requests"].values()) / elapsed, 1),
            "errors": len(stats["errors"]), "first_errors": stats["errors"][:5],
            "poll_latency_ms": {"p50": percentile(poll, 50), "p95": percentile(poll, 95),
                                "p99": percentile(poll, 99), "max": max(poll) if poll else None,
                                "n": len(poll)},
            "jobs": {"submitted": len(job_ids), "ended": ended}}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tests.support.loadtest", description=__doc__.splitlines()[0])
    p.add_argument("--url", default="http://127.0.0.1:8000")
    p.add_argument("--clients", type=int, default=50)
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--small", default='{"kind": "simulate", "params": {"steps": 20}}', help="JSON job body")
    p.add_argument("--long", default='{"kind": "reproduce", "params": {"quick": true}}',
                   help="JSON body of the long job (default: the paper's experiment, quick, which trains)")
    p.add_argument("--token", default=None)
    p.add_argument("--think", type=float, default=0.2, help="mean pause of a client between requests, s")
    args = p.parse_args(argv)
    summary = asyncio.run(run_load(args.url, args.clients, args.seconds, json.loads(args.small),
                                   json.loads(args.long), args.token, think_s=args.think))
    json.dump(summary, sys.stdout, indent=2)
    print()
    return 0 if summary["errors"] == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
