"""/api/jobs: submit (202), list, status, result, declared output files, events (SSE), cancel.

A submission is checked completely before anything is stored: the kind, the ids it names,
the limits, the kind's own parameter validation. The work itself happens in the executor;
handlers only read and write the store.
"""
from __future__ import annotations

import asyncio
import json
import re
from typing import Any, Literal

from fastapi import APIRouter, Depends, HTTPException, Query, Request, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import FileResponse, StreamingResponse

from semidae.app.deps import field_error, get_store, iso, not_found
from semidae.app.jobs.params import ParamError, check_limits, translate, validate
from semidae.app.routers.models import lookup_model
from semidae.app.schemas.api import ErrorOut, Event, JobCreate, JobOut, JobResult
from semidae.app.store import QUEUED, RUNNING, STATUSES, SUCCEEDED, TERMINAL, SqlStore, is_id

router = APIRouter(prefix="/api/jobs", tags=["jobs"],
                   responses={400: {"model": ErrorOut}, 401: {"model": ErrorOut}, 413: {"model": ErrorOut},
                              422: {"model": ErrorOut}})

#: Seconds between two store polls of an open event stream; and between keep-alive comments.
EVENT_POLL_S = 0.25
KEEPALIVE_S = 15.0

MEDIA_TYPES = {".csv": "text/csv; charset=utf-8", ".html": "text/html; charset=utf-8",
               ".json": "application/json", ".png": "image/png", ".txt": "text/plain; charset=utf-8"}
#: Reports are generated from user data: render them in a sandbox, own scripts and inline ones only.
REPORT_CSP = ("sandbox allow-scripts; default-src 'none'; script-src 'self' 'unsafe-inline'; "
              "style-src 'self' 'unsafe-inline'; img-src 'self' data: blob:; font-src 'self' data:; "
              "frame-ancestors 'self'")


def job_out(job: dict) -> dict:
    files = job["files"] if job["status"] == SUCCEEDED else []
    return {"id": job["id"], "kind": job["kind"], "status": job["status"], "progress": job["progress"],
            "message": job["message"], "error": job["error"], "params": job["params"],
            "created_at": iso(job["created_at"]), "started_at": iso(job["started_at"]),
            "finished_at": iso(job["finished_at"]), "cancel_requested": job["cancel_requested"],
            "files": files if isinstance(files, list) else []}


def _job(store: SqlStore, job_id: str, full: bool = False) -> dict:
    job = store.get_job(job_id, full) if is_id(job_id) else None
    if job is None:
        raise not_found("job", job_id)
    return job


def submit(request: Request, response: Response, kind_name: str, params: dict[str, Any]) -> dict:
    """Check and queue one job; shared by POST /api/jobs and POST /api/recordings/synthetic."""
    state = request.app.state
    store: SqlStore = state.store
    kinds = state.kinds()
    kind = kinds.get(kind_name)
    if kind is None:
        raise field_error(422, ["body", "kind"], f"unknown job kind {kind_name!r}; allowed: "
                          + ", ".join(sorted(kinds)), "enum")
    try:
        check_limits(params, state.settings)
        resolved = translate(store, params, lambda mid: lookup_model(store, mid))
        validated = validate(kind, resolved)
        check_limits(validated, state.settings)
    except ParamError as exc:
        raise field_error(exc.status, ["body", *exc.loc], exc.msg, exc.type) from None
    queued = store.count_jobs(QUEUED)
    limit = state.settings.max_queued_jobs
    if queued >= limit:
        raise HTTPException(429, f"{queued} jobs are already queued (limit {limit}, setting "
                            "SEMIDAE_MAX_QUEUED_JOBS); retry when some have finished",
                            headers={"Retry-After": "5"})
    job = store.create_job(kind_name, params, validated)
    state.supervisor.wake()
    response.headers["Location"] = f"/api/jobs/{job['id']}"
    return job_out(job)


@router.post("", response_model=JobOut, status_code=202, responses={429: {"model": ErrorOut}})
def create_job(body: JobCreate, request: Request, response: Response):
    """Queue a job; 202 with its id. Poll GET /api/jobs/{id} or listen to its events."""
    return submit(request, response, body.kind, body.params)


@router.get("", response_model=list[JobOut])
def list_jobs(kind: str | None = Query(None, max_length=100),
              status: Literal[STATUSES] | None = Query(None),  # type: ignore[valid-type]
              limit: int = Query(200, ge=1, le=1000), store: SqlStore = Depends(get_store)):
    """Jobs, newest first, optionally of one kind and/or status."""
    return [job_out(j) for j in store.list_jobs(kind, status, limit)]


@router.get("/{job_id}", response_model=JobOut, responses={404: {"model": ErrorOut}})
async def read_job(job_id: str, store: SqlStore = Depends(get_store)):
    """Status, progress (0-1), message, timestamps and error of one job."""
    # The hottest endpoint (every dashboard polls it). One primary-key read of a small row in
    # WAL mode never waits for a writer, so it runs on the event loop: no thread hop, and no
    # queueing behind uploads in the thread pool.
    return job_out(_job(store, job_id))


@router.get("/{job_id}/result", response_model=JobResult,
            responses={404: {"model": ErrorOut}, 409: {"model": ErrorOut}})
def read_result(job_id: str, store: SqlStore = Depends(get_store)):
    """The JSON result of a succeeded job (409 while it is not)."""
    job = _job(store, job_id, full=True)
    if job["status"] != SUCCEEDED:
        why = f": {job['error']}" if job["error"] else ""
        raise HTTPException(409, f"job {job_id} is {job['status']}{why}; a result exists only once it succeeded")
    return {"id": job["id"], "kind": job["kind"], "status": job["status"], "result": job["result"]}


@router.get("/{job_id}/files/{name}", response_class=FileResponse,
            responses={404: {"model": ErrorOut}, 409: {"model": ErrorOut}})
def read_file(job_id: str, name: str, store: SqlStore = Depends(get_store)):
    """One output file the job declared in its result (CSV, HTML, JSON)."""
    job = _job(store, job_id)
    if job["status"] != SUCCEEDED:
        raise HTTPException(409, f"job {job_id} is {job['status']}; its files exist only once it succeeded")
    declared = job["files"]
    if name not in declared:
        raise HTTPException(404, f"job {job_id} declared no file named {name!r}; its files: {declared}")
    path = store.output_file(job_id, name)
    if path is None or path.resolve().parent != store.output_dir(job_id).resolve():
        raise HTTPException(404, f"the file {name!r} of job {job_id} is missing")
    suffix = path.suffix.lower()
    headers = {"Content-Security-Policy": REPORT_CSP, "X-Frame-Options": "SAMEORIGIN"} if suffix == ".html" else {}
    return FileResponse(path, media_type=MEDIA_TYPES.get(suffix, "application/octet-stream"), headers=headers,
                        content_disposition_type="inline" if suffix == ".html" else "attachment",
                        filename=name)


def _sse(ev: dict) -> str:
    kind = str(ev.get("type", "message"))
    if not re.fullmatch(r"[A-Za-z0-9_.-]{1,64}", kind):
        kind = "message"  # never let a type break the event-stream framing
    return f"id: {ev['seq']}\nevent: {kind}\ndata: {json.dumps(ev)}\n\n"


@router.get("/{job_id}/events", responses={200: {"content": {"text/event-stream": {}, "application/json": {}}},
                                           404: {"model": ErrorOut}})
async def job_events(job_id: str, request: Request,
                     after: int = Query(0, ge=0, description="only events with seq > after"),
                     format: Literal["sse", "json"] = Query("sse", description="sse streams until the job ends; json returns what exists"),
                     store: SqlStore = Depends(get_store)):
    """Progress, training-loss and status events as server-sent events (``?after=N`` resumes)."""
    job = await run_in_threadpool(_job, store, job_id)
    last_id = request.headers.get("last-event-id", "")
    if after == 0 and last_id.isdigit():
        after = int(last_id)
    if format == "json":
        events = await run_in_threadpool(store.events, job_id, after, 10_000)
        return [Event(**e) for e in events]

    async def stream():
        last, idle = after, 0.0
        yield "retry: 2000\n\n"
        while True:
            events = await run_in_threadpool(store.events, job_id, last, 500)
            for ev in events:
                last = ev["seq"]
                yield _sse(ev)
            if events:
                idle = 0.0
                continue
            job_now = await run_in_threadpool(store.get_job, job_id, False)
            if job_now is None or job_now["status"] in TERMINAL:
                if not await run_in_threadpool(store.events, job_id, last, 1):
                    yield f"event: end\ndata: {json.dumps({'status': job_now and job_now['status']})}\n\n"
                    return
                continue
            if await request.is_disconnected():
                return
            await asyncio.sleep(EVENT_POLL_S)
            idle += EVENT_POLL_S
            if idle >= KEEPALIVE_S:
                idle = 0.0
                yield ": keep-alive\n\n"

    del job
    return StreamingResponse(stream(), media_type="text/event-stream",
                             headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})


@router.delete("/{job_id}", response_model=JobOut, responses={404: {"model": ErrorOut}, 409: {"model": ErrorOut}})
def cancel_job(job_id: str, request: Request, store: SqlStore = Depends(get_store)):
    """Cancel a queued or running job; 409 when it has already ended."""
    _job(store, job_id)
    status = store.request_cancel(job_id)
    if status == RUNNING:
        request.app.state.supervisor.cancel(job_id)
    elif status in TERMINAL and status != "cancelled":
        raise HTTPException(409, f"job {job_id} has already ended ({status}); nothing to cancel")
    return job_out(store.get_job(job_id, False))
