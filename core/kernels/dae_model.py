"""What a built model is at run time: names, sizes, constants, slots and modules, and numeric
kernels evaluated at batches of points — without the expressions they were generated from.

:class:`DAEModel` holds everything the integrators, the compiled F-layer, training and diagnosis
use (:meth:`evaluate`, :meth:`solve_algebraic`, :meth:`evaluate_outputs`, parameter selections).
Its kernels come from the on-disk cache (:mod:`semidae.core.kernels.kernel_cache`) under a
fingerprint of the model's structure; a subclass says how to generate a missing one:

- :class:`~semidae.core.kernels.symbolic.SymbolicDAE` from its SymPy expressions (the Python API);
- :class:`~semidae.core.kernels.stored.StoredDAE` by building the symbolic model it was stored from
  (only on a miss: a warm process never imports SymPy).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Callable, Protocol

import numpy as np

from semidae.core.kernels import kernel_cache
from semidae.core.kernels.codegen import kernel_from_source, kernel_output
from semidae.core.numerics.dae import Evaluation, NewtonError, ParameterSelection, Variable

#: compiled kernels shared by models with the same structure (``cache_key``): generating them
#: (symbolic Jacobians + CSE) costs seconds, evaluating them microseconds.
_KERNEL_CACHE: dict[str, dict] = {}
_SLOT_CACHE: dict[tuple, object] = {}


class SlotModule(Protocol):
    """What fills a slot: a law, a neural module or a law plus a correction (:mod:`semidae.core.modules`).

    ``value(x)`` maps inputs ``x`` of shape (M, k) to (M,); ``value_and_grads`` adds the
    derivatives with respect to the inputs (M, k) and to the parameters (M, n_params).
    """

    kind: str

    @property
    def n_params(self) -> int: ...

    def get_params(self) -> np.ndarray: ...

    def set_params(self, theta: np.ndarray) -> None: ...

    def value(self, x: np.ndarray) -> np.ndarray: ...

    def value_and_grads(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...

    def to_dict(self) -> dict: ...


@dataclass(frozen=True)
class Constant:
    """A physical constant: symbol, default value (SI), unit, meaning and the open interval
    (low, high) of values the model is defined for (fits keep their trials inside it)."""

    name: str
    symbol: object  # sympy.Symbol (a stored model: its name)
    value: float
    unit: str
    description: str = ""
    low: float = -np.inf
    high: float = np.inf


@dataclass(frozen=True)
class Slot:
    """A named place for a module inside the physics.

    ``symbol`` stands in the expressions for the module's value; ``inputs`` are the
    expressions (of t, y, z, u and constants) the module is evaluated at, named by
    ``input_names``, with typical ranges ``input_ranges`` (SI) for input scaling.
    """

    name: str
    symbol: object  # sympy.Symbol (a stored model: its name)
    inputs: tuple  # sympy expressions (a stored model: their text)
    input_names: tuple[str, ...]
    input_ranges: tuple[tuple[float, float], ...]
    unit: str = "1"
    description: str = ""


@dataclass
class _Kernels:
    values: Callable
    jacobian: Callable
    constants: Callable
    residual: Callable | None = None  # G alone (codegen.kernel_output of values), made on first use


class DAEModel:
    """A semi-explicit DAE at run time (see the module docstring).

    A subclass sets ``name``, ``states``, ``algebraic``, ``controls`` (sequences of
    (Variable, symbol)), ``constants`` (Constant), ``slots`` (Slot), ``modules`` (slot name ->
    SlotModule), ``outputs`` ((Variable, expression)), ``baumgarte``, ``algebraic_initializer``,
    ``infeasibility_check``, ``initial_state_hook``, ``cache_key``, ``_forms`` and
    ``_index1_form``, then calls :meth:`_init_runtime`; it implements :meth:`structure_key`,
    :meth:`_outputs_tag` and :meth:`_generate_sources`.
    """

    def _init_runtime(self) -> None:
        self.constant_values = np.array([c.value for c in self.constants], dtype=float)
        self._constant_index = {c.name: i for i, c in enumerate(self.constants)}
        for s in self.slots:
            if s.name not in self.modules:
                raise ValueError(f"slot {s.name!r} has no module")
        self._output_kernels: tuple | None = None
        self._kernels: dict[str, _Kernels] = _KERNEL_CACHE.setdefault(self.cache_key, {}) if self.cache_key else {}
        slot_key = (self.cache_key, "slots")
        if self.cache_key and slot_key in _SLOT_CACHE:
            self._slot_kernels = _SLOT_CACHE[slot_key]
        else:
            self._slot_kernels = self._build_slot_kernels()
            if self.cache_key:
                _SLOT_CACHE[slot_key] = self._slot_kernels

    # ------------------------------------------------------------------ what a subclass gives
    def structure_key(self) -> str:
        """Fingerprint of everything the generated kernels depend on (expressions, symbols, code)."""
        raise NotImplementedError

    def _outputs_tag(self) -> str:
        """The cache name of the output-equation kernels (it changes with the output equations)."""
        raise NotImplementedError

    def _generate_sources(self, what: str) -> dict[str, str]:
        """Kernel sources by kind for ``what``: a form, ``"slot_inputs"`` or :meth:`_outputs_tag`."""
        raise NotImplementedError

    # ------------------------------------------------------------------ sizes and names
    @property
    def n_y(self) -> int:
        return len(self.states)

    @property
    def n_z(self) -> int:
        return len(self.algebraic)

    @property
    def n_u(self) -> int:
        return len(self.controls)

    @property
    def variables(self) -> tuple[tuple[Variable, ...], tuple[Variable, ...], tuple[Variable, ...]]:
        return tuple(v for v, _ in self.states), tuple(v for v, _ in self.algebraic), tuple(v for v, _ in self.controls)

    @property
    def output_variables(self) -> tuple[Variable, ...]:
        return tuple(v for v, _ in self.outputs)

    def forms(self) -> tuple[str, ...]:
        return tuple(self._forms)

    @property
    def index1_form(self) -> str:
        return self._index1_form

    def constant(self, name: str) -> float:
        return float(self.constant_values[self._constant_index[name]])

    def set_constant(self, name: str, value: float) -> None:
        if name not in self._constant_index:
            raise KeyError(f"unknown constant {name!r}; known: {', '.join(self._constant_index)}")
        self.constant_values[self._constant_index[name]] = float(value)

    def slot(self, name: str) -> Slot:
        for s in self.slots:
            if s.name == name:
                return s
        raise KeyError(f"unknown slot {name!r}; slots: {', '.join(s.name for s in self.slots)}")

    # ------------------------------------------------------------------ parameters
    def parameter_vector(self, selection: ParameterSelection) -> np.ndarray:
        """Current values of the selected parameters, shape (P,)."""
        parts = []
        for kind, name, _ in selection.entries:
            parts.append(self.modules[name].get_params() if kind == "module" else np.array([self.constant(name)]))
        return np.concatenate(parts) if parts else np.zeros(0)

    def set_parameter_vector(self, selection: ParameterSelection, theta: np.ndarray) -> None:
        theta = np.asarray(theta, dtype=float)
        if theta.shape != (selection.size,):
            raise ValueError(f"expected {selection.size} parameters, got shape {theta.shape}")
        for kind, name, sl in selection.slices():
            if kind == "module":
                self.modules[name].set_params(theta[sl])
            else:
                self.set_constant(name, theta[sl][0])

    def select(self, modules: Sequence[str] = (), constants: Sequence[str] = ()) -> ParameterSelection:
        """A :class:`ParameterSelection` of whole modules (by slot) and constants (by name)."""
        entries = []
        for m in modules:
            self.slot(m)
            entries.append(("module", m, self.modules[m].n_params))
        for c in constants:
            if c not in self._constant_index:
                raise KeyError(f"unknown constant {c!r}; known: {', '.join(self._constant_index)}")
            entries.append(("constant", c, 1))
        return ParameterSelection(tuple(entries))

    # ------------------------------------------------------------------ kernels
    def _cached_kernels(self, what: str) -> dict[str, Callable]:
        """Kernels by kind, from the on-disk cache (:mod:`semidae.core.kernels.kernel_cache`) or generated and stored."""
        key = kernel_cache.fingerprint(self.structure_key(), what)
        entry = kernel_cache.load(key)
        if entry is None:
            entry = self._generate_sources(what)
            kernel_cache.save(key, entry)
        return {k: kernel_from_source(src, f"{self.name}_{what}_{k}") for k, src in entry.items()}

    def _build_slot_kernels(self) -> tuple[Callable, Callable] | None:
        if not self.slots:
            return None
        k = self._cached_kernels("slot_inputs")
        return k["values"], k["jacobian"]

    def _kernels_for(self, form: str) -> _Kernels:
        if form in self._kernels:
            return self._kernels[form]
        if form not in self._forms:
            raise ValueError(f"model {self.name!r} offers forms {self.forms()}, not {form!r}")
        k = self._cached_kernels(form)
        self._kernels[form] = _Kernels(k["values"], k["jacobian"], k["constants"])
        return self._kernels[form]

    # ------------------------------------------------------------------ evaluation
    def slot_input_values(self, t: np.ndarray, y: np.ndarray, z: np.ndarray, u: np.ndarray) -> dict[str, np.ndarray]:
        """The inputs each slot's module is evaluated at, by slot name, shape (M, k) (SI).

        t (M,), y (M, n), z (M, m), u (M, n_u).
        """
        if not self.slots:
            return {}
        (X,) = self._slot_kernels[0](np.asarray(t, dtype=float).reshape(-1, 1), y, z, u, self.constant_values)
        out, pos = {}, 0
        for s in self.slots:
            out[s.name] = X[:, pos:pos + len(s.inputs)]
            pos += len(s.inputs)
        return out

    def _slot_values(self, t, y, z, u, with_grads: bool):
        """Slot values S (M, n_s) and, with grads, per-slot (dv_dx, dv_dw) and the input Jacobians."""
        M = len(y)
        if not self.slots:
            return np.zeros((M, 0)), None
        c = self.constant_values
        if not with_grads:
            (X,) = self._slot_kernels[0](t, y, z, u, c)
            S = np.empty((M, len(self.slots)))
            pos = 0
            for k, s in enumerate(self.slots):
                n = len(s.inputs)
                S[:, k] = self.modules[s.name].value(X[:, pos:pos + n])
                pos += n
            return S, None
        X, X_y, X_z, X_u, X_c = self._slot_kernels[1](t, y, z, u, c)
        S = np.empty((M, len(self.slots)))
        grads = []
        pos = 0
        for k, s in enumerate(self.slots):
            n = len(s.inputs)
            v, dv_dx, dv_dw = self.modules[s.name].value_and_grads(X[:, pos:pos + n])
            S[:, k] = v
            sl = slice(pos, pos + n)
            grads.append((dv_dx, dv_dw, X_y[:, sl], X_z[:, sl], X_u[:, sl], X_c[:, sl]))
            pos += n
        return S, grads

    def slot_values_free_of_z(self, t: np.ndarray, y: np.ndarray, u: np.ndarray) -> np.ndarray | None:
        """The slots' values S, shape (M, n_s), at (t, y, u) when no slot input involves an algebraic
        variable (S is then the same for every z: :meth:`evaluate`'s ``slot_values`` for several
        evaluations at the same t, y, u); else None."""
        if getattr(self, "_slots_see_z", None) is None:  # a structural fact, found once
            names = [re.escape(str(sym)) for _, sym in self.algebraic]
            pattern = re.compile(r"\b(" + "|".join(names) + r")\b") if names else None
            self._slots_see_z = pattern is not None and any(pattern.search(str(x)) for s in self.slots for x in s.inputs)
        if self._slots_see_z:
            return None
        tcol = np.asarray(t, dtype=float).reshape(-1, 1)
        return self._slot_values(tcol, y, np.zeros((len(y), self.n_z)), u, False)[0]

    def algebraic_residual(self, t: np.ndarray, y: np.ndarray, z: np.ndarray, u: np.ndarray, *,
                           slot_values: np.ndarray | None = None) -> np.ndarray:
        """G of the index-1 form at M points, shape (M, m): :meth:`evaluate`'s G, the same bits,
        without computing f (``slot_values`` as there)."""
        k = self._kernels_for(self._index1_form)
        if k.residual is None:
            k.residual = kernel_output(k.values, "G")
        tcol = np.asarray(t, dtype=float).reshape(-1, 1)
        S = slot_values if slot_values is not None else self._slot_values(tcol, y, z, u, False)[0]
        return k.residual(tcol, y, z, u, self.constant_values, S)

    def evaluate(
        self,
        t: np.ndarray,
        y: np.ndarray,
        z: np.ndarray,
        u: np.ndarray,
        *,
        form: str | None = None,
        jacobian: bool = False,
        parameters: ParameterSelection | None = None,
        slot_values: np.ndarray | None = None,
    ) -> Evaluation:
        """Evaluate f and the algebraic residual of ``form`` at M points.

        Parameters
        ----------
        t : ndarray, shape (M,)
        y : ndarray, shape (M, n)
        z : ndarray, shape (M, m)
        u : ndarray, shape (M, n_u)
        form : str
            One of :meth:`forms`; default the index-1 form.
        jacobian : bool
            Also the partial derivatives with respect to y, z and u (chain rule through slots).
        parameters : ParameterSelection or None
            Also f_p, G_p with respect to these parameters.
        slot_values : ndarray, shape (M, n_s), or None
            The slots' values at these points from :meth:`slot_values_free_of_z` (without
            ``jacobian`` and ``parameters``): not computed again.
        """
        form = form or self._index1_form
        k = self._kernels_for(form)
        tcol = np.asarray(t, dtype=float).reshape(-1, 1)
        c = self.constant_values
        need_grads = jacobian or parameters is not None
        if slot_values is not None and not need_grads:
            S, grads = slot_values, None
        else:
            S, grads = self._slot_values(tcol, y, z, u, need_grads)
        if not need_grads:
            f, G = k.values(tcol, y, z, u, c, S)
            return Evaluation(f=f, G=G)
        f, G, f_y, f_z, f_u, f_s, G_y, G_z, G_u, G_s = k.jacobian(tcol, y, z, u, c, S)
        for j, (dv_dx, _, X_y, X_z, X_u, _) in enumerate(grads or []):
            # d(slot j)/d(y, z, u) through the slot inputs: (M, n_in) x (M, n_in, n)
            dS_y = np.einsum("mi,min->mn", dv_dx, X_y)
            dS_z = np.einsum("mi,min->mn", dv_dx, X_z)
            dS_u = np.einsum("mi,min->mn", dv_dx, X_u)
            fs, gs = f_s[:, :, j:j + 1], G_s[:, :, j:j + 1]
            f_y = f_y + fs * dS_y[:, None, :]
            f_z = f_z + fs * dS_z[:, None, :]
            f_u = f_u + fs * dS_u[:, None, :]
            G_y = G_y + gs * dS_y[:, None, :]
            G_z = G_z + gs * dS_z[:, None, :]
            G_u = G_u + gs * dS_u[:, None, :]
        f_p = G_p = None
        if parameters is not None:
            f_p, G_p = self._parameter_jacobian(k, tcol, y, z, u, S, f_s, G_s, grads, parameters)
        return Evaluation(f, G, f_y, f_z, f_u, G_y, G_z, G_u, f_p, G_p)

    def _parameter_jacobian(self, k, tcol, y, z, u, S, f_s, G_s, grads, selection):
        M = len(y)
        f_p = np.zeros((M, self.n_y, selection.size))
        G_p = np.zeros((M, self.n_z, selection.size))
        slot_index = {s.name: j for j, s in enumerate(self.slots)}
        f_c = G_c = None
        for kind, name, sl in selection.slices():
            if kind == "module":
                j = slot_index[name]
                dv_dw = grads[j][1]
                f_p[:, :, sl] = f_s[:, :, j:j + 1] * dv_dw[:, None, :]
                G_p[:, :, sl] = G_s[:, :, j:j + 1] * dv_dw[:, None, :]
            else:
                if f_c is None:
                    f_c, G_c = k.constants(tcol, y, z, u, self.constant_values, S)
                ic = self._constant_index[name]
                col_f, col_G = f_c[:, :, ic].copy(), G_c[:, :, ic].copy()
                for j, (dv_dx, _, _, _, _, X_c) in enumerate(grads or []):
                    dS_c = np.einsum("mi,mi->m", dv_dx, X_c[:, :, ic])
                    col_f += f_s[:, :, j] * dS_c[:, None]
                    col_G += G_s[:, :, j] * dS_c[:, None]
                f_p[:, :, sl.start] = col_f
                G_p[:, :, sl.start] = col_G
        return f_p, G_p

    def evaluate_outputs(self, t: np.ndarray, y: np.ndarray, z: np.ndarray, u: np.ndarray, *,
                         jacobian: bool = False):
        """The output equations at M points: h (M, n_o); with ``jacobian`` also h_y (M, n_o, n),
        h_z (M, n_o, m), h_u (M, n_o, n_u) and h_c (M, n_o, n_c) as a tuple (h, h_y, h_z, h_u, h_c)."""
        if self._output_kernels is None:
            k = self._cached_kernels(self._outputs_tag())
            self._output_kernels = (k["values"], k["jacobian"])
        tcol = np.asarray(t, dtype=float).reshape(-1, 1)
        if not jacobian:
            return self._output_kernels[0](tcol, y, z, u, self.constant_values)[0]
        return self._output_kernels[1](tcol, y, z, u, self.constant_values)

    # ------------------------------------------------------------------ consistency
    def algebraic_guess(self, t: np.ndarray, y: np.ndarray, u: np.ndarray, z_guess: np.ndarray | None = None,
                        *, step: int | None = None) -> np.ndarray:
        """Where :meth:`solve_algebraic` starts Newton, shape (M, m): the model's infeasibility check
        first (ConstraintError naming the time), then its initializer (a closed form), else
        ``z_guess``, else zeros. The compiled loop solves the consistent start from it."""
        M = len(y)
        if self.n_z == 0:
            return np.zeros((M, 0))
        if self.infeasibility_check is not None:
            self.infeasibility_check(self, t, y, u, step)
        if self.algebraic_initializer is not None:
            return self.algebraic_initializer(self, t, y, u, step)
        if z_guess is not None:
            return np.array(z_guess, dtype=float)
        return np.zeros((M, self.n_z))

    def solve_algebraic(
        self, t: np.ndarray, y: np.ndarray, u: np.ndarray, z_guess: np.ndarray | None = None,
        *, tol: float = 1e-14, max_iterations: int = 30, step: int | None = None,
    ) -> np.ndarray:
        """Consistent algebraic variables: solve the index-1 equation G(t, y, z, u) = 0 for z.

        Parameters
        ----------
        t : ndarray, shape (M,)
        y : ndarray, shape (M, n)
        u : ndarray, shape (M, n_u)
        z_guess : ndarray, shape (M, m) or None
            Starting guess (the model's initializer, when it has one, takes precedence).

        Returns
        -------
        z : ndarray, shape (M, m)

        Raises
        ------
        ConstraintError
            When the model's check finds no solution (e.g. |cos β| > 1), naming the time.
        NewtonError
            When Newton does not converge.
        """
        if self.n_z == 0:
            return np.zeros((len(y), 0))
        z = self.algebraic_guess(t, y, u, z_guess, step=step)
        scale = np.array([v.typical for v, _ in self.algebraic])
        for _ in range(max_iterations):
            ev = self.evaluate(t, y, z, u, jacobian=True)
            try:
                dz = np.linalg.solve(ev.G_z, -ev.G[:, :, None])[:, :, 0]
            except np.linalg.LinAlgError:
                raise NewtonError(
                    f"{self.name}: consistent algebraic variables not found at t = {float(np.ravel(t)[0]):.6g} s: "
                    f"dG/dz is singular at z = {np.round(z[0], 6).tolist()} (start the solve elsewhere: the "
                    f"algebraic variables' guess)", t=float(np.ravel(t)[0]), step=step) from None
            z = z + dz
            if np.all(np.abs(dz) <= tol * np.maximum(np.abs(z), scale)):
                return z
        worst = int(np.argmax(np.max(np.abs(dz), axis=1)))
        raise NewtonError(
            f"{self.name}: consistent algebraic variables not found at t = {float(np.ravel(t)[worst]):.6g} s"
            f" (last correction {np.max(np.abs(dz)):.3g}); check the initial state and controls",
            t=float(np.ravel(t)[worst]), step=step,
        )
