"""Diagnosis entry points: :func:`diagnose` (recordings in, report dict out) and :func:`diagnose_to_dir`.

Pipeline: noise levels from the data → nominal fit (initial states re-estimated) → one
linearised screening pass (score tests, onset profiles, equation × time map, drivers) →
detection (two stated tests, :mod:`semidae.core.diagnose.detect`) → nonlinear fits of the promising
effects and forward selection (:mod:`semidae.core.diagnose.select`) → neural correction when the library
leaves a significant mismatch (:mod:`semidae.core.diagnose.neural`) → a neural term written as a
formula and refitted, kept when it predicts the holdout no worse (:mod:`semidae.core.diagnose.neural_formula`)
→ holdout predictions by the
nominal and the corrected model (initial states re-estimated on the whole holdout, effect
parameters frozen) → report.
"""

from __future__ import annotations

import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Sequence

import numpy as np

from semidae.core.common.progress import Progress, scaled, silent
from semidae.core.numerics.dae import DEG
from semidae.core.models.description import ModelDescription, default_description, describe_model, parse_description
from semidae.core.diagnose import detect, locate, outliers
from semidae.core.diagnose.noise import MODES as NOISE_MODES, Prewhitener, innovation_likelihood, noise_models
from semidae.core.diagnose.neural_formula import is_neural, neural_to_formula
from semidae.core.diagnose.effects import library
from semidae.core.diagnose.residuals import (EST_STATES, FitResult, HypothesisObjective, Term, channel_strides, fit,
                                             initial_state_prior, parameter_covariance, pooled_noise, residual_noise)
from semidae.core.diagnose.regression import nuisance_basis
from semidae.core.diagnose.select import Explained, budget_warnings, describe_terms, separating_experiment, stepwise
from semidae.core.learning.train import Recorded, levenberg_marquardt, recorded_from

AMBIGUITY_DBIC = 6.0


class _InitOnly:
    """An objective over the initial states only (model parameters and offsets frozen)."""

    def __init__(self, obj: HypothesisObjective, theta: np.ndarray):
        self.obj, self.theta = obj, np.asarray(theta, float).copy()
        self.sl = obj.init_slice()

    def residuals(self, th_init, jacobian=False):
        th = self.theta.copy()
        th[self.sl] = th_init
        r, J = self.obj.residuals(th, jacobian)
        return r, (J[:, self.sl] if jacobian else None)


def _predictions_from_fit(f: FitResult) -> list[dict]:
    """Predictions per recording and channel recovered from the fit's residual (no simulation)."""
    obj = f.objective
    res = f.data_residual()
    out, pos = [], 0
    for r in obj.recs:
        d = {}
        for c in sorted(r.observed):
            m = len(r.observed[c])
            d[c] = res[pos:pos + m] * obj.sigma[c] + r.observed[c]
            pos += m
        out.append(d)
    return out


def _channel_errors(f: FitResult, truth: list[dict] | None = None) -> dict:
    obj = f.objective
    preds = _predictions_from_fit(f)
    out = {}
    for c in obj.channels:
        e, et = [], []
        for i, r in enumerate(obj.recs):
            if c in r.observed:
                e.append((preds[i][c] - r.observed[c]) / obj.sigma[c])
                if truth is not None and c in truth[i]:
                    et.append((preds[i][c] - truth[i][c]) / obj.sigma[c])
        e = np.concatenate(e)
        out[c] = {"rms_noise_units": float(np.sqrt(np.mean(e[np.isfinite(e)] ** 2)))}  # present samples
        if et:
            out[c]["rms_vs_truth_noise_units"] = float(np.sqrt(np.mean(np.concatenate(et) ** 2)))
    return out


def _initial_state_shifts(f: FitResult) -> list[dict]:
    """Per recording and estimated state: the fitted initial value's shift from the prior centre,
    in boundary units and in prior σ (a shift of several σ says the start, or an unrecorded state,
    is doing the work of an effect)."""
    from semidae.core.models.reentry import STATES

    obj = f.objective
    n = len(obj.recs)
    th = f.theta[obj.init_slice()].reshape(n, -1)
    mean, sd = obj._prior_mean.reshape(n, -1), obj._prior_sd.reshape(n, -1)
    out = []
    for i, r in enumerate(obj.recs):
        row = {"recording": r.name}
        for k, s in enumerate(EST_STATES):
            v = STATES[s]
            d = th[i, k] - mean[i, k]
            row[v.column] = {"shift": float(d * v.scale), "in_prior_sigma": float(d / sd[i, k])}
        out.append(row)
    return out


def _holdout_rms(ex: Explained, hold: list, sig: dict) -> float | None:
    """RMS over every holdout channel (noise units) of a fitted hypothesis; None without holdouts."""
    if not hold:
        return None
    ms = []
    for h in hold:
        p, _, _ = predict_holdout(ex.fit, ex.terms, h, sig)
        ms += [float(np.mean(((p[c] - h.observed[c]) / sig.get(c, 1.0)) ** 2)) for c in h.observed]
    return float(np.sqrt(np.mean(ms)))


def _holdout_summary(hold_out: list[dict]) -> dict:
    """Does the correction generalise? RMS over every holdout channel (noise units), nominal and
    corrected, and a plain verdict: the test the mission sets for an explanation."""
    nom = [v["nominal"] ** 2 for h in hold_out for v in h["errors_noise_units"].values()]
    cor = [v["corrected"] ** 2 for h in hold_out for v in h["errors_noise_units"].values()]
    rn, rc = float(np.sqrt(np.mean(nom))), float(np.sqrt(np.mean(cor)))
    better = rc < 0.9 * rn
    return {"rms_noise_units_nominal": rn, "rms_noise_units_corrected": rc, "improves": bool(better),
            "verdict": (f"the corrected model predicts the holdout better: {rn:.3g} → {rc:.3g} noise units"
                        if better else
                        f"the correction does not carry over to the holdout ({rn:.3g} → {rc:.3g} noise units): "
                        f"treat the explanation as unconfirmed")}


def predict_holdout(hyp_fit: FitResult, terms: list[Term], rec: Recorded, sigma: dict,
                    iterations: int = 2) -> tuple[dict, np.ndarray, HypothesisObjective]:
    """Predictions (every channel) of one holdout by a fitted hypothesis, initial states fitted on it."""
    o = hyp_fit.objective
    obj = HypothesisObjective(o.nominal, terms, [rec], sigma, start={}, init_prior_sigma=o.init_prior_sigma)
    obj.freeze_model = True
    th = obj.initial_theta()
    th[: obj.n_model + obj.n_off] = hyp_fit.theta[: o.n_model + o.n_off]
    inner = _InitOnly(obj, th)
    lm = levenberg_marquardt(inner, th[obj.init_slice()], max_iterations=iterations, ftol=1e-4)
    th[obj.init_slice()] = lm.theta
    preds, _ = obj.predict(th, all_channels=True)
    return preds[0], th, obj


#: library effects whose slot can take a neural module: a constant aero-force scale is a
#: constant density scale, so a density shape ρ(H) generalises it
_NEURAL_SLOT_OF = {"lift_coefficient": "lift_coefficient", "drag_coefficient": "drag_coefficient",
                   "atmosphere_density": "atmosphere_density", "aero_force_scale": "atmosphere_density"}


def _whiteness(f: FitResult, pw: Prewhitener, recs) -> dict:
    """The variance-ratio test on the fit's whitened residual (outliers and missing samples left out;
    a slow sensor on its own grid)."""
    return detect.whiteness_test([(e, recs[i].alpha_rad, v, pw.stride(c))
                                  for i, c, e, v in pw.blocks(f.data_residual())])


def _structure_called_noise(f: FitResult, pw: Prewhitener, recs) -> bool:
    """Does the fit leave slow structure that only the coloured noise model calls noise?

    The noise model is fitted to the nominal residual with the library's linearised directions
    removed, so a shape outside the library's span (a density profile no law has) is partly
    absorbed as coloured noise, and the whitened residual of the library's best looks white. The
    variance-ratio test with white-noise statistics (σ from second differences, no filter) still
    sees it. It only decides whether the neural slots are *tried*; they are kept by
    :func:`joint_noise_bic`, which does not reward following coloured noise."""
    if all(m.p == 0 for m in pw.models.values()):
        return False
    plain = Prewhitener(pw.rows, pw.n_rows, {c: replace(m, phi=np.zeros(0), sigma_e=1.0) for c, m in pw.models.items()},
                        pw.outlier, pw.present, "white")
    return bool(_whiteness(f, plain, recs)["reject"])


def _try_neural_slots(nom: FitResult, best: Explained, rest: dict, nominal, pw, recs, say, holdout_rms=None):
    """The formula leaves structure: the paper's way, a neural module in a coefficient slot.

    Each slot behind a term of the best hypothesis gets a neural module in place of that term
    (a small MLP, and for a coefficient slot also an RBF network, which can follow a shape with
    several periods over the range), with the other terms kept and, separately, alone (the other
    terms may be patches of the same missing shape); a replaced term's onset is tried on the
    neural module and, separately, not (the onset belongs to the term it replaces: a C_L scale
    from 56 s fitted to a failure present from the start must not hold the network to 56 s). The lowest BIC wins when it beats the
    hypothesis by 6; then each remaining term is dropped if that lowers the BIC further.

    An RBF network is fitted only where the data visited (α held at a few dozen values) and
    swings between those points, so it is never the explanation itself: when it wins, it is
    written as a formula (:mod:`semidae.core.diagnose.neural_formula`), and if the formula is not
    kept the choice is made again among the MLP trials. Returns (best, rest, formula reports).
    """
    from semidae.core.diagnose.effects import neural_slot_candidate
    from semidae.core.diagnose.select import fit_terms

    trials = []
    seen = set()
    for k, t in enumerate(best.terms):
        slot = _NEURAL_SLOT_OF.get(t.cand.id)
        if slot is None or slot in seen:
            continue
        seen.add(slot)
        for network in ("mlp", "rbf"):
            nc = neural_slot_candidate(nominal, slot, network=network)
            if nc is None:
                continue
            say(0.7, f"neural module for {slot} ({network})")
            with_rest = list(best.terms)
            with_rest[k] = Term(nc, t.onset_s)
            variants = [with_rest]
            if t.onset_s is not None:  # the onset belongs to the replaced term, not to the shape
                variants.append(best.terms[:k] + [Term(nc, None)] + best.terms[k + 1:])
            if len(best.terms) > 1:
                variants.append([Term(nc, None)])
            for terms in variants:
                ex = fit_terms(nom, terms, prev=None, max_iterations=10)
                if ex is not None:
                    trials.append(ex)
    chosen = _settle_neural(nom, best, trials, pw)
    reports: list[dict] = []
    if _has_rbf(chosen):
        chosen, reports = neural_to_formula(nom, chosen, holdout_rms or (lambda ex: None), say)
        if _has_rbf(chosen):  # its formula was not kept: choose among the MLP trials
            for r in reports:
                r["note"] = "the RBF network is not used as an explanation without its formula"
            chosen = _settle_neural(nom, best, [ex for ex in trials if not _has_rbf(ex)], pw)
    if chosen is best:
        return best, rest, reports
    return chosen, _whiteness(chosen.fit, pw, recs), reports


def _has_rbf(ex: Explained) -> bool:
    return any(t.cand.extra.get("network") == "rbf" for t in ex.terms)


def joint_noise_bic(f: FitResult, pw: Prewhitener) -> float:
    """BIC of a fitted hypothesis with its own noise model (the prediction-error criterion).

    Each channel's AR(p) model is re-estimated on this hypothesis' residual, p by BIC
    (:func:`semidae.core.diagnose.noise.innovation_likelihood`, same samples for every hypothesis), and the
    concentrated likelihood Σ_c (n_c ln σ̂²_{e,c} + p_c ln n_c) replaces the χ²; the prior rows and
    (P + onsets) ln K are added as in :attr:`FitResult.bic`. A shape the library misses no longer
    hides in a noise model fitted to the nominal residual: a hypothesis that explains it leaves a
    smaller innovation variance, and one that only follows the noise's slow wander does not.
    Equal to :attr:`FitResult.bic` when every channel's model is white."""
    if all(m.p == 0 for m in pw.models.values()):
        return f.bic
    obj = f.objective
    like = innovation_likelihood(f.data_residual(), pw, [r.dt_s for r in obj.recs], obj.sigma)
    prior = f.residual[obj.n_data:]
    return float(like + prior @ prior) + (f.n_params + f.n_onsets) * np.log(f.n_samples)


def _settle_neural(nom: FitResult, best: Explained, trials: list[Explained], pw: Prewhitener) -> Explained:
    """The lowest-BIC trial if it beats ``best`` by 6, with the terms it made redundant dropped.

    The BIC is :func:`joint_noise_bic` (the plain one when every channel is white): with coloured
    noise a flexible module fitted by least squares lowers the plain χ² by following the noise's
    slow wander, which the prediction-error criterion does not reward."""
    from semidae.core.diagnose.select import fit_terms

    if not trials:
        return best
    cache: dict = {}
    bic = lambda ex: cache.setdefault(id(ex), joint_noise_bic(ex.fit, pw))  # noqa: E731
    cand = min(trials, key=bic)
    if bic(best) - bic(cand) <= 6.0:
        return best
    best = cand
    improved = True
    while improved and len(best.terms) > 1:  # backward: drop terms the neural module made redundant
        improved = False
        for k in range(len(best.terms)):
            if best.terms[k].cand.key.endswith(":neural"):
                continue
            ex = fit_terms(nom, best.terms[:k] + best.terms[k + 1:], prev=None, max_iterations=10)
            if ex is not None and bic(ex) < bic(best):
                best, improved = ex, True
                break
    for k, t in enumerate(best.terms):  # an onset inherited from a replaced term must earn its place
        if t.onset_s is not None and t.cand.key.endswith(":neural"):
            terms = list(best.terms)
            terms[k] = Term(t.cand, None)
            ex = fit_terms(nom, terms, prev=None, max_iterations=10)
            if ex is not None and bic(ex) < bic(best):
                best = ex
    return best


def diagnose(recordings: Sequence, holdouts: Sequence = (), description: ModelDescription | dict | None = None,
             progress: Progress | None = None, *, sigma: dict | None = None,
             truths: Sequence[dict] | None = None, holdout_truths: Sequence[dict] | None = None,
             budget_s: float = 40.0, initial_state_sigma: dict | None = None, noise_model: str = "auto",
             robust: str = "huber", test: Sequence = (), calibrate: Sequence[str] = (),
             exclude: Sequence[str] = ()) -> dict:
    # budget_s: CPU seconds for the effect fits (wall time depends on the machine's load)
    """Diagnose the mismatch between a nominal model and recordings.

    Parameters
    ----------
    recordings, holdouts : sequences of :class:`semidae.core.data.recordings.Recording` (or Recorded)
    description : nominal model (default: the paper's); a model file (``FileModel``, or its document
        as a dict with ``states``) runs :func:`semidae.core.diagnose.model_diagnosis.diagnose_model`
        with ``test`` (evaluated only), ``calibrate`` (constants fitted in the nominal model),
        ``exclude`` (hypothesis ids or kinds) and ``sigma`` ("data", "file" or a dict); for the vehicle,
        ``exclude`` names library candidates by id or ``id:variant`` (see below)
    sigma : noise levels per channel (boundary units); estimated from the data when None
    initial_state_sigma : 1 σ of the prior on each re-estimated initial state, by channel in
        boundary units (``{"H_m": 200}``; ``inf`` for none); defaults
        :data:`semidae.core.diagnose.residuals.INIT_PRIOR_SIGMA` (ten sensor σ)
    truths, holdout_truths : optional noise-free columns per recording (benchmarks: error vs truth)
    noise_model : ``auto`` (AR(p) per channel where BIC supports it, else white), ``ar`` (AR(p ≥ 1)
        on every channel) or ``white``; see :mod:`semidae.core.diagnose.noise`
    robust : ``huber`` (spikes found and down-weighted, :mod:`semidae.core.diagnose.outliers`) or ``none``
    exclude : library candidates left out, by id (``lift_coefficient``) or key (``lift_coefficient:ripple``):
        the diagnosis must then find the effect by the general route (a neural module and its formula)

    Returns
    -------
    dict with the keys of the report (see :mod:`semidae.core.diagnose.report`) plus ``_internal``
    (fitted objects, for writing files); JSON-able apart from ``_internal``.
    """
    fm = model_file_of(description)
    if fm is not None:  # a model file: the general pipeline (semidae.core.diagnose.model_diagnosis)
        from semidae.core.diagnose.model_diagnosis import diagnose_model

        return diagnose_model(fm, recordings, holdouts, test, calibrate=calibrate, exclude=exclude,
                              sigma=sigma if sigma is not None else "data", budget_s=max(budget_s, 120.0),
                              progress=progress, noise_model=noise_model, robust=robust)
    if test or calibrate:
        raise ValueError("test and calibrate apply to a model file (docs/model-file.md), not to the "
                         "vehicle's description")
    t_start = time.perf_counter()
    c_start = time.process_time()
    say = progress or silent
    nominal = parse_description(description) if isinstance(description, dict) else (description or
                                                                                     default_description())
    recs = [r if isinstance(r, Recorded) else recorded_from(r) for r in recordings]
    hold = [r if isinstance(r, Recorded) else recorded_from(r) for r in holdouts]
    if not recs:
        raise ValueError("recordings: at least one recording is needed")
    if noise_model not in NOISE_MODES:
        raise ValueError(f"noise_model: must be one of {', '.join(NOISE_MODES)}, got {noise_model!r}")
    if robust not in outliers.ROBUST:
        raise ValueError(f"robust: must be one of {', '.join(outliers.ROBUST)}, got {robust!r}")
    est_sigma = pooled_noise(recs)
    sig = {**est_sigma, **(sigma or {})}
    channels = sorted({c for r in recs for c in r.observed})
    say(0.05, "fitting the nominal model (initial states)")
    nom_obj = HypothesisObjective(nominal, [], recs, sig, init_prior_sigma=initial_state_prior(initial_state_sigma))
    nom = fit(nom_obj, max_iterations=8)
    nom, nom_obj, sig, est_sigma = _slow_sensor_noise(nom, sig, est_sigma, sigma or {})
    nom, outlier_mask, outlier_list = _robust_weights(nom, robust)
    say(0.15, "screening the effect library")
    sc, lib = _screen(nom, nominal, channels, exclude)
    pw = _noise(nom, sc, noise_model, outlier_mask)
    nom_obj.noise = pw.models  # the hypotheses' covariances are corrected for coloured residuals
    for o in outlier_list:  # sizes in σ of the noise itself (the weights' σ is low for coloured noise)
        o["size_sigma"] /= pw.models[o["channel"]].marginal_sigma_units()
    test = _mismatch_test(nom, sc, lib, recs, sig, pw)
    detected = test["reject"]
    chan_table = locate.channel_table(nom, sig)
    eqmap = locate.equation_map(sc)
    eq_order = np.argsort(eqmap["gain"])[::-1]
    say(0.3, "locating")
    result: dict = {
        "mismatch_detected": detected,
        "verdict": "mismatch detected" if detected else "no significant mismatch",
        "test": test["report"],
        "noise": {"sigma": sig, "estimated_from_data": sigma is None, "estimated": est_sigma,
                  "model": noise_model, "channels": {c: m.summary() for c, m in pw.models.items()},
                  "note": ("sigma: the weights' σ per channel (from second differences, unbiased for white noise); "
                           "channels: the noise model, AR(p) per channel fitted to the nominal residual with what "
                           "the effect library and the initial states can explain removed, p ≤ 5 by BIC, with "
                           "sigma the σ of the noise and innovation_sigma that of its white driver (boundary "
                           "units); outliers: samples treated as spikes, size in σ of the noise"),
                  "robust": robust, "huber_k": outliers.HUBER_K if robust == "huber" else None,
                  "outlier_threshold_z": outliers.OUTLIER_Z if robust == "huber" else None,
                  "n_outliers": len(outlier_list), "outliers": outlier_list[:500],
                  "samples": _sample_table(recs, hold)},
    }
    for c, entry in result["noise"]["channels"].items():
        entry["n_samples"] = sum(r.n_present(c) for r in recs if c in r.observed)
    holdout_rms = lambda ex: _holdout_rms(ex, hold, sig)  # noqa: E731
    found = (_explain(nom, sc, int(eq_order[0]), nominal, eqmap, recs, budget_s, say, pw, test["screening"],
                      holdout_rms) if detected else None)
    formulas: list[dict] = list(found["formulas"]) if found else []
    singles = found["singles"] if found else []
    best = found["best"] if found else None
    if best is not None and noise_model != "white":  # the noise again, from the correction's residual
        result["noise"]["channels_nominal"] = result["noise"]["channels"]
        models = _noise_of_correction(best.fit, sc, pw)
        f = best.fit
        f.objective.noise = models
        f.cov = parameter_covariance(f.objective, f.residual, f.jacobian,
                                     max(f.chi2 / max(f.n_samples - f.n_params, 1), 1.0))
        result["noise"]["channels"] = {c: {**m.summary(), "n_samples": result["noise"]["channels"][c]["n_samples"]}
                                       for c, m in models.items()}
        result["noise"]["fitted_to"] = "the residual of the selected correction (channels_nominal: the nominal's)"
    drivers = found["drivers"] if found else []
    ons = [t.onset_s for t in best.terms if t.onset_s is not None] if best is not None else []
    onset = float(min(ons)) if ons else None
    result["located"] = _located(detected, chan_table, eqmap, eq_order, onset, drivers,
                                 _plain_scores(sc, lib, test, best), best)
    result["residual_map"] = {"equations": eqmap["equations"], "t": eqmap["t"], "values": eqmap["values"],
                              "estimate_si": eqmap["estimate_si"], "units": eqmap["units"],
                              "note": "z-scores of a piecewise-constant additive error in each state equation"}
    result["explanation"], result["alternatives"] = _explanations(best, singles, nominal)
    result["selection_path"] = found["path"] if found else []
    result["warnings"] = budget_warnings(result["selection_path"])
    result["ambiguity"] = _ambiguity(best, singles, channels, say)
    result["ambiguous"] = result["ambiguity"] is not None
    result["test"]["after_correction"] = found["rest"] if found else None
    neural_info = found["neural"] if found else None
    result["neural"] = None if neural_info is None else neural_info.get("report")
    if formulas:  # the neural term written as a formula (kept or not), :mod:`semidae.core.diagnose.neural_formula`
        shown = next((f for f in formulas if f.get("kept")), formulas[-1])
        result["neural"] = {**(result["neural"] or {}), "formula": shown,
                            **({"formulas": formulas} if len(formulas) > 1 else {})}
    final = best.fit if best is not None else nom
    result["process_noise"] = _process_noise(final, sc, pw)
    say(0.9, "holdout predictions")
    hold_out = _holdout_predictions(nom, final, best.terms if best is not None else [], hold, sig, holdout_truths)
    result["fit"] = _fit_table(nom, final, truths, hold_out, best is not None)
    result["holdout_overlay"] = _overlay(hold_out)
    result["residuals"] = _residual_overlay(nom, final, recs[0], sig)
    result["screening"] = sorted([{"candidate": s.cand.key, "gain": float(s.gain), "gain_without_onset":
                                   float(s.gain_from_start), "onset_s": s.onset_s, "n_params": s.n_params}
                                  for s in test["screening"][1]], key=lambda d: -d["gain"])
    result["corrected_model"] = _corrected_model(final, result["explanation"], onset).model_dump(mode="json")
    result["seconds"] = float(time.perf_counter() - t_start)
    result["cpu_seconds"] = float(time.process_time() - c_start)
    result["_internal"] = {"holdouts": hold_out, "nominal_fit": nom, "final": final}
    say(1.0, "done")
    return result


def _excluded(lib: list, exclude: Sequence[str]) -> list:
    """``lib`` without the candidates named in ``exclude`` (ids or ``id:variant`` keys; unknown names refused)."""
    known = {c.id for c in lib} | {c.key for c in lib}
    unknown = [e for e in exclude if e not in known]
    if unknown:
        raise ValueError(f"exclude: unknown candidate(s) {', '.join(map(repr, unknown))}; "
                         f"allowed: {', '.join(sorted(known))}")
    return [c for c in lib if c.id not in exclude and c.key not in exclude]


def _screen(nom: FitResult, nominal: ModelDescription, channels: list[str], exclude: Sequence[str] = ()):
    """The effect library (less ``exclude``) linearised at the nominal fit: (screening, candidates).

    The linearisation runs on the whole library (the kept candidates' columns come from it); the
    columns only excluded candidates use are then dropped, so nothing downstream sees them. The
    candidates are scored by :func:`_mismatch_test`, on the screening the test uses (whitened with
    a noise model), not here: with a noise model the plain scores are not needed for the test."""
    full = library(nominal, channels)
    lib = _excluded(full, exclude)
    sc = locate.screen(nom, full)
    used = {nm for c in lib for nm in locate.candidate_columns(c)}
    for nm in {nm for c in full for nm in locate.candidate_columns(c)} - used:
        sc.X.pop(nm, None)
    lag = [c for c in lib if c.id == "actuator_lag"]
    if lag:
        sc.X["__lag__"] = locate.lag_column(nom, lag[0])
    return sc, lib


def _plain_scores(sc, lib: list, test: dict, best) -> list:
    """The score of each candidate of ``best`` on the plain (not whitened) screening, for the onset's
    σ in the report: the test's own scores when the test ran on the plain screening, else only the
    candidates of the final hypothesis scored again (the others are not reported)."""
    scw, scores = test["screening"]
    if scw is sc:
        return scores
    keys = {t.cand.key for t in best.terms} if best is not None else set()
    return [locate.score_candidate(sc, c) for c in lib if c.key in keys]


def _slow_sensor_noise(nom: FitResult, sig: dict, est_sigma: dict, given: dict):
    """σ of slow sensors (channels sampled every k > 1 rows) from the nominal fit's residual
    (:func:`semidae.core.diagnose.residuals.residual_noise`) instead of the data's second differences,
    and the nominal model refitted with them; ``given``: the user's σ, kept. Nothing changes
    without slow sensors. Returns (fit, objective, σ, estimated σ)."""
    slow = sorted(c for c, k in channel_strides(nom.objective.recs).items() if k > 1 and c not in given)
    if not slow:
        return nom, nom.objective, sig, est_sigma
    better = residual_noise(nom, slow)
    est_sigma = {**est_sigma, **better}
    sig = {**sig, **better}
    o = nom.objective
    obj = HypothesisObjective(o.nominal, [], o.recs, sig, init_prior_sigma=o.init_prior_sigma)
    return fit(obj, nom.theta, max_iterations=8), obj, sig, est_sigma


def _sample_table(recs, hold) -> dict:
    """Per channel: rows and present samples of every recording and holdout, and its sampling stride."""
    from semidae.core.diagnose.residuals import channel_stride

    out: dict = {}
    for kind, group in (("recording", recs), ("holdout", hold)):
        for r in group:
            for c in sorted(r.observed):
                out.setdefault(c, []).append({kind: r.name, "rows": int(len(r.observed[c])),
                                              "n_samples": r.n_present(c),
                                              "sample_stride": channel_stride(r.observed[c])})
    return out


def _robust_weights(nom: FitResult, robust: str) -> tuple[FitResult, np.ndarray | None, list[dict]]:
    """Huber weights from the nominal fit's spike scores, the nominal model refitted with them
    (one IRLS step; the weights are then frozen): (fit, outlier mask, outlier list)."""
    if robust == "none":
        return nom, None, []
    obj = nom.objective
    rows = [(i, c) for i, r in enumerate(obj.recs) for c in sorted(r.observed)]
    n_rows = [len(obj.recs[i].observed[c]) for i, c in rows]
    sw, mask, listed = outliers.find_outliers(nom.data_residual(), rows, n_rows, obj.recs)
    if np.all(sw == 1.0):
        return nom, mask, listed
    obj.set_row_weight(sw)
    return fit(obj, nom.theta, max_iterations=4), mask, listed


def _noise(nom: FitResult, sc, mode: str, outlier_mask) -> Prewhitener:
    """Noise models of the nominal residual (library and initial-state directions removed) and
    the prewhitening they define (:mod:`semidae.core.diagnose.noise`)."""
    nd = nom.objective.n_data
    w = nom.objective.row_weight
    J0 = nom.jacobian[:nd, nom.objective.init_slice()]
    if w is not None:
        J0 = J0 / w[:, None]
    explain = np.concatenate([J0] + [v[:, None] for v in sc.X.values()], axis=1)
    obj = nom.objective
    models = noise_models(nom.data_residual(), sc.rows, sc.n_rows, sc.dt, sc.sigma, mode, explain, outlier_mask,
                          obj.row_mask, channel_strides(obj.recs))
    return Prewhitener(sc.rows, sc.n_rows, models, outlier_mask, obj.row_mask, mode)


def _noise_of_correction(final: FitResult, sc, pw: Prewhitener) -> dict:
    """Noise models re-estimated on the residual of the selected correction: one step of the
    output-error iteration (estimate the deterministic model, then the noise from its residual;
    Morelli & Klein, *Aircraft System Identification*, 2nd ed., §6.3; Ljung, §7.3).

    The first noise models come from the nominal residual with everything the library and the
    initial states can explain projected out; a mismatch outside the library's span (a shape no
    law has, found later by a neural module) is still in it and passes for coloured noise, so
    the reported σ, correlation and bandwidth describe sensor noise plus that model error, and the
    correction's parameter σ (:func:`semidae.core.diagnose.noise.coloured_covariance`, whose lag
    weights are the noise model's autocorrelation) are inflated by it. Here the residual is the
    correction's, with its own parameter directions (the fit's Jacobian, every θ) and the same
    library columns projected out, σ_e² corrected for them. With a correct correction this is an
    estimate of the sensor noise that the model error no longer inflates; with an incomplete one it
    is no worse than the first. ``pw.mode`` chooses the orders as before; ``white`` is left alone.

    The choice is not made again with these models: the trials of a neural term are already
    judged with a noise model of their own (:func:`joint_noise_bic` refits each hypothesis' AR
    models on its residual), so the first models' inflated σ_e does not decide them. (On the
    paper's failure with the ripple law excluded, what had `auto` name a C_L scale from 56 s was
    the neural trial inheriting that onset, see :func:`_try_neural_slots`, not σ_e.) Detection and
    the screening's ranking stay on the nominal's models: they test the nominal model."""
    obj = final.objective
    explain = np.concatenate([_data_jacobian(final)] + [v[:, None] for v in sc.X.values()], axis=1)
    return noise_models(final.data_residual(), sc.rows, sc.n_rows, sc.dt, sc.sigma, pw.mode, explain, pw.outlier,
                        obj.row_mask, {c: m.stride for c, m in pw.models.items()})


def _process_noise(final: FitResult, sc, pw: Prewhitener) -> dict:
    """Is what the diagnosis leaves process noise? :func:`semidae.core.diagnose.process_noise.process_noise_test`
    on the final fit's residual, its own directions projected out, each channel whitened by its
    noise model (the correction's when re-estimated)."""
    from semidae.core.diagnose.process_noise import process_noise_test

    return process_noise_test(sc, final.data_residual(), ~pw.excluded, _data_jacobian(final),
                              final.objective.noise or pw.models)


def _data_jacobian(fit: FitResult) -> np.ndarray:
    """(n_data, P) the fit's Jacobian on its data rows, without the robust weights (as its data_residual)."""
    obj = fit.objective
    J = fit.jacobian[: obj.n_data]
    return J / obj.row_weight[:, None] if obj.row_weight is not None else J


def _whitened_screening(nom: FitResult, sc, pw: Prewhitener):
    """The screening in generalised least squares: residual, initial-state and candidate columns
    all through the prewhitening (outliers left out)."""
    from dataclasses import replace as dc_replace

    nd = nom.objective.n_data
    w = nom.objective.row_weight
    J0 = nom.jacobian[:nd, nom.objective.init_slice()]
    if w is not None:
        J0 = J0 / w[:, None]
    return dc_replace(sc, r0=pw(nom.data_residual()), Q=nuisance_basis(pw(J0)), transform=pw, whitened=True)


def _mismatch_test(nom: FitResult, sc, lib: list, recs, sig: dict, pw: Prewhitener) -> dict:
    """The three tests of :mod:`semidae.core.diagnose.detect` on the whitened residual, each candidate
    of ``lib`` scored on the screening they use: ``{"reject", "report", "screening": (screening, scores)}``."""
    n_onsets = max(1, min(sc.n_rows) - 15)
    white = _whiteness(nom, pw, recs)
    if pw.identity:
        scw, scores = sc, [locate.score_candidate(sc, c) for c in lib]
    else:
        scw = _whitened_screening(nom, sc, pw)
        scores = [locate.score_candidate(scw, c) for c in lib]
        if scores:  # the gain's noise scale along each best direction, every candidate filtered at once
            dirs = np.stack([locate.score_direction(scw, s) for s in scores], axis=1)
            scores = [replace(s, scale_log=mv) for s, mv in zip(scores, pw.gain_scale_log_moments(dirs))]
    blocks = pw.blocks(nom.data_residual())
    inp = detect.input_correlation_test(
        [(e, v, pw.models[c].whiten(recs[i].alpha_rad - recs[i].alpha_rad.mean())) for i, c, e, v in blocks])
    # A misfit a thousand times below typical sensor noise (noise-free data, where the noise
    # estimate sits at its floor) is integration round-off, not physics: whiteness is moot there.
    from semidae.core.learning.train import DEFAULT_SIGMA

    r_data = nom.data_residual()
    misfit = max(float(np.sqrt(np.sum(r_data[s:s + m] ** 2) / recs[i].n_present(c))) * sig[c]
                 / DEFAULT_SIGMA.get(c, 1.0)
                 for (i, c), m, s in zip(sc.rows, sc.n_rows, np.cumsum([0] + sc.n_rows[:-1])))
    if misfit < 1e-3:
        note = f"residuals are {misfit:.1e} of typical sensor noise: below resolution, not a mismatch"
        if white["reject"]:
            white = {**white, "reject": False, "note": note}
        if inp["reject"]:
            inp = {**inp, "reject": False, "note": note}
    score_t = detect.score_test(scores, n_onsets)
    return {"reject": bool(white["reject"] or score_t["reject"] or inp["reject"]), "screening": (scw, scores),
            "report": {"decision": "reject the nominal model if any of the three tests rejects at level 0.001 "
                                   "(family ≤ 0.003), on residuals whitened by the noise model, outliers left out",
                       "whiteness": white, "score": score_t, "input_correlation": inp,
                       "statistic": white["statistic"], "threshold": white["threshold"]}}


def _explain(nom: FitResult, sc, top_eq: int, nominal, eqmap, recs, budget_s: float, say,
             pw: Prewhitener, whitened: tuple, holdout_rms=None) -> dict:
    """The library's best hypothesis (stepwise, its score tests on the whitened screening
    ``whitened`` = (screening, scores)), its drivers, and a neural module where it leaves structure."""
    from semidae.core.diagnose import neural

    say(0.35, "fitting candidate effects")
    selection = stepwise(nom, whitened[0], whitened[1], budget_s=budget_s, progress=scaled(say, 0.35, 0.7))
    best = selection.best
    ons = [t.onset_s for t in best.terms if t.onset_s is not None] if best is not None else []
    drivers = locate.rank_drivers(sc, top_eq, min(ons) if ons else None)
    rest = _whiteness(best.fit if best is not None else nom, pw, recs)
    formulas: list[dict] = []
    if best is not None and (rest["reject"] or _structure_called_noise(best.fit, pw, recs)):
        best, rest, formulas = _try_neural_slots(nom, best, rest, nominal, pw, recs, say, holdout_rms)
    neural_info = None
    if best is None or (rest["reject"] and rest["statistic"] > 3 * rest["threshold"]):
        say(0.75, "library leaves a mismatch: neural correction")
        neural_info = neural.neural_fallback(nom, best, sc, eqmap, drivers, budget_s=max(10.0, budget_s / 2))
        if neural_info is not None and neural_info["explained"] is not None:
            best = neural_info["explained"]
    return {"singles": selection.singles, "best": best, "path": selection.path, "drivers": drivers, "rest": rest,
            "neural": neural_info, "formulas": formulas}


def _located(detected: bool, chan_table: dict, eqmap: dict, eq_order, onset, drivers, scores, best) -> dict:
    """Which channels, which equations, from when, driven by what."""
    sig_channels = [c for c, v in chan_table.items() if v["z"] > 3.0 or v["rms_noise_units"] > 1.5]
    located = {
        "channels": sig_channels if detected else [],
        "channel_table": chan_table,
        "equations": [eqmap["equations"][k] for k in eq_order
                      if eqmap["gain"][k] > 0.5 * eqmap["gain"][eq_order[0]] and eqmap["gain"][k] > 20][:3]
        if detected else [],
        "equation_gain": dict(zip(eqmap["equations"], eqmap["gain"])),
        "onset_s": onset if detected else None,
        "drivers": [d["driver"] for d in drivers if d["gain"] > 30.0][:3],
        "drivers_note": ("gain of an equation error piecewise constant in each variable (10 bins): τ against a "
                         "constant, the others beyond the time trend; H, V and q fall monotonically along one "
                         "flight, so they cannot be told from τ here"),
        "driver_gain": drivers,
    }
    for s in scores:
        if s.cand.key in [t.cand.key for t in (best.terms if best else [])] and s.onset_std_s is not None:
            located["onset_std_s"] = s.onset_std_s
    return located


def _explanations(best, singles: list[Explained], nominal) -> tuple[list[dict], list[dict]]:
    """The final hypothesis' terms and the other single-effect fits, with their evidence."""
    from semidae.core.diagnose import chi2

    expl = []
    if best is not None:
        for e in describe_terms(best, nominal):
            e["evidence"] = {"lr": float(best.lr), "delta_bic": float(best.dbic),
                             "p_value": None, "joint": len(best.terms) > 1}
            expl.append(e)
    others = []
    for ex in singles:
        if best is not None and ex.key in [t.cand.key for t in best.terms] and len(best.terms) == 1:
            continue
        d = describe_terms(ex, nominal)[0]
        d["evidence"] = {"lr": float(ex.lr), "delta_bic": float(ex.dbic), "joint": False}
        others.append(d)
    for e in expl + others:
        k = sum(1 for p in e["parameters"].values() if p.get("std") is not None) or 1
        e["evidence"]["p_value"] = float(chi2.sf(max(e["evidence"]["lr"], 0.0), k))
    return expl, others


def _ambiguity(best, singles: list[Explained], channels, say) -> dict | None:
    """A different single explanation within AMBIGUITY_DBIC of the best one, and the experiment that separates them."""
    if best is None or not singles:
        return None
    s0 = singles[0]
    for ex in singles[1:]:
        close = s0.dbic - ex.dbic < AMBIGUITY_DBIC or abs(s0.lr - ex.lr) < AMBIGUITY_DBIC
        if ex.ids[0] != s0.ids[0] and close and ex.dbic > 6:
            say(0.85, "separating experiment")
            return {"between": [s0.key, ex.key], "delta_bic": float(s0.dbic - ex.dbic),
                    "experiment": separating_experiment(s0, ex, channels)}
    return None


def _holdout_predictions(nom: FitResult, final: FitResult, terms, hold, sig: dict, truths) -> list[dict]:
    """Each holdout predicted by the nominal and the corrected model (initial states fitted on it)."""
    out = []
    for j, h in enumerate(hold):
        p_nom, _, _ = predict_holdout(nom, [], h, sig)
        p_cor, _, _ = predict_holdout(final, terms, h, sig)
        errs = {}
        truth = truths[j] if truths else None
        for c in h.observed:
            row = {}
            ok = np.isfinite(h.observed[c])  # present samples of the holdout
            for lab, p in (("nominal", p_nom), ("corrected", p_cor)):
                row[lab] = float(np.sqrt(np.mean(((p[c][ok] - h.observed[c][ok]) / sig.get(c, 1.0)) ** 2)))
                if truth is not None and c in truth:
                    row[lab + "_vs_truth"] = float(np.sqrt(np.mean(((p[c] - truth[c]) / sig.get(c, 1.0)) ** 2)))
            errs[c] = row
        out.append({"name": h.name, "errors_noise_units": errs, "nominal": p_nom, "corrected": p_cor,
                    "t": h.t0_s + h.dt_s * np.arange(h.n_steps + 1), "alpha_deg": h.alpha_rad / DEG,
                    "recorded": h.observed})
    return out


def _fit_table(nom: FitResult, final: FitResult, truths, hold_out: list[dict], explained: bool) -> dict:
    """Errors before and after the correction on the recordings and the holdouts, initial-state shifts."""
    truths = list(truths) if truths else None
    return {"recordings": {"nominal": _channel_errors(nom, truths), "corrected": _channel_errors(final, truths)},
            "initial_state": "re-estimated per recording (H, ξ, λ, V, A; γ0 on the prescribed path) under a "
                             "Gaussian prior centred on the first recorded sample, else the description's start",
            "initial_state_prior_sigma": {k: (float(v) if np.isfinite(v) else None)  # None: no prior
                                          for k, v in nom.objective.init_prior_sigma.items()},
            "initial_state_shifts": {"nominal": _initial_state_shifts(nom), "corrected": _initial_state_shifts(final)},
            "holdouts": [{"name": h["name"], "errors_noise_units": h["errors_noise_units"]} for h in hold_out],
            "holdout_initial_state": "re-estimated on all samples of each holdout; effect parameters frozen",
            "holdout_summary": _holdout_summary(hold_out) if hold_out and explained else None}


def _overlay(hold_out: list[dict]) -> dict | None:
    """Recorded, nominal and corrected channels of the first holdout (for the plots)."""
    if not hold_out:
        return None
    h = hold_out[0]
    return {"t": h["t"].tolist(), "channels": {c: {"recorded": h["recorded"][c].tolist(),
                                                   "nominal": h["nominal"][c].tolist(),
                                                   "corrected": h["corrected"][c].tolist()} for c in h["recorded"]}}


def _residual_overlay(nom: FitResult, final: FitResult, r0, sig: dict) -> dict:
    """Residuals of the first recording in noise units, nominal and corrected (for the dashboard)."""
    p0, pf = _predictions_from_fit(nom), _predictions_from_fit(final)
    t = r0.t0_s + r0.dt_s * np.arange(r0.n_steps + 1)
    return {"t": t.tolist(), "channels": {c: {"nominal": ((p0[0][c] - r0.observed[c]) / sig[c]).tolist(),
                                              "corrected": ((pf[0][c] - r0.observed[c]) / sig[c]).tolist()}
                                          for c in r0.observed}}


def _corrected_model(final: FitResult, expl: list[dict], onset) -> ModelDescription:
    """The nominal description with the fitted terms, constants and sensor offsets written in."""
    from dataclasses import replace as dc_replace

    final.objective.set_theta(final.theta)
    setup = final.objective.setup
    offsets = dict(setup.observation_offsets)
    for q, (ch, _j) in enumerate(final.objective.offsets):
        offsets[ch] = offsets.get(ch, 0.0) + float(final.theta[final.objective.n_model + q])
    text = "corrected by diagnosis: " + ("; ".join(e["description"] for e in expl) if expl else "no change")
    if onset is not None:
        text += (f" [the effect starts {onset:.1f} s after the first sample; this model has it from the start]")
    return describe_model(final.objective.model, dc_replace(setup, observation_offsets=offsets),
                          name="corrected", description=text[:2000], base=final.objective.desc)


def model_file_of(model):
    """The :class:`~semidae.core.models.model_builder.FileModel` of a model file given as a FileModel,
    a document (dict with ``states``) or a path (.toml, or .json with ``states``); None for the
    vehicle's description."""
    builder = sys.modules.get("semidae.core.models.model_builder")  # not imported: no FileModel exists
    if builder is not None and isinstance(model, builder.FileModel):
        return model
    if not isinstance(model, (dict, str, Path)):
        return None  # the vehicle's description: the model-file stack (SymPy) is not needed
    from semidae.core.models.model_builder import build_file_model, load_model
    from semidae.core.models.model_file import validate_model_file

    if isinstance(model, dict) and "states" in model:
        return build_file_model(validate_model_file(model))
    if isinstance(model, (str, Path)):
        p = Path(model)
        if p.suffix.lower() == ".toml":
            return load_model(p)
        if p.suffix.lower() == ".json" and p.is_file():
            import json

            try:
                doc = json.loads(p.read_text())
            except ValueError:
                return None
            if isinstance(doc, dict) and "states" in doc:
                return load_model(p)
    return None


def diagnose_to_dir(paths: Sequence[str | Path], out_dir: str | Path, holdouts: Sequence[str | Path] = (),
                    model: str | Path | dict | None = None, progress=None,
                    initial_state_sigma: dict | None = None, figures: bool = False, noise_model: str = "auto",
                    robust: str = "huber", test: Sequence[str | Path] = (), calibrate: Sequence[str] = (),
                    exclude: Sequence[str] = (), sigma: str = "data") -> dict:
    """Read CSVs, diagnose, write report.json, report.html, model.json and holdout CSVs into ``out_dir``
    (and with ``figures`` the one-page picture diagnosis.png / diagnosis.svg). A model file
    (``model``: path or document) reads the CSVs with its own columns and takes ``test``,
    ``calibrate``, ``exclude`` and ``sigma``."""
    from semidae.core.diagnose.report import write_outputs
    from semidae.core.data.recordings import model_schema, read_recording

    fm = model_file_of(model)
    if fm is not None:
        schema = model_schema(fm.model, fm.sigma)
        read = [[read_recording(Path(p), name=Path(p).stem, schema=schema) for p in group]
                for group in (paths, holdouts, test)]
        res = diagnose(read[0], read[1], fm, progress, test=read[2], calibrate=calibrate, exclude=exclude,
                       sigma=None if sigma == "data" else sigma, noise_model=noise_model, robust=robust)
        return write_outputs(res, out_dir, [r.name for r in read[1]], figures=figures)
    recs = [read_recording(Path(p), name=Path(p).stem) for p in paths]
    hold = [read_recording(Path(p), name=Path(p).stem) for p in holdouts]
    desc = parse_description(model) if model is not None and not isinstance(model, ModelDescription) else model
    res = diagnose(recs, hold, desc, progress, initial_state_sigma=initial_state_sigma, noise_model=noise_model,
                   robust=robust, exclude=exclude)
    return write_outputs(res, out_dir, [r.name for r in hold], figures=figures)


def diagnose_task(params: dict, out_dir: str, progress: Progress | None = None) -> dict:
    """Job entry for semidae.core.interfaces.tasks: params ``recordings`` (path or list of paths), ``holdout`` (path or list),
    ``model`` (description dict, or a model file: document or path), ``noise_model``, ``robust`` (see
    :func:`diagnose`); for a model file also ``test``, ``calibrate``, ``exclude``, ``sigma``. Writes report.json,
    report.html, model.json, holdout CSVs,
    and the one-page picture (diagnosis.png, .svg) when matplotlib is installed, for the dashboard;
    returns the report (JSON-able, without the large overlay arrays)."""
    from semidae.core.diagnose.figures import figures_available

    def as_list(v):
        return [] if v is None else ([v] if isinstance(v, (str, Path)) else list(v))

    recs = as_list(params.get("recordings") or params.get("recording"))
    if not recs:
        raise ValueError("params.recordings: at least one recording is needed")
    rep = diagnose_to_dir(recs, out_dir, as_list(params.get("holdout") or params.get("holdouts")),
                          params.get("model"), progress, initial_state_sigma=params.get("initial_state_sigma"),
                          figures=figures_available(), noise_model=params.get("noise_model") or "auto",
                          robust=params.get("robust") or "huber", test=as_list(params.get("test")),
                          calibrate=params.get("calibrate") or (), exclude=params.get("exclude") or (),
                          sigma=params.get("sigma") or "data")
    small = {k: v for k, v in rep.items() if k not in ("holdout_overlay", "residuals", "residual_map",
                                                          "corrected_model")}
    return small
