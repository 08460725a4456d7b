"""Compiling the compiled F-layer's C source into a shared library, and starting that early.

:mod:`semidae.core.flayer.native` generates a model's C source and loads its library from
``$SEMIDAE_CACHE_DIR/native/semidae_<digest>.so``, the digest being one of the source, the compiler
and its flags (:func:`library_path`). This module runs the compiler (:func:`compile_library`) and
imports nothing but the standard library and the kernel cache, so that the CLI can call
:func:`start_from_seed` before NumPy is imported.

The first ``semidae train`` on a machine waits for gcc (~0.4 s of CPU at ``-O1``) before its first
simulation, while the interpreter's start, the imports and reading the recordings (~0.2-0.3 s) left
the second core idle. When the shipped seed cache (:data:`semidae.core.kernels.kernel_cache.SEED_DIR`)
holds the paper model's C source and was printed by the current code (its manifest's ``code`` is
:func:`kernel_cache.code_version`), :func:`start_from_seed` starts gcc on that source at once, as a
separate process; :func:`finish_early` (called by :func:`native.library` when the library is not in
the cache) waits for it and moves its library into place. The library is the one an ordinary
compile of the same text with the same flags makes, so no result changes; a model whose source is
another compiles as before, and an early compile nobody asked for is stopped at exit (or installed,
when it has finished).
"""

from __future__ import annotations

import atexit
import hashlib
import json
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

from semidae.core.kernels import kernel_cache

DEFAULT_CFLAGS = "-O1"
_WHICH: dict[str, str | None] = {}
_DIGESTS: dict[tuple, str] = {}
#: early compiles not yet finished: library path -> (process, its temporary folder, its output file)
_EARLY: dict[Path, tuple[subprocess.Popen, Path, Path]] = {}


class CompileError(Exception):
    """The C compiler failed on a source (its command and the end of its messages)."""


def compiler() -> str | None:
    """The C compiler's path (``$CC``, default ``cc``) or None."""
    cc = os.environ.get("CC", "cc")
    if cc not in _WHICH:
        _WHICH[cc] = shutil.which(cc)
    return _WHICH[cc]


def cflags() -> str:
    """The compiler flags: ``$SEMIDAE_CFLAGS`` or :data:`DEFAULT_CFLAGS`."""
    return os.environ.get("SEMIDAE_CFLAGS", DEFAULT_CFLAGS)


def native_enabled() -> bool:
    """Whether the compiled path may be used: ``SEMIDAE_NATIVE=0`` turns it off."""
    return os.environ.get("SEMIDAE_NATIVE", "1") not in ("0", "false", "no", "off")


def cache_dir() -> Path:
    return kernel_cache.cache_dir() / "native"


def library_path(src: str, cc: str, flags: str) -> Path:
    """Where the library of ``src`` compiled by ``cc`` with ``flags`` is kept in the cache."""
    # keyed by the text itself (its hash is cached on the string): an id() is reused once freed
    if (src, cc, flags) not in _DIGESTS:
        _DIGESTS[(src, cc, flags)] = hashlib.sha256((src + cc + flags).encode()).hexdigest()[:24]
    return cache_dir() / f"semidae_{_DIGESTS[(src, cc, flags)]}.so"


def _command(cc: str, flags: str, c_file: Path, out: Path) -> list[str]:
    return [cc, *flags.split(), "-shared", "-fPIC", "-std=c99", "-o", str(out), str(c_file), "-lm"]


def _start(src: str, target: Path, cc: str, flags: str) -> tuple[subprocess.Popen, Path, Path]:
    """Start the compiler on ``src`` in a temporary folder beside ``target``: (process, folder, output)."""
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=target.parent, prefix=".build-"))
    c_file, out = tmp / "model.c", tmp / target.name
    c_file.write_text(src)
    cmd = _command(cc, flags, c_file, out)
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    proc.args = cmd
    return proc, tmp, out


def _finish(proc: subprocess.Popen, tmp: Path, out: Path, target: Path) -> str | None:
    """Wait for a started compile and move its library to ``target`` (atomic: concurrent processes
    see a whole library or none); None, or the compiler's failure message."""
    try:
        _, stderr = proc.communicate()
        if proc.returncode != 0:
            return f"C compiler failed ({' '.join(proc.args)}): {stderr[-2000:]}"
        os.replace(out, target)
        return None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def compile_library(src: str, target: Path, cc: str, flags: str) -> None:
    """Compile ``src`` into the shared library ``target``; :class:`CompileError` when the compiler
    fails, OSError when ``target``'s folder cannot be written."""
    failure = _finish(*_start(src, target, cc, flags), target)
    if failure is not None:
        raise CompileError(failure)


def finish_early(target: Path) -> bool:
    """Whether an early compile of ``target`` (:func:`start_from_seed`) was running and has now put
    the library there (False: none was started, or it failed; the caller compiles)."""
    pending = _EARLY.pop(target, None)
    if pending is None:
        return False
    try:
        return _finish(*pending, target) is None and target.exists()
    except OSError:
        return False


def _seed_sources() -> list[str]:
    """The C sources of the shipped seed when the current code printed them, else none."""
    try:
        manifest = json.loads((kernel_cache.SEED_DIR / "manifest.json").read_text())
        if manifest.get("code") != kernel_cache.code_version():
            return []
        return [json.loads((kernel_cache.SEED_DIR / rel).read_text())["source"] for rel in manifest.get("native", [])]
    except (OSError, ValueError, KeyError, TypeError):
        return []


def start_from_seed() -> int:
    """Start compiling, in separate processes, the seed's C sources whose libraries are not in the
    cache (nothing when the compiled path, the kernel cache or the seed is off, without a compiler,
    or when the seed was printed by other code); the number started."""
    cc = compiler()
    if cc is None or not (native_enabled() and kernel_cache.enabled() and kernel_cache.seed_enabled()):
        return 0
    flags = cflags()
    started = 0
    for src in _seed_sources():
        target = library_path(src, cc, flags)
        if target in _EARLY or target.exists():
            continue
        try:
            _EARLY[target] = _start(src, target, cc, flags)
        except OSError:  # unwritable cache or no process: the ordinary compile later reports it
            continue
        started += 1
    return started


@atexit.register
def _settle_early() -> None:
    """At exit: install the early compiles that finished, stop the ones still running."""
    for target, (proc, tmp, out) in list(_EARLY.items()):
        _EARLY.pop(target, None)
        if proc.poll() is None:
            proc.kill()
        try:
            _finish(proc, tmp, out, target)
        except OSError:
            pass
