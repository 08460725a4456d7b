"""The supervisor: one background thread that moves jobs through their lives.

Every tick (or when woken by a submit or a cancel) it

1. reaps finished runs; a run that ended without recording an outcome (killed worker, lost
   Dask task) is marked ``failed`` with the reason;
2. stops runs whose job was cancelled or that exceeded ``job_wall_time_s`` (marked first,
   then stopped, so a worker that finishes in between cannot overwrite the verdict);
3. dispatches queued jobs, oldest first, while fewer than ``max_concurrent_jobs`` run.

At start-up, jobs the store shows ``running`` under this server's id belonged to its former
life, and jobs of servers whose heartbeat stopped (several servers on one PostgreSQL) to a
server that died: they are marked ``interrupted`` with a reason; every few seconds the
supervisor beats and looks again for jobs of servers that died meanwhile. Jobs still ``queued`` are kept and run by this server: nothing
had started, so re-queuing loses nothing and spares the user a resubmission. At an orderly
shutdown, running jobs are stopped and marked ``interrupted``; queued ones stay queued.
"""
from __future__ import annotations

import logging
import threading
import time
from typing import Callable

from semidae.app.jobs.executor import Executor
from semidae.app.jobs.registry import JobKind
from semidae.app.store import CANCELLED, FAILED, INTERRUPTED, RUNNING, SqlStore

log = logging.getLogger("semidae.supervisor")

#: Seconds between ticks when nothing wakes the supervisor.
TICK_S = 0.2
#: Seconds between two heartbeats of this server (and looks for jobs of dead servers).
HEARTBEAT_S = 5.0

CRASH_REASON = "the server stopped while this job was running; submit it again to rerun it"
DEAD_SERVER_REASON = ("the server running this job stopped answering (no heartbeat); submit it again "
                      "to rerun it")
SHUTDOWN_REASON = "the server shut down while this job was running; submit it again to rerun it"


class Supervisor:
    """Runs queued jobs on ``executor`` respecting the concurrency and wall-time limits."""

    def __init__(self, store: SqlStore, executor: Executor, kinds: Callable[[], dict[str, JobKind]],
                 max_concurrent: int, wall_time_s: float):
        self.store = store
        self.executor = executor
        self.kinds = kinds
        self.max_concurrent = max_concurrent
        self.wall_time_s = wall_time_s
        self._lock = threading.RLock()
        self._wake = threading.Event()
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None
        self.ticks = 0
        self._next_beat = 0.0

    # ------------------------------------------------------------------ life

    def start(self) -> list[str]:
        """Recover from a dead predecessor, connect the executor, start the thread."""
        interrupted = self.store.recover(CRASH_REASON)
        self.store.heartbeat()
        self._next_beat = time.monotonic() + HEARTBEAT_S
        if interrupted:
            log.warning("marked %d job(s) interrupted after an unclean stop: %s", len(interrupted), interrupted)
        swept = self.store.sweep()
        if swept:
            log.warning("removed %d half-written file(s) or staging director(ies) left by a crash", swept)
        self.executor.start(self.store)
        self._thread = threading.Thread(target=self._loop, name="semidae-supervisor", daemon=True)
        self._thread.start()
        return interrupted

    def stop(self) -> None:
        self._stopping.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(10)
        with self._lock:
            for job_id, h in list(self.executor.handles.items()):
                self.store.mark(job_id, INTERRUPTED, SHUTDOWN_REASON, only_from=(RUNNING,), token=h.token)
            self.executor.shutdown()

    def wake(self) -> None:
        self._wake.set()

    def _loop(self) -> None:
        while not self._stopping.is_set():
            self._wake.wait(TICK_S)
            self._wake.clear()
            if self._stopping.is_set():
                break
            try:
                self.tick()
            except Exception:  # noqa: BLE001 - e.g. the disk filled up; keep supervising
                log.exception("supervisor tick failed")
                time.sleep(1.0)

    # ------------------------------------------------------------------ work

    def tick(self) -> None:
        with self._lock:
            self.ticks += 1
            if time.monotonic() >= self._next_beat:
                self._next_beat = time.monotonic() + HEARTBEAT_S
                self.store.heartbeat()
                lost = self.store.recover(DEAD_SERVER_REASON, own=False)
                if lost:
                    log.warning("marked %d job(s) of a stopped server interrupted: %s", len(lost), lost)
            for h, reason in self.executor.reap():
                if reason is not None:
                    self.store.mark(h.job_id, FAILED, reason, only_from=(RUNNING,), token=h.token)
                elif self.store.mark(h.job_id, FAILED, "the worker ended without reporting a result",
                                     only_from=(RUNNING,), token=h.token):
                    log.error("job %s: worker exited cleanly but left the job running", h.job_id)
            now = time.monotonic()
            for job_id, h in list(self.executor.handles.items()):
                job = self.store.get_job(job_id, full=False)
                if job is None or job["status"] != RUNNING or job["run_token"] != h.token:
                    self.executor.stop(job_id)
                elif job["cancel_requested"]:
                    self.store.mark(job_id, CANCELLED, "cancelled by request", only_from=(RUNNING,), token=h.token)
                    self.executor.stop(job_id)
                elif now - h.started > self.wall_time_s:
                    self.store.mark(
                        job_id, FAILED,
                        f"stopped: the job ran longer than the wall-time limit of {self.wall_time_s:g} s"
                        " (setting SEMIDAE_JOB_WALL_TIME_S)",
                        only_from=(RUNNING,), token=h.token)
                    self.executor.stop(job_id)
            while (self.executor.active() < self.max_concurrent and not self._stopping.is_set()
                   and self.executor.ready()):
                claimed = self.store.claim_next()
                if claimed is None:
                    break
                job, token = claimed
                kind = self.kinds().get(job["kind"])
                if kind is None:
                    self.store.mark(job["id"], FAILED, f"job kind {job['kind']!r} is not available on this server",
                                    token=token)
                    continue
                try:
                    self.executor.submit(job["id"], token, kind, job["exec_params"])
                except Exception as exc:  # noqa: BLE001
                    log.exception("could not start job %s", job["id"])
                    self.store.mark(job["id"], FAILED, f"could not start the job: {exc}", token=token)

    def cancel(self, job_id: str) -> None:
        """Stop a running job now (after :meth:`Store.request_cancel` flagged it)."""
        with self._lock:
            h = self.executor.handles.get(job_id)
            if h is None:
                return
            self.store.mark(job_id, CANCELLED, "cancelled by request", only_from=(RUNNING,), token=h.token)
            self.executor.stop(job_id)
