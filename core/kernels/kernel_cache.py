"""Generated code kept on disk between processes: kernel sources, compiled libraries, and
other results that are a pure function of their inputs (a module pretrained on a law).

Generating a model's kernels (symbolic Jacobians, common sub-expressions, printing) costs a
few tenths of a second per process; every job of the service runs in a fresh process, and so
does every CLI command. The generated sources depend only on the model's defining expressions
and on the code that prints them, so they are stored under a fingerprint of both:
``$SEMIDAE_CACHE_DIR`` (default ``~/.cache/semidae``), ``kernels/<fingerprint>.json``. A missing,
unreadable or corrupt entry is regenerated; an unwritable directory only costs the time.

The package ships a *seed* of this cache (:data:`SEED_DIR`, made by ``scripts/make_seed_cache.py``):
the entries the paper's setup (``semidae synth`` and ``semidae train`` of the built-in vehicle)
writes on a first run, under the very keys computed here. A miss in the user's cache whose key is
a seed entry copies that entry there instead of regenerating it, so a first run on a machine only
compiles the C source. A seed made by other code (or other SymPy, NumPy, SciPy, pydantic versions)
has other keys: it simply misses and everything is generated as before. ``SEMIDAE_SEED_CACHE=0``
ignores the seed.
"""

from __future__ import annotations

import hashlib
import json
import os
from functools import lru_cache
from pathlib import Path
from typing import Callable


#: code whose change must invalidate every stored kernel
_PRINTERS = ("kernels/codegen.py", "kernels/symbolic.py", "modules/laws.py", "flayer/native.py",
             "flayer/native_radau.c", "kernels/kernel_cache.py")  # relative to core/


#: the seed cache shipped with the package: ``<kind>/<key>.json`` (see the module's docstring)
SEED_DIR = Path(__file__).resolve().with_name("seed")


def cache_dir() -> Path:
    """Root of the cache (``$SEMIDAE_CACHE_DIR`` or ``~/.cache/semidae``)."""
    return Path(os.environ.get("SEMIDAE_CACHE_DIR") or Path.home() / ".cache" / "semidae")


def enabled() -> bool:
    """``SEMIDAE_KERNEL_CACHE=0`` turns the on-disk kernel cache off."""
    return os.environ.get("SEMIDAE_KERNEL_CACHE", "1") not in ("0", "false", "no", "off")


@lru_cache(maxsize=1)
def _sympy_version() -> str:
    """SymPy's release file (its version), read without importing SymPy or its metadata."""
    from importlib.util import find_spec

    spec = find_spec("sympy")
    release = Path(spec.origin).with_name("release.py") if spec and spec.origin else None
    if release is not None and release.is_file():
        return release.read_text()
    import sympy

    return sympy.__version__


@lru_cache(maxsize=None)
def code_version(*extra: str) -> str:
    """A digest of SymPy's version and of the code that prints kernels (:data:`_PRINTERS`), plus
    the ``extra`` files (relative to ``core/``) a cached result also depends on."""
    here = Path(__file__).resolve().parents[1]
    h = hashlib.sha256(_sympy_version().encode())
    for name in _PRINTERS + extra:
        h.update(name.encode() + b"\0")
        h.update((here / name).read_bytes())
    return h.hexdigest()


def fingerprint(*parts) -> str:
    """A hex digest of strings and SymPy objects (``srepr``) and of the code that prints kernels.

    Strings alone need no SymPy: a process that finds everything in the cache never imports it."""
    h = hashlib.sha256(code_version().encode())
    for p in parts:
        h.update(b"\0")
        if not isinstance(p, str):
            import sympy as sp

            p = sp.srepr(p)
        h.update(p.encode())
    return h.hexdigest()[:32]


def seed_enabled() -> bool:
    """``SEMIDAE_SEED_CACHE=0`` ignores the shipped seed (:data:`SEED_DIR`)."""
    return os.environ.get("SEMIDAE_SEED_CACHE", "1") not in ("0", "false", "no", "off")


def _read(path: Path) -> tuple[dict, bytes] | None:
    """An entry file's dict of strings and its bytes, or None (missing, unreadable, another layout)."""
    try:
        raw = path.read_bytes()
        data = json.loads(raw)
    except (OSError, ValueError):
        return None
    ok = isinstance(data, dict) and all(isinstance(v, str) for v in data.values())
    return (data, raw) if ok else None


def load(key: str, kind: str = "kernels") -> dict | None:
    """The stored entry (a dict of strings) of ``kind`` (a folder of the cache) or None; on a miss,
    the seed's entry of that key (:data:`SEED_DIR`), copied into the cache."""
    if not enabled():
        return None
    found = _read(cache_dir() / kind / f"{key}.json")
    if found is None and seed_enabled():
        found = _read(SEED_DIR / kind / f"{key}.json")
        if found is not None:
            _write(key, found[1], kind)
    return None if found is None else found[0]


def save(key: str, entry: dict, kind: str = "kernels") -> None:
    """Store an entry atomically; failures (read-only or full disk) are ignored."""
    if enabled():
        _write(key, json.dumps(entry).encode(), kind)


def _write(key: str, raw: bytes, kind: str) -> None:
    from semidae.core.common.files import atomic_write

    try:
        folder = cache_dir() / kind
        folder.mkdir(parents=True, exist_ok=True)
        atomic_write(folder / f"{key}.json", raw)
    except OSError:
        pass


def cached_json(key: str, kind: str, make: Callable[[], object]):
    """The JSON value stored under ``key`` in folder ``kind``; on a miss (or an unreadable entry)
    ``make()``, stored there and returned. For plain facts a warm process should not recompute
    with a heavy import (the CLI's option facts, the default description document)."""
    entry = load(key, kind)
    if entry is not None and "json" in entry:
        try:
            return json.loads(entry["json"])
        except ValueError:
            pass
    value = make()
    save(key, {"json": json.dumps(value)}, kind)
    return value
