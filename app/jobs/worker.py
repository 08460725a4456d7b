"""What runs inside a local job process: :func:`execute`; and :func:`publish_run`, the last
step of every run, which the Dask executor calls too (in the server, with the bytes the
stateless Dask worker returned).

A local worker talks to the server only through the store. It reports progress (which
doubles as the cancellation check: a report the store refuses means "stop"), writes outputs
into a staging directory, and publishes them atomically: result.json, then one transaction
that marks the job ``succeeded`` and makes the staging files its outputs. Failures become
``failed`` with a message in words; numerics and bad parameters found late are reported the
same way.
"""
from __future__ import annotations

import json
import logging
import math
import os
import shutil
import signal
import threading
import time
import traceback
from pathlib import Path
from typing import Any

from semidae.core.common.files import jsonable
from semidae.app.store import FAILED, SUCCEEDED, SqlStore, StoreLocator, atomic_write, open_store

log = logging.getLogger("semidae.worker")

#: Least interval between two stored progress reports without an event, s (keeps SQLite calm).
PROGRESS_INTERVAL_S = 0.1
#: How often an orphaned local worker checks whether its server is still alive, s.
PARENT_CHECK_S = 0.5
#: Niceness added to local job processes: the jobs take what CPU the API leaves, so status
#: polls stay fast while both cores integrate.
JOB_NICENESS = 10


class JobAbandoned(Exception):
    """The job was cancelled, timed out or interrupted: this run must stop."""


def process_alive(pid: int) -> bool:
    """True while ``pid`` runs (a zombie counts as dead)."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as fh:
            return fh.read().rsplit(b")", 1)[1].split()[0] not in (b"Z", b"X")
    except FileNotFoundError:
        return False
    except OSError:
        pass
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _watch_server(server_pid: int) -> None:
    # The server, not the direct parent: under a forkserver the parent outlives the server as
    # long as any job it forked is alive, so only the server's own death is the signal.
    while True:
        time.sleep(PARENT_CHECK_S)
        if not process_alive(server_pid):
            os._exit(3)  # the server died: a new one will mark this job interrupted


def _declared_files(result: dict, staging: Path) -> list[str]:
    files = result.get("files", [])
    if not isinstance(files, list):
        raise ValueError("the job's result lists 'files' that is not a list")
    for name in files:
        if (not isinstance(name, str) or not name or name in (".", "..") or "/" in name
                or "\\" in name or "\x00" in name or not (staging / name).is_file()):
            raise ValueError(f"the job declared an output file {name!r} that it did not write")
    return files


def describe(exc: BaseException) -> str:
    """A job's failure in words: the field and message of an input error, else type and text."""
    field = getattr(exc, "field", None)
    message = getattr(exc, "message", None)
    if field and message:
        return f"{field}: {message}"
    text = str(exc) or type(exc).__name__
    if type(exc).__name__ in ("RecordingError", "TaskInputError", "ValueError"):
        return text
    return f"{type(exc).__name__}: {text}"


def _register_recordings(store: SqlStore, job_id: str, staging: Path, result: dict, files: list[str]) -> None:
    """Store the job's CSV outputs as recordings; ids (in order) go to ``result["recording_ids"]``.

    ``result["recordings"]``, when the job gives it, names exactly which declared files to
    store (a defect in one fails the job). Otherwise every declared ``.csv`` is tried and one
    that is not a valid recording (e.g. a truth table without ``alpha_deg``) is left as a
    plain file, noted in ``result["unregistered"]``.
    """
    from semidae.app.recording_files import UploadError, import_recording

    explicit = result.get("recordings")
    names = explicit if isinstance(explicit, list) else [f for f in files if f.endswith(".csv")]
    ids, skipped = [], {}
    for name in names:
        if name not in files:
            raise ValueError(f"the job lists {name!r} as a recording but did not declare it in files")
        try:
            ids.append(import_recording(store, (staging / name).read_bytes(), Path(name).stem,
                                        source_job=job_id, any_model=explicit is not None)["id"])
        except UploadError as exc:
            if explicit is not None:
                raise ValueError(f"output {name} is not a valid recording: {exc}") from None
            skipped[name] = str(exc)
    result["recording_ids"] = ids
    if skipped:
        result["unregistered"] = skipped


class ProgressThrottle:
    """A job's progress callback arguments made fit to store: the fraction clamped to [0, 1],
    the message cut to 1000 characters, the event JSON-able and typed ``event``; and at most
    one report per :data:`PROGRESS_INTERVAL_S` unless it carries an event or is the last."""

    def __init__(self) -> None:
        self.last = 0.0

    def __call__(self, fraction: Any, message: Any, event: Any) -> tuple[float, str, dict | None] | None:
        """``(fraction, message, event)`` to report now, or None to skip this one."""
        now = time.monotonic()
        try:
            fraction = min(max(float(fraction), 0.0), 1.0)
        except (TypeError, ValueError):
            fraction = 0.0
        if event is None and fraction < 1.0 and now - self.last < PROGRESS_INTERVAL_S:
            return None
        self.last = now
        return fraction, str(message)[:1000], ({"type": "event", **jsonable(event)} if isinstance(event, dict) else None)


def publish_run(store: SqlStore, job_id: str, token: str, staging: Path, result: Any,
                registers_recordings: bool) -> str:
    """A finished run's result and the files in ``staging`` become the job's outcome.

    Checks the declared files, registers CSV outputs as recordings when the kind asks,
    writes ``result.json`` and publishes in one transaction (:meth:`SqlStore.publish`).
    Returns ``succeeded``, or ``abandoned`` when the job is no longer this run's (it was
    cancelled, timed out or interrupted meanwhile). Raises what a bad result raises.
    """
    result = jsonable(result if result is not None else {})
    if not isinstance(result, dict):
        raise TypeError(f"the job returned {type(result).__name__}, not a dict")
    files = _declared_files(result, staging)
    if not store.still_mine(job_id, token):
        raise JobAbandoned()
    if registers_recordings:
        _register_recordings(store, job_id, staging, result, files)
    atomic_write(staging / "result.json", json.dumps(result, allow_nan=False).encode())
    if store.publish(job_id, token, staging, result):
        return SUCCEEDED
    raise JobAbandoned()


def record_failure(store: SqlStore, job_id: str, token: str, error: str) -> None:
    """A run's failure in words; logged, not raised, when the store itself fails (the
    supervisor then marks the job with the worker's exit)."""
    try:
        store.finish(job_id, token, FAILED, error=error, message="failed")
    except Exception:  # noqa: BLE001
        log.exception("could not record the failure of job %s", job_id)


def execute(job_id: str, token: str, locator: StoreLocator, run, params: dict,
            registers_recordings: bool = False, server_pid: int | None = None) -> str:
    """Run one job to its end in this process and record the outcome; returns the final status word.

    Parameters
    ----------
    job_id, token : str
        The job and this run of it (from :meth:`semidae.app.store.SqlStore.claim_next`).
    locator : StoreLocator
        The server's store (its data directory on this host; the database URL with PostgreSQL).
    run : callable
        ``run(params, out_dir, progress) -> dict`` (see :mod:`semidae.app.jobs.registry`).
    params : dict
        Parameters with stored ids already translated to local paths/dicts.
    registers_recordings : bool
        Store every declared ``.csv`` output as a recording; ids go to ``result["recording_ids"]``.
    server_pid : int, optional
        Exit when this process (the server) dies.
    """
    if server_pid is not None:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the server's to handle
        try:
            os.nice(JOB_NICENESS)
        except (AttributeError, OSError):
            pass
        if os.name == "posix":  # os.kill(pid, 0) would send CTRL_C_EVENT on Windows
            threading.Thread(target=_watch_server, args=(server_pid,), daemon=True).start()
    store = open_store(locator)
    staging = store.staging_dir(job_id, token)
    throttle = ProgressThrottle()

    def progress(fraction: float = 0.0, message: str = "", event: dict | None = None) -> None:
        report = throttle(fraction, message, event)
        if report is not None and not store.report_progress(job_id, token, *report):
            raise JobAbandoned()

    try:
        staging.mkdir(parents=True, exist_ok=True)
        if not store.still_mine(job_id, token):
            raise JobAbandoned()
        return publish_run(store, job_id, token, staging, run(params, str(staging), progress),
                           registers_recordings)
    except JobAbandoned:
        shutil.rmtree(staging, ignore_errors=True)
        return "abandoned"
    except BaseException as exc:  # noqa: BLE001 - every failure must reach the store
        log.warning("job %s failed: %s", job_id, traceback.format_exc())
        shutil.rmtree(staging, ignore_errors=True)
        record_failure(store, job_id, token, describe(exc))
        if isinstance(exc, (KeyboardInterrupt, SystemExit)):
            raise
        return FAILED
