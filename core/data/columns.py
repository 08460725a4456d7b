"""Named numeric columns of a foreign CSV (no time column), for converting benchmark files.

Some published data sets store several records side by side, one column each, with the sampling
period given elsewhere — the Cascaded Tanks benchmark has ``uEst, uVal, yEst, yVal, Ts`` and
ends every row with a comma. :func:`read_columns` takes the named columns only, requires every
one of their cells to be a decimal number, ignores the others (and empty trailing cells), and
names the line and column of the first bad cell.
"""

from __future__ import annotations

import csv
import io
import re
from pathlib import Path

import numpy as np

_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?\Z")


def read_columns(path: str | Path, names: list[str], max_rows: int = 1_000_000) -> dict[str, np.ndarray]:
    """The named columns of a CSV with a header row, as float arrays of equal length (N,).

    Raises ValueError naming the line (header = 1) and column of the first problem.
    """
    try:
        text = Path(path).read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"cannot read {path}: {exc}") from None
    reader = csv.reader(io.StringIO(text, newline=""))
    header = None
    out: dict[str, list[float]] = {n: [] for n in names}
    index: dict[str, int] = {}
    for record in reader:
        line = reader.line_num
        if not record or not any(c.strip() for c in record):
            continue
        if header is None:
            header = [c.strip() for c in record]
            missing = [n for n in names if n not in header]
            if missing:
                raise ValueError(f"line {line}: no column(s) {missing}; the header has {[h for h in header if h]}")
            index = {n: header.index(n) for n in names}
            continue
        if sum(len(v) for v in out.values()) >= max_rows * len(names):
            raise ValueError(f"line {line}: more than {max_rows} rows")
        for n, j in index.items():
            cell = record[j].strip() if j < len(record) else ""
            if not _NUMBER.match(cell):
                raise ValueError(f"line {line}, column {n}: {cell!r} is not a number")
            out[n].append(float(cell))
    if header is None:
        raise ValueError("empty file: expected a header row")
    if len(out[names[0]]) < 2:
        raise ValueError("fewer than 2 data rows")
    return {n: np.array(v) for n, v in out.items()}
