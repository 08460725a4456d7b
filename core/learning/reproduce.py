"""``semidae reproduce``: the paper's experiment into a directory — results.json, model.json
(the best trained model, loadable by ``semidae simulate --model``) and report.html (Plotly,
self-contained: the plotly.js of the installed package is embedded, nothing is fetched)."""

from __future__ import annotations

import html
import json
import os
from pathlib import Path

from semidae.core.common.progress import Progress
from semidae.core.common.files import atomic_write
from semidae.core.models.description import save_description
from semidae.core.learning.experiment import ExperimentConfig, run_experiment

ROWS = ("paper", "semi_empirical_5", "semi_empirical_best", "semi_empirical_shape_paper_data", "nominal", "narx")
SETS = ("train", "validation", "test")


def arm_labels(results: dict) -> dict[str, str]:
    """The name a reader sees for each arm (tables, legends, the dashboard), with the sizes of this run.

    ``results["config"]`` gives the sequence counts and the paper's hidden-layer size, so a quick
    run's labels say what that run did.
    """
    cfg = results.get("config") or {}
    n_paper, n_best, hidden = cfg.get("train_sequences", 3), cfg.get("train_sequences_best", 12), cfg.get("hidden_paper", 5)
    return {
        "paper": "paper (reported)",
        "nominal": "nominal model, untrained",
        "semi_empirical_5": f"semi-empirical, the paper's protocol (1–{hidden}–1 tanh, {n_paper} sequences)",
        "semi_empirical_best": f"semi-empirical, module chosen by validation ({n_best} sequences)",
        "semi_empirical_shape_paper_data": f"the chosen module on the paper's {n_paper} sequences",
        "narx": f"NARX black box, free run ({n_best} sequences)",
    }


def with_labels(results: dict) -> dict:
    """``results`` with a readable ``label`` in every arm's entry (the JSON keys stay as they are)."""
    labels = arm_labels(results)
    return {k: ({**v, "label": labels[k]} if k in labels and isinstance(v, dict) else v) for k, v in results.items()}


#: short arm names for legends
ARM_SHORT = {"semi_empirical_5": "paper's protocol (1–5–1)", "semi_empirical_best": "chosen module",
             "semi_empirical_shape_paper_data": "chosen module, paper's data", "nominal": "nominal", "narx": "NARX"}


def _table(results: dict) -> str:
    labels = arm_labels(results)
    head = "".join(f"<th>{s} MSE (deg²)</th><th>{s} RMSE (deg)</th>" for s in SETS)
    rows = []
    for name in ROWS:
        r = results.get(name, {})
        cells = []
        for s in SETS:
            e = r.get(s) or {}
            mse, rmse = e.get("mse_deg2"), e.get("rmse_deg")
            cells.append(f"<td>{'' if mse is None else f'{mse:.3e}'}</td><td>{'' if rmse is None else f'{rmse:.3e}'}</td>")
        desc = html.escape(str(r.get("description", r.get("note", ""))))
        rows.append(f"<tr><th>{html.escape(r.get('label') or labels[name])}</th>{''.join(cells)}<td>{desc}</td></tr>")
    return f"<table><tr><th></th>{head}<th>what</th></tr>{''.join(rows)}</table>"


def report_html(results: dict) -> str:
    """The report page: the paper's Fig. 2 on a test sequence, training curves, C_L learned, table."""
    import plotly.graph_objects as go
    from plotly.offline import get_plotlyjs
    from plotly.subplots import make_subplots

    p = results["plots"]
    fig = make_subplots(rows=4, cols=1, shared_xaxes=True, vertical_spacing=0.06,
                        subplot_titles=("α (control)", "A: recorded against the chosen semi-empirical model",
                                        "β (bank angle, solved from the constraint)", "absolute error of A"))
    fig.add_trace(go.Scatter(x=p["t"], y=p["alpha_deg"], name="α", line_shape="hv"), 1, 1)
    fig.add_trace(go.Scatter(x=p["t"], y=p["A_recorded_deg"], name="A recorded"), 2, 1)
    fig.add_trace(go.Scatter(x=p["t"], y=p["A_model_deg"], name="A model", line={"dash": "dash"}), 2, 1)
    fig.add_trace(go.Scatter(x=p["t"], y=p["beta_deg"], name="β model"), 3, 1)
    fig.add_trace(go.Scatter(x=p["t"], y=p["error_deg"], name="|error of A|, chosen module"), 4, 1)
    nominal_err = [abs(a - b) for a, b in zip(p["A_nominal_deg"], p["A_recorded_deg"])]
    fig.add_trace(go.Scatter(x=p["t"], y=nominal_err, name="|error of A|, nominal model", line={"dash": "dot"}), 4, 1)
    for r, title in ((1, "α (deg)"), (2, "A (deg)"), (3, "β (deg)"), (4, "|error of A| (deg)")):
        fig.update_yaxes(title_text=title, row=r, col=1)
    fig.update_xaxes(title_text="t (s, mission time)", row=4, col=1)
    fig.update_layout(height=900, title="A test sequence (the paper's Fig. 2)", margin={"t": 80, "b": 50})

    curves = go.Figure()
    for arm, rows in results["history"].items():
        its = [r["iteration"] for r in rows]
        name = ARM_SHORT.get(arm, arm)
        curves.add_trace(go.Scatter(x=its, y=[r["train_rmse_deg"] for r in rows], name=f"{name}, train"))
        curves.add_trace(go.Scatter(x=its, y=[r["validation_rmse_deg"] for r in rows], name=f"{name}, validation",
                                    line={"dash": "dash"}))
    curves.update_layout(title="Training curves: RMSE of A per LM iteration", margin={"t": 60, "b": 50},
                         xaxis_title="LM iteration", yaxis_title="RMSE of A (deg)")
    curves.update_yaxes(type="log", dtick=1, exponentformat="power")  # one label per decade: no overlap

    lift = go.Figure()
    lc = results["lift_curve"]
    first = next(iter(lc.values()))
    lift.add_trace(go.Scatter(x=first["alpha_deg"], y=first["truth"], name="failure law (truth)"))
    for arm, c in lc.items():
        lift.add_trace(go.Scatter(x=c["alpha_deg"], y=c["learned"],
                                  name=f"{ARM_SHORT.get(arm, arm)} (max error {c['max_abs_error']:.2g})",
                                  line={"dash": "dash"}))
    lift.update_layout(title="Lift coefficient learned through the dynamics", xaxis_title="α (deg)",
                       yaxis_title="C_L (dimensionless)", margin={"t": 60, "b": 50})

    parts = [f.to_html(full_html=False, include_plotlyjs=False) for f in (fig, curves, lift)]
    ratio = results.get("ratios", {})
    summary = (f"<p>Test RMSE of A, chosen module / paper: {ratio.get('best_over_paper_test_rmse', float('nan')):.3g}; "
               f"chosen module / NARX: {ratio.get('best_over_narx_test_rmse') or float('nan'):.3g}.</p>")
    return ("<!doctype html><html><head><meta charset='utf-8'><title>semidae: the paper's experiment</title>"
            f"<script>{get_plotlyjs()}</script><style>body{{font-family:sans-serif;margin:1em 2em}}"
            "table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:2px 6px;font-size:13px}</style></head>"
            "<body><h1>The paper's experiment reproduced</h1>"
            "<p>Failure: C_L + τ sin(80α); A observed; RTRL + Levenberg–Marquardt through the Radau IIA F-layer.</p>"
            f"{_table(results)}{summary}{''.join(parts)}</body></html>")




def reproduce_to_dir(out_dir: str | os.PathLike, *, quick: bool = False, seed: int = 0,
                     config: ExperimentConfig | None = None,
                     progress: Progress | None = None) -> dict:
    """Run the experiment and write results.json, model.json, report.html; returns results + files."""
    cfg = config or (ExperimentConfig.quick_config(seed) if quick else ExperimentConfig(seed=seed))
    out = run_experiment(cfg, progress)
    d = Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    results = with_labels(out["results"])
    atomic_write(d / "results.json", json.dumps(results, indent=1))
    save_description(out["best_model"], d / "model.json")
    atomic_write(d / "report.html", report_html(results))
    return {**{k: results[k] for k in ROWS}, "ratios": results["ratios"], "plots": results["plots"],
            "history": results["history"], "files": ["results.json", "model.json", "report.html"],
            "seconds": results["seconds"]}
