"""Recordings at the service boundary: parse an upload with :mod:`semidae.core.data.recordings`, describe
it, store it. Shared by the upload route and by workers that register synthesised CSVs.

Uploads are parsed as text and numbers only (never executed or unpickled); the stored file
is the uploaded bytes exactly, so a download returns what was uploaded.
"""
from __future__ import annotations

import math
from typing import Any

from semidae.app.store import SqlStore


class UploadError(ValueError):
    """A recording that does not meet the schema; ``row``/``column`` locate the defect."""

    def __init__(self, message: str, row: int | None = None, column: str | None = None):
        super().__init__(message)
        self.message, self.row, self.column = message, row, column

    def __str__(self) -> str:
        where = [f"line {self.row}" if self.row is not None else None,
                 f"column {self.column}" if self.column is not None else None]
        where = ", ".join(w for w in where if w)
        return f"{where}: {self.message}" if where else self.message


def parse_recording(data: bytes, name: str | None, max_bytes: int | None = None):
    """Validate CSV bytes; returns a ``semidae.core.data.recordings.Recording`` or raises :class:`UploadError`."""
    from semidae.core.data.recordings import RecordingError, read_recording

    try:
        return read_recording(data, name=name, max_bytes=max_bytes)
    except RecordingError as exc:
        raise UploadError(exc.message, getattr(exc, "row", None), getattr(exc, "column", None)) from None


def _finite(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def recording_meta(rec: Any, nbytes: int) -> dict:
    """Summary stored with a recording: rows, columns, t0, dt, duration, size."""
    t = rec.t_s
    return {
        "rows": int(t.shape[0]),
        "columns": ["t", *rec.columns.keys()],
        "t0_s": _finite(t[0]),
        "dt_s": _finite(rec.dt_s),
        "duration_s": _finite(t[-1] - t[0]),
        "bytes": int(nbytes),
    }


def recording_columns(rec: Any) -> dict[str, list[float | None]]:
    """Every column (``t`` first) as JSON lists."""
    cols = {"t": rec.t_s.tolist()}
    cols.update({k: v.tolist() for k, v in rec.columns.items()})
    return cols


def import_recording(store: SqlStore, data: bytes, name: str, *, max_bytes: int | None = None,
                     source_job: str | None = None) -> dict:
    """Validate and store; returns the stored row. Raises :class:`UploadError`; stores nothing then."""
    rec = parse_recording(data, name, max_bytes)
    return store.add_recording(name, data, recording_meta(rec, len(data)), source_job=source_job)
