"""Slot modules: what fills a named slot of a model (a coefficient law, a neural module, or both).

A *slot* is a function symbol inside the physics, such as the lift coefficient C_L(α). The
model asks the module in the slot for its value and its derivatives with respect to the slot's
inputs and to the module's own parameters; the chain rule joins them to the physics.

Modules here:

- :class:`ExpressionLaw` — a closed-form law with named physical parameters (the nominal
  C_L and C_D laws of docs/vehicle.md, the exponential atmosphere, the paper's failure law);
- :class:`NeuralModule` — an MLP (``semidae.core.modules.mlp.MLP``) in the slot, replacing the law;
- :class:`CorrectedLaw` — a law plus an additive MLP correction (only the MLP is trained),
  faded out beyond the input range its training data visited (:func:`fade_window`);
- :class:`FormulaLaw` — a formula written in the model-file grammar (:mod:`semidae.core.kernels.expressions`)
  with named parameters, optionally added to a frozen law (what a neural correction becomes once
  :mod:`semidae.core.diagnose.formula` has turned it into a closed form).

All share ``value_and_grads(x) -> (v (M,), dv_dx (M, k), dv_dw (M, P))``, a flat parameter
vector (``get_params``/``set_params``) and a JSON form (``to_dict``/:func:`module_from_dict`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Callable

import numpy as np

from semidae.core.kernels import kernel_cache
from semidae.core.kernels.symbolic import SlotModule  # noqa: F401  (the slot contract; re-exported)
from semidae.core.kernels.codegen import KernelArg, kernel_from_source, kernel_output, kernel_source, output
from semidae.core.common.lazy import lazy_module

sp = lazy_module("sympy")


@dataclass(frozen=True)
class LawDefinition:
    """A named closed-form law: inputs, parameters with defaults and units, the expression."""

    name: str
    inputs: tuple[str, ...]
    params: tuple[tuple[str, float, str], ...]  # (name, default, unit)
    build: Callable[..., sp.Expr]  # build(*input_symbols, *param_symbols) -> expression
    formula: str
    description: str


def _lift_nominal(a, CL0):
    return CL0 * sp.Abs(sp.sin(a)) * sp.sin(a) * sp.cos(a)


#: Built-in laws (docs/vehicle.md). Angles in radians, density in kg/m^3, altitude in m.
LAWS: dict[str, LawDefinition] = {
    "lift_nominal": LawDefinition(
        "lift_nominal", ("alpha",), (("C_L0", 2.7705917645, "1"),), _lift_nominal,
        "C_L = C_L0 |sin α| sin α cos α", "nominal lift coefficient of docs/vehicle.md"),
    "lift_failure": LawDefinition(
        "lift_failure", ("alpha",),
        (("C_L0", 2.7705917645, "1"), ("tau", 0.0128, "1"), ("frequency", 80.0, "1/rad")),
        lambda a, CL0, tau, w: _lift_nominal(a, CL0) + tau * sp.sin(w * a),
        "C_L = C_L0 |sin α| sin α cos α + τ sin(80 α)", "the paper's failure law (eq. 6)"),
    "drag_nominal": LawDefinition(
        "drag_nominal", ("alpha",), (("C_D0", 0.29344667, "1"), ("k_D", 2.0, "1")),
        lambda a, CD0, k: CD0 + k * sp.Abs(sp.sin(a)) ** 3,
        "C_D = C_D0 + 2 |sin α|³", "nominal drag coefficient of docs/vehicle.md"),
    "density_exponential": LawDefinition(
        "density_exponential", ("H",), (("rho0", 1.2255708, "kg/m^3"), ("scale_height", 7254.24, "m")),
        lambda H, rho0, Hs: rho0 * sp.exp(-H / Hs),
        "ρ = ρ0 exp(−H / Hs)", "exponential atmosphere (Brenan, Campbell and Petzold)"),
    "sqrt_level": LawDefinition(
        "sqrt_level", ("h",), (), lambda h: sp.sqrt(h),
        "q = √h", "Torricelli's outflow of a tank of level h (NaN below zero: outside its domain)"),
    "zero": LawDefinition("zero", ("x",), (), lambda x: sp.Integer(0), "0", "no correction"),
}


def law_expression(law_name: str, n_inputs: int):
    """(input symbols x0.., parameter symbols p0.., the law's SymPy expression)."""
    law = LAWS[law_name]
    xs = sp.symbols(f"x0:{n_inputs}", real=True)
    ps = sp.symbols(f"p0:{len(law.params)}", real=True) if law.params else ()
    return xs, ps, law.build(*xs[: len(law.inputs)], *ps)


def law_kernel_spec(law_name: str, n_inputs: int):
    """Arguments and outputs (v, dv_dx, dv_dp) of a law's kernel; shared with :mod:`semidae.core.flayer.native`."""
    return expression_kernel_spec(*law_expression(law_name, n_inputs))


def expression_kernel_spec(xs, ps, expr):
    """Kernel arguments (x per point, p shared) and outputs v, dv_dx, dv_dp of an expression in xs and ps."""
    outs = [output("v", [expr]), output("dv_dx", [sp.diff(expr, x) for x in xs])]
    if ps:
        outs.append(output("dv_dp", [sp.diff(expr, p) for p in ps]))
    return [KernelArg("x", xs), KernelArg("p", tuple(ps), per_point=False)], outs


#: a law's value-only kernel (:func:`semidae.core.kernels.codegen.kernel_output`) by its kernel's source
_VALUE_ONLY: dict[str, Callable] = {}


@lru_cache(maxsize=None)
def _law_kernel(law_name: str, n_inputs: int):
    """The law's NumPy kernel, its source kept on disk between processes (:mod:`semidae.core.kernels.kernel_cache`).

    Keyed by the law's name: the definitions are in this file, whose text is part of every key
    (``kernel_cache._PRINTERS``), so a warm process needs no SymPy to find it."""
    return _cached_kernel(f"law_{law_name}", ("law", law_name, str(n_inputs)),
                          lambda: law_expression(law_name, n_inputs))


def _cached_kernel(name: str, key_parts: tuple, xs_ps_expr):
    """A kernel (v, dv_dx, dv_dp) from the cache under ``key_parts`` (strings or SymPy objects),
    or generated from ``xs_ps_expr()`` -> (xs, ps, expression) and stored."""
    key = kernel_cache.fingerprint(*key_parts)
    entry = kernel_cache.load(key)
    if entry is None or "source" not in entry:
        entry = {"source": kernel_source(*expression_kernel_spec(*xs_ps_expr()), name)}
        kernel_cache.save(key, entry)
    return kernel_from_source(entry["source"], name)


class _KernelParameters:
    """What the closed-form modules share: a flat parameter vector ``_p`` and a kernel
    ``_kernel(x (M, k), p) -> [v (M, 1), dv_dx (M, k), dv_dp (M, P) if P]``; ``_label`` names
    the module in errors."""

    _p: np.ndarray
    _label: str

    @property
    def n_params(self) -> int:
        return len(self._p)

    def get_params(self) -> np.ndarray:
        return self._p.copy()

    def set_params(self, theta: np.ndarray) -> None:
        theta = np.asarray(theta, dtype=float).reshape(-1)
        if theta.shape != self._p.shape or not np.all(np.isfinite(theta)):
            raise ValueError(f"{self._label}: expected {self.n_params} finite parameters, got {theta.shape}")
        self._p = theta.copy()

    def _kernel_value(self, x: np.ndarray) -> np.ndarray:
        """The kernel's value alone, shape (M,): :meth:`_kernel_values`'s v, the same bits."""
        only = _VALUE_ONLY.get(self._kernel.source)
        if only is None:
            only = _VALUE_ONLY[self._kernel.source] = kernel_output(self._kernel, "v")
        return only(np.asarray(x, dtype=float).reshape(len(x), -1), self._p)[:, 0]

    def _kernel_values(self, x: np.ndarray):
        out = self._kernel(np.asarray(x, dtype=float).reshape(len(x), -1), self._p)
        v, dv_dx = out[0][:, 0], out[1]
        dv_dp = out[2] if len(out) > 2 else np.zeros((len(v), 0))
        return v, dv_dx, dv_dp


class ExpressionLaw(_KernelParameters):
    """A built-in closed-form law in a slot; its physical parameters are its flat vector."""

    kind = "law"

    def __init__(self, law: str, params: dict[str, float] | None = None, n_inputs: int | None = None):
        if law not in LAWS:
            raise ValueError(f"unknown law {law!r}; allowed: {', '.join(sorted(LAWS))}")
        self.law = LAWS[law]
        self.n_inputs = n_inputs or len(self.law.inputs)
        names = [p[0] for p in self.law.params]
        unknown = set(params or {}) - set(names)
        if unknown:
            raise ValueError(f"law {law!r} has no parameter(s) {sorted(unknown)}; allowed: {names}")
        self._p = np.array([float((params or {}).get(n, d)) for n, d, _ in self.law.params])
        self._kernel = _law_kernel(law, self.n_inputs)
        self._label = f"law {law}"

    @property
    def param_names(self) -> list[str]:
        return [p[0] for p in self.law.params]

    @property
    def param_units(self) -> list[str]:
        return [p[2] for p in self.law.params]

    def value_and_grads(self, x: np.ndarray):
        return self._kernel_values(x)

    def value(self, x: np.ndarray) -> np.ndarray:
        return self._kernel_value(x)

    def describe(self) -> str:
        vals = ", ".join(f"{n} = {v:.10g}" for n, v in zip(self.param_names, self._p))
        return f"{self.law.formula}" + (f" with {vals}" if vals else "")

    def to_dict(self) -> dict:
        return {"kind": "law", "law": self.law.name, "params": {n: float(v) for n, v in zip(self.param_names, self._p)}}


class VisitedRange:
    """The input range a neural module's training data visited: per input min and max (SI), shapes (k,).

    Recorded by :func:`semidae.core.learning.train.train` from the slot inputs at the samples
    of the training trajectories; :func:`semidae.core.flayer.simulate.simulate` flags a
    simulation whose slot inputs leave it (``Trajectory.extrapolation``).
    """

    def __init__(self, low, high):
        self.low = np.atleast_1d(np.asarray(low, dtype=float)).copy()
        self.high = np.atleast_1d(np.asarray(high, dtype=float)).copy()
        if self.low.shape != self.high.shape or not (np.all(np.isfinite(self.low)) and np.all(np.isfinite(self.high))
                                                      and np.all(self.high >= self.low)):
            raise ValueError(f"visited range needs finite low <= high of one length, got {self.low}, {self.high}")

    def to_dict(self) -> dict:
        return {"low": [float(v) for v in self.low], "high": [float(v) for v in self.high]}

    @classmethod
    def from_dict(cls, d) -> "VisitedRange | None":
        if d is None:
            return None
        if not isinstance(d, dict) or "low" not in d or "high" not in d:
            raise ValueError("visited must be an object with 'low' and 'high'")
        return cls(d["low"], d["high"])


def declared_range(net) -> tuple[np.ndarray, np.ndarray]:
    """The declared input range of a network (MLP or RBF), shapes (k,)."""
    return np.atleast_1d(np.asarray(net.input_low, dtype=float)), np.atleast_1d(np.asarray(net.input_high, dtype=float))


class NeuralModule:
    """A neural network in the slot (the paper's R-layer module): an MLP (``semidae.core.modules.mlp``) or an
    RBF network (``semidae.core.modules.rbf``); its weights are the parameters. ``visited``: the
    :class:`VisitedRange` of its training data (None before training)."""

    kind = "mlp"

    def __init__(self, mlp, visited: VisitedRange | None = None):
        self.mlp = mlp
        self.visited = visited

    @property
    def n_params(self) -> int:
        return self.mlp.n_params

    def get_params(self) -> np.ndarray:
        return self.mlp.get_params()

    def set_params(self, theta: np.ndarray) -> None:
        self.mlp.set_params(theta)

    def value_and_grads(self, x: np.ndarray):
        return self.mlp.value_and_grads(np.asarray(x, dtype=float).reshape(len(x), -1))

    def value(self, x: np.ndarray) -> np.ndarray:
        return self.mlp.value(np.asarray(x, dtype=float).reshape(len(x), -1))

    def describe(self) -> str:
        return f"{self.mlp.describe()} ({self.n_params} weights)"

    def to_dict(self) -> dict:
        out = {"kind": "mlp", "mlp": self.mlp.to_dict()}
        if self.visited is not None:
            out["visited"] = self.visited.to_dict()
        return out


def fade_window(x: np.ndarray, low: np.ndarray, high: np.ndarray, width: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """w(x) = Π_i exp(−½ (d_i/ℓ_i)²), d_i = max(low_i − x_i, 0, x_i − high_i), and dw/dx.

    1 exactly inside the box [low, high], a Gaussian fade of width ℓ outside (w = 0.61 at
    one ℓ beyond the range, 0.011 at three); continuously differentiable (dw/dx = 0 at the box
    edge). x (M, k); returns w (M,), dw_dx (M, k).
    """
    x = np.asarray(x, dtype=float)
    d = np.maximum(np.maximum(low - x, 0.0), x - high)
    q = d / width
    w = np.exp(-0.5 * np.sum(q * q, axis=1))
    dd_dx = np.where(x > high, 1.0, np.where(x < low, -1.0, 0.0))
    return w, -(q / width) * dd_dx * w[:, None]


class CorrectedLaw:
    """A law plus an additive neural correction; only the correction's weights are parameters.

    Outside the input range its training data visited the correction fades out, so the module
    falls back to the law where the data said nothing:

        v(x) = law(x) + w(x) c(x),   w = :func:`fade_window` over ``correction.visited`` with
        fade width ℓ_i = ``fade`` × (declared range of input i)

    (w = 1 inside the visited range, so the fit on the training samples is unchanged by it; Radau
    stage points that overshoot the sample extremes by d see 1 − ½(d/ℓ)²; it acts once a range is
    recorded, and ``train`` lifts it while fitting). The alternative, a penalty on c at points
    outside the range, needs chosen points and a weight and still leaves c free between them;
    the window bounds |v − law| ≤ w |c| everywhere. ``fade=None`` turns the window off (the
    module then is law + c everywhere, as descriptions written without a ``fade`` field).
    """

    kind = "law+mlp"

    def __init__(self, base: ExpressionLaw, correction: NeuralModule, fade: float | None = 0.1):
        if fade is not None and not fade > 0:
            raise ValueError(f"fade must be positive or None, got {fade!r}")
        self.base = base
        self.correction = correction
        self.fade = None if fade is None else float(fade)

    @property
    def visited(self) -> VisitedRange | None:
        return self.correction.visited

    @visited.setter
    def visited(self, value: VisitedRange | None) -> None:
        self.correction.visited = value

    def window(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """(w (M,), dw/dx (M, k)) of the fade outside the visited range, or None without one (or fade None)."""
        if self.visited is None or self.fade is None:
            return None
        lo, hi = declared_range(self.correction.mlp)
        return fade_window(np.asarray(x, dtype=float).reshape(len(x), -1), self.visited.low, self.visited.high,
                           self.fade * (hi - lo))

    @property
    def n_params(self) -> int:
        return self.correction.n_params

    def get_params(self) -> np.ndarray:
        return self.correction.get_params()

    def set_params(self, theta: np.ndarray) -> None:
        self.correction.set_params(theta)

    def value_and_grads(self, x: np.ndarray):
        v0, d0, _ = self.base.value_and_grads(x)
        v1, d1, w1 = self.correction.value_and_grads(x)
        win = self.window(x)
        if win is None:
            return v0 + v1, d0 + d1, w1
        w, dw = win
        return v0 + w * v1, d0 + w[:, None] * d1 + v1[:, None] * dw, w[:, None] * w1

    def value(self, x: np.ndarray) -> np.ndarray:
        win = self.window(x)
        if win is None:
            return self.base.value(x) + self.correction.value(x)
        return self.base.value(x) + win[0] * self.correction.value(x)

    def describe(self) -> str:
        return f"{self.base.describe()} + {self.correction.describe()}"

    def to_dict(self) -> dict:
        out = {"kind": "law+mlp", "law": self.base.to_dict(), "mlp": self.correction.to_dict()["mlp"]}
        if self.fade is not None:
            out["fade"] = self.fade
        if self.visited is not None:
            out["visited"] = self.visited.to_dict()
        return out


#: most inputs and parameters of a formula (the compiled path's limits)
MAX_FORMULA_INPUTS, MAX_FORMULA_PARAMS = 16, 64


def _check_names(names, what: str) -> tuple[str, ...]:
    from semidae.core.kernels.expression_names import RESERVED

    if not isinstance(names, (list, tuple)) or not all(isinstance(n, str) for n in names):
        raise ValueError(f"formula {what} must be a list of names")
    for n in names:
        if not n.isidentifier() or n in RESERVED:
            raise ValueError(f"formula {what}: {n!r} is not a usable name (an identifier, not one of the "
                             f"grammar's functions, 'pi' or 't')")
    if len(set(names)) != len(names):
        raise ValueError(f"formula {what}: repeated names in {list(names)}")
    return tuple(names)


@lru_cache(maxsize=256)
def formula_expression(expression: str, inputs: tuple[str, ...], params: tuple[str, ...]):
    """(input symbols x0.., parameter symbols p0.., SymPy expression) of a formula's text.

    The text is read by the model-file grammar's whitelisting parser (never evaluated as Python);
    it may use the ``inputs`` and ``params`` names. Raises ExpressionError (a ValueError) naming
    the column of the offending part.
    """
    from semidae.core.kernels.expressions import ExpressionError, parse_expression

    xs = sp.symbols(f"x0:{len(inputs)}", real=True)
    ps = sp.symbols(f"p0:{len(params)}", real=True) if params else ()
    expr = parse_expression(expression, {**dict(zip(inputs, xs)), **dict(zip(params, ps))})
    if isinstance(expr, sp.logic.boolalg.Boolean) and not isinstance(expr, sp.Expr):
        raise ExpressionError("a formula must be a number-valued expression, not a condition")
    return xs, ps, sp.sympify(expr)


class FormulaLaw(_KernelParameters):
    """A formula in a slot: text in the model-file grammar over the slot's inputs and named
    parameters, which are its flat vector (fitted like a law's), optionally added to a ``base`` law
    whose own parameters stay frozen:

        v(x) = base(x) + f(x; p)    (f alone without a base)

    Value and derivatives in x and p come from the SymPy expression printed as a NumPy kernel
    (and as C for the compiled F-layer, :mod:`semidae.core.flayer.native`), as for the built-in laws.

    Parameters
    ----------
    expression : str
        e.g. ``"a1*sin(omega*alpha)"``.
    inputs : list of str
        The names the expression gives the slot's inputs, in the slot's input order.
    params : mapping name -> value
        The parameters, in the order of the flat vector.
    units : mapping name -> unit, optional
        The parameters' units (for reports).
    base : ExpressionLaw, optional
    """

    kind = "formula"

    def __init__(self, expression: str, inputs, params: dict[str, float] | None = None,
                 units: dict[str, str] | None = None, base: ExpressionLaw | None = None,
                 n_inputs: int | None = None):
        if not isinstance(expression, str):
            raise ValueError("formula expression must be a string")
        self.inputs = _check_names(list(inputs or []), "inputs")
        params = dict(params or {})
        names = _check_names(list(params), "params")
        clash = set(names) & set(self.inputs)
        if clash:
            raise ValueError(f"formula params and inputs share the name(s) {sorted(clash)}")
        if n_inputs is not None and n_inputs != len(self.inputs):
            raise ValueError(f"formula inputs: the slot has {n_inputs} input(s), the formula names {len(self.inputs)}")
        if len(self.inputs) > MAX_FORMULA_INPUTS or len(names) > MAX_FORMULA_PARAMS:
            raise ValueError(f"formula: at most {MAX_FORMULA_INPUTS} inputs and {MAX_FORMULA_PARAMS} parameters")
        if base is not None and not isinstance(base, ExpressionLaw):
            raise ValueError("formula base must be a law (kind 'law')")
        if base is not None and base.n_inputs != len(self.inputs):
            raise ValueError(f"formula base law {base.law.name!r} takes {base.n_inputs} input(s), "
                             f"the formula {len(self.inputs)}")
        self.expression = expression
        self.names = names
        units = dict(units or {})
        self.units = {n: str(units.get(n, "")) for n in names}
        self.base = base
        self._p = np.array([float(params[n]) for n in names])
        if not np.all(np.isfinite(self._p)):
            raise ValueError("formula params must be finite numbers")
        xs, ps, expr = formula_expression(expression, self.inputs, self.names)
        free = expr.free_symbols - set(xs) - set(ps)
        if free:
            raise ValueError(f"formula expression uses undeclared symbol(s) {sorted(map(str, free))}")
        self._kernel = _cached_kernel("formula", ("law", "formula", str(len(self.inputs)), expr),
                                      lambda: (xs, ps, expr))
        self._label = f"formula {expression!r}"

    @property
    def signature(self) -> tuple:
        """What the compiled kernel depends on: (expression, inputs, parameter names)."""
        return (self.expression, self.inputs, self.names)

    @property
    def param_names(self) -> list[str]:
        return list(self.names)

    @property
    def param_units(self) -> list[str]:
        return [self.units[n] for n in self.names]

    def value_and_grads(self, x: np.ndarray):
        v, dx, dp = self._kernel_values(x)  # the formula alone, then the frozen base
        if self.base is not None:
            v0, d0, _ = self.base.value_and_grads(x)
            v, dx = v + v0, dx + d0
        return v, dx, dp

    def value(self, x: np.ndarray) -> np.ndarray:
        return self.value_and_grads(x)[0]

    def describe(self) -> str:
        vals = ", ".join(f"{n} = {v:.6g}" for n, v in zip(self.names, self._p))
        text = self.expression + (f" with {vals}" if vals else "")
        return f"{self.base.describe()} + {text}" if self.base is not None else text

    def to_dict(self) -> dict:
        out = {"kind": "formula", "expression": self.expression, "inputs": list(self.inputs),
               "params": {n: float(v) for n, v in zip(self.names, self._p)}}
        if any(self.units.values()):
            out["units"] = dict(self.units)
        if self.base is not None:
            out["base"] = self.base.to_dict()
        return out


def module_from_dict(d: dict, n_inputs: int | None = None) -> SlotModule:
    """Rebuild a slot module from :meth:`to_dict` output (raises ValueError naming the field)."""
    from semidae.core.modules.mlp import MLP
    from semidae.core.modules.rbf import RBFNetwork

    def network(nd: dict):
        if not isinstance(nd, dict):
            raise ValueError("the network description must be an object")
        return RBFNetwork.from_dict(nd) if nd.get("type") == "rbf" else MLP.from_dict(nd)

    kind = d.get("kind")
    if kind == "law":
        return ExpressionLaw(d.get("law", ""), d.get("params") or {}, n_inputs)
    if kind == "mlp":
        return NeuralModule(network(d.get("mlp")), VisitedRange.from_dict(d.get("visited")))
    if kind == "law+mlp":
        return CorrectedLaw(module_from_dict(d["law"], n_inputs),
                            NeuralModule(network(d.get("mlp")), VisitedRange.from_dict(d.get("visited"))),
                            None if d.get("fade") is None else float(d["fade"]))
    if kind == "formula":
        base = d.get("base")
        if base is not None and (not isinstance(base, dict) or base.get("kind") != "law"):
            raise ValueError("formula base must be a law description ({'kind': 'law', ...})")
        params = d.get("params") or {}
        if not isinstance(params, dict):
            raise ValueError("formula params must be an object {name: value}")
        return FormulaLaw(d.get("expression"), d.get("inputs") or [], params, d.get("units"),
                          None if base is None else module_from_dict(base, n_inputs), n_inputs)
    raise ValueError(f"module kind {kind!r} is not one of 'law', 'mlp', 'law+mlp', 'formula'")
