"""Job kinds: what a job of each kind runs and how its parameters are checked at submit time.

The registry maps a kind name to a :class:`JobKind`. The core kinds (``simulate``, ``train``,
``reproduce``, ``diagnose``, ``synth``) come from :mod:`semidae.core.interfaces.tasks` when it is importable;
tests and diagnostics add their own with :func:`register_kind` (in-process) or the setting
``SEMIDAE_EXTRA_KINDS='{"sleep": "tests.support.fakes:sleep"}'`` (for a server in a subprocess).

``JobKind.run`` must be picklable (a module-level function or a ``functools.partial`` of
one): the local executor hands it to a spawned process and the Dask executor to a worker.
This module imports nothing heavy so that worker processes start quickly.
"""
from __future__ import annotations

import functools
import importlib
from dataclasses import dataclass
from typing import Any, Callable

from semidae.core.common.progress import Progress  # progress(fraction, message, event=None)

#: run(params, out_dir, progress) -> JSON-able result dict; files it declares go in result["files"]
Runner = Callable[[dict, str, Progress], dict]
#: validate(params) -> params with defaults filled; raises TaskInputError/ValueError naming the field
Validator = Callable[[dict], dict]

#: Core kinds whose output CSV files are registered as recordings when the job succeeds.
RECORDING_KINDS = frozenset({"synth"})


@dataclass(frozen=True)
class JobKind:
    """One kind of job."""

    name: str
    run: Runner
    validate: Validator | None = None
    registers_recordings: bool = False


def _core_run(kind: str, params: dict, out_dir: str, progress: Progress) -> dict:
    from semidae.core.interfaces import tasks

    return tasks.run_task(kind, params, out_dir, progress)


def _core_validate(kind: str, params: dict) -> dict:
    from semidae.core.interfaces import tasks

    return tasks.validate_params(kind, params)


def core_kinds() -> dict[str, JobKind]:
    """The kinds :mod:`semidae.core.interfaces.tasks` offers; empty when the core facade is not importable."""
    try:
        from semidae.core.interfaces import tasks
    except ImportError:
        return {}
    kinds = {}
    for name in getattr(tasks, "KINDS", ()):
        validate = functools.partial(_core_validate, name) if hasattr(tasks, "validate_params") else None
        kinds[name] = JobKind(
            name, functools.partial(_core_run, name), validate, registers_recordings=name in RECORDING_KINDS
        )
    return kinds


#: Kinds registered in this process (tests use this); they take precedence over core's.
EXTRA: dict[str, JobKind] = {}


def register_kind(name: str, run: Runner, validate: Validator | None = None,
                  registers_recordings: bool = False) -> JobKind:
    """Add (or replace) a job kind in this process."""
    kind = JobKind(name, run, validate, registers_recordings)
    EXTRA[name] = kind
    return kind


def unregister_kind(name: str) -> None:
    EXTRA.pop(name, None)


def load_target(spec: str) -> Any:
    """Import ``'package.module:attribute'``."""
    module, _, attr = spec.partition(":")
    if not module or not attr:
        raise ValueError(f"expected 'module:function', got {spec!r}")
    return getattr(importlib.import_module(module), attr)


def load_specs(specs: dict[str, str]) -> dict[str, JobKind]:
    """Kinds from settings (``{kind: 'module:function'}``); ValueError naming the bad entry."""
    kinds = {}
    for name, spec in specs.items():
        try:
            target = load_target(spec)
        except (ImportError, AttributeError, ValueError) as exc:
            raise ValueError(f"SEMIDAE_EXTRA_KINDS[{name!r}]: cannot load {spec!r}: {exc}") from None
        if not (isinstance(target, JobKind) or callable(target)):
            raise ValueError(f"SEMIDAE_EXTRA_KINDS[{name!r}]: {spec!r} is not a function")
        kinds[name] = target if isinstance(target, JobKind) else JobKind(name, target)
    return kinds
