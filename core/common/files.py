"""Files written whole or not at all, and plain JSON from NumPy-laden results.

One writer (:func:`atomic_write`) serves recordings, reports, kernel caches, job results and
the service's store; one converter (:func:`jsonable`) turns NumPy arrays and scalars, paths and
non-finite floats into plain JSON types. Nothing here imports NumPy, so the service can start
without it.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import Any


def atomic_write(path: str | os.PathLike, data: bytes | str, *, mode: int | None = None,
                 make_parents: bool = False) -> Path:
    """Write ``data`` to ``path`` so that readers see either the old file or the whole new one.

    The bytes go to a temporary file ``.<name>.<random>.tmp`` in the same directory, are
    fsynced and then replace ``path`` in one rename; on any error the temporary file is removed
    and the old file is left alone.

    Parameters
    ----------
    path : str or os.PathLike
        Destination file.
    data : bytes or str
        The whole new content (str is written as UTF-8).
    mode : int or None
        Permission bits of the new file; None = what ``open(path, "w")`` would give
        (``0o666`` less the umask). Reading the umask briefly sets it to 0, so a multithreaded
        caller should pass ``mode``.
    make_parents : bool
        Create missing parent directories first (otherwise the parent must exist).

    Returns
    -------
    pathlib.Path
        The written file.
    """
    dest = Path(path)
    if isinstance(data, str):
        data = data.encode("utf-8")
    if make_parents:
        dest.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".tmp", dir=dest.parent or ".")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        if mode is None:
            umask = os.umask(0)
            os.umask(umask)
            mode = 0o666 & ~umask
        os.chmod(tmp, mode)
        os.replace(tmp, dest)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return dest


def jsonable(value: Any) -> Any:
    """Plain JSON types: NumPy arrays and scalars to lists/numbers, NaN and inf to None.

    Dict keys become strings; tuples become lists; paths become strings; anything else without
    a ``tolist`` or a float value becomes its ``str``.
    """
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, bool) or value is None or isinstance(value, (int, str)):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    tolist = getattr(value, "tolist", None)
    if callable(tolist):
        return jsonable(tolist())
    try:
        return jsonable(float(value))
    except (TypeError, ValueError):
        return str(value)


def write_json(path: str | os.PathLike, obj: Any, *, indent: int | None = 1, mode: int | None = None) -> Path:
    """:func:`jsonable` of ``obj`` written atomically as JSON (strict: no NaN literals)."""
    text = json.dumps(jsonable(obj), indent=indent, allow_nan=False)
    return atomic_write(path, text, mode=mode)
