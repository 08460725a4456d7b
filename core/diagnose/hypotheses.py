"""The hypothesis library of a model file, made from the model (not from a fixed list of effects).

Every hypothesis is an edit of the model file (:mod:`semidae.core.models.model_edit`) plus the
quantities fitted, with an id, a one-line physical meaning in the model's own names and units,
and neutral values at which the edited model is the nominal one exactly:

=========================  ==============================================================  ==============
id                         edit (file grammar; ``t`` is time)                              fitted (neutral)
=========================  ==============================================================  ==============
``constant:k``             none (from the start) / ``k -> (k + d_k*where(t >= t_on, 1, 0))``  k (nominal) / d_k (0)
``additive:x``             ``x' = f + d_x`` / ``+ d_x*where(t >= t_on, 1, 0)``                d_x (0), unit of x per s
``additive_neural:x``      slot ``delta_x`` = 0 + network(drivers); ``x' = f + delta_x``    weights (0)
``definition_neural:d``    definition ``d = e + delta_d``, delta_d a network of e's variables  weights (0)
``equation_neural:g``      algebraic equation ``0 = G + delta_g`` (network of G's variables)   weights (0)
``slot:s``                 law slot ``s`` becomes law + neural correction                  weights (0)
``sensor_bias:y``          ``y = h + b_y``                                                  b_y (0), unit of y
``sensor_scale:y``         ``y = (1 + s_y) h``                                              s_y (0)
``sensor_delay:y``         recorded y compared with h(t − d)                                d profiled on a grid
(recorded state x)         the three above on output ``x_sensor = x`` (its column)          as above
``sensor_saturation_high:y``  ``y = min(h, y_high_limit)`` (``_low``: max)                   the limit (recorded extreme)
``control_bias:u``         ``u -> (u + b_u)`` everywhere                                    b_u (0), unit of u
``control_saturation_high:u``  ``u -> min(u, u_high_limit)`` everywhere (``_low``: max)       the limit (90 % quantile of u)
``control_lag:u``          new state ``u_f' = (u − u_f)/T_u``, ``u -> u_f``                 T_u (> 0; → 0 is nominal)
``control_delay:u``        the model sees u(t − d)                                         d profiled on a grid
``alternative:a``          the file's alternative ``a`` written in                          its parameters
=========================  ==============================================================  ==============

An onset ``t_on`` is never differentiated: it is profiled on a grid (the model's time ``t``,
seconds). Delays are not expressible in a DAE; they act on the recording (:func:`delayed`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable, Sequence

import numpy as np

from semidae.core.flayer.simulate import held_controls
from semidae.core.models import model_edit as me
from semidae.core.models.model_file import ModelFile, VariableSpec, validate_model_file


@dataclass(frozen=True)
class Param:
    """A fitted quantity: a constant of the edited file (``new``: added by the edit)."""

    name: str
    neutral: float
    unit: str = "1"
    bounds: tuple[float, float] | None = None
    new: bool = True


@dataclass(frozen=True)
class Hypothesis:
    """One hypothesis: ``edit(spec, onset_s)`` returns the edited file; ``params`` are fitted.

    ``kind`` is the id's prefix; ``target`` the model name it acts on. ``onset``: it may start
    mid-record (``constant``, ``additive``). ``modules``: neural slots fitted. ``delay``: a
    profiled delay acting on the recording (:func:`delayed`). ``step``: the parameter fitted
    instead of ``params`` from an onset (a constant's step d_k). ``follows``: (state, control)
    of a lag state that starts at the control's first sample."""

    id: str
    kind: str
    target: str
    meaning: str
    params: tuple[Param, ...]
    edit: Callable[[ModelFile, float | None], ModelFile]
    onset: bool = False
    modules: tuple[str, ...] = ()
    delay: bool = False
    step: Param | None = None
    follows: tuple[str, str] | None = None
    #: the file's constant that holds the onset (s) in the edited file (:func:`_with_onset`)
    onset_constant: str | None = None

    @property
    def key(self) -> str:
        return self.id

    @property
    def n_params(self) -> int:
        return len(self.params) + (1 if self.delay else 0)


def _fresh(spec: ModelFile, base: str) -> str:
    """A name not declared in the file (``base``, ``base_2``, ...)."""
    used = set(spec.states) | set(spec.algebraic) | set(spec.controls) | set(spec.outputs) | set(spec.constants) \
        | set(spec.slots) | set(spec.definitions) | {p for a in spec.alternatives.values() for p in a.parameters}
    name, k = base, 2
    while name in used:
        name, k = f"{base}_{k}", k + 1
    return name


def _with_onset(s: ModelFile, name: str, t_on: float, what: str) -> tuple[ModelFile, str]:
    """The file with the onset as a constant ``name`` (s; not fitted: profiled), and the step
    ``where(t >= name, 1, 0)``. A constant, not a literal, so that every onset tried has the same
    equations and shares their compiled kernels."""
    s = me.add_parameter(s, name, float(t_on), "s", f"onset of {what} (model time)")
    return s, f"where(t >= {name}, 1, 0)"


def _per_s(unit: str) -> str:
    return "1/s" if unit in ("1", "") else f"{unit}/s"


def constant_change(spec: ModelFile, name: str) -> Hypothesis:
    c = spec.constants[name]
    d = _fresh(spec, f"d_{name}")
    on = _fresh(spec, f"onset_{name}")

    def edit(s: ModelFile, onset: float | None) -> ModelFile:
        if onset is None:
            return s
        s = me.add_parameter(s, d, 0.0, c.unit, f"change of {name} from its onset {on}")
        s, step = _with_onset(s, on, onset, f"the change of {name}")
        return me.substitute(s, {name: f"({name} + {d}*{step})"})

    what = c.description or "constant"
    meaning = f"the constant {name} ({what}, {c.unit}) differs from its nominal value {c.value:g}"

    return Hypothesis(f"constant:{name}", "constant", name, meaning,
                      (Param(name, c.value, c.unit, tuple(c.bounds) if c.bounds else None, new=False),), edit,
                      onset=True, step=Param(d, 0.0, c.unit), onset_constant=on)


def additive_term(spec: ModelFile, state: str) -> Hypothesis:
    st = spec.states[state]
    d = _fresh(spec, f"d_{state}")
    on = _fresh(spec, f"onset_{state}")
    unit = _per_s(st.unit)

    def edit(s: ModelFile, onset: float | None) -> ModelFile:
        s = me.add_parameter(s, d, 0.0, unit, f"unknown additive term in d{state}/dt")
        if onset is None:
            return me.add_term(s, state, d)
        s, step = _with_onset(s, on, onset, f"the term {d}")
        return me.add_term(s, state, f"{d}*{step}")

    meaning = f"an unknown constant term ({unit}) missing from the equation of {state} ({st.description or 'state'})"
    return Hypothesis(f"additive:{state}", "additive", state, meaning, (Param(d, 0.0, unit),), edit, onset=True,
                      onset_constant=on)


def neural_additive(spec: ModelFile, state: str, drivers: dict[str, tuple[str, tuple[float, float]]],
                    hidden: int = 6) -> Hypothesis:
    """``additive_neural:x``: a zero-start network of the located drivers added to x'.

    ``drivers``: driver name -> (expression over states/algebraic/controls/constants/t, (low, high))."""
    st = spec.states[state]
    scale = max(abs(st.range[1] - st.range[0]) / 100.0, 1e-12) if st.range else 0.01
    return _network_term(spec, "additive_neural", state, f"d{state}/dt", _per_s(st.unit), scale, drivers,
                         f"the equation of {state} ({st.description or 'state'})", hidden)


def definition_neural(spec: ModelFile, name: str, drivers: dict[str, tuple[str, tuple[float, float]]],
                      magnitude: float, hidden: int = 6) -> Hypothesis:
    """``definition_neural:d``: a zero-start network of the definition's own variables added to
    the file's definition ``d`` (a constitutive law written as a definition: a growth rate, a
    drag, a flow), so a wrong law is located where it is written rather than in every equation
    that uses it. ``magnitude``: the definition's largest value along the fit (it sets the
    network's output scale, a hundredth of it)."""
    scale = max(abs(magnitude) / 100.0, 1e-12)
    return _network_term(spec, "definition_neural", name, name, "1", scale, drivers,
                         f"the definition of {name} ({spec.definitions[name]})", hidden)


def algebraic_neural(spec: ModelFile, name: str, drivers: dict[str, tuple[str, tuple[float, float]]],
                     magnitude: float, hidden: int = 6) -> Hypothesis:
    """``equation_neural:g``: a zero-start network of the equation's own variables added to the
    algebraic equation ``g`` (0 = G + network): a constitutive relation (a pipe's friction, a
    valve's characteristic) that misses a term. ``magnitude``: the typical size of G's terms along
    the fit (the network's output scale is a hundredth of it)."""
    scale = max(abs(magnitude) / 100.0, 1e-12)
    return _network_term(spec, "equation_neural", name, f"0 = {name}", "1", scale, drivers,
                         f"the algebraic equation {name} (0 = {spec.algebraic_equations[name]})", hidden)


def _network_term(spec: ModelFile, kind: str, target: str, site: str, unit: str, scale: float,
                  drivers: dict[str, tuple[str, tuple[float, float]]], where: str, hidden: int) -> Hypothesis:
    """A zero-law slot ``delta_<target>`` = network(drivers) added to ``target``'s equation
    (a state's derivative, a definition or an algebraic equation: :func:`~semidae.core.models.model_edit.add_term`).
    One driver: 10 Gaussian units; more: an MLP with ``hidden`` tanh units. Driver ranges are
    padded by 5 % for the input scaling."""
    slot = _fresh(spec, f"delta_{target}")
    names = list(drivers)
    if len(names) == 1:
        neural = {"type": "rbf", "centers": 10, "scale": scale}
    else:
        neural = {"type": "mlp", "hidden": [hidden], "scale": scale, "seed": 0}
    inputs = {}
    for n in names:
        expr, (lo, hi) = drivers[n]
        pad = 0.05 * (hi - lo) if hi > lo else max(abs(lo), 1.0) * 0.05
        key = n if n not in spec.slots else f"{n}_in"
        inputs[key] = {"range": [lo - pad, hi + pad]}
        if expr != key:
            inputs[key]["expression"] = expr
    table = {"description": f"unknown term in {site}, a function of {', '.join(names)}", "unit": unit,
             "inputs": inputs, "law": "0", "neural": neural}

    def edit(s: ModelFile, onset: float | None) -> ModelFile:  # noqa: ARG001 — a function, no onset
        return me.add_term(me.set_slot(s, slot, table), target, slot)

    shown = f" ({unit})" if unit != "1" else ""
    meaning = f"an unknown function of {', '.join(names)}{shown} missing from {where}"
    return Hypothesis(f"{kind}:{target}", kind, target, meaning, (), edit, modules=(slot,))


def slot_correction(spec: ModelFile, name: str) -> Hypothesis | None:
    s = spec.slots[name]
    if s.law is None or (s.neural is not None and s.neural.weights is not None):
        return None  # a neural slot, or a trained correction: not the nominal law
    n_in = len(s.inputs)
    neural = s.neural.model_dump(mode="json", exclude_none=True) if s.neural is not None else (
        {"type": "rbf", "centers": 10, "scale": 0.01} if n_in == 1 else {"type": "mlp", "hidden": [6], "scale": 0.01})
    neural.pop("weights", None)

    def edit(sp: ModelFile, onset: float | None) -> ModelFile:  # noqa: ARG001
        return me.correct_slot(sp, name, neural)

    meaning = (f"the law of {name} ({s.description or 'slot'}, {s.unit}) misses a function of "
               f"{', '.join(s.inputs)}: law + neural correction")
    return Hypothesis(f"slot:{name}", "slot", name, meaning, (), edit, modules=(name,))


def _sensed(spec: ModelFile, name: str) -> tuple[VariableSpec, Callable[[ModelFile], tuple[ModelFile, str]]]:
    """The declared variable read by the sensor of ``name`` (an output, or a state or algebraic
    variable recorded directly), and the edit that gives that reading an output equation to act on:
    an output is itself; a recorded state becomes output ``<name>_sensor`` = ``name`` on its column
    (:func:`~semidae.core.models.model_edit.measure_state`; made once when several sensor
    hypotheses of one variable combine)."""
    if name in spec.outputs:
        return spec.outputs[name], lambda s: (s, name)
    var = spec.states[name] if name in spec.states else spec.algebraic[name]
    out = _fresh(spec, f"{name}_sensor")

    def as_output(s: ModelFile) -> tuple[ModelFile, str]:
        return (s if out in s.outputs else me.measure_state(s, name, out)), out

    return var, as_output


def channel_column(model, name: str) -> str:
    """The CSV column of output, state or algebraic variable ``name`` of a built model."""
    return next(v.column for v in (*model.output_variables, *model.variables[0], *model.variables[1])
                if v.name == name)


def sensor_bias(spec: ModelFile, output: str) -> Hypothesis:
    """``sensor_bias:y``: the sensor of y reads a constant bias off, from the start or from an
    onset (a sensor fault: a knocked mount, a drifted reference; its step is immediate on y, unlike
    a change of a constant, which the dynamics smooth)."""
    o, as_output = _sensed(spec, output)
    b = _fresh(spec, f"bias_{output}")
    on = _fresh(spec, f"onset_bias_{output}")

    def edit(s: ModelFile, onset: float | None) -> ModelFile:
        s, y = as_output(s)
        s = me.add_parameter(s, b, 0.0, o.unit, f"bias of the {output} sensor")
        if onset is None:
            return me.add_term(s, y, b)
        s, step = _with_onset(s, on, onset, f"the bias of the {output} sensor")
        return me.add_term(s, y, f"{b}*{step}")

    return Hypothesis(f"sensor_bias:{output}", "sensor_bias", output,
                      f"the sensor of {output} ({o.description or 'output'}) reads a constant bias ({o.unit}) off",
                      (Param(b, 0.0, o.unit),), edit, onset=True, onset_constant=on)


def sensor_scale(spec: ModelFile, output: str) -> Hypothesis:
    o, as_output = _sensed(spec, output)
    k = _fresh(spec, f"scale_{output}")

    def edit(s: ModelFile, onset: float | None) -> ModelFile:  # noqa: ARG001
        s, y = as_output(s)
        return me.scale_output(me.add_parameter(s, k, 0.0, "1", f"relative scale error of the {output} sensor",
                                                (-0.9, 10.0)), y, f"1 + {k}")

    return Hypothesis(f"sensor_scale:{output}", "sensor_scale", output,
                      f"the sensor of {output} ({o.description or 'output'}) has a gain error (1 + {k})",
                      (Param(k, 0.0, "1", (-0.9, 10.0)),), edit)


def _saturation(spec: ModelFile, kind: str, target: str, side: str, level: float, span: float, unit: str,
                limit_of: str, wrap: Callable[[ModelFile, str, str], ModelFile], meaning: str) -> Hypothesis:
    """A limit hypothesis ``{kind}_{side}:{target}``: a new constant ``{target}_{side}_limit``
    (starting at ``level``, free within ``span`` of it; the upper/lower limit of ``limit_of``) and
    the edit ``wrap(spec, "min" | "max", the constant)``."""
    p = _fresh(spec, f"{target}_{side}_limit")
    fn = "min" if side == "high" else "max"
    bounds = (level - span, level + span)

    def edit(s: ModelFile, onset: float | None) -> ModelFile:  # noqa: ARG001
        s = me.add_parameter(s, p, level, unit, f"{'upper' if side == 'high' else 'lower'} limit of {limit_of}", bounds)
        return wrap(s, fn, p)

    return Hypothesis(f"{kind}_{side}:{target}", kind, target, meaning, (Param(p, level, unit, bounds),), edit)


def sensor_saturation(spec: ModelFile, output: str, side: str, level: float, span: float) -> Hypothesis:
    """The sensor of ``output`` saturates (``side`` "high": y = min(h, level), "low": max(h, level)),
    the level starting at the recorded extreme (no neutral value: probed by a fit)."""
    o = spec.outputs[output]

    def wrap(s: ModelFile, fn: str, p: str) -> ModelFile:
        doc = s.model_dump(mode="json", exclude_none=True)
        doc["outputs"][output]["equation"] = f"{fn}({doc['outputs'][output]['equation']}, {p})"
        return validate_model_file(doc)

    return _saturation(spec, "sensor_saturation", output, side, level, span, o.unit, f"the {output} sensor", wrap,
                       f"the sensor of {output} ({o.description or 'output'}) saturates at a "
                       f"{'highest' if side == 'high' else 'lowest'} reading ({o.unit})")


def delay(spec: ModelFile, kind: str, target: str) -> Hypothesis:
    """``sensor_delay:y`` (the sensor reports late) or ``control_delay:u`` (the system sees u late):
    no edit of the file, the delay acts on the recording (:func:`delayed`)."""
    if kind == "sensor_delay":
        what = f"the sensor of {target} ({_sensed(spec, target)[0].description or 'output'}) reports"
    else:
        what = f"the system sees {target} ({spec.controls[target].description or 'control'})"
    return Hypothesis(f"{kind}:{target}", kind, target, f"{what} with a time delay (s)", (), lambda s, onset: s,
                      delay=True)


def control_bias(spec: ModelFile, control: str) -> Hypothesis:
    u = spec.controls[control]
    b = _fresh(spec, f"bias_{control}")

    def edit(s: ModelFile, onset: float | None) -> ModelFile:  # noqa: ARG001
        s = me.add_parameter(s, b, 0.0, u.unit, f"bias of the control {control} as the system sees it")
        return me.substitute(s, {control: f"({control} + {b})"})

    return Hypothesis(f"control_bias:{control}", "control_bias", control,
                      f"the system sees {control} ({u.description or 'control'}) offset by a constant ({u.unit})",
                      (Param(b, 0.0, u.unit),), edit)


def control_saturation(spec: ModelFile, control: str, side: str, level: float, span: float) -> Hypothesis:
    """The actuator of ``control`` saturates (``side`` "high": the system sees min(u, level), "low":
    max(u, level)) — a motor's force or a valve's opening limited below its command — the level
    starting inside the recorded commands (no neutral value: probed by a fit, as a sensor's
    saturation), free within ``span`` of it."""
    u = spec.controls[control]
    return _saturation(spec, "control_saturation", control, side, level, span, u.unit,
                       f"the control {control} as the system sees it",
                       lambda s, fn, p: me.substitute(s, {control: f"{fn}({control}, {p})"}),
                       f"the system sees {control} ({u.description or 'control'}) limited to a "
                       f"{'highest' if side == 'high' else 'lowest'} value ({u.unit}): the actuator saturates")


def actuator_limits(spec: ModelFile, starts: dict[str, tuple[float, float, float]], drivers: Sequence[str],
                    exclude: Sequence[str] = ()) -> list[Hypothesis]:
    """The :func:`control_saturation` hypotheses (both sides) of each control among the
    mismatch's located ``drivers`` (the location's top two, ``located["drivers"]``; ``starts``: control -> (low start, high start, span), ``model_diagnosis.command_extremes``),
    those ``exclude`` names (by kind or id) left out. Only a located driver: an actuator limit is a
    function of its control, and a mismatch the control does not drive gives it nothing to fit
    but part of other physics (a torque limit takes part of a load's Coulomb friction). Where the
    control is a driver all the same (the blind drivetrain's torque, at the nominal fit) the two
    fits are paid: 271 CPU s against 52 without them, the same friction found."""
    if "control_saturation" in exclude:
        return []
    out = []
    for u in spec.controls:
        if u in drivers and u in starts:
            lo, hi, span = starts[u]
            out += [h for h in (control_saturation(spec, u, "high", hi, span), control_saturation(spec, u, "low", lo, span))
                    if h.id not in exclude]
    return out


def control_lag(spec: ModelFile, control: str, dt_s: float) -> Hypothesis:
    u = spec.controls[control]
    T = _fresh(spec, f"lag_{control}")
    uf = _fresh(spec, f"{control}_f")
    bounds = (dt_s / 50.0, 1000.0 * dt_s)
    start = dt_s

    def edit(s: ModelFile, onset: float | None) -> ModelFile:  # noqa: ARG001
        s = me.add_parameter(s, T, start, "s", f"time constant of the first-order lag of {control}", bounds)
        s = me.substitute(s, {control: uf})
        mid = 0.5 * (u.range[0] + u.range[1]) if u.range else 0.0
        width = (u.range[1] - u.range[0]) if u.range else max(abs(mid), 1.0)
        return me.add_state(s, uf, f"({control} - {uf})/{T}", mid, unit=u.unit,
                            description=f"{control} after its actuator lag", estimate=True, sigma=width,
                            range=tuple(u.range) if u.range else None)

    return Hypothesis(f"control_lag:{control}", "control_lag", control,
                      f"the system follows {control} ({u.description or 'control'}) through a first-order lag "
                      f"{uf}' = ({control} − {uf})/{T} (s)", (Param(T, start, "s", bounds),), edit,
                      follows=(uf, control))


def alternative(spec: ModelFile, name: str) -> Hypothesis:
    a = spec.alternatives[name]

    def edit(s: ModelFile, onset: float | None) -> ModelFile:  # noqa: ARG001
        return me.apply_alternative(s, name)

    params = tuple(Param(p, c.value, c.unit, tuple(c.bounds) if c.bounds else None)
                   for p, c in a.parameters.items())
    follows = next(((n, st.follows) for n, st in a.states.items() if st.follows is not None), None)
    return Hypothesis(f"alternative:{name}", "alternative", name, a.description, params, edit, follows=follows)


def is_identity(spec: ModelFile, state: str) -> bool:
    """Whether ``state``'s equation is a kinematic identity: its right-hand side is one state or
    algebraic variable (or its negative: ``x' = v``, ``px' = -vx``), or a definition that is one in
    turn — no constant, control, slot or arithmetic in it, so nothing in it can be wrong."""
    text, seen = spec.states[state].derivative, set()
    while True:
        name = me.lone_name(text)
        if name is None or name in seen:
            return False
        if name in spec.states or name in spec.algebraic:
            return True
        if name not in spec.definitions:
            return False
        seen.add(name)
        text = spec.definitions[name]


def exact_equations(spec: ModelFile) -> list[str]:
    """The states whose equations receive no unknown-term hypothesis (``additive:x``,
    ``additive_neural:x``): those the file marks ``exact = true``, and the kinematic identities
    (:func:`is_identity`) unless marked ``exact = false``. An identity holds by definition of its
    state; an unknown term there only stands in for one in the equation it integrates (with x
    alone measured, a term in x' = v is a term in v' seen through one more integration)."""
    return [x for x, st in spec.states.items() if st.exact or (st.exact is None and is_identity(spec, x))]


def library(spec: ModelFile, dt_s: float, *, calibrate: Sequence[str] = (), exclude: Sequence[str] = (),
            extremes: dict[str, tuple[float, float]] | None = None,
            recorded: Sequence[str] = (), also_known: Sequence[str] = ()) -> list[Hypothesis]:
    """Every generic hypothesis of ``spec`` and each declared alternative (neural ones are built
    later, from the located drivers: :func:`neural_additive`).

    ``calibrate``: constants fitted in the nominal model (no ``constant:`` hypothesis for them).
    ``exclude``: ids (or kinds, e.g. ``"sensor_delay"``) left out. ``extremes``: output name ->
    (lowest, highest) recorded reading (file units), where the saturation hypotheses start;
    ``recorded``: states and algebraic variables a recording holds directly; their sensors get
    bias, scale and delay hypotheses like an output's. The equations of :func:`exact_equations`
    get no additive term. ``also_known``: ids and kinds of hypotheses made elsewhere that
    ``exclude`` may name (the state limits)."""
    out: list[Hypothesis] = []
    out += [constant_change(spec, c) for c in spec.constants if c not in calibrate]
    exact = exact_equations(spec)
    out += [additive_term(spec, s) for s in spec.states if s not in exact]
    out += [h for h in map(lambda s: slot_correction(spec, s), spec.slots) if h is not None]
    for o in spec.outputs:
        out += [sensor_bias(spec, o), sensor_scale(spec, o), delay(spec, "sensor_delay", o)]
        if extremes and o in extremes:
            lo, hi = extremes[o]
            span = max(hi - lo, 1e-9)
            out += [sensor_saturation(spec, o, "high", hi, span), sensor_saturation(spec, o, "low", lo, span)]
    for x in recorded:
        if x not in spec.outputs:
            out += [sensor_bias(spec, x), sensor_scale(spec, x), delay(spec, "sensor_delay", x)]
    for u in spec.controls:
        out += [control_bias(spec, u), control_lag(spec, u, dt_s), delay(spec, "control_delay", u)]
    out += [alternative(spec, a) for a in spec.alternatives]
    check_excluded(out, exclude, also_known)
    return [h for h in out if h.id not in exclude and h.kind not in exclude]


def check_excluded(hyps: Sequence[Hypothesis], exclude: Sequence[str], also_known: Sequence[str] = ()) -> None:
    """ValueError naming every entry of ``exclude`` that is neither an id nor a kind of ``hyps``
    nor in ``also_known`` (a misspelt ``sensor_dealy`` would otherwise exclude nothing, silently),
    with the kinds."""
    known = {h.id for h in hyps} | {h.kind for h in hyps} | set(also_known)
    unknown = [e for e in exclude if e not in known]
    if unknown:
        kinds = sorted({h.kind for h in hyps} | {k for k in also_known if ":" not in k})
        raise ValueError(f"exclude: unknown hypothesis {', '.join(map(repr, unknown))}; give an id "
                         f"(e.g. {hyps[0].id!r}) or a kind: {', '.join(kinds)}" if hyps else
                         f"exclude: unknown hypothesis {', '.join(map(repr, unknown))}")


# ------------------------------------------------------------------------------ delays on recordings
def delayed(rec, h: Hypothesis, delay_s: float, model, past_end: str = "hold") -> object:
    """The recording as a delayed sensor or control makes the model see it (``Recorded``).

    ``control_delay``: the model's control u(t − d) (linear interpolation, the first value held
    before the record starts). ``sensor_delay``: the sensor's reading at t + d is compared with
    the model's output at t (the last value held after the record ends); with lost samples the
    reading is interpolated between the present ones and kept only at the rows recorded, so a delay
    never changes which samples count (a χ² over fewer samples would look like a better fit).
    ``past_end="missing"`` (evaluation: holdout and test errors, no choice made on them): the last
    rows, whose reading t + d was never recorded, are left out instead of compared with the held
    last reading — a delay of d at speed v would otherwise count an error of about v·d there."""
    if past_end not in ("hold", "missing"):
        raise ValueError(f"past_end: 'hold' or 'missing', not {past_end!r}")
    t = rec.t0_s + rec.dt_s * np.arange(rec.n_steps + 1)
    if h.kind == "control_delay":
        k = [v.name for v in model.variables[2]].index(h.target)
        u = rec.u.copy()
        u[:, k] = np.interp(t - delay_s, t, u[:, k])
        m = max(within_steps(delay_s / rec.dt_s), rec.within)  # another control's delay may have one
        if m == 1:
            return replace(rec, controls=u)
        if rec.controls_within is None:
            fine = held_controls(rec.u, m)
        else:  # m and rec.within are powers of two (:func:`within_steps`): rec's grid refined further
            fine = held_controls(rec.controls_within, m // rec.within)
        fine[:, k] = held_average(rec.u[:, k], rec.dt_s, rec.dt_s / m, delay_s)
        return replace(rec, controls=u, controls_within=fine)
    col = channel_column(model, h.target)
    if col not in rec.observed:
        return rec
    obs = dict(rec.observed)
    x = obs[col]
    m = np.isfinite(x)
    if m.all():
        obs[col] = np.interp(t + delay_s, t, x)
    else:  # between the present samples, and only where one was recorded: the same samples count
        obs[col] = np.where(m, np.interp(t + delay_s, t[m], x[m]), np.nan)
    if past_end == "missing" and m.any():
        obs[col] = np.where(t + delay_s > t[m][-1] + 1e-9 * rec.dt_s, np.nan, obs[col])
    return replace(rec, observed=obs)


#: the finest grid within a sample a fractional control delay is simulated on (:func:`within_steps`)
MAX_WITHIN = 4


def within_steps(samples: float) -> int:
    """Steps per sample interval a control delayed by ``samples`` sample times is simulated with:
    1 for a whole number (the delayed command switches on samples), else the smallest power of two
    m ≤ :data:`MAX_WITHIN` on whose grid it switches (2 for a half sample), else
    :data:`MAX_WITHIN` (so the grids of two delayed controls nest).

    A command held over each interval (zero-order hold) and delayed by a fraction of a sample
    switches inside an interval; held at its interval average it has the right impulse but not the
    right timing. A voice-coil stage's amplifier 2.5 samples late (an independent SciPy truth,
    4 µm noise on ±17 mm): the interval averages left 0.16 σ RMS on the position and 0.57 σ on the
    acceleration (6.4 σ at most), and a formula of the coil current was named beside the delay;
    on the grid of half samples the truth is reproduced to rounding and the delay stands alone."""
    frac = samples - np.floor(samples)
    m = 1
    while m < MAX_WITHIN and abs(frac * m - round(frac * m)) >= 1e-6 * m:
        m *= 2
    return m


def held_average(u: np.ndarray, dt_s: float, step_s: float, delay_s: float) -> np.ndarray:
    """(N·m + 1,) a zero-order-hold command (u (N+1,): row k held over [t_k, t_k + dt)) delayed by
    ``delay_s``, averaged over each step of ``step_s`` = dt/m: row j is the mean of u(τ − d) over
    [τ_j, τ_j + step); the first row is held before the record, the last after it (as
    ``np.interp``). Exact where d is a whole number of steps; m = 1 gives u at t_k − d linearly
    interpolated."""
    n = len(u) - 1
    m = int(round(dt_s / step_s))
    # the integral U of the held command at the sample times, extended linearly past both ends
    pad = delay_s + 2 * dt_s
    knots = np.concatenate([[-pad], dt_s * np.arange(n + 1), [n * dt_s + pad]])
    U = np.concatenate([[0.0], dt_s * np.cumsum(u[:-1])])
    U = np.concatenate([[-pad * u[0]], U, [U[-1] + pad * u[-1]]])
    tau = step_s * np.arange(n * m + 1) - delay_s
    return (np.interp(tau + step_s, knots, U) - np.interp(tau, knots, U)) / step_s


def delay_grid(dt_s: float) -> tuple[float, ...]:
    """Delays tried (s): fractions and multiples of the sample time."""
    return tuple(f * dt_s for f in (0.25, 0.5, 1.0, 2.0, 3.0, 5.0))


__all__ = ["Hypothesis", "Param", "library", "check_excluded", "neural_additive", "delayed", "delay_grid", "exact_equations"]
