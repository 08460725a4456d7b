"""What a Dask worker runs: :func:`run_job`, stateless compute.

The task carries everything the job needs - its parameters (the model description inline),
the bytes of the recordings it reads - and returns everything it made: the result, the bytes
of the files it declared, and its final word. It never opens the store or the server's data
directory; the worker needs only this package and a scratch folder of its own (a temporary
directory, removed when the task ends). The server records what comes back
(:mod:`semidae.app.jobs.dask_executor`).

Two channels run while the job does, both Dask's own:

* progress and training events: ``Worker.log_event(topic, msg)``, to which the server's
  client subscribes (one topic per server); messages are numbered per run (``n``) so the
  server can wait for the last one before it records the outcome;
* cancellation: a ``distributed.Event`` per run, named by the server; the progress callback
  looks at it at most every :data:`CANCEL_CHECK_S` and stops the job when it is set.
"""
from __future__ import annotations

import tempfile
import time
from pathlib import Path

from semidae.core.common.files import jsonable
from semidae.app.jobs.params import map_recordings
from semidae.app.jobs.worker import JobAbandoned, ProgressThrottle, describe

#: Least interval between two looks at the run's cancel flag (one scheduler round trip), s.
CANCEL_CHECK_S = 0.1


def _declared(result: dict, out: Path) -> dict[str, bytes]:
    """The bytes of each declared output that is a plain file directly in ``out`` (the server
    checks the declaration itself, as for a local run)."""
    names = result.get("files", [])
    if not isinstance(names, list):
        return {}
    found = {}
    for name in names:
        if isinstance(name, str) and name and "/" not in name and "\\" not in name and name not in (".", ".."):
            path = out / name
            if path.is_file():
                found[name] = path.read_bytes()
    return found


def run_job(job_id: str, token: str, run, params: dict, inputs: dict[str, bytes], topic: str,
            cancel_name: str) -> dict:
    """Run one job on this Dask worker; returns its outcome.

    Parameters
    ----------
    job_id, token : str
        The job and this run of it (they label every progress message).
    run : callable
        ``run(params, out_dir, progress) -> dict`` (see :mod:`semidae.app.jobs.registry`).
    params : dict
        Parameters whose recording entries are file names, keys of ``inputs``.
    inputs : dict of str to bytes
        The recordings' CSV bytes by file name (``<recording id>.csv``).
    topic, cancel_name : str
        The server's progress topic and this run's cancel flag.

    Returns
    -------
    dict
        ``{"status": "succeeded", "result": dict, "files": {name: bytes}, "events": n}``,
        ``{"status": "failed", "error": str, "events": n}`` or ``{"status": "abandoned", ...}``
        (cancelled); ``events`` is how many progress messages the run sent.
    """
    from distributed import Event, get_worker

    worker = get_worker()
    cancel = Event(cancel_name)
    throttle = ProgressThrottle()
    sent, checked = [0], [time.monotonic()]

    def progress(fraction: float = 0.0, message: str = "", event: dict | None = None) -> None:
        now = time.monotonic()
        if now - checked[0] >= CANCEL_CHECK_S:
            checked[0] = now
            if cancel.is_set():
                raise JobAbandoned()
        report = throttle(fraction, message, event)
        if report is not None:
            sent[0] += 1
            worker.log_event(topic, {"job": job_id, "token": token, "n": sent[0], "progress": report[0],
                                     "message": report[1], "event": report[2]})

    with tempfile.TemporaryDirectory(prefix=f"semidae-{job_id}-") as scratch:
        here, out = Path(scratch) / "in", Path(scratch) / "out"
        here.mkdir()
        out.mkdir()
        try:
            if cancel.is_set():
                raise JobAbandoned()
            for name, data in inputs.items():
                if Path(name).name != name:
                    raise ValueError(f"input {name!r} is not a plain file name")
                (here / name).write_bytes(data)
            result = run(map_recordings(params, lambda name: str(here / name)), str(out), progress)
            result = jsonable(result if result is not None else {})
            if not isinstance(result, dict):
                raise TypeError(f"the job returned {type(result).__name__}, not a dict")
            return {"status": "succeeded", "result": result, "files": _declared(result, out), "events": sent[0]}
        except JobAbandoned:
            return {"status": "abandoned", "events": sent[0]}
        except Exception as exc:  # noqa: BLE001 - the failure goes back in words
            return {"status": "failed", "error": describe(exc), "events": sent[0]}
