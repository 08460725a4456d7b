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
  ``python benchmarks/bench_model_locate.py`` prints.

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

keeps its hit rates in ``docs/measured/model_locate.json``.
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


#: block source -> (kept numbers file, README blocks from the source, what to keep of it)
SOURCES = {"reproduce": (KEPT, blocks_from_reproduce, kept_numbers),
           "model_locate": (KEPT_LOCATE, blocks_from_model_locate, kept_locate)}


def _last_json(text: str) -> dict:
    """The JSON object of a results file, or the last JSON line a benchmark printed."""
    text = text.strip()
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return json.loads(text.splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--reproduce", type=Path, default=KEPT,
                    help="results.json of `semidae reproduce --out DIR` (default: the kept docs/measured/reproduce.json)")
    ap.add_argument("--model-locate", type=Path, default=KEPT_LOCATE,
                    help="what benchmarks/bench_model_locate.py printed (default: the kept docs/measured/model_locate.json)")
    ap.add_argument("--readme", type=Path, default=Path(__file__).resolve().parent.parent / "README.md")
    ap.add_argument("--check", action="store_true", help="only compare; exit 1 if README differs")
    args = ap.parse_args(argv)
    given = {"reproduce": args.reproduce, "model_locate": args.model_locate}
    try:
        text = args.readme.read_text(encoding="utf-8")
        results, blocks = {}, {}
        for name, (_, render, _) in SOURCES.items():
            results[name] = _last_json(given[name].read_text(encoding="utf-8"))
            blocks.update(render(results[name]))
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
    for name, (kept, _, keep) in SOURCES.items():
        if given[name].resolve() != kept:
            kept.parent.mkdir(parents=True, exist_ok=True)
            kept.write_text(json.dumps(keep(results[name]), indent=1) + "\n", encoding="utf-8")
    print(f"{'rewrote' if new != text else 'unchanged:'} {args.readme} from {sources}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
