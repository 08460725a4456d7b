"""Executors: where a job's CPU work runs. Two backends behind one small interface.

* :class:`LocalExecutor` starts one spawned ``multiprocessing.Process`` per job. A process
  per job (rather than a pool) is what makes the job semantics simple and strong: cancel and
  the wall-time limit are ``terminate()``; a worker killed by the OOM killer or a signal is
  seen by its exit code and only that job fails; nothing a job does can wedge the server.
  The start-up cost (a fresh interpreter) is small next to a simulation or a training.
* :class:`semidae.app.jobs.dask_executor.DaskExecutor` sends the job's inputs to a
  ``dask.distributed`` cluster whose workers are stateless (no store, no data directory) and
  records what comes back.

The :class:`semidae.app.jobs.supervisor.Supervisor` drives either one from a single thread.
"""
from __future__ import annotations

import multiprocessing
import os
import signal
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any

from semidae.app.jobs.params import localize
from semidae.app.jobs.registry import JobKind
from semidae.app.jobs.worker import execute
from semidae.app.store import SqlStore

#: Seconds to wait after SIGTERM before SIGKILL when stopping a local job.
TERMINATE_GRACE_S = 2.0


@dataclass
class Handle:
    """One job run the executor is responsible for."""

    job_id: str
    token: str
    started: float = field(default_factory=time.monotonic)
    ref: Any = None  # Process or dask Future


def exit_reason(code: int | None) -> str:
    """Words for a worker process that ended without recording an outcome."""
    if code is None:
        return "the worker process vanished"
    if code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = f"signal {-code}"
        return f"the worker process was killed by {name} (exit code {code})"
    return f"the worker process exited with code {code} without reporting a result"


class Executor(ABC):
    """What the supervisor needs from a backend. Not thread-safe: one caller thread."""

    name: str = "abstract"

    def __init__(self) -> None:
        self.handles: dict[str, Handle] = {}
        self.store: SqlStore | None = None

    def start(self, store: SqlStore) -> None:
        """Connect or prepare; called once before the first submit, with the server's store.
        Must not raise for a backend that is merely unreachable (see :meth:`ready`)."""
        self.store = store

    def ready(self) -> bool:
        """Whether jobs can be started now; the supervisor leaves jobs queued while False."""
        return True

    @property
    def problem(self) -> str | None:
        """Why :meth:`ready` is False, in words (for /api/health)."""
        return None

    @abstractmethod
    def submit(self, job_id: str, token: str, kind: JobKind, params: dict) -> None:
        """Start running one claimed job (``params`` as translated at submit time)."""

    @abstractmethod
    def reap(self) -> list[tuple[Handle, str | None]]:
        """Forget finished runs; each with None (the worker recorded its outcome) or a failure reason."""

    @abstractmethod
    def stop(self, job_id: str) -> None:
        """Stop a run at once (its job has already been marked in the store)."""

    def active(self) -> int:
        return len(self.handles)

    def shutdown(self) -> None:
        for job_id in list(self.handles):
            self.stop(job_id)


class LocalExecutor(Executor):
    """One process per job on this machine.

    Processes come from a ``forkserver`` where the platform has one: a clean process, spawned
    once, that has already imported the worker and the core (preload), forks each job in a
    few milliseconds instead of starting and importing a fresh interpreter. Elsewhere plain
    ``spawn``. Either way the job never shares memory or threads with the server.
    """

    name = "local"

    def __init__(self, preload: tuple[str, ...] = ("semidae.app.jobs.worker", "semidae.core.interfaces.tasks")) -> None:
        super().__init__()
        self._preload = list(preload)
        if "forkserver" in multiprocessing.get_all_start_methods():
            self._ctx = multiprocessing.get_context("forkserver")
        else:
            self._ctx = multiprocessing.get_context("spawn")

    def start(self, store: SqlStore) -> None:
        super().start(store)
        if self._ctx.get_start_method() == "forkserver":
            # a job process is niced: importing the database driver in each one would be slow
            # on a busy machine, so the forkserver imports it once
            extra = ["psycopg", "semidae.app.store_pg"] if store.locator.database_url else []
            self._ctx.set_forkserver_preload(self._preload + extra)

    def submit(self, job_id: str, token: str, kind: JobKind, params: dict) -> None:
        proc = self._ctx.Process(
            target=execute,
            args=(job_id, token, self.store.locator, kind.run, localize(self.store, params),
                  kind.registers_recordings, os.getpid()),
            name=f"semidae-job-{job_id}",
        )
        proc.start()
        self.handles[job_id] = Handle(job_id, token, ref=proc)

    def reap(self) -> list[tuple[Handle, str | None]]:
        done = []
        for job_id, h in list(self.handles.items()):
            proc = h.ref
            if proc.is_alive():
                continue
            proc.join()
            code = proc.exitcode
            done.append((h, None if code == 0 else exit_reason(code)))
            del self.handles[job_id]
            proc.close()
        return done

    def stop(self, job_id: str) -> None:
        h = self.handles.pop(job_id, None)
        if h is None:
            return
        proc = h.ref
        if proc.is_alive():
            proc.terminate()
            proc.join(TERMINATE_GRACE_S)
            if proc.is_alive():
                proc.kill()
                proc.join()
        proc.close()
