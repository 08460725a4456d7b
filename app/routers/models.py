"""/api/models: vehicle descriptions and model files.

Two models are built in and cannot be deleted: ``paper`` (the vehicle's description, the
paper's scenario and the default of every job) and ``reentry`` (the same vehicle as a model
file). Uploads are a vehicle description (``description``) or a model file's text (``file``,
TOML or JSON; parsed and built by the core, never executed; size-limited); a bad upload is
refused with the key path, line and column and stores nothing.
"""
from __future__ import annotations

from fastapi import APIRouter, Depends, HTTPException, Response

from semidae.app.config import Settings
from semidae.app.deps import field_error, get_app_settings, get_store, iso, not_found
from semidae.app.descriptions import PAPER_ID, PAPER_NAME, DescriptionError, paper_description, validate_description
from semidae.app.model_files import REENTRY_NAME, ModelFileUploadError, job_model, reentry_body, stored_body
from semidae.app.schemas.api import ErrorOut, ModelCreate, ModelOut
from semidae.app.store import SqlStore, is_id
from semidae.core.interfaces.model_ref import FILE_KEY, REENTRY_ID

router = APIRouter(prefix="/api/models", tags=["models"],
                   responses={400: {"model": ErrorOut}, 401: {"model": ErrorOut}, 413: {"model": ErrorOut},
                              422: {"model": ErrorOut}})

BUILTIN_IDS = (PAPER_ID, REENTRY_ID)


def _body_out(model_id: str, name: str, builtin: bool, created_at, body: dict, with_file: bool) -> ModelOut:
    if FILE_KEY in body:
        part = body[FILE_KEY]
        return ModelOut(id=model_id, name=name, builtin=builtin, created_at=created_at, kind="file",
                        summary=body.get("summary"), format=part.get("format", "toml"),
                        file=part["text"] if with_file else None)
    summary = reentry_body()["summary"] if builtin else None
    return ModelOut(id=model_id, name=name, builtin=builtin, created_at=created_at, kind="description",
                    description=body, summary=summary)


def _builtin(model_id: str, with_file: bool) -> ModelOut:
    if model_id == PAPER_ID:
        return _body_out(PAPER_ID, PAPER_NAME, True, None, paper_description(), with_file)
    return _body_out(REENTRY_ID, REENTRY_NAME, True, None, reentry_body(), with_file)


def _out(row: dict, with_file: bool = False) -> ModelOut:
    return _body_out(row["id"], row["name"], False, iso(row["created_at"]), row["body"], with_file)


def lookup_model(store: SqlStore, model_id: str) -> dict | None:
    """What a job's ``model`` id becomes: a description dict or a model file object; None when unknown."""
    if model_id == PAPER_ID:
        return paper_description()
    if model_id == REENTRY_ID:
        return job_model(reentry_body())
    row = store.get_model(model_id) if is_id(model_id) else None
    return None if row is None else job_model(row["body"])


@router.get("", response_model=list[ModelOut], response_model_exclude_none=False)
def list_models(store: SqlStore = Depends(get_store)):
    """Every model with its summary: the built-in ones first, then the stored ones, oldest first."""
    return [_builtin(PAPER_ID, False), _builtin(REENTRY_ID, False), *(_out(r) for r in store.list_models())]


@router.post("", response_model=ModelOut, status_code=201)
def create_model(body: ModelCreate, store: SqlStore = Depends(get_store),
                 settings: Settings = Depends(get_app_settings)):
    """Store a vehicle description or a model file after validating it with the core's schema."""
    if (body.description is None) == (body.file is None):
        raise field_error(422, ["body", "description" if body.file is None else "file"],
                          "give a model file's text in 'file' or a vehicle description in 'description' "
                          "(one of them)", "missing")
    if body.file is not None:
        size = len(body.file.encode())
        if size > settings.max_model_bytes:
            raise field_error(413, ["body", "file"], f"the model file has {size} bytes; the limit is "
                              f"{settings.max_model_bytes} (setting SEMIDAE_MAX_MODEL_BYTES)", "too_large")
        try:
            stored = stored_body(body.file, body.format)
        except ModelFileUploadError as exc:
            raise HTTPException(422, exc.detail(["body", "file"])) from None
        return _out(store.add_model(body.name or stored[FILE_KEY]["name"], stored))
    if body.name is None:
        raise field_error(422, ["body", "name"], "a vehicle description needs a name", "missing")
    try:
        description = validate_description(body.description)
    except DescriptionError as exc:
        raise HTTPException(422, [{**e, "loc": ["body", "description", *e["loc"]]} for e in exc.errors]) from None
    return _out(store.add_model(body.name, description))


@router.get("/{model_id}", response_model=ModelOut, responses={404: {"model": ErrorOut}})
def read_model(model_id: str, store: SqlStore = Depends(get_store)):
    """One model: its summary, and a model file's text."""
    if model_id in BUILTIN_IDS:
        return _builtin(model_id, True)
    row = store.get_model(model_id) if is_id(model_id) else None
    if row is None:
        raise not_found("model", model_id)
    return _out(row, with_file=True)


@router.delete("/{model_id}", status_code=204, responses={404: {"model": ErrorOut}, 409: {"model": ErrorOut}})
def delete_model(model_id: str, store: SqlStore = Depends(get_store)):
    if model_id in BUILTIN_IDS:
        raise HTTPException(409, f"the built-in model {model_id!r} cannot be deleted")
    if not (is_id(model_id) and store.delete_model(model_id)):
        raise not_found("model", model_id)
    return Response(status_code=204)
