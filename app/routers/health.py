"""/api/health: liveness plus the few facts an operator checks first."""
from __future__ import annotations

import os
from importlib import metadata

from fastapi import APIRouter, Request

from semidae.app.schemas.api import Health
from semidae.app.store import QUEUED, RUNNING

router = APIRouter(prefix="/api", tags=["health"])


def _version() -> str:
    try:
        return metadata.version("semidae")
    except metadata.PackageNotFoundError:
        return "0+unknown"


@router.get("/health", response_model=Health)
def health(request: Request):
    """``status`` is "ok" when the store answers and the data directory is writable, else "degraded"."""
    state = request.app.state
    writable = os.access(state.store.data_dir, os.W_OK)
    try:
        queued, running = state.store.count_jobs(QUEUED), state.store.count_jobs(RUNNING)
        store_ok = True
    except Exception:  # noqa: BLE001 - health must answer even when the store does not
        queued = running = 0
        store_ok = False
    executor = state.supervisor.executor
    problem = executor.problem
    if not writable:
        problem = f"the data directory {state.store.data_dir} is not writable"
    elif not store_ok:
        problem = "the store does not answer"
    return Health(status="ok" if problem is None else "degraded", version=_version(), problem=problem,
                  executor=executor.name, core=bool(state.core_kinds),
                  queued=queued, running=running, data_dir_writable=writable,
                  auth_required=bool(state.settings.api_token))
