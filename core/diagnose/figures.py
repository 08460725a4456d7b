"""The one-page picture of a diagnosis, for a report or a slide: ``diagnosis.png`` and ``diagnosis.svg``.

Three panels drawn from report.json (:func:`semidae.core.diagnose.report.write_outputs`):

- where: the equation × time map of the residual z-scores (the located equation stands out;
  dashed line at the onset when one was found);
- how much: the holdout channel that the correction improves most, recorded samples against the
  nominal and the corrected model, with model − recorded underneath;
- what: the best explanation's fitted change (its shape over α where it has one) and its
  parameters with 1 σ (Fisher) uncertainty.

Drawn with matplotlib (Agg backend, no display, no network; optional extra ``figures``); the
dashboard draws the same three panels with Plotly from the same report.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from semidae.core.diagnose.labels import TIME_AXIS, channel_label, channel_symbol, channel_unit, equation_label

#: page size (inches): A4 landscape
PAGE_IN = (11.69, 8.27)


class FiguresUnavailable(RuntimeError):
    """matplotlib is not installed (``pip install 'semidae[figures]'``)."""


def figures_available() -> bool:
    """Whether matplotlib can be imported (the figures are optional)."""
    import importlib.util

    return importlib.util.find_spec("matplotlib") is not None


def most_improved_channel(overlay: dict) -> str | None:
    """The overlay channel with the largest RMS(nominal − recorded) / RMS(corrected − recorded)."""
    best, gain = None, -1.0
    for name, s in (overlay.get("channels") or {}).items():
        rec = np.asarray(s.get("recorded", []), float)
        if not rec.size or "nominal" not in s or "corrected" not in s:
            continue
        nom = np.sqrt(np.nanmean((np.asarray(s["nominal"], float) - rec) ** 2))
        cor = np.sqrt(np.nanmean((np.asarray(s["corrected"], float) - rec) ** 2))
        g = nom / cor if cor > 0 else np.inf
        if g > gain:
            best, gain = name, g
    return best


def _first_overlay(report: dict) -> dict:
    ov = report.get("holdout_overlay") or {}
    return ov[0] if isinstance(ov, list) and ov else ov if isinstance(ov, dict) else {}


def _residual_map(ax, fig, report: dict) -> None:
    rm = report.get("residual_map") or {}
    values = np.asarray(rm.get("values") or [[np.nan]], float)
    t = np.asarray(rm.get("t") or [0.0], float)
    eqs = [equation_label(e) for e in rm.get("equations", [])] or ["—"]
    finite = np.abs(values[np.isfinite(values)])
    zmax = float(np.quantile(finite, 0.99)) if finite.size else 1.0
    zmax = max(zmax, 1e-12)
    edges = np.concatenate([[t[0] - (t[1] - t[0]) / 2 if t.size > 1 else t[0] - 0.5],
                            (t[1:] + t[:-1]) / 2, [t[-1] + (t[-1] - t[-2]) / 2 if t.size > 1 else t[0] + 0.5]])
    mesh = ax.pcolormesh(edges, np.arange(len(eqs) + 1) - 0.5, values, cmap="RdBu_r", vmin=-zmax, vmax=zmax,
                         shading="flat")
    ax.set_yticks(range(len(eqs)), eqs)
    located = {equation_label(e) for e in (report.get("located") or {}).get("equations") or []}
    for tick in ax.get_yticklabels():  # the located equations in bold
        if tick.get_text() in located:
            tick.set_fontweight("bold")
    ax.invert_yaxis()
    ax.set_xlabel(TIME_AXIS)
    ax.set_ylabel("state equation")
    onset = (report.get("located") or {}).get("onset_s")
    title = "Where: residual z-score per state equation (located in bold)"
    if onset is not None:
        ax.axvline(float(onset), color="k", ls="--", lw=1.2)
        title += f" (dashed: onset {onset:.3g} s)"
    ax.set_title(title, loc="left", fontsize=11)
    fig.colorbar(mesh, ax=ax, label="z-score (σ)", pad=0.01)


def _overlay(ax, ax_diff, report: dict) -> None:
    ov = _first_overlay(report)
    name = most_improved_channel(ov)
    if name is None:
        ax.text(0.5, 0.5, "no holdout recording", ha="center", va="center", transform=ax.transAxes)
        ax.set_axis_off()
        ax_diff.set_axis_off()
        return
    s = ov["channels"][name]
    t = np.asarray(ov["t"], float)
    t = t - t[0]
    rec = np.asarray(s["recorded"], float)
    ax.plot(t, s["nominal"], color="#868e96", ls="--", lw=1.4, label="nominal model")
    ax.plot(t, s["corrected"], color="#2b8a3e", lw=1.4, label="corrected model")
    ax.plot(t, rec, ".", color="#212529", ms=2.5, alpha=0.7, label="recorded")
    ax.set_ylabel(channel_label(name))
    ax.set_title(f"How much: holdout {channel_symbol(name)}, the channel improved most", loc="left", fontsize=11)
    ax.legend(fontsize=8, loc="best", frameon=False)
    ax.tick_params(labelbottom=False)
    unit = channel_unit(name)
    ax_diff.axhline(0.0, color="#ced4da", lw=0.8)
    ax_diff.plot(t, np.asarray(s["nominal"], float) - rec, color="#868e96", ls="--", lw=1.0)
    ax_diff.plot(t, np.asarray(s["corrected"], float) - rec, color="#2b8a3e", lw=1.0)
    ax_diff.set_ylabel(f"model − recorded\n({unit})" if unit else "model − recorded", fontsize=9)
    ax_diff.set_xlabel(TIME_AXIS)


def _effect(ax, report: dict) -> None:
    items = report.get("explanation") or []
    if not items:
        ax.text(0.5, 0.5, "no explanation" if report.get("mismatch_detected") else "no mismatch: nothing to explain",
                ha="center", va="center", transform=ax.transAxes)
        ax.set_axis_off()
        return
    best = items[0]
    lines = []
    for pname, p in (best.get("parameters") or {}).items():
        std = p.get("std")
        unit = p.get("unit")
        unit = "" if unit in (None, "", "1") else f" {unit}"
        lines.append(f"{p.get('label') or pname} = {p['value']:.6g}" + (f" ± {std:.2g}" if std is not None else "") + unit)
    shape = best.get("shape") or {}
    effect = best.get("effect", "")
    if shape.get("alpha_deg") and shape.get("delta"):
        ax.plot(shape["alpha_deg"], shape["delta"], color="#d6336c", lw=1.8)
        ax.axhline(0.0, color="#ced4da", lw=0.8)
        lo, hi = min(min(shape["delta"]), 0.0), max(max(shape["delta"]), 0.0)
        span = (hi - lo) or 1.0
        ax.set_ylim(lo - 0.05 * span, hi + 0.7 * span)  # the curve under the parameters' box
        ax.set_xlabel("α (deg)")
        unit = " (dimensionless)" if effect.endswith("_coefficient") else ""  # C_L, C_D: the slots with a shape
        ax.set_ylabel(f"fitted change of {effect.replace('_', ' ')}{unit}", fontsize=9)
    else:
        ax.set_axis_off()
    ax.set_title(f"What: {effect.replace('_', ' ')}" + (f" ({best['variant']})" if best.get("variant") else ""),
                 loc="left", fontsize=11)
    text = "\n".join(lines + ["(± 1 σ, Fisher information)"]) if lines else "no fitted parameter"
    ax.text(0.98, 0.96, text, transform=ax.transAxes, fontsize=9, va="top", ha="right",
            bbox={"boxstyle": "round", "fc": "white", "ec": "#adb5bd"})


def diagnosis_figure(report: dict):
    """The matplotlib Figure of the three panels (A4 landscape)."""
    try:
        import matplotlib
        matplotlib.use("Agg", force=False)
        from matplotlib.figure import Figure
    except ImportError as exc:
        raise FiguresUnavailable("the figures need matplotlib: pip install 'semidae[figures]' "
                                 "(or pip install matplotlib)") from exc
    fig = Figure(figsize=PAGE_IN, layout="constrained")
    grid = fig.add_gridspec(3, 2, height_ratios=[1.1, 1.0, 0.45])
    _residual_map(fig.add_subplot(grid[0, :]), fig, report)
    ax = fig.add_subplot(grid[1, 0])
    _overlay(ax, fig.add_subplot(grid[2, 0], sharex=ax), report)
    _effect(fig.add_subplot(grid[1:, 1]), report)
    verdict = report.get("verdict", "")
    fig.suptitle(f"What the diagnosis found: {verdict}", fontsize=14, x=0.01, ha="left")
    return fig


def write_figures(report: dict, out_dir: str | Path, stem: str = "diagnosis") -> list[str]:
    """Write ``stem.png`` (150 dpi) and ``stem.svg`` into ``out_dir``; returns the file names."""
    fig = diagnosis_figure(report)
    out = Path(out_dir)
    names = [f"{stem}.png", f"{stem}.svg"]
    fig.savefig(out / names[0], dpi=150)
    fig.savefig(out / names[1])
    return names
