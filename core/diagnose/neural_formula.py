"""From a neural term of a fitted hypothesis to a formula, refitted through the dynamics.

When the diagnosis explains a mismatch with a neural module (a network added to a slot's law,
or an additive network in a state equation), the network is a shape, not an answer. This step
turns it into a closed form:

1. **Samples.** The slot's inputs along the fitted trajectories of every recording (the points
   the data constrained the network at; distinct points counted, each weighted by how often it
   was visited) and the network's contribution there: Δ(x) = module(x) − base law(x).
2. **Formula.** :func:`semidae.core.diagnose.formula.fit_formula` over the slot's input names:
   the sparsest formula of the candidate library that explains the samples (extended BIC).
3. **Refit through the dynamics.** The network is replaced by a ``formula`` module
   (:class:`semidae.core.modules.laws.FormulaLaw`) whose parameters start at the values of step 2
   and are fitted to the recordings with the rest of the hypothesis (RTRL + LM, initial states
   re-estimated): their values and standard errors are the data's, not the network's.
4. **Kept** when it predicts the holdouts no worse than the network (RMS over channels in noise
   units, formula ≤ network); without holdouts, when its BIC is no worse. A network that
   interpolates wildly between the points it was fitted at loses to its formula on the holdout.

Reference for the idea: symbolic regression of learned terms in universal differential equations
(Rackauckas et al. 2020, arXiv:2001.04385, §2.1: a neural term recovered as a sparse regression
(SINDy) over a library of candidate functions).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from semidae.core.diagnose.effects import formula_candidate
from semidae.core.diagnose.formula import fit_formula
from semidae.core.diagnose.residuals import EST_STATES, FitResult, Term, first_row_state
from semidae.core.diagnose.select import Explained, fit_terms
from semidae.core.flayer.simulate import simulate


def is_neural(cand) -> bool:
    """A candidate whose fitted module is a network (a neural slot module or a neural correction)."""
    return cand.variant == "neural" or cand.id == "neural_correction"


def slot_samples(f: FitResult, slot: str) -> np.ndarray:
    """The inputs (M, k) of ``slot``'s module at every sample of the fitted trajectories (SI).

    Each recording is simulated at the fit's parameters and initial states (the terms active from
    the start; an onset only changes which parameters act when)."""
    obj = f.objective
    obj.set_theta(f.theta)
    model = obj.model
    th_init = f.theta[obj.init_slice()].reshape(len(obj.recs), -1)
    out = []
    for i, r in enumerate(obj.recs):
        y0 = first_row_state(r, obj.nominal)
        y0[list(EST_STATES)] = th_init[i]
        if model.n_y > len(y0):
            y0 = np.concatenate([y0, np.full(model.n_y - len(y0), np.nan)])
        tr = simulate(model, r.alpha_rad[None, :, None], y0[None], t0=np.array([r.t0_s]), h=r.dt_s,
                      stages=obj.setup.stages, form=obj.setup.form)
        t = r.t0_s + r.dt_s * np.arange(r.n_steps + 1)
        out.append(model.slot_input_values(t, tr.y[0], tr.z[0], tr.u[0])[slot])
    return np.concatenate(out, axis=0)


def _input_units(model, names) -> dict[str, str]:
    """SI units of slot inputs named like the model's variables (degrees are radians inside)."""
    units = {"tau": "s"}
    for group in model.variables:
        for v in group:
            units[v.name] = "rad" if v.unit == "deg" else v.unit
    return {n: units.get(n, "") for n in names}


def neural_to_formula(nominal_fit: FitResult, best: Explained, holdout_rms: Callable[[Explained], float | None],
                      say=lambda f, m: None) -> tuple[Explained, list[dict]]:
    """Each neural term of ``best`` turned into a formula and refitted (see the module docstring).

    ``holdout_rms(ex)``: RMS over the holdout channels in noise units of a hypothesis, or None
    without holdouts. Returns the (possibly) new best hypothesis and one report entry per
    neural term: the formula fitted to the network's samples, the refitted formula, the
    comparison and whether it was kept.
    """
    reports = []
    for k, t in enumerate(list(best.terms)):
        if not is_neural(t.cand):
            continue
        slot = t.cand.fit_modules[0]
        f = best.fit
        model = f.objective.model
        say(0.8, f"a formula for the neural term in {slot}")
        f.objective.set_theta(f.theta)
        X = slot_samples(f, slot)
        pts, counts = np.unique(np.round(X, 12), axis=0, return_counts=True)
        mod = model.modules[slot]
        base = getattr(mod, "base", None)
        delta = mod.value(pts) - (base.value(pts) if base is not None else 0.0)
        sl = model.slot(slot)
        names = list(sl.input_names)
        units = {**_input_units(model, names), "output": sl.unit}
        entry: dict = {"slot": slot, "inputs": names, "samples": int(len(pts)),
                       "samples_note": "distinct points of the slot's inputs along the fitted trajectories, "
                                       "each weighted by how often it was visited"}
        if len(pts) < 8:
            reports.append({**entry, "kept": False, "reason": f"only {len(pts)} distinct input points"})
            continue
        ranges = np.column_stack([pts.min(0), pts.max(0)])
        ff = fit_formula(pts, delta, names, ranges, units=units, weights=counts, output=f"Δ{sl.symbol}")
        entry["from_network"] = {"expression": ff.expression, "description": ff.describe(), "rmse": ff.rmse,
                                 "parameters": ff.parameters}
        if ff.is_empty:
            reports.append({**entry, "kept": False, "reason": "no formula of the library explains the network"})
            continue
        cand = formula_candidate(t.cand, ff)
        terms = list(best.terms)
        terms[k] = Term(cand, t.onset_s)
        say(0.82, f"refitting {ff.expression} through the dynamics")
        ex = fit_terms(nominal_fit, terms, prev=best, max_iterations=15)
        if ex is None:
            reports.append({**entry, "kept": False, "reason": "the refit through the dynamics failed"})
            continue
        h_net, h_formula = holdout_rms(best), holdout_rms(ex)
        if h_net is not None and h_formula is not None:
            kept = bool(h_formula <= h_net)
            rule = (f"holdout RMS {h_formula:.4g} (formula) vs {h_net:.4g} (network) noise units: "
                    f"kept when the formula's is no larger")
        else:
            kept = bool(ex.fit.bic <= best.fit.bic)
            rule = f"no holdout: BIC {ex.fit.bic:.1f} (formula) vs {best.fit.bic:.1f} (network): kept when no larger"
        from semidae.core.diagnose.select import describe_terms

        refit = describe_terms(ex, nominal_fit.objective.nominal)[k]
        entry.update({"expression": ff.expression, "description": refit["description"],
                      "parameters": refit["parameters"], "kept": kept, "rule": rule,
                      "holdout_rms_noise_units": {"network": h_net, "formula": h_formula},
                      "bic": {"network": float(best.fit.bic), "formula": float(ex.fit.bic)}})
        reports.append(entry)
        if kept:
            best = ex
    return best, reports
