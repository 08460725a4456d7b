"""The durable store: SQLite rows for models, recordings, jobs and job events, files beside them.

The store is the contract between the web server and the job workers (which may be other
processes or other machines sharing the data directory), so it is deliberately plain: one
SQLite database in WAL mode, one connection per thread and process, a busy timeout instead
of locks of our own, and short ``BEGIN IMMEDIATE`` transactions.

Layout of ``data_dir``::

    semidae.sqlite3              the database (plus -wal/-shm while open)
    recordings/<id>.csv          uploaded or synthesised recordings, written atomically
    jobs/<id>/work-<token>/      staging directory a worker writes into while it runs
    jobs/<id>/out/               the finished outputs; renamed from staging in one step

A job's outputs become visible in two atomic steps: the staging directory is renamed to
``out`` (``os.replace``) and only then the row changes to ``succeeded`` with its result in
the same transaction. A crash between the two leaves an invisible directory, never a
half-written result. Every write by a worker is guarded by its ``run_token``: once the
supervisor has marked a job cancelled, failed or interrupted, a late or orphaned worker can
no longer change it.
"""
from __future__ import annotations

import json
import os
import secrets
import shutil
import sqlite3
import threading
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

from semidae.core.common import files

#: Job states. Terminal ones never change again.
QUEUED, RUNNING = "queued", "running"
SUCCEEDED, FAILED, CANCELLED, INTERRUPTED = "succeeded", "failed", "cancelled", "interrupted"
STATUSES = (QUEUED, RUNNING, SUCCEEDED, FAILED, CANCELLED, INTERRUPTED)
TERMINAL = frozenset({SUCCEEDED, FAILED, CANCELLED, INTERRUPTED})

#: Seconds a connection waits for a competing writer before giving up.
BUSY_TIMEOUT_S = 30.0
#: A recording file without a row is removed at start-up once it is this old, s.
ORPHAN_AGE_S = 60.0

_SCHEMA = """
CREATE TABLE IF NOT EXISTS models (
    id TEXT PRIMARY KEY, name TEXT NOT NULL, body TEXT NOT NULL, created_at REAL NOT NULL);
CREATE TABLE IF NOT EXISTS recordings (
    id TEXT PRIMARY KEY, name TEXT NOT NULL, meta TEXT NOT NULL, created_at REAL NOT NULL,
    source_job TEXT);
CREATE TABLE IF NOT EXISTS jobs (
    id TEXT PRIMARY KEY, kind TEXT NOT NULL, status TEXT NOT NULL,
    progress REAL NOT NULL DEFAULT 0, message TEXT NOT NULL DEFAULT '',
    params TEXT NOT NULL, exec_params TEXT NOT NULL, result TEXT, error TEXT,
    created_at REAL NOT NULL, started_at REAL, finished_at REAL,
    run_token TEXT, cancel_requested INTEGER NOT NULL DEFAULT 0, files TEXT);
CREATE INDEX IF NOT EXISTS jobs_status ON jobs(status);
CREATE TABLE IF NOT EXISTS events (
    job_id TEXT NOT NULL, seq INTEGER NOT NULL, data TEXT NOT NULL, created_at REAL NOT NULL,
    PRIMARY KEY (job_id, seq));
"""


def new_id() -> str:
    """A fresh random id: 16 lowercase hex characters (safe in paths and URLs)."""
    return secrets.token_hex(8)


def is_id(value: object) -> bool:
    """True when ``value`` has the shape of an id made by :func:`new_id`."""
    return (
        isinstance(value, str)
        and len(value) == 16
        and all(c in "0123456789abcdef" for c in value)
    )


def atomic_write(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` so readers see either the old file or the whole new one.

    Creates the parent directories; the file is readable by the server's user only (0o600).
    """
    files.atomic_write(path, data, mode=0o600, make_parents=True)


def _loads(text: str | None) -> Any:
    return None if text is None else json.loads(text)


def _dumps(value: Any) -> str:
    return json.dumps(value, separators=(",", ":"), allow_nan=False)


class Store:
    """Access to one data directory; safe to use from many threads and processes.

    Parameters
    ----------
    data_dir : path
        Created if missing. The database is ``data_dir/semidae.sqlite3``.
    """

    def __init__(self, data_dir: str | os.PathLike):
        self.data_dir = Path(data_dir).resolve()
        self.db_path = self.data_dir / "semidae.sqlite3"
        self.recordings_dir = self.data_dir / "recordings"
        self.jobs_dir = self.data_dir / "jobs"
        self._local = threading.local()

    # ------------------------------------------------------------------ plumbing

    def open(self) -> "Store":
        """Create the directories and the schema (idempotent). Raises OSError/sqlite3.Error."""
        for d in (self.data_dir, self.recordings_dir, self.jobs_dir):
            d.mkdir(parents=True, exist_ok=True)
        conn = self._conn()
        conn.execute("PRAGMA journal_mode=WAL")
        conn.executescript(_SCHEMA)
        return self

    def _conn(self) -> sqlite3.Connection:
        conn = getattr(self._local, "conn", None)
        if conn is None or getattr(self._local, "pid", None) != os.getpid():
            conn = sqlite3.connect(
                self.db_path, timeout=BUSY_TIMEOUT_S, isolation_level=None, check_same_thread=False
            )
            conn.row_factory = sqlite3.Row
            conn.execute(f"PRAGMA busy_timeout={int(BUSY_TIMEOUT_S * 1000)}")
            conn.execute("PRAGMA synchronous=NORMAL")
            self._local.conn, self._local.pid = conn, os.getpid()
        return conn

    def close(self) -> None:
        """Close this thread's connection (others close when their threads end)."""
        conn = getattr(self._local, "conn", None)
        if conn is not None:
            conn.close()
            self._local.conn = None

    @contextmanager
    def _tx(self) -> Iterator[sqlite3.Connection]:
        conn = self._conn()
        conn.execute("BEGIN IMMEDIATE")
        try:
            yield conn
        except BaseException:
            conn.execute("ROLLBACK")
            raise
        conn.execute("COMMIT")

    def _one(self, sql: str, args: tuple = ()) -> sqlite3.Row | None:
        return self._conn().execute(sql, args).fetchone()

    def _all(self, sql: str, args: tuple = ()) -> list[sqlite3.Row]:
        return self._conn().execute(sql, args).fetchall()

    # ------------------------------------------------------------------ models

    def add_model(self, name: str, body: dict) -> dict:
        """Store a (validated) model description; returns its row."""
        row = {"id": new_id(), "name": name, "body": body, "created_at": time.time()}
        with self._tx() as c:
            c.execute(
                "INSERT INTO models VALUES (?,?,?,?)",
                (row["id"], name, _dumps(body), row["created_at"]),
            )
        return row

    def get_model(self, model_id: str) -> dict | None:
        r = self._one("SELECT * FROM models WHERE id=?", (model_id,))
        return None if r is None else {**dict(r), "body": _loads(r["body"])}

    def list_models(self) -> list[dict]:
        rows = self._all("SELECT * FROM models ORDER BY created_at, rowid")
        return [{**dict(r), "body": _loads(r["body"])} for r in rows]

    def delete_model(self, model_id: str) -> bool:
        with self._tx() as c:
            return c.execute("DELETE FROM models WHERE id=?", (model_id,)).rowcount > 0

    # ------------------------------------------------------------------ recordings

    def recording_path(self, rec_id: str) -> Path:
        if not is_id(rec_id):
            raise ValueError(f"not a recording id: {rec_id!r}")
        return self.recordings_dir / f"{rec_id}.csv"

    def add_recording(self, name: str, data: bytes, meta: dict, source_job: str | None = None) -> dict:
        """Write the CSV atomically, then insert the row (so a row always has its file)."""
        rec_id = new_id()
        atomic_write(self.recording_path(rec_id), data)
        row = {"id": rec_id, "name": name, "meta": meta, "created_at": time.time(), "source_job": source_job}
        try:
            with self._tx() as c:
                c.execute(
                    "INSERT INTO recordings VALUES (?,?,?,?,?)",
                    (rec_id, name, _dumps(meta), row["created_at"], source_job),
                )
        except BaseException:
            self.recording_path(rec_id).unlink(missing_ok=True)
            raise
        return row

    def get_recording(self, rec_id: str) -> dict | None:
        r = self._one("SELECT * FROM recordings WHERE id=?", (rec_id,))
        return None if r is None else {**dict(r), "meta": _loads(r["meta"])}

    def list_recordings(self) -> list[dict]:
        rows = self._all("SELECT * FROM recordings ORDER BY created_at, rowid")
        return [{**dict(r), "meta": _loads(r["meta"])} for r in rows]

    def delete_recording(self, rec_id: str) -> bool:
        with self._tx() as c:
            gone = c.execute("DELETE FROM recordings WHERE id=?", (rec_id,)).rowcount > 0
        if gone:
            self.recording_path(rec_id).unlink(missing_ok=True)
        return gone

    # ------------------------------------------------------------------ jobs

    def job_dir(self, job_id: str) -> Path:
        if not is_id(job_id):
            raise ValueError(f"not a job id: {job_id!r}")
        return self.jobs_dir / job_id

    def output_dir(self, job_id: str) -> Path:
        """Where a succeeded job's declared files live."""
        return self.job_dir(job_id) / "out"

    def staging_dir(self, job_id: str, token: str) -> Path:
        return self.job_dir(job_id) / f"work-{token}"

    #: Columns of a job summary: everything but the (possibly large) result and resolved params.
    _SUMMARY = ("id, kind, status, progress, message, params, error, created_at, started_at,"
                " finished_at, run_token, cancel_requested, files")

    @staticmethod
    def _job(r: sqlite3.Row | None) -> dict | None:
        if r is None:
            return None
        d = dict(r)
        for key in ("params", "exec_params", "result"):
            if key in d:
                d[key] = _loads(d[key])
        d["files"] = _loads(d["files"]) or []
        d["cancel_requested"] = bool(d["cancel_requested"])
        return d

    def create_job(self, kind: str, params: dict, exec_params: dict) -> dict:
        job_id = new_id()
        now = time.time()
        with self._tx() as c:
            c.execute(
                "INSERT INTO jobs (id, kind, status, params, exec_params, created_at, message)"
                " VALUES (?,?,?,?,?,?,?)",
                (job_id, kind, QUEUED, _dumps(params), _dumps(exec_params), now, "waiting for a worker"),
            )
            self._event(c, job_id, {"type": "status", "status": QUEUED})
        return self.get_job(job_id)

    def get_job(self, job_id: str, full: bool = True) -> dict | None:
        """One job; ``full=False`` leaves out ``result`` and ``exec_params`` (cheap status reads)."""
        cols = "*" if full else self._SUMMARY
        return self._job(self._one(f"SELECT {cols} FROM jobs WHERE id=?", (job_id,)))

    def list_jobs(self, kind: str | None = None, status: str | None = None, limit: int = 1000) -> list[dict]:
        where, args = [], []
        if kind is not None:
            where.append("kind=?")
            args.append(kind)
        if status is not None:
            where.append("status=?")
            args.append(status)
        sql = f"SELECT {self._SUMMARY} FROM jobs" + (" WHERE " + " AND ".join(where) if where else "")
        sql += " ORDER BY rowid DESC LIMIT ?"
        return [self._job(r) for r in self._all(sql, (*args, limit))]

    def count_jobs(self, status: str) -> int:
        return self._one("SELECT COUNT(*) FROM jobs WHERE status=?", (status,))[0]

    def claim_next(self) -> tuple[dict, str] | None:
        """Move the oldest queued job to running under a fresh run token; None when none waits."""
        token = secrets.token_hex(8)
        with self._tx() as c:
            r = c.execute("SELECT id FROM jobs WHERE status=? ORDER BY rowid LIMIT 1", (QUEUED,)).fetchone()
            if r is None:
                return None
            c.execute(
                "UPDATE jobs SET status=?, run_token=?, started_at=?, message=? WHERE id=?",
                (RUNNING, token, time.time(), "starting", r["id"]),
            )
            self._event(c, r["id"], {"type": "status", "status": RUNNING})
        return self.get_job(r["id"]), token

    def report_progress(self, job_id: str, token: str, fraction: float, message: str,
                        event: dict | None = None) -> bool:
        """Worker progress. False when the job is no longer this worker's to run (stop then)."""
        with self._tx() as c:
            n = c.execute(
                "UPDATE jobs SET progress=?, message=? WHERE id=? AND run_token=? AND status=?"
                " AND cancel_requested=0",
                (fraction, message, job_id, token, RUNNING),
            ).rowcount
            if n:
                self._event(c, job_id, {"type": "progress", "progress": fraction, "message": message})
                if event is not None:
                    self._event(c, job_id, event)
        return n > 0

    def still_mine(self, job_id: str, token: str) -> bool:
        r = self._one("SELECT status, run_token, cancel_requested FROM jobs WHERE id=?", (job_id,))
        return r is not None and r["status"] == RUNNING and r["run_token"] == token and not r["cancel_requested"]

    def finish(self, job_id: str, token: str, status: str, *, result: Any = None,
               error: str | None = None, message: str = "") -> bool:
        """A worker's final word; ignored (False) unless the job is still running under ``token``."""
        assert status in TERMINAL
        files = result.get("files") if isinstance(result, dict) else None
        with self._tx() as c:
            n = c.execute(
                "UPDATE jobs SET status=?, result=?, files=?, error=?, message=?, finished_at=?,"
                " progress=CASE WHEN ?='succeeded' THEN 1.0 ELSE progress END"
                " WHERE id=? AND run_token=? AND status=?",
                (status, None if result is None else _dumps(result), None if files is None else _dumps(files),
                 error, message, time.time(), status, job_id, token, RUNNING),
            ).rowcount
            if n:
                self._event(c, job_id, {"type": "status", "status": status, "error": error})
        return n > 0

    def mark(self, job_id: str, status: str, error: str | None, *, only_from: tuple[str, ...] = (QUEUED, RUNNING),
             token: str | None = None) -> bool:
        """Supervisor's verdict (cancelled, failed, interrupted) on a job not yet terminal.

        With ``token`` the change applies only to that run of the job.
        """
        assert status in TERMINAL
        marks = ",".join("?" * len(only_from))
        sql = (f"UPDATE jobs SET status=?, error=?, message=?, finished_at=?, run_token=NULL"
               f" WHERE id=? AND status IN ({marks})")
        args: list = [status, error, error or status, time.time(), job_id, *only_from]
        if token is not None:
            sql += " AND run_token=?"
            args.append(token)
        with self._tx() as c:
            n = c.execute(sql, args).rowcount
            if n:
                self._event(c, job_id, {"type": "status", "status": status, "error": error})
        return n > 0

    def request_cancel(self, job_id: str) -> str | None:
        """Cancel a queued job at once; flag a running one. Returns the status after, None if unknown."""
        with self._tx() as c:
            r = c.execute("SELECT status FROM jobs WHERE id=?", (job_id,)).fetchone()
            if r is None:
                return None
            if r["status"] == QUEUED:
                c.execute(
                    "UPDATE jobs SET status=?, message=?, finished_at=? WHERE id=?",
                    (CANCELLED, "cancelled before it started", time.time(), job_id),
                )
                self._event(c, job_id, {"type": "status", "status": CANCELLED, "error": None})
                return CANCELLED
            if r["status"] == RUNNING:
                c.execute("UPDATE jobs SET cancel_requested=1, message=? WHERE id=?",
                          ("cancelling", job_id))
            return r["status"]

    def recover(self, reason: str) -> list[str]:
        """At start-up: jobs left running by a dead server become interrupted (queued ones stay queued).

        Returns the ids marked interrupted.
        """
        ids = [r["id"] for r in self._all("SELECT id FROM jobs WHERE status=?", (RUNNING,))]
        for job_id in ids:
            self.mark(job_id, INTERRUPTED, reason, only_from=(RUNNING,))
        return ids

    def sweep(self) -> int:
        """Remove leftovers of a crash: temp files of atomic writes and staging directories of
        jobs that are not running. Returns how many were removed. Call after :meth:`recover`."""
        running = {r["id"] for r in self._all("SELECT id FROM jobs WHERE status=?", (RUNNING,))}
        removed = 0
        for tmp in self.recordings_dir.glob(".*.tmp"):
            tmp.unlink(missing_ok=True)
            removed += 1
        # a CSV whose row never committed; old enough not to be a remote worker's write in flight
        known = {r["id"] for r in self._all("SELECT id FROM recordings")}
        for csv in self.recordings_dir.glob("*.csv"):
            if csv.stem not in known and time.time() - csv.stat().st_mtime > ORPHAN_AGE_S:
                csv.unlink(missing_ok=True)
                removed += 1
        for staging in self.jobs_dir.glob("*/work-*"):
            if staging.parent.name not in running:
                shutil.rmtree(staging, ignore_errors=True)
                removed += 1
        return removed

    def delete_job_files(self, job_id: str) -> None:
        shutil.rmtree(self.job_dir(job_id), ignore_errors=True)

    # ------------------------------------------------------------------ events

    @staticmethod
    def _event(c: sqlite3.Connection, job_id: str, data: dict) -> int:
        r = c.execute("SELECT COALESCE(MAX(seq), 0) FROM events WHERE job_id=?", (job_id,)).fetchone()
        seq = r[0] + 1
        c.execute("INSERT INTO events VALUES (?,?,?,?)", (job_id, seq, _dumps(data), time.time()))
        return seq

    def add_event(self, job_id: str, data: dict) -> int:
        with self._tx() as c:
            return self._event(c, job_id, data)

    def events(self, job_id: str, after: int = 0, limit: int = 1000) -> list[dict]:
        rows = self._all(
            "SELECT seq, data FROM events WHERE job_id=? AND seq>? ORDER BY seq LIMIT ?",
            (job_id, after, limit),
        )
        return [{"type": "event", **json.loads(r["data"]), "seq": r["seq"]} for r in rows]
