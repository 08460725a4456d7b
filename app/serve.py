"""``semidae serve``: run the service under uvicorn with embedded defaults.

:func:`run` is what the CLI calls. It checks the data directory first so that an unusable
one is a one-line error (exit code 2), not a traceback from inside the server.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

from semidae.app.config import Settings
from semidae.app.store import sqlite_location_problem


def check_data_dir(data_dir: Path) -> str | None:
    """None when ``data_dir`` exists (or can be created) and is writable, else the problem in words."""
    try:
        data_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return f"cannot create the data directory {data_dir}: {exc.strerror or exc}"
    if not os.access(data_dir, os.W_OK | os.X_OK):
        return f"the data directory {data_dir} is not writable by this user"
    return None


def run(host: str | None = None, port: int | None = None, data_dir: str | os.PathLike | None = None,
        log_level: str = "info") -> int:
    """Serve until interrupted; returns the process exit code (2 for unusable settings).

    Arguments left None come from the environment (``SEMIDAE_HOST`` ...) or the defaults.
    """
    import uvicorn

    from semidae.app.main import create_app

    overrides = {k: v for k, v in (("host", host), ("port", port), ("data_dir", data_dir)) if v is not None}
    try:
        settings = Settings(**overrides)
    except ValueError as exc:
        print(f"semidae serve: invalid settings: {exc}", file=sys.stderr)
        return 2
    problem = check_data_dir(Path(settings.data_dir))
    if problem:
        print(f"semidae serve: {problem}", file=sys.stderr)
        return 2
    if not settings.database_url:
        problem = sqlite_location_problem(Path(settings.data_dir).resolve())
        if problem:
            print(f"semidae serve: {problem}", file=sys.stderr)
            return 2
    if settings.dask_scheduler:
        print(f"semidae serve: jobs run on the Dask cluster at {settings.dask_scheduler}", file=sys.stderr)
    uvicorn.run(create_app(settings), host=settings.host, port=settings.port, log_level=log_level,
                timeout_graceful_shutdown=10)
    return 0
