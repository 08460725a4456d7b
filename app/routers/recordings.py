"""/api/recordings: upload (multipart field ``file``), list, read as JSON columns, download,
delete; and ``POST /api/recordings/synthetic``, which runs a ``synth`` job whose CSV outputs
become stored recordings (their ids appear in the job's ``result.recording_ids``).

Synthesis is a job rather than a synchronous call because it integrates the model (seconds,
CPU) and CPU work never runs in a request handler.
"""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Any

from fastapi import APIRouter, Body, Depends, File, Form, HTTPException, Request, Response, UploadFile
from fastapi.responses import FileResponse

from semidae.app.config import Settings
from semidae.app.deps import field_error, get_app_settings, get_store, iso, not_found
from semidae.app.recording_files import UploadError, import_recording, parse_recording, recording_columns
from semidae.app.schemas.api import ErrorOut, JobOut, RecordingData, RecordingOut
from semidae.app.store import SqlStore, is_id

router = APIRouter(prefix="/api/recordings", tags=["recordings"],
                   responses={400: {"model": ErrorOut}, 401: {"model": ErrorOut}, 413: {"model": ErrorOut},
                              422: {"model": ErrorOut}})

MAX_NAME = 200


def _out(row: dict) -> dict:
    return {"id": row["id"], "name": row["name"], "created_at": iso(row["created_at"]),
            "source_job": row.get("source_job"), **row["meta"]}


def _row(store: SqlStore, rec_id: str) -> dict:
    row = store.get_recording(rec_id) if is_id(rec_id) else None
    if row is None:
        raise not_found("recording", rec_id)
    return row


@lru_cache(maxsize=16)
def _columns(path: str, mtime_ns: int) -> dict[str, list]:
    return recording_columns(parse_recording(Path(path).read_bytes(), None, any_model=True))


@router.get("", response_model=list[RecordingOut])
def list_recordings(store: SqlStore = Depends(get_store)):
    """Every stored recording (metadata only), oldest first."""
    return [_out(r) for r in store.list_recordings()]


@router.post("", response_model=RecordingOut, status_code=201,
             responses={413: {"model": ErrorOut}})
def upload_recording(file: UploadFile = File(..., description="a recording CSV (schema: docs/recordings.md)"),
                     name: str | None = Form(None, max_length=MAX_NAME),
                     model: str | None = Form(None, max_length=MAX_NAME,
                                              description="the model whose columns, units and ranges the recording "
                                                          "has (a model id; default the vehicle's, SPEC.md)"),
                     store: SqlStore = Depends(get_store), settings: Settings = Depends(get_app_settings)):
    """Validate an uploaded CSV against the recording schema (the vehicle's, or ``model``'s) and
    store it unchanged."""
    from semidae.app.model_files import recording_schema
    from semidae.app.routers.models import lookup_model

    schema = None
    if model:
        body = lookup_model(store, model)
        if body is None:
            raise field_error(422, ["body", "model"], f"no model with id {model!r}", "not_found")
        schema = recording_schema(body)
    limit = settings.max_upload_bytes
    data = file.file.read(limit + 1)
    if len(data) > limit:
        raise field_error(413, ["body", "file"], f"the file is larger than the limit of {limit} bytes "
                          "(setting SEMIDAE_MAX_UPLOAD_BYTES)", "too_large")
    label = (name or (file.filename or "recording").rsplit("/", 1)[-1].removesuffix(".csv"))[:MAX_NAME] or "recording"
    try:
        row = import_recording(store, data, label, max_bytes=limit, schema=schema)
    except UploadError as exc:
        raise field_error(422, ["body", "file"], str(exc), "recording", row=exc.row, column=exc.column) from None
    return _out(row)


@router.post("/synthetic", response_model=JobOut, status_code=202,
             responses={404: {"model": ErrorOut}, 429: {"model": ErrorOut}})
def synthesise_recording(request: Request, response: Response,
                         params: dict[str, Any] = Body(default_factory=dict,
                                                       description="synth parameters: effects, seed, noise, channels, steps")):
    """Start a ``synth`` job; when it succeeds its CSVs are stored recordings (``result.recording_ids``)."""
    from semidae.app.routers.jobs import submit

    return submit(request, response, "synth", params)


@router.get("/{rec_id}", response_model=RecordingData, responses={404: {"model": ErrorOut}})
def read_recording(rec_id: str, store: SqlStore = Depends(get_store)):
    """Metadata plus every column as JSON lists."""
    row = _row(store, rec_id)
    try:
        path = store.recording_path(rec_id)
        data = _columns(str(path), path.stat().st_mtime_ns)
    except (FileNotFoundError, UploadError):
        raise HTTPException(410, f"the file of recording {rec_id!r} is missing or damaged") from None
    return {**_out(row), "data": data}


@router.get("/{rec_id}/csv", response_class=FileResponse, responses={404: {"model": ErrorOut}})
def download_recording(rec_id: str, store: SqlStore = Depends(get_store)):
    """The CSV exactly as uploaded."""
    row = _row(store, rec_id)
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in row["name"]) or "recording"
    try:
        path = store.recording_path(rec_id)
    except FileNotFoundError:
        raise HTTPException(410, f"the file of recording {rec_id!r} is missing") from None
    return FileResponse(path, media_type="text/csv", filename=f"{safe}.csv")


@router.delete("/{rec_id}", status_code=204, responses={404: {"model": ErrorOut}})
def delete_recording(rec_id: str, store: SqlStore = Depends(get_store)):
    if not (is_id(rec_id) and store.delete_recording(rec_id)):
        raise not_found("recording", rec_id)
    return Response(status_code=204)
