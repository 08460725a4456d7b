"""Recording CSV in and out: the boundary between files and the numerical core.

This module owns the recording schema of docs/vehicle.md: a header row, a time column ``t`` (mission
time, s), the control ``alpha_deg`` and any of the output channels ``H_m``, ``xi_deg``,
``lambda_deg``, ``V_mps``, ``gamma_deg``, ``A_deg``, ``beta_deg``; one row per sample on a
uniform time grid. Values stay in the CSV units (degrees, metres, m/s); converting to SI and
radians is the caller's job inside the core.

Every way a file can be wrong ends in a :class:`RecordingError` that names the line (header =
line 1) and the column, never in a traceback from the parser. The same checks run for arrays
(:func:`from_arrays`, :func:`write_recording`); their line numbers refer to the CSV that
:func:`write_recording` would produce (sample ``k`` is line ``k + 2``).

Choices written down here because the spec is silent:

* A ``str`` source is a path when it has no newline and either names an existing file or
  contains no comma; anything else is CSV text. Pass :class:`pathlib.Path` to be explicit.
* Blank (or whitespace-only) lines are skipped wherever they are; line numbers stay physical.
  Skipping cannot hide lost samples because the time grid must be uniform.
* Numbers must look like decimal literals (``-1.5``, ``2e-3``, ``40``). ``float()`` would also
  take ``1_000``, ``nan``, ``infinity``; those are rejected, except below.
* Missing samples: in an *output channel* an empty cell or ``nan`` (any case) is a missing sample
  (a dropped telemetry frame; a slow sensor is a channel present on a subset of the rows, e.g.
  every fifth). It is stored as NaN; :meth:`Recording.present` is its mask and
  :meth:`Recording.n_samples` the count. A channel needs at least 2 present samples. The time
  column and the *control* columns must be complete: a gap there is refused naming its line and
  column. A control is what the vehicle was commanded to fly; holding or interpolating it would
  put a guess into every simulated step after the gap (an α switch inside a gap would be moved),
  and that guess would be taken as fact by the training and the diagnosis. The user knows the
  command log; semidae does not.
* Radians heuristic. ``alpha_deg``: if every ``|value| <= 1.6`` (just over pi/2) and the column is
  not identically zero, it is taken to be radians: no entry vehicle flies at under 1.6 degrees
  angle of attack for a whole recording, while pi/2 rad bounds every physical alpha.
  Orientation angles (``xi_deg``, ``lambda_deg``, ``A_deg``, ``beta_deg``): if at least two are
  present and every value of all of them lies within ``+-2 pi`` (and not all are zero), the
  recording is taken to be in radians (longitude, latitude, heading and bank all within 6.3
  degrees at once is implausible). ``gamma_deg`` is never judged: a shallow entry legitimately
  flies at -1 degree.
* Writing uses ``repr`` for ``t`` (shortest string that round-trips exactly, so the uniform-grid
  check survives a round trip) and ``'%.{precision}g'`` for the other columns (relative error at
  most ``0.5 * 10**(1 - precision)``); ``precision=None`` writes every column with ``repr``.
"""
from __future__ import annotations

import csv
import difflib
import io
import math
import os
import re
import tempfile
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Iterable, Mapping, NamedTuple, Sequence, Union

import numpy as np

from semidae.core.common.files import atomic_write

__all__ = [
    "ChannelInfo",
    "CHANNELS",
    "OUTPUT_ORDER",
    "RecordingError",
    "Recording",
    "read_recording",
    "write_recording",
    "atomic_write",
    "recording_to_csv_text",
    "from_arrays",
    "check_compatible",
    "noise_sigma",
    "RecordingSchema",
    "VEHICLE",
    "model_schema",
]


class ChannelInfo(NamedTuple):
    """Metadata of one CSV column.

    ``lower``/``upper`` are physical bounds in the column's unit (None = unbounded);
    ``lower_inclusive`` False makes the lower bound strict (V > 0).
    """

    unit: str
    description: str
    default_noise_sigma: float | None
    lower: float | None
    upper: float | None
    lower_inclusive: bool = True


#: Every column of the schema, in output order. Noise sigmas: docs/vehicle.md "Recording CSV".
CHANNELS: "OrderedDict[str, ChannelInfo]" = OrderedDict(
    [
        ("t", ChannelInfo("s", "mission time", None, None, None)),
        ("alpha_deg", ChannelInfo("deg", "angle of attack (control)", None, -90.0, 90.0)),
        ("H_m", ChannelInfo("m", "altitude", 5.0, 0.0, None)),
        ("xi_deg", ChannelInfo("deg", "longitude", 5e-5, None, None)),
        ("lambda_deg", ChannelInfo("deg", "geocentric latitude", 5e-5, -90.0, 90.0)),
        ("V_mps", ChannelInfo("m/s", "relative velocity", 0.1, 0.0, None, False)),
        ("gamma_deg", ChannelInfo("deg", "relative flight-path angle", 1e-3, -90.0, 90.0)),
        ("A_deg", ChannelInfo("deg", "relative azimuth (heading from north)", 1e-3, -360.0, 720.0)),
        ("beta_deg", ChannelInfo("deg", "bank angle (algebraic)", 0.05, -180.0, 360.0)),
    ]
)
OUTPUT_ORDER: tuple[str, ...] = tuple(CHANNELS)


@dataclass(frozen=True)
class RecordingSchema:
    """The columns a recording may have: ``channels`` (``t`` first, in output order) and the
    control columns every control recording needs. :data:`VEHICLE` is docs/vehicle.md's; any other
    model's comes from :func:`model_schema`. ``radians_check`` turns on the vehicle's
    degrees-not-radians heuristics."""

    channels: "Mapping[str, ChannelInfo]"
    controls: tuple[str, ...]
    radians_check: bool = False

    @property
    def allowed(self) -> str:
        return ", ".join(self.channels)


def model_schema(model, sigma: Mapping[str, float] | None = None, bounds: bool = True) -> RecordingSchema:
    """The recording schema of a model (:class:`~semidae.core.kernels.symbolic.SymbolicDAE`):
    ``t``, its controls, states, algebraic variables and outputs, each with its unit, description,
    valid range (boundary units; ``bounds=False`` drops them, for writing simulated channels that
    may leave them) and noise σ (from ``sigma``, column -> value)."""
    states, algebraic, controls = model.variables
    chans: "OrderedDict[str, ChannelInfo]" = OrderedDict([("t", ChannelInfo("s", "time", None, None, None))])
    for v in (*controls, *states, *algebraic, *getattr(model, "output_variables", ())):
        lo, hi = sorted((v.low * v.scale, v.high * v.scale)) if bounds else (np.nan, np.nan)
        chans.setdefault(v.column, ChannelInfo(v.unit, v.description or v.name, (sigma or {}).get(v.column),
                                               lo if np.isfinite(lo) else None, hi if np.isfinite(hi) else None))
    return RecordingSchema(chans, tuple(v.column for v in controls))

#: the reentry vehicle's schema (docs/vehicle.md "Recording CSV")
VEHICLE = RecordingSchema(CHANNELS, ("alpha_deg",), radians_check=True)

#: Relative tolerance on the spacing of ``t`` (fraction of the mean step).
DT_RTOL = 1e-6
#: ``|alpha_deg| <= ALPHA_RADIAN_LIMIT`` everywhere (and not all zero) means radians.
ALPHA_RADIAN_LIMIT = 1.6
#: Orientation columns judged together; all within ``+-ORIENTATION_RADIAN_LIMIT`` means radians.
ORIENTATION_COLUMNS = ("xi_deg", "lambda_deg", "A_deg", "beta_deg")
ORIENTATION_RADIAN_LIMIT = 2.0 * math.pi + 1e-3

_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?\Z")
#: a missing sample in an output channel: an empty cell or ``nan`` (any case)
_MISSING = re.compile(r"(?:[nN][aA][nN])?\Z")
_ALLOWED = ", ".join(OUTPUT_ORDER)


class RecordingError(ValueError):
    """Bad recording input; ``row`` is the 1-based line (header = 1) or None, ``column`` a name or None."""

    def __init__(self, message: str, row: int | None = None, column: str | None = None):
        super().__init__(message, row, column)
        self.message = message
        self.row = row
        self.column = column

    def __str__(self) -> str:
        where = []
        if self.row is not None:
            where.append(f"line {self.row}")
        if self.column is not None:
            where.append(f"column {self.column}")
        return f"{', '.join(where)}: {self.message}" if where else self.message

    def __reduce__(self):  # keep row/column across process boundaries
        return (type(self), (self.message, self.row, self.column))


@dataclass
class Recording:
    """One validated recording.

    Attributes
    ----------
    t_s : ndarray, shape (N,)
        Mission time, s, uniform and strictly increasing, N >= 2.
    columns : dict of str -> ndarray, shape (N,)
        Every recorded column except ``t``, in CSV units, keys in :data:`OUTPUT_ORDER`.
    name : str or None
        A label (file stem when read from a path).
    """

    t_s: np.ndarray
    columns: dict[str, np.ndarray]
    name: str | None = None
    schema: RecordingSchema = None  # type: ignore[assignment]  # VEHICLE when not given

    def __post_init__(self) -> None:
        if self.schema is None:
            self.schema = VEHICLE

    @property
    def dt_s(self) -> float:
        """Mean step (t[-1] - t[0]) / n_steps, s."""
        return float((self.t_s[-1] - self.t_s[0]) / self.n_steps)

    @property
    def n_steps(self) -> int:
        """Number of steps, N - 1."""
        return int(self.t_s.shape[0]) - 1

    @property
    def alpha_deg(self) -> np.ndarray | None:
        """Control sequence, shape (N,), degrees; None when not recorded."""
        return self.columns.get("alpha_deg")

    @property
    def channels(self) -> list[str]:
        """Recorded output channels (every column except ``t`` and the controls), in output order."""
        return [c for c in self.schema.channels if c in self.columns and c != "t" and c not in self.schema.controls]

    def controls(self) -> np.ndarray:
        """The control columns of the schema, shape (N, n_u), CSV units (KeyError naming a missing one)."""
        missing = [c for c in self.schema.controls if c not in self.columns]
        if missing:
            raise KeyError(f"recording {self.name or ''} has no control column(s) {missing}")
        return np.stack([self.columns[c] for c in self.schema.controls], axis=1)

    def present(self, channel: str) -> np.ndarray:
        """(N,) bool: the rows where ``channel`` was sampled (False at a missing sample)."""
        return np.isfinite(self.columns[channel])

    def n_samples(self) -> dict[str, int]:
        """Present samples per output channel (N for a complete channel)."""
        return {c: int(self.present(c).sum()) for c in self.channels}

    def noise_sigma(self, channel: str) -> float | None:
        """Default 1-sigma measurement noise of ``channel`` in its CSV unit (None for t and alpha)."""
        if self.schema is not VEHICLE:
            return self.schema.channels[channel].default_noise_sigma if channel in self.schema.channels else None
        return noise_sigma(channel)


def noise_sigma(channel: str) -> float | None:
    """Default 1-sigma noise of a schema column; ValueError naming the allowed columns."""
    if channel not in CHANNELS:
        raise ValueError(f"unknown channel {channel!r}; allowed: {_ALLOWED}")
    return CHANNELS[channel].default_noise_sigma


# --------------------------------------------------------------------------- reading

Source = Union[str, os.PathLike, bytes, bytearray, IO[str], IO[bytes]]


def _decode(data: bytes) -> str:
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise RecordingError(f"not UTF-8 text (byte {exc.start} cannot be decoded)", row=line) from None


def _check_size(n: int, max_bytes: int | None) -> None:
    if max_bytes is not None and n > max_bytes:
        raise RecordingError(f"input is larger than the limit of {max_bytes} bytes")


def _load_text(source: Source, max_bytes: int | None) -> tuple[str, str | None]:
    """Return (text, default name) from any accepted source."""
    limit = -1 if max_bytes is None else max_bytes + 1
    path: Path | None = None
    if isinstance(source, os.PathLike):
        path = Path(source)
    elif isinstance(source, str):
        if source.strip() and "\n" not in source and "\r" not in source and (
            "," not in source or os.path.isfile(source)
        ):
            path = Path(source)
        else:
            _check_size(len(source.encode("utf-8", "surrogatepass")), max_bytes)
            return (source[1:] if source.startswith("\ufeff") else source), None
    elif isinstance(source, (bytes, bytearray, memoryview)):
        data = bytes(source)
        _check_size(len(data), max_bytes)
        return _decode(data), None
    elif hasattr(source, "read"):
        try:
            data = source.read(limit)
        except (OSError, ValueError) as exc:
            raise RecordingError(f"cannot read the input: {exc}") from None
        if isinstance(data, str):
            _check_size(len(data.encode("utf-8", "surrogatepass")), max_bytes)
            return (data[1:] if data.startswith("\ufeff") else data), None
        if isinstance(data, (bytes, bytearray)):
            _check_size(len(data), max_bytes)
            return _decode(bytes(data)), None
        raise RecordingError(f"file object returned {type(data).__name__}, not text or bytes")
    else:
        raise RecordingError(
            f"cannot read a recording from {type(source).__name__}; "
            "give a path, CSV text, bytes or a file object"
        )
    try:
        with open(path, "rb") as fh:
            data = fh.read(limit)
    except OSError as exc:
        raise RecordingError(f"cannot read {str(path)!r}: {exc.strerror or exc}") from None
    except ValueError as exc:  # e.g. embedded NUL in the path
        raise RecordingError(f"cannot read {str(path)!r}: {exc}") from None
    _check_size(len(data), max_bytes)
    return _decode(data), path.stem


def _column_hint(name: str, channels: Sequence[str]) -> str:
    """A hint for an unknown header cell: another delimiter than the comma, a column whose name
    differs only by its unit suffix (``V_term`` for ``V_term_V``) or by case, or a close spelling."""
    for sep, what in ((";", "semicolons"), ("\t", "tabs")):
        if sep in name:
            return f" (the header looks separated by {what}: recordings are comma-separated CSV)"
    by_unit = [c for c in channels if c.startswith(name + "_") or name.startswith(c + "_")]
    by_case = [c for c in channels if c.lower() == name.lower()]  # QA_Lps for qa_Lps: 0.67 by difflib
    near = by_unit or by_case or difflib.get_close_matches(name, list(channels), n=1, cutoff=0.75)
    return f" (did you mean {near[0]!r}? a column's name carries its unit)" if by_unit else \
        f" (did you mean {near[0]!r}?)" if near else ""


#: the time column may be written ``t_s`` (its unit in its name, as the other columns have it)
TIME_ALIAS = "t_s"


def _parse_header(cells: list[str], line: int, require_alpha: bool, schema: RecordingSchema = None) -> list[str]:
    schema = schema or VEHICLE
    allowed = schema.allowed
    names = [c.strip() for c in cells]
    if all(_NUMBER.match(n) for n in names if n) and any(names):
        raise RecordingError(
            f"no header row: expected column names ({allowed}), got numbers", row=line
        )
    if TIME_ALIAS in names:  # the time column under its unit-suffixed name, as every other column has one
        if "t" in names:
            raise RecordingError(f"the header has both 't' and {TIME_ALIAS!r}: one time column", row=line,
                                 column=TIME_ALIAS)
        names = ["t" if n == TIME_ALIAS else n for n in names]
    seen: set[str] = set()
    for name in names:
        if name == "":
            raise RecordingError(f"empty column name in the header; allowed: {allowed}", row=line)
        if name not in schema.channels:
            raise RecordingError(
                f"unknown column {name!r}{_column_hint(name, schema.channels)}; allowed: {allowed}",
                row=line, column=name
            )
        if name in seen:
            raise RecordingError("column appears more than once in the header", row=line, column=name)
        seen.add(name)
    if "t" not in seen:
        raise RecordingError("the header has no time column 't'", row=line, column="t")
    for control in (schema.controls if require_alpha else ()):
        if control not in seen:
            raise RecordingError(f"the header has no control column {control!r}", row=line, column=control)
    return names


def _parse_cells(cells: list[str], lines: list[int], column: str, may_miss: bool = False) -> np.ndarray:
    """Floats of one column; with ``may_miss`` (an output channel) empty/``nan`` cells become NaN."""
    missing = [bool(_MISSING.match(s)) for s in cells] if may_miss else [False] * len(cells)
    bad = [i for i, s in enumerate(cells) if not missing[i] and not _NUMBER.match(s)]
    if bad:
        i = bad[0]
        shown = cells[i] if len(cells[i]) <= 40 else cells[i][:37] + "..."
        what = "empty cell" if cells[i] == "" else f"{shown!r} is not a number"
        if not may_miss and _MISSING.match(cells[i]):
            what += (" (a missing sample is allowed only in an output channel; the time and control columns "
                     "must be complete)")
        raise RecordingError(what, row=lines[i], column=column)
    values = np.array([np.nan if m else float(s) for s, m in zip(cells, missing)], dtype=np.float64)
    _check_finite(values, lines, column, allow_missing=may_miss)
    return values


def read_recording(
    source: Source,
    *,
    name: str | None = None,
    require_alpha: bool = True,
    max_rows: int = 1_000_000,
    max_bytes: int | None = None,
    schema: RecordingSchema | None = None,
) -> Recording:
    """Read and validate a recording CSV.

    Parameters
    ----------
    source : path, str, bytes or file object
        A path (``str`` or ``os.PathLike``), CSV text, UTF-8 bytes (BOM allowed) or a text or
        binary file object.
    name : str, optional
        Label of the recording; defaults to the file stem for paths.
    require_alpha : bool
        Reject files without ``alpha_deg`` (without the schema's control columns).
    max_rows : int
        Largest number of data rows accepted.
    max_bytes : int, optional
        Largest input size accepted.
    schema : RecordingSchema, optional
        The allowed columns; default the vehicle's (:data:`VEHICLE`); a model's from :func:`model_schema`.

    Returns
    -------
    Recording

    Raises
    ------
    RecordingError
        For every defect, naming the line and column.
    """
    text, default_name = _load_text(source, max_bytes)
    if not text.strip():
        raise RecordingError("the input is empty; expected a header row and at least 2 data rows")
    reader = csv.reader(io.StringIO(text, newline=""), strict=True)
    header: list[str] | None = None
    header_line = 1
    rows: list[list[str]] = []
    lines: list[int] = []
    try:
        for record in reader:
            line = reader.line_num
            if not record or (len(record) == 1 and not record[0].strip()):
                continue
            if header is None:
                header = _parse_header(record, line, require_alpha, schema)
                header_line = line
                continue
            if len(record) != len(header):
                raise RecordingError(
                    f"expected {len(header)} cells ({', '.join(header)}), got {len(record)}",
                    row=line,
                )
            if len(rows) >= max_rows:
                raise RecordingError(f"more than the limit of {max_rows} data rows", row=line)
            rows.append([c.strip() for c in record])
            lines.append(line)
    except csv.Error as exc:
        raise RecordingError(f"malformed CSV: {exc}", row=reader.line_num or None) from None
    if header is None:
        raise RecordingError("the input has no header row; expected column names " + (schema or VEHICLE).allowed)
    if len(rows) < 2:
        raise RecordingError(
            f"found {len(rows)} data row(s); a recording needs at least 2",
            row=lines[-1] if rows else header_line,
        )
    schema_ = schema or VEHICLE
    values = {
        col: _parse_cells([r[j] for r in rows], lines, col, may_miss=_may_miss(col, schema_))
        for j, col in enumerate(header)
    }
    return _validated(values, lines, name if name is not None else default_name, require_alpha, schema)


# --------------------------------------------------------------------------- validation


def _may_miss(column: str, schema: RecordingSchema) -> bool:
    """Whether ``column`` may have missing samples: output channels may, ``t`` and controls may not."""
    return column != "t" and column not in schema.controls


def _check_finite(values: np.ndarray, lines: Sequence[int], column: str, allow_missing: bool = False) -> None:
    """Every value finite; with ``allow_missing`` NaN (a missing sample) passes, ±inf does not, and
    at least 2 samples must be present."""
    bad = np.flatnonzero(np.isinf(values) if allow_missing else ~np.isfinite(values))
    if bad.size and np.isnan(values[bad[0]]):
        raise RecordingError("nan is not a finite number (a missing sample is allowed only in an output channel; "
                             "the time and control columns must be complete)", row=lines[bad[0]], column=column)
    if allow_missing and np.isfinite(values).sum() < 2:
        raise RecordingError(f"only {int(np.isfinite(values).sum())} sample(s) present; a channel needs at least 2",
                             column=column)
    if bad.size:
        raise RecordingError(
            f"{_num(values[bad[0]])} is not a finite number", row=lines[bad[0]], column=column
        )


def _num(x: float) -> str:
    return repr(float(x))


def _check_bounds(values: np.ndarray, lines: Sequence[int], column: str, schema: RecordingSchema = None) -> None:
    info = (schema or VEHICLE).channels[column]
    if info.lower is not None:
        low_bad = values < info.lower if info.lower_inclusive else values <= info.lower
        op = ">=" if info.lower_inclusive else ">"
        idx = np.flatnonzero(low_bad)
        if idx.size:
            k = idx[0]
            raise RecordingError(
                f"{_num(values[k])} {info.unit} is physically impossible; must be {op} {info.lower:g}",
                row=lines[k], column=column,
            )
    if info.upper is not None:
        idx = np.flatnonzero(values > info.upper)
        if idx.size:
            k = idx[0]
            raise RecordingError(
                f"{_num(values[k])} {info.unit} is physically impossible; must be <= {info.upper:g}",
                row=lines[k], column=column,
            )


def _check_time(t: np.ndarray, lines: Sequence[int]) -> None:
    steps = np.diff(t)
    idx = np.flatnonzero(~(steps > 0.0))
    if idx.size:
        k = idx[0] + 1
        raise RecordingError(
            f"t = {_num(t[k])} does not increase (previous row has t = {_num(t[k - 1])})",
            row=lines[k], column="t",
        )
    # The median step is the reference: one gap or duplicate is then reported where it is.
    dt = float(np.median(steps))
    idx = np.flatnonzero(np.abs(steps - dt) > DT_RTOL * dt)
    if idx.size:
        k = idx[0] + 1
        raise RecordingError(
            f"time step {_num(steps[k - 1])} s differs from the typical step {_num(dt)} s by more than "
            f"{DT_RTOL:g} relative; the grid must be uniform",
            row=lines[k], column="t",
        )


def _check_radians(values: dict[str, np.ndarray]) -> None:
    alpha = values.get("alpha_deg")
    if alpha is not None and np.all(np.abs(alpha) <= ALPHA_RADIAN_LIMIT) and np.any(alpha != 0.0):
        raise RecordingError(
            f"every value lies within +-{ALPHA_RADIAN_LIMIT}, which looks like radians; "
            "give the angle of attack in degrees (multiply radians by 180/pi)",
            column="alpha_deg",
        )
    present = [c for c in ORIENTATION_COLUMNS if c in values]
    if len(present) >= 2:
        stacked = np.concatenate([values[c] for c in present])
        stacked = stacked[np.isfinite(stacked)]
        if np.all(np.abs(stacked) <= ORIENTATION_RADIAN_LIMIT) and np.any(stacked != 0.0):
            raise RecordingError(
                f"every value of {', '.join(present)} lies within +-2 pi, which looks like "
                "radians; give angles in degrees (multiply radians by 180/pi)",
                column=present[0],
            )


def _validated(
    values: dict[str, np.ndarray],
    lines: Sequence[int],
    name: str | None,
    require_alpha: bool,
    schema: RecordingSchema | None = None,
) -> Recording:
    """Checks shared by files and arrays: bounds, time grid, radians."""
    schema = schema or VEHICLE
    for col in schema.channels:
        if col in values and col != "t":
            _check_bounds(values[col], lines, col, schema)
    _check_time(values["t"], lines)
    if schema.radians_check:
        _check_radians(values)
    for control in (schema.controls if require_alpha else ()):
        if control not in values:
            raise RecordingError(f"no control column {control!r}", column=control)
    columns = {c: values[c] for c in schema.channels if c in values and c != "t"}
    return Recording(t_s=values["t"], columns=columns, name=name, schema=schema)


def from_arrays(
    t_s: Iterable[float] | np.ndarray,
    columns: Mapping[str, Iterable[float] | np.ndarray],
    *,
    name: str | None = None,
    require_alpha: bool = True,
    schema: RecordingSchema | None = None,
) -> Recording:
    """Build a Recording from arrays with the checks of :func:`read_recording`.

    Parameters
    ----------
    t_s : array_like, shape (N,)
        Mission time, s.
    columns : mapping of str -> array_like, shape (N,)
        Schema columns other than ``t``, CSV units.

    Raises
    ------
    RecordingError
        Line numbers refer to the CSV :func:`write_recording` would write (sample k = line k+2).
    """
    arrays: dict[str, np.ndarray] = {"t": _as_column(t_s, "t")}
    n = arrays["t"].shape[0]
    for col, data in columns.items():
        if col == "t":
            raise RecordingError("give time as t_s, not as a column", column="t")
        if col not in (schema or VEHICLE).channels:
            raise RecordingError(f"unknown column {col!r}; allowed: {(schema or VEHICLE).allowed}", column=str(col))
        arrays[col] = _as_column(data, col)
        if arrays[col].shape[0] != n:
            raise RecordingError(f"has {arrays[col].shape[0]} values but t has {n}", column=col)
    if n < 2:
        raise RecordingError(f"found {n} sample(s); a recording needs at least 2", column="t")
    lines = range(2, n + 2)
    for col, arr in arrays.items():
        _check_finite(arr, lines, col, allow_missing=_may_miss(col, schema or VEHICLE))
    return _validated(arrays, lines, name, require_alpha, schema)


def _as_column(data, column: str) -> np.ndarray:
    try:
        arr = np.array(data, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise RecordingError(f"values are not numbers ({exc})", column=column) from None
    if arr.ndim != 1:
        raise RecordingError(f"expected a 1-D sequence, got shape {arr.shape}", column=column)
    return arr


def check_compatible(recordings: Sequence[Recording]) -> None:
    """Raise RecordingError unless all recordings share one time step (relative tolerance 1e-6)."""
    if len(recordings) < 2:
        return
    ref = recordings[0]
    for k, rec in enumerate(recordings[1:], start=1):
        if abs(rec.dt_s - ref.dt_s) > DT_RTOL * abs(ref.dt_s):
            label_ref = ref.name or "recording 0"
            label = rec.name or f"recording {k}"
            raise RecordingError(
                f"{label} has time step {rec.dt_s!r} s but {label_ref} has {ref.dt_s!r} s; "
                "every recording of a set must use the same step",
                column="t",
            )


# --------------------------------------------------------------------------- writing


def _format_rows(rec: Recording, precision: int | None) -> Iterable[list[str]]:
    order = ["t"] + [c for c in rec.schema.channels if c in rec.columns and c != "t"]
    yield order
    fmt = None if precision is None else f"%.{int(precision)}g"
    cols = [rec.t_s.tolist()] + [rec.columns[c].tolist() for c in order[1:]]
    for k in range(rec.t_s.shape[0]):
        row = [repr(cols[0][k])]
        for col in cols[1:]:
            v = col[k]
            row.append("" if v != v else (repr(v) if fmt is None else fmt % v))  # NaN: a missing sample, empty cell
        yield row


def _coerce(t_s, columns, require_alpha: bool = False, schema: RecordingSchema | None = None) -> Recording:
    if isinstance(t_s, Recording):
        if columns is not None:
            raise TypeError("give either a Recording or (t_s, columns), not both")
        return from_arrays(t_s.t_s, t_s.columns, name=t_s.name, require_alpha=require_alpha,
                           schema=schema or t_s.schema)
    if columns is None:
        raise TypeError("columns is required when t_s is an array")
    return from_arrays(t_s, columns, require_alpha=require_alpha, schema=schema)


def recording_to_csv_text(
    t_s: np.ndarray | Recording,
    columns: Mapping[str, np.ndarray] | None = None,
    *,
    precision: int | None = 12,
    schema: RecordingSchema | None = None,
) -> str:
    """CSV text of a recording (``t_s`` may be a Recording, then ``columns`` is omitted).

    Columns are written in :data:`OUTPUT_ORDER`; the data are validated first (alpha optional).
    """
    if precision is not None and (not isinstance(precision, int) or precision < 1):
        raise ValueError(f"precision must be a positive integer or None, got {precision!r}")
    rec = _coerce(t_s, columns, schema=schema)
    buf = io.StringIO(newline="")
    csv.writer(buf, lineterminator="\n").writerows(_format_rows(rec, precision))
    return buf.getvalue()


def write_recording(
    path: str | os.PathLike,
    t_s: np.ndarray | Recording,
    columns: Mapping[str, np.ndarray] | None = None,
    *,
    precision: int | None = 12,
    schema: RecordingSchema | None = None,
) -> Path:
    """Validate and write a recording CSV atomically (temp file in the same directory, then replace).

    Parameters
    ----------
    path : str or os.PathLike
        Destination file.
    t_s : ndarray, shape (N,), or Recording
        Mission time, s (or a whole Recording, then ``columns`` is omitted).
    columns : mapping of str -> ndarray, shape (N,)
        Schema columns other than ``t``, CSV units.
    precision : int or None
        Significant digits of the non-time columns; None = exact (``repr``).

    Returns
    -------
    pathlib.Path
        The written file.
    """
    text = recording_to_csv_text(t_s, columns, precision=precision, schema=schema)
    return atomic_write(path, text.encode("utf-8"))
