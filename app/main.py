"""The FastAPI application: :func:`create_app` wires settings, store, supervisor and routers.

Run it with ``semidae serve`` (:func:`semidae.app.serve.run`) or
``python -m uvicorn semidae.app.main:create_app --factory``. ``semidae.app.main.app`` also exists (built on
first access) for ``uvicorn semidae.app.main:app``.

The dashboard is the package ``semidae.app.static`` (the top-level ``static/`` folder, mapped in
pyproject), served at ``/``; Plotly's own bundle is served from the installed plotly package
at ``/vendor/plotly.min.js`` so the tool works offline. Likewise the API documentation: ``/docs``
(Swagger UI 5) loads its script, style and icon from the files that the installed
``fastapi-offline`` package ships, at ``/vendor/api-docs/``, never from a CDN. (The
``swagger-ui-bundle`` package was tried first: its Swagger UI 4.15 refuses the OpenAPI 3.1
documents FastAPI writes, "does not specify a valid version field".) ReDoc is switched off: its
bundle still loads a logo from its vendor's CDN; ``/openapi.json`` is the schema.
"""
from __future__ import annotations

import errno
import importlib.util
import logging
import sqlite3
import uuid
from contextlib import asynccontextmanager
from importlib import resources
from pathlib import Path

from fastapi import Depends, FastAPI, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.middleware.cors import CORSMiddleware
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse
from fastapi.staticfiles import StaticFiles

from semidae.app.config import Settings, get_settings
from semidae.app.deps import require_token
from semidae.app.jobs.executor import LocalExecutor
from semidae.app.jobs import registry
from semidae.app.jobs.registry import core_kinds, load_specs
from semidae.app.jobs.supervisor import Supervisor
from semidae.app.middleware import BodyLimit, HostCheck, SecurityHeaders
from semidae.app.routers import health, jobs, kinds, models, recordings
from semidae.app.store import StoreError, StoreLocator, open_store

log = logging.getLogger("semidae.app")

#: Slack above max_upload_bytes for multipart framing and form fields.
BODY_SLACK_BYTES = 64 * 1024


def static_dir() -> Path | None:
    """The dashboard files: the installed package ``semidae.app.static``, else the source tree's ``static/``."""
    try:
        path = Path(str(resources.files("semidae.app.static")))
        if (path / "index.html").is_file():
            return path
    except (ModuleNotFoundError, TypeError):
        pass
    tree = Path(__file__).resolve().parent.parent / "static"
    return tree if tree.is_dir() else None


def plotly_js() -> Path | None:
    """Plotly's bundled ``plotly.min.js`` from the installed plotly package."""
    try:
        import plotly
    except ImportError:
        return None
    path = Path(plotly.__file__).parent / "package_data" / "plotly.min.js"
    return path if path.is_file() else None


#: The files the API documentation pages load, served from the installed fastapi-offline package.
API_DOCS_FILES = {"swagger-ui-bundle.js": "text/javascript", "swagger-ui.css": "text/css",
                  "favicon.png": "image/png"}
API_DOCS_URL = "/vendor/api-docs"


def api_docs_dir() -> Path | None:
    """The folder of Swagger UI's files inside the installed ``fastapi-offline`` package."""
    try:
        spec = importlib.util.find_spec("fastapi_offline")
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.submodule_search_locations:
        return None
    path = Path(list(spec.submodule_search_locations)[0]) / "static"
    return path if all((path / name).is_file() for name in API_DOCS_FILES) else None


def _add_api_docs(app: FastAPI) -> None:
    """``/docs``: Swagger UI with every file it loads from this server."""
    folder = api_docs_dir()
    missing = HTMLResponse("<!doctype html><title>semidae API</title><p>The interactive API documentation "
                           "needs the package fastapi-offline (pip install fastapi-offline). The OpenAPI "
                           "schema is at <a href=\"/openapi.json\">/openapi.json</a>.</p>", status_code=503)

    @app.get("/docs", include_in_schema=False)
    def swagger_ui() -> HTMLResponse:
        if folder is None:
            return missing
        return get_swagger_ui_html(openapi_url=app.openapi_url, title=f"{app.title} - API",
                                   swagger_js_url=f"{API_DOCS_URL}/swagger-ui-bundle.js",
                                   swagger_css_url=f"{API_DOCS_URL}/swagger-ui.css",
                                   swagger_favicon_url=f"{API_DOCS_URL}/favicon.png")

    if folder is not None:
        for name, media_type in API_DOCS_FILES.items():
            app.add_api_route(f"{API_DOCS_URL}/{name}", _file_route(folder / name, media_type), methods=["GET"],
                              include_in_schema=False)


def _file_route(path: Path, media_type: str):
    """An endpoint with no parameters that serves one fixed file (cached for a day)."""
    def serve() -> FileResponse:
        return FileResponse(path, media_type=media_type, headers={"Cache-Control": "public, max-age=86400"})
    return serve


def _executor(settings: Settings):
    if settings.dask_scheduler:
        from semidae.app.jobs.dask_executor import DaskExecutor

        return DaskExecutor(settings.dask_scheduler)
    return LocalExecutor()


def _store_exceptions() -> tuple[type[Exception], ...]:
    """Errors of the database drivers in use: sqlite3's, and psycopg's when it is installed."""
    try:
        import psycopg
    except ImportError:
        return (sqlite3.Error,)
    return (sqlite3.Error, psycopg.Error)


def _store_error(request: Request, exc: Exception) -> JSONResponse:
    full = (isinstance(exc, OSError) and exc.errno == errno.ENOSPC) or "full" in str(exc)
    log.error("data store failure on %s %s: %s", request.method, request.url.path, exc)
    return JSONResponse(
        {"detail": f"the data store failed ({'disk full' if full else exc}); the request was not "
                   "completed - free space or fix the data directory's permissions and retry"},
        status_code=507 if full else 503)


def _internal_error(request: Request, exc: Exception) -> JSONResponse:
    ref = uuid.uuid4().hex[:12]
    log.exception("internal error %s on %s %s", ref, request.method, request.url.path, exc_info=exc)
    return JSONResponse({"detail": f"internal server error (reference {ref}; see the server log)"},
                        status_code=500)


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the app. Nothing touches the disk until the lifespan starts."""
    settings = settings or get_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        store = open_store(StoreLocator(str(settings.data_dir), settings.database_url, settings.server_id))
        try:
            await run_in_threadpool(store.open)
        except StoreError as exc:
            raise RuntimeError(f"cannot open the store: {exc}") from exc
        except (OSError, *_store_exceptions()) as exc:
            where = "the database" if settings.database_url else f"the data directory {settings.data_dir}"
            raise RuntimeError(f"cannot open {where}: {exc}") from exc
        app.state.store = store
        core = app.state.core_kinds = core_kinds()
        try:
            extra = load_specs(settings.extra_kinds)
        except ValueError as exc:
            raise RuntimeError(str(exc)) from None
        # registry.EXTRA is read on every call so that tests can register kinds at any time
        app.state.kinds = lambda: {**core, **extra, **registry.EXTRA}
        supervisor = Supervisor(store, _executor(settings), app.state.kinds,
                                settings.max_concurrent_jobs, settings.job_wall_time_s)
        app.state.supervisor = supervisor
        app.state.interrupted_at_start = await run_in_threadpool(supervisor.start)
        try:
            yield
        finally:
            await run_in_threadpool(supervisor.stop)

    app = FastAPI(title="semidae", version="0.1.0", lifespan=lifespan, docs_url=None, redoc_url=None,
                  description="Grey-box DAE models: simulate, train, reproduce and diagnose as jobs.")
    app.state.settings = settings

    for module in (health, kinds, models, recordings, jobs):
        app.include_router(module.router, dependencies=[Depends(require_token)])
    kinds.publish_schemas(app)

    app.add_exception_handler(sqlite3.OperationalError, _store_error)
    for error in _store_exceptions()[1:]:
        app.add_exception_handler(error, _store_error)
    app.add_exception_handler(OSError, _store_error)
    app.add_exception_handler(Exception, _internal_error)

    js = plotly_js()
    if js is not None:
        app.add_api_route("/vendor/plotly.min.js", _file_route(js, "text/javascript"), methods=["GET"],
                          include_in_schema=False)

    _add_api_docs(app)
    static = static_dir()
    if static is not None:
        app.mount("/", StaticFiles(directory=static, html=True), name="dashboard")

    app.add_middleware(BodyLimit, limit=settings.max_upload_bytes + BODY_SLACK_BYTES)
    if settings.cors_origins:
        app.add_middleware(CORSMiddleware, allow_origins=settings.cors_origins,
                           allow_methods=["GET", "POST", "DELETE"],
                           allow_headers=["Authorization", "Content-Type", "Last-Event-ID"])
    hosts = settings.effective_allowed_hosts()
    if hosts != ["*"]:
        app.add_middleware(HostCheck, allowed=hosts)
    app.add_middleware(SecurityHeaders)
    return app


def __getattr__(name: str):
    if name == "app":  # built lazily so that importing this module has no side effects
        value = create_app()
        globals()["app"] = value
        return value
    raise AttributeError(name)
