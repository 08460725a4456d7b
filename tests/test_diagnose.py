"""End-to-end diagnosis on concealed effects: no false alarm, effect ranked first, onset, holdout.

Tolerances follow the benchmark criteria of the issue: onset within 3 s; holdout prediction of
the corrected model within 1 σ RMS of the noise-free truth or 5x better than the nominal model.
"""

import json

import numpy as np
import pytest

from semidae.core.diagnose.api import diagnose
from semidae.core.data.synth import synthesize


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_null_case_no_false_alarm(seed):
    rec, _, _ = synthesize([], seed=seed, steps=300)
    rep = diagnose([rec])
    assert rep["mismatch_detected"] is False, rep["test"]
    assert rep["verdict"] == "no significant mismatch"
    assert rep["explanation"] == [] and rep["located"]["onset_s"] is None
    # synthesize starts every recording on the description's state: the fitted start stays within
    # the noise of the first samples, far inside its prior
    (shifts,) = rep["fit"]["initial_state_shifts"]["nominal"]
    assert all(abs(shifts[c]["in_prior_sigma"]) < 1.0 for c in ("H_m", "xi_deg", "lambda_deg", "V_mps", "A_deg"))


def _holdout_rms(rep, key):
    h = rep["fit"]["holdouts"][0]["errors_noise_units"]
    return float(np.sqrt(np.mean([v[key] ** 2 for v in h.values()])))


def test_lift_loss_with_onset_is_named_timed_and_fixed():
    effects = ["lift_coefficient=scale:0.9@onset_s=30"]
    rec, truth, _ = synthesize(effects, seed=21, steps=300)
    hold, htruth, _ = synthesize(effects, seed=22, steps=300)
    rep = diagnose([rec], [hold], truths=[truth], holdout_truths=[htruth])
    assert rep["mismatch_detected"]
    best = rep["explanation"][0]
    assert best["effect"] == "lift_coefficient"
    k = best["parameters"]["C_L_scale"]
    assert k["label"] == "lift coefficient C_L, times nominal" and best["parameters"]["onset_s"]["label"] == "onset"
    assert abs(k["value"] - 0.9) < max(4 * k["std"], 2e-3)
    assert abs(rep["located"]["onset_s"] - 30.0) <= 3.0
    nom, cor = _holdout_rms(rep, "nominal_vs_truth"), _holdout_rms(rep, "corrected_vs_truth")
    assert cor <= 1.0 or 5 * cor <= nom, (nom, cor)
    assert nom > 5.0  # the effect is large on the holdout
    summary = rep["fit"]["holdout_summary"]
    assert summary["improves"] and summary["rms_noise_units_corrected"] < summary["rms_noise_units_nominal"]


def test_partial_channels_drag_ranked_first():
    rec, _, _ = synthesize(["drag_coefficient=scale:1.05"], seed=31, channels=["V_mps", "A_deg", "beta_deg"], steps=300)
    rep = diagnose([rec])
    assert rep["mismatch_detected"]
    # without H, ξ, λ recorded a 5 % drag rise and a 5 % lift loss can come within a few BIC units of each
    # other: then the report must say so (ambiguous, naming both) rather than pick one silently
    first = rep["explanation"][0]["effect"]
    pair = [k.split(":")[0] for k in (rep["ambiguity"] or {}).get("between", [])]
    assert first == "drag_coefficient" or (rep["ambiguous"] and "drag_coefficient" in pair)
    assert "V" in rep["located"]["equations"]


@pytest.mark.slow
def test_cli_diagnose_writes_report_model_and_holdout_csvs(tmp_path):
    from semidae.core.interfaces.cli import main
    from semidae.core.data.recordings import read_recording

    for name, seed in (("rec", 41), ("hold", 42)):
        assert main(["synth", "--effect", "sensor_bias=A_deg:0.02", "--seed", str(seed), "--steps", "200",
                     "--out", str(tmp_path / f"{name}.csv")]) == 0
    out = tmp_path / "out"
    assert main(["diagnose", str(tmp_path / "rec.csv"), "--holdout", str(tmp_path / "hold.csv"),
                 "--out", str(out), "--quiet", "--figures"]) == 0
    rep = json.loads((out / "report.json").read_text())
    # --figures: the one-page picture as a PNG and an SVG (tests/test_diagnosis_figures.py checks its content)
    assert {"diagnosis.png", "diagnosis.svg"} <= set(rep["files"])
    assert (out / "diagnosis.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "diagnosis.svg").read_text(encoding="utf-8").lstrip().startswith("<?xml")
    for key in ("mismatch_detected", "test", "located", "explanation", "ambiguous", "fit", "residual_map",
                "holdout_overlay"):
        assert key in rep
    assert rep["explanation"][0]["effect"] == "sensor_bias"
    bias = rep["explanation"][0]["parameters"]["bias_A_deg"]
    assert abs(bias["value"] - 0.02) < 4 * bias["std"]
    assert "plotly" in (out / "report.html").read_text()[:2_000_000].lower()
    for lab in ("nominal", "corrected"):
        h = read_recording(out / f"holdout_{lab}.csv")
        assert len(h.channels) == 7 and h.n_steps == 200
    # the corrected model is loadable by `semidae simulate`
    assert main(["simulate", "--alpha", str(tmp_path / "hold.csv"), "--model", str(out / "model.json"),
                 "--out", str(tmp_path / "sim.csv")]) == 0
    model = json.loads((out / "model.json").read_text())
    assert abs(model["observation_offsets"]["A_deg"] - bias["value"]) < 1e-12
    # the initial-state prior is the user's to set; inf removes it (reported as null: strict JSON)
    out2 = tmp_path / "out2"
    assert main(["diagnose", str(tmp_path / "rec.csv"), "--initial-state-sigma", "H_m=inf", "V_mps=3",
                 "--out", str(out2), "--quiet"]) == 0
    prior = json.loads((out2 / "report.json").read_text())["fit"]["initial_state_prior_sigma"]
    assert prior["H_m"] is None and prior["V_mps"] == 3.0 and prior["A_deg"] == 0.01
    assert main(["diagnose", str(tmp_path / "rec.csv"), "--initial-state-sigma", "H_m=-5",
                 "--out", str(out2), "--quiet"]) == 2
    assert main(["simulate", "--alpha", str(tmp_path / "hold.csv"), "--out", str(tmp_path / "sim0.csv")]) == 0
    sim, sim0 = read_recording(tmp_path / "sim.csv"), read_recording(tmp_path / "sim0.csv")
    np.testing.assert_allclose(sim.columns["A_deg"] - sim0.columns["A_deg"], bias["value"], atol=1e-9)
    assert main(["diagnose", str(tmp_path / "missing.csv"), "--out", str(out)]) == 2


def test_a_search_the_cpu_budget_stops_is_reported():
    """With no CPU budget the vehicle's selection fits its first candidate only: the path holds a
    budget row naming the candidates left, and report.json ``warnings`` says the choice may
    differ with a larger budget (the budget is a safety valve, never silent)."""
    rec, _, _ = synthesize(["lift_coefficient=scale:0.9"], seed=23, steps=300)
    rep = diagnose([rec], budget_s=0.0)
    assert rep["mismatch_detected"]
    rows = [r for r in rep["selection_path"] if r.get("step") == "budget"]
    assert rows and rows[0]["stage"] == "single fits" and rows[0]["skipped"], rep["selection_path"]
    assert len(rep["warnings"]) == len(rows)
    assert "single fits" in rep["warnings"][0] and rows[0]["skipped"][0] in rep["warnings"][0]
