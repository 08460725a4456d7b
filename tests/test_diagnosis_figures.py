"""The diagnosis as a person reads it: the one-page figure (PNG and SVG) and report.html.

A small report of the shape write_outputs produces is made here (an A-equation error growing from
20 s, a holdout where the correction fits); ``semidae diagnose --figures`` on a real diagnosis is
checked in tests/test_diagnose.py.
"""
from __future__ import annotations

import json
import re
import struct
import xml.etree.ElementTree as ET

import numpy as np
import pytest

pytest.importorskip("matplotlib")

from semidae.core.diagnose.figures import most_improved_channel, write_figures
from semidae.core.diagnose.report import render_html

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _report(onset=20.0):
    t = 419.0 + 0.2 * np.arange(101)
    rng = np.random.default_rng(0)
    rec_A = 67.7 + 0.05 * (t - 419) + 1e-3 * rng.standard_normal(t.size)
    rec_H = 75883 - 30 * (t - 419) + 5 * rng.standard_normal(t.size)
    eqs = ["H", "xi", "lambda", "V", "gamma", "A"]
    values = np.zeros((6, 4))
    values[5, 1:] = [40, 80, 120]
    return {
        "mismatch_detected": True, "verdict": "mismatch detected",
        "test": {"whiteness": {"statistic": 50.0, "threshold": 9.3, "p_value": 1e-4}, "score": {"candidate": "lift_coefficient:scale", "statistic": 80.0, "threshold": 15.9}},
        "located": {"channels": ["A_deg"], "equations": ["A"], "onset_s": onset, "drivers": ["tau", "alpha"]},
        "residual_map": {"equations": eqs, "t": [2.5, 7.5, 12.5, 17.5], "values": values.tolist()},
        "explanation": [{"effect": "lift_coefficient", "variant": "scale", "description": "C_L = 0.9 × nominal",
                         "parameters": {"C_L_scale": {"value": 0.89999, "std": 4.4e-5, "unit": "1",
                                                      "label": "lift coefficient C_L, times nominal"}},
                         "shape": {"alpha_deg": [38.0, 50.0, 65.0], "delta": [-0.08, -0.1, -0.09]},
                         "evidence": {"delta_bic": 500.0, "lr": 510.0}}],
        "alternatives": [],
        "fit": {"recordings": {"nominal": {"A_deg": {"rms_noise_units": 90.0}}, "corrected": {"A_deg": {"rms_noise_units": 1.0}}},
                "holdouts": [{"name": "h", "errors_noise_units": {"A_deg": {"nominal": 97.0, "corrected": 0.9}}}]},
        "holdout_overlay": {"t": t.tolist(), "channels": {
            "H_m": {"recorded": rec_H.tolist(), "nominal": (rec_H + 2).tolist(), "corrected": (rec_H + 1.5).tolist()},
            "A_deg": {"recorded": rec_A.tolist(), "nominal": (rec_A + 0.1).tolist(), "corrected": (rec_A + 1e-4).tolist()}}},
        "residuals": {"t": t.tolist(), "channels": {c: {"nominal": rng.standard_normal(t.size).tolist(),
                                                         "corrected": rng.standard_normal(t.size).tolist()}
                                                     for c in ("H_m", "xi_deg", "lambda_deg", "V_mps", "gamma_deg", "A_deg", "beta_deg")}},
    }


def test_the_overlay_opens_on_the_channel_the_correction_improves_most():
    # A: 0.1 -> 1e-4 (×1000); H: 2 -> 1.5 (×1.3)
    assert most_improved_channel(_report()["holdout_overlay"]) == "A_deg"


def test_png_and_svg_are_written_and_valid(tmp_path):
    names = write_figures(_report(), tmp_path)
    assert names == ["diagnosis.png", "diagnosis.svg"]
    png = (tmp_path / "diagnosis.png").read_bytes()
    assert png[:8] == PNG_SIGNATURE and png[12:16] == b"IHDR"
    width, height = struct.unpack(">II", png[16:24])
    # A4 landscape at 150 dpi (matplotlib truncates the pixel count)
    assert abs(width - 11.69 * 150) <= 1 and abs(height - 8.27 * 150) <= 1, (width, height)
    root = ET.parse(tmp_path / "diagnosis.svg").getroot()
    assert root.tag == "{http://www.w3.org/2000/svg}svg"
    svg = (tmp_path / "diagnosis.svg").read_text(encoding="utf-8")
    # matplotlib writes text as glyph paths with the string in a comment / title; the titles are there
    for words in ("Where", "How much", "What", "lift coefficient C_L, times nominal"):
        assert words in svg, words
    assert "C_L_scale" not in svg  # the fitted parameter by its label, not the report's key


def _figures(page: str) -> list[dict]:
    return [json.loads(m) for m in re.findall(r"\(function\(f\)\{return \[f\.data, f\.layout, \{responsive: true\}\]\}\)\((.*?)\)\);", page)]


@pytest.mark.parametrize("onset", [20.0, None])
def test_report_html_reads_at_a_glance(onset):
    page = render_html(_report(onset), "diagnosis.png")
    figs = _figures(page)
    assert len(figs) == 4  # map, residual small multiples, most improved holdout channel, holdout small multiples
    for f in figs:
        axes = [k for k in f["layout"] if re.fullmatch(r"[xy]axis\d*", k)]
        assert axes
        for k in axes:
            title = f["layout"][k]["title"]["text"]
            # y axes name a unit or noise units; the bottom x axes the one time convention
            if k.startswith("y"):
                assert re.search(r"\(|σ|equation", title), (k, title)
            elif title:
                assert title == "t − t₀ (s, t₀ = first sample)"
        per_axis = {}
        for tr in f["data"]:
            per_axis[tr.get("yaxis", "y")] = per_axis.get(tr.get("yaxis", "y"), 0) + 1
        assert max(per_axis.values()) <= 7
    assert "onset – s" not in page and "onset None" not in page
    assert ("20 s after the first sample" in page) == (onset is not None)
    assert "elapsed time t − t₀, α" in page and ">tau<" not in page and "tau," not in page
    assert "<td class=num>0.89999</td><td class=num>4.4e-05</td><td>dimensionless</td>" in page
    # the fitted parameter by its readable label, never by the report's key
    assert "<td>lift coefficient C_L, times nominal</td><td class=num>0.89999</td>" in page and ">C_L_scale<" not in page
    assert "src='diagnosis.png'" in page
    assert "xi_deg" not in re.sub(r"<script>.*?</script>", "", page, flags=re.S)  # channels by symbol and unit
