"""/api/models: model descriptions; the paper's model is built in and cannot be deleted."""
from __future__ import annotations

from fastapi import APIRouter, Depends, HTTPException, Response

from semidae.app.deps import get_store, iso, not_found
from semidae.app.descriptions import PAPER_ID, PAPER_NAME, DescriptionError, paper_description, validate_description
from semidae.app.schemas.api import ErrorOut, ModelCreate, ModelOut
from semidae.app.store import SqlStore, is_id

router = APIRouter(prefix="/api/models", tags=["models"],
                   responses={400: {"model": ErrorOut}, 401: {"model": ErrorOut}, 413: {"model": ErrorOut},
                              422: {"model": ErrorOut}})


def _paper() -> ModelOut:
    return ModelOut(id=PAPER_ID, name=PAPER_NAME, builtin=True, created_at=None, description=paper_description())


def _out(row: dict) -> ModelOut:
    return ModelOut(id=row["id"], name=row["name"], builtin=False, created_at=iso(row["created_at"]),
                    description=row["body"])


def lookup_model(store: SqlStore, model_id: str) -> dict | None:
    """The description of a stored or built-in model, None when unknown."""
    if model_id == PAPER_ID:
        return paper_description()
    row = store.get_model(model_id) if is_id(model_id) else None
    return None if row is None else row["body"]


@router.get("", response_model=list[ModelOut])
def list_models(store: SqlStore = Depends(get_store)):
    """Every model: the built-in paper model first, then the stored ones, oldest first."""
    return [_paper(), *(_out(r) for r in store.list_models())]


@router.post("", response_model=ModelOut, status_code=201)
def create_model(body: ModelCreate, store: SqlStore = Depends(get_store)):
    """SqlStore a model description after validating it with the core's schema."""
    try:
        description = validate_description(body.description)
    except DescriptionError as exc:
        raise HTTPException(422, [{**e, "loc": ["body", "description", *e["loc"]]} for e in exc.errors]) from None
    return _out(store.add_model(body.name, description))


@router.get("/{model_id}", response_model=ModelOut, responses={404: {"model": ErrorOut}})
def read_model(model_id: str, store: SqlStore = Depends(get_store)):
    if model_id == PAPER_ID:
        return _paper()
    row = store.get_model(model_id) if is_id(model_id) else None
    if row is None:
        raise not_found("model", model_id)
    return _out(row)


@router.delete("/{model_id}", status_code=204, responses={404: {"model": ErrorOut}, 409: {"model": ErrorOut}})
def delete_model(model_id: str, store: SqlStore = Depends(get_store)):
    if model_id == PAPER_ID:
        raise HTTPException(409, "the built-in model 'paper' cannot be deleted")
    if not (is_id(model_id) and store.delete_model(model_id)):
        raise not_found("model", model_id)
    return Response(status_code=204)

