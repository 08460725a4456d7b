"""CLI subcommands ``train`` and ``reproduce`` (registered by :mod:`semidae.core.interfaces.cli`)."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from semidae.core.interfaces.cli import CliError, _load_description, _read_recording, add_summaries


class ProgressBar:
    """A one-line progress bar on stderr (no dependency); silent when stderr is not a terminal
    unless ``always``: then one line per event."""

    def __init__(self, label: str, always: bool = False):
        self.label, self.always = label, always
        self.tty = sys.stderr.isatty()
        self.t0 = time.perf_counter()

    def __call__(self, fraction: float, message: str, event: dict | None = None) -> None:
        fraction = min(max(float(fraction), 0.0), 1.0)
        extra = ""
        if event and event.get("type") == "loss":
            v = event.get("validation")
            extra = f" train {event['train']:.3e}" + (f" val {v:.3e}" if v is not None else "")
        bar = "#" * int(30 * fraction)
        line = f"{self.label} [{bar:<30}] {100 * fraction:5.1f}% {time.perf_counter() - self.t0:6.1f}s {message}{extra}"
        if self.tty:
            sys.stderr.write("\r" + line[:150].ljust(150))
            if fraction >= 1.0:
                sys.stderr.write("\n")
        elif self.always or fraction >= 1.0:
            sys.stderr.write(line + "\n")
        sys.stderr.flush()


VEHICLE_MODULES = ("lift_coefficient", "drag_coefficient")


def cmd_train(args) -> int:
    from semidae.core.interfaces.cli_model import is_model_file, train_file
    from semidae.core.interfaces.cli_options import field_specs
    from semidae.core.learning.training_run import train_from_recordings

    if is_model_file(args.model):
        # the vehicle's defaults (a str, the parser's default list object) mean "not given" here
        defaults = {k: v["default"] for k, v in field_specs("TrainParams").items()}
        args.module = [] if isinstance(args.module, str) else args.module
        if args.observe is defaults["observe"]:
            args.observe = None
        for option in ("module_kind", "hidden"):
            if getattr(args, option) != defaults[option]:
                raise CliError(f"--{option.replace('_', '-')}: a model file declares its slots' neural modules "
                               "itself (slots.NAME.neural = {type = ..., hidden = ...})")
        return train_file(args)
    modules = [args.module] if isinstance(args.module, str) else args.module
    if len(modules) != 1 or modules[0] not in VEHICLE_MODULES:
        raise CliError(f"--module: invalid choice {' '.join(modules)!r} for the vehicle (choose one of "
                       f"{', '.join(VEHICLE_MODULES)}; a model file offers its own slots)")
    args.module = modules[0]
    for option in ("constants", "test", "alternative"):
        if getattr(args, option):
            raise CliError(f"--{option}: only with a model file (--model FILE)")
    desc = _load_description(args.model) if args.model is not None else None  # None: the paper's, no pydantic
    recs = [_read_recording(p, "REC.csv") for p in args.recordings]
    vals = [_read_recording(p, "--val") for p in (args.val or [])]
    for r in recs + vals:
        missing = [c for c in args.observe if c not in r.columns]
        if missing:
            raise CliError(f"{r.name}.csv does not record {missing} (--observe); it has {r.channels}")
    res = train_from_recordings(desc, recs, vals, out_dir=args.out, module=args.module, module_kind=args.module_kind,
                                hidden=args.hidden, observe=args.observe, max_iterations=args.max_iterations,
                                seed=args.seed, ridge=args.ridge, restarts=args.restarts, optimizer=args.optimizer,
                                robust=args.robust, progress=ProgressBar("train", args.verbose))
    m = res["metrics"]
    for name in ("train", "validation"):
        if m.get(name):
            print(f"{name}: " + ", ".join(f"{c} RMSE {e['rmse']:.4g}" for c, e in m[name].items()))
    if res.get("robust") == "huber":
        print(f"robust (Huber, {res['robust_rounds']} IRLS rounds): {len(res['outliers'])} training sample(s) "
              "treated as outliers (listed in outliers.json)")
    print(f"wrote {Path(args.out) / 'model.json'} and {Path(args.out) / 'history.json'} ({res['status']})")
    return 0


def cmd_reproduce(args) -> int:
    from semidae.core.learning.reproduce import reproduce_to_dir

    res = reproduce_to_dir(args.out, quick=args.quick, seed=args.seed, progress=ProgressBar("reproduce", args.verbose))
    print(f"{'':28s}{'train RMSE':>14s}{'validation':>14s}{'test RMSE':>14s}   (deg)")
    for name in ("paper", "semi_empirical_5", "semi_empirical_best", "semi_empirical_shape_paper_data", "nominal", "narx"):
        r = res.get(name) or {}
        cells = "".join(f"{(r.get(s) or {}).get('rmse_deg', float('nan')):14.4e}" for s in ("train", "validation", "test"))
        print(f"{name:28s}{cells}")
    print(f"wrote results.json, model.json, report.html to {args.out}")
    return 0


#: the subcommands here and their one-line help (``semidae --help`` lists them without building
#: their options, which come from the pydantic job parameter models)
COMMANDS = {"train": "train a neural module of the model through the dynamics on recordings",
            "reproduce": "the paper's experiment end to end, beside the paper's numbers"}


def register(sub, summary: bool = False) -> None:
    if summary:
        return add_summaries(sub, COMMANDS)
    from semidae.core.interfaces.cli_options import add_option

    s = sub.add_parser("train", help=COMMANDS["train"],
                       description="Train a neural module (RTRL + Levenberg-Marquardt through the Radau IIA F-layer) "
                                   "on one or more recordings; the validation recordings stop training early. Writes "
                                   "DIR/model.json (loadable by semidae simulate --model) and DIR/history.json.")
    s.add_argument("recordings", nargs="+", metavar="REC.csv", help="training recordings (CSV, docs/recordings.md)")
    s.add_argument("--val", nargs="*", metavar="VAL.csv", help="validation recordings (early stopping)")
    add_option(s, "TrainParams", "module", nargs="+", metavar="SLOT",
               help="the slot to train: for the vehicle lift_coefficient (the paper's C_L(alpha)) or "
                    "drag_coefficient; for a model file one or more of its neural slots (none by default)")
    s.add_argument("--constants", nargs="+", metavar="NAME", help="with a model file: constants to fit as well")
    s.add_argument("--test", nargs="+", metavar="TEST.csv",
                   help="with a model file: recordings evaluated only after training (free run from the fitted "
                        "initial state of the first training recording)")
    s.add_argument("--alternative", action="append", metavar="NAME",
                   help="with a model file: switch on a named alternative (it becomes part of the trained model)")
    add_option(s, "TrainParams", "module_kind")
    add_option(s, "TrainParams", "hidden")
    add_option(s, "TrainParams", "observe", nargs="+", metavar="CHANNEL",
               help="observed channels, weighted by their noise level (for a model file by default its outputs, "
                    "weighted by their sigma)")
    add_option(s, "TrainParams", "max_iterations")
    add_option(s, "TrainParams", "ridge")
    add_option(s, "TrainParams", "seed")
    add_option(s, "TrainParams", "restarts")
    add_option(s, "TrainParams", "optimizer")
    add_option(s, "TrainParams", "robust")
    s.add_argument("--model", metavar="MODEL", help="model description (default the paper's) or a model file")
    s.add_argument("--out", required=True, metavar="DIR", help="output directory")
    s.add_argument("--verbose", action="store_true", help="one progress line per iteration even without a terminal")
    s.set_defaults(func=cmd_train)

    s = sub.add_parser("reproduce", help=COMMANDS["reproduce"],
                       description="Make training/validation/test recordings with the failure law, train the 1-5-1 "
                                   "module (the paper's protocol) and the module the tool chooses by validation, "
                                   "compare with the nominal model and a NARX model. Writes DIR/results.json, "
                                   "DIR/model.json and DIR/report.html (Plotly, works offline).")
    s.add_argument("--out", required=True, metavar="DIR", help="output directory")
    add_option(s, "ReproduceParams", "quick")
    add_option(s, "ReproduceParams", "seed")
    s.add_argument("--verbose", action="store_true", help="one progress line per event even without a terminal")
    s.set_defaults(func=cmd_reproduce)
