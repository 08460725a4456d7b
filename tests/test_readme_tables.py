"""README's experiment table is rendered by scripts/readme_tables.py, never typed in.

The script's rendering is checked on a results dictionary made here (every number chosen, so the
expected Markdown is known exactly), and README is checked against the numbers the script kept
from the last full ``semidae reproduce`` (``docs/measured/reproduce.json``).
"""
from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
spec = importlib.util.spec_from_file_location("readme_tables", ROOT / "scripts" / "readme_tables.py")
readme_tables = importlib.util.module_from_spec(spec)
spec.loader.exec_module(readme_tables)


def _errors(train, validation, test):
    return {"train": {"rmse_deg": train}, "validation": {"rmse_deg": validation}, "test": {"rmse_deg": test}}


def _results(quick=False):
    return {
        "config": {"train_sequences": 3, "train_sequences_best": 12, "hidden_paper": 5, "quick": quick},
        "paper": _errors(0.0018368, 0.0021458, 0.0025168),
        "nominal": _errors(3.4473e-3, 4.7874e-3, 5.8556e-3),
        "semi_empirical_5": {**_errors(3.4473e-3, 4.7874e-3, 5.8556e-3),
                             "final_iterate": _errors(2.40532e-3, 5.54234e-3, 8.30341e-3)},
        "semi_empirical_best": {**_errors(3.9287e-6, 1.8272e-5, 1.30293e-5),
                                "description": "chosen by validation RMSE: nominal C_L + 60-unit RBF-network "
                                               "correction (smoothness weight 0.01), 12 training sequences"},
        "semi_empirical_shape_paper_data": _errors(8.8197e-7, 5.8522e-5, 2.53718e-4),
        "narx": _errors(3.8791e-3, 1.80634e-2, 1.23676e-2),
        "lift_curve": {"semi_empirical_5": {"max_abs_error": 0.0127923}, "semi_empirical_best": {"max_abs_error": 4.4904e-4}},
    }


EXPECTED_TABLE = """\
| model | train | validation | test |
|---|---|---|---|
| paper (reported) | 1.84e-3 | 2.15e-3 | 2.52e-3 |
| nominal model, untrained | 3.45e-3 | 4.79e-3 | 5.86e-3 |
| semi-empirical, the paper's protocol (1–5–1 tanh, 3 sequences), kept by validation | 3.45e-3 | 4.79e-3 | 5.86e-3 |
| the same, last LM iterate (fits training, generalises worse) | 2.41e-3 | 5.54e-3 | 8.30e-3 |
| semi-empirical, module chosen by validation: nominal C_L + 60-unit RBF-network correction, 12 sequences | 3.93e-6 | 1.83e-5 | **1.30e-5** |
| the same module on the paper's 3 sequences | 8.82e-7 | 5.85e-5 | 2.54e-4 |
| NARX (MLP, free run), same 12 sequences | 3.88e-3 | 1.81e-2 | 1.24e-2 |"""


def test_results_render_into_the_expected_block():
    readme = "before\n<!-- table:reproduce -->\nold\n<!-- /table -->\nmiddle\n" \
             "<!-- table:reproduce-summary -->\nold\n<!-- /table -->\n<!-- table:other -->\nkept\n<!-- /table -->\n"
    out = readme_tables.rewrite(readme, readme_tables.blocks_from_reproduce(_results()))
    assert out.startswith(f"before\n<!-- table:reproduce -->\n{EXPECTED_TABLE}\n<!-- /table -->\nmiddle\n")
    summary = out.split("<!-- table:reproduce-summary -->\n")[1].split("<!-- /table -->")[0]
    # 2.5168e-3 / 1.30293e-5 = 193.2; 1.30293e-5 / 1.23676e-2 = 1.05e-3
    assert "1.3e-5°, 193× under the paper's 2.5e-3°" in summary and "NARX = 0.0011" in summary
    assert "within 4.5e-4 of the failure" in summary and "1–5–1 module: 1.3e-2" in summary
    assert out.endswith("<!-- table:other -->\nkept\n<!-- /table -->\n")  # blocks of other names untouched


def test_a_quick_run_or_a_missing_block_is_refused():
    with pytest.raises(ValueError, match="--quick"):
        readme_tables.blocks_from_reproduce(_results(quick=True))
    with pytest.raises(ValueError, match="no marked block"):
        readme_tables.rewrite("no markers here\n", {"reproduce": "x"})


def test_readme_matches_the_kept_full_run():
    kept = json.loads(readme_tables.KEPT.read_text(encoding="utf-8"))
    assert kept["config"]["quick"] is False and kept["config"]["steps"] == 400
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert readme_tables.rewrite(readme, readme_tables.blocks_from_reproduce(kept)) == readme, \
        "README's tables differ from docs/measured/reproduce.json: run scripts/readme_tables.py"


def _locate_bench(quick=False):
    def hits(eq1, d1, t1, eq2, d2, t2):
        return {"term_in_x1": {"equation_first": eq1, "x1_first_in_true_equation": d1, "time_map_largest_on_true_equation": t1},
                "term_in_x2": {"equation_first": eq2, "x1_first_in_true_equation": d2, "time_map_largest_on_true_equation": t2}}
    onset = [{"errors_s": [8.0, -12.0, 0.0, 0.0], "within_2_std": 3, "null_max_gain": [0.53, 2.0]},
             {"errors_s": [4.0, 0.0, 0.0, 0.0], "within_2_std": 4, "null_max_gain": [6.64]}]
    return {"benchmark": "model_locate", "quick": quick, "seconds": 1.0,
            "hit_rates": [{"N": 1000, "hold_samples": 4, "seeds": 8, **hits(7, 8, 4, 8, 8, 5), "onset": onset[0]},
                          {"N": 500, "hold_samples": 6, "seeds": 8, **hits(7, 8, 7, 4, 8, 2), "onset": onset[1]}]}


def test_model_locate_hit_rates_render_and_a_quick_run_is_refused():
    table = readme_tables.blocks_from_model_locate(_locate_bench())["model-locate"]
    assert table.splitlines()[2:] == [
        "| 1000 samples, pump held 4 samples | x1 | 7/8 | 8/8 | 4/8 |",
        "|  | x2 | 8/8 | 8/8 | 5/8 |",
        "| 500 samples, pump held 6 samples | x1 | 7/8 | 8/8 | 7/8 |",
        "|  | x2 | 4/8 | 8/8 | 2/8 |"]
    # errors -12 … 8 s (12 s = 3 samples of 4 s), median of the 8 errors 0; 7 of 8 within 2σ; null gains 0.53 … 6.64
    onset = readme_tables.blocks_from_model_locate(_locate_bench())["model-locate-onset"]
    assert ("onset found at most 12 s (3 samples) from the truth, median 0 s, within 2 onset σ in 7 of 8; "
            "on the null records the largest onset gain is 0.5–6.6") in onset
    with pytest.raises(ValueError, match="--quick"):
        readme_tables.blocks_from_model_locate(_locate_bench(quick=True))


def test_readme_matches_the_kept_benchmark_line():
    kept = json.loads(readme_tables.KEPT_LOCATE.read_text(encoding="utf-8"))
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert readme_tables.rewrite(readme, readme_tables.blocks_from_model_locate(kept)) == readme, \
        "README's locating table differs from docs/measured/model_locate.json: run scripts/readme_tables.py"


def test_check_exits_nonzero_when_readme_drifts(tmp_path):
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert readme_tables.main(["--check"]) == 0
    drifted = tmp_path / "README.md"
    drifted.write_text(readme.replace("| 1000 samples, pump held 4 samples | x1 |", "| 1000 samples, pump held 4 samples | x9 |"),
                       encoding="utf-8")
    assert readme_tables.main(["--check", "--readme", str(drifted)]) == 1


def test_benchmark_tables_render_from_the_kept_lines_and_refuse_quick_runs():
    """The integrator, batched and training blocks come from the kept benchmark lines; a --quick
    line, another benchmark's line or a training run without its peers is refused."""
    kept = {name: json.loads(path.read_text(encoding="utf-8"))
            for name, (_, path, _, _) in readme_tables.SOURCES.items()}
    integrator = readme_tables.blocks_from_integrator(kept["integrator"])["integrator"]
    orders = kept["integrator"]["orders"]
    assert f"{orders[0]['order_y']:.2f}" in integrator.splitlines()[2]  # index-2 form, s = 1, y
    batched = readme_tables.blocks_from_batched(kept["batched"], kept["batched_numpy"], kept["adaptive"])
    assert f"{kept['batched']['throughput_ratio']:.0f}×" in batched["batched"]
    assert "bench_batched.py --backend numpy" in batched["batched-note"]
    training = readme_tables.blocks_from_training(kept["training"])
    assert f"**{kept['training']['ours']['seconds']:.3g}**" in training["training"]
    with pytest.raises(ValueError, match="--quick"):
        readme_tables.blocks_from_integrator({**kept["integrator"], "quick": True})
    with pytest.raises(ValueError, match="not the output"):
        readme_tables.blocks_from_integrator(kept["adaptive"])
    with pytest.raises(ValueError, match="--backend numpy"):
        readme_tables.blocks_from_batched(kept["batched"], kept["batched"], kept["adaptive"])
    with pytest.raises(ValueError, match="both peers"):
        readme_tables.blocks_from_training({**kept["training"], "casadi": {"ok": False, "reason": "--ours-only"}})
