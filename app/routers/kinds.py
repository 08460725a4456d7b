"""/api/kinds: the job kinds this server runs, each with the JSON Schema of its parameters.

The schemas come from the core's parameter models (:mod:`semidae.core.interfaces.job_params`),
the same ones that validate a submitted job and give the CLI its defaults; the dashboard fills
its forms' defaults and limits from here instead of repeating them. They are also published as
OpenAPI components (``<Kind>Params``, see :func:`publish_schemas`). Kinds registered for tests
or diagnostics have no schema (``parameters`` is null).
"""
from __future__ import annotations

from typing import Any

from fastapi import APIRouter, FastAPI, Request
from pydantic import BaseModel, Field

router = APIRouter(prefix="/api", tags=["jobs"])


class KindOut(BaseModel):
    name: str
    parameters: dict[str, Any] | None = Field(None, description="JSON Schema of the job's params (defaults, limits, units)")


def _param_schemas() -> dict[str, dict]:
    try:
        from semidae.core.interfaces.job_params import schemas
    except ImportError:  # the service without its core: kinds without schemas
        return {}
    return schemas()


@router.get("/kinds", response_model=list[KindOut])
def list_kinds(request: Request):
    """Every kind a job may have, with its parameters' schema where the core defines one."""
    known = _param_schemas()
    return [KindOut(name=name, parameters=known.get(name)) for name in sorted(request.app.state.kinds())]


def publish_schemas(app: FastAPI) -> None:
    """Add each kind's parameter schema to the OpenAPI document's components (``SimulateParams`` …)."""
    build = app.openapi

    def openapi() -> dict:
        if app.openapi_schema is None:
            doc = build()
            components = doc.setdefault("components", {}).setdefault("schemas", {})
            for kind, schema in _param_schemas().items():
                for name, sub in schema.pop("$defs", {}).items():
                    components.setdefault(name, sub)
                components[f"{kind.capitalize()}Params"] = _refs_to_components(schema)
            app.openapi_schema = doc
        return app.openapi_schema

    app.openapi = openapi


def _refs_to_components(node):
    """Pydantic's ``#/$defs/X`` references, pointed at ``#/components/schemas/X``."""
    if isinstance(node, dict):
        return {k: (v.replace("#/$defs/", "#/components/schemas/") if k == "$ref" and isinstance(v, str)
                    else _refs_to_components(v)) for k, v in node.items()}
    if isinstance(node, list):
        return [_refs_to_components(v) for v in node]
    return node
