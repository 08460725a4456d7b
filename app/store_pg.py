"""The PostgreSQL store: the queries of :class:`semidae.app.store.SqlStore` on a shared database,
for several API servers (on several hosts) sharing one queue. Selected by
``SEMIDAE_DATABASE_URL=postgresql://user:password@host:5432/dbname`` (needs the ``postgres``
extra: psycopg 3).

Where the bytes live: everything durable is in the database. A recording's CSV is a ``bytea``
row in ``recording_data``; a succeeded job's output files are ``bytea`` rows in ``job_files``,
inserted in the same transaction that marks the job succeeded. Each server's data directory
(``SEMIDAE_DATA_DIR``) holds only a cache of those bytes (``recordings/<id>.csv``,
``jobs/<id>/out/<name>``: recordings and outputs never change once written, so a cached copy
is never stale) and the staging folders of the runs it supervises; it can be wiped at any
time and needs no sharing. A server on another host serves the same recordings and files.

Concurrency: one psycopg connection per thread and process, autocommit outside explicit
transactions (READ COMMITTED). The job claim takes the oldest queued row ``FOR UPDATE SKIP
LOCKED``, so two servers claiming at once get different jobs and a job runs once; every write
of a job changes its row first, which locks it, so per-job event numbers cannot collide.
Migrations run under a transaction-level advisory lock, so servers may start together.
"""
from __future__ import annotations

import os
import shutil
import threading
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

from semidae.app.store import SqlStore, StoreError, StoreLocator, atomic_write

#: Key of the advisory lock that serialises schema migrations between servers.
MIGRATION_LOCK = 0x5E41DAE

PG_MIGRATIONS: list[list[str]] = [
    ["""CREATE TABLE models (
        seq BIGINT GENERATED ALWAYS AS IDENTITY, id TEXT PRIMARY KEY, name TEXT NOT NULL,
        body TEXT NOT NULL, created_at DOUBLE PRECISION NOT NULL)""",
     """CREATE TABLE recordings (
        seq BIGINT GENERATED ALWAYS AS IDENTITY, id TEXT PRIMARY KEY, name TEXT NOT NULL,
        meta TEXT NOT NULL, created_at DOUBLE PRECISION NOT NULL, source_job TEXT)""",
     """CREATE TABLE recording_data (
        id TEXT PRIMARY KEY REFERENCES recordings(id) ON DELETE CASCADE, data BYTEA NOT NULL)""",
     """CREATE TABLE jobs (
        seq BIGINT GENERATED ALWAYS AS IDENTITY, id TEXT PRIMARY KEY, kind TEXT NOT NULL,
        status TEXT NOT NULL, progress DOUBLE PRECISION NOT NULL DEFAULT 0,
        message TEXT NOT NULL DEFAULT '', params TEXT NOT NULL, exec_params TEXT NOT NULL,
        result TEXT, error TEXT, created_at DOUBLE PRECISION NOT NULL,
        started_at DOUBLE PRECISION, finished_at DOUBLE PRECISION, run_token TEXT,
        cancel_requested INTEGER NOT NULL DEFAULT 0, files TEXT, owner TEXT)""",
     "CREATE INDEX jobs_status ON jobs(status, seq)",
     """CREATE TABLE job_files (
        job_id TEXT NOT NULL REFERENCES jobs(id) ON DELETE CASCADE, name TEXT NOT NULL,
        data BYTEA NOT NULL, PRIMARY KEY (job_id, name))""",
     """CREATE TABLE events (
        job_id TEXT NOT NULL, seq INTEGER NOT NULL, data TEXT NOT NULL,
        created_at DOUBLE PRECISION NOT NULL, PRIMARY KEY (job_id, seq))""",
     "CREATE TABLE servers (id TEXT PRIMARY KEY, heartbeat_at DOUBLE PRECISION NOT NULL)"],
]


class _Conn:
    """A psycopg connection that takes the store's ``?`` placeholders."""

    def __init__(self, conn):
        self.raw = conn

    def execute(self, sql: str, args: Any = ()):
        return self.raw.execute(sql.replace("?", "%s"), tuple(args))

    def close(self) -> None:
        self.raw.close()


class PostgresStore(SqlStore):
    """The store on PostgreSQL. ``url`` is a libpq connection URI (``postgresql://...``);
    ``data_dir`` this server's local cache; ``server_id`` its name in ``jobs.owner``."""

    _ORDER = "seq"
    _SKIP_LOCKED = " FOR UPDATE SKIP LOCKED"
    _FOR_UPDATE = " FOR UPDATE"
    _MIGRATIONS = PG_MIGRATIONS

    def __init__(self, url: str, data_dir: str | os.PathLike, server_id: str | None = None):
        super().__init__(data_dir, server_id)
        self.url = url
        self._local = threading.local()

    @property
    def locator(self) -> StoreLocator:
        return StoreLocator(str(self.data_dir), self.url, self.server_id)

    def open(self) -> "PostgresStore":
        try:
            import psycopg  # noqa: F401
        except ImportError:
            raise StoreError("SEMIDAE_DATABASE_URL names PostgreSQL, but psycopg is not installed: "
                             "pip install 'semidae[postgres]'") from None
        return super().open()

    def _conn(self) -> _Conn:
        import psycopg
        from psycopg.rows import dict_row

        conn = getattr(self._local, "conn", None)
        if conn is None or conn.raw.closed or conn.raw.broken or getattr(self._local, "pid", None) != os.getpid():
            conn = _Conn(psycopg.connect(self.url, autocommit=True, row_factory=dict_row,
                                         connect_timeout=10, application_name="semidae"))
            self._local.conn, self._local.pid = conn, os.getpid()
        return conn

    @contextmanager
    def _tx(self) -> Iterator[_Conn]:
        conn = self._conn()
        with conn.raw.transaction():
            yield conn

    def _migration_lock(self, c) -> None:
        c.execute("SELECT pg_advisory_xact_lock(?)", (MIGRATION_LOCK,))

    # ------------------------------------------------------------------ bytes in the database

    def _keep_recording(self, c, rec_id: str, data: bytes) -> None:
        c.execute("INSERT INTO recording_data (id, data) VALUES (?,?)", (rec_id, data))

    def recording_path(self, rec_id: str) -> Path:
        """The cached CSV, fetched from the database on first use (FileNotFoundError when gone)."""
        path = self._recording_file(rec_id)
        if not path.is_file():
            r = self._one("SELECT data FROM recording_data WHERE id=?", (rec_id,))
            if r is None:
                raise FileNotFoundError(f"recording {rec_id} is not in the database")
            atomic_write(path, bytes(r["data"]))
        return path

    def _keep_outputs(self, c, job_id: str, staging: Path) -> None:
        for f in sorted(staging.iterdir()):
            if f.is_file():
                c.execute("INSERT INTO job_files (job_id, name, data) VALUES (?,?,?)",
                          (job_id, f.name, f.read_bytes()))

    def publish(self, job_id: str, token: str, staging: Path, result: dict) -> bool:
        if not super().publish(job_id, token, staging, result):
            return False
        out = self.output_dir(job_id)  # keep the files as this server's cache
        shutil.rmtree(out, ignore_errors=True)
        os.replace(staging, out)
        return True

    def output_file(self, job_id: str, name: str) -> Path | None:
        path = self.output_dir(job_id) / name
        if not path.is_file():
            r = self._one("SELECT data FROM job_files WHERE job_id=? AND name=?", (job_id, name))
            if r is None:
                return None
            atomic_write(path, bytes(r["data"]))
        return path
