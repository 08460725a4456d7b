"""Pure ASGI middleware: request-body size limit and security headers.

Pure ASGI (not ``BaseHTTPMiddleware``) so that streamed responses (server-sent events) pass
through untouched and cheaply.
"""
from __future__ import annotations

from starlette.exceptions import HTTPException
from starlette.responses import JSONResponse

#: The dashboard's policy: scripts only from this origin (no inline script, no eval); inline
#: styles are allowed because Plotly sets style attributes on the SVG it draws.
DASHBOARD_CSP = ("default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; "
                 "img-src 'self' data: blob:; font-src 'self' data:; connect-src 'self'; "
                 "frame-src 'self'; object-src 'none'; base-uri 'self'; form-action 'self'; "
                 "frame-ancestors 'none'")
#: Swagger UI and ReDoc load their own assets; they keep FastAPI's defaults.
NO_CSP_PREFIXES = ("/docs", "/redoc")

SECURITY_HEADERS = [
    (b"x-content-type-options", b"nosniff"),
    (b"x-frame-options", b"DENY"),
    (b"referrer-policy", b"no-referrer"),
    (b"cross-origin-opener-policy", b"same-origin"),
]


class SecurityHeaders:
    """Adds the security headers (and the CSP) unless the response set its own."""

    def __init__(self, app):
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        with_csp = not scope["path"].startswith(NO_CSP_PREFIXES)

        async def send_with_headers(message):
            if message["type"] == "http.response.start":
                headers = list(message.get("headers", []))
                present = {k.lower() for k, _ in headers}
                extra = list(SECURITY_HEADERS)
                if with_csp:
                    extra.append((b"content-security-policy", DASHBOARD_CSP.encode()))
                headers.extend((k, v) for k, v in extra if k not in present)
                message = {**message, "headers": headers}
            await send(message)

        await self.app(scope, receive, send_with_headers)


class BodyLimit:
    """413 for a request body over ``limit`` bytes, by Content-Length or while it streams in."""

    def __init__(self, app, limit: int):
        self.app = app
        self.limit = limit

    def _detail(self) -> str:
        return (f"the request body is larger than the limit of {self.limit} bytes "
                "(setting SEMIDAE_MAX_UPLOAD_BYTES)")

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        for key, value in scope.get("headers", []):
            if key == b"content-length":
                try:
                    too_big = int(value) > self.limit
                except ValueError:
                    too_big = False
                if too_big:
                    return await JSONResponse({"detail": self._detail()}, status_code=413)(scope, receive, send)
        seen = 0

        async def limited():
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.limit:
                    raise HTTPException(413, self._detail())
            return message

        await self.app(scope, limited, send)


class HostCheck:
    """400 (JSON) for a Host header outside ``allowed``: DNS-rebinding protection for a server
    on loopback, where a hostile page could otherwise reach it through a name it controls."""

    def __init__(self, app, allowed: list[str]):
        self.app = app
        self.allowed = {h.lower() for h in allowed}

    async def __call__(self, scope, receive, send):
        if scope["type"] not in ("http", "websocket"):
            return await self.app(scope, receive, send)
        host = ""
        for key, value in scope.get("headers", []):
            if key == b"host":
                host = value.decode("latin-1").lower()
                break
        name = host.rsplit(":", 1)[0] if not host.endswith("]") else host
        if name not in self.allowed and host not in self.allowed:
            detail = (f"host {host!r} is not served here; allowed: {sorted(self.allowed)} "
                      "(setting SEMIDAE_ALLOWED_HOSTS)")
            return await JSONResponse({"detail": detail}, status_code=400)(scope, receive, send)
        await self.app(scope, receive, send)
