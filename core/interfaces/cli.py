"""``semidae`` command line: a thin layer over the core functions the jobs call.

Every subcommand validates its input at the boundary; bad input ends with a one-line message
naming the file, row, column or option and exit code 2 (never a traceback). Numerical failures
(infeasible constraint, Newton divergence) end with exit code 3 and the time they happened.

A command imports only what it uses (``--help`` loads neither NumPy nor SymPy), and runs its
linear algebra single-threaded unless ``OPENBLAS_NUM_THREADS`` / ``OMP_NUM_THREADS`` say otherwise:
the matrices here are small (at most a few thousand rows by tens of columns), and OpenBLAS's
threads, spinning on a shared 2-core machine, made a 1,200 × 16 least-squares solve 3× slower
at the median and up to 100 ms at worst (``semidae train`` 1.5-2× slower in all).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import math

from semidae.core.common.limits import MAX_STEPS

EXIT_INPUT, EXIT_NUMERICAL = 2, 3


class CliError(Exception):
    """Bad input from the user; printed without a traceback, exit code 2."""


def _load_description(path: str | None):
    from semidae.core.models.description import DescriptionError, default_description, parse_description

    if path is None:
        return default_description()
    p = Path(path)
    if not p.is_file():
        raise CliError(f"--model: no such file {path}")
    try:
        return parse_description(p)
    except DescriptionError as exc:
        raise CliError(f"--model {path}: {exc}") from None


def _read_recording(path: str, option: str, require_alpha: bool = True):
    from semidae.core.data.recordings import RecordingError, read_recording

    p = Path(path)
    if not p.is_file():
        raise CliError(f"{option}: no such file {path}")
    try:
        return read_recording(p, name=p.stem, require_alpha=require_alpha)
    except RecordingError as exc:
        raise CliError(f"{option} {path}: {exc}") from None


def _positive_int(name: str, upper: int):
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer, got {text!r}") from None
        if not 1 <= v <= upper:
            raise argparse.ArgumentTypeError(f"{name} must be in 1..{upper}, got {v}")
        return v
    return parse


def _positive_float(name: str):
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if not (math.isfinite(v) and v > 0):
            raise argparse.ArgumentTypeError(f"{name} must be positive and finite, got {text}")
        return v
    return parse


# ---------------------------------------------------------------------------- subcommands
def cmd_signal(args) -> int:
    from semidae.core.data.recordings import write_recording
    from semidae.core.data.signals import make_signal, signal_times

    opts = {"low_deg": args.low_deg, "high_deg": args.high_deg}
    if args.kind == "steps":
        opts.update(hold_min_s=args.hold_min_s, hold_max_s=args.hold_max_s, dt_s=args.dt)
    elif args.kind == "doublet":
        opts.update(dt_s=args.dt)
    else:
        opts.update(dt_s=args.dt)
    try:
        alpha = make_signal(args.kind, args.steps, seed=args.seed, **opts)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    write_recording(args.out, signal_times(args.steps, args.t0, args.dt), {"alpha_deg": alpha})
    print(f"wrote {args.steps + 1} rows of alpha_deg ({args.kind}, seed {args.seed}) to {args.out}")
    return 0


def cmd_simulate(args) -> int:
    from semidae.core.data.recordings import write_recording
    from semidae.core.data.runs import simulate_description
    from semidae.core.interfaces.cli_model import is_model_file, simulate_file

    if is_model_file(args.model):
        return simulate_file(args)
    if args.alpha is None:
        raise CliError("--alpha: give a CSV with columns t and alpha_deg (or --model FILE --controls CSV)")
    desc = _load_description(args.model) if args.model is not None else None  # None: the paper's, no pydantic
    rec = _read_recording(args.alpha, "--alpha")
    overrides = {k: v for k, v in (("stages", args.stages), ("form", args.reduction)) if v is not None}
    res = simulate_description(desc, rec.alpha_deg, t0_s=float(rec.t_s[0]), dt_s=float(rec.dt_s), **overrides)
    write_recording(args.out, res.columns[0]["t"], {k: v for k, v in res.columns[0].items() if k != "t"},
                    precision=15)
    print(f"wrote {len(rec.t_s)} samples to {args.out}; beta0 = {res.beta0_deg[0]:.6f} deg solved from the "
          f"constraint (the paper's {res.beta0_paper_deg} deg is only the starting guess)")
    return 0


def cmd_serve(args) -> int:
    from semidae.app.serve import run

    return run(host=args.host, port=args.port, data_dir=args.data_dir)


def build_parser(summary: bool = False, command: str | None = None) -> argparse.ArgumentParser:
    """The ``semidae`` parser; ``summary``: the other modules' commands by name and help only
    (enough for ``semidae --help``, without the pydantic job parameter models); ``command``: only
    that command's options in full, the other modules' commands as summaries."""
    p = argparse.ArgumentParser(
        prog="semidae",
        description="Semi-empirical neural network models of controlled DAE systems (Radau IIA F-layer, "
                    "RTRL training, mismatch diagnosis). Angles in degrees, times in seconds at every boundary.")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    s = sub.add_parser("signal", help="write a control sequence (alpha_deg) as CSV",
                       description="Write a control sequence in the recording CSV schema (docs/recordings.md): columns t and alpha_deg, "
                                   "STEPS+1 rows (the last repeats the last value).")
    s.add_argument("--kind", choices=["steps", "doublet", "polyharmonic"], default="steps",
                   help="random piecewise-constant steps (default), repeated doublets, or a Schroeder multisine")
    s.add_argument("--seed", type=int, default=1, help="random seed (default 1)")
    s.add_argument("--steps", type=_positive_int("--steps", MAX_STEPS), default=400, help="number of steps (default 400)")
    s.add_argument("--dt", type=_positive_float("--dt"), default=0.2, help="step in seconds (default 0.2)")
    s.add_argument("--t0", type=float, default=419.0, help="mission time of the first row, s (default 419)")
    s.add_argument("--low-deg", type=float, default=38.0, help="lowest alpha, deg (default 38)")
    s.add_argument("--high-deg", type=float, default=65.0, help="highest alpha, deg (default 65)")
    s.add_argument("--hold-min-s", type=_positive_float("--hold-min-s"), default=1.0,
                   help="shortest hold of a step, s (steps only; default 1)")
    s.add_argument("--hold-max-s", type=_positive_float("--hold-max-s"), default=5.0,
                   help="longest hold of a step, s (steps only; default 5)")
    s.add_argument("--out", required=True, help="output CSV path")
    s.set_defaults(func=cmd_signal)

    s = sub.add_parser("simulate", help="simulate a model on a recorded or generated alpha sequence",
                       description="Read t and alpha_deg from a CSV (recording schema, docs/recordings.md; other columns are ignored), "
                                   "simulate the model with the Radau IIA F-layer and write every channel at every "
                                   "sample in the same schema.")
    s.add_argument("--alpha", metavar="IN.csv", help="CSV with columns t and alpha_deg (the vehicle)")
    s.add_argument("--controls", metavar="IN.csv",
                   help="with a model file: CSV with t and the model's control columns")
    s.add_argument("--out", required=True, metavar="OUT.csv", help="output CSV with every channel")
    s.add_argument("--model", metavar="MODEL",
                   help="model description JSON (default: the paper's model) or a model file (.toml/.json, "
                        "docs/model-file.md)")
    s.add_argument("--alternative", action="append", metavar="NAME",
                   help="with a model file: switch on a named alternative")
    s.add_argument("--stages", type=_positive_int("--stages", 7), default=None,
                   help="Radau IIA stages s, order 2s-1 (default from the model: 3)")
    s.add_argument("--reduction", choices=["baumgarte", "index2"], default=None,
                   help="algebraic form: the paper's 0 = 2g' + g (baumgarte, default) or 0 = g at every stage")
    s.set_defaults(func=cmd_simulate)

    s = sub.add_parser("serve", help="start the REST service and the dashboard",
                       description="Start the FastAPI service (SQLite store, process-pool executor, or Dask when "
                                   "SEMIDAE_DASK_SCHEDULER is set) with the dashboard at /.")
    s.add_argument("--host", default=None, help="bind address (default 127.0.0.1)")
    s.add_argument("--port", type=_positive_int("--port", 65535), default=None, help="port (default 8000)")
    s.add_argument("--data-dir", default=None, help="data directory (default ./semidae-data)")
    s.set_defaults(func=cmd_serve)

    for register in _EXTRA_COMMANDS:
        own = getattr(sys.modules.get(register.__module__), "COMMANDS", None)  # None: its options cost nothing
        register(sub, summary=summary or (command is not None and own is not None and command not in own))
    return p


def add_summaries(sub, commands: dict[str, str]) -> None:
    """Subcommands by name and one-line help only (``semidae --help``: no options, nothing imported)."""
    for name, text in commands.items():
        sub.add_parser(name, help=text)


#: subcommands contributed by other modules (training, reproduction, diagnosis, benchmarks)
_EXTRA_COMMANDS: list = []


def _load_extra_commands() -> None:
    import importlib

    for mod in ("semidae.core.interfaces.cli_train", "semidae.core.interfaces.cli_diagnose", "semidae.core.interfaces.bench",
                "semidae.core.interfaces.cli_model"):
        try:
            m = importlib.import_module(mod)
        except ModuleNotFoundError as exc:
            if exc.name != mod:
                raise
            continue
        if m.register not in _EXTRA_COMMANDS:
            _EXTRA_COMMANDS.append(m.register)


def _is_instance(exc: BaseException, module: str, name: str) -> bool:
    """``isinstance(exc, module.name)`` without importing ``module``: an exception of a module
    that was never imported cannot have been raised, and importing the model stack (SymPy,
    pydantic) only to classify errors would cost every command, ``--help`` too, ~1 s."""
    mod = sys.modules.get(module)
    cls = getattr(mod, name, None) if mod is not None else None
    return cls is not None and isinstance(exc, cls)


def _is_input_error(exc: BaseException) -> bool:
    # run as ``python -m``, this module is __main__ and the subcommand modules raise the CliError
    # of its imported twin
    return isinstance(exc, CliError) or _is_instance(exc, "semidae.core.interfaces.cli", "CliError") \
        or _is_instance(exc, "semidae.core.data.recordings", "RecordingError") \
        or _is_instance(exc, "semidae.core.models.description", "DescriptionError")


def _single_threaded_blas() -> None:
    """One BLAS thread unless the user set a number (effective when NumPy is not yet imported)."""
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")


#: the subcommands this module defines: running one of them needs no other command's parser
_OWN_COMMANDS = ("signal", "simulate", "serve")


#: commands that simulate the built-in vehicle unless given ``--model`` (the seed holds its C source)
_VEHICLE_COMMANDS = ("train", "synth", "simulate", "reproduce")


def _command(argv: list[str]) -> str | None:
    """The subcommand named on the command line (the first word that is not an option)."""
    return next((a for a in argv if not a.startswith("-")), None)


def main(argv: list[str] | None = None) -> int:
    if "numpy" not in sys.modules:
        _single_threaded_blas()
    words = sys.argv[1:] if argv is None else argv
    command = _command(words)
    if command in _VEHICLE_COMMANDS and "--model" not in words:
        # the paper's vehicle: a first run compiles the seed's C source meanwhile on the other core
        from semidae.core.flayer.native_build import start_from_seed

        start_from_seed()
    if command not in _OWN_COMMANDS:
        _load_extra_commands()  # their full parsers import the job parameter models (pydantic)
    parser = build_parser(summary=command is None, command=command)
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print(f"semidae {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - classified below, anything else re-raised
        if _is_input_error(exc):
            print(f"semidae {args.command}: error: {exc}", file=sys.stderr)
            return EXIT_INPUT
        if _is_instance(exc, "semidae.core.numerics.dae", "SemidaeError"):
            print(f"semidae {args.command}: numerical failure: {exc}", file=sys.stderr)
            return EXIT_NUMERICAL
        if isinstance(exc, (ValueError, OSError)):
            print(f"semidae {args.command}: error: {exc}", file=sys.stderr)
            return EXIT_INPUT
        raise


if __name__ == "__main__":
    sys.exit(main())
