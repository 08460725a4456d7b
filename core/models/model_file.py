"""The model file: a user's controlled semi-explicit DAE as data (TOML or JSON, one schema).

A model file declares states (with their right-hand sides), algebraic variables with either
index-1 algebraic equations or index-2 constraints, controls, outputs y = h(t, x, z, u) with
their sensor noise, constants, slots (named functions filled by a law, a neural module or a
law plus a neural correction), the initial state (known or estimated with a prior σ),
integrator settings and optional named *alternatives* (extra terms the diagnosis may try).
docs/model-file.md documents the format with a complete example; the JSON Schema exported by
:func:`json_schema` is kept in ``model_file.schema.json`` beside this module.

Reading is parsing only: TOML through the standard library's :mod:`tomllib`, JSON through
:mod:`json`, then :class:`ModelFile` (pydantic, unknown keys rejected). Expressions are parsed
later by :mod:`semidae.core.kernels.expressions`, never evaluated. Every error is a
:class:`ModelFileError` naming the key path (``states.x1.range``) and the line (and column
where known) in the file.
"""

from __future__ import annotations

import difflib
import json
import keyword
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Union

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, ValidationInfo, field_validator, model_validator

from semidae.core.kernels.expression_names import RESERVED

SCHEMA_VERSION = 1
SCHEMA_FILE = Path(__file__).with_name("model_file.schema.json")
#: largest model file accepted (bytes)
MAX_BYTES = 2_000_000
#: units whose numbers in the file and the CSV are degrees while the equations see radians
DEGREE_UNITS = {"deg", "deg/s", "deg/s^2"}
_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,63}\Z")


class ModelFileError(ValueError):
    """A model file that does not parse or validate; ``path`` is the key path, ``line``/``column`` 1-based."""

    def __init__(self, message: str, path: str | None = None, line: int | None = None, column: int | None = None,
                 file: str | None = None):
        super().__init__(message)
        self.message, self.path, self.line, self.column, self.file = message, path, line, column, file

    def __str__(self) -> str:
        where = []
        if self.file:
            where.append(self.file)
        if self.line is not None:
            where.append(f"line {self.line}" + (f", column {self.column}" if self.column else ""))
        if self.path:
            where.append(self.path)
        return f"{': '.join(where)}: {self.message}" if where else self.message


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


Range = tuple[float, float]


def _check_range(v: Range | None, what: str = "range") -> Range | None:
    if v is not None and not (np.isfinite(v[0]) and np.isfinite(v[1]) and v[1] > v[0]):
        raise ValueError(f"{what} must be [low, high] with finite low < high, got {list(v)}")
    return v


class VariableSpec(_Strict):
    """What every variable declares; numbers are in ``unit`` (degrees for "deg")."""

    unit: str = Field("1", max_length=40, description="boundary unit, e.g. 'V', 'm/s', 'deg' ('1': none)")
    column: str | None = Field(None, max_length=80, description="CSV column; default name_unit (e.g. x1_V)")
    description: str = Field("", max_length=500)
    typical: float | None = Field(None, gt=0, description="typical magnitude (unit); default from range, else 1")
    range: Range | None = Field(None, description="valid range [low, high] (unit)")

    _range_ok = field_validator("range")(classmethod(lambda cls, v: _check_range(v)))


class StateSpec(VariableSpec):
    derivative: str = Field(description="right-hand side: d(state)/dt as an expression")
    sigma: float | None = Field(None, gt=0, description="noise 1σ (unit) when the state is recorded directly")
    exact: bool | None = Field(None, strict=True, description="true: the equation is exact, the diagnosis adds no unknown term "
                                                 "to it; false: it may, even when it is a kinematic identity "
                                                 "(x' = v); default: identities are exact")


class AlgebraicSpec(VariableSpec):
    guess: float = Field(0.0, description="starting value of the consistent solve (unit)")
    sigma: float | None = Field(None, gt=0, description="noise 1σ (unit) when the variable is recorded directly")

    @field_validator("guess")
    @classmethod
    def _guess_in_range(cls, v: float, info: ValidationInfo) -> float:
        """A guess outside the (open) range: the solve "found another root" before its first step
        (the model check said only "consistent algebraic variables not found … last correction")."""
        r = info.data.get("range")
        if r is not None and not r[0] < v < r[1]:
            raise ValueError(f"guess {v:g} is outside the variable's range {list(r)}")
        return v


class ControlSpec(VariableSpec):
    pass


class OutputSpec(VariableSpec):
    equation: str = Field(description="y = h(t, states, algebraic, controls, constants)")
    sigma: float | None = Field(None, gt=0, description="sensor noise 1σ (unit); residual weight in training")


class ConstantSpec(_Strict):
    value: float
    unit: str = Field("1", max_length=40)
    description: str = Field("", max_length=500)
    bounds: Range | None = Field(None, description="admissible [low, high]; the value must lie inside")

    _bounds_ok = field_validator("bounds")(classmethod(lambda cls, v: _check_range(v, "bounds")))

    @model_validator(mode="after")
    def _inside(self) -> "ConstantSpec":
        if not np.isfinite(self.value):
            raise ValueError("value must be finite")
        if self.bounds is not None and not self.bounds[0] <= self.value <= self.bounds[1]:
            raise ValueError(f"value {self.value} lies outside bounds {list(self.bounds)}")
        return self


class SlotInputSpec(_Strict):
    expression: str | None = Field(None, description="what the input is; default: the input's own name")
    range: Range = Field(description="typical input range [low, high] (SI), for input scaling")

    _range_ok = field_validator("range")(classmethod(lambda cls, v: _check_range(v)))


class VisitedSpec(_Strict):
    """Per slot input, the lowest and highest value the training data visited (SI)."""

    low: list[float] = Field(min_length=1, max_length=16)
    high: list[float] = Field(min_length=1, max_length=16)

    @model_validator(mode="after")
    def _ordered(self) -> "VisitedSpec":
        if len(self.low) != len(self.high) or not all(
                np.isfinite(a) and np.isfinite(b) and a <= b for a, b in zip(self.low, self.high)):
            raise ValueError("visited needs finite low <= high, one pair per input")
        return self


class NeuralSpec(_Strict):
    type: Literal["mlp", "rbf"] = Field(description="an MLP or a Gaussian RBF network (one input)")
    hidden: list[int] = Field([5], min_length=0, max_length=8, description="MLP hidden widths")
    activation: Literal["tanh", "sigmoid", "softplus", "relu", "linear"] = "tanh"
    centers: int = Field(10, ge=2, le=500, description="RBF centres on the input range")
    scale: float = Field(1.0, gt=0, description="output scale (unit of the slot)")
    seed: int = Field(0, ge=0, description="seed of the MLP initialisation")
    weights: list[float] | None = Field(None, max_length=200_000,
                                        description="trained parameters (as semidae train writes them)")
    fade: float | None = Field(None, gt=0, le=10,
                               description="with a law: fade the correction out beyond the input range the training "
                                           "visited, Gaussian width fade × declared input range (off by default)")
    visited: VisitedSpec | None = Field(None, description="the input range the training data visited (SI), as "
                                                          "semidae train writes it; simulations leaving it are flagged")

    @field_validator("hidden")
    @classmethod
    def _widths(cls, v: list[int]) -> list[int]:
        if any(h < 1 or h > 500 for h in v):
            raise ValueError("hidden widths must be integers in 1..500")
        return v


class SlotSpec(_Strict):
    """A named function of declared inputs; filled by a law, a neural module or law + correction."""

    description: str = Field("", max_length=500)
    unit: str = Field("1", max_length=40)
    inputs: dict[str, SlotInputSpec] = Field(min_length=1, max_length=16)
    law: str | None = Field(None, description="closed-form law (expression over the inputs and constants)")
    neural: NeuralSpec | None = Field(None, description="neural module; with a law it is an additive correction")

    @model_validator(mode="after")
    def _filled(self) -> "SlotSpec":
        if self.law is None and self.neural is None:
            raise ValueError("a slot needs a law, a neural module, or both")
        if self.neural is not None and self.neural.type == "rbf" and len(self.inputs) != 1:
            raise ValueError("an RBF network takes one input; use type = 'mlp' for several")
        if self.neural is not None and self.neural.fade is not None and self.law is None:
            raise ValueError("neural.fade fades a correction out to its law: give the slot a law")
        if self.neural is not None and self.neural.visited is not None and len(self.neural.visited.low) != len(self.inputs):
            raise ValueError(f"neural.visited needs one low and high per input ({len(self.inputs)})")
        return self


class InitialValue(_Strict):
    value: float = Field(description="initial value, or the prior mean when estimated (unit)")
    estimate: bool = Field(False, description="estimate it per recording in training")
    sigma: float | None = Field(None, gt=0, description="prior 1σ of an estimated value (unit)")


class IntegratorSpec(_Strict):
    dt_s: float = Field(gt=0, le=1e6, description="step (s); recordings use their own grid")
    stages: int = Field(3, ge=1, le=7, description="Radau IIA stages s (order 2s-1)")
    form: Literal["index1", "baumgarte", "index2"] | None = Field(
        None, description="algebraic form; default index1 (algebraic equations) or baumgarte (constraints)")
    baumgarte: float = Field(2.0, gt=0, le=1e6, description="k of the reduction 0 = k g' + g")
    substeps: int = Field(1, ge=1, le=1000, description="integrator steps per sample interval, controls held: "
                                                       "more when the system moves faster than it is sampled")
    t0_s: float = Field(0.0, description="start time (s) when a recording gives none")


class AlternativeStateSpec(VariableSpec):
    """A state an alternative adds (a first-order actuator lag, a filter): its derivative and initial value."""

    derivative: str = Field(description="right-hand side: d(state)/dt as an expression")
    initial: Union[float, InitialValue] = Field(description="initial value (unit), or {value, estimate, sigma}")
    follows: str | None = Field(None, description="a control this state tracks (a lag): the diagnosis starts its "
                                                  "estimated initial value at the control's first sample")


class AlternativeSpec(_Strict):
    """A named alternative physics, written into the model by
    :func:`semidae.core.models.model_edit.apply_alternative` in this order: ``parameters`` become
    constants; ``substitute`` replaces symbols by expressions in every expression the file already
    has; ``law`` replaces slot laws; ``scale`` multiplies state equations, outputs or definitions;
    ``add`` adds terms to state equations or outputs; ``states`` adds new states. The alternative's
    own expressions are written in as given (a substitution does not act on them)."""

    description: str = Field(min_length=1, max_length=1000, description="the physics it stands for")
    parameters: dict[str, ConstantSpec] = Field(default_factory=dict)
    add: dict[str, str] = Field(default_factory=dict, description="state or output name -> term added to it")
    substitute: dict[str, str] = Field(default_factory=dict, max_length=100,
                                       description="state, algebraic variable, control or constant -> the "
                                                   "expression that replaces it everywhere (alpha = 'alpha_f')")
    law: dict[str, str] = Field(default_factory=dict, max_length=50,
                                description="slot with a law -> its new law (over the slot's inputs and constants)")
    scale: dict[str, str] = Field(default_factory=dict, max_length=100,
                                  description="state, output or definition -> factor its equation is multiplied by")
    states: dict[str, AlternativeStateSpec] = Field(default_factory=dict, max_length=50,
                                                    description="new states (name -> derivative, unit, initial)")

    @model_validator(mode="after")
    def _something(self) -> "AlternativeSpec":
        if not (self.add or self.substitute or self.law or self.scale or self.states):
            raise ValueError("an alternative needs at least one of add, substitute, law, scale or states")
        return self


class ModelFile(_Strict):
    """A model file (``schema_version`` 1); see docs/model-file.md."""

    schema_version: Literal[1]
    name: str = Field(min_length=1, max_length=200)
    description: str = Field("", max_length=5000)
    states: dict[str, StateSpec] = Field(min_length=1, max_length=200)
    algebraic: dict[str, AlgebraicSpec] = Field(default_factory=dict, max_length=200)
    controls: dict[str, ControlSpec] = Field(default_factory=dict, max_length=50)
    outputs: dict[str, OutputSpec] = Field(default_factory=dict, max_length=200)
    constants: dict[str, ConstantSpec] = Field(default_factory=dict, max_length=1000)
    slots: dict[str, SlotSpec] = Field(default_factory=dict, max_length=50)
    definitions: dict[str, str] = Field(default_factory=dict, max_length=500,
                                        description="named intermediate expressions (lift = q*S*C_L), in order")
    algebraic_equations: dict[str, str] = Field(default_factory=dict, description="index 1: name -> G, 0 = G")
    constraints: dict[str, str] = Field(default_factory=dict, description="index 2: name -> g(t, states), 0 = g")
    initial_state: dict[str, Union[float, InitialValue]] = Field(description="state name -> value or {value, ...}")
    integrator: IntegratorSpec
    alternatives: dict[str, AlternativeSpec] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _consistent(self) -> "ModelFile":
        seen: dict[str, str] = {}
        groups = [("states", self.states), ("algebraic", self.algebraic), ("controls", self.controls),
                  ("outputs", self.outputs), ("constants", self.constants), ("slots", self.slots),
                  ("definitions", self.definitions)]
        groups += [(f"alternatives.{a}.parameters", alt.parameters) for a, alt in self.alternatives.items()]
        groups += [(f"alternatives.{a}.states", alt.states) for a, alt in self.alternatives.items()]
        for group, names in groups:
            for n in names:
                _check_name(n, f"{group}.{n}")
                if n in seen:
                    raise ValueError(f"{group}.{n}: the name {n!r} is already declared in {seen[n]}")
                seen[n] = group
        for s, spec in self.slots.items():
            for i in spec.inputs:
                _check_name(i, f"slots.{s}.inputs.{i}")
        for group, eqs in (("algebraic_equations", self.algebraic_equations), ("constraints", self.constraints)):
            for n in eqs:
                _check_name(n, f"{group}.{n}")
        if self.algebraic_equations and self.constraints:
            raise ValueError("give algebraic_equations (index 1) or constraints (index 2), not both")
        n_eq = len(self.algebraic_equations) + len(self.constraints)
        if n_eq != len(self.algebraic):
            table = "constraints" if self.constraints else "algebraic_equations"
            raise ValueError(f"{table}: {len(self.algebraic)} algebraic variable(s) ({', '.join(self.algebraic) or 'none'}) "
                             f"need as many algebraic equations or constraints; the file gives {n_eq} "
                             f"({', '.join([*self.algebraic_equations, *self.constraints]) or 'none'})")
        if self.integrator.form == "index1" and self.constraints:
            raise ValueError("integrator.form: a model with constraints integrates as 'baumgarte' or 'index2'")
        if self.integrator.form in ("baumgarte", "index2") and not self.constraints:
            raise ValueError(f"integrator.form: {self.integrator.form!r} needs constraints (index 2)")
        missing = [s for s in self.states if s not in self.initial_state]
        if missing:
            raise ValueError(f"initial_state: no value for state(s) {missing}")
        unknown = [s for s in self.initial_state if s not in self.states]
        if unknown:
            raise ValueError(f"initial_state: {unknown} are not states; states: {list(self.states)}")
        columns: dict[str, str] = {"t": "time"}
        for group, names in groups[:4]:  # states, algebraic, controls, outputs have columns
            for n, spec in names.items():
                c = column_name(n, spec)
                if c in columns:
                    raise ValueError(f"{group}.{n}: CSV column {c!r} is already used by {columns[c]}")
                columns[c] = f"{group}.{n}"
        for a, alt in self.alternatives.items():
            _check_alternative(self, a, alt)
        return self


def _check_alternative(spec: "ModelFile", a: str, alt: AlternativeSpec) -> None:
    """Every name an alternative acts on exists and has the right kind (its expressions are
    parsed when the model is built, :mod:`semidae.core.models.model_builder`)."""
    where = f"alternatives.{a}"
    for target in alt.add:
        if target not in spec.states and target not in spec.outputs:
            raise ValueError(f"{where}.add.{target}: not a state or an output")
    symbols = {**dict.fromkeys(spec.states, "state"), **dict.fromkeys(spec.algebraic, "algebraic variable"),
               **dict.fromkeys(spec.controls, "control"), **dict.fromkeys(spec.constants, "constant")}
    for name in alt.substitute:
        if name not in symbols:
            raise ValueError(f"{where}.substitute.{name}: not a state, algebraic variable, control or constant")
    for slot in alt.law:
        if slot not in spec.slots or spec.slots[slot].law is None:
            raise ValueError(f"{where}.law.{slot}: not a slot with a law"
                             f" (slots with a law: {[n for n, s in spec.slots.items() if s.law is not None]})")
    for target in alt.scale:
        if target not in spec.states and target not in spec.outputs and target not in spec.definitions:
            raise ValueError(f"{where}.scale.{target}: not a state, an output or a definition")
    for n, st in alt.states.items():
        if st.follows is not None and st.follows not in spec.controls:
            raise ValueError(f"{where}.states.{n}.follows: {st.follows!r} is not a control")


def _check_name(name: str, path: str) -> None:
    if not _NAME.match(name) or keyword.iskeyword(name) or keyword.issoftkeyword(name):
        raise ValueError(f"{path}: {name!r} is not a valid name (a letter, then letters, digits or _; "
                         f"at most 64; not a Python keyword)")
    if name in RESERVED:
        raise ValueError(f"{path}: {name!r} is reserved (a function, pi or the time t)")


def column_name(name: str, spec: VariableSpec) -> str:
    """The CSV column: the declared one, else ``name_unit`` with the unit made an identifier
    ("m/s" -> "mps", "m^2" -> "m2"); a dimensionless variable ("1") keeps its name."""
    if spec.column:
        return spec.column
    if spec.unit in ("1", ""):
        return name
    return f"{name}_{re.sub(r'[^A-Za-z0-9]+', '', spec.unit.replace('/', 'p'))}"


def unit_scale(unit: str) -> float:
    """Factor from the value the equations see to the file/CSV value (180/π for degrees)."""
    return 180.0 / np.pi if unit in DEGREE_UNITS else 1.0


# ------------------------------------------------------------------------------ locations
@dataclass(frozen=True)
class SourceText:
    """The text of a model file and its format, to point errors at lines."""

    text: str
    format: Literal["toml", "json"]
    file: str | None = None

    def locate(self, path: tuple) -> tuple[int | None, int | None]:
        """(line, column of the value) of a key path, 1-based; best effort, (None, None) if not found."""
        keys = [str(p) for p in path if not isinstance(p, int)]
        if not keys:
            return None, None
        return (_locate_json if self.format == "json" else _locate_toml)(self.text, keys)


def _locate_json(text: str, keys: list[str]) -> tuple[int | None, int | None]:
    pos, found = 0, None
    for k in keys:
        m = re.compile(r'"' + re.escape(k) + r'"\s*:\s*').search(text, pos)
        if m is None:
            break
        pos, found = m.end(), m.end()
    if found is None:
        return None, None
    start = found + (1 if text[found:found + 1] == '"' else 0)
    line = text.count("\n", 0, start) + 1
    return line, start - (text.rfind("\n", 0, start) + 1) + 1


def _toml_key_parts(key: str) -> list[str]:
    return [p.strip().strip('"').strip("'") for p in re.findall(r'"[^"]*"|\'[^\']*\'|[^.]+', key.strip())]


def _locate_toml(text: str, keys: list[str]) -> tuple[int | None, int | None]:
    best: tuple[int, int, int] | None = None  # (matched depth, line index, column)
    table: list[str] = []
    lines = text.split("\n")
    for i, raw in enumerate(lines):
        line = raw.strip()
        if line.startswith("["):
            m = re.match(r"\[\[?\s*(.+?)\s*\]\]?\s*(#.*)?$", line)
            table = _toml_key_parts(m.group(1)) if m else []
            depth = _prefix(table, keys)
            if depth >= 0 and (best is None or depth > best[0]):
                best = (depth, i, 0)
            continue
        m = re.match(r"\s*((?:[A-Za-z0-9_\-]+|\"[^\"]*\"|'[^']*')(?:\s*\.\s*(?:[A-Za-z0-9_\-]+|\"[^\"]*\"|'[^']*'))*)"
                     r"\s*=\s*", raw)
        if not m:
            continue
        full = table + _toml_key_parts(m.group(1))
        depth = _prefix(full, keys)
        if depth < 0:
            continue
        col = m.end()
        # keys inside an inline table on this line: { unit = "V", range = [0, 1] }
        for k in keys[depth:]:
            mk = re.compile(r"[{,]\s*" + re.escape(k) + r"\s*=\s*").search(raw, col)
            if mk is None:
                break
            depth, col = depth + 1, mk.end()
        if best is None or depth > best[0]:
            best = (depth, i, col)
    if best is None:
        return None, None
    _, i, col = best
    raw = lines[i]
    if raw[col:col + 3] in ('"""', "'''"):
        return i + 2, 1
    return i + 1, col + 1 + (1 if raw[col:col + 1] in ('"', "'") else 0)


def _prefix(parts: list[str], keys: list[str]) -> int:
    """len(parts) when ``parts`` is a leading part of ``keys``, else -1."""
    return len(parts) if len(parts) <= len(keys) and keys[:len(parts)] == parts else -1


# ------------------------------------------------------------------------------ loading
def read_model_file(source: str | bytes | Path, format: str | None = None,
                    name: str | None = None) -> tuple[ModelFile, SourceText]:
    """Parse and validate a model file (a path, or TOML/JSON text with ``format``).

    Returns the validated :class:`ModelFile` and its :class:`SourceText` (for locating later
    errors, e.g. in expressions). Raises :class:`ModelFileError` naming key path and line.
    """
    if isinstance(source, Path) or (isinstance(source, str) and format is None):
        path = Path(source)
        if format is None:
            format = "json" if path.suffix.lower() == ".json" else "toml" if path.suffix.lower() == ".toml" else None
            if format is None:
                raise ModelFileError(f"{path.name}: a model file ends in .toml or .json")
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise ModelFileError(f"cannot read {path}: {exc.strerror or exc}") from None
        name = name or str(path)
    else:
        data = source.encode() if isinstance(source, str) else bytes(source)
    if format not in ("toml", "json"):
        raise ModelFileError(f"format must be 'toml' or 'json', not {format!r}")
    if len(data) > MAX_BYTES:
        raise ModelFileError(f"model file larger than {MAX_BYTES} bytes", file=name)
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ModelFileError(f"not UTF-8 text (byte {exc.start})", line=data.count(b"\n", 0, exc.start) + 1,
                             file=name) from None
    src = SourceText(text, format, name)
    try:
        raw = tomllib.loads(text) if format == "toml" else json.loads(text)
    except tomllib.TOMLDecodeError as exc:
        m = re.search(r"\(at line (\d+), column (\d+)\)", str(exc))
        raise ModelFileError(f"not valid TOML: {str(exc).split(' (at line')[0]}",
                             line=int(m.group(1)) if m else None, column=int(m.group(2)) if m else None,
                             file=name) from None
    except json.JSONDecodeError as exc:
        raise ModelFileError(f"not valid JSON: {exc.msg}", line=exc.lineno, column=exc.colno, file=name) from None
    except RecursionError:
        raise ModelFileError("nested too deeply", file=name) from None
    if not isinstance(raw, dict):
        raise ModelFileError("the document must be a table/object", file=name)
    return validate_model_file(raw, src), src


def validate_model_file(raw: dict, src: SourceText | None = None) -> ModelFile:
    """Validate a parsed document; errors name the key path and, with ``src``, the line."""
    if raw.get("schema_version") not in (None, SCHEMA_VERSION) and isinstance(raw.get("schema_version"), int):
        raise _located(f"schema_version {raw['schema_version']} is not supported; this semidae reads "
                       f"version {SCHEMA_VERSION}", ("schema_version",), src)
    try:
        return ModelFile.model_validate(raw)
    except ValidationError as exc:
        errs = exc.errors()
        # a misspelt key is reported as itself (with the key it most likely meant), not as the
        # required key it leaves missing: `derivativ = ...` is "unknown key 'derivativ' (did you
        # mean 'derivative'?)", not "states.x.derivative: Field required"
        err = next((e for e in errs if e["type"] == "extra_forbidden"), errs[0])
        loc = tuple(p for p in err["loc"] if p not in ("float", "InitialValue", "tuple[float, float]"))
        msg = err["msg"]
        if err["type"] == "extra_forbidden":
            missing = [str(e["loc"][-1]) for e in errs
                       if e["type"] == "missing" and tuple(e["loc"][:-1]) == tuple(err["loc"][:-1])]
            close = difflib.get_close_matches(str(loc[-1]), missing, n=1)
            msg = f"unknown key {loc[-1]!r}" + (f" (did you mean {close[0]!r}?)" if close else "")
        msg = msg.removeprefix("Value error, ")
        # a validator names its own path in the message ("states.x1: ..."): point at it
        m = re.match(r"([A-Za-z_]\w*(?:\.\w+)*): ", msg)
        if m and not loc:
            loc, msg = tuple(m.group(1).split(".")), msg[m.end():]
        raise _located(msg, loc, src) from None


def _located(message: str, loc: tuple, src: SourceText | None) -> ModelFileError:
    path = ".".join(str(p) if not isinstance(p, int) else f"[{p}]" for p in loc).replace(".[", "[")
    line, col = src.locate(loc) if src is not None else (None, None)
    return ModelFileError(message, path or None, line, col, src.file if src else None)


def json_schema() -> dict:
    """The JSON Schema of the model file (draft 2020-12, as pydantic writes it)."""
    schema = ModelFile.model_json_schema()
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["title"] = "semidae model file"
    return schema


def write_json_schema(path: Path = SCHEMA_FILE) -> Path:
    """Write :func:`json_schema` (sorted keys, so the stored file diffs cleanly)."""
    path.write_text(json.dumps(json_schema(), indent=1, sort_keys=True) + "\n")
    return path


if __name__ == "__main__":  # python -m semidae.core.models.model_file  -> regenerate the schema file
    print(write_json_schema())
