"""Telemetry as it comes: lost samples, slow sensors and spikes in reading, training and diagnosis.

The proofs here: a recording with gaps is read (and a gap in the control refused by row and
column); the masked residual is the complete one with the missing rows deleted, and with a full
mask it is bit for bit the unmasked one (so recordings without gaps keep every figure); the vehicle
diagnosis names a sensor bias on a recording with 5 % of its cells lost and H at one fifth of the
rate; Huber IRLS in training recovers the clean fit's test error under 1 % ±20 σ spikes.
"""

import json
from dataclasses import replace

import numpy as np
import pytest

from semidae.core.data.recordings import RecordingError, from_arrays, read_recording, recording_to_csv_text
from semidae.core.learning import train as train_mod
from semidae.core.learning.train import Objective, Recorded, recorded_from, weighted_rows


def _csv(rows: str, header: str = "t,alpha_deg,H_m,A_deg") -> str:
    return header + "\n" + rows


# --------------------------------------------------------------------------- reading


def test_empty_and_nan_cells_of_an_output_channel_are_missing_samples():
    rec = read_recording(_csv("0,40,1000,67\n0.2,40,,67.1\n0.4,40,990,NaN\n0.6,40,985,67.3\n"))
    assert np.isnan(rec.columns["H_m"][1]) and np.isnan(rec.columns["A_deg"][2])
    assert rec.n_samples() == {"H_m": 3, "A_deg": 3}
    assert rec.present("H_m").tolist() == [True, False, True, True]
    # written back as empty cells and read again: the same recording
    text = recording_to_csv_text(rec, precision=None)
    assert text.splitlines()[2] == "0.2,40.0,,67.1"
    again = read_recording(text)
    for c in ("H_m", "A_deg"):
        assert np.array_equal(again.columns[c], rec.columns[c], equal_nan=True)


@pytest.mark.parametrize("rows, line, column", [
    ("0,40,1000,67\n0.2,,990,67.1\n0.4,40,980,67.2\n", 3, "alpha_deg"),      # a control gap
    ("0,40,1000,67\n0.2,nan,990,67.1\n0.4,40,980,67.2\n", 3, "alpha_deg"),
    ("0,40,1000,67\n,40,990,67.1\n0.4,40,980,67.2\n", 3, "t"),                # a time gap
])
def test_a_gap_in_time_or_control_is_refused_naming_row_and_column(rows, line, column):
    with pytest.raises(RecordingError) as exc:
        read_recording(_csv(rows))
    assert exc.value.row == line and exc.value.column == column


def test_a_channel_with_fewer_than_two_samples_and_inf_are_refused():
    with pytest.raises(RecordingError, match="only 1 sample"):
        read_recording(_csv("0,40,1000,67\n0.2,40,,67.1\n0.4,40,,67.2\n"))
    with pytest.raises(RecordingError) as exc:
        from_arrays([0, 0.2, 0.4], {"alpha_deg": [40, 40, 40], "A_deg": [67, np.inf, 67.2]})
    assert exc.value.column == "A_deg" and exc.value.row == 3
    with pytest.raises(RecordingError, match="control columns must be complete"):
        from_arrays([0, 0.2, 0.4], {"alpha_deg": [40, np.nan, 40], "A_deg": [67, 67.1, 67.2]})


# --------------------------------------------------------------------------- the masked objective


@pytest.fixture(scope="module")
def vehicle(built):
    from semidae.core.data.signals import random_steps
    from semidae.core.learning.experiment import lift_module, make_recordings

    recs = make_recordings([random_steps(60, seed=1), random_steps(60, seed=2)], ["a", "b"], noise_A_deg=1e-3)
    model, setup = built.paper()
    model.modules["lift_coefficient"] = lift_module("mlp", 3)
    return model, setup, model.select(modules=["lift_coefficient"]), recs


def _with_gaps(r: Recorded, rows) -> Recorded:
    x = r.observed["A_deg"].copy()
    x[list(rows)] = np.nan
    return replace(r, observed={"A_deg": x})


def test_missing_rows_are_left_out_of_residual_and_jacobian(vehicle):
    model, setup, sel, recs = vehicle
    gaps = [(3, 10, 11, 40), (0, 59)]
    full = Objective(model, setup, sel, recs)
    holey = Objective(model, setup, sel, [_with_gaps(r, g) for r, g in zip(recs, gaps)])
    th = full.initial_theta()
    r_full, J_full = full.residuals(th, jacobian=True)
    r_gap, J_gap = holey.residuals(th, jacobian=True)
    keep = np.ones(len(r_full), bool)
    n = len(recs[0].observed["A_deg"])
    for b, g in enumerate(gaps):
        keep[[b * n + k for k in g]] = False
    assert np.array_equal(r_gap, r_full[keep]) and np.array_equal(J_gap, J_full[keep])
    assert holey.data_rows() == keep.sum()
    e_full, e_gap = full.errors(th)["A_deg"]["mse"], holey.errors(th)["A_deg"]["mse"]
    d = r_full * full.sigma["A_deg"]
    assert e_gap == pytest.approx(np.mean(d[keep] ** 2), rel=1e-12) and e_full == pytest.approx(np.mean(d**2), rel=1e-12)
    assert holey.errors(th, r_gap)["A_deg"]["mse"] == pytest.approx(e_gap, rel=1e-12)


def test_a_full_mask_gives_bit_for_bit_the_unmasked_rows(vehicle, monkeypatch):
    """Force the masked code path with every sample present: the same numbers to the last bit."""
    model, setup, sel, recs = vehicle
    obj = Objective(model, setup, sel, recs)
    th = obj.initial_theta()
    preds, jacs = obj.predict(th, jacobian=True)
    plain = weighted_rows(recs, preds, jacs, obj.sigma)
    monkeypatch.setattr(train_mod, "present_mask", lambda x: np.ones(len(x), bool))
    for missing in ("drop", "zero"):
        masked = weighted_rows(recs, preds, jacs, obj.sigma, missing=missing)
        for a, b in zip(plain[0] + plain[1], masked[0] + masked[1]):
            assert np.array_equal(a, b)


# --------------------------------------------------------------------------- the diagnosis


def _gappy(effects, seed, steps=150):
    from semidae.core.data.synth import synthesize

    return synthesize(effects, seed=seed, steps=steps, drop_fraction=0.05, slow={"H_m": 5})


@pytest.mark.slow
def test_a_recording_with_lost_samples_and_a_slow_sensor_is_diagnosed(tmp_path):
    """5 % of every channel's cells lost and H at 1/5 of the rate: the sensor bias is still named,
    estimated within 4 σ, and the corrected holdout is within 1 noise σ of the noise-free truth."""
    from semidae.core.data.recordings import write_recording
    from semidae.core.diagnose.api import diagnose_to_dir

    for name, seed in (("rec", 41), ("hold", 42)):
        rec, truth, _ = _gappy(["sensor_bias=A_deg:0.02"], seed)
        write_recording(tmp_path / f"{name}.csv", rec)
    assert ",," in (tmp_path / "rec.csv").read_text()  # the gaps are in the file as empty cells
    rep = diagnose_to_dir([tmp_path / "rec.csv"], tmp_path / "out", [tmp_path / "hold.csv"], noise_model="auto")
    assert rep["mismatch_detected"] and rep["explanation"][0]["effect"] == "sensor_bias"
    bias = rep["explanation"][0]["parameters"]["bias_A_deg"]
    assert abs(bias["value"] - 0.02) < 4 * bias["std"]
    samples = {d["recording"]: d for d in rep["noise"]["samples"]["H_m"] if "recording" in d}
    assert samples["rec"]["rows"] == 151 and samples["rec"]["sample_stride"] == 5
    assert samples["rec"]["n_samples"] == rep["noise"]["channels"]["H_m"]["n_samples"] <= 31
    assert rep["noise"]["channels"]["H_m"]["sample_stride"] == 5
    assert rep["fit"]["holdout_summary"]["improves"]
    # report.json is strict JSON: a missing sample of the overlay is null (a gap in the plots)
    text = (tmp_path / "out" / "report.json").read_text()
    assert "NaN" not in text and None in json.loads(text)["holdout_overlay"]["channels"]["H_m"]["recorded"]


@pytest.mark.slow
def test_the_corrected_holdout_with_gaps_is_within_one_sigma_of_the_truth():
    from semidae.core.diagnose.api import diagnose

    rec, _, _ = _gappy(["sensor_bias=A_deg:0.02"], 43)
    hold, truth, _ = _gappy(["sensor_bias=A_deg:0.02"], 44)  # truth: what the sensor reads without noise
    rep = diagnose([rec], [hold], noise_model="auto", holdout_truths=[truth])
    assert rep["explanation"][0]["effect"] == "sensor_bias"
    errs = rep["fit"]["holdouts"][0]["errors_noise_units"]
    assert max(v["corrected_vs_truth"] for v in errs.values()) < 1.0, errs


@pytest.mark.slow
def test_diagnosis_with_a_full_mask_equals_the_complete_path(monkeypatch):
    """Every mask-aware step with an all-present mask forced on gives the report's numbers exactly."""
    from semidae.core.data.synth import synthesize
    from semidae.core.diagnose import api
    from semidae.core.diagnose import residuals as res_mod

    rec, _, _ = synthesize(["sensor_bias=A_deg:0.02"], seed=45, steps=120)
    keys = lambda r: (r["test"]["whiteness"]["statistic"], r["test"]["score"]["statistic"],  # noqa: E731
                      r["test"]["input_correlation"]["statistic"],
                      [(e["effect"], e["parameters"]) for e in r["explanation"]], r["fit"]["recordings"])
    plain = keys(api.diagnose([rec], noise_model="auto"))
    post = res_mod.HypothesisObjective.__post_init__

    def full_mask(self):
        post(self)
        self.row_mask = np.ones(self.n_data, bool)

    monkeypatch.setattr(res_mod.HypothesisObjective, "__post_init__", full_mask)
    monkeypatch.setattr(train_mod, "present_mask", lambda x: np.ones(len(x), bool))
    assert keys(api.diagnose([rec], noise_model="auto")) == plain


@pytest.mark.slow
def test_noise_level_of_a_slow_sensor_is_estimated_on_its_own_grid():
    """Slow H, V and γ (every 5th row): the σ the diagnosis weights with is within 4 standard errors
    of the truth (the median of n squared second differences: relative error ≈ 1.1/√n)."""
    from semidae.core.data.synth import synthesize
    from semidae.core.diagnose.api import diagnose
    from semidae.core.diagnose.residuals import channel_stride

    rec, _, info = synthesize([], seed=7, steps=300, slow={"H_m": 5, "V_mps": 5, "gamma_deg": 5})
    r = recorded_from(rec)
    assert channel_stride(r.observed["V_mps"]) == 5 and channel_stride(r.observed["A_deg"]) == 1
    n = r.n_present("V_mps")
    bound = 4 * 1.1 / np.sqrt(n)
    sig = diagnose([rec])["noise"]["sigma"]
    for c in ("H_m", "V_mps", "gamma_deg", "A_deg"):
        assert abs(sig[c] / info["sigma"][c] - 1) < bound, (c, sig[c], info["sigma"][c])


# --------------------------------------------------------------------------- robust training


@pytest.mark.slow
def test_huber_training_recovers_the_clean_fit_under_spikes(built):
    """1 % of the A samples replaced by ±20 σ spikes: plain least squares loses accuracy on a clean
    test recording, the Huber IRLS run recovers the clean fit's test RMSE within a factor 1.25 and
    lists exactly the spikes as outliers."""
    from semidae.core.data.signals import random_steps
    from semidae.core.learning.experiment import lift_module, make_recordings

    sig = 1e-3
    alphas = [random_steps(200, seed=s) for s in (1, 2, 3)]
    recs = make_recordings(alphas[:2], ["a", "b"], noise_A_deg=sig, seed=3)
    test = make_recordings(alphas[2:], ["test"])  # noise-free
    rng = np.random.default_rng(7)
    spikes = {}
    spiked = []
    for r in recs:
        x = r.observed["A_deg"].copy()
        k = rng.choice(len(x), size=int(round(0.01 * len(x))), replace=False)
        x[k] += rng.choice([-1.0, 1.0], size=len(k)) * 20 * sig
        spikes[r.name] = set(k.tolist())
        spiked.append(replace(r, observed={"A_deg": x}))

    def fit(trs, robust):
        model, setup = built.paper()
        model.modules["lift_coefficient"] = lift_module("mlp", 5)
        sel = model.select(modules=["lift_coefficient"])
        res = train_mod.train(Objective(model, setup, sel, trs), max_iterations=40, robust=robust)
        return Objective(model, setup, sel, test).errors(res.theta)["A_deg"]["rmse"], res

    clean, _ = fit(recs, "none")
    plain, _ = fit(spiked, "none")
    robust, res = fit(spiked, "huber")
    assert robust <= 1.25 * clean, (robust, clean)
    assert plain > 1.25 * clean  # the spikes do matter: without the robust loss the fit is off
    assert {(o["recording"], o["row"]) for o in res.outliers} == {(n, k) for n, ks in spikes.items() for k in ks}
    assert all(abs(abs(o["size_sigma"]) - 20) < 4 for o in res.outliers) and res.robust == "huber"


def test_cli_train_robust_writes_the_outliers(tmp_path):
    from semidae.core.interfaces.cli import main

    assert main(["synth", "--seed", "3", "--steps", "60", "--channels", "A_deg", "--drop-fraction", "0.05",
                 "--out", str(tmp_path / "r.csv")]) == 0
    rec = read_recording(tmp_path / "r.csv")
    assert rec.n_samples()["A_deg"] == 61 - 3
    assert main(["train", str(tmp_path / "r.csv"), "--robust", "huber", "--max-iterations", "2",
                 "--out", str(tmp_path / "out")]) == 0
    info = json.loads((tmp_path / "out" / "outliers.json").read_text())
    assert info["robust"] == "huber" and info["samples"] == {"A_deg": 58} and "outliers" in info
    with pytest.raises(SystemExit):
        main(["train", str(tmp_path / "r.csv"), "--robust", "tukey", "--out", str(tmp_path / "o2")])


def test_synth_with_a_model_file_loses_samples_too(tmp_path):
    from semidae.core.data.recordings import model_schema, write_recording
    from semidae.core.interfaces.cli import main
    from semidae.core.models.model_builder import load_model
    from pathlib import Path

    model = Path(__file__).resolve().parents[1] / "examples" / "cascaded_tanks" / "tanks.toml"
    fm = load_model(model)
    u = np.repeat(np.random.default_rng(2).uniform(3.0, 9.0, 20), 10)
    write_recording(tmp_path / "u.csv", 4.0 * np.arange(len(u)), {"u_V": u}, schema=model_schema(fm.model))
    assert main(["synth", "--model", str(model), "--controls", str(tmp_path / "u.csv"), "--slow", "y_V:4",
                 "--drop-fraction", "0.1", "--out", str(tmp_path / "r.csv")]) == 0
    rec = read_recording(tmp_path / "r.csv", schema=model_schema(fm.model, fm.sigma, bounds=False))
    y = rec.columns["y_V"]
    assert rec.n_samples()["y_V"] <= 50 and not np.isfinite(y[np.arange(len(y)) % 4 != 0]).any()
    assert np.isfinite(rec.columns["u_V"]).all()


def test_every_bic_counts_only_the_present_samples():
    """The ln K of the BIC (hypothesis fits, the screening's candidate ranking, a model file's
    selection) is the number of present samples, per channel and summed, not the rows of the time
    grid: a lost sample is no datum. 5 % of the cells lost and H at 1/5 of the rate."""
    from semidae.core.diagnose import locate
    from semidae.core.diagnose.effects import library
    from semidae.core.diagnose.model_fit import Setting
    from semidae.core.diagnose.residuals import HypothesisObjective, fit, pooled_noise
    from semidae.core.models.description import default_description

    rec, _, _ = _gappy([], seed=4, steps=60)
    r = recorded_from(rec)
    present = sum(int(np.isfinite(v).sum()) for v in r.observed.values())
    rows = sum(len(v) for v in r.observed.values())
    assert present < rows - 40  # H alone loses 4 of every 5 rows
    assert r.n_present("H_m") == int(np.isfinite(r.observed["H_m"]).sum()) <= 13
    nom = fit(HypothesisObjective(default_description(), [], [r], pooled_noise([r])), max_iterations=3)
    assert nom.n_samples == present
    assert nom.bic == pytest.approx(nom.chi2 + nom.n_params * np.log(present), rel=1e-12)
    sc = locate.screen(nom, library(default_description(), sorted(r.observed)))
    assert len(sc.r0) == rows and sc.K == present
    assert Setting(None, [r], {}).K == present
