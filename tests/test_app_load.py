"""A short load test against a real server on loopback (the long version is
``python -m tests.support.loadtest``): concurrent clients mixing polls, uploads and small jobs while a
long job runs; no request fails and every job finishes. Latency is printed, not asserted."""
from __future__ import annotations

import pytest

import asyncio

from tests.support.loadtest import run_load

#: subprocesses, servers and whole benchmark scripts: outside the quick loop (pytest -m 'not slow')
pytestmark = pytest.mark.slow


def test_short_load_no_errors_every_job_finishes(serve):
    base = serve(extra_kinds={"sleep": "tests.support.fakes:sleep"})
    summary = asyncio.run(run_load(
        base, clients=10, seconds=4.0,
        small={"kind": "sleep", "params": {"seconds": 0.05, "ticks": 1}},
        long={"kind": "sleep", "params": {"seconds": 3.0, "ticks": 30}}, settle_s=120))
    # the latencies are the benchmark's to report (benchmarks/bench_load.py), not the suite's
    assert summary["errors"] == 0, summary["first_errors"]
    assert summary["requests"].get("upload", 0) > 0 and summary["requests"].get("submit", 0) > 0
    assert summary["poll_latency_ms"]["n"] > 0
    assert summary["jobs"]["ended"] == {"succeeded": summary["jobs"]["submitted"]}
