"""Recordings at the service boundary: parse an upload with :mod:`semidae.core.data.recordings`, describe
it, store it. Shared by the upload route and by workers that register synthesised CSVs.

Uploads are parsed as text and numbers only (never executed or unpickled); the stored file
is the uploaded bytes exactly, so a download returns what was uploaded.
"""
from __future__ import annotations

import csv
import math
import re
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


def parse_recording(data: bytes, name: str | None, max_bytes: int | None = None, schema=None,
                    any_model: bool = False):
    """Validate CSV bytes; returns a ``semidae.core.data.recordings.Recording`` or raises :class:`UploadError`.

    With ``schema`` (a model's, :func:`semidae.core.data.recordings.model_schema`) the columns,
    units and ranges are that model's; without, the vehicle's (SPEC.md). ``any_model`` (reading
    back a stored recording, validated when it was stored): a recording that is not the
    vehicle's is read as ``t`` and numeric columns with plain names.
    """
    from semidae.core.data.recordings import RecordingError, read_recording

    try:
        return read_recording(data, name=name, max_bytes=max_bytes, schema=schema)
    except RecordingError as exc:
        if schema is not None or not any_model or not exc.message.startswith(
                ("unknown column", "the header has no control column")):
            hint = (" (a recording of a model file: upload it with that model's id in the form field 'model')"
                    if schema is None and exc.message.startswith("unknown column") else "")
            raise UploadError(exc.message + hint, getattr(exc, "row", None), getattr(exc, "column", None)) from None
        try:
            return read_recording(data, name=name, max_bytes=max_bytes, require_alpha=False,
                                  schema=_any_model_schema(data))
        except RecordingError as again:
            raise UploadError(again.message, getattr(again, "row", None), getattr(again, "column", None)) from None


#: a column of a recording that names no model: a plain name
_COLUMN = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,79}\Z")


def _any_model_schema(data: bytes):
    """The schema of a recording of some model: its own header's columns (plain names), no ranges."""
    from semidae.core.data.recordings import ChannelInfo, RecordingError, RecordingSchema

    text = data.decode("utf-8-sig", errors="replace")
    line_no, header = 0, []
    for line_no, line in enumerate(text.splitlines()[:1000], start=1):
        if line.strip():
            header = next(csv.reader([line]))
            break
    channels = {"t": ChannelInfo("s", "time", None, None, None)}
    for cell in (c.strip() for c in header):
        if cell and cell not in channels:
            if not _COLUMN.match(cell):
                raise RecordingError(f"column name {cell[:80]!r} is not a plain name (a letter, then letters, "
                                     "digits or _)", row=line_no, column=cell[:80])
            channels[cell] = ChannelInfo("", cell, None, None, None)
    return RecordingSchema(channels, ())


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
                     source_job: str | None = None, schema=None, any_model: bool = False) -> dict:
    """Validate (see :func:`parse_recording`; ``any_model`` for a job's own outputs, written against
    its model's schema) and store; returns the stored row. Raises :class:`UploadError`; stores
    nothing then."""
    rec = parse_recording(data, name, max_bytes, schema, any_model)
    return store.add_recording(name, data, recording_meta(rec, len(data)), source_job=source_job)
