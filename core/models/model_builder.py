"""From a model file to a :class:`~semidae.core.kernels.symbolic.SymbolicDAE` and its run setup.

The validated :class:`~semidae.core.models.model_file.ModelFile` names every symbol; this module
parses each expression with :mod:`semidae.core.kernels.expressions` (never evaluating text) and
assembles the same model object a power user writes by hand with the Python API:

- a slot with only a ``law`` is that expression, inlined where the slot's name is used (its
  constants are then trainable like any constant);
- a slot with only ``neural`` is a :class:`~semidae.core.kernels.symbolic.Slot` holding the
  network (:class:`~semidae.core.modules.laws.NeuralModule`);
- a slot with both is the law plus a slot for an additive neural correction that starts at
  zero, so the model starts exactly at the law;
- outputs become the model's output equations (their Jacobians drive training);
- alternatives, when switched on by name, are written into the file first
  (:func:`semidae.core.models.model_edit.apply_alternative`: parameters, substitutions, slot
  laws, scales, added terms and states); every declared alternative's expressions are parsed
  at build time, so an error in one names its own key and line even when it is off.

Units: a variable declared in "deg" is in degrees in the file and the CSV and in radians in the
equations; every other unit is used as declared.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from collections.abc import Mapping
from typing import Callable, Sequence

import numpy as np

from semidae.core.common.lazy import lazy_module
from semidae.core.kernels.symbolic import Constant, Slot, SlotModule, SymbolicDAE
from semidae.core.models.setup import Setup
from semidae.core.models.model_file import (InitialValue, ModelFile, ModelFileError, NeuralSpec, SourceText,
                                            VariableSpec, column_name, read_model_file, unit_scale)
from semidae.core.modules.laws import CorrectedLaw, ExpressionLaw, NeuralModule, VisitedRange
from semidae.core.numerics.dae import Variable

sp = lazy_module("sympy")  # a model found in the model cache (load_model(stored=True)) needs no SymPy


#: model files shipped with the package, by name
BUILTIN = {"reentry": Path(__file__).with_name("reentry.toml")}


@dataclass
class FileModel:
    """What a model file builds.

    Attributes
    ----------
    model : SymbolicDAE
    setup : Setup
        Initial state (SI), step, stages, form, starting guess for the algebraic variables.
    spec : ModelFile
    sigma : dict column -> float
        Sensor noise (1σ, boundary units) of every output that declares one.
    estimated : tuple of int
        Indices of the states whose initial value is estimated per recording.
    prior_sigma : dict state index -> float
        Prior 1σ (SI) of the estimated initial values that declare one.
    alternatives : tuple of str
        The alternatives switched on.
    equations : dict key path -> sympy expression
        Every parsed expression, for reports (``states.x1.derivative``, ``outputs.y.equation``).
    """

    model: SymbolicDAE
    setup: Setup
    spec: ModelFile
    sigma: dict[str, float]
    estimated: tuple[int, ...]
    prior_sigma: dict[int, float]
    alternatives: tuple[str, ...] = ()
    equations: dict[str, sp.Expr] = field(default_factory=dict)

    @property
    def control_columns(self) -> list[str]:
        return [v.column for v in self.model.variables[2]]

    @property
    def output_columns(self) -> list[str]:
        return [v.column for v in self.model.output_variables]


def load_model(source, format: str | None = None, *, alternatives: Sequence[str] = (),
               stored: bool = False) -> FileModel:
    """Read, validate and build a model file in one call (path, or text with ``format``).

    ``stored``: take the built model from the model cache (:func:`stored_file_model`) when this
    file's text was built before: no SymPy in the process while its kernels are cached.
    """
    spec, src = read_model_file(source, format)
    if stored:
        return stored_file_model(spec, src, alternatives=alternatives)
    return build_file_model(spec, src, alternatives=alternatives)


#: code a stored model file's entry depends on besides the kernel printers (relative to ``core/``)
_FILE_CODE = ("models/model_builder.py", "models/model_file.py", "models/model_edit.py", "kernels/expressions.py",
              "kernels/expression_names.py", "modules/mlp.py", "modules/rbf.py")


def _package_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("semidae")
    except PackageNotFoundError:
        return "unknown"


class _LazyEquations(Mapping):
    """:attr:`FileModel.equations` of a model from the model cache: parsed on first use (SymPy)."""

    def __init__(self, parse: Callable[[], dict]):
        self._parse = parse
        self._parsed: dict | None = None

    def _all(self) -> dict:
        if self._parsed is None:
            self._parsed = self._parse()
        return self._parsed

    def __getitem__(self, key):
        return self._all()[key]

    def __iter__(self):
        return iter(self._all())

    def __len__(self) -> int:
        return len(self._all())


def stored_file_model(spec: ModelFile, src: SourceText, *, alternatives: Sequence[str] = (),
                      modules: dict[str, SlotModule] | None = None) -> FileModel:
    """:func:`build_file_model` through the model cache (:func:`semidae.core.kernels.stored.cached_model`).

    The entry is keyed by a digest of the file's text, the alternatives switched on, the package
    version and the code that builds the model, so any edit of the file is a miss (built cold and
    stored). On a hit the model is a :class:`~semidae.core.kernels.stored.StoredDAE` with the
    file's modules and constants; its setup, noise levels and estimated states are read from the
    validated ``spec``, and :attr:`FileModel.equations` is parsed only when asked for. The numbers
    are those of the cold build (the same kernels, from the kernel cache).
    """
    import hashlib

    from semidae.core.kernels.stored import StoredDAE, cached_model

    cold: list[FileModel] = []

    def build() -> SymbolicDAE:
        cold.append(build_file_model(spec, src, alternatives=alternatives, modules=mods))
        return cold[-1].model

    edited = spec
    if alternatives:
        from semidae.core.models.model_edit import apply_alternative

        unknown = [a for a in alternatives if a not in spec.alternatives]
        if unknown:  # the cold build's error
            return build_file_model(spec, src, alternatives=alternatives, modules=modules)
        for a in alternatives:
            edited = apply_alternative(edited, a)
    mods = {n: _slot_module(edited, n, modules) for n, s in edited.slots.items() if s.neural is not None}
    constants = {n: c.value / unit_scale(c.unit) for n, c in edited.constants.items()}
    digest = hashlib.sha256(src.text.encode()).hexdigest()
    model = cached_model(("model-file", src.format, digest, *alternatives, _package_version()), build, mods,
                         depends_on=_FILE_CODE, constants=constants)
    if not isinstance(model, StoredDAE):
        return cold[-1]
    fm = _file_model(edited, model, _LazyEquations(lambda: build_file_model(spec, src, alternatives=alternatives,
                                                                               modules=mods).equations))
    return replace(fm, spec=spec, alternatives=tuple(alternatives))


def _slot_module(spec: ModelFile, name: str, modules: dict[str, SlotModule] | None) -> SlotModule:
    """The module of neural slot ``name``: the given one, else a fresh network (:func:`neural_module_for`)."""
    s = spec.slots[name]
    given = (modules or {}).get(name)
    return given or neural_module_for(s.neural, [tuple(inp.range) for inp in s.inputs.values()], s.law is not None)


def _variable(name: str, spec: VariableSpec, default_typical: float = 1.0) -> Variable:
    scale = unit_scale(spec.unit)
    low, high = (spec.range if spec.range is not None else (-np.inf, np.inf))
    typical = spec.typical
    if typical is None:
        typical = max(abs(low), abs(high)) if spec.range is not None else default_typical
        typical = typical if typical > 0 else default_typical
    return Variable(name, column_name(name, spec), spec.unit, scale, spec.description, typical / scale,
                    low / scale, high / scale)


def network_for(spec: NeuralSpec, ranges: list[tuple[float, float]], correction: bool):
    """The network of a neural slot; as a correction its output starts at zero."""
    from semidae.core.modules.mlp import MLP
    from semidae.core.modules.rbf import RBFNetwork

    if spec.type == "rbf":
        (lo, hi), = ranges
        net = RBFNetwork(spec.centers, lo, hi, output_scale=spec.scale)
        if spec.weights is not None:
            net.set_params(spec.weights)
        return net
    net = MLP(len(ranges), tuple(spec.hidden), spec.activation, input_low=[r[0] for r in ranges],
              input_high=[r[1] for r in ranges], output_scale=spec.scale, seed=spec.seed)
    if spec.weights is not None:
        net.set_params(spec.weights)
    elif correction:
        params = net.get_params()
        last = spec.hidden[-1] if spec.hidden else len(ranges)
        params[-1 - last:] = 0.0  # the output layer's weights and bias
        net.set_params(params)
    return net


def neural_module_for(spec: NeuralSpec, ranges: list[tuple[float, float]], correction: bool) -> SlotModule:
    """The module of a neural slot: its network, the visited input range the file records, and,
    for a correction with ``fade``, the window that fades it out beyond that range
    (:class:`~semidae.core.modules.laws.CorrectedLaw` around a zero law: the slot's law itself
    stays in the equations)."""
    visited = VisitedRange(spec.visited.low, spec.visited.high) if spec.visited is not None else None
    module = NeuralModule(network_for(spec, ranges, correction), visited)
    if correction and spec.fade is not None:
        return CorrectedLaw(ExpressionLaw("zero", None, len(ranges)), module, fade=spec.fade)
    return module


class _Parser:
    """Parses the file's expressions, turning an ExpressionError into a located ModelFileError."""

    def __init__(self, src: SourceText | None):
        self.src = src
        self.parsed: dict[str, sp.Expr] = {}

    def __call__(self, text: str, names: dict, *path) -> sp.Expr:
        from semidae.core.kernels.expressions import ExpressionError, parse_expression

        try:
            expr = parse_expression(text, names)
        except ExpressionError as exc:
            raise self.error(exc.message, path, exc.line, exc.column) from None
        self.parsed[".".join(map(str, path))] = expr
        return expr

    def error(self, message: str, path: tuple, line: int = 1, column: int = 1) -> ModelFileError:
        file_line = file_col = None
        if self.src is not None:
            file_line, file_col = self.src.locate(path)
            if file_line is not None:
                file_col = (file_col + column - 1) if line == 1 else column
                file_line += line - 1
        return ModelFileError(message, ".".join(map(str, path)), file_line, file_col,
                              self.src.file if self.src else None)


def build_file_model(spec: ModelFile, src: SourceText | None = None, *, alternatives: Sequence[str] = (),
                     modules: dict[str, SlotModule] | None = None) -> FileModel:
    """Build the model of a validated file.

    Parameters
    ----------
    spec : ModelFile
    src : SourceText or None
        The file's text, so that expression errors name the line and column in the file.
    alternatives : sequence of str
        Names of ``spec.alternatives`` to switch on.
    modules : dict slot name -> SlotModule, optional
        Modules to put in neural slots instead of freshly initialised networks (trained ones).

    Raises
    ------
    ModelFileError
        For an expression the grammar refuses, naming key path, line and column.
    """
    parse = _Parser(src)
    unknown = [a for a in alternatives if a not in spec.alternatives]
    if unknown:
        raise ModelFileError(f"unknown alternative(s) {unknown}; the file declares {list(spec.alternatives)}",
                             "alternatives")
    for a in spec.alternatives:
        _parse_alternative(spec, a, _Parser(src))
    if alternatives:
        from dataclasses import replace

        from semidae.core.models.model_edit import apply_alternative

        edited = spec
        for a in alternatives:
            edited = apply_alternative(edited, a)
        try:
            fm = build_file_model(edited, modules=modules)
        except ModelFileError as exc:
            raise ModelFileError(f"with the alternative(s) {list(alternatives)} written in: {exc.message}", exc.path,
                                 file=src.file if src else None) from None
        return replace(fm, spec=spec, alternatives=tuple(alternatives))
    t = sp.Symbol("t", real=True)
    sym = lambda n: sp.Symbol(n, real=True)  # noqa: E731
    states = [(_variable(n, s), sym(n)) for n, s in spec.states.items()]
    algebraic = [(_variable(n, s), sym(n)) for n, s in spec.algebraic.items()]
    controls = [(_variable(n, s), sym(n)) for n, s in spec.controls.items()]
    constant_specs = dict(spec.constants)
    # declared bounds are the open box fits keep their trials in (Constant.low/high, SI)
    constants = [Constant(n, sym(n), c.value / unit_scale(c.unit), c.unit, c.description,
                          *((c.bounds[0] / unit_scale(c.unit), c.bounds[1] / unit_scale(c.unit))
                            if c.bounds is not None else ()))
                 for n, c in constant_specs.items()]
    names: dict[str, sp.Expr] = {"t": t}
    names.update({v.name: s for v, s in states + algebraic + controls})
    names.update({c.name: c.symbol for c in constants})
    plain = dict(names)  # what slot inputs and outputs may use

    slots, mods = [], {}
    for n, s in spec.slots.items():
        inputs, input_names = [], dict(plain)
        for i, inp in s.inputs.items():
            text = inp.expression if inp.expression is not None else i
            e = parse(text, plain, "slots", n, "inputs", i, "expression" if inp.expression is not None else "range")
            inputs.append(e)
            input_names[i] = e
        law = parse(s.law, {**names, **input_names}, "slots", n, "law") if s.law is not None else None
        if s.neural is None:
            names[n] = law
            continue
        ranges = [tuple(inp.range) for inp in s.inputs.values()]
        symbol = sym(f"Delta_{n}" if law is not None else n)
        slots.append(Slot(n, symbol, tuple(inputs), tuple(s.inputs), tuple(ranges), s.unit,
                          s.description or (f"neural correction of {n}" if law is not None else n)))
        try:
            mods[n] = _slot_module(spec, n, modules)
        except ValueError as exc:
            raise parse.error(str(exc), ("slots", n, "neural")) from None
        names[n] = law + symbol if law is not None else symbol

    for n, text in spec.definitions.items():
        names[n] = parse(text, names, "definitions", n)

    rhs = [parse(s.derivative, names, "states", n, "derivative") for n, s in spec.states.items()]
    kind = "constraints" if spec.constraints else "algebraic_equations"
    residuals = [parse(e, names, kind, n) for n, e in (spec.constraints or spec.algebraic_equations).items()]
    if spec.algebraic_equations:
        _check_algebraic_incidence(spec, residuals, algebraic, slots, parse)
    if spec.constraints:
        allowed = {t} | {s for _, s in states} | {c.symbol for c in constants}
        for (n, _), g in zip(spec.constraints.items(), residuals):
            bad = g.free_symbols - allowed
            if bad:
                raise parse.error(f"an index-2 constraint g(t, states) may not use {sorted(map(str, bad))}",
                                  ("constraints", n))
    outputs = []
    for n, o in spec.outputs.items():
        e = parse(o.equation, {k: v for k, v in names.items() if k not in mods}, "outputs", n, "equation")
        outputs.append((_variable(n, o), e))
    if not np.all([np.isfinite(float(c.value)) for c in constants]):
        raise ModelFileError("constants must be finite", "constants")

    try:
        model = SymbolicDAE(
            name=spec.name, time=t, states=states, algebraic=algebraic, controls=controls, constants=constants,
            rhs=rhs, constraint=residuals if spec.constraints else None,
            algebraic_equations=residuals if spec.algebraic_equations else None,
            slots=slots, modules=mods, baumgarte=spec.integrator.baumgarte, outputs=outputs,
            substeps=spec.integrator.substeps)
    except ValueError as exc:
        raise parse.error(str(exc), ("outputs",) if "output" in str(exc) else ()) from None

    return _file_model(spec, model, parse.parsed)


def _check_algebraic_incidence(spec: ModelFile, residuals, algebraic, slots, parse: "_Parser") -> None:
    """Refuse index-1 algebraic equations that cannot determine the algebraic variables whatever
    their values: 0 = G(z) needs each variable matched to an equation that uses it (a perfect
    matching of the incidence, the structural rank of dG/dz). Without one dG/dz is singular
    everywhere and the solve failed with "dG/dz is singular at z = … (start the solve elsewhere)",
    which no starting value can cure. A slot's symbol uses its inputs' variables."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import maximum_bipartite_matching

    through = {s.symbol: set().union(*(e.free_symbols for e in s.inputs)) for s in slots}
    z_syms = [z for _, z in algebraic]
    uses = []
    for g in residuals:
        free = set(g.free_symbols)
        free |= set().union(*(through.get(f, set()) for f in g.free_symbols))
        uses.append([j for j, z in enumerate(z_syms) if z in free])
    names = list(spec.algebraic_equations)
    for n, row in zip(names, uses):
        if not row:
            raise parse.error(f"uses none of the algebraic variables ({', '.join(spec.algebraic)}): "
                              "an index-1 equation 0 = G must involve them", ("algebraic_equations", n))
    used = {j for row in uses for j in row}
    z_names = list(spec.algebraic)
    for j, z in enumerate(z_names):
        if j not in used:
            raise parse.error(f"appears in no algebraic equation ({', '.join(names)}): nothing determines it",
                              ("algebraic", z))
    rows = [i for i, row in enumerate(uses) for _ in row]
    cols = [j for row in uses for j in row]
    incidence = csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(len(uses), len(z_syms)))
    match = maximum_bipartite_matching(incidence, perm_type="column")
    if np.any(match < 0):
        short = [names[i] for i in np.flatnonzero(match < 0)]
        raise parse.error(
            "the algebraic equations cannot determine the algebraic variables (no way to pair each "
            f"with an equation that uses it; unpaired: {', '.join(short)}; uses: "
            + "; ".join(f"{n}: {', '.join(z_names[j] for j in row)}" for n, row in zip(names, uses)) + ")",
            ("algebraic_equations", short[0]))


def _file_model(spec: ModelFile, model, equations) -> FileModel:
    """The :class:`FileModel` of ``model`` (symbolic or stored): its setup, the declared noise
    levels and the estimated initial states, read from ``spec`` (no expressions needed)."""
    states, algebraic, outputs = model.states, model.algebraic, model.outputs
    y0, estimated, prior = [], [], {}
    for k, (v, _) in enumerate(states):
        init = spec.initial_state[v.name]
        init = init if isinstance(init, InitialValue) else InitialValue(value=init)
        y0.append(init.value / v.scale)
        if init.estimate:
            estimated.append(k)
            if init.sigma is not None:
                prior[k] = init.sigma / v.scale
    z0 = np.array([a.guess / v.scale for (v, _), a in zip(algebraic, spec.algebraic.values())])
    form = spec.integrator.form or model.index1_form
    setup = Setup(spec.integrator.t0_s, np.array(y0), spec.integrator.dt_s, spec.integrator.stages, form, z0, {})
    declared = [*zip(states, spec.states.values()), *zip(algebraic, spec.algebraic.values()),
                *zip(outputs, spec.outputs.values())]
    sigma = {v.column: s.sigma for (v, _), s in declared if s.sigma is not None}
    return FileModel(model, setup, spec, sigma, tuple(estimated), prior, (), equations)


def _parse_alternative(spec: ModelFile, a: str, parse: "_Parser") -> None:
    """Parse every expression of alternative ``a`` (grammar and names), errors at its own key and line.

    Names it may use: time, the file's states, algebraic variables, controls, constants, slots
    and definitions, its own parameters and new states (in a ``law``, also the slot's inputs)."""
    alt = spec.alternatives[a]
    known = [*spec.states, *spec.algebraic, *spec.controls, *spec.constants, *spec.slots, *spec.definitions,
             *alt.parameters, *alt.states]
    names = {"t": sp.Symbol("t", real=True), **{n: sp.Symbol(n, real=True) for n in known}}
    for group in ("add", "substitute", "scale"):
        for key, text in getattr(alt, group).items():
            parse(text, names, "alternatives", a, group, key)
    for slot, text in alt.law.items():
        local = {i: sp.Symbol(i, real=True) for i in spec.slots[slot].inputs}
        parse(text, {**names, **local}, "alternatives", a, "law", slot)
    for n, st in alt.states.items():
        parse(st.derivative, names, "alternatives", a, "states", n, "derivative")
