"""The Dask backend: the same :func:`semidae.app.jobs.worker.execute`, run on a dask.distributed cluster.

Workers must see the server's data directory at the same absolute path (a shared volume in
docker-compose). Cancellation: the supervisor marks the job in the store first, so the
worker's next progress report is refused and it stops; ``Future.cancel`` removes a task not
yet started. A worker that dies is retried by Dask's own policy and, past it, reported as a
failure with Dask's reason (e.g. ``KilledWorker``).

An unreachable scheduler does not stop the server from starting (in docker-compose the api
may come up first): jobs stay queued, /api/health says why, and the connection is retried.
"""
from __future__ import annotations

import logging
import time

from semidae.app.jobs.executor import Executor, Handle
from semidae.app.jobs.registry import JobKind
from semidae.app.jobs.worker import execute

log = logging.getLogger("semidae.dask")

#: Seconds between two connection attempts while the scheduler is unreachable.
RECONNECT_S = 5.0


class DaskExecutor(Executor):
    """Submit jobs to the scheduler at ``address`` (``tcp://host:8786``)."""

    name = "dask"

    def __init__(self, address: str, connect_timeout_s: float = 3.0) -> None:
        super().__init__()
        self.address = address
        self.connect_timeout_s = connect_timeout_s
        self.client = None
        self._problem: str | None = None
        self._next_attempt = 0.0

    def start(self) -> None:
        self._connect()

    def _connect(self) -> None:
        from distributed import Client

        self._next_attempt = time.monotonic() + RECONNECT_S
        try:
            self.client = Client(self.address, timeout=self.connect_timeout_s, set_as_default=False)
            self._problem = None
        except (OSError, TimeoutError) as exc:
            self._problem = f"cannot reach the Dask scheduler at {self.address}: {exc}"
            log.warning("%s; retrying every %g s", self._problem, RECONNECT_S)

    def ready(self) -> bool:
        if self.client is None and time.monotonic() >= self._next_attempt:
            self._connect()
        return self.client is not None

    @property
    def problem(self) -> str | None:
        return self._problem

    def submit(self, job_id: str, token: str, data_dir: str, kind: JobKind, params: dict) -> None:
        future = self.client.submit(
            execute, job_id, token, data_dir, kind.run, params, kind.registers_recordings, None,
            key=f"semidae-job-{job_id}-{token}", pure=False,
        )
        self.handles[job_id] = Handle(job_id, token, ref=future)

    def reap(self) -> list[tuple[Handle, str | None]]:
        done = []
        for job_id, h in list(self.handles.items()):
            fut = h.ref
            if not fut.done():
                continue
            reason = None
            if fut.status == "error":
                try:
                    exc = fut.exception(timeout=5)
                except Exception as err:  # noqa: BLE001
                    exc = err
                reason = f"the Dask task failed: {type(exc).__name__}: {exc}"
            elif fut.status == "cancelled":
                reason = "the Dask task was cancelled by the cluster"
            done.append((h, reason))
            del self.handles[job_id]
        return done

    def stop(self, job_id: str) -> None:
        h = self.handles.pop(job_id, None)
        if h is not None:
            h.ref.cancel()

    def shutdown(self) -> None:
        super().shutdown()
        if self.client is not None:
            self.client.close()
            self.client = None
