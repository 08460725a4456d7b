"""Report pieces of a model-file diagnosis: explanation entries, the corrected model file, overlays.

Names, equations and units come from the model file; the keys are the vehicle's report's
(:mod:`semidae.core.diagnose.report` renders both).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from semidae.core.diagnose import chi2

from semidae.core.diagnose.labels import file_parameter_label
from semidae.core.diagnose.model_fit import HypFit, Term, delta_bic, profiled_std, residual_blocks
from semidae.core.learning.train import Recorded
from semidae.core.learning.training_run import trained_model_file
from semidae.core.models.model_file import unit_scale, validate_model_file


def _param_entry(f: HypFit, term: Term) -> dict:
    """{name: {value, std, unit, label}} of the quantities ``term`` fitted (``label``: readable, for tables)."""
    vals, stds = f.named(), f.std()
    params = {}
    for p in term.params:
        if p.name in vals:
            s = unit_scale(p.unit)
            sd = stds.get(p.name)
            params[p.name] = {"value": vals[p.name] * s, "std": None if sd is None else sd * s, "unit": p.unit}
            if sd is None:
                params[p.name]["note"] = "not identified by these recordings"
    if term.onset_s is not None:
        params["onset_s"] = {"value": float(term.onset_s), "std": profiled_std(f, term), "unit": "s"}
    if term.delay_s is not None:
        params["delay_s"] = {"value": float(term.delay_s), "std": profiled_std(f, term), "unit": "s"}
    for name, entry in params.items():
        const = f.spec.constants.get(name)
        entry["label"] = file_parameter_label(name, term.hyp.kind, term.hyp.target,
                                              const.description if const is not None else "")
    return params


def describe(f: HypFit, nominal: HypFit, K: int) -> list[dict]:
    lr = nominal.chi2 - f.chi2
    out = []
    for t in f.terms:
        params = _param_entry(f, t)
        text = ", ".join(f"{n} = {v['value']:.4g}" + (f" ± {v['std']:.2g}" if v.get("std") is not None else "")
                         + (f" {v['unit']}" if v.get("unit") not in (None, "1") else "")
                         + (" (not identified)" if "note" in v else "") for n, v in params.items())
        dof = max(1, f.n_hyp)
        out.append({"effect": t.hyp.id, "kind": t.hyp.kind, "target": t.hyp.target,
                    "description": t.hyp.meaning + (f": {text}" if text else ""), "parameters": params,
                    "evidence": {"lr": float(lr), "delta_bic": float(delta_bic(nominal, f, K)),
                                 "joint": len(f.terms) > 1,
                                 "p_value": float(chi2.sf(max(lr, 0.0), dof))}})
    return out


def corrected_file(f: HypFit, text: str) -> dict:
    """The corrected model file (JSON document): the hypotheses' edits, fitted values, initial state."""
    f.use()
    y0s, _ = f.objective._unpack(f.theta)
    fm = f.fm
    doc = trained_model_file(fm, y0s[0])
    delays = [t for t in f.terms if t.hyp.delay]
    if delays:
        text += " [delays are not expressible in a model file: " + "; ".join(
            f"{t.hyp.id} = {t.delay_s:g} s" for t in delays) + "]"
    doc["name"] = f"{fm.spec.name}_corrected"[:200]
    doc["description"] = text[:5000]
    for c in doc.get("constants", {}).values():  # a value fitted onto a bound stays valid
        if "bounds" in c:
            c["bounds"] = [min(c["bounds"][0], c["value"]), max(c["bounds"][1], c["value"])]
    validate_model_file(doc)  # the corrected model is a valid model file
    return doc


def as_sensed(f: HypFit, preds: Sequence[dict], recs: Sequence[Recorded]) -> list[dict]:
    """Predictions ``preds`` (one {column: (N+1,)} per recording) as the sensors of ``f`` report them:
    a delayed sensor's column shows the model's output at t − d (the first value held before the
    record starts), so an overlay compares it with the readings as recorded. Other columns as given."""
    from semidae.core.diagnose.hypotheses import channel_column

    out = [dict(p) for p in preds]
    for term in f.terms:
        if term.hyp.kind != "sensor_delay" or not term.delay_s:
            continue
        col = channel_column(f.fm.model, term.hyp.target)
        for p, r in zip(out, recs):
            if col in p:
                t = r.t0_s + r.dt_s * np.arange(len(p[col]))
                p[col] = np.interp(t - term.delay_s, t, p[col])
    return out


def holdout_overlay(recs: Sequence[Recorded], nom_preds, cor_preds, first: Sequence[int], control_names) -> dict | None:
    if not recs:
        return None
    r, k = recs[0], first[0]
    t = r.t0_s + r.dt_s * np.arange(r.n_steps + 1)
    return {"t": t[k:].tolist(),
            "channels": {c: {"recorded": r.observed[c][k:].tolist(), "nominal": nom_preds[0][c][k:].tolist(),
                             "corrected": cor_preds[0][c][k:].tolist()} for c in sorted(r.observed)}}


def residual_overlay(nominal: HypFit, final: HypFit) -> dict:
    def first(f):
        return {c: e.tolist() for i, c, e in residual_blocks(f) if i == 0}

    r = nominal.objective.recordings[0]
    return {"t": (r.t0_s + r.dt_s * np.arange(r.n_steps + 1)).tolist(),
            "channels": {c: {"nominal": v, "corrected": first(final)[c]} for c, v in first(nominal).items()}}


#: holdout RMS in σ of the estimated noise below which that σ is taken to hold model error (a
#: prediction at the noise level reads 1 within a few sampling errors, ~0.1 for 400 samples)
NOISE_SIGMA_FLOOR = 0.7


def noise_sigma_errors(errs: dict, noise: dict | None, key: str = "rmse") -> dict:
    """Holdout RMSE per channel in units of the σ of the estimated noise itself, for the channels
    whose noise model is coloured: {channel: RMSE / σ}, σ = the AR model's marginal σ (boundary
    units, :meth:`semidae.core.diagnose.noise.NoiseModel.marginal_sigma_units`). ``key``: the
    error figure of ``errs[channel]`` to convert (``"robust_rmse"`` for the spike-robust one).

    The weights' σ (``rms_noise_units``) comes from second differences, unbiased for white noise
    only: for AR(1) noise of lag-1 correlation ρ it estimates σ √(1 − 4ρ/3 + ρ²/3), 0.57 σ at ρ = 0.6,
    so a holdout predicted to the noise level would read 1.8 "noise units". ``noise``: the noise
    models of the chosen fit's residual (channel → NoiseModel); white channels are left out."""
    out = {}
    for c, v in errs.items():
        m = (noise or {}).get(c)
        if m is None or m.p == 0:
            continue
        out[c] = float(v[key] / (m.marginal_sigma_units() * m.sigma_units))
    return out


def holdout_summary(nom: dict, cor: dict, noise: dict | None = None) -> dict:
    """Does the correction generalise? RMS over every holdout channel (noise units), nominal and
    corrected, and a plain verdict. With coloured noise models (``noise``, see
    :func:`noise_sigma_errors`) also the corrected RMS in σ of the estimated noise itself
    (``rms_noise_sigma_corrected``; white channels counted in their noise units), which reads about
    1 for a prediction at the noise level; and ``robust_noise_sigma_corrected``, the same from
    1.4826 × median |error| per channel (:func:`semidae.core.diagnose.model_diagnosis.robust_rmse`),
    which the recordings' spikes do not inflate."""
    rn = float(np.sqrt(np.mean([v["rms_noise_units"] ** 2 for v in nom.values()])))
    rc = float(np.sqrt(np.mean([v["rms_noise_units"] ** 2 for v in cor.values()])))
    better = rc < 0.9 * rn
    failed = next((v["failed"] for v in cor.values() if v.get("failed")), None)
    if failed:
        return {"rms_noise_units_nominal": rn, "rms_noise_units_corrected": rc, "improves": False,
                "verdict": f"the corrected model cannot simulate the holdout ({failed}): treat the explanation "
                           "as unconfirmed"}
    out = {"rms_noise_units_nominal": rn, "rms_noise_units_corrected": rc, "improves": bool(better)}
    coloured = noise_sigma_errors(cor, noise)
    extra = ""
    if coloured:
        rs = float(np.sqrt(np.mean([coloured.get(c, v["rms_noise_units"]) ** 2 for c, v in cor.items()])))
        out["rms_noise_sigma_corrected"] = rs
        extra = f" ({rs:.3g} σ of the estimated noise itself, coloured on {', '.join(sorted(coloured))}"
        # a holdout predicted by a fitted model cannot beat its sensor noise: well below 1 σ, the
        # noise model's σ is too large (its AR model took up model error), so it is no yardstick
        extra += ("; below 1 σ of the noise, that noise model holds model error: read the noise units)"
                  if rs < NOISE_SIGMA_FLOOR else ")")
    with_robust = {c: v for c, v in cor.items() if "robust_rmse" in v}
    robust_sigma = noise_sigma_errors(with_robust, noise, "robust_rmse")
    robust = {c: robust_sigma.get(c, v["robust_noise_units"]) for c, v in with_robust.items()}
    if robust:
        rb = float(np.sqrt(np.mean([x ** 2 for x in robust.values()])))
        out["robust_noise_sigma_corrected"] = rb
        extra += f"; {rb:.3g} σ of the noise robust to spikes (1.4826 × median |error|)"
    out["verdict"] = (f"the corrected model predicts the holdout better: {rn:.3g} → {rc:.3g} noise units{extra}"
                      if better else
                      f"the correction does not carry over to the holdout ({rn:.3g} → {rc:.3g} noise units{extra}): "
                      f"treat the explanation as unconfirmed")
    return out
