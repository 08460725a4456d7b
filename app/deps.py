"""Request dependencies: the app's store, settings and supervisor, the bearer-token guard,
and the error type every router raises for bad input."""
from __future__ import annotations

import hmac
from datetime import datetime, timezone
from typing import Any

from fastapi import HTTPException, Request

from app.config import Settings
from app.store import Store

MUTATING = frozenset({"POST", "PUT", "PATCH", "DELETE"})


def get_store(request: Request) -> Store:
    return request.app.state.store


def get_app_settings(request: Request) -> Settings:
    return request.app.state.settings


def require_token(request: Request) -> None:
    """401 on a mutating request without ``Authorization: Bearer <SEMIDAE_API_TOKEN>`` (when set)."""
    token = request.app.state.settings.api_token
    if not token or request.method not in MUTATING:
        return
    header = request.headers.get("authorization", "")
    scheme, _, given = header.partition(" ")
    if scheme.lower() != "bearer" or not hmac.compare_digest(given.strip().encode(), token.encode()):
        raise HTTPException(
            401,
            "this server requires 'Authorization: Bearer <token>' (the value of SEMIDAE_API_TOKEN) "
            "on requests that change state",
            headers={"WWW-Authenticate": "Bearer"},
        )


def field_error(status: int, loc: list[str | int], msg: str, type_: str = "value_error",
                **extra: Any) -> HTTPException:
    """An HTTPException whose detail has FastAPI's validation shape: [{loc, msg, type, ...}]."""
    return HTTPException(status, [{"loc": list(loc), "msg": msg, "type": type_, **extra}])


def not_found(what: str, ident: str) -> HTTPException:
    return HTTPException(404, f"no {what} with id {ident!r}")


def iso(ts: float | None) -> str | None:
    """Unix seconds to ISO 8601 UTC (None stays None)."""
    return None if ts is None else datetime.fromtimestamp(ts, timezone.utc).isoformat()
