"""Generate batched NumPy kernels from SymPy expressions.

A kernel is straight-line NumPy code produced from a set of symbolic outputs after common
sub-expression elimination (``sympy.cse``). Every argument is a 2-D array of shape (M, k) whose
columns are bound to symbols (or a 1-D array of constants shared by all M points); every output
is an array of shape (M, *shape) of which only the structurally non-zero entries are written.
This keeps the hot path free of Python loops over points and of dense symbolic zeros.

The generated source is kept on the kernel (``kernel.source``) so a failing model can be read.
"""

from __future__ import annotations

import hashlib
import itertools
from dataclasses import dataclass
from functools import lru_cache
from typing import Callable, Sequence

import numpy as np

from semidae.core.common.lazy import lazy_module

sp = lazy_module("sympy")


@dataclass(frozen=True)
class KernelArg:
    """One argument: ``symbols[k]`` is bound to column k (``per_point``) or entry k (constants)."""

    name: str
    symbols: tuple[sp.Symbol, ...]
    per_point: bool = True


@dataclass(frozen=True)
class KernelOutput:
    """One output array of shape (M, *shape); ``entries`` maps index tuples to expressions."""

    name: str
    shape: tuple[int, ...]
    entries: tuple[tuple[tuple[int, ...], sp.Expr], ...]


@lru_cache(maxsize=1)
def _printer_class() -> type:
    """The NumPy printer class, defined on first use: ``sympy.printing.numpy`` pulls in SymPy's
    tensor and array-expression packages (~0.2 s of import), which a process that only loads
    kernels from the cache never needs."""
    from sympy.printing.numpy import NumPyPrinter

    class _Printer(NumPyPrinter):
        """NumPy printer using the module alias ``np`` and fast ``np.sign``-free Abs."""

        def __init__(self) -> None:
            super().__init__({"fully_qualified_modules": True, "inline": True, "allow_unknown_functions": False})

        def _print_Pow(self, expr: sp.Pow, rational: bool = False) -> str:  # noqa: D401
            base, exp = expr.as_base_exp()
            if exp == 2:
                b = self._print(base)
                return f"(({b})*({b}))"
            if exp == -1:
                return f"(1.0/({self._print(base)}))"
            if exp == -2:
                b = self._print(base)
                return f"(1.0/(({b})*({b})))"
            if exp == sp.Rational(1, 2):
                return f"numpy.sqrt({self._print(base)})"
            return super()._print_Pow(expr, rational=rational)

        def _print_And(self, expr) -> str:
            return self._nested("numpy.logical_and", expr.args)

        def _print_Or(self, expr) -> str:
            return self._nested("numpy.logical_or", expr.args)

        def _nested(self, fn: str, args) -> str:
            # binary calls broadcast a scalar condition (one on constants only) against a per-point
            # one; SymPy's ``logical_and.reduce((a, b))`` needs them of one shape
            out = self._print(args[0])
            for a in args[1:]:
                out = f"{fn}({out}, {self._print(a)})"
            return out

    return _Printer


_CACHE: dict[str, Callable] = {}


def _matrix_entries(matrix: sp.Matrix) -> tuple[tuple[tuple[int, ...], sp.Expr], ...]:
    out = []
    for idx in itertools.product(*(range(d) for d in matrix.shape)):
        e = matrix[idx]
        if e != 0:
            out.append((idx, e))
    return tuple(out)


def output(name: str, exprs: sp.Matrix | Sequence, matrix: bool = False) -> KernelOutput:
    """Make a :class:`KernelOutput`: a vector (M, k) from a list or column, or with
    ``matrix=True`` a 2-D output (M, rows, cols) even when a dimension is 1 or 0."""
    m = exprs if isinstance(exprs, sp.MatrixBase) else sp.Matrix(list(exprs))
    if not matrix and (m.shape[1] == 1 or m.shape == (0, 0)):
        entries = tuple(((i,), e) for (i, _), e in _matrix_entries(m))
        return KernelOutput(name, (m.shape[0] if m.shape[1] == 1 else 0,), entries)
    return KernelOutput(name, tuple(m.shape), _matrix_entries(m))


_REDUCED: dict[tuple, tuple] = {}


def _reduce(args: Sequence[KernelArg], outputs: Sequence[KernelOutput]):
    """Safe argument symbols, then CSE of every output entry: (safe map, replacements, reduced).

    Memoised: the NumPy and the C kernels of a model share one CSE (the costly part).
    """
    key = (tuple(args), tuple(outputs))
    if key not in _REDUCED:
        _REDUCED[key] = _reduce_uncached(args, outputs)
    return _REDUCED[key]


def _reduce_uncached(args: Sequence[KernelArg], outputs: Sequence[KernelOutput]):
    # Bind every argument symbol to a safe identifier (model names such as ``lambda`` are not).
    safe = {s: sp.Symbol(f"_a{i}_{k}") for i, a in enumerate(args) for k, s in enumerate(a.symbols)}
    flat_exprs = [sp.sympify(e).xreplace(safe) for o in outputs for _, e in o.entries]
    replacements, reduced = sp.cse(flat_exprs, symbols=sp.numbered_symbols("_x"), optimizations="basic")
    return safe, replacements, reduced


def build_kernel(args: Sequence[KernelArg], outputs: Sequence[KernelOutput], name: str = "kernel") -> Callable:
    """Compile a batched kernel ``fn(*arrays) -> tuple of arrays``.

    Parameters
    ----------
    args : sequence of KernelArg
        Per-point arguments are arrays of shape (M, len(symbols)); constant arguments are
        arrays of shape (len(symbols),). The first per-point argument fixes M.
    outputs : sequence of KernelOutput
        Each becomes an array of shape (M, *shape), zero where the entry is structurally zero.

    Returns
    -------
    callable
        The compiled kernel; ``kernel.source`` holds the generated Python source.
    """
    return kernel_from_source(kernel_source(args, outputs, name), name)


def kernel_source(args: Sequence[KernelArg], outputs: Sequence[KernelOutput], name: str = "kernel") -> str:
    """The Python source of :func:`build_kernel`'s kernel."""
    safe, replacements, reduced = _reduce(args, outputs)
    printer = _printer_class()()
    lines = [f"def {name}({', '.join(a.name for a in args)}):"]
    first_point = next((a for a in args if a.per_point), None)
    if first_point is None:
        raise ValueError("a kernel needs at least one per-point argument")
    lines.append(f"    M = {first_point.name}.shape[0]")
    for a in args:
        if a.per_point:
            lines.append(f"    {a.name}T = {a.name}.T")
        for k, s in enumerate(a.symbols):
            ref = f"{a.name}T[{k}]" if a.per_point else f"{a.name}[{k}]"
            lines.append(f"    {printer.doprint(safe[s])} = {ref}")
    for sym, e in replacements:
        lines.append(f"    {printer.doprint(sym)} = {printer.doprint(e)}")
    pos = 0
    for o in outputs:
        lines.append(f"    {o.name} = numpy.zeros((M,) + {o.shape!r})")
        for idx, _ in o.entries:
            lines.append(f"    {o.name}[:, {', '.join(map(str, idx))}] = {printer.doprint(reduced[pos])}")
            pos += 1
    lines.append(f"    return ({', '.join(o.name for o in outputs)}{',' if len(outputs) == 1 else ''})")
    return "\n".join(lines) + "\n"


def kernel_from_source(source: str, name: str) -> Callable:
    """Compile a kernel from its generated source (see :func:`kernel_source`)."""
    key = hashlib.sha256(source.encode()).hexdigest()
    if key in _CACHE:
        return _CACHE[key]
    namespace: dict = {"numpy": np}
    code = compile(source, f"<semidae kernel {name} {key[:8]}>", "exec")
    exec(code, namespace)  # noqa: S102 - source generated here from SymPy (or cached by us), never user text
    fn = namespace[name]
    fn.source = source  # type: ignore[attr-defined]
    _CACHE[key] = fn
    return fn


def kernel_output(kernel: Callable, output: str) -> Callable:
    """``kernel`` (compiled by :func:`kernel_from_source`) reduced to its one output ``output``:
    the same statements in the same order, less those that output does not need, so it computes
    the same operations on the same values and returns the same bits, at a fraction of the cost
    when the other outputs are large (the residual G alone of a kernel that also gives f)."""
    import ast

    tree = ast.parse(kernel.source)
    fn = tree.body[0]
    *body, ret = fn.body
    needed, kept = {output}, []
    for stmt in reversed(body):
        target = stmt.targets[0]
        base = target.value if isinstance(target, ast.Subscript) else target
        if base.id in needed:
            kept.append(stmt)
            needed |= {n.id for n in ast.walk(stmt.value) if isinstance(n, ast.Name)}
            if isinstance(target, ast.Subscript):
                needed |= {n.id for n in ast.walk(target.slice) if isinstance(n, ast.Name)}
    name = f"{fn.name}_{output}"
    fn.name, fn.body = name, kept[::-1] + [ast.Return(ast.Name(output, ast.Load()))]
    return kernel_from_source(ast.unparse(ast.fix_missing_locations(tree)) + "\n", name)


@lru_cache(maxsize=1)
def _c_printer_class() -> type:
    """The C99 printer class, defined on first use (see :func:`_printer_class`)."""
    from sympy.printing.c import C99CodePrinter

    class _CPrinter(C99CodePrinter):
        """C99 printer with multiplications for small integer powers (``pow`` is slow)."""

        def _print_Pow(self, expr: sp.Pow) -> str:
            base, exp = expr.as_base_exp()
            if exp.is_Integer and 2 <= int(exp) <= 4:
                b = self._print(base)
                return "(" + "*".join([f"({b})"] * int(exp)) + ")"
            if exp.is_Integer and -4 <= int(exp) <= -1:
                b = self._print(base)
                return "(1.0/(" + "*".join([f"({b})"] * -int(exp)) + "))"
            if exp == sp.Rational(1, 2):
                return f"sqrt({self._print(base)})"
            if exp == sp.Rational(-1, 2):
                return f"(1.0/sqrt({self._print(base)}))"
            return super()._print_Pow(expr)

    return _CPrinter


def c_kernel_source(args: Sequence[KernelArg], outputs: Sequence[KernelOutput], name: str) -> str:
    """C source of a one-point kernel ``static void name(const double *arg..., double *out...)``.

    The C twin of :func:`build_kernel` for the compiled F-layer (:mod:`semidae.core.flayer.native`): every
    argument is a pointer to its values at one point (constants likewise); every output is a
    dense row-major array of ``prod(shape)`` doubles, zeroed, then its non-zero entries written.
    """
    safe, replacements, reduced = _reduce(args, outputs)
    printer = _c_printer_class()()
    params = [f"const double *restrict {a.name}" for a in args]
    params += [f"double *restrict {o.name}" for o in outputs]
    lines = [f"static void {name}({', '.join(params)})", "{"]
    for a in args:
        for k, s in enumerate(a.symbols):
            lines.append(f"    const double {printer.doprint(safe[s])} = {a.name}[{k}];")
    for sym, e in replacements:
        lines.append(f"    const double {printer.doprint(sym)} = {printer.doprint(e)};")
    pos = 0
    for o in outputs:
        size = int(np.prod(o.shape)) if o.shape else 1
        if size:
            lines.append(f"    memset({o.name}, 0, {size} * sizeof(double));")
        strides = [int(np.prod(o.shape[i + 1:])) for i in range(len(o.shape))]
        for idx, _ in o.entries:
            flat = sum(i * st for i, st in zip(idx, strides))
            lines.append(f"    {o.name}[{flat}] = {printer.doprint(reduced[pos])};")
            pos += 1
    lines.append("}")
    return "\n".join(lines) + "\n"
