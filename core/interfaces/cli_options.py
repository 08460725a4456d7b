"""CLI options taken from the job parameter models, without pydantic in a warm process.

The CLI's option defaults, choices, bounds and help come from the pydantic models of
:mod:`semidae.core.interfaces.job_params` (one source for the service and the CLI). Importing
pydantic and those models costs a command 0.15-0.4 s, although the parser only needs a few plain
facts per field. :func:`field_specs` keeps those facts — default, meaning, kind, choices and
bounds — as JSON in the cache (:mod:`semidae.core.kernels.kernel_cache`, folder ``cli``) under a
digest of ``job_params.py``, so a later process builds the same parser from plain data; any edit
of the models is a miss, read afresh from them.
"""

from __future__ import annotations

import argparse
import math
from functools import lru_cache

#: code the field facts are read from (relative to ``core/``)
_CODE = ("interfaces/job_params.py", "interfaces/cli_options.py")


@lru_cache(maxsize=None)
def field_specs(model: str) -> dict[str, dict]:
    """Plain facts of every optional field of ``job_params.<model>``: ``default``, ``description``,
    ``kind`` ("bool", "choices", "int", "float" or "value"), ``choices``, ``low`` and ``high``
    (inclusive bounds or None). From the cache when the models' code is unchanged."""
    from semidae.core.kernels import kernel_cache

    def read() -> dict:
        from semidae.core.interfaces import job_params

        return job_params.field_specs(getattr(job_params, model))

    key = kernel_cache.fingerprint("cli-options", kernel_cache.code_version(*_CODE), model)
    return kernel_cache.cached_json(key, "cli", read)


def add_option(parser: argparse.ArgumentParser, model: str, name: str, *flags: str, help: str | None = None,
               **kwargs) -> argparse.Action:
    """Add ``--name`` (or ``flags``) with the default, bounds, choices and meaning of field
    ``name`` of ``job_params.<model>`` (see :func:`add_field_option`)."""
    return add_field_option(parser, field_specs(model)[name], name, *flags, help=help, **kwargs)


def add_field_option(parser: argparse.ArgumentParser, spec: dict, name: str, *flags: str, help: str | None = None,
                     **kwargs) -> argparse.Action:
    """Add ``--name`` (or ``flags``) for a field given by its facts (:func:`field_specs`).

    ``help`` replaces the field's description; other keyword arguments go to ``add_argument``.
    The parser's default is the ``spec["default"]`` object itself (callers may test ``is``).
    """
    flags = flags or (f"--{name.replace('_', '-')}",)
    text = help or spec["description"]
    if spec["kind"] == "bool":
        return parser.add_argument(*flags, action="store_true", help=text, **kwargs)
    if spec["kind"] == "choices":
        kwargs.setdefault("choices", list(spec["choices"]))
    elif spec["kind"] in ("int", "float"):
        kwargs.setdefault("type", _bounded(spec, flags[0]))
    default = spec["default"]
    shown = " ".join(default) if isinstance(default, list) else default
    return parser.add_argument(*flags, default=default, help=f"{text} (default {shown})", **kwargs)


def _bounded(spec: dict, flag: str):
    """An argparse ``type`` that applies the field's type and bounds, naming the option."""
    base = int if spec["kind"] == "int" else float
    low, high = spec["low"], spec["high"]

    def parse(text: str):
        try:
            v = base(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{flag} must be {'an integer' if base is int else 'a number'}, got {text!r}") from None
        if base is float and not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"{flag} must be finite, got {text}")
        if (low is not None and v < low) or (high is not None and v > high):
            span = f"{low if low is not None else '-inf'}..{high if high is not None else 'inf'}"
            raise argparse.ArgumentTypeError(f"{flag} must be in {span}, got {text}")
        return v
    return parse
