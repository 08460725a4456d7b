"""Smoke runs of the benchmark scripts (``--quick``, tiny sizes) through :mod:`semidae.core.interfaces.bench`.

They check the plumbing only: each script exits 0, prints one JSON object with the documented
keys, the counts are consistent and the accuracy figures are finite. No timing is asserted
(times on a shared machine say nothing); ratios are only checked to be positive numbers.
"""

import json
import math

import pytest

from semidae.core.interfaces.bench import benchmarks_dir, markdown, run_all, run_script

#: subprocesses, servers and whole benchmark scripts: outside the quick loop (pytest -m 'not slow')
pytestmark = pytest.mark.slow


def _positive(x) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x) and x > 0


@pytest.fixture(scope="module")
def bench_dir():
    return benchmarks_dir()


def test_batched_quick(bench_dir):
    r = run_script(bench_dir / "bench_batched.py", quick=True)
    assert r["error"] is None, r["stderr_tail"]
    (res,) = r["results"]
    assert res["benchmark"] == "batched_simulation" and res["quick"] is True
    for key in ("throughput_ratio", "single_trajectory_time_ratio"):
        assert _positive(res[key])
    runs = res["ours"]["runs"]
    assert [row["N"] for row in runs] == sorted(row["N"] for row in runs)
    assert res["throughput_ratio_N"] == runs[-1]["N"]
    assert res["peer"]["njev_per_trajectory"] >= 1
    for side in ("ours_max_abs_error", "peer_max_abs_error"):
        errs = res["accuracy"][side]
        assert set(errs) == {"H_m", "A_deg", "beta_deg"}
        # both integrate the same trajectory at rtol 1e-8 or better; noise levels (SPEC.md) are
        # 5 m, 1e-3 deg, 0.05 deg, so anything close to those means a wrong model, not a tolerance
        assert errs["H_m"] < 0.5 and errs["A_deg"] < 1e-4 and errs["beta_deg"] < 5e-3


def test_integrator_quick(bench_dir):
    r = run_script(bench_dir / "bench_integrator.py", quick=True)
    assert r["error"] is None, r["stderr_tail"]
    (res,) = r["results"]
    assert res["benchmark"] == "integrator" and res["quick"] is True
    (order,) = res["orders"]  # Radau IIA s = 3 after 0 = 2g' + g: order 5 in y and z (± 0.3, as the test)
    assert abs(order["order_y"] - 5) <= 0.3 and abs(order["order_z"] - 5) <= 0.3
    assert max(res["adaptive"]["robertson"]["max_relative_error"]) <= 1e-6
    for row in res["adaptive"]["closed_form_tolerance"]:
        assert row["max_relative_error"] <= row["tolerance"]
    for errs in res["reentry"]["max_abs_error"].values():  # the limits of tests/test_reentry.py
        assert errs["A_deg"] <= 1e-7 and errs["beta_deg"] <= 1e-5 and errs["H_m"] <= 1e-3
    assert abs(res["bank_angle"]["beta0_deg"] - 75.54) < 0.005


def test_adaptive_quick_and_report(bench_dir, tmp_path):
    summary = run_all(tmp_path, quick=True, scripts=[bench_dir / "bench_adaptive.py"])
    assert summary["failures"] == []
    (res,) = summary["benchmarks"]
    assert res["benchmark"] == "adaptive_van_der_pol"
    for row in res["runs"]:
        for side in ("ours", "peer"):
            s = row[side]
            assert s["steps"] >= 1 and s["function_evaluations"] >= s["steps"] and s["jacobians"] >= 1
            # error at the end relative to the solution, against a 100x tighter reference
            assert s["error_end_rel"] < 1e3 * row["rtol"]
        assert _positive(row["time_ratio"])
    saved = json.loads((tmp_path / "bench.json").read_text())
    assert saved["benchmarks"][0]["runs"][0]["ours"]["steps"] == res["runs"][0]["ours"]["steps"]
    md = (tmp_path / "bench.md").read_text()
    assert "## adaptive_van_der_pol" in md and "| runs.0.time_ratio |" in md


def test_training_quick(bench_dir):
    r = run_script(bench_dir / "bench_training.py", quick=True)
    assert r["error"] is None, r["stderr_tail"]
    (res,) = r["results"]
    assert res["benchmark"] == "training_paper_experiment" and res["quick"] is True
    ours = res["ours"]
    assert ours["jacobians"] >= 1 and ours["iterations"] >= 1
    # every trainer starts from the same pretrained weights: none may end worse on the data it fits
    assert ours["train_rmse_A_deg"] <= res["nominal_start"]["train_rmse_A_deg"] * (1 + 1e-9)
    assert res["ours_fresh_process"]["ok"] and res["ours_fresh_process"]["same_weights_as_ours"]
    assert _positive(res["rtrl_vs_plain"]["ratio"])
    radau = res["casadi_radau"]
    if radau["ok"]:  # our discrete map in CasADi: ours solves to 1e-10 here, the residuals agree to ~1e-8
        assert radau["agreement_with_ours_at_theta0"]["residuals_relative"] <= 1e-6
        assert radau["agreement_with_ours_at_theta0"]["jacobian_relative"] <= 1e-6
        assert _positive(res["ratios"]["casadi_radau_fit_cpu_over_ours"])
    from semidae.core.flayer import native

    assert res["one_time_costs"]["compiled"] is native.available()  # compiled exactly when a compiler is there


def test_diagnose_quick_prints_one_json_line(bench_dir):
    r = run_script(bench_dir / "bench_diagnose.py", quick=True)
    assert r["error"] is None, r["stderr_tail"]
    (res,) = r["results"]
    assert res["benchmark"] == "diagnose_sweep" and len(res["cases"]) == 5
    assert all("error" not in row for row in res["cases"])


def test_diagnose_calibration_quick(bench_dir):
    r = run_script(bench_dir / "bench_diagnose_calibration.py", quick=True)
    assert r["error"] is None, r["stderr_tail"]
    (res,) = r["results"]
    assert res["benchmark"] == "diagnose_calibration" and res["quick"] is True
    assert [row["condition"] for row in res["null"]] == ["white", "ar1_0.3", "ar1_0.6", "ar1_0.7", "ar1_0.9", "spikes_1pct",
                                                         "lost_5pct_slow_H", "lost_10pct", "slow_H_V_xi_lambda"]
    for row in res["null"]:
        assert 0 <= row["alarms"] <= row["recordings"] == 2 and row["bound_99"] >= 0
    assert len(res["effects"]) == 1 and "error" not in res["effects"][0]
    assert _positive(res["cost"]["null_cpu_ratio"])


def test_reproduce_on_a_foreign_simulator_quick(bench_dir):
    r = run_script(bench_dir / "bench_reproduce_foreign.py", quick=True)
    assert r["error"] is None, r["stderr_tail"]
    (res,) = r["results"]
    assert len(res["best_model"]["per_sequence"]) == len(res["sequences"]["seeds"]) == 2
    # the nominal model against the failure truth: the failure term must show (SPEC.md: ~1e-3 deg)
    assert 1e-4 < res["nominal_model"]["rmse_A_deg"] < 1e-1
    assert _positive(res["best_model"]["rmse_A_deg"])


def test_failing_script_is_reported(tmp_path):
    bad = tmp_path / "benchmarks" / "bench_broken.py"
    bad.parent.mkdir()
    bad.write_text("import sys\nprint('{\"benchmark\": \"half\"}')\nsys.exit('broken on purpose')\n")
    summary = run_all(tmp_path / "out", scripts=[bad])
    (fail,) = summary["failures"]
    assert fail["error"] == "exit code 1" and "broken on purpose" in fail["stderr_tail"]
    assert "bench_broken.py: exit code 1" in markdown(summary)


def test_startup_scaling_and_first_run_quick(bench_dir):
    """Issue 14's benchmarks: plumbing and the facts they state (no timing asserted)."""
    (start,) = run_script(bench_dir / "bench_startup.py", quick=True)["results"]
    assert start["benchmark"] == "startup"
    assert all(_positive(v) for v in start["median_s"].values())
    # --help imports no numerical package and not the CLI's parameter models (pydantic); a warm
    # simulate loads numpy, but neither SymPy (the model is stored) nor pydantic
    helped = start["import_s"]["semidae --help"]
    assert all(helped[k] is None for k in ("sympy", "numpy", "scipy", "plotly", "semidae.app", "pydantic"))
    simulated = start["import_s"]["semidae simulate (400 samples)"]
    assert simulated["numpy"] is not None and simulated["sympy"] is None and simulated["pydantic"] is None
    (scal,) = run_script(bench_dir / "bench_scaling.py", quick=True)["results"]
    assert [r["samples"] for r in scal["length_curve"]] == [401, 4001]
    assert [r["h_s"] for r in scal["fixed_h_curve"]["rows"]] == [0.02, 0.02]   # one h, two lengths
    for side in scal["cores"].values():
        assert side["identical_results"] is True and _positive(side["speedup"])
        # the 2-thread run's work split, as printed for a rerun on a quiet machine: 8 = 4 + 4
        assert [b["trajectories"] for b in side["two_thread_split"]] == [4, 4]
        assert all(b["newton_iterations"] > 0 for b in side["two_thread_split"])
    # memory grows like N: tracked bytes per sample of the two lengths within a factor of 2
    a, b = (r["peak_bytes_per_sample"]["rtrl"] for r in scal["length_curve"])
    assert 0.5 < a / b < 2
    (first,) = run_script(bench_dir / "bench_first_run.py", quick=True)["results"]
    assert first["best"] == "-O1" and _positive(first["compilers"][0]["compile_seconds"])


@pytest.mark.slow
def test_end_to_end_quick(bench_dir):
    (res,) = run_script(bench_dir / "bench_end_to_end.py", quick=True)["results"]
    assert res["benchmark"] == "end_to_end"
    for key in ("train_warm_over_peer", "train_cold_over_peer"):
        assert _positive(res[key])
    assert _positive(res["median_wall_s"]["diagnose_warm"])


def test_model_locate_quick(bench_dir):
    (res,) = run_script(bench_dir / "bench_model_locate.py", quick=True)["results"]
    assert res["benchmark"] == "model_locate" and res["quick"] is True
    for row in res["conditioning"]:
        # both formulations are exact in exact arithmetic; on the short quick records both agree
        # with central differences far below any noise level
        assert row["chain_rel_error"] < 1e-5 and _positive(row["cond_Phi_end"])
    for rates in res["hit_rates"]:
        for eq in ("x1", "x2"):
            assert 0 <= rates[f"term_in_{eq}"]["equation_first"] <= rates["seeds"]


def test_training_robust_quick(bench_dir):
    r = run_script(bench_dir / "bench_training_robust.py", quick=True)
    assert r["error"] is None, r["stderr_tail"]
    (res,) = r["results"]
    assert res["benchmark"] == "training_robust" and len(res["seeds"]) == 1
    row = res["seeds"][0]
    # the two injected spikes (1 % of 2 × 61 samples) are what the Huber run lists
    assert row["spiked_huber"]["outliers_injected"] == row["spikes"] == 2 and row["clean_huber"]["outliers"] == 0


def test_diagnose_models_quick(bench_dir):
    r = run_script(bench_dir / "bench_diagnose_models.py", quick=True)
    assert r["error"] is None, r["stderr_tail"]
    (res,) = r["results"]
    assert res["benchmark"] == "diagnose_models" and res["quick"] is True and res["systems"] == ["pendulum"]
    rows = res["rows"]
    assert [row["case"] for row in rows] == ["null", "sensor_bias"]
    tot = res["totals"]["pendulum"]
    assert tot["cases"] == 2 and 0 <= tot["detected"] <= 2 and 0 <= tot["named"] <= 2
    for row in rows:
        assert math.isfinite(row["holdout_rms_nominal"]) and math.isfinite(row["holdout_rms_corrected"])
        assert _positive(row["cpu_s"])
    # the bias row carries the fitted value next to the truth (0.5 deg) whenever the bias is named
    bias = rows[1]
    assert bias["truth"] == 0.5 if bias["effects"][:1] == ["sensor_bias:angle"] else bias["truth"] is None


def test_diagnose_vehicle_generic_quick(bench_dir):
    """The generic engine on reentry.toml, one case (a 0.5 m/s bias of the recorded V, 5 σ) on a
    short record: it runs, names the bias through the recorded state's sensor hypothesis and
    reports the fitted value with its σ next to the truth."""
    r = run_script(bench_dir / "bench_diagnose_vehicle_generic.py", quick=True)
    assert r["error"] is None, r["stderr_tail"]
    (res,) = r["results"]
    assert res["benchmark"] == "diagnose_vehicle_generic" and res["quick"] is True
    (row,) = res["cases"]
    gen = row["generic"]
    assert row["case"] == "bias_V_0.5" and gen["detected"] is True
    assert math.isfinite(gen["holdout_rms_nominal"]) and math.isfinite(gen["holdout_rms_corrected"])
    assert gen["first_effect"] == "sensor_bias" and gen["explanation"][0] == "sensor_bias:V"
    p = gen["parameter"]  # fixed seeds: the fit is deterministic; 3σ is the statistical statement
    assert p["name"] == "bias_V" and p["truth"] == 0.5 and _positive(p["std"]) and gen["within_3sigma"] is True


def test_diagnose_model_calibration_quick(bench_dir):
    r = run_script(bench_dir / "bench_diagnose_model_calibration.py", quick=True)
    assert r["error"] is None, r["stderr_tail"]
    (res,) = r["results"]
    assert res["benchmark"] == "diagnose_model_calibration" and res["quick"] is True
    assert [row["condition"] for row in res["null"]] == ["white", "ar1_0.9", "spikes_1pct"]
    for row in res["null"]:
        assert 0 <= row["alarms"] <= row["recordings"] == 1 and row["white_only_recordings"] == 1
        assert _positive(row["cpu_s_median"])
