"""The Dask backend: jobs run on a dask.distributed cluster whose workers share nothing with the server.

A job sent to Dask carries its inputs and returns its outputs through Dask itself
(:func:`semidae.app.jobs.remote.run_job` is the task): the recordings it reads are read from
the store here and sent as bytes (inside the task, or scattered to a worker first when they
are large), the model description travels inline
in the parameters, and the result comes back as the task's value with the bytes of every
declared file (gathered through the scheduler or straight from the worker). This server alone
writes the store: progress and training events arrive on the cluster's event topic of this
server (``Worker.log_event`` / ``Client.subscribe_topic``) and are stored by the supervisor's
thread; the outcome is published with the same :func:`semidae.app.jobs.worker.publish_run`
as a local run's. So workers need neither the SQLite file nor the data directory, nor a
shared filesystem of any kind.

Cancellation and the wall-time limit: the supervisor marks the job first, then
:meth:`DaskExecutor.stop` sets the run's ``distributed.Event``, which the task's progress
callback reads (a running thread cannot be killed from outside, so the job stops at its next
progress report), and cancels the future (a task not started yet never starts). A worker
that dies fails its job with Dask's reason (``KilledWorker``, after the cluster's
``distributed.scheduler.allowed-failures`` retries on other workers).

An unreachable scheduler does not stop the server from starting (in docker-compose the api
may come up first): jobs stay queued, /api/health says why, and the connection is retried.
A server that crashes leaves its running tasks to finish on the cluster; their results have
no reader and are dropped (the restarted server has marked those jobs interrupted).
"""
from __future__ import annotations

import logging
import queue
import secrets
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from semidae.app.jobs.executor import Executor, Handle
from semidae.app.jobs.params import map_recordings, recording_id
from semidae.app.jobs.registry import JobKind
from semidae.app.jobs.remote import run_job
from semidae.app.jobs.worker import JobAbandoned, describe, publish_run, record_failure

log = logging.getLogger("semidae.dask")

#: Seconds between two connection attempts while the scheduler is unreachable.
RECONNECT_S = 5.0
#: How long a finished run waits for progress messages still in flight before its outcome is
#: recorded (they travel on another stream than the result), s.
EVENT_GRACE_S = 2.0
#: Inputs at least this large are scattered to the cluster ahead of the task (when it has
#: workers); smaller ones travel inside the task, bytes.
SCATTER_MIN_BYTES = 1 << 20


def cancel_flag_name(job_id: str, token: str) -> str:
    """The name of a run's cancel flag (a ``distributed.Event``) on the scheduler."""
    return f"semidae-cancel-{job_id}-{token}"


@dataclass
class DaskRun:
    """One run on the cluster: its future, the scattered inputs it holds, the progress seen."""

    future: Any
    registers_recordings: bool
    inputs: dict = field(default_factory=dict)
    received: int = 0
    done_at: float | None = None


class DaskExecutor(Executor):
    """Submit jobs to the scheduler at ``address`` (``tcp://host:8786``)."""

    name = "dask"

    def __init__(self, address: str, connect_timeout_s: float = 3.0) -> None:
        super().__init__()
        self.address = address
        self.connect_timeout_s = connect_timeout_s
        self.client = None
        self.topic = f"semidae-progress-{secrets.token_hex(6)}"
        self._inbox: queue.SimpleQueue = queue.SimpleQueue()
        self._problem: str | None = None
        self._next_attempt = 0.0

    def start(self, store) -> None:
        super().start(store)
        self._connect()

    def _connect(self) -> None:
        from distributed import Client

        self._next_attempt = time.monotonic() + RECONNECT_S
        try:
            self.client = Client(self.address, timeout=self.connect_timeout_s, set_as_default=False)
            self.client.subscribe_topic(self.topic, self._inbox.put)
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

    def submit(self, job_id: str, token: str, kind: JobKind, params: dict) -> None:
        inputs: dict[str, bytes] = {}

        def ship(path: str) -> str:
            rec_id = recording_id(path)
            inputs[f"{rec_id}.csv"] = self.store.recording_bytes(rec_id)
            return f"{rec_id}.csv"

        shipped = map_recordings(params, ship)
        scattered: dict = {}
        if sum(map(len, inputs.values())) >= SCATTER_MIN_BYTES and self.client.scheduler_info().get("workers"):
            # large inputs go to a worker once, outside the task graph (the scheduler never holds them)
            inputs = scattered = self.client.scatter(inputs, hash=False)
        future = self.client.submit(
            run_job, job_id, token, kind.run, shipped, inputs, self.topic, cancel_flag_name(job_id, token),
            key=f"semidae-job-{job_id}-{token}", pure=False,
        )
        self.handles[job_id] = Handle(job_id, token, ref=DaskRun(future, kind.registers_recordings, scattered))

    def _drain(self) -> None:
        """Store the progress messages that have arrived (in the order the workers sent them)."""
        while True:
            try:
                _, msg = self._inbox.get_nowait()
            except queue.Empty:
                return
            h = self.handles.get(msg.get("job"))
            if h is None or h.token != msg.get("token"):
                continue  # a run already reaped or stopped
            h.ref.received = max(h.ref.received, int(msg["n"]))
            if not self.store.report_progress(h.job_id, h.token, msg["progress"], msg["message"], msg["event"]):
                self._raise_flag(h)  # no longer this run's job: tell the worker to stop

    def _record(self, h: Handle, outcome: dict) -> None:
        """Record a run's outcome in the store (the store's guards ignore a stale one)."""
        status = outcome.get("status")
        if status == "failed":
            record_failure(self.store, h.job_id, h.token, str(outcome.get("error")))
            return
        if status != "succeeded":
            return  # abandoned: the job was marked before its flag was raised
        staging = self.store.staging_dir(h.job_id, h.token)
        try:
            staging.mkdir(parents=True, exist_ok=True)
            for name, data in outcome["files"].items():
                if Path(name).name != name or name in (".", ".."):
                    raise ValueError(f"the job returned an output file named {name!r}")
                (staging / name).write_bytes(data)
            publish_run(self.store, h.job_id, h.token, staging, outcome["result"], h.ref.registers_recordings)
        except JobAbandoned:
            pass
        except Exception as exc:  # noqa: BLE001 - a bad result fails its job, not the server
            record_failure(self.store, h.job_id, h.token, describe(exc))
        finally:
            shutil.rmtree(staging, ignore_errors=True)

    def reap(self) -> list[tuple[Handle, str | None]]:
        self._drain()
        done = []
        now = time.monotonic()
        for job_id, h in list(self.handles.items()):
            run = h.ref
            fut = run.future
            if not fut.done():
                continue
            reason = None
            if fut.status == "finished":
                try:
                    outcome = fut.result(timeout=30)
                except Exception as exc:  # noqa: BLE001 - e.g. the worker holding it died meanwhile
                    reason = f"the Dask task's result could not be fetched: {type(exc).__name__}: {exc}"
                else:
                    run.done_at = run.done_at or now
                    if outcome.get("events", 0) > run.received and now - run.done_at < EVENT_GRACE_S:
                        continue  # its last progress messages are still on their way
                    self._record(h, outcome)
            elif fut.status == "error":
                try:
                    exc = fut.exception(timeout=5)
                except Exception as err:  # noqa: BLE001
                    exc = err
                reason = f"the Dask task failed: {type(exc).__name__}: {exc}"
            elif fut.status == "cancelled":
                reason = "the Dask task was cancelled by the cluster"
            done.append((h, reason))
            del self.handles[job_id]
            self._release(run)
        return done

    def _raise_flag(self, h: Handle) -> None:
        from distributed import Event

        try:
            Event(cancel_flag_name(h.job_id, h.token), client=self.client).set()
        except Exception:  # noqa: BLE001 - the scheduler is gone; the run is lost anyway
            log.warning("could not raise the cancel flag of job %s", h.job_id, exc_info=True)

    @staticmethod
    def _release(run: DaskRun) -> None:
        run.future.release()
        for fut in run.inputs.values():
            fut.release()

    def stop(self, job_id: str) -> None:
        h = self.handles.pop(job_id, None)
        if h is not None:
            self._raise_flag(h)
            h.ref.future.cancel()
            self._release(h.ref)

    def shutdown(self) -> None:
        super().shutdown()
        if self.client is not None:
            self.client.close()
            self.client = None
