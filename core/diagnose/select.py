"""Stepwise selection of effects: score-test screening, nonlinear fits, BIC, ambiguity, separating experiments.

1. Every candidate is scored from the linearisation (:func:`semidae.core.diagnose.locate.score_candidate`).
2. The most promising (by linearised ΔBIC; at most ``n_fit`` of them) are fitted through the
   dynamics (RTRL + LM, initial states re-estimated). Evidence: LR = χ²_nominal − χ²_effect
   (2 Δ log-likelihood, noise estimated from the data) and ΔBIC = BIC_nominal − BIC_effect.
3. Forward step: with the best hypothesis fitted, the remaining candidates are scored on its
   residual orthogonal to its Jacobian; the best is added when its score passes the Bonferroni
   χ² threshold and the joint fit lowers the BIC by more than ``min_dbic``. Up to ``max_effects``.
4. Two explanations whose ΔBIC differ by less than ``ambiguity_dbic`` are *ambiguous*; a
   separating experiment is proposed by simulating both fitted models on other α programs and
   reporting where their predictions differ most (in noise units).

The rules the model-file diagnosis (:mod:`semidae.core.diagnose.model_diagnosis`) shares with this
module: candidates are ranked by :func:`linearised_dbic`, and a fit joins an explanation when
:func:`improves` (ΔBIC > :data:`MIN_DBIC`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Callable, Sequence

import numpy as np
from semidae.core.diagnose import chi2

from semidae.core.common.progress import Progress, scaled, silent
from semidae.core.numerics.dae import DEG, SemidaeError
from semidae.core.diagnose.effects import Candidate, fitted_names, physical_parameters
from semidae.core.diagnose.labels import parameter_label
from semidae.core.diagnose.locate import Score, Screening, score_candidate
from semidae.core.diagnose.residuals import FitResult, HypothesisObjective, Term, fit


#: ΔBIC by which an effect must lower the BIC to join an explanation (Kass & Raftery 1995: above 6
#: is strong evidence)
MIN_DBIC = 6.0


def linearised_dbic(gain: float, n_params: int, K: int) -> float:
    """The ΔBIC a candidate promises from its score test: χ² gain − P log K (K data rows); the
    order in which candidates are worth a nonlinear fit."""
    return gain - n_params * np.log(K)


def improves(dbic: float | None, min_dbic: float = MIN_DBIC) -> bool:
    """The selection's rule: a fit that exists (``dbic`` not None) and lowers the BIC by more than ``min_dbic``."""
    return dbic is not None and dbic > min_dbic


@dataclass
class Explained:
    """A fitted hypothesis and its evidence against the nominal fit."""

    terms: list[Term]
    fit: FitResult
    lr: float
    dbic: float
    seconds: float

    @property
    def key(self) -> str:
        return "+".join(t.cand.key for t in self.terms)

    @property
    def ids(self) -> list[str]:
        return [t.cand.id for t in self.terms]


def _start_theta(obj: HypothesisObjective, base: FitResult, prev: "Explained | None" = None) -> np.ndarray:
    th = obj.initial_theta(base.theta[base.objective.init_slice()])
    if prev is not None:  # carry the parameters of terms already fitted
        names_new = obj.parameter_names()
        names_old = prev.fit.objective.parameter_names()
        old = dict(zip(names_old, prev.fit.theta))
        for k, nm in enumerate(names_new):
            if nm in old:
                th[k] = old[nm]
    return th


def fit_terms(nominal_fit: FitResult, terms: list[Term], start: dict | None = None, prev: Explained | None = None,
              max_iterations: int = 12) -> Explained | None:
    """Fit nominal + terms through the dynamics; None when the fit fails numerically."""
    t0 = time.perf_counter()
    o0 = nominal_fit.objective
    try:
        obj = HypothesisObjective(o0.nominal, terms, o0.recs, o0.sigma, start=start or {},
                                  init_prior_sigma=o0.init_prior_sigma, **o0.weighting())
        th = _start_theta(obj, nominal_fit if prev is None else prev.fit, prev)
        f = fit(obj, th, max_iterations=max_iterations, ftol=1e-4)
    except (SemidaeError, ValueError, np.linalg.LinAlgError):
        return None
    lr = nominal_fit.chi2 - f.chi2
    return Explained(terms, f, lr, nominal_fit.bic - f.bic, time.perf_counter() - t0)


def _start_for(score: Score) -> dict:
    if score.cand.id == "actuator_lag":
        T = float(np.clip(0.3 * (score.coef[0] if len(score.coef) else 1.0), 0.05, 5.0))
        return {"actuator_time_constant": T}
    return {}


@dataclass
class Selection:
    """What :func:`stepwise` found: the single-effect fits (best first), the final hypothesis
    (None when no single effect pays its parameters), and each step of the forward selection."""

    singles: list[Explained]
    best: Explained | None
    path: list[dict]


def _first_candidates(scores: list[Score], K: int, n_fit: int) -> list[Score]:
    """The candidates worth a nonlinear fit: the best variant of each effect id (a richer variant
    only when it beats the simpler one clearly), the best two sensor biases, within half the top gain."""
    def worth(s: Score) -> float:
        return linearised_dbic(s.gain, s.n_params, K)

    per_id: dict[str, Score] = {}
    for s in sorted(scores, key=lambda s: -worth(s)):
        cur = per_id.get(s.cand.id)
        if cur is None:
            per_id[s.cand.id] = s
        elif s.cand.id != "sensor_bias" and s.n_params < cur.n_params and \
                cur.gain - s.gain < 10 + (cur.n_params - s.n_params) * np.log(K):
            per_id[s.cand.id] = s
    firsts = list(per_id.values())
    # sensor biases on several channels are separate candidates: keep the best two
    biases = sorted([s for s in scores if s.cand.id == "sensor_bias"], key=lambda s: -s.gain)[:2]
    firsts += [b for b in biases if b not in firsts]
    firsts.sort(key=lambda s: -worth(s))
    top_gain = firsts[0].gain if firsts else 0.0
    return [s for s in firsts if s.gain >= 0.5 * top_gain][:n_fit] or firsts[:1]


def budget_row(stage: str, skipped: Sequence[str], budget_s: float) -> dict:
    """The selection path's row for a search the CPU budget stopped (``skipped``: the candidate ids
    not tried). The budget is a safety valve, not part of the method: where it acts, the result
    depends on the machine's speed, so the report says so (:func:`budget_warnings`)."""
    return {"step": "budget", "stage": stage, "skipped": list(skipped), "budget_cpu_s": float(budget_s)}


def budget_warnings(path: Sequence[dict]) -> list[str]:
    """report.json ``warnings`` for every search the CPU budget stopped (rows of :func:`budget_row`)."""
    return [f"the CPU budget ({r['budget_cpu_s']:.0f} s) stopped the {r['stage']} before "
            f"{len(r['skipped'])} candidate(s) ({', '.join(r['skipped'][:6])}{', …' if len(r['skipped']) > 6 else ''}): "
            "on a faster machine, or with a larger budget, the choice may differ"
            for r in path if r.get("step") == "budget"]


def _fit_singles(nominal_fit: FitResult, to_fit: list[Score], budget: Callable[[], bool], max_iterations: int,
                 say: Progress, path: list[dict], budget_s: float) -> list[Explained]:
    """Each candidate fitted alone through the dynamics, best ΔBIC first; a mid-flight onset refined.
    Where the CPU budget (``budget_s``) stops the fits, a :func:`budget_row` goes to ``path``."""
    singles: list[Explained] = []
    for k, s in enumerate(to_fit):
        if budget() and singles:
            path.append(budget_row("single fits", [c.cand.key for c in to_fit[k:]], budget_s))
            break
        say(k / (len(to_fit) + 1), f"fitting {s.cand.key}")
        ex = fit_terms(nominal_fit, [Term(s.cand, s.onset_s)], _start_for(s), max_iterations=max_iterations)
        if ex is not None:
            singles.append(ex)
    singles.sort(key=lambda e: -e.dbic)
    if singles and any(t.onset_s is not None for t in singles[0].terms):
        say(len(to_fit) / (len(to_fit) + 1), "refining the onset")
        singles[0] = refine_onset(singles[0], nominal_fit, max_iterations=max_iterations)
        singles.sort(key=lambda e: -e.dbic)
    return singles


def _forward_select(best: Explained, nominal_fit: FitResult, sc: Screening, scores: list[Score], *, max_effects: int,
                    min_dbic: float, level: float, budget: Callable[[], bool], max_iterations: int,
                    path: list[dict], say: Progress, budget_s: float) -> Explained:
    """Add effects one at a time while one passes the score test and lowers the BIC by ``min_dbic``
    (a :func:`budget_row` in ``path`` where the CPU budget ``budget_s`` stops the search)."""
    m = len(scores)
    n_onsets = max(1, min(sc.n_rows) - 15)  # onset positions searched (api.diagnose's score test)
    while len(best.terms) < max_effects:
        if budget():
            used = set(best.ids)
            path.append(budget_row("forward selection", sorted({s.cand.key for s in scores if s.cand.id not in used}),
                                   budget_s))
            break
        used = set(best.ids)
        r0, Q = sc.refit_basis(best.fit)  # the screening's columns are data rows only
        sc2 = replace(sc, r0=r0, Q=Q)
        cands = [s.cand for s in scores if s.cand.id not in used or
                 (s.cand.id == "sensor_bias" and s.cand.key not in [t.cand.key for t in best.terms])]
        rescored = []
        for c in cands:
            if c.id == "actuator_lag" and "__lag__" not in sc.X:
                continue
            s2 = score_candidate(sc2, c)
            # Bonferroni over candidates and, for a mid-flight onset, over the onset times searched
            # (as the detection's score test does)
            thr = chi2.ppf(1 - level / (m * (n_onsets if s2.onset_s is not None else 1)), s2.n_params)
            if s2.gain > thr:
                rescored.append(s2)
        if not rescored:
            path.append({"step": len(best.terms) + 1, "candidate": None, "note": "no candidate passes the score test"})
            break
        rescored.sort(key=lambda s: -linearised_dbic(s.gain, s.n_params, sc.K))
        added = False
        for s2 in rescored[:2]:
            say(len(best.terms) / max_effects, f"fitting {best.key} + {s2.cand.key}")
            start = _start_for(s2)
            for t in best.terms:
                if t.cand.id == "actuator_lag":
                    start["actuator_time_constant"] = float(best.fit.objective.model.constant("actuator_time_constant"))
            ex = fit_terms(nominal_fit, best.terms + [Term(s2.cand, s2.onset_s)], start, prev=best,
                           max_iterations=max_iterations)
            d = None if ex is None else float(best.fit.bic - ex.fit.bic)
            path.append({"step": len(best.terms) + 1, "candidate": s2.cand.key, "score_gain": float(s2.gain),
                         "delta_bic": d, "accepted": improves(d, min_dbic)})
            if improves(d, min_dbic):
                best = ex
                added = True
                break
        if not added:
            break
    return best


def _simplify(best: Explained, nominal_fit: FitResult, scores: list[Score], *, budget: Callable[[], bool],
              max_iterations: int, path: list[dict], say: Progress, budget_s: float) -> Explained:
    """A richer shape variant is replaced by the simpler one when that has the lower BIC (a
    :func:`budget_row` in ``path`` for the variants the CPU budget ``budget_s`` leaves untried)."""
    by_key = {s.cand.key: s.cand for s in scores}
    for k, t in enumerate(list(best.terms)):
        simpler = SIMPLER.get(t.cand.key)
        if simpler in by_key and budget():
            path.append(budget_row("simplification", [simpler], budget_s))
        elif simpler in by_key:
            terms = list(best.terms)
            terms[k] = Term(by_key[simpler], t.onset_s)
            say(1.0, f"trying the simpler {simpler}")
            ex = fit_terms(nominal_fit, terms, prev=best, max_iterations=max_iterations)
            ok = ex is not None and ex.fit.bic < best.fit.bic
            path.append({"step": "simplify", "candidate": simpler, "replaces": t.cand.key,
                         "delta_bic": None if ex is None else float(best.fit.bic - ex.fit.bic), "accepted": ok})
            if ok:
                best = ex
    return best


def stepwise(nominal_fit: FitResult, sc: Screening, scores: list[Score], *, n_fit: int = 3, max_effects: int = 3,
             min_dbic: float = MIN_DBIC, level: float = 1e-3, budget_s: float = 45.0, max_iterations: int = 8,
             progress: Progress | None = None) -> Selection:
    """Single-effect fits of the top candidates and the forward-selected final hypothesis.

    Steps: the candidates worth a fit (:func:`_first_candidates`), each fitted alone
    (:func:`_fit_singles`), forward selection from the best (:func:`_forward_select`), then
    simpler shape variants tried (:func:`_simplify`). ``budget_s`` is CPU time (wall time depends
    on the machine's load); the simplification may use up to 1.5 budgets.
    """
    t_start = time.process_time()
    say = progress or silent
    path: list[dict] = []
    to_fit = _first_candidates(scores, sc.K, n_fit)
    singles = _fit_singles(nominal_fit, to_fit, lambda: time.process_time() - t_start > budget_s,
                           max_iterations, scaled(say, 0.0, 0.5), path, budget_s)
    if not singles or not improves(singles[0].dbic, min_dbic):
        return Selection(singles, None, path)
    best = _forward_select(singles[0], nominal_fit, sc, scores, max_effects=max_effects, min_dbic=min_dbic,
                           level=level, budget=lambda: time.process_time() - t_start >= budget_s,
                           max_iterations=max_iterations, path=path, say=scaled(say, 0.5, 0.9), budget_s=budget_s)
    best = _simplify(best, nominal_fit, scores, budget=lambda: time.process_time() - t_start >= 1.5 * budget_s,
                     max_iterations=max_iterations, path=path, say=scaled(say, 0.9, 1.0), budget_s=1.5 * budget_s)
    return Selection(singles, best, path)


def refine_onset(ex: Explained, nominal_fit: FitResult, span_s: float = 2.0, max_iterations: int = 8) -> Explained:
    """Re-time the onset around the linearised estimate (large effects bias the linear profile).

    Each shifted onset costs one simulation: its χ² after a Gauss–Newton correction of every
    parameter with the fitted Jacobian, χ²(k) ≈ ‖(I − Q Qᵀ) r_k‖² (Q spans J). The best shift is refitted.
    """
    obj, f = ex.fit.objective, ex.fit
    Q = np.linalg.qr(f.jacobian)[0]
    best_terms = None
    for j, t in enumerate(obj.terms):
        if t.onset_s is None:
            continue
        dt = obj.recs[0].dt_s
        base = t.onset_s
        n_min = min(r.n_steps for r in obj.recs)
        trials = {}
        for k in range(-int(round(span_s / dt)), int(round(span_s / dt)) + 1, 2):
            o = base + k * dt
            if not dt < o < (n_min - 2) * dt:
                continue
            obj.terms[j] = Term(t.cand, o)
            obj._cache = None
            try:
                r, _ = obj.residuals(f.theta)
            except SemidaeError:
                continue
            rp = r - Q @ (Q.T @ r)
            trials[o] = float(rp @ rp)
        obj.terms[j] = t
        obj._cache = None
        if trials:
            o_best = min(trials, key=trials.get)
            # one-sample resolution around the best even step
            for o in (o_best - dt, o_best + dt):
                if dt < o < (n_min - 2) * dt and o not in trials:
                    obj.terms[j] = Term(t.cand, o)
                    obj._cache = None
                    try:
                        r, _ = obj.residuals(f.theta)
                        rp = r - Q @ (Q.T @ r)
                        trials[o] = float(rp @ rp)
                    except SemidaeError:
                        pass
            obj.terms[j] = t
            obj._cache = None
            o_best = min(trials, key=trials.get)
            if abs(o_best - base) > 1e-9:
                best_terms = [Term(u.cand, u.onset_s) for u in obj.terms]
                best_terms[j] = Term(t.cand, float(o_best))
    if best_terms is None:
        return ex
    new = fit_terms(nominal_fit, best_terms, prev=ex, max_iterations=max_iterations,
                    start=_start_like(ex))
    return new if new is not None and new.fit.chi2 < ex.fit.chi2 else ex


def _start_like(ex: Explained) -> dict:
    start = {}
    for t in ex.terms:
        if t.cand.id == "actuator_lag":
            start["actuator_time_constant"] = float(ex.fit.objective.model.constant("actuator_time_constant"))
    return start


#: richer variant -> simpler variant of the same id
SIMPLER = {"lift_coefficient:ripple": "lift_coefficient:scale"}


def describe_terms(ex: Explained, nominal) -> list[dict]:
    """Report entries for each term of a fitted hypothesis (parameters with Fisher std)."""
    obj, f = ex.fit.objective, ex.fit
    names = obj.parameter_names()
    vals = dict(zip(names, f.theta))
    stds = dict(zip(names, f.std()))
    out = []
    for t in ex.terms:
        v = {nm: vals[nm] for nm, _ in fitted_names(obj.model, t.cand) if nm in vals}
        s = {nm: stds[nm] for nm in v}
        try:
            params, text = physical_parameters(t.cand, v, s, nominal)
        except KeyError:
            params, text = {k: {"value": float(x), "std": float(s.get(k, np.nan)), "unit": ""} for k, x in v.items()}, \
                t.cand.meaning
        entry_shape = None
        if t.cand.id in ("lift_coefficient", "drag_coefficient"):
            from semidae.core.models.description import build_model
            from semidae.core.diagnose.effects import coefficient_shape
            entry_shape = coefficient_shape(obj.model, t.cand.id, build_model(nominal)[0])
        if t.onset_s is not None:
            params["onset_s"] = {"value": float(t.onset_s), "std": None, "unit": "s from the first sample"}
            text += f", from {t.onset_s:.1f} s after the first sample"
        for name, entry in params.items():
            entry["label"] = parameter_label(name)
        out.append({"effect": t.cand.id, "variant": t.cand.variant, "description": f"{t.cand.meaning}: {text}",
                    "parameters": params})
        if t.cand.variant == "formula":  # the closed form a neural term became (neural_formula)
            out[-1]["formula"] = text
        if entry_shape is not None:
            out[-1]["shape"] = entry_shape
            if t.cand.variant == "neural":
                k = int(np.argmax(np.abs(entry_shape["delta"])))
                out[-1]["description"] += (f"; largest change {entry_shape['delta'][k]:+.3g} at α = "
                                           f"{entry_shape['alpha_deg'][k]:.1f}°")
    return out


#: alternative α programs used to separate two explanations
def _programs(n_steps: int, dt: float) -> dict[str, np.ndarray]:
    from semidae.core.data.signals import make_signal

    return {
        "random steps 30–45°": make_signal("steps", n_steps, seed=101, low_deg=30.0, high_deg=45.0, dt_s=dt),
        "random steps 55–70°": make_signal("steps", n_steps, seed=102, low_deg=55.0, high_deg=70.0, dt_s=dt),
        "doublets about 50°": make_signal("doublet", n_steps, seed=103, dt_s=dt),
        "polyharmonic 38–65°": make_signal("polyharmonic", n_steps, seed=104, dt_s=dt),
    }


def separating_experiment(a: Explained, b: Explained, recorded: list[str]) -> dict:
    """Where the two fitted models' predictions differ most, over alternative α programs (noise units)."""
    from semidae.core.flayer.simulate import simulate

    r0 = a.fit.objective.recs[0]
    progs = _programs(r0.n_steps, r0.dt_s)
    u = np.stack(list(progs.values()))[:, :, None] * DEG
    outs = []
    sig = a.fit.objective.sigma
    from semidae.core.learning.train import DEFAULT_SIGMA
    for ex in (a, b):
        obj = ex.fit.objective
        obj.set_theta(ex.fit.theta)
        y0 = obj.setup.y0.copy()
        y0[[0, 1, 2, 3, 5]] = ex.fit.theta[obj.init_slice()][:5]
        try:
            tr = simulate(obj.model, u, y0, t0=r0.t0_s, h=r0.dt_s, stages=obj.setup.stages, form=obj.setup.form)
        except SemidaeError:
            return {"note": "one of the models cannot fly the alternative programs"}
        cols = {c: tr.channel(c) for c in DEFAULT_SIGMA}
        for q, (ch, _j) in enumerate(obj.offsets):
            cols[ch] = cols[ch] + ex.fit.theta[obj.n_model + q]
        outs.append(cols)
    table = []
    for k, name in enumerate(progs):
        for c in DEFAULT_SIGMA:
            d = outs[0][c][k] - outs[1][c][k]
            table.append((float(np.sqrt(np.mean((d - d[0]) ** 2)) / sig.get(c, DEFAULT_SIGMA[c])), name, c))
    table.sort(reverse=True)
    best = table[0]
    unrec = sorted({c for _, _, c in table[:5]} - set(recorded))
    text = (f"fly {best[1]} and record {best[2]}: the two fitted models then differ by {best[0]:.2g} σ RMS "
            f"(after removing the initial offset)")
    if unrec:
        text += f"; channels not recorded now that would help: {', '.join(unrec)}"
    if best[0] < 1.0:
        text = ("no α program tried separates them (< 1 σ): they are confounded in this flight; an independent "
                "measurement is needed (e.g. air data for density, a weighed mass, a wind-tunnel C_L)")
    return {"text": text, "best": {"program": best[1], "channel": best[2], "rms_noise_units": best[0]},
            "top": [{"program": n, "channel": c, "rms_noise_units": v} for v, n, c in table[:5]]}
