"""Start-up of a command as its user waits: fresh interpreter, imports, work, exit.

Each command runs ``repeats`` times in a new process (``python -m semidae.core.interfaces.cli ...``)
with warm caches (one untimed run first fills ``$SEMIDAE_CACHE_DIR``, a temporary directory); the
peer is the bare interpreter (``python -c pass``) and ``python -c "import numpy"`` run in the same
loop, so the figures read as "interpreter + what we add". One more run under ``-X importtime`` gives
the import time of the heavy packages a command loads (SymPy, pydantic, scipy, plotly, the app),
and whether it loads them at all. A model file (the pendulum example) takes the stored path
too: its built model is kept under its text's digest (``load_model(stored=True)``).

    python benchmarks/bench_startup.py [--quick]
"""

from __future__ import annotations

import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import ROOT, emit, machine

HEAVY = ("sympy", "pydantic", "scipy", "scipy.optimize", "scipy.special", "plotly", "fastapi", "semidae.app",
         "numpy")


def _env(cache: str) -> dict:
    env = dict(os.environ, SEMIDAE_CACHE_DIR=cache, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("PYTHONPROFILEIMPORTTIME", None)
    env.pop("PYTHONDONTWRITEBYTECODE", None)  # as installed: modules load from their bytecode
    return env


#: CPU seconds (user + system) of each command, appended by :func:`_run`
CPU: dict[str, list[float]] = {}


def _run(argv: list[str], env: dict, cwd: str, name: str | None = None) -> float:
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    subprocess.run(argv, env=env, cwd=cwd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - t
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if name is not None:
        CPU.setdefault(name, []).append(r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime)
    return wall


def _imports(argv: list[str], env: dict, cwd: str) -> dict:
    """Cumulative import seconds of the top-level import of each heavy package (None: not imported)."""
    r = subprocess.run([argv[0], "-X", "importtime"] + argv[1:], env=env, cwd=cwd, check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    seen: dict[str, float] = {}
    for line in r.stderr.splitlines():
        m = re.match(r"import time:\s+\d+ \|\s+(\d+) \| (\s*)(\S+)", line)
        if m and m.group(3) in HEAVY:
            seen[m.group(3)] = max(seen.get(m.group(3), 0.0), int(m.group(1)) * 1e-6)
    return {name: seen.get(name) for name in HEAVY}


def main() -> None:
    quick = "--quick" in sys.argv
    repeats = 2 if quick else 7
    py = sys.executable
    cli = [py, "-m", "semidae.core.interfaces.cli"]
    with tempfile.TemporaryDirectory() as tmp:
        env = _env(str(Path(tmp) / "cache"))
        subprocess.run(cli + ["signal", "--steps", "400", "--out", "a.csv"], env=env, cwd=tmp, check=True,
                       stdout=subprocess.DEVNULL)
        commands = {
            "python -c pass (peer: the interpreter)": [py, "-c", "pass"],
            "python -c 'import numpy' (peer)": [py, "-c", "import numpy"],
            "semidae --help": cli + ["--help"],
            "semidae signal": cli + ["signal", "--steps", "400", "--out", "b.csv"],
            "semidae simulate (400 samples)": cli + ["simulate", "--alpha", "a.csv", "--out", "o.csv"],
            "semidae simulate --model pendulum.toml (101 samples)": cli + [
                "simulate", "--model", str(ROOT / "examples" / "pendulum" / "pendulum.toml"), "--controls", "f.csv",
                "--out", "p.csv"],
        }
        (Path(tmp) / "f.csv").write_text("t,force_N\n" + "".join(f"{0.05 * k:.2f},{2.0 * (20 < k < 40)}\n"
                                                                 for k in range(101)))
        for warm in ("semidae simulate (400 samples)", "semidae simulate --model pendulum.toml (101 samples)"):
            _run(commands[warm], env, tmp)  # fills the kernel, library and model caches
        times: dict[str, list[float]] = {k: [] for k in commands}
        loads = []
        for _ in range(repeats):  # interleaved, so a burst of load hits every command alike
            loads.append(os.getloadavg()[0])
            for name, argv in commands.items():
                times[name].append(_run(argv, env, tmp, name))
        imports = {name: _imports(argv, env, tmp) for name, argv in commands.items() if name.startswith("semidae")}
    med = {k: sorted(v)[len(v) // 2] for k, v in times.items()}
    base = med["python -c pass (peer: the interpreter)"]
    emit({
        "benchmark": "startup",
        "quick": quick,
        "repeats": repeats,
        "median_s": med,
        "all_s": times,
        "over_interpreter_s": {k: v - base for k, v in med.items()},
        "median_cpu_s": {k: sorted(v)[len(v) // 2] for k, v in CPU.items()},
        "import_s": imports,
        "sympy_needed_by_simulate_with_warm_cache": imports["semidae simulate (400 samples)"]["sympy"] is not None,
        "pydantic_needed_by_simulate_with_warm_cache": imports["semidae simulate (400 samples)"]["pydantic"] is not None,
        "loadavg_1min": loads,
        "machine": machine(),
    })


if __name__ == "__main__":
    main()
