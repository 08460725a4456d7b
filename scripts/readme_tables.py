"""Rewrite README's result tables from what the code printed, so that they cannot drift.

README marks each generated block as

    <!-- table:NAME -->
    ...generated lines...
    <!-- /table -->

and this script replaces what is between the markers with the block rendered from a results
file. Blocks:

- ``reproduce``: the paper's experiment table (RMSE of A in degrees, train / validation / test),
  from the ``results.json`` that ``semidae reproduce --out DIR`` writes;
- ``reproduce-summary``: the sentence under it (best test RMSE against the paper and NARX, the
  learned C_L's distance from the failure law), from the same file;
- ``model-locate``, ``model-locate-onset``: the hit rates of locating an error on a model file
  (which equation, which driver, the time map) and the sentence on onsets, from the JSON line
  ``python benchmarks/bench_model_locate.py`` prints;
- ``integrator``: the Radau IIA orders, adaptive errors, the vehicle against DOP853 and β0, from
  ``python benchmarks/bench_integrator.py``;
- ``batched``, ``batched-note``: batched simulation against scipy (compiled loop and
  ``--backend numpy``) and adaptive Van der Pol, from ``bench_batched.py`` (twice) and
  ``bench_adaptive.py``, with the load average each run finished at;
- ``training``, ``training-summary``: the trainer comparison and its goals, from
  ``python benchmarks/bench_training.py`` (a full run with both peers and the like-for-like
  CasADi Radau peer).

Usage::

    semidae reproduce --out /tmp/repro          # the full run (not --quick), ~30-60 s
    python scripts/readme_tables.py --reproduce /tmp/repro/results.json

That rewrites the blocks and keeps the numbers they were made from (the arms' errors, the run's
configuration, the learned C_L's errors; no curves) in ``docs/measured/reproduce.json``;
``python scripts/readme_tables.py --check`` compares README with that file and exits 1 when they
differ (``tests/test_readme_tables.py`` runs it). A results file of a ``--quick`` run is refused:
README quotes the full run. The same for the benchmark::

    python benchmarks/bench_model_locate.py > /tmp/locate.json     # a few minutes
    python scripts/readme_tables.py --model-locate /tmp/locate.json

keeps its hit rates in ``docs/measured/model_locate.json``. The speed and accuracy benchmarks::

    python benchmarks/bench_integrator.py > /tmp/integrator.json
    python benchmarks/bench_batched.py > /tmp/batched.json
    python benchmarks/bench_batched.py --backend numpy > /tmp/batched_numpy.json
    python benchmarks/bench_adaptive.py > /tmp/adaptive.json
    python benchmarks/bench_training.py > /tmp/training.json          # a few minutes
    python scripts/readme_tables.py --integrator /tmp/integrator.json --batched /tmp/batched.json \
        --batched-numpy /tmp/batched_numpy.json --adaptive /tmp/adaptive.json --training /tmp/training.json

keep their lines in ``docs/measured/`` (any option left out keeps the file kept before).
"""
from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

SETS = ("train", "validation", "test")
BLOCK = re.compile(r"(<!-- table:(?P<name>[\w-]+) -->\n)(?P<body>.*?)(<!-- /table -->)", re.S)


def sig(x: float, digits: int = 3) -> str:
    """``x`` with ``digits`` significant digits in the README's style: 2.41e-3, 1.30e-5."""
    mantissa, exponent = f"{x:.{digits - 1}e}".split("e")
    return f"{mantissa}e{int(exponent)}"


def _row(label: str, errors: dict, bold_test: bool = False) -> str:
    cells = [sig(errors[s]["rmse_deg"]) for s in SETS]
    if bold_test:
        cells[-1] = f"**{cells[-1]}**"
    return f"| {label} | " + " | ".join(cells) + " |"


def reproduce_table(results: dict) -> str:
    """The Markdown table of the paper's experiment (one row per arm, RMSE(A) in degrees)."""
    cfg = results["config"]
    best = results["semi_empirical_best"]
    chosen = best["description"].split(":", 1)[-1].split(",")[0].strip()
    chosen = re.sub(r"\s*\(smoothness weight [^)]*\)", "", chosen)
    n3, n12, h = cfg["train_sequences"], cfg["train_sequences_best"], cfg["hidden_paper"]
    lines = [
        "| model | train | validation | test |",
        "|---|---|---|---|",
        _row("paper (reported)", results["paper"]),
        _row("nominal model, untrained", results["nominal"]),
        _row(f"semi-empirical, the paper's protocol (1–{h}–1 tanh, {n3} sequences), kept by validation",
             results["semi_empirical_5"]),
        _row("the same, last LM iterate (fits training, generalises worse)", results["semi_empirical_5"]["final_iterate"]),
        _row(f"semi-empirical, module chosen by validation: {chosen}, {n12} sequences", best, bold_test=True),
        _row(f"the same module on the paper's {n3} sequences", results["semi_empirical_shape_paper_data"]),
        _row(f"NARX (MLP, free run), same {n12} sequences", results["narx"]),
    ]
    return "\n".join(lines)


def reproduce_summary(results: dict) -> str:
    """The sentence under the table: ratios to the paper and to NARX, learned C_L against the truth."""
    best = results["semi_empirical_best"]["test"]["rmse_deg"]
    paper = results["paper"]["test"]["rmse_deg"]
    narx = results["narx"]["test"]["rmse_deg"]
    lift = results["lift_curve"]
    return (f"Best semi-empirical test RMSE: {sig(best, 2)}°, {paper / best:.0f}× under the paper's "
            f"{sig(paper, 2)}° (goal ≤ 2.5e-4°);\nsemi-empirical / NARX = {best / narx:.2g} (goal ≤ 0.1). "
            f"The learned C_L is within {sig(lift['semi_empirical_best']['max_abs_error'], 2)} of the failure\n"
            f"law over 38–65° (the 1–{results['config']['hidden_paper']}–1 module: "
            f"{sig(lift['semi_empirical_5']['max_abs_error'], 2)}, it cannot represent τ sin 80α).")


RENDER = {"reproduce": reproduce_table, "reproduce-summary": reproduce_summary}


def rewrite(readme: str, blocks: dict[str, str]) -> str:
    """README text with each marked block whose name is in ``blocks`` replaced; unknown names kept."""
    found = set()

    def sub(m: re.Match) -> str:
        name = m.group("name")
        if name not in blocks:
            return m.group(0)
        found.add(name)
        return f"{m.group(1)}{blocks[name].rstrip()}\n{m.group(4)}"

    out = BLOCK.sub(sub, readme)
    missing = set(blocks) - found
    if missing:
        raise ValueError(f"README has no marked block for {sorted(missing)} (<!-- table:NAME --> ... <!-- /table -->)")
    return out


KEPT = Path(__file__).resolve().parent.parent / "docs" / "measured" / "reproduce.json"


def kept_numbers(results: dict) -> dict:
    """The part of results.json the README blocks are rendered from (no curves, no plots)."""
    arms = ("paper", "nominal", "semi_empirical_5", "semi_empirical_best", "semi_empirical_shape_paper_data", "narx")
    keep = {a: {k: v for k, v in results[a].items() if k in (*SETS, "final_iterate", "description", "label")}
            for a in arms}
    keep["config"] = results["config"]
    keep["lift_curve"] = {a: {"max_abs_error": c["max_abs_error"]} for a, c in results["lift_curve"].items()}
    keep["seconds"] = results.get("seconds")
    return keep


def model_locate_table(bench: dict) -> str:
    """The hit-rate table of ``bench_model_locate.py``: per record length and equation with the
    term, how often (of the seeds) the equation is ranked first, x1 is the first driver in it, and
    the time map's largest gain falls on it."""
    lines = ["| record | term in | equation first (`rank_equations`) | x1 first driver in it | "
             "time map's largest gain on it |", "|---|---|---|---|---|"]
    for h in bench["hit_rates"]:
        n = h["seeds"]
        for k, eq in enumerate(("x1", "x2")):
            r = h[f"term_in_{eq}"]
            first = f"{h['N']} samples, pump held {h['hold_samples']} samples" if k == 0 else ""
            lines.append(f"| {first} | {eq} | {r['equation_first']}/{n} | {r['x1_first_in_true_equation']}/{n} | "
                         f"{r['time_map_largest_on_true_equation']}/{n} |")
    return "\n".join(lines)


def model_locate_onset(bench: dict) -> str:
    """The sentence on the onset of a step inflow: largest and median error over every record and
    seed, how often within 2 onset σ, and the range of the largest onset gain on null records."""
    errors = [e for h in bench["hit_rates"] for e in h["onset"]["errors_s"]]
    within = sum(h["onset"]["within_2_std"] for h in bench["hit_rates"])
    null = [g for h in bench["hit_rates"] for g in h["onset"]["null_max_gain"]]
    worst = max(abs(e) for e in errors)
    median = float(sorted(errors)[len(errors) // 2] + sorted(errors)[(len(errors) - 1) // 2]) / 2
    return (f"A 0.003 V/s inflow into the lower tank from t = 1000 s: onset found at most {worst:g} s "
            f"({worst / TANKS_STEP_S:g} samples) from the truth, median {median:g} s, within 2 onset σ in {within} of "
            f"{len(errors)}; on the null records the largest onset gain is {min(null):.1f}–{max(null):.1f} "
            f"(χ²₁ scanned over ~50 onsets).")


#: the sample step of the benchmark's tanks records (s)
TANKS_STEP_S = 4.0
KEPT_LOCATE = KEPT.parent / "model_locate.json"


def kept_locate(bench: dict) -> dict:
    """The part of the benchmark's line the README block is rendered from (the hit rates)."""
    return {"benchmark": bench["benchmark"], "quick": bench["quick"], "hit_rates": bench["hit_rates"],
            "seconds": bench.get("seconds")}


def blocks_from_model_locate(bench: dict) -> dict[str, str]:
    if bench.get("benchmark") != "model_locate":
        raise ValueError("not the output of benchmarks/bench_model_locate.py")
    if bench.get("quick"):
        raise ValueError("this is a --quick run of bench_model_locate.py; README quotes the full run")
    return {"model-locate": model_locate_table(bench), "model-locate-onset": model_locate_onset(bench)}


def blocks_from_reproduce(results: dict) -> dict[str, str]:
    if results.get("config", {}).get("quick"):
        raise ValueError("these results are from `semidae reproduce --quick`; README quotes the full run")
    return {name: render(results) for name, render in RENDER.items()}


def _loaded(bench: dict) -> str:
    """How loaded the shared machine was when a benchmark finished (its ``machine`` record)."""
    m = bench.get("machine", {})
    load = m.get("load_average_1min")
    when = f" on {m['date_utc']}" if m.get("date_utc") else ""
    return f"load average {load:.1f}{when}" if load is not None else f"load not recorded{when}"


def _orders(rows: list[dict], form: str, key: str) -> str:
    return ", ".join(f"{r[key]:.2f}" for r in sorted(rows, key=lambda r: r["stages"]) if r["form"] == form)


def integrator_table(bench: dict) -> str:
    """README's integrator table from ``bench_integrator.py``: measured orders, adaptive errors,
    the vehicle against an independent DOP853 reference, β0 from the constraint. Two rows are
    assertions of the test suite, not numbers of the benchmark, and say so."""
    o, ad, re_, bank = bench["orders"], bench["adaptive"], bench["reentry"], bench["bank_angle"]
    err = re_["max_abs_error"]
    worst = {c: max(err[f][c] for f in err) for c in next(iter(err.values()))}
    angles = max(worst[c] for c in ("xi_deg", "lambda_deg", "gamma_deg", "A_deg"))
    tol = " / ".join(f"{sig(r['max_relative_error'], 2)}" for r in ad["closed_form_tolerance"])
    tols = " / ".join(f"{r['tolerance']:.0e}".replace("e-0", "e-") for r in ad["closed_form_tolerance"])
    lines = [
        "| check | measured | required |",
        "|---|---|---|",
        f"| global order, closed-form index-2 problem, index-2 form, s = 1, 2, 3 (y; z) | "
        f"{_orders(o, 'index2', 'order_y')}; {_orders(o, 'index2', 'order_z')} | 1, 3, 5; 1, 2, 3 (± 0.3) |",
        f"| the same after 0 = 2g' + g (y; z) | {_orders(o, 'baumgarte', 'order_y')}; "
        f"{_orders(o, 'baumgarte', 'order_z')} | 1, 3, 5 both |",
        f"| Robertson, adaptive (rtol 1e-10), max relative error at t = 40, 4e5 | "
        f"{sig(max(ad['robertson']['max_relative_error']), 2)} | ≤ 1e-6 |",
        f"| Chemical Akzo Nobel, adaptive (rtol 1e-9), max relative error at t = 180 | "
        f"{sig(ad['akzo_nobel']['max_relative_error'], 2)} | ≤ 1e-6 |",
        f"| adaptive, closed-form problem (index-1 form), rtol = atol {tols}: max relative error | {tol} | "
        "≤ the tolerance, falling with it |",
        "| adaptive, transformed stage matrix (one real + one complex (n+m)×(n+m) inverse) against the direct "
        "3(n+m)×3(n+m) inverse: Newton iterates on Akzo Nobel; solves for s = 1…5 | asserted by "
        "`tests/test_radau.py`: equal to round-off (≤ 100 ε·cond(S)·the distance moved); same converged stages "
        "and iteration count | equal to round-off |",
        f"| reentry vs DOP853 (rtol 1e-11, γ prescribed, β closed form), {re_['steps']} random steps, both forms: "
        f"ξ, λ, γ, A | ≤ {sig(angles, 2)}° | ≤ 1e-7° |",
        f"| same: β; H; V | {sig(worst['beta_deg'], 2)}°; {sig(worst['H_m'], 2)} m; {sig(worst['V_mps'], 2)} m/s | "
        "≤ 1e-5°; 1e-3 m; 1e-4 m/s |",
        "| α = 40° held: the reference table of [docs/vehicle.md](docs/vehicle.md#a-reference-trajectory) (H, V, A, β "
        "at 0/20/40/60 s, nominal and failure) | asserted by `tests/test_reentry.py`: to every printed digit | |",
        f"| β0 solved from the constraint, α = {bank['alpha_deg']:g}° held | {bank['beta0_deg']:.3f}° (the paper's "
        f"{bank['paper_beta0_deg']:g}° violates γ' = γ'_ref: constraint residual "
        f"{sig(bank['constraint_residual_at_paper_beta0'], 2)}) | ≈ 75.54° |",
    ]
    return "\n".join(lines)


def _ms(seconds: float) -> str:
    return f"{seconds * 1e3:.2g} ms" if seconds < 0.1 else f"{seconds:.2g} s"


def batched_table(batched: dict, batched_numpy: dict, adaptive: dict) -> str:
    """README's batched / adaptive speed table from ``bench_batched.py`` (compiled and
    ``--backend numpy``) and ``bench_adaptive.py``: ratios within one run, medians over rounds."""
    if batched["ours"]["backend"] != "native" or batched_numpy["ours"]["backend"] != "numpy":
        raise ValueError("bench_batched: need one run with the compiled loop and one with --backend numpy")
    n = batched["throughput_ratio_N"]
    big = next(r for r in batched["ours"]["runs"] if r["N"] == n)
    one = next(r for r in batched["ours"]["runs"] if r["N"] == 1)
    rounds = " / ".join(f"{x:.0f}" for x in batched["ratios_per_round"]["throughput_ratio"])
    acc = batched["accuracy"]
    lines = [
        "| benchmark | measured |",
        "|---|---|",
        f"| {n} reentry trajectories × {batched['steps']} steps in one call, throughput per trajectory vs scipy "
        f"`solve_ivp(Radau, rtol=1e-8)` one by one | {batched['throughput_ratio']:.0f}× (rounds {rounds}; "
        f"{_ms(big['seconds_per_trajectory'])} per trajectory, compiled loop; CPU "
        f"{batched['cpu_time_ratios']['throughput_ratio']:.0f}×) — target ≥ 20× |",
        f"| one trajectory, time ours / scipy | {batched['single_trajectory_time_ratio']:.2g} "
        f"({_ms(one['seconds'])} against {_ms(batched['peer']['seconds_per_trajectory'])}) — target ≤ 2 |",
        f"| the same two with the NumPy loop (`--backend numpy`) | {batched_numpy['throughput_ratio']:.1f}×; "
        f"{batched_numpy['single_trajectory_time_ratio']:.2f} |",
        f"| accuracy vs DOP853 rtol 1e-12: ours / scipy, max error in A | {sig(acc['ours_max_abs_error']['A_deg'], 2)}° / "
        f"{sig(acc['peer_max_abs_error']['A_deg'], 2)}° |",
    ]
    for k, run in enumerate(adaptive["runs"]):
        o, p = run["ours"], run["peer"]
        what = (f"Van der Pol μ = {adaptive['problem']['mu']:g} on [{adaptive['problem']['t_span'][0]:g}, "
                f"{adaptive['problem']['t_span'][1]:g}], rtol = atol = {run['rtol']:.0e}".replace("e-0", "e-")
                + ": steps, f at single points, Jacobians, LU, time ratio") if k == 0 else \
            f"the same at {run['rtol']:.0e}".replace("e-0", "e-")
        lines.append(f"| {what} | {o['steps']} (+{o['rejected']} rejected) vs {p['steps']}; "
                     f"{o['f_point_evaluations']} vs {p['function_evaluations']}; {o['jacobians']} vs {p['jacobians']}; "
                     f"{o['lu']} vs {p['lu']}; ours **{run['time_ratio']:.2f}×** scipy's time "
                     f"(CPU {run['cpu_time_ratio']:.2f}×) |")
    return "\n".join(lines)


def batched_note(batched: dict, batched_numpy: dict, adaptive: dict) -> str:
    """The line naming the commands and the machine the batched / adaptive table was taken on."""
    return (f"Generated by `scripts/readme_tables.py` from `python benchmarks/bench_batched.py` "
            f"({_loaded(batched)}), `python benchmarks/bench_batched.py --backend numpy` ({_loaded(batched_numpy)}) "
            f"and `python benchmarks/bench_adaptive.py` ({_loaded(adaptive)}), on this 2-core machine shared with "
            "other jobs: times are medians, compare the ratios.")


def _s(seconds: float) -> str:
    """Seconds with three significant digits (0.464, 2.15, 84.1)."""
    return f"{seconds:.3g}"


def training_table(bench: dict) -> str:
    """README's trainer comparison from ``bench_training.py``: wall seconds (CPU where the
    benchmark measured it), Jacobians, test RMSE(A) by the same evaluator."""
    o, lm, npy, fresh, fd, cas = (bench[k] for k in ("ours", "ours_nielsen_lm", "ours_numpy_loop",
                                                      "ours_fresh_process", "scipy_fd", "casadi"))
    one = bench["one_time_costs"]
    first_run = o["seconds"] + one["kernel_generation_seconds"] + one["c_source_and_compile_seconds"]
    others = "; ".join(f"at {v['compiler_flags']} {_s(v['fit_seconds'])} s, {_s(v['seconds_compile_included'])} s in all"
                       for v in cas["variants"] if v["compiler_flags"] != cas["compiler_flags"])
    runs = " / ".join(f"{r:.2f}" for r in o["runs"])
    test = lambda r: f"{sig(r['test_rmse_A_deg'])}°"  # noqa: E731
    lines = [
        "| trainer | seconds | Jacobians | test RMSE(A) |",
        "|---|---|---|---|",
        f"| **ours**: MINPACK LM, RTRL through Radau IIA s = 3 (DAE, Baumgarte form), compiled loop, library loaded | "
        f"**{_s(o['seconds'])}** (runs {runs}; CPU {_s(o['cpu_seconds'])}) | {o['jacobians']} passes "
        f"({o['iterations']} iterations) | {test(o)} |",
        f"| the same in a new Python process, caches warm (model build + kernel and library load + training; imports "
        f"apart) | {_s(fresh['seconds'])} | | {'same weights' if fresh.get('same_weights_as_ours') else 'other weights'} |",
        f"| the same, first run on a machine: + SymPy kernels and CSE {_s(one['kernel_generation_seconds'])} s and "
        f"C generation + gcc {one['compiler_flags']} {_s(one['c_source_and_compile_seconds'])} s (cold cache) | "
        f"{_s(first_run)} | | |",
        f"| the same with the NumPy loop | {_s(npy['seconds'])} (CPU {_s(npy['cpu_seconds'])}) | {npy['jacobians']} | "
        f"{test(npy)} |",
        f"| ours with the core's Nielsen-damped LM (compiled) | {_s(lm['seconds'])} | {lm['jacobians']} | {test(lm)} |",
        f"| scipy `least_squares(lm)`, forward differences over `solve_ivp` RK45 | {_s(fd['seconds'])} "
        f"(CPU {_s(fd['cpu_seconds'])}) | {fd['jacobians']} | {test(fd)} |",
        f"| CasADi: RK4 + exact sensitivity recursion compiled to C, `least_squares(lm)`, best variant "
        f"({cas['compiler_flags']}) incl. build and compile | {_s(cas['seconds_compile_included'])} (fit alone "
        f"{_s(cas['seconds_compile_excluded'])}; {others}) | {cas['jacobians']} | {test(cas)} |",
        _radau_peer_row(bench["casadi_radau"]),
        f"| nominal start | | | {sig(bench['nominal_start']['test_rmse_A_deg'])}° |",
    ]
    return "\n".join(lines)


def _radau_peer_row(rad: dict) -> str:
    """The like-for-like CasADi peer's row: our discrete map, its fastest fit alone (CPU) and
    its best compile-included variant."""
    fast = rad["best_fit_alone"]
    others = "; ".join(f"{v['compiler_flags']} {_s(v['fit_seconds'])} s, CPU {_s(v['fit_cpu_seconds'])}"
                       for v in rad["variants"])
    return (f"| CasADi, **our discrete map**: Radau IIA s = 3 on the Baumgarte DAE, stages by `rootfinder` "
            f"({rad['settings']['plugin']}), IFT sensitivities, compiled to C, `least_squares(lm)`; fit alone at "
            f"{fast['compiler_flags']} (its fastest), incl. build and compile at {rad['compiler_flags']} | "
            f"**{_s(fast['fit_seconds'])}** (CPU {_s(fast['fit_cpu_seconds'])}; {_s(rad['seconds_compile_included'])} "
            f"in all; fits at {others}) | {rad['jacobians']} | {sig(rad['test_rmse_A_deg'])}° |")


def training_summary(bench: dict) -> str:
    """The goals under the trainer table: ratios to the peers (wall and CPU), what is not met,
    the cost of an RTRL pass, and the machine's load."""
    o, r, cas, rt, rtn = bench["ours"], bench["ratios"], bench["casadi"], bench["rtrl_vs_plain"], \
        bench["rtrl_vs_plain_numpy_loop"]
    lm = bench["ours_nielsen_lm"]
    load = bench.get("loadavg_1min_at_end", bench.get("machine", {}).get("load_average_1min"))
    first_vs_peer = r["casadi_time_compile_included_over_ours_compile_included"]
    return (
        f"Goals: scipy-FD / ours = **{r['scipy_fd_time_over_ours']:.0f}×** (CPU {r['scipy_fd_cpu_over_ours']:.0f}×; "
        f"≥ 10 {'✓' if r['scipy_fd_time_over_ours'] >= 10 else '✗'}) with "
        f"{'the same or a better' if bench['peer_test_error_same_or_worse']['scipy_fd'] else 'a worse'} test error; "
        f"CasADi (compile included) / ours = **{r['casadi_time_compile_included_over_ours']:.2g}×**, and "
        f"**{r['casadi_time_compile_included_over_ours_fresh_process']:.2g}×** against ours in a fresh process "
        f"(≥ 1 {'✓' if r['casadi_time_compile_included_over_ours'] >= 1 else '✗'}), with "
        f"{'a worse' if bench['peer_test_error_same_or_worse']['casadi'] else 'a better'} test error for the peer.\n"
        f"Not met, said plainly: the first run on a machine, which pays our one-time code generation and compile, "
        f"is {first_vs_peer:.2g}× the peer; and CasADi's compiled RK4 fit alone is faster than our loop "
        f"(its fastest, at {cas['best_fit_alone']['compiler_flags']}: {_s(cas['best_fit_alone']['fit_seconds'])} s, "
        f"CPU {_s(cas['best_fit_alone']['fit_cpu_seconds'])} s; at {cas['compiler_flags']}, its best variant "
        f"compile included: {_s(cas['seconds_compile_excluded'])} s, CPU {_s(cas['fit_cpu_seconds'])} s; against "
        f"{_s(o['seconds'])} s, CPU {_s(o['cpu_seconds'])} s).\n"
        f"{_radau_peer_sentence(bench)}\n"
        f"An RTRL pass (3 × {bench['steps']} steps, {rt['parameters']} sensitivities) costs **{rt['ratio']:.2f}×** a "
        f"plain simulation ({rt['plain_seconds'] * 1e3:.1f} ms → {rt['rtrl_seconds'] * 1e3:.1f} ms; NumPy loop "
        f"{rtn['ratio']:.2f}×; goal ≤ 3 {'✓' if rt['ratio'] <= 3 else '✗'}). The core's Nielsen LM fits the training "
        f"sequences better ({sig(lm['train_rmse_A_deg'], 2)}° against {sig(o['train_rmse_A_deg'], 2)}°) and the test "
        f"ones worse.\n"
        f"Generated by `scripts/readme_tables.py` from `python benchmarks/bench_training.py`, run on this 2-core "
        f"machine shared with other jobs (load average {load:.1f} at the end): wall seconds grow with the load, CPU "
        "seconds and ratios less so.")


def _radau_peer_sentence(bench: dict) -> str:
    """What the like-for-like peer measures: the same map (its agreement with ours), its fit
    against ours and against the RK4 peer's, in CPU seconds."""
    rad, r, o = bench["casadi_radau"], bench["ratios"], bench["ours"]
    agree = rad["agreement_with_ours_at_theta0"]
    rk4_fast = bench["casadi"]["best_fit_alone"]
    return (f"Like for like: CasADi computing our discrete map (residuals at the start equal ours to "
            f"{agree['residuals_relative']:.1g} relative, the Jacobian to {agree['jacobian_relative']:.1g}) fits in "
            f"CPU {_s(rad['best_fit_alone']['fit_cpu_seconds'])} s against our {_s(o['cpu_seconds'])} s: ours is "
            f"**{r['casadi_radau_fit_cpu_over_ours']:.2g}×** faster "
            f"(our fit ≤ CasADi's on the same map {'✓' if r['casadi_radau_fit_cpu_over_ours'] >= 1 else '✗'}); "
            f"the RK4 peer's fastest fit (CPU {_s(rk4_fast['fit_cpu_seconds'])} s) costs "
            f"1/{r['casadi_radau_fit_cpu_over_casadi_fit_cpu']:.2g} of the same CasADi's on Radau: the gap above is "
            f"the method.")


def blocks_from_training(bench: dict) -> dict[str, str]:
    _benchmark("training_paper_experiment")(bench)
    if not (bench["casadi"].get("ok") and bench.get("casadi_radau", {}).get("ok") and bench["scipy_fd"]
            and bench["ours_fresh_process"].get("ok")):
        raise ValueError("bench_training.py: README quotes a run with both peers, the like-for-like CasADi peer "
                         "and the fresh process "
                         "(not --ours-only / --skip-fd)")
    return {"training": training_table(bench), "training-summary": training_summary(bench)}


def _benchmark(name: str, quick_ok: bool = False):
    def check(bench: dict) -> dict:
        if bench.get("benchmark") != name:
            raise ValueError(f"not the output of a benchmark {name!r} (got {bench.get('benchmark')!r})")
        if bench.get("quick") and not quick_ok:
            raise ValueError(f"this is a --quick run of the {name} benchmark; README quotes the full run")
        return bench
    return check


MEASURED = KEPT.parent


def _as_printed(bench: dict) -> dict:
    return bench


def blocks_from_integrator(bench: dict) -> dict[str, str]:
    return {"integrator": integrator_table(_benchmark("integrator")(bench))}


def blocks_from_batched(batched: dict, batched_numpy: dict, adaptive: dict) -> dict[str, str]:
    for bench, name in ((batched, "batched_simulation"), (batched_numpy, "batched_simulation"),
                        (adaptive, "adaptive_van_der_pol")):
        _benchmark(name)(bench)
    return {"batched": batched_table(batched, batched_numpy, adaptive),
            "batched-note": batched_note(batched, batched_numpy, adaptive)}


#: results source -> (command-line option, kept numbers file, what to keep of it, what the option takes)
SOURCES = {
    "reproduce": ("--reproduce", KEPT, kept_numbers, "results.json of `semidae reproduce --out DIR`"),
    "model_locate": ("--model-locate", KEPT_LOCATE, kept_locate, "what benchmarks/bench_model_locate.py printed"),
    "integrator": ("--integrator", MEASURED / "integrator.json", _as_printed,
                   "what benchmarks/bench_integrator.py printed"),
    "batched": ("--batched", MEASURED / "batched.json", _as_printed, "what benchmarks/bench_batched.py printed"),
    "batched_numpy": ("--batched-numpy", MEASURED / "batched_numpy.json", _as_printed,
                      "what benchmarks/bench_batched.py --backend numpy printed"),
    "adaptive": ("--adaptive", MEASURED / "adaptive.json", _as_printed, "what benchmarks/bench_adaptive.py printed"),
    "training": ("--training", MEASURED / "training.json", _as_printed, "what benchmarks/bench_training.py printed"),
}

#: README blocks by the sources they are rendered from
RENDERERS = [
    (("reproduce",), blocks_from_reproduce),
    (("model_locate",), blocks_from_model_locate),
    (("integrator",), blocks_from_integrator),
    (("batched", "batched_numpy", "adaptive"), blocks_from_batched),
    (("training",), blocks_from_training),
]


def _last_json(text: str) -> dict:
    """The JSON object of a results file, or the last JSON line a benchmark printed."""
    text = text.strip()
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return json.loads(text.splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    for name, (option, kept, _, what) in SOURCES.items():
        ap.add_argument(option, dest=name, type=Path, default=kept,
                        help=f"{what} (default: the kept {kept.relative_to(kept.parents[2])})")
    ap.add_argument("--readme", type=Path, default=Path(__file__).resolve().parent.parent / "README.md")
    ap.add_argument("--check", action="store_true", help="only compare; exit 1 if README differs")
    args = ap.parse_args(argv)
    given = {name: getattr(args, name) for name in SOURCES}
    try:
        text = args.readme.read_text(encoding="utf-8")
        results = {name: _last_json(path.read_text(encoding="utf-8")) for name, path in given.items()}
        blocks = {}
        for names, render in RENDERERS:
            blocks.update(render(*(results[n] for n in names)))
        new = rewrite(text, blocks)
    except (OSError, ValueError, KeyError) as exc:
        print(f"readme_tables: {exc}", file=sys.stderr)
        return 2
    sources = ", ".join(str(p) for p in given.values())
    if args.check:
        if new != text:
            print(f"{args.readme} differs from {sources}; run without --check to rewrite it", file=sys.stderr)
            return 1
        print(f"{args.readme} matches {sources}")
        return 0
    if new != text:
        args.readme.write_text(new, encoding="utf-8")
    for name, (_, kept, keep, _) in SOURCES.items():
        if given[name].resolve() != kept:
            kept.parent.mkdir(parents=True, exist_ok=True)
            kept.write_text(json.dumps(keep(results[name]), indent=1) + "\n", encoding="utf-8")
    print(f"{'rewrote' if new != text else 'unchanged:'} {args.readme} from {sources}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
