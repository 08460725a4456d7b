"""A DAE written once in SymPy: numeric kernels, exact Jacobians and slots for modules.

:class:`SymbolicDAE` takes the right-hand side f, either an index-2 constraint g(t, y) or an
index-1 algebraic equation G, the physical constants as symbols with values, and *slots*:
placeholder symbols (the lift coefficient C_L(α)) whose values come from exchangeable modules
(:mod:`semidae.core.modules.laws`). From this it generates (:mod:`semidae.core.kernels.codegen`) batched kernels for

- the values f and the stage equation of each algebraic form,
- their partial derivatives with respect to y, z, u and the slot values,
- their partial derivatives with respect to the physical constants,

and joins slot derivatives by the chain rule. The index-1 equation of an index-2 model is the
paper's reduction 0 = k g' + g (docs/vehicle.md, k = 2), derived symbolically: G = k (g_t + g_y f) + g.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from semidae.core.common.lazy import lazy_module
from semidae.core.kernels import kernel_cache
from semidae.core.kernels.codegen import KernelArg, kernel_source, output
from semidae.core.kernels.dae_model import Constant, DAEModel, Slot, SlotModule  # noqa: F401  (re-exported)
from semidae.core.numerics.dae import Variable

sp = lazy_module("sympy")


def _jac(M: sp.Matrix, syms: list) -> sp.Matrix:
    """Jacobian of a column of expressions, shape (rows, len(syms)), also for empty sides."""
    if not syms or M.shape[0] == 0:
        return sp.zeros(M.shape[0], len(syms))
    return M.jacobian(sp.Matrix(syms))



@dataclass
class SymbolicDAE(DAEModel):
    """A semi-explicit DAE from symbolic expressions (see module docstring).

    Parameters
    ----------
    name : str
        Model name.
    time : sympy.Symbol
        The time symbol.
    states, algebraic, controls : sequence of (Variable, sympy.Symbol)
        Variables with the symbols that stand for them (SI units inside).
    constants : sequence of Constant
    rhs : sequence of sympy.Expr, length n
    constraint : sequence of sympy.Expr or None
        Index-2 constraint g(t, y) (length m); gives forms "baumgarte" and "index2".
    algebraic_equations : sequence of sympy.Expr or None
        Index-1 equation G(t, y, z, u) (length m); gives form "index1".
    slots : sequence of Slot
    modules : dict slot name -> SlotModule
    baumgarte : float
        k in 0 = k g' + g.
    outputs : sequence of (Variable, sympy.Expr)
        Output equations y = h(t, y, z, u, c) (what sensors measure; no slot values in them),
        evaluated with their Jacobians by :meth:`evaluate_outputs`.
    substeps : int
        Integrator steps per sample interval that :func:`semidae.core.flayer.simulate.simulate`
        takes by default (the controls held over them); a model file's ``integrator.substeps``.
    """

    name: str
    time: sp.Symbol
    states: Sequence[tuple[Variable, sp.Symbol]]
    algebraic: Sequence[tuple[Variable, sp.Symbol]]
    controls: Sequence[tuple[Variable, sp.Symbol]]
    constants: Sequence[Constant]
    rhs: Sequence[sp.Expr]
    constraint: Sequence[sp.Expr] | None = None
    algebraic_equations: Sequence[sp.Expr] | None = None
    slots: Sequence[Slot] = ()
    modules: dict[str, SlotModule] = field(default_factory=dict)
    baumgarte: float = 2.0
    algebraic_initializer: Callable | None = None
    infeasibility_check: Callable | None = None
    initial_state_hook: Callable | None = None
    cache_key: str | None = None
    outputs: Sequence[tuple[Variable, sp.Expr]] = ()
    substeps: int = 1

    def __post_init__(self) -> None:
        if isinstance(self.substeps, bool) or not isinstance(self.substeps, (int, np.integer)) or self.substeps < 1:
            raise ValueError(f"substeps must be a positive integer, got {self.substeps!r}")
        self._y = [s for _, s in self.states]
        self._z = [s for _, s in self.algebraic]
        self._u = [s for _, s in self.controls]
        self._c = [c.symbol for c in self.constants]
        self._s = [s.symbol for s in self.slots]
        if (self.constraint is None) == (self.algebraic_equations is None) and self._z:
            raise ValueError("give exactly one of constraint (index 2) or algebraic_equations (index 1)")
        self._f = sp.Matrix(list(self.rhs))
        self._h = sp.Matrix([sp.sympify(e) for _, e in self.outputs])
        in_slots = set(self._s) & set().union(*(sp.sympify(e).free_symbols for _, e in self.outputs))
        if in_slots:
            raise ValueError(f"output equations may not use slot values ({', '.join(map(str, in_slots))})")
        self._residuals: dict[str, sp.Matrix] = {}
        if self.constraint is not None:
            g = sp.Matrix(list(self.constraint))
            g_dot = g.diff(self.time) + g.jacobian(sp.Matrix(self._y)) * self._f
            self._residuals["baumgarte"] = sp.Float(self.baumgarte) * g_dot + g
            self._residuals["index2"] = g
        elif self.algebraic_equations:
            self._residuals["index1"] = sp.Matrix(list(self.algebraic_equations))
        else:  # an ODE: no algebraic variables
            self._residuals["index1"] = sp.zeros(0, 1)
        self._forms = tuple(self._residuals)
        self._index1_form = "baumgarte" if self.constraint is not None else "index1"
        self._init_runtime()

    # ------------------------------------------------------------------ code generation
    def _point_args(self) -> list[KernelArg]:
        return [
            KernelArg("t", (self.time,)),
            KernelArg("y", tuple(self._y)),
            KernelArg("z", tuple(self._z)),
            KernelArg("u", tuple(self._u)),
            KernelArg("c", tuple(self._c), per_point=False),
        ]

    def slot_kernel_specs(self) -> dict[str, tuple[list[KernelArg], list]]:
        """Arguments and outputs of the slot-input kernels: "values" (X) and "jacobian"
        (X, X_y, X_z, X_u, X_c); shared by the NumPy kernels and :mod:`semidae.core.flayer.native`."""
        X = sp.Matrix([e for s in self.slots for e in s.inputs])
        args = self._point_args()
        return {
            "values": (args, [output("X", X)]),
            "jacobian": (args, [output("X", X), output("X_y", _jac(X, self._y), True),
                                output("X_z", _jac(X, self._z), True), output("X_u", _jac(X, self._u), True),
                                output("X_c", _jac(X, self._c), True)]),
        }

    def structure_key(self) -> str:
        """Fingerprint of everything the generated kernels depend on (expressions, symbols, code)."""
        if getattr(self, "_structure_key", None) is None:
            self._structure_key = kernel_cache.fingerprint(
                self.name, self.time, tuple(self._y), tuple(self._z), tuple(self._u), tuple(self._c),
                tuple(self._s), self._f, tuple(self._residuals.items()),
                tuple((s.name, s.symbol, tuple(s.inputs)) for s in self.slots))
        return self._structure_key

    def _outputs_tag(self) -> str:
        if getattr(self, "_outputs_tag_text", None) is None:
            self._outputs_tag_text = "outputs_" + kernel_cache.fingerprint(tuple(self._h))
        return self._outputs_tag_text

    def _generate_sources(self, what: str) -> dict[str, str]:
        if what == "slot_inputs":
            specs = self.slot_kernel_specs()
        elif what == self._outputs_tag():
            specs = self.output_kernel_specs()
        else:
            specs = self.kernel_specs(what)
        return {k: kernel_source(*spec, f"{self.name}_{what}_{k}") for k, spec in specs.items()}

    def kernel_specs(self, form: str) -> dict[str, tuple[list[KernelArg], list]]:
        """Arguments and outputs of the kernels of one algebraic form: "values" (f, G),
        "jacobian" (f, G, f_y, f_z, f_u, f_s, G_y, G_z, G_u, G_s) and "constants" (f_c, G_c)."""
        if form not in self._residuals:
            raise ValueError(f"model {self.name!r} offers forms {self.forms()}, not {form!r}")
        G = self._residuals[form]
        f = self._f
        args = self._point_args() + [KernelArg("s", tuple(self._s))]
        return {
            "values": (args, [output("f", f), output("G", G)]),
            "jacobian": (args, [
                output("f", f), output("G", G),
                output("f_y", _jac(f, self._y), True), output("f_z", _jac(f, self._z), True),
                output("f_u", _jac(f, self._u), True), output("f_s", _jac(f, self._s), True),
                output("G_y", _jac(G, self._y), True), output("G_z", _jac(G, self._z), True),
                output("G_u", _jac(G, self._u), True), output("G_s", _jac(G, self._s), True)]),
            "constants": (args, [output("f_c", _jac(f, self._c), True), output("G_c", _jac(G, self._c), True)]),
        }

    def output_kernel_specs(self) -> dict[str, tuple[list[KernelArg], list]]:
        """Arguments and outputs of the output-equation kernels: "values" (h) and "jacobian"
        (h, h_y, h_z, h_u, h_c)."""
        h, args = self._h, self._point_args()
        return {"values": (args, [output("h", h)]),
                "jacobian": (args, [output("h", h), output("h_y", _jac(h, self._y), True),
                                    output("h_z", _jac(h, self._z), True), output("h_u", _jac(h, self._u), True),
                                    output("h_c", _jac(h, self._c), True)])}
