"""Diagnosis outputs: report.json, report.html (Plotly, offline), model.json, holdout CSVs.

report.json keys: mismatch_detected, verdict, test, noise, located {channels, equations,
onset_s, drivers, ...}, residual_map {equations, t, values}, explanation (best first:
{effect, description, parameters {name: {value, std, unit}}, evidence}), alternatives,
ambiguous, ambiguity, neural, fit (errors before/after in noise units on the recordings and
holdouts), holdout_overlay {t, channels: {name: {recorded, nominal, corrected}}}, residuals,
screening, corrected_model, seconds, files.
"""

from __future__ import annotations

import html
import json
from pathlib import Path

import numpy as np

from semidae.core.models.description import parse_description, save_description
from semidae.core.common.files import jsonable
from semidae.core.data.recordings import write_recording

ALL = ("H_m", "xi_deg", "lambda_deg", "V_mps", "gamma_deg", "A_deg", "beta_deg")


def write_outputs(result: dict, out_dir: str | Path, holdout_names: list[str]) -> dict:
    """Write every output file; returns the JSON report (with ``files``)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    internal = result.get("_internal", {})
    files = ["report.json", "report.html", "model.json"]
    save_description(parse_description(result["corrected_model"]), out / "model.json")
    holds = internal.get("holdouts", [])
    for h in holds:
        stem = "holdout" if len(holds) == 1 else f"holdout_{h['name']}"
        for lab in ("nominal", "corrected"):
            p = h[lab]
            rec_t = None
            cols = {c: p[c] for c in ALL if c in p}
            n = len(next(iter(cols.values())))
            rec_t = h.get("t")
            if rec_t is None:
                ov = result.get("holdout_overlay") or {}
                rec_t = ov.get("t") if len(holds) == 1 else None
            if rec_t is None or len(rec_t) != n:
                rec_t = np.arange(n, dtype=float)
            cols["alpha_deg"] = h.get("alpha_deg", np.zeros(n))
            write_recording(out / f"{stem}_{lab}.csv", np.asarray(rec_t, float), cols)
            files.append(f"{stem}_{lab}.csv")
    report = {k: v for k, v in result.items() if k != "_internal"}
    report["files"] = files
    report = jsonable(report)
    (out / "report.json").write_text(json.dumps(report, indent=1))
    (out / "report.html").write_text(render_html(report))
    return report


def _fig(data, layout) -> str:
    return json.dumps({"data": data, "layout": layout})


def render_html(rep: dict) -> str:
    """Self-contained HTML report with Plotly embedded (works offline)."""
    import plotly.offline

    figs = []
    rm = rep.get("residual_map") or {}
    if rm.get("values"):
        figs.append(("Equation × time map (z of an additive error per state equation)",
                     _fig([{"type": "heatmap", "z": rm["values"], "x": rm["t"], "y": rm["equations"],
                            "colorscale": "RdBu", "zmid": 0}],
                          {"xaxis": {"title": "time since first sample (s)"}, "height": 320})))
    res = rep.get("residuals") or {}
    if res.get("channels"):
        t0 = res["t"][0]
        data = []
        for c, v in res["channels"].items():
            data.append({"type": "scatter", "mode": "lines", "name": f"{c} nominal",
                         "x": [t - t0 for t in res["t"]], "y": v["nominal"]})
            data.append({"type": "scatter", "mode": "lines", "name": f"{c} corrected", "line": {"dash": "dot"},
                         "x": [t - t0 for t in res["t"]], "y": v["corrected"]})
        figs.append(("Residuals of the first recording (noise units)",
                     _fig(data, {"xaxis": {"title": "time since first sample (s)"},
                                 "yaxis": {"title": "residual / σ"}, "height": 420})))
    ov = rep.get("holdout_overlay") or {}
    for c, v in (ov.get("channels") or {}).items():
        data = [{"type": "scatter", "mode": "markers", "marker": {"size": 3}, "name": "recorded", "x": ov["t"],
                 "y": v["recorded"]},
                {"type": "scatter", "mode": "lines", "name": "nominal", "x": ov["t"], "y": v["nominal"]},
                {"type": "scatter", "mode": "lines", "name": "corrected", "x": ov["t"], "y": v["corrected"]}]
        figs.append((f"Holdout {c}", _fig(data, {"height": 300, "xaxis": {"title": "t (s)"}, "yaxis": {"title": c}})))
    rows = []
    for e in rep.get("explanation") or []:
        ps = ", ".join(f"{k} = {p['value']:.6g}" + (f" ± {p['std']:.2g}" if p.get("std") is not None else "")
                       + f" {p['unit']}" for k, p in e["parameters"].items())
        rows.append(f"<tr><td>{html.escape(e['effect'])}</td><td>{html.escape(e['description'])}</td>"
                    f"<td>{html.escape(ps)}</td><td>ΔBIC {e['evidence']['delta_bic']:.1f}, LR "
                    f"{e['evidence']['lr']:.1f}</td></tr>")
    for e in rep.get("alternatives") or []:
        rows.append(f"<tr class=alt><td>{html.escape(e['effect'])} (alternative)</td><td>"
                    f"{html.escape(e['description'])}</td><td></td><td>ΔBIC {e['evidence']['delta_bic']:.1f}</td></tr>")
    loc = rep.get("located") or {}
    test = rep.get("test") or {}
    w, s = test.get("whiteness", {}), test.get("score", {})
    fit = rep.get("fit") or {}
    fit_rows = []
    for lab, tab in (("recordings", fit.get("recordings", {})),):
        for c in (tab.get("nominal") or {}):
            fit_rows.append(f"<tr><td>{lab}</td><td>{c}</td><td>{tab['nominal'][c]['rms_noise_units']:.3g}</td>"
                            f"<td>{tab['corrected'][c]['rms_noise_units']:.3g}</td></tr>")
    for h in fit.get("holdouts", []):
        for c, v in h["errors_noise_units"].items():
            fit_rows.append(f"<tr><td>holdout {html.escape(str(h['name']))}</td><td>{c}</td>"
                            f"<td>{v['nominal']:.3g}</td><td>{v['corrected']:.3g}</td></tr>")
    summary = fit.get("holdout_summary")
    holdout_html = f"<p><b>Holdout:</b> {html.escape(summary['verdict'])}</p>" if summary else ""
    amb = rep.get("ambiguity")
    amb_html = ""
    if amb:
        amb_html = (f"<p><b>Ambiguous:</b> {html.escape(' vs '.join(amb['between']))} (ΔBIC {amb['delta_bic']:.1f}). "
                    f"{html.escape(amb['experiment'].get('text', ''))}</p>")
    divs = "\n".join(f"<h3>{html.escape(t)}</h3><div id=f{i} class=fig></div>" for i, (t, _) in enumerate(figs))
    scripts = "\n".join(f"Plotly.newPlot('f{i}', ...(function(f){{return [f.data, f.layout]}})({j}));"
                        for i, (_, j) in enumerate(figs))
    return f"""<!doctype html><html><head><meta charset=utf-8><title>semidae diagnosis</title>
<style>body{{font-family:sans-serif;max-width:1100px;margin:auto}}table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:3px 6px;font-size:13px}}.alt{{color:#777}}</style>
<script>{plotly.offline.get_plotlyjs()}</script></head><body>
<h1>Diagnosis: {html.escape(rep.get('verdict', ''))}</h1>
<p>Whiteness test: T = {w.get('statistic', 0):.3g} (threshold {w.get('threshold', 0):.3g}, p = {w.get('p_value', 1):.2g});
score test ({html.escape(str(s.get('candidate')))}): χ² = {s.get('statistic', 0):.3g} (threshold {s.get('threshold') or 0:.3g}).</p>
<p>Located: channels {html.escape(', '.join(loc.get('channels', [])) or '–')}; equations
{html.escape(', '.join(loc.get('equations', [])) or '–')}; onset {loc.get('onset_s') if loc.get('onset_s') is not None else '–'} s;
drivers {html.escape(', '.join(loc.get('drivers', [])) or '–')}.</p>
<h2>Explanation</h2><table><tr><th>effect</th><th>description</th><th>parameters (± 1σ, Fisher)</th><th>evidence</th></tr>
{''.join(rows) or '<tr><td colspan=4>none</td></tr>'}</table>{amb_html}{holdout_html}
<h2>Fit (RMS error in noise units)</h2><table><tr><th>data</th><th>channel</th><th>nominal</th><th>corrected</th></tr>
{''.join(fit_rows)}</table>
{divs}
<script>{scripts}</script></body></html>"""
