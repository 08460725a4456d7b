"""The expression grammar of model files: text parsed into SymPy, never evaluated as Python.

An expression in a model file (``"-k1*sqrt(x1) + k4*u"``) is parsed by :func:`ast.parse` in
``eval`` mode and then *walked*: every node type is on a whitelist and is turned into a SymPy
object by construction. Nothing is ever passed to ``eval``, ``sympify`` or ``parse_expr``
(those evaluate Python), so a model file uploaded to the service cannot run code.

Allowed:

- numbers (decimal literals; integers stay exact, others become floats), names declared in the
  file (plus ``t`` for time and ``pi``);
- ``+ - * / **`` and unary ``-``/``+``; parentheses;
- calls to :data:`FUNCTIONS` (``sqrt exp log sin cos tan asin acos atan atan2 sinh cosh tanh
  abs min max sign clip softclip where``), positional arguments only;
- comparisons ``< <= > >=`` (also chained) and ``and``/``or``/``not`` only inside the condition
  of ``where(cond, a, b)``.

Bounds keep a hostile file from exhausting the parser: :data:`MAX_LENGTH` characters,
:data:`MAX_DEPTH` nested nodes, a literal exponent of magnitude at most :data:`MAX_EXPONENT`,
number literals of at most :data:`MAX_DIGITS` digits. Every refusal is an
:class:`ExpressionError` carrying the line and column in the expression (1-based), which the
model-file loader shifts to the line and column in the file.
"""

from __future__ import annotations

import ast
import difflib
from typing import Callable, Mapping

import sympy as sp

from semidae.core.kernels.expression_names import (BUILTIN_CONSTANT_NAMES, FUNCTION_NAMES,  # noqa: F401
                                                 RESERVED)

#: longest expression accepted (characters)
MAX_LENGTH = 4000
#: deepest nesting of syntax nodes accepted
MAX_DEPTH = 60
#: largest magnitude of a literal exponent (``x**100``); larger ones blow up symbolic work
MAX_EXPONENT = 100
#: longest number literal (digits), so ``10**...`` style constant blow-ups cannot start
MAX_DIGITS = 40


class ExpressionError(ValueError):
    """A refused expression; ``line`` and ``column`` (1-based) point into the expression text."""

    def __init__(self, message: str, line: int = 1, column: int = 1):
        super().__init__(message)
        self.message = message
        self.line = line
        self.column = column

    def __str__(self) -> str:
        return f"line {self.line}, column {self.column}: {self.message}"


def _piecewise_min(a: sp.Expr, b: sp.Expr) -> sp.Expr:
    return sp.Piecewise((a, a <= b), (b, True))


def _piecewise_max(a: sp.Expr, b: sp.Expr) -> sp.Expr:
    return sp.Piecewise((a, a >= b), (b, True))


def _sign(x: sp.Expr) -> sp.Expr:
    # a Piecewise, not sympy.sign: its derivative is 0, not a DiracDelta no printer can write
    return sp.Piecewise((sp.Integer(1), x > 0), (sp.Integer(-1), x < 0), (sp.Integer(0), True))


def _clip(x: sp.Expr, lo: sp.Expr, hi: sp.Expr) -> sp.Expr:
    return sp.Piecewise((lo, x <= lo), (hi, x >= hi), (x, True))


def _softclip(x: sp.Expr, lo: sp.Expr, hi: sp.Expr) -> sp.Expr:
    """Smooth saturation m + h tanh((x − m)/h), m = (lo+hi)/2, h = (hi−lo)/2: slope 1 at m, limits lo, hi."""
    m = (lo + hi) / 2
    h = (hi - lo) / 2
    return m + h * sp.tanh((x - m) / h)


#: name -> (number of arguments, builder); the whole table of callable functions
FUNCTIONS: dict[str, tuple[int, Callable[..., sp.Expr]]] = {
    "sqrt": (1, sp.sqrt), "exp": (1, sp.exp), "log": (1, sp.log),
    "sin": (1, sp.sin), "cos": (1, sp.cos), "tan": (1, sp.tan),
    "asin": (1, sp.asin), "acos": (1, sp.acos), "atan": (1, sp.atan), "atan2": (2, sp.atan2),
    "sinh": (1, sp.sinh), "cosh": (1, sp.cosh), "tanh": (1, sp.tanh),
    "abs": (1, sp.Abs), "min": (2, _piecewise_min), "max": (2, _piecewise_max), "sign": (1, _sign),
    "clip": (3, _clip), "softclip": (3, _softclip),
    "where": (3, lambda c, a, b: sp.Piecewise((a, c), (b, True))),
}
#: names every expression may use besides the file's own
BUILTIN_NAMES = {"pi": sp.pi}
if tuple(FUNCTIONS) != FUNCTION_NAMES or tuple(BUILTIN_NAMES) != BUILTIN_CONSTANT_NAMES:
    raise ImportError("expressions.FUNCTIONS / BUILTIN_NAMES and expression_names disagree")  # one table of names

_BINARY = {
    ast.Add: lambda a, b: a + b, ast.Sub: lambda a, b: a - b, ast.Mult: lambda a, b: a * b,
    ast.Div: lambda a, b: a / b, ast.Pow: lambda a, b: a ** b,
}
_COMPARE = {ast.Lt: sp.StrictLessThan, ast.LtE: sp.LessThan, ast.Gt: sp.StrictGreaterThan, ast.GtE: sp.GreaterThan}
_WHAT = {
    ast.Attribute: "attribute access", ast.Subscript: "subscripts", ast.Lambda: "lambda",
    ast.Call: "this call", ast.Starred: "starred arguments", ast.List: "lists", ast.Tuple: "tuples",
    ast.Dict: "dicts", ast.Set: "sets", ast.IfExp: "'a if c else b' (use where(c, a, b))",
    ast.NamedExpr: "assignment", ast.ListComp: "comprehensions", ast.GeneratorExp: "comprehensions",
    ast.JoinedStr: "strings", ast.FormattedValue: "strings", ast.Await: "await",
}


def parse_expression(text: str, names: Mapping[str, sp.Expr]) -> sp.Expr:
    """Parse ``text`` into a SymPy expression over ``names`` (and ``t``, ``pi`` if given/builtin).

    Parameters
    ----------
    text : str
        The expression as written in the file.
    names : mapping name -> sympy expression
        What each declared name stands for (a symbol, or an expression such as a law).

    Raises
    ------
    ExpressionError
        Naming the line and column within ``text`` and what is not allowed.
    """
    if not isinstance(text, str):
        raise ExpressionError(f"an expression must be a string, not {type(text).__name__}")
    if len(text) > MAX_LENGTH:
        raise ExpressionError(f"expression longer than {MAX_LENGTH} characters ({len(text)})")
    if not text.strip():
        raise ExpressionError("empty expression")
    try:
        # in parentheses, so an expression may span lines; columns on line 1 shift back by one
        tree = ast.parse("(" + text + "\n)", mode="eval")
    except SyntaxError as exc:
        line = exc.lineno or 1
        raise ExpressionError(f"not an expression: {exc.msg}", line,
                              max(1, (exc.offset or 1) - (line == 1))) from None
    except (ValueError, RecursionError, MemoryError) as exc:
        raise ExpressionError(f"not an expression: {exc}") from None
    return _without_ite(_Walker(names).visit(tree.body, 0, False))


def _without_ite(expr: sp.Expr) -> sp.Expr:
    """``expr`` with every boolean ITE(c, a, b) written as (c ∧ a) ∨ (¬c ∧ b).

    SymPy turns a comparison of a Piecewise (``min(min(x, 10), y_max)``, ``where(max(x, 0) > 1, …)``)
    into an ITE condition, which no array printer can write; the And/Or form is the same
    boolean and prints everywhere."""
    from sympy.logic.boolalg import ITE

    if not expr.has(ITE):
        return expr
    return expr.replace(lambda e: isinstance(e, ITE),
                        lambda e: sp.Or(sp.And(e.args[0], e.args[1]), sp.And(sp.Not(e.args[0]), e.args[2])))



def closest_name_hint(name: str, declared) -> str:
    """`` (did you mean 'CL'?)`` for an unknown name: a declared name equal to it but for letter
    case, else the closest by :func:`difflib.get_close_matches`; ``""`` when none is close.
    (A blind check's ``Cl/V1*A1`` for the clearance ``CL`` got only the list of declared names.)"""
    same = [n for n in declared if n.lower() == name.lower()]
    close = same or difflib.get_close_matches(name, list(declared), n=1, cutoff=0.75)
    return f" (did you mean {close[0]!r}?)" if close else ""

class _Walker:
    def __init__(self, names: Mapping[str, sp.Expr]):
        self.names = {**BUILTIN_NAMES, **names}

    def fail(self, node: ast.AST, message: str):
        line = getattr(node, "lineno", 1)
        raise ExpressionError(message, line, getattr(node, "col_offset", 0) + (0 if line == 1 else 1))

    def visit(self, node: ast.AST, depth: int, condition: bool):
        if depth > MAX_DEPTH:
            self.fail(node, f"expression nested deeper than {MAX_DEPTH} levels")
        d = depth + 1
        if isinstance(node, ast.Constant):
            return self.number(node)
        if isinstance(node, ast.Name):
            if node.id not in self.names:
                known = ", ".join(sorted(n for n in self.names if n != "pi")) or "none"
                self.fail(node, f"unknown name {node.id!r}{closest_name_hint(node.id, self.names)}; "
                                f"declared names: {known}")
            return self.names[node.id]
        if isinstance(node, ast.UnaryOp):
            if isinstance(node.op, ast.USub):
                return -self.visit(node.operand, d, False)
            if isinstance(node.op, ast.UAdd):
                return self.visit(node.operand, d, False)
            if isinstance(node.op, ast.Not) and condition:
                return sp.Not(self.visit(node.operand, d, True))
            self.fail(node, f"operator {type(node.op).__name__} is not allowed here")
        if isinstance(node, ast.BinOp):
            op = _BINARY.get(type(node.op))
            if op is None:
                self.fail(node, f"operator {type(node.op).__name__} is not allowed (use + - * / **)")
            left = self.visit(node.left, d, False)
            right = self.visit(node.right, d, False)
            if isinstance(node.op, ast.Pow) and right.is_Number and abs(right) > MAX_EXPONENT:
                self.fail(node.right, f"exponent {right} is larger than {MAX_EXPONENT} in magnitude")
            return op(left, right)
        if isinstance(node, ast.Call):
            return self.call(node, d)
        if isinstance(node, ast.Compare):
            if not condition:
                self.fail(node, "comparisons are allowed only in the condition of where(cond, a, b)")
            parts = [self.visit(node.left, d, False)] + [self.visit(c, d, False) for c in node.comparators]
            rels = []
            for k, op in enumerate(node.ops):
                rel = _COMPARE.get(type(op))
                if rel is None:
                    self.fail(node, f"comparison {type(op).__name__} is not allowed (use < <= > >=)")
                rels.append(rel(parts[k], parts[k + 1]))
            return sp.And(*rels) if len(rels) > 1 else rels[0]
        if isinstance(node, ast.BoolOp):
            if not condition:
                self.fail(node, "'and'/'or' are allowed only in the condition of where(cond, a, b)")
            args = [self.visit(v, d, True) for v in node.values]
            return sp.And(*args) if isinstance(node.op, ast.And) else sp.Or(*args)
        what = _WHAT.get(type(node), type(node).__name__)
        self.fail(node, f"{what} not allowed in an expression")

    def number(self, node: ast.Constant):
        v = node.value
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            self.fail(node, f"only numbers are allowed as literals, not {type(v).__name__} {v!r}")
        if isinstance(v, int):
            if abs(v) >= 10**MAX_DIGITS:
                self.fail(node, f"number literal longer than {MAX_DIGITS} digits")
            return sp.Integer(v)
        if v != v or v in (float("inf"), float("-inf")):
            self.fail(node, "number literal is not finite")
        return sp.Float(v)

    def call(self, node: ast.Call, depth: int):
        if not isinstance(node.func, ast.Name):
            what = "attribute access" if isinstance(node.func, ast.Attribute) else "calling an expression"
            self.fail(node.func, f"{what} not allowed; call one of: {', '.join(sorted(FUNCTIONS))}")
        name = node.func.id
        if name not in FUNCTIONS:
            self.fail(node.func, f"unknown function {name!r}; allowed: {', '.join(sorted(FUNCTIONS))}")
        if node.keywords:
            self.fail(node.keywords[0].value, f"{name}() takes positional arguments only")
        n_args, build = FUNCTIONS[name]
        if len(node.args) != n_args:
            self.fail(node, f"{name}() takes {n_args} argument(s), got {len(node.args)}")
        args = [self.visit(a, depth, name == "where" and k == 0) for k, a in enumerate(node.args)]
        if name == "where" and not isinstance(args[0], (sp.logic.boolalg.BooleanFunction, sp.core.relational.Relational)):
            self.fail(node.args[0], "the first argument of where() must be a comparison such as x > 0")
        return build(*args)
