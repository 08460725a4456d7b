"""Pydantic request/response schemas of every resource; they are the OpenAPI contract."""
from __future__ import annotations

from typing import Any, Literal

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
    """A vehicle description (``description``) or a model file's text (``file``, TOML or JSON)."""

    model_config = ConfigDict(extra="forbid")
    name: str | None = Field(None, min_length=1, max_length=200,
                             description="a label for the model (default: a model file's own name)")
    description: dict[str, Any] | None = Field(
        None, description="a vehicle model description (see semidae.core.models.description)")
    file: str | None = Field(None, description="a model file's text (docs/model-file.md): parsed, never executed; "
                                               "size-limited by SEMIDAE_MAX_MODEL_BYTES")
    format: Literal["toml", "json"] = Field("toml", description="the model file's format")


class ModelOut(BaseModel):
    id: str
    name: str
    builtin: bool
    created_at: str | None
    kind: Literal["description", "file"] = Field(
        ..., description="description: the vehicle's parameters (the paper's layout); file: a model file")
    description: dict[str, Any] | None = Field(None, description="the vehicle description (kind 'description')")
    summary: dict[str, Any] | None = Field(
        None, description="the model's states, algebraic variables, controls, outputs (name, unit, CSV column, "
                          "range, sigma), constants (value, unit, bounds), slots (inputs and ranges), alternatives "
                          "and integrator, in the file's units")
    format: Literal["toml", "json"] | None = Field(None, description="a model file's format")
    file: str | None = Field(None, description="the model file's text (GET /api/models/{id} only)")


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
