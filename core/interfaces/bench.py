"""Run the side-by-side benchmarks (``benchmarks/*.py``) and collect their JSON.

Each benchmark script prints one JSON object per benchmark on stdout (one per line) and never
asserts a time; speed is reported as ratios against a peer run in the same process. This module
runs every ``benchmarks/bench_*.py`` as a subprocess (``python benchmarks/X.py [--quick]``), so a
failing or crashing benchmark does not take the others down, and writes

- ``OUT/bench.json``: ``{"quick": ..., "benchmarks": [objects...], "failures": [...]}``
- ``OUT/bench.md``: a readable table per benchmark (dotted keys of the scalar results).

The scripts live in the source tree, not in the installed package: :func:`benchmarks_dir`
finds them next to ``core/`` and fails with a clear message when they are absent.
CLI: ``semidae bench --out DIR [--quick]`` (:func:`register`).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

from semidae.core.common.progress import Progress, silent

#: per-script wall-clock limit (s); a benchmark that exceeds it is reported as a failure
TIMEOUT_S = 1800.0
TIMEOUT_QUICK_S = 300.0


class BenchmarkError(RuntimeError):
    """The benchmarks cannot be run (no source tree, no scripts, unwritable output)."""


def benchmarks_dir() -> Path:
    """``benchmarks/`` of the source checkout this package was imported from."""
    d = Path(__file__).resolve().parents[2] / "benchmarks"
    if not d.is_dir() or not any(d.glob("bench_*.py")):
        raise BenchmarkError(
            f"benchmark scripts not found at {d}: they ship with the source tree, not the installed "
            "package; run from a checkout of the repository (pip install -e .) to use `semidae bench`")
    return d


def discover(directory: Path | None = None) -> list[Path]:
    """The benchmark scripts, ``bench_*.py`` sorted by name."""
    return sorted((directory or benchmarks_dir()).glob("bench_*.py"))


def run_script(path: Path, quick: bool = False, timeout: float | None = None) -> dict:
    """Run one script; returns {script, seconds, returncode, results: [json...], stderr_tail, error}."""
    cmd = [sys.executable, str(path)] + (["--quick"] if quick else [])
    root = path.resolve().parents[1]
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(root)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    t = time.perf_counter()
    limit = timeout or (TIMEOUT_QUICK_S if quick else TIMEOUT_S)
    try:
        proc = subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True, timeout=limit)
    except subprocess.TimeoutExpired as exc:
        return {"script": path.name, "seconds": time.perf_counter() - t, "returncode": None, "results": [],
                "stderr_tail": _tail(exc.stderr), "error": f"timed out after {limit:.0f} s"}
    results, bad = [], 0
    for line in proc.stdout.splitlines():
        line = line.strip()
        if not line.startswith("{"):
            continue
        try:
            results.append(json.loads(line))
        except json.JSONDecodeError:
            bad += 1
    error = None
    if proc.returncode != 0:
        error = f"exit code {proc.returncode}"
    elif not results:
        error = "printed no JSON object"
    elif bad:
        error = f"{bad} unparsable JSON line(s)"
    return {"script": path.name, "seconds": time.perf_counter() - t, "returncode": proc.returncode,
            "results": results, "stderr_tail": _tail(proc.stderr), "error": error}


def _tail(text, n: int = 2000) -> str:
    if text is None:
        return ""
    if isinstance(text, bytes):
        text = text.decode(errors="replace")
    return text[-n:]


def run_all(out_dir: str | Path, quick: bool = False, *, scripts: list[Path] | None = None,
            progress: Progress | None = None) -> dict:
    """Run every benchmark script, write ``bench.json`` and ``bench.md`` into ``out_dir``.

    Parameters
    ----------
    out_dir : path, created if missing
    quick : pass ``--quick`` to every script (tiny sizes, for CI smoke runs)
    scripts : run these instead of every ``benchmarks/bench_*.py``
    progress : :class:`~semidae.core.common.progress.Progress`, told before and after each script

    Returns
    -------
    dict
        ``{"quick", "benchmarks": [result objects], "runs": [per-script status], "failures": [...]}``
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = list(scripts) if scripts is not None else discover()
    runs, benchmarks = [], []
    say = progress or silent
    for k, p in enumerate(paths):
        say(k / len(paths), f"running {p.name}{' --quick' if quick else ''}")
        r = run_script(Path(p), quick)
        benchmarks.extend(r["results"])
        runs.append({k: v for k, v in r.items() if k != "results"} | {"n_results": len(r["results"])})
        say((k + 1) / len(paths), f"{p.name}: {'ok' if r['error'] is None else r['error']} ({r['seconds']:.1f} s)")
    summary = {"quick": quick, "benchmarks": benchmarks, "runs": runs,
               "failures": [r for r in runs if r["error"] is not None]}
    (out / "bench.json").write_text(json.dumps(summary, indent=1))
    (out / "bench.md").write_text(markdown(summary))
    return summary


def _flatten(obj, prefix: str = "") -> list[tuple[str, object]]:
    rows: list[tuple[str, object]] = []
    if isinstance(obj, dict):
        for k, v in obj.items():
            if k == "machine":
                continue
            rows += _flatten(v, f"{prefix}{k}.")
    elif isinstance(obj, list):
        if all(isinstance(v, (int, float)) for v in obj) and len(obj) <= 4:
            rows.append((prefix[:-1], ", ".join(_fmt(v) for v in obj)))
        elif all(isinstance(v, dict) for v in obj):
            for i, v in enumerate(obj):
                rows += _flatten(v, f"{prefix}{i}.")
    else:
        rows.append((prefix[:-1], obj))
    return rows


def _fmt(v) -> str:
    if isinstance(v, bool) or v is None:
        return str(v)
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v).replace("|", "/")


def markdown(summary: dict) -> str:
    """A readable report: per benchmark, a two-column table of its scalar results."""
    lines = ["# semidae benchmarks", "",
             f"quick: {summary['quick']}. Times are medians of several runs on a shared machine; "
             "speed is given as ratios against a peer run in the same process.", ""]
    for b in summary["benchmarks"]:
        name = b.get("benchmark", "benchmark")
        lines += [f"## {name}", "", "| quantity | value |", "|---|---|"]
        lines += [f"| {k} | {_fmt(v)} |" for k, v in _flatten(b) if k != "benchmark"]
        if "machine" in b:
            lines += ["", "machine: " + ", ".join(f"{k} {v}" for k, v in b["machine"].items())]
        lines.append("")
    if summary["failures"]:
        lines += ["## failures", ""]
        for f in summary["failures"]:
            lines += [f"- {f['script']}: {f['error']}", "", "```", f["stderr_tail"][-800:], "```", ""]
    lines += ["## scripts", "", "| script | seconds | results | status |", "|---|---|---|---|"]
    lines += [f"| {r['script']} | {r['seconds']:.1f} | {r['n_results']} | {r['error'] or 'ok'} |"
              for r in summary["runs"]]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------- CLI
def cmd_bench(args) -> int:
    from semidae.core.interfaces.cli import CliError

    try:
        summary = run_all(args.out, quick=args.quick, progress=lambda f, m, e=None: print(m, file=sys.stderr, flush=True))
    except BenchmarkError as exc:
        raise CliError(str(exc)) from None
    print(f"wrote {Path(args.out) / 'bench.json'} and {Path(args.out) / 'bench.md'}: "
          f"{len(summary['benchmarks'])} result(s), {len(summary['failures'])} failure(s)")
    return 1 if summary["failures"] else 0


def register(sub, summary: bool = False) -> None:
    """Add ``bench`` to the ``semidae`` subcommands (``sub`` from ``add_subparsers``; its options
    cost nothing to build, so ``summary`` changes nothing)."""
    s = sub.add_parser("bench", help="run the side-by-side benchmarks and write bench.json / bench.md",
                       description="Run every benchmarks/bench_*.py of the source tree as a subprocess, collect the "
                                   "JSON each prints and write OUT/bench.json and a readable OUT/bench.md. Timings are "
                                   "medians and ratios against peers; the full set takes several minutes.")
    s.add_argument("--out", required=True, metavar="DIR", help="output directory (created if missing)")
    s.add_argument("--quick", action="store_true", help="tiny sizes (CI smoke run, well under a minute each)")
    s.set_defaults(func=cmd_bench)
