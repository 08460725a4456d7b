"""Request dependencies: the app's store, settings and supervisor, the bearer-token guard,
and the error type every router raises for bad input."""
from __future__ import annotations

import hmac
from datetime import datetime, timezone
from typing import Any
from urllib.parse import urlsplit

from fastapi import HTTPException, Request

from semidae.app.config import Settings
from semidae.app.store import SqlStore

MUTATING = frozenset({"POST", "PUT", "PATCH", "DELETE"})


def get_store(request: Request) -> SqlStore:
    return request.app.state.store


def get_app_settings(request: Request) -> Settings:
    return request.app.state.settings


def _same_origin(request: Request, origin: str) -> bool:
    parts = urlsplit(origin)
    return parts.netloc.lower() == request.headers.get("host", "").lower()


def require_token(request: Request) -> None:
    """Guard of every mutating request.

    403 when a browser sends it from another origin (not this server, not in
    SEMIDAE_CORS_ORIGINS): a page elsewhere must not upload or submit through a user's
    browser. 401 without ``Authorization: Bearer <SEMIDAE_API_TOKEN>`` when a token is set.
    """
    if request.method not in MUTATING:
        return
    settings = request.app.state.settings
    origin = request.headers.get("origin")
    if origin and not _same_origin(request, origin) and origin not in settings.cors_origins:
        raise HTTPException(403, f"cross-origin request from {origin!r} refused; allow it with SEMIDAE_CORS_ORIGINS")
    token = settings.api_token
    if not token:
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
