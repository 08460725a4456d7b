"""Diagnostic job kinds that need no numerics: for tests, load checks and fault drills.

They are not offered by default. Enable them in-process with
``semidae.app.jobs.registry.register_kind("sleep", fakes.sleep)`` or for a server process with
``SEMIDAE_EXTRA_KINDS='{"sleep": "tests.support.fakes:sleep", "crash": "tests.support.fakes:crash"}'``.
"""
from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

from semidae.app.jobs.registry import JobKind


def sleep(params: dict, out_dir: str, progress) -> dict:
    """Sleep ``seconds`` (default 0.5) in ``ticks`` steps, emitting a loss event per tick.

    Writes ``echo.json`` (the params) and ``table.csv``; returns them as declared files.
    """
    seconds = float(params.get("seconds", 0.5))
    ticks = max(1, int(params.get("ticks", 5)))
    for i in range(ticks):
        time.sleep(seconds / ticks)
        progress((i + 1) / ticks, f"tick {i + 1} of {ticks}",
                 {"type": "loss", "iteration": i + 1, "train": 1.0 / (i + 1), "validation": 2.0 / (i + 1)})
    out = Path(out_dir)
    (out / "echo.json").write_text(json.dumps(params))
    (out / "table.csv").write_text("t,alpha_deg\n0.0,40.0\n0.2,41.0\n")
    return {"files": ["echo.json", "table.csv"], "params": params, "ticks": ticks}


def fail(params: dict, out_dir: str, progress) -> dict:
    """Raise a ValueError with ``params['message']`` after one progress report."""
    progress(0.5, "about to fail", None)
    raise ValueError(params.get("message", "deliberate failure"))


def crash(params: dict, out_dir: str, progress) -> dict:
    """Kill the process running the job with SIGKILL (a worker dying mid-job)."""
    progress(0.1, "about to crash", None)
    time.sleep(float(params.get("delay", 0.0)))
    os.kill(os.getpid(), signal.SIGKILL)
    time.sleep(10)
    return {}


def bad_file(params: dict, out_dir: str, progress) -> dict:
    """Declare a file outside the output directory; the worker must refuse the result."""
    return {"files": ["../../semidae.sqlite3"]}


def make_recording(params: dict, out_dir: str, progress) -> dict:
    """Write a small valid recording CSV plus a truth table without alpha (like the synth kind)."""
    n = int(params.get("rows", 11))
    lines = ["t,alpha_deg,A_deg"] + [f"{round(419 + 0.2 * k, 6)!r},{40 + k % 3},{10 + 0.1 * k}" for k in range(n)]
    (Path(out_dir) / "synthetic.csv").write_text("\n".join(lines) + "\n")
    truth = ["t,A_deg"] + [f"{round(419 + 0.2 * k, 6)!r},{10 + 0.1 * k}" for k in range(n)]
    (Path(out_dir) / "truth.csv").write_text("\n".join(truth) + "\n")
    return {"files": ["synthetic.csv", "truth.csv"], "rows": n}


#: ``make_recording`` as a kind whose CSV outputs become stored recordings (like ``synth``).
synth_like = JobKind("synth_like", make_recording, registers_recordings=True)


def tally(params: dict, out_dir: str, progress) -> dict:
    """Append ``params['n']`` as one line to the file ``params['tally']`` (O_APPEND: one write
    per run, whole), so a test can count how often each job really ran."""
    fd = os.open(params["tally"], os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o600)
    try:
        os.write(fd, f"{int(params['n'])} {os.getpid()}\n".encode())
    finally:
        os.close(fd)
    return {"n": params["n"]}



def probe(params: dict, out_dir: str, progress) -> dict:
    """What the process running the job can see (for the isolated-worker test): the entries
    and device of the folder ``params['path']``, and whether 127.0.0.1:``params['port']`` answers."""
    import socket

    path = params["path"]
    try:
        with socket.create_connection(("127.0.0.1", int(params["port"])), timeout=2):
            reached = True
    except OSError:
        reached = False
    return {"listing": sorted(os.listdir(path)) if os.path.isdir(path) else None,
            "device": os.stat(path).st_dev if os.path.exists(path) else None, "loopback_reached": reached}


def read_input(params: dict, out_dir: str, progress) -> dict:
    """Read the recording ``params['recording']`` (a path once translated) and return its size
    and first line: what the process running the job received."""
    data = Path(params["recording"]).read_bytes()
    return {"bytes": len(data), "first_line": data.decode().splitlines()[0]}
