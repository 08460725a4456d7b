"""A bounded load test against a running server: ``python -m app.loadtest --url URL``.

N concurrent clients for T seconds mix status polls (``GET /api/jobs/{id}``), job lists,
small uploads and small jobs while one long job runs; each client has at most one job of its
own in flight, so the queue stays bounded and every job can finish. Prints one JSON object:
request counts, errors, latency percentiles of the status poll, and how the jobs ended.
"""
from __future__ import annotations

import argparse
import asyncio
import json
import random
import sys
import time

import httpx

CSV = "t,alpha_deg,A_deg\n" + "".join(f"{round(419 + 0.2 * k, 6)!r},{40 + k % 5},{10 + 0.1 * k}\n" for k in range(51))


def percentile(values: list[float], q: float) -> float | None:
    if not values:
        return None
    s = sorted(values)
    return s[min(len(s) - 1, int(round(q / 100 * (len(s) - 1))))]


async def _client(http: httpx.AsyncClient, stop: float, job_ids: list[str], small: dict, stats: dict,
                  rng: random.Random, headers: dict) -> None:
    mine: str | None = None
    while time.monotonic() < stop:
        r = rng.random()
        try:
            if r < 0.7 and job_ids:
                t0 = time.perf_counter()
                resp = await http.get(f"/api/jobs/{rng.choice(job_ids)}")
                stats["poll_ms"].append(1000 * (time.perf_counter() - t0))
                kind = "poll"
            elif r < 0.8:
                resp, kind = await http.get("/api/jobs", params={"limit": 50}), "list"
            elif r < 0.9:
                resp = await http.post("/api/recordings", headers=headers,
                                       files={"file": ("load.csv", CSV.encode(), "text/csv")})
                kind = "upload"
            else:
                if mine is not None:
                    job = (await http.get(f"/api/jobs/{mine}")).json()
                    if job["status"] in ("queued", "running"):
                        await asyncio.sleep(0.05)
                        continue
                resp = await http.post("/api/jobs", json=small, headers=headers)
                kind = "submit"
                if resp.status_code == 202:
                    mine = resp.json()["id"]
                    job_ids.append(mine)
            stats["requests"][kind] = stats["requests"].get(kind, 0) + 1
            if resp.status_code >= 400:
                stats["errors"].append(f"{kind} {resp.status_code} {resp.text[:200]}")
        except httpx.HTTPError as exc:
            stats["errors"].append(f"transport {type(exc).__name__}: {exc}")
        await asyncio.sleep(rng.uniform(0.0, 0.02))


async def run_load(url: str, clients: int = 50, seconds: float = 60.0, small: dict | None = None,
                   long: dict | None = None, token: str | None = None, seed: int = 0,
                   settle_s: float = 300.0) -> dict:
    """Run the load and return the summary dict (see the module docstring)."""
    small = small or {"kind": "simulate", "params": {"steps": 20}}
    long = long or {"kind": "train", "params": {}}
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    stats: dict = {"requests": {}, "errors": [], "poll_ms": []}
    limits = httpx.Limits(max_connections=clients + 5, max_keepalive_connections=clients + 5)
    async with httpx.AsyncClient(base_url=url, timeout=30.0, limits=limits) as http:
        first = await http.post("/api/jobs", json=long, headers=headers)
        if first.status_code != 202:
            raise RuntimeError(f"could not start the long job: {first.status_code} {first.text}")
        job_ids = [first.json()["id"]]
        stop = time.monotonic() + seconds
        rng = random.Random(seed)
        await asyncio.gather(*(_client(http, stop, job_ids, small, stats, random.Random(rng.random()), headers)
                               for _ in range(clients)))
        deadline = time.monotonic() + settle_s
        final: dict[str, str] = {}
        while time.monotonic() < deadline:
            for jid in job_ids:
                if final.get(jid) in (None, "queued", "running"):
                    final[jid] = (await http.get(f"/api/jobs/{jid}")).json()["status"]
            if all(s not in ("queued", "running") for s in final.values()):
                break
            await asyncio.sleep(0.25)
    ended: dict[str, int] = {}
    for s in final.values():
        ended[s] = ended.get(s, 0) + 1
    poll = stats["poll_ms"]
    return {"clients": clients, "seconds": seconds, "requests": stats["requests"],
            "errors": len(stats["errors"]), "first_errors": stats["errors"][:5],
            "poll_latency_ms": {"p50": percentile(poll, 50), "p95": percentile(poll, 95),
                                "p99": percentile(poll, 99), "max": max(poll) if poll else None,
                                "n": len(poll)},
            "jobs": {"submitted": len(job_ids), "ended": ended}}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m app.loadtest", description=__doc__.splitlines()[0])
    p.add_argument("--url", default="http://127.0.0.1:8000")
    p.add_argument("--clients", type=int, default=50)
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--small", default='{"kind": "simulate", "params": {"steps": 20}}', help="JSON job body")
    p.add_argument("--long", default='{"kind": "train", "params": {}}', help="JSON job body")
    p.add_argument("--token", default=None)
    args = p.parse_args(argv)
    summary = asyncio.run(run_load(args.url, args.clients, args.seconds, json.loads(args.small),
                                   json.loads(args.long), args.token))
    json.dump(summary, sys.stdout, indent=2)
    print()
    return 0 if summary["errors"] == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
