"""A module imported on first use: ``sp = lazy_module("sympy")`` binds a name whose first
attribute access imports the module (a real ``import``, so ``python -X importtime`` still shows
it). SymPy costs 0.3-0.5 s to import; a process that takes a model and its kernels from the cache
(:mod:`semidae.core.kernels.stored`) never touches it.
"""

from __future__ import annotations

import importlib


class _LazyModule:
    """Stands for a module until an attribute is asked for; then it is the module's attribute."""

    __slots__ = ("_name",)

    def __init__(self, name: str) -> None:
        self._name = name

    def __getattr__(self, attr: str):
        return getattr(importlib.import_module(self._name), attr)

    def __repr__(self) -> str:
        return f"<lazy module {self._name!r}>"


def lazy_module(name: str) -> _LazyModule:
    """A stand-in for ``import name`` that imports on first attribute access."""
    return _LazyModule(name)
