"""The one progress protocol every long-running call takes.

``progress(fraction, message, event=None)``: ``fraction`` of the whole call done, in [0, 1],
never decreasing; ``message`` a short line for a person; ``event`` an optional JSON-able dict
for machines (``{"type": "loss", "iteration": k, "train": ..., "validation": ...}`` from a
training iteration). The service turns it into job progress and server-sent events, the CLI
into a progress bar. A callee that runs a part of its caller's work reports through
:func:`scaled`, so the fractions stay those of the whole.
"""

from __future__ import annotations

from typing import Optional, Protocol


class Progress(Protocol):
    def __call__(self, fraction: float, message: str, event: Optional[dict] = None) -> None: ...


def silent(fraction: float, message: str, event: Optional[dict] = None) -> None:
    """A progress callback that reports nothing."""


def scaled(progress: Optional[Progress], start: float, end: float) -> Progress:
    """``progress`` of a sub-task mapped onto ``[start, end]`` of the caller's (silent for None)."""
    if progress is None:
        return silent
    span = end - start

    def report(fraction: float, message: str, event: Optional[dict] = None) -> None:
        progress(start + span * min(max(float(fraction), 0.0), 1.0), message, event)

    return report
