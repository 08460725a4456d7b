"""The durable store: rows for models, recordings, jobs and job events, and the bytes beside them.

The store is the contract between the web server(s) and the job workers, so it is deliberately
plain. :class:`SqlStore` holds every query once; two backends give it a database:

* :class:`Store` (the embedded default, one server on one host): one SQLite database in WAL
  mode inside the data directory, one connection per thread and process, a busy timeout
  instead of locks of our own, short ``BEGIN IMMEDIATE`` transactions. Recordings and job
  outputs are files in the data directory. SQLite's WAL needs every process on one host, so
  :meth:`Store.open` refuses a data directory on a network filesystem (see :mod:`semidae.app.netfs`).
* :class:`semidae.app.store_pg.PostgresStore` (several API servers on several hosts): the
  same rows in PostgreSQL plus the bytes of recordings and job outputs (``bytea``); each
  server's data directory is only a local cache of those bytes.

Layout of ``data_dir``::

    semidae.sqlite3              the SQLite database (plus -wal/-shm while open); not with PostgreSQL
    recordings/<id>.csv          recordings, written atomically (the PostgreSQL cache: same layout)
    jobs/<id>/work-<token>/      staging directory a run writes into while it runs
    jobs/<id>/out/               the finished outputs (the PostgreSQL cache: same layout)

A job's outputs become visible in one step: in the transaction that changes the row to
``succeeded`` with its result, the staging directory is renamed to ``out`` (SQLite) or its
files are inserted (PostgreSQL). Every write of a run is guarded by its ``run_token``: once
the supervisor has marked a job cancelled, failed or interrupted, a late or orphaned worker
can no longer change it. A running job names the server that claimed it (``owner``); servers
write a heartbeat, and a job whose server has stopped beating is marked interrupted by any
server, so a job is never left ``running`` by a dead server among several.
"""
from __future__ import annotations

import json
import os
import secrets
import shutil
import socket
import sqlite3
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass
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
#: A server whose heartbeat is older than this is taken as dead; its running jobs are interrupted, s.
SERVER_STALE_S = 30.0

#: SQLite schema, one list of statements per version (``schema_migrations`` records what ran).
#: Version 1 is the schema before migrations existed (``IF NOT EXISTS``: an old database passes).
SQLITE_MIGRATIONS: list[list[str]] = [
    ["""CREATE TABLE IF NOT EXISTS models (
        id TEXT PRIMARY KEY, name TEXT NOT NULL, body TEXT NOT NULL, created_at REAL NOT NULL)""",
     """CREATE TABLE IF NOT EXISTS recordings (
        id TEXT PRIMARY KEY, name TEXT NOT NULL, meta TEXT NOT NULL, created_at REAL NOT NULL,
        source_job TEXT)""",
     """CREATE TABLE IF NOT EXISTS jobs (
        id TEXT PRIMARY KEY, kind TEXT NOT NULL, status TEXT NOT NULL,
        progress REAL NOT NULL DEFAULT 0, message TEXT NOT NULL DEFAULT '',
        params TEXT NOT NULL, exec_params TEXT NOT NULL, result TEXT, error TEXT,
        created_at REAL NOT NULL, started_at REAL, finished_at REAL,
        run_token TEXT, cancel_requested INTEGER NOT NULL DEFAULT 0, files TEXT)""",
     "CREATE INDEX IF NOT EXISTS jobs_status ON jobs(status)",
     """CREATE TABLE IF NOT EXISTS events (
        job_id TEXT NOT NULL, seq INTEGER NOT NULL, data TEXT NOT NULL, created_at REAL NOT NULL,
        PRIMARY KEY (job_id, seq))"""],
    ["ALTER TABLE jobs ADD COLUMN owner TEXT",
     "CREATE TABLE servers (id TEXT PRIMARY KEY, heartbeat_at REAL NOT NULL)"],
]


class StoreError(RuntimeError):
    """The store cannot be used as configured (the message says why and what to do)."""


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


def default_server_id(data_dir: Path) -> str:
    """``host:data_dir``: the same after a restart of the same server, distinct between hosts."""
    return f"{socket.gethostname()}:{data_dir}"


@dataclass(frozen=True)
class StoreLocator:
    """What a worker process needs to open the same store (picklable; no connection in it)."""

    data_dir: str
    database_url: str | None = None
    server_id: str | None = None


def open_store(locator: StoreLocator) -> "SqlStore":
    """The store ``locator`` names, not yet opened: PostgreSQL for a ``postgresql://`` URL, else SQLite."""
    if locator.database_url:
        from semidae.app.store_pg import PostgresStore

        return PostgresStore(locator.database_url, locator.data_dir, locator.server_id)
    return Store(locator.data_dir, locator.server_id)


def sqlite_location_problem(data_dir: Path) -> str | None:
    """Why an SQLite store must not live in ``data_dir`` (a network filesystem), else None."""
    from semidae.app.netfs import network_filesystem

    fstype = network_filesystem(data_dir)
    if fstype is None:
        return None
    return (f"the data directory {data_dir} is on a network filesystem ({fstype}); SQLite's write-ahead "
            "log needs every process on one host and a local disk, and would corrupt or lock the store "
            "there. Put SEMIDAE_DATA_DIR on a local disk, or use PostgreSQL for a shared store: "
            "SEMIDAE_DATABASE_URL=postgresql://user@host/dbname")


class SqlStore:
    """Every query of the store, written once for both backends (``?`` placeholders).

    A backend provides the connection (:meth:`_conn`, :meth:`_tx`), the schema
    (``_MIGRATIONS``), where the bytes of recordings and outputs live (:meth:`_keep_recording`,
    :meth:`_keep_outputs`, :meth:`recording_path`, :meth:`output_file`) and its ordering column.
    """

    #: column that orders rows by insertion
    _ORDER = "rowid"
    #: suffix of the claim's SELECT (PostgreSQL: skip rows another server is claiming)
    _SKIP_LOCKED = ""
    #: suffix of a SELECT whose row the transaction is about to change (PostgreSQL: lock it)
    _FOR_UPDATE = ""
    _MIGRATIONS: list[list[str]] = []

    def __init__(self, data_dir: str | os.PathLike, server_id: str | None = None):
        self.data_dir = Path(data_dir).resolve()
        self.recordings_dir = self.data_dir / "recordings"
        self.jobs_dir = self.data_dir / "jobs"
        self.server_id = server_id or default_server_id(self.data_dir)
        self._local = threading.local()

    # ------------------------------------------------------------------ plumbing (per backend)

    @property
    def locator(self) -> StoreLocator:
        return StoreLocator(str(self.data_dir), None, self.server_id)

    def open(self) -> "SqlStore":
        """Create the directories and bring the schema to the newest version (idempotent)."""
        for d in (self.data_dir, self.recordings_dir, self.jobs_dir):
            d.mkdir(parents=True, exist_ok=True)
        self._migrate()
        return self

    def _migrate(self) -> None:
        for version, statements in enumerate(self._MIGRATIONS, start=1):
            with self._tx() as c:
                self._migration_lock(c)
                c.execute("CREATE TABLE IF NOT EXISTS schema_migrations"
                          " (version INTEGER PRIMARY KEY, applied_at DOUBLE PRECISION NOT NULL)")
                if c.execute("SELECT version FROM schema_migrations WHERE version=?", (version,)).fetchone():
                    continue
                for sql in statements:
                    c.execute(sql)
                c.execute("INSERT INTO schema_migrations (version, applied_at) VALUES (?,?)", (version, time.time()))

    def _migration_lock(self, c) -> None:  # noqa: B027 - SQLite's BEGIN IMMEDIATE already serialises
        """Keep two servers starting at once from running the same migration."""

    def _conn(self):
        raise NotImplementedError

    @contextmanager
    def _tx(self) -> Iterator[Any]:
        raise NotImplementedError
        yield

    def close(self) -> None:
        """Close this thread's connection (others close when their threads end)."""
        conn = getattr(self._local, "conn", None)
        if conn is not None:
            conn.close()
            self._local.conn = None

    def _one(self, sql: str, args: tuple = ()):
        return self._conn().execute(sql, args).fetchone()

    def _all(self, sql: str, args: tuple = ()) -> list:
        return self._conn().execute(sql, args).fetchall()

    # ------------------------------------------------------------------ models

    def add_model(self, name: str, body: dict) -> dict:
        """Store a (validated) model description; returns its row."""
        row = {"id": new_id(), "name": name, "body": body, "created_at": time.time()}
        with self._tx() as c:
            c.execute("INSERT INTO models (id, name, body, created_at) VALUES (?,?,?,?)",
                      (row["id"], name, _dumps(body), row["created_at"]))
        return row

    @staticmethod
    def _model(r) -> dict:
        return {k: r[k] for k in ("id", "name", "created_at")} | {"body": _loads(r["body"])}

    def get_model(self, model_id: str) -> dict | None:
        r = self._one("SELECT id, name, body, created_at FROM models WHERE id=?", (model_id,))
        return None if r is None else self._model(r)

    def list_models(self) -> list[dict]:
        rows = self._all(f"SELECT id, name, body, created_at FROM models ORDER BY created_at, {self._ORDER}")
        return [self._model(r) for r in rows]

    def delete_model(self, model_id: str) -> bool:
        with self._tx() as c:
            return c.execute("DELETE FROM models WHERE id=?", (model_id,)).rowcount > 0

    # ------------------------------------------------------------------ recordings

    def _recording_file(self, rec_id: str) -> Path:
        if not is_id(rec_id):
            raise ValueError(f"not a recording id: {rec_id!r}")
        return self.recordings_dir / f"{rec_id}.csv"

    def recording_path(self, rec_id: str) -> Path:
        """A local file with the recording's CSV bytes."""
        return self._recording_file(rec_id)

    def recording_bytes(self, rec_id: str) -> bytes:
        """The recording's CSV exactly as stored (FileNotFoundError when it is gone)."""
        return self.recording_path(rec_id).read_bytes()

    def _keep_recording(self, c, rec_id: str, data: bytes) -> None:
        """Keep the bytes of a recording whose row ``c`` has just inserted (before the commit)."""
        raise NotImplementedError

    def add_recording(self, name: str, data: bytes, meta: dict, source_job: str | None = None) -> dict:
        """Keep the CSV bytes and insert the row in one transaction (a row always has its bytes)."""
        rec_id = new_id()
        row = {"id": rec_id, "name": name, "meta": meta, "created_at": time.time(), "source_job": source_job}
        try:
            with self._tx() as c:
                c.execute("INSERT INTO recordings (id, name, meta, created_at, source_job) VALUES (?,?,?,?,?)",
                          (rec_id, name, _dumps(meta), row["created_at"], source_job))
                self._keep_recording(c, rec_id, data)
        except BaseException:
            self._recording_file(rec_id).unlink(missing_ok=True)
            raise
        return row

    @staticmethod
    def _recording(r) -> dict:
        return {k: r[k] for k in ("id", "name", "created_at", "source_job")} | {"meta": _loads(r["meta"])}

    def get_recording(self, rec_id: str) -> dict | None:
        r = self._one("SELECT id, name, meta, created_at, source_job FROM recordings WHERE id=?", (rec_id,))
        return None if r is None else self._recording(r)

    def list_recordings(self) -> list[dict]:
        rows = self._all("SELECT id, name, meta, created_at, source_job FROM recordings"
                         f" ORDER BY created_at, {self._ORDER}")
        return [self._recording(r) for r in rows]

    def delete_recording(self, rec_id: str) -> bool:
        with self._tx() as c:
            gone = c.execute("DELETE FROM recordings WHERE id=?", (rec_id,)).rowcount > 0
        if gone:
            self._recording_file(rec_id).unlink(missing_ok=True)
        return gone

    # ------------------------------------------------------------------ jobs

    def job_dir(self, job_id: str) -> Path:
        if not is_id(job_id):
            raise ValueError(f"not a job id: {job_id!r}")
        return self.jobs_dir / job_id

    def output_dir(self, job_id: str) -> Path:
        """Where a succeeded job's declared files live (with PostgreSQL: the local cache of them)."""
        return self.job_dir(job_id) / "out"

    def output_file(self, job_id: str, name: str) -> Path | None:
        """A local file with the output ``name`` of a succeeded job; None when it is missing."""
        path = self.output_dir(job_id) / name
        return path if path.is_file() else None

    def staging_dir(self, job_id: str, token: str) -> Path:
        return self.job_dir(job_id) / f"work-{token}"

    #: Columns of a job summary: everything but the (possibly large) result and resolved params.
    _SUMMARY = ("id, kind, status, progress, message, params, error, created_at, started_at,"
                " finished_at, run_token, cancel_requested, files, owner")
    _FULL = _SUMMARY + ", exec_params, result"

    @staticmethod
    def _job(r) -> dict | None:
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
        cols = self._FULL if full else self._SUMMARY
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
        sql += f" ORDER BY {self._ORDER} DESC LIMIT ?"
        return [self._job(r) for r in self._all(sql, (*args, limit))]

    def count_jobs(self, status: str) -> int:
        return self._one("SELECT COUNT(*) AS n FROM jobs WHERE status=?", (status,))["n"]

    def claim_next(self) -> tuple[dict, str] | None:
        """Move the oldest queued job to running under a fresh run token, owned by this server.

        None when none waits. Atomic across servers: SQLite's write lock, or PostgreSQL's row
        lock with SKIP LOCKED (a row another server is claiming is passed over, not waited for).
        """
        token = secrets.token_hex(8)
        with self._tx() as c:
            r = c.execute(f"SELECT id FROM jobs WHERE status=? ORDER BY {self._ORDER} LIMIT 1{self._SKIP_LOCKED}",
                          (QUEUED,)).fetchone()
            if r is None:
                return None
            c.execute(
                "UPDATE jobs SET status=?, run_token=?, started_at=?, message=?, owner=? WHERE id=?",
                (RUNNING, token, time.time(), "starting", self.server_id, r["id"]),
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

    def _finish(self, c, job_id: str, token: str, status: str, result: Any, error: str | None,
                message: str) -> bool:
        assert status in TERMINAL
        files = result.get("files") if isinstance(result, dict) else None
        n = c.execute(
            "UPDATE jobs SET status=?, result=?, files=?, error=?, message=?, finished_at=?,"
            " progress=COALESCE(?, progress) WHERE id=? AND run_token=? AND status=?",
            (status, None if result is None else _dumps(result), None if files is None else _dumps(files),
             error, message, time.time(), 1.0 if status == SUCCEEDED else None, job_id, token, RUNNING),
        ).rowcount
        if n:
            self._event(c, job_id, {"type": "status", "status": status, "error": error})
        return n > 0

    def finish(self, job_id: str, token: str, status: str, *, result: Any = None,
               error: str | None = None, message: str = "") -> bool:
        """A run's final word; ignored (False) unless the job is still running under ``token``."""
        with self._tx() as c:
            return self._finish(c, job_id, token, status, result, error, message)

    def _keep_outputs(self, c, job_id: str, staging: Path) -> None:
        """Make the files in ``staging`` the job's outputs, inside the transaction ``c``."""
        raise NotImplementedError

    def publish(self, job_id: str, token: str, staging: Path, result: dict) -> bool:
        """A succeeded run: its files (``staging``) and its result become visible in one transaction.

        False (nothing published, ``staging`` left to the caller) unless the job is still
        running under ``token``.
        """
        with self._tx() as c:
            if not self._finish(c, job_id, token, SUCCEEDED, result, None, "done"):
                return False
            self._keep_outputs(c, job_id, staging)
        return True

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
            r = c.execute(f"SELECT status FROM jobs WHERE id=?{self._FOR_UPDATE}", (job_id,)).fetchone()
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

    # ------------------------------------------------------------------ servers

    def heartbeat(self) -> None:
        """This server is alive (the supervisor calls it every few seconds)."""
        with self._tx() as c:
            c.execute("INSERT INTO servers (id, heartbeat_at) VALUES (?,?)"
                      " ON CONFLICT (id) DO UPDATE SET heartbeat_at=excluded.heartbeat_at",
                      (self.server_id, time.time()))

    def recover(self, reason: str, *, own: bool = True, stale_s: float = SERVER_STALE_S) -> list[str]:
        """Jobs left running by a dead server become interrupted (queued ones stay queued).

        A running job is orphaned when its owner is this server's former life (``own``: at
        start-up, same server id), has no heartbeat, or beat last more than ``stale_s`` ago.
        Returns the ids marked interrupted.
        """
        alive = time.time() - stale_s
        rows = self._all(
            "SELECT j.id AS id, j.owner AS owner FROM jobs j LEFT JOIN servers s ON s.id = j.owner"
            " WHERE j.status=? AND (j.owner IS NULL OR s.id IS NULL OR s.heartbeat_at < ? OR j.owner = ?)",
            (RUNNING, alive, self.server_id if own else ""))
        return [r["id"] for r in rows
                if self.mark(r["id"], INTERRUPTED, reason, only_from=(RUNNING,))]

    def sweep(self) -> int:
        """Remove leftovers of a crash in this server's data directory: temp files of atomic
        writes, staging directories of jobs not running, outputs of jobs that did not succeed.
        Returns how many were removed. Call after :meth:`recover`."""
        running = {r["id"] for r in self._all("SELECT id FROM jobs WHERE status=?", (RUNNING,))}
        removed = 0
        for tmp in self.recordings_dir.glob(".*.tmp"):
            tmp.unlink(missing_ok=True)
            removed += 1
        # a CSV whose row never committed; old enough not to be a write in flight
        known = {r["id"] for r in self._all("SELECT id FROM recordings")}
        for csv in self.recordings_dir.glob("*.csv"):
            if csv.stem not in known and time.time() - csv.stat().st_mtime > ORPHAN_AGE_S:
                csv.unlink(missing_ok=True)
                removed += 1
        for staging in self.jobs_dir.glob("*/work-*"):
            if staging.parent.name not in running:
                shutil.rmtree(staging, ignore_errors=True)
                removed += 1
        succeeded = {r["id"] for r in self._all("SELECT id FROM jobs WHERE status=?", (SUCCEEDED,))}
        for out in self.jobs_dir.glob("*/out"):
            if out.parent.name not in succeeded:  # renamed, but the transaction did not commit
                shutil.rmtree(out, ignore_errors=True)
                removed += 1
        return removed

    def delete_job_files(self, job_id: str) -> None:
        shutil.rmtree(self.job_dir(job_id), ignore_errors=True)

    # ------------------------------------------------------------------ events

    @staticmethod
    def _event(c, job_id: str, data: dict) -> int:
        # callers have changed the job's row first in the same transaction, which locks it:
        # two writers of one job's events cannot pick the same seq
        r = c.execute("SELECT COALESCE(MAX(seq), 0) AS n FROM events WHERE job_id=?", (job_id,)).fetchone()
        seq = r["n"] + 1
        c.execute("INSERT INTO events (job_id, seq, data, created_at) VALUES (?,?,?,?)",
                  (job_id, seq, _dumps(data), time.time()))
        return seq

    def add_event(self, job_id: str, data: dict) -> int:
        with self._tx() as c:
            c.execute(f"SELECT id FROM jobs WHERE id=?{self._FOR_UPDATE}", (job_id,))
            return self._event(c, job_id, data)

    def events(self, job_id: str, after: int = 0, limit: int = 1000) -> list[dict]:
        rows = self._all(
            "SELECT seq, data FROM events WHERE job_id=? AND seq>? ORDER BY seq LIMIT ?",
            (job_id, after, limit),
        )
        return [{"type": "event", **json.loads(r["data"]), "seq": r["seq"]} for r in rows]


class Store(SqlStore):
    """The embedded store: SQLite (WAL) and files in one local data directory.

    Parameters
    ----------
    data_dir : path
        Created if missing. The database is ``data_dir/semidae.sqlite3``. Must be on a local
        filesystem (:meth:`open` refuses NFS, CIFS/SMB, FUSE and the like).
    server_id : str, optional
        This server's name in ``jobs.owner`` (default :func:`default_server_id`).
    """

    _MIGRATIONS = SQLITE_MIGRATIONS

    def __init__(self, data_dir: str | os.PathLike, server_id: str | None = None):
        super().__init__(data_dir, server_id)
        self.db_path = self.data_dir / "semidae.sqlite3"

    def open(self) -> "Store":
        """Create the directories and the schema (idempotent). Raises StoreError on a network
        filesystem, OSError/sqlite3.Error otherwise."""
        self.data_dir.mkdir(parents=True, exist_ok=True)
        problem = sqlite_location_problem(self.data_dir)
        if problem is not None:
            raise StoreError(problem)
        self._conn().execute("PRAGMA journal_mode=WAL")
        return super().open()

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

    def _keep_recording(self, c, rec_id: str, data: bytes) -> None:
        atomic_write(self._recording_file(rec_id), data)

    def _keep_outputs(self, c, job_id: str, staging: Path) -> None:
        out = self.output_dir(job_id)
        if out.exists():
            shutil.rmtree(out)
        os.replace(staging, out)
