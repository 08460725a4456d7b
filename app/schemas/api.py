"""Pydantic request/response schemas of every resource; they are the OpenAPI contract."""
from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field


class ErrorOut(BaseModel):
    """Every error: a sentence, or FastAPI's list of {loc, msg, type} naming the field."""

    detail: str | list[dict[str, Any]]


class Health(BaseModel):
    status: str = Field(..., description='"ok", or "degraded" with the reason in problem')
    problem: str | None = None
    version: str
    executor: str
    core: bool
    queued: int
    running: int
    data_dir_writable: bool
    auth_required: bool


class ModelCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: str = Field(..., min_length=1, max_length=200, description="a label for the model")
    description: dict[str, Any] = Field(..., description="the model description (see semidae.core.models.description)")


class ModelOut(BaseModel):
    id: str
    name: str
    builtin: bool
    created_at: str | None
    description: dict[str, Any]


class RecordingOut(BaseModel):
    id: str
    name: str
    created_at: str
    source_job: str | None = None
    rows: int
    columns: list[str]
    t0_s: float | None
    dt_s: float | None
    duration_s: float | None
    bytes: int


class RecordingData(RecordingOut):
    data: dict[str, list[float | None]] = Field(..., description="every column, 't' first, in CSV units")


class JobCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")
    kind: str = Field(..., description="simulate | train | reproduce | diagnose | synth")
    params: dict[str, Any] = Field(default_factory=dict, description="all optional; defaults = the paper's scenario")


class JobOut(BaseModel):
    id: str
    kind: str
    status: str = Field(..., description="queued | running | succeeded | failed | cancelled | interrupted")
    progress: float = Field(..., ge=0, le=1)
    message: str
    error: str | None
    params: dict[str, Any]
    created_at: str
    started_at: str | None
    finished_at: str | None
    cancel_requested: bool
    files: list[str] = Field(default_factory=list, description="declared output files (succeeded jobs)")


class JobResult(BaseModel):
    id: str
    kind: str
    status: str
    result: dict[str, Any]


class Event(BaseModel):
    seq: int
    type: str
    model_config = ConfigDict(extra="allow")
