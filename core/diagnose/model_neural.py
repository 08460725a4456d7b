"""Neural terms of a model-file diagnosis and the formulas they are turned into.

When the selected hypotheses leave the residual far from white, :func:`neural_step` tries a
zero-start network of the located drivers in each located equation
(:func:`semidae.core.diagnose.hypotheses.neural_additive`), a neural correction of each law
slot and a network in each law the file writes down (the definitions the located equations use,
the algebraic equations: :func:`written_law_terms`), fitted through the dynamics. :func:`formula_of` then turns each network into a closed form
(:func:`semidae.core.diagnose.formula.fit_formula`) over the
network's values along the fitted trajectories, refits it through the dynamics and keeps it
when it predicts the holdout no worse.
"""

from __future__ import annotations

import re
from types import SimpleNamespace
from typing import Sequence

import numpy as np

from semidae.core.common.progress import Progress
from semidae.core.diagnose import hypotheses as hy, model_locate
from semidae.core.diagnose.formula import FAMILIES, fit_formula
from semidae.core.diagnose.model_fit import HypFit, Setting, Term, delta_bic, drop_terms, fit_terms
from semidae.core.diagnose.model_report import describe
from semidae.core.models import model_edit as me
from semidae.core.models.model_builder import FileModel

#: Levenberg–Marquardt iterations of a fit with a neural term
NEURAL_ITERATIONS = 40
#: inputs of the network in a definition or an algebraic equation (its own variables)
MAX_OWN_INPUTS = 3
#: inputs of the network of one equation on the union of its two locations' drivers
MAX_UNION_INPUTS = 3


def physical_drivers(ranking: list[dict], n: int = 2) -> list[str]:
    """The best ``n`` drivers of a ranking that are physical quantities: time (the trend
    reference), drivers below a χ² gain of 30 and drivers indistinguishable from a better one left out."""
    out: list[str] = []
    for d in ranking:
        if d.get("kind") == "time" or d["gain"] <= 30.0 or set(d.get("same_as") or ()) & set(out):
            continue
        out.append(d["driver"])
    return out[:n]


def _driver_table(fm: FileModel, f: HypFit, drivers: Sequence[str], screening=None) -> dict:
    """Driver name -> (expression for a slot input, (low, high) visited along the fit, SI)."""
    spec = fm.spec
    f.use()
    f.objective.predict(f.theta)
    trs = [tr for _, tr in f.objective.last_trajectories]
    m = fm.model
    out = {}
    groups = [(m.variables[0], "y"), (m.variables[1], "z"), (m.variables[2], "u")]
    for d in drivers:
        for vs, key in groups:
            names = [v.name for v in vs]
            if d in names:
                k = names.index(d)
                vals = np.concatenate([getattr(tr, key)[..., k].ravel() for tr in trs])
                out[d] = (d, (float(vals.min()), float(vals.max())))
        if d not in out and d in spec.definitions:
            text = spec.definitions[d]
            for prior in reversed(list(spec.definitions)):  # expand earlier definitions
                text = me.substitute_expression(text, {prior: f"({spec.definitions[prior]})"}) if prior != d else text
            if not (me.names_in(text) & set(spec.slots)):
                rng = _range_from_screening(screening, d)
                if rng is not None:
                    out[d] = (text, rng)
    return out


def _range_from_screening(sc, name: str):
    if sc is None:
        return None
    try:
        vals = np.concatenate(model_locate.driver_values(sc)[name]["values"])
    except (KeyError, ValueError):  # not a driver the screening evaluated
        return None
    return float(np.min(vals)), float(np.max(vals))


def _closure(spec, text: str) -> set[str]:
    """The names ``text`` uses, through the definitions it names (definitions may use earlier ones)."""
    used = me.names_in(text)
    for name in reversed(list(spec.definitions)):
        if name in used:
            used |= me.names_in(spec.definitions[name])
    return used


def _own_drivers(spec, used: set[str], preferred: Sequence[str]) -> list[str]:
    """The states, algebraic variables and controls in ``used``: the located drivers first, at most
    :data:`MAX_OWN_INPUTS`."""
    own = [n for n in (*spec.states, *spec.algebraic, *spec.controls) if n in used]
    return sorted(own, key=lambda n: (n not in preferred, own.index(n)))[:MAX_OWN_INPUTS]


def written_law_terms(fm: FileModel, f: HypFit, equations: Sequence[str], located: dict) -> list[hy.Hypothesis]:
    """Networks where the file writes a law down: each ``definitions`` entry that the located
    state ``equations`` use (``definition_neural:d``, a function of the definition's own
    variables) and each algebraic equation (``equation_neural:g``, of the algebraic variables it
    holds: on its solution manifold they determine the rest), so that a
    wrong constitutive law (a growth rate, a pipe's friction) is named where it is written rather
    than as patches in every equation that uses it. Only a definition that two or more equations
    use (a growth rate in the biomass and the substrate balance): in one equation alone its
    network is that equation's own (``additive_neural``). A definition that uses a slot or that an
    output reads is left out (its network would sit inside a sensor). Needs the screening of the
    location (the magnitudes along the fit); without it, none."""
    sc, spec = located.get("_screening"), fm.spec
    if sc is None:
        return []
    preferred = [d for ds in (located.get("drivers_of") or {}).values() for d in ds] + list(located.get("drivers") or [])
    used = set().union(*(_closure(spec, spec.states[x].derivative) for x in equations if x in spec.states))
    read_by_outputs = set().union(set(), *(_closure(spec, o.equation) for o in spec.outputs.values()))
    sites = [_closure(spec, st.derivative) for st in spec.states.values()]
    sites += [_closure(spec, g) for g in spec.algebraic_equations.values()]
    out = []
    for name, text in spec.definitions.items():
        names = _closure(spec, text)
        if name not in used or name in read_by_outputs or names & set(spec.slots):
            continue
        if sum(name in site for site in sites) < 2:
            continue  # one equation uses it: the network of that equation is the same hypothesis
        drivers = _own_drivers(spec, names, preferred)
        table = _driver_table(fm, f, drivers) if drivers else {}
        if table:
            vals = np.concatenate(model_locate.expression_values(sc, fm.equations[f"definitions.{name}"]))
            out.append(hy.definition_neural(spec, name, table, float(np.max(np.abs(vals)))))
    for name, text in spec.algebraic_equations.items():
        # on the solution manifold G = 0 a function of every variable of G is not identifiable
        # (h1 - h2 is a function of the pipe flow there): the algebraic variables G is solved for
        names = _closure(spec, text)
        drivers = [z for z in spec.algebraic if z in names][:MAX_OWN_INPUTS] or _own_drivers(spec, names, preferred)
        table = _driver_table(fm, f, drivers) if drivers else {}
        if table:
            g = fm.equations[f"algebraic_equations.{name}"]
            sizes = [np.sqrt(np.mean(np.concatenate(model_locate.expression_values(sc, a)) ** 2))
                     for a in (g.args if g.is_Add else (g,))]
            out.append(hy.algebraic_neural(spec, name, table, float(max(sizes))))
    return out


def neural_step(setting: Setting, fm: FileModel, nominal: HypFit, best: HypFit | None, located: dict,
                min_dbic: float, say: Progress, relocated: dict | None = None) -> tuple[HypFit | None, list[dict]]:
    """Neural terms: each located equation's unknown function of its drivers (the top two
    equations also together) and each law slot's correction, each fitted on top of the selection
    and alone (the selected terms may be patches of the same missing function). The lowest BIC
    is kept when it beats the selection by ``min_dbic``; then each other term is dropped while
    that lowers the BIC (backward step).

    ``relocated``: the location linearised again at the selection ``best``. The nominal fit can
    be far from the truth (a wrong stiffness puts its trajectory out of phase with the record), so
    the drivers ranked there describe that phase error, not the missing function; at the
    selection they can differ. Each driver set that differs from the nominal fit's gives a second
    network of the same equation, a candidate beside the first: which driver set is kept is the
    BIC's choice on the estimation record, like every other choice here. Path rows say which
    location a network's drivers come from (``drivers``, ``located_at``)."""
    K = setting.K
    base = best or nominal
    path = []
    per_state, seen = [], set()
    for where, loc in (("nominal fit", located), ("selection", relocated)):
        if not loc:
            continue
        drivers_of = loc.get("drivers_of") or ({loc["state"]: loc.get("drivers") or []}
                                               if loc.get("state") is not None else {})
        group = []
        for state, drivers in drivers_of.items():
            if (state, frozenset(drivers)) in seen:  # the same inputs in another order: the same hypothesis
                continue
            seen.add((state, frozenset(drivers)))
            table = _driver_table(fm, base, drivers, loc.get("_screening"))
            if table:
                group.append((hy.neural_additive(setting.spec, state, table), where, list(table)))
        per_state.append(group)
    # both locations' drivers of one equation in one network, when they differ: the nominal fit
    # and the selection can each see one half of a function of two quantities (a quadrotor's
    # ground effect, thrust × f(height): (w, T) at the nominal fit, (w, z) at the selection)
    union = []
    for state in dict.fromkeys(h.target for group in per_state for h, _, _ in group):
        sets = [names for group in per_state for h, _, names in group if h.target == state]
        both = list(dict.fromkeys(d for names in sets for d in names))
        if len(sets) > 1 and len(both) <= MAX_UNION_INPUTS and (state, frozenset(both)) not in seen:
            seen.add((state, frozenset(both)))
            table = _driver_table(fm, base, both, (relocated or located).get("_screening"))
            if len(table) == len(both):
                union.append((hy.neural_additive(setting.spec, state, table), "nominal fit and selection", both))
    origin = {h: (where, names) for group in per_state + [union] for h, where, names in group}
    groups = [[h] for group in per_state for h, _, _ in group]
    groups += [[h for h, _, _ in group] for group in per_state if len(group) > 1]
    groups += [[h] for h, _, _ in union]
    groups += [[h] for h in (hy.slot_correction(setting.spec, s) for s in setting.spec.slots) if h is not None]
    located_eqs = list(located.get("drivers_of") or ([located["state"]] if located.get("state") is not None else []))
    groups += [[h] for h in written_law_terms(fm, base, located_eqs, located)]
    trials = []
    fitted: list[HypFit] = [nominal] + ([best] if best is not None else [])
    for group in groups:
        # alone first, then with the selection; each trial starts from the best fit so far whose
        # terms it contains (carried by name, its new terms at neutral; the same hypotheses, not
        # only the same ids: two networks of one equation on other drivers share a slot name),
        # so that more terms never start from a worse point than fewer
        for with_rest in ((False, True) if best is not None else (False,)):
            terms = (best.terms if with_rest else []) + [Term(h) for h in group]
            hyps = {t.hyp for t in terms}
            start = min((g for g in fitted if {t.hyp for t in g.terms} <= hyps), key=lambda g: g.chi2)
            say(0.8, f"neural term {'+'.join(h.id for h in group)}" + (" with " + best.key if with_rest else " alone"))
            f = fit_terms(setting, terms, start, max_iterations=NEURAL_ITERATIONS)
            row = {"step": "neural", "candidate": "+".join(t.hyp.id for t in terms),
                   "delta_bic": None if f is None else delta_bic(base, f, K), "accepted": False}
            if any(h in origin for h in group):
                row["drivers"] = {h.target: origin[h][1] for h in group if h in origin}
                row["located_at"] = sorted({origin[h][0] for h in group if h in origin})
            path.append(row)
            if f is not None:
                trials.append((f, path[-1]))
                fitted.append(f)
    if not trials:
        return None, path
    f, row = min(trials, key=lambda p: p[0].bic(K))
    if delta_bic(base, f, K) <= min_dbic:
        g = formula_instead(setting, base, trials, min_dbic, path)
        if g is None:
            return None, path
        kept = drop_terms(setting, g, path)
        if any(t.hyp.kind == "formula" for t in kept.terms):
            kept.profile["formula"] = g.profile["formula"]
        return kept, path
    row["accepted"] = True
    return drop_terms(setting, f, path), path


def formula_instead(setting: Setting, base: HypFit, trials: list[tuple[HypFit, dict]], min_dbic: float,
                    path: list[dict]) -> HypFit | None:
    """The formula of a network that is not worth its parameters (:func:`formula_of` on the
    lowest-BIC network), kept when *it* beats ``base`` by ``min_dbic``; else None.

    A network is the means of sampling the missing function, and it pays for every weight: a
    6-unit tanh network of two drivers costs some 25 ln K, a quadratic in one of them 3 ln K. On a
    heated plate whose file has convection only and whose truth also radiates,
    εσA(T⁴ − T_amb⁴), the network's χ² gain fell ~110 short of its penalty and the selection of a
    larger h·A, a heater bias and a constant term from an onset stood — the formula, which would
    have paid for itself, was never made. Tried only when the network's χ² gain exceeds
    ``min_dbic`` + ln K (what a one-parameter formula must gain). The formula is judged by the
    BIC on the estimation data, as every choice of the selection (no holdout is used here); the
    path row ``formula_instead`` records it, and ``profile["formula"]`` its report entry."""
    K = setting.K
    gain = [(f, row) for f, row in trials
            if base.evidence_chi2 - f.evidence_chi2 > min_dbic + np.log(K)]
    if not gain:
        return None
    f, row = min(gain, key=lambda p: p[0].bic(K))
    g, entry = formula_of(setting, f, None)
    d = None if g is None else float(delta_bic(base, g, K))
    accepted = d is not None and d > min_dbic
    path.append({"step": "formula_instead", "candidate": row["candidate"], "delta_bic": d,
                 "network_delta_bic": row["delta_bic"], "accepted": accepted})
    if not accepted:
        return None
    g.profile["formula"] = entry
    return g


def _slot_samples(f: HypFit, slot: str) -> tuple[np.ndarray, np.ndarray]:
    """(inputs (M, d), values (M,)) of the neural module in ``slot`` along the fit's trajectories (SI)."""
    f.use()
    f.objective.predict(f.theta)
    m = f.fm.model
    Xs, Ys = [], []
    for _, tr in f.objective.last_trajectories:
        B, N1 = tr.y.shape[:2]
        t = np.broadcast_to(tr.t_s, (B, N1)).reshape(-1)
        X = m.slot_input_values(t, tr.y.reshape(B * N1, -1), tr.z.reshape(B * N1, -1), tr.u.reshape(B * N1, -1))[slot]
        Xs.append(X)
        Ys.append(np.asarray(m.modules[slot].value(X), dtype=float).reshape(-1))
    return np.concatenate(Xs), np.concatenate(Ys)


def formula_hypothesis(spec, f: HypFit, term: Term, formula) -> hy.Hypothesis:
    """The neural term of ``term`` replaced by a fitted formula (``formula``: a FormulaFit whose
    expression is over the slot's input names): its parameters become constants (prefixed by the
    slot's name, so they cannot clash), its inputs are replaced by their expressions."""
    h = term.hyp
    slot_name = h.modules[0]
    slot = f.spec.slots[slot_name]
    rename = {p: f"{slot_name}_{p}" for p in formula.parameters}
    inputs = {n: f"({i.expression})" for n, i in slot.inputs.items() if i.expression is not None}
    expr = me.substitute_expression(formula.expression, {**rename, **inputs})
    params = tuple(_formula_param(rename[p], v) for p, v in formula.parameters.items())

    def edit(s, onset):  # noqa: ARG001 — a function of the state, no onset
        for p in params:
            s = me.add_parameter(s, p.name, p.neutral, p.unit, f"parameter of the formula for {slot_name}", p.bounds)
        if h.kind == "slot":
            return me.set_slot(s, h.target, _law_plus(s, h.target, expr))
        return me.add_term(s, h.target, expr)

    return hy.Hypothesis(f"formula:{h.target}", "formula", h.target,
                         f"{h.meaning}, as the formula {slot_name} = {formula.expression}", params, edit)


def _formula_param(name: str, v: dict) -> hy.Param:
    """A formula parameter as a fitted constant; a knee, rate or frequency keeps the bounds of
    the range the formula was chosen on (:func:`semidae.core.diagnose.formula.theta_bounds`),
    its start clipped into them."""
    b = v.get("bounds")
    value = float(v["value"]) if b is None else float(np.clip(v["value"], b[0], b[1]))
    return hy.Param(name, value, v.get("unit") or "1", None if b is None else (float(b[0]), float(b[1])))


def _law_plus(s, slot: str, expr: str) -> dict:
    table = s.slots[slot].model_dump(mode="json", exclude_none=True)
    table.pop("neural", None)
    table["law"] = f"{table['law']} + ({expr})"
    return table


#: families whose terms carry nonlinear parameters (knees, rates, frequencies): left out of the
#: second formula :func:`formula_of` tries (:data:`semidae.core.diagnose.formula.GROUPS`)
NONLINEAR_FAMILIES = ("ramp", "saturation", "exp", "sin", "cos")


def formula_of(setting: Setting, f: HypFit, holdout_rms) -> tuple[HypFit | None, dict | None]:
    """Each neural term of ``f`` turned into a closed form (:func:`semidae.core.diagnose.formula.fit_formula`
    on the network's values along the fitted trajectories), refitted through the dynamics and kept
    when it predicts the holdout no worse than the network (``holdout_rms(fit)``: RMS in noise
    units, infinite when the fit cannot simulate the holdout; None: no holdout comparison, the
    caller judges the formula, :func:`formula_instead`). Returns (the fit with the formulas, or None, the report entry).

    Two libraries: the whole one, and, when its formula uses knees, rates or frequencies, the
    terms linear in their parameters only (powers, products, abs, roots: :data:`NONLINEAR_FAMILIES`
    left out). The network's samples carry no noise, so on them a sum of sines that follows the
    network's wiggles beats the quadratic the data support; through the dynamics, after pruning,
    the lower BIC on the estimation data decides (``variants`` in the entry).

    A third: a quadratic (:data:`NOT_QUADRATIC` left out), the second-order Taylor form of the
    unknown function, in the drivers or, where they are derived quantities (a dynamic pressure
    ρV²/2, a drag), in the states, algebraic variables and controls they are made of
    (:func:`underlying_inputs`). An extra drag −c (V − 50)² is a quadratic in V; the whole library
    gave c0 + a1 cos(ω V) with 2π/ω at 50 m/s (its curvature 8 % off), and over a dynamic pressure
    and a drag it needs roots and cross terms, among which the network's wiggles pick."""
    K = setting.K
    g, entry = _formula_variant(setting, f, ())
    variants = [("whole library", g, entry)]
    if g is not None and any(t.hyp.kind == "formula" and _uses_knees(t) for t in g.terms):
        g2, entry2 = _formula_variant(setting, f, NONLINEAR_FAMILIES)
        variants.append(("terms linear in their parameters", g2, entry2))
    derived = any(underlying_inputs(f, t.hyp.modules[0]) for t in f.terms if t.hyp.modules)
    g3, entry3 = _formula_variant(setting, f, NOT_QUADRATIC, underlying=derived)
    variants.append(("a quadratic in the drivers' own variables" if derived else "a quadratic", g3, entry3))
    fitted = [(name, h, e) for name, h, e in variants if h is not None]
    if not fitted:
        return None, entry
    name, g, entry = simplest_within(fitted, K)
    entry["library"] = name
    entry["variants"] = [{"library": n, "bic": None if h is None else float(h.bic(K)),
                          "expression": [t.hyp.meaning.rpartition(", as the formula ")[2] for t in h.terms
                                         if t.hyp.kind == "formula"] if h is not None else None}
                         for n, h, _ in variants]
    g.profile["_setting"] = setting
    if holdout_rms is None:  # judged by the caller (:func:`formula_instead`: the BIC against the selection)
        entry.update({"refitted": describe(g, f, K), "kept": True,
                      "note": "the network was not worth its parameters; its formula was kept on the BIC"})
        return g, entry
    rn, rf = holdout_rms(f), holdout_rms(g)
    kept = bool(rf <= rn)
    entry.update({"refitted": describe(g, f, K), "holdout_rms_noise_units": {"network": rn, "formula": rf},
                  "kept": kept})
    return (g if kept else None), entry


#: BIC difference below which two formulas are one explanation (Kass and Raftery 1995, J. Am.
#: Stat. Assoc. 90:773: "not worth more than a bare mention")
BIC_RESOLUTION = 2.0


def simplest_within(fitted: list[tuple[str, HypFit, dict]], K: int) -> tuple[str, HypFit, dict]:
    """The formula variant (name, fit, entry) to keep: of those within :data:`BIC_RESOLUTION` of
    the lowest BIC, the one with the fewest knees, rates and frequencies, then the fewest
    parameters, then the lowest BIC. A cosine whose fitted frequency puts its crest in the range
    is a parabola there; the data cannot tell them apart (the aircraft's extra drag: BIC 2279.39
    against 2279.42), and the one written without a fitted frequency says what was found."""
    best = min(h.bic(K) for _, h, _ in fitted)
    close = [v for v in fitted if v[1].bic(K) <= best + BIC_RESOLUTION]

    def nonlinear(h: HypFit) -> int:
        return sum(_n_knees(t) for t in h.terms if t.hyp.kind == "formula")

    return min(close, key=lambda v: (nonlinear(v[1]), sum(len(t.hyp.params) for t in v[1].terms), v[1].bic(K)))


def _n_knees(t: Term) -> int:
    """How many knees, rates and frequencies a formula term's hypothesis has among its parameters."""
    return sum(1 for p in t.hyp.params if re.search(r"_(knee|knee_low|knee_high|rate|omega)\d*$", p.name))


def _uses_knees(t: Term) -> bool:
    """Whether a formula term's hypothesis has a knee, rate or frequency among its parameters."""
    return _n_knees(t) > 0


#: every family of the formula library but the constant, x, x² and x z: a quadratic
NOT_QUADRATIC = tuple(n for n in FAMILIES if n not in ("x", "x^2", "x*z"))


def underlying_inputs(f: HypFit, slot: str) -> tuple[str, ...]:
    """The model variables (states, algebraic variables, controls; model order) the inputs of
    the network in ``slot`` are made of, when some input is an expression of them (a definition
    the diagnosis wrote in as a driver) and they are at most :data:`MAX_OWN_INPUTS`; else ()."""
    sl = f.spec.slots.get(slot)
    if sl is None or not sl.inputs:
        return ()
    m = f.fm.model
    variables = [v.name for vs in m.variables for v in vs]
    used: set[str] = set()
    derived = False
    for name, i in sl.inputs.items():
        names = me.names_in(i.expression if i.expression is not None else name) & set(variables)
        derived = derived or names != {name}
        used |= names
    out = tuple(v for v in variables if v in used)
    return out if derived and 0 < len(out) <= MAX_OWN_INPUTS else ()


def _variable_samples(f: HypFit, names: Sequence[str]) -> np.ndarray:
    """(M, len(names)) values of model variables along the fit's last predicted trajectories, in
    the order of :func:`_slot_samples`."""
    m = f.fm.model
    where = {v.name: (key, k) for vs, key in zip(m.variables, ("y", "z", "u")) for k, v in enumerate(vs)}
    cols = []
    for _, tr in f.objective.last_trajectories:
        B, N1 = tr.y.shape[:2]
        cols.append(np.stack([getattr(tr, where[n][0])[..., where[n][1]].reshape(B * N1) for n in names], axis=1))
    return np.concatenate(cols)


def _formula_variant(setting: Setting, f: HypFit, exclude: Sequence[str], underlying: bool = False
                     ) -> tuple[HypFit | None, dict]:
    """The formulas of ``f``'s neural terms from the library without ``exclude``, refitted through
    the dynamics and pruned (:func:`_pruned`). (the fit, or None, the report entry). ``underlying``:
    over the variables the network's inputs are made of (:func:`underlying_inputs`), where they
    differ from its inputs."""
    spec = f.spec
    units = {**{n: v.unit for n, v in spec.states.items()}, **{n: v.unit for n, v in spec.controls.items()},
             **{n: v.unit for n, v in spec.algebraic.items()}}
    terms, entries, formulas = list(f.terms), [], {}
    for k, t in enumerate(f.terms):
        if not t.hyp.modules:
            continue
        slot = t.hyp.modules[0]
        X, y = _slot_samples(f, slot)
        sl = next(s for s in f.fm.model.slots if s.name == slot)
        names, ranges = list(sl.input_names), np.array(sl.input_ranges, dtype=float)
        own = underlying_inputs(f, slot) if underlying else ()
        if own:
            names, X = list(own), _variable_samples(f, own)
            ranges = np.stack([X.min(axis=0), X.max(axis=0)], axis=1)
        try:
            form = fit_formula(X, y, names, ranges, units={**{n: units.get(n, "1") for n in names}, "output": sl.unit},
                               output=slot, exclude=exclude)
        except (ValueError, np.linalg.LinAlgError) as exc:
            entries.append({"slot": slot, "note": f"no formula: {exc}"})
            continue
        entry = {"slot": slot, "sampled": form.to_dict()}
        entries.append(entry)
        if form.is_empty:
            continue
        terms[k] = Term(formula_hypothesis(spec, f, t, form))
        formulas[k] = (t, entry["sampled"])
    if not any(t.hyp.kind == "formula" for t in terms):
        return None, {"formulas": entries}
    g = fit_terms(setting, terms, f, max_iterations=NEURAL_ITERATIONS)
    if g is None:
        return None, {"formulas": entries, "note": "the formula could not be refitted through the dynamics"}
    g, pruned = _pruned(setting, f, g, formulas)
    return g, {"formulas": entries, "pruned": pruned}


def _sub_formula(form: dict, parts: Sequence[str], values: dict) -> SimpleNamespace:
    """The formula ``form`` (``FormulaFit.to_dict()``) keeping only the terms ``parts``, its
    parameters started at ``values`` (name -> value: the slot-prefixed constants of the last fit)."""
    slot = form["output"]
    keep = set().union(*(me.names_in(p) for p in parts)) if parts else set()
    params = {n: {**v, "value": values.get(f"{slot}_{n}", v["value"])} for n, v in form["parameters"].items()
              if n in keep}
    return SimpleNamespace(expression=" + ".join(parts) if parts else "0", parameters=params)


#: a knee term of a formula (coefficient, function, input, knees), as the formula library writes it
_KNEE_TERM = re.compile(r"^(a\d+)\*(?:max\(0, (?P<up>\w+) - (?P<c_up>knee\d*)\)|max\(0, (?P<c_dn>knee\d*) - (?P<dn>\w+)\)"
                        r"|(?:min|max)\((?P<sat>\w+), knee\d*\)|clip\((?P<clip>\w+), knee_low\d*, knee_high\d*\))$")


#: a curved term that is a straight line when its rate or frequency is small: a exp(k x) ≈ a + a k x,
#: a sin(ω x) ≈ a ω x
_CURVED_TERM = re.compile(r"^(a\d+)\*(?:exp\((?P<rate>rate\d*)\*(?P<ex>\w+)\)|sin\((?P<omega>omega\d*)\*(?P<sx>\w+)\))$")


def _straightened(parts: Sequence[str], form: dict, values: dict, std: dict | None = None
                  ) -> list[tuple[str, list[str], dict]]:
    """Trials that replace a knee term (a ramp, a saturation, a clip) by the straight line it is
    when its knees have left the range the data visit (the refit through the dynamics may take
    them there: the term is then linear on the data and its knee not identified): ``a*x``, the
    ramp's offset moved into the constant (so only in a formula that has one). Likewise an
    exponential or a sine whose rate or frequency the refit took towards zero (a supercapacitor's
    leakage −0.2 vc came out as c0 + a1 exp(k vc) with c0 = −a1 = 70 ± 270 and k = 0.003 ± 0.01):
    ``a*x`` started at a k (and c0 + a) or a ω, offered only where the recordings cannot tell the
    rate or frequency from zero (``std``, the last fit's 1σ by name: None, or |k| < 2σ; without
    ``std``, always). Each trial: (the term replaced, the new terms, start values); the BIC
    decides, as for a dropped term."""
    slot, out = form["output"], []
    for j, text in enumerate(parts):
        m = _CURVED_TERM.match(text)
        if m is None:
            continue
        a, x = m.group(1), m.group("ex") or m.group("sx")
        coef, start = values.get(f"{slot}_{a}"), dict(values)
        name = f"{slot}_{m.group('rate') or m.group('omega')}"
        if std is not None and name in std and std[name] is not None and \
                abs(values.get(name, 0.0)) >= 2.0 * std[name]:
            continue  # a curvature the data identify
        if m.group("rate"):
            if "c0" not in parts or coef is None or f"{slot}_c0" not in values:
                continue
            start[f"{slot}_{a}"] = coef * values.get(f"{slot}_{m.group('rate')}", 0.0)
            start[f"{slot}_c0"] = values[f"{slot}_c0"] + coef
        elif coef is not None:
            start[f"{slot}_{a}"] = coef * values.get(f"{slot}_{m.group('omega')}", 0.0)
        out.append((f"{text} -> {a}*{x}", [*parts[:j], f"{a}*{x}", *parts[j + 1:]], start))
    if "c0" not in parts:
        return out
    for j, text in enumerate(parts):
        m = _KNEE_TERM.match(text)
        if m is None:
            continue
        a, x = m.group(1), next(m.group(g) for g in ("up", "dn", "sat", "clip") if m.group(g))
        start = dict(values)
        coef, c0 = values.get(f"{slot}_{a}"), values.get(f"{slot}_c0")
        if m.group("up") and coef is not None and c0 is not None:  # a (x - c) = a x - a c
            start[f"{slot}_c0"] = c0 - coef * values.get(f"{slot}_{m.group('c_up')}", 0.0)
        elif m.group("dn") and coef is not None and c0 is not None:  # a (c - x) = -a x + a c
            start[f"{slot}_{a}"] = -coef
            start[f"{slot}_c0"] = c0 + coef * values.get(f"{slot}_{m.group('c_dn')}", 0.0)
        out.append((f"{text} -> {a}*{x}", [*parts[:j], f"{a}*{x}", *parts[j + 1:]], start))
    return out


def _pruned(setting: Setting, f: HypFit, g: HypFit, formulas: dict[int, tuple[Term, dict]]
            ) -> tuple[HypFit, list[dict]]:
    """Backward elimination of formula terms through the dynamics (and knees straightened:
    :func:`_straightened`).

    The formula was chosen on samples of the network, which carry no measurement noise, so every
    term that bends it closer to the network looks worth its parameters there. On the recordings a
    term stays only if dropping it raises the BIC (χ² + P log K over the data): each round refits
    the formula without each of its terms in turn (from the current fit) and drops the one whose
    removal lowers the BIC most, until none does; the terms whose parameters the recordings do
    not identify (:meth:`HypFit.std` None) are also tried away together, as one trial (a group
    that cancels cannot leave one by one). ``formulas``: position in ``g.terms`` -> (the
    network's term in ``f``, the sampled formula as a dict). Returns the fit and every trial."""
    K, path = setting.K, []
    parts = {k: list(form["terms"]) for k, (_, form) in formulas.items()}
    while True:
        best = None
        sd = g.std()
        for k, (neural_term, form) in formulas.items():
            if len(parts[k]) <= 1:
                continue
            # each term alone, then every term the recordings do not identify at once: terms that
            # cancel each other (two sines of nearly one frequency with huge opposite amplitudes
            # standing in for a line) can only leave together; then knees straightened
            lost = [q for q in parts[k] if any(sd.get(f"{form['output']}_{n}", 0.0) is None
                                               for n in me.names_in(q) & set(form["parameters"]))]
            trials = [(dropped, parts[k][:j] + parts[k][j + 1:], g.named()) for j, dropped in enumerate(parts[k])]
            if 1 < len(lost) < len(parts[k]):
                trials.append((" + ".join(lost), [q for q in parts[k] if q not in lost], g.named()))
            trials += _straightened(parts[k], form, g.named(), sd)
            for dropped, rest, values in trials:
                hyp = formula_hypothesis(setting.spec, f, neural_term, _sub_formula(form, rest, values))
                h = fit_terms(setting, g.terms[:k] + [Term(hyp)] + g.terms[k + 1:], g, max_iterations=15)
                d = None if h is None else float(delta_bic(g, h, K))
                path.append({"formula": form["output"], "dropped": dropped, "delta_bic": d, "accepted": False})
                if d is not None and d > 0 and (best is None or d > best[0]):
                    best = (d, h, k, rest, path[-1])
        if best is None:
            return g, path
        _, g, k, parts[k], row = best
        row["accepted"] = True


