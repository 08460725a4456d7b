"""Polling a job until it reaches a status, for every API test (TestClient or a real server)."""

from __future__ import annotations

import time
from typing import Callable

TERMINAL = ("succeeded", "failed", "cancelled", "interrupted")


def wait_job(get: Callable[[str], object], job_id: str, until=TERMINAL, timeout_s: float = 30.0,
             poll_s: float = 0.05) -> dict:
    """Poll ``GET /api/jobs/{job_id}`` until its status is in ``until``; the job's JSON.

    ``get`` is ``client.get`` of a TestClient or ``httpx.get`` with a base URL bound (any callable
    taking the path and returning a response with ``.json()``). AssertionError after ``timeout_s``.
    """
    deadline = time.monotonic() + timeout_s
    job: dict = {}
    while True:
        job = get(f"/api/jobs/{job_id}").json()
        if job.get("status") in until:
            return job
        if time.monotonic() > deadline:
            raise AssertionError(f"job {job_id} still {job.get('status')} after {timeout_s} s (wanted {until}): {job}")
        time.sleep(poll_s)
