"""Slot modules: what fills a named slot of a model (a coefficient law, a neural module, or both).

A *slot* is a function symbol inside the physics, such as the lift coefficient C_L(α). The
model asks the module in the slot for its value and its derivatives with respect to the slot's
inputs and to the module's own parameters; the chain rule joins them to the physics.

Modules here:

- :class:`ExpressionLaw` — a closed-form law with named physical parameters (the nominal
  C_L and C_D laws of SPEC.md, the exponential atmosphere, the paper's failure law);
- :class:`NeuralModule` — an MLP (``semidae.core.modules.mlp.MLP``) in the slot, replacing the law;
- :class:`CorrectedLaw` — a law plus an additive MLP correction (only the MLP is trained).

All share ``value_and_grads(x) -> (v (M,), dv_dx (M, k), dv_dw (M, P))``, a flat parameter
vector (``get_params``/``set_params``) and a JSON form (``to_dict``/:func:`module_from_dict`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Callable

import numpy as np
import sympy as sp

from semidae.core.kernels import kernel_cache
from semidae.core.kernels.symbolic import SlotModule  # noqa: F401  (the slot contract; re-exported)
from semidae.core.kernels.codegen import KernelArg, kernel_from_source, kernel_source, output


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


#: Built-in laws (SPEC.md). Angles in radians, density in kg/m^3, altitude in m.
LAWS: dict[str, LawDefinition] = {
    "lift_nominal": LawDefinition(
        "lift_nominal", ("alpha",), (("C_L0", 2.7705917645, "1"),), _lift_nominal,
        "C_L = C_L0 |sin α| sin α cos α", "nominal lift coefficient of SPEC.md"),
    "lift_failure": LawDefinition(
        "lift_failure", ("alpha",),
        (("C_L0", 2.7705917645, "1"), ("tau", 0.0128, "1"), ("frequency", 80.0, "1/rad")),
        lambda a, CL0, tau, w: _lift_nominal(a, CL0) + tau * sp.sin(w * a),
        "C_L = C_L0 |sin α| sin α cos α + τ sin(80 α)", "the paper's failure law (eq. 6)"),
    "drag_nominal": LawDefinition(
        "drag_nominal", ("alpha",), (("C_D0", 0.29344667, "1"), ("k_D", 2.0, "1")),
        lambda a, CD0, k: CD0 + k * sp.Abs(sp.sin(a)) ** 3,
        "C_D = C_D0 + 2 |sin α|³", "nominal drag coefficient of SPEC.md"),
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
    xs, ps, expr = law_expression(law_name, n_inputs)
    outs = [output("v", [expr]), output("dv_dx", [sp.diff(expr, x) for x in xs])]
    if ps:
        outs.append(output("dv_dp", [sp.diff(expr, p) for p in ps]))
    return [KernelArg("x", xs), KernelArg("p", tuple(ps), per_point=False)], outs


@lru_cache(maxsize=None)
def _law_kernel(law_name: str, n_inputs: int):
    """The law's NumPy kernel, its source kept on disk between processes (:mod:`semidae.core.kernels.kernel_cache`)."""
    name = f"law_{law_name}"
    key = kernel_cache.fingerprint("law", name, str(n_inputs), law_expression(law_name, n_inputs)[2])
    entry = kernel_cache.load(key)
    if entry is None or "source" not in entry:
        entry = {"source": kernel_source(*law_kernel_spec(law_name, n_inputs), name)}
        kernel_cache.save(key, entry)
    return kernel_from_source(entry["source"], name)


class ExpressionLaw:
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

    @property
    def param_names(self) -> list[str]:
        return [p[0] for p in self.law.params]

    @property
    def param_units(self) -> list[str]:
        return [p[2] for p in self.law.params]

    @property
    def n_params(self) -> int:
        return len(self._p)

    def get_params(self) -> np.ndarray:
        return self._p.copy()

    def set_params(self, theta: np.ndarray) -> None:
        theta = np.asarray(theta, dtype=float).reshape(-1)
        if theta.shape != self._p.shape or not np.all(np.isfinite(theta)):
            raise ValueError(f"law {self.law.name}: expected {self.n_params} finite parameters, got {theta.shape}")
        self._p = theta.copy()

    def value_and_grads(self, x: np.ndarray):
        out = self._kernel(np.asarray(x, dtype=float).reshape(len(x), -1), self._p)
        v, dv_dx = out[0][:, 0], out[1]
        dv_dp = out[2] if len(out) > 2 else np.zeros((len(v), 0))
        return v, dv_dx, dv_dp

    def value(self, x: np.ndarray) -> np.ndarray:
        return self.value_and_grads(x)[0]

    def describe(self) -> str:
        vals = ", ".join(f"{n} = {v:.10g}" for n, v in zip(self.param_names, self._p))
        return f"{self.law.formula}" + (f" with {vals}" if vals else "")

    def to_dict(self) -> dict:
        return {"kind": "law", "law": self.law.name, "params": {n: float(v) for n, v in zip(self.param_names, self._p)}}


class NeuralModule:
    """A neural network in the slot (the paper's R-layer module): an MLP (``semidae.core.modules.mlp``) or an
    RBF network (``semidae.core.modules.rbf``); its weights are the parameters."""

    kind = "mlp"

    def __init__(self, mlp):
        self.mlp = mlp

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
        return {"kind": "mlp", "mlp": self.mlp.to_dict()}


class CorrectedLaw:
    """A law plus an additive MLP correction; only the correction's weights are parameters."""

    kind = "law+mlp"

    def __init__(self, base: ExpressionLaw, correction: NeuralModule):
        self.base = base
        self.correction = correction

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
        return v0 + v1, d0 + d1, w1

    def value(self, x: np.ndarray) -> np.ndarray:
        return self.base.value(x) + self.correction.value(x)

    def describe(self) -> str:
        return f"{self.base.describe()} + {self.correction.describe()}"

    def to_dict(self) -> dict:
        return {"kind": "law+mlp", "law": self.base.to_dict(), "mlp": self.correction.to_dict()["mlp"]}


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
        return NeuralModule(network(d.get("mlp")))
    if kind == "law+mlp":
        return CorrectedLaw(module_from_dict(d["law"], n_inputs), NeuralModule(network(d.get("mlp"))))
    raise ValueError(f"module kind {kind!r} is not one of 'law', 'mlp', 'law+mlp'")
