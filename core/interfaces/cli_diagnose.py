"""``semidae diagnose`` and ``semidae synth`` subcommands (loaded by :mod:`semidae.core.interfaces.cli`)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from semidae.core.interfaces.cli import CliError, _load_description, _read_recording, add_summaries


def cmd_synth(args) -> int:
    from semidae.core.data.recordings import write_recording
    from semidae.core.data.synth import CHANNELS, EffectError, parse_slow, synthesize
    from semidae.core.interfaces.cli_model import is_model_file, synth_file

    if is_model_file(args.model):
        return synth_file(args)
    for option in ("controls", "alternative", "set"):
        if getattr(args, option):
            raise CliError(f"--{option}: only with a model file (--model FILE)")
    chans = [c.strip() for c in args.channels.split(",") if c.strip()] if args.channels else list(CHANNELS)
    bad = [c for c in chans if c not in CHANNELS]
    if bad:
        raise CliError(f"--channels: unknown {', '.join(bad)}; allowed: {', '.join(CHANNELS)}")
    desc = _load_description(args.model)
    try:
        slow = parse_slow(args.slow or [])
    except EffectError as exc:
        raise CliError(f"--{exc}") from None
    try:
        rec, truth, info = synthesize(args.effect or [], args.seed, args.noise, chans, args.steps, description=desc,
                                      drop_fraction=args.drop_fraction, slow=slow)
    except EffectError as exc:
        opt = "--slow" if str(exc).startswith("slow") else "--drop-fraction" if "drop_fraction" in str(exc) else "--effect"
        raise CliError(f"{opt}: {exc}") from None
    write_recording(args.out, rec.t_s, rec.columns)
    if args.truth_out:
        write_recording(args.truth_out, truth["t"], {k: v for k, v in truth.items() if k != "t"})
    if args.truth_model_out:
        Path(args.truth_model_out).write_text(json.dumps(info["model"], indent=1))
    lost = {c: int(len(rec.t_s) - n) for c, n in rec.n_samples().items() if n < len(rec.t_s)}
    print(f"wrote {len(rec.t_s)} rows ({', '.join(chans)}) with effects [{', '.join(info['effects']) or 'none'}], "
          f"noise {args.noise:g} x default, seed {args.seed} to {args.out}"
          + (f"; missing samples: {', '.join(f'{c} {n}' for c, n in lost.items())}" if lost else ""))
    return 0


def _key_value(text: str, option: str) -> tuple[str, str]:
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise CliError(f"{option}: expected CHANNEL=SIGMA (e.g. H_m=200), got {text!r}")
    return key, value


def _summary(rep: dict, out) -> str:
    return json.dumps({"mismatch_detected": rep["mismatch_detected"], "verdict": rep["verdict"],
                       "explanation": [f"{e['effect']}: {e['description']}" for e in rep["explanation"]],
                       "ambiguous": rep["ambiguous"], "located": {k: rep["located"][k] for k in
                                                                  ("channels", "equations", "onset_s", "drivers")},
                       **({"test": rep["test_rmse"]} if rep.get("test_rmse") else {}),
                       **({"warnings": rep["warnings"]} if rep.get("warnings") else {}),
                       "seconds": round(rep["seconds"], 1), "files": rep["files"], "out": str(out)}, indent=1)


def _warn(res: dict) -> None:
    """The diagnosis' warnings (report.json ``warnings``) on stderr, one line each."""
    for w in res.get("warnings") or ():
        print(f"warning: {w}", file=sys.stderr)


def cmd_diagnose_file(args) -> int:
    """``semidae diagnose --model FILE``: the general pipeline on a model file (docs/diagnosis-any-model.md)."""
    from semidae.core.diagnose.figures import FiguresUnavailable
    from semidae.core.diagnose.model_diagnosis import diagnose_model
    from semidae.core.diagnose.report import write_outputs
    from semidae.core.interfaces.cli_model import load_file_model, read_model_recording

    if args.initial_state_sigma:
        raise CliError("--initial-state-sigma: a model file declares its priors in initial_state (sigma)")
    fm = load_file_model(args.model)
    recs = [read_model_recording(fm, p, "REC.csv") for p in args.recordings]
    hold = [read_model_recording(fm, p, "--holdout") for p in (args.holdout or [])]
    test = [read_model_recording(fm, p, "--test") for p in (args.test or [])]
    for r, p in zip(recs + hold + test, list(args.recordings) + list(args.holdout or []) + list(args.test or [])):
        if r.n_steps < 20:
            raise CliError(f"{p}: {r.n_steps} steps is too short to diagnose (need at least 20)")

    def progress(f, m, event=None):
        if not args.quiet:
            print(f"[{f * 100:5.1f}%] {m}", file=sys.stderr)

    try:
        res = diagnose_model(fm, recs, hold, test, calibrate=args.calibrate or (), exclude=args.exclude or (),
                             sigma=args.sigma, progress=progress, noise_model=args.noise_model, robust=args.robust)
    except ValueError as exc:
        msg = str(exc)
        option = ("--calibrate" if msg.startswith("calibrate:") else "--exclude" if msg.startswith("exclude:")
                  else "--sigma" if msg.startswith("sigma") else None)
        raise CliError(f"{option} {msg.partition(': ')[2]}" if option else msg) from None
    _warn(res)
    try:
        rep = write_outputs(res, args.out, [r.name for r in hold], figures=args.figures)
    except FiguresUnavailable as exc:
        raise CliError(f"--figures: {exc}") from None
    print(_summary(rep, args.out))
    return 0


def cmd_diagnose(args) -> int:
    from semidae.core.diagnose.api import diagnose
    from semidae.core.diagnose.figures import FiguresUnavailable
    from semidae.core.diagnose.report import write_outputs
    from semidae.core.diagnose.residuals import initial_state_prior
    from semidae.core.interfaces.cli_model import is_model_file

    if is_model_file(args.model):
        return cmd_diagnose_file(args)
    for option in ("calibrate", "test"):
        if getattr(args, option):
            raise CliError(f"--{option}: only with a model file (--model FILE)")
    desc = _load_description(args.model)
    recs = [_read_recording(p, "REC.csv") for p in args.recordings]
    hold = [_read_recording(p, "--holdout") for p in (args.holdout or [])]
    for r, p in zip(recs + hold, list(args.recordings) + list(args.holdout or [])):
        if not r.channels:
            raise CliError(f"{p}: no output channel recorded (need at least one of H_m, xi_deg, lambda_deg, V_mps, "
                           f"gamma_deg, A_deg, beta_deg)")
        if r.n_steps < 20:
            raise CliError(f"{p}: {r.n_steps} steps is too short to diagnose (need at least 20)")
    names = [r.name for r in hold]
    if len(set(names)) != len(names):
        raise CliError("--holdout: holdout files need distinct names (file stems)")

    def progress(f, m, event=None):
        if not args.quiet:
            print(f"[{f * 100:5.1f}%] {m}", file=sys.stderr)

    try:
        prior = initial_state_prior(dict(_key_value(v, "--initial-state-sigma") for v in args.initial_state_sigma or []))
    except ValueError as exc:
        raise CliError(f"--initial-state-sigma: {exc}") from None
    try:
        res = diagnose(recs, hold, desc, progress, initial_state_sigma=prior, noise_model=args.noise_model,
                       robust=args.robust, exclude=tuple(args.exclude or ()))
    except ValueError as exc:
        if str(exc).startswith("exclude:"):
            raise CliError(f"--{exc}") from None
        raise
    _warn(res)
    try:
        rep = write_outputs(res, args.out, names, figures=args.figures)
    except FiguresUnavailable as exc:
        raise CliError(f"--figures: {exc}") from None
    print(_summary(rep, args.out))
    return 0


#: the subcommands here and their one-line help (``semidae --help`` lists them without building
#: their options, which come from the pydantic job parameter models)
COMMANDS = {"diagnose": "locate and explain a model-data mismatch, fit the missing physics",
            "synth": "make recordings from a truth model with concealed effects"}


def register(sub, summary: bool = False) -> None:
    if summary:
        return add_summaries(sub, COMMANDS)
    from semidae.core.interfaces.job_params import DiagnoseParams, SynthParams, add_option

    s = sub.add_parser("diagnose", help=COMMANDS["diagnose"],
                       description="Fit the nominal model to recordings (initial states re-estimated, noise estimated "
                                   "from the data), test for a mismatch, locate it (channels, equations, onset, "
                                   "drivers), explain it with the effect library (fitted through the dynamics), and "
                                   "write DIR/report.json, report.html, model.json and holdout predictions.")
    s.add_argument("recordings", nargs="+", metavar="REC.csv", help="recordings (CSV, docs/recordings.md; any channels)")
    s.add_argument("--holdout", action="append", metavar="H.csv", help="holdout recording (repeatable)")
    s.add_argument("--model", metavar="MODEL",
                   help="nominal model: the vehicle's description (default: the paper's) or a model file "
                        "(docs/model-file.md; diagnosed by its own hypothesis library, docs/diagnosis-any-model.md)")
    s.add_argument("--calibrate", nargs="+", metavar="CONSTANT",
                   help="with a model file: constants fitted as part of the nominal model (its values are guesses)")
    s.add_argument("--test", action="append", metavar="T.csv",
                   help="with a model file: a test recording, only evaluated (free run from the first recording's "
                        "fitted initial state), never used to fit or choose (repeatable)")
    s.add_argument("--exclude", nargs="+", metavar="ID",
                   help="hypotheses left out: with a model file ids (constant:k1) or kinds (sensor_delay); for the "
                        "vehicle library candidates by id or id:variant (lift_coefficient:ripple), so the diagnosis "
                        "finds the effect by the general route, a neural module written as a formula")
    add_option(s, DiagnoseParams, "sigma")
    s.add_argument("--initial-state-sigma", nargs="+", metavar="CHANNEL=SIGMA",
                   help="1 sigma of the prior on a re-estimated initial state, boundary units (default ten sensor "
                        "sigma: H_m=50 xi_deg=5e-4 lambda_deg=5e-4 V_mps=1 A_deg=0.01; inf: no prior)")
    add_option(s, DiagnoseParams, "noise_model")
    add_option(s, DiagnoseParams, "robust")
    s.add_argument("--out", required=True, metavar="DIR", help="output directory")
    s.add_argument("--figures", action="store_true",
                   help="also write the one-page picture DIR/diagnosis.png and DIR/diagnosis.svg (located equation "
                        "over time, the most improved holdout channel, the fitted effect; needs matplotlib)")
    s.add_argument("--quiet", action="store_true", help="no progress on stderr")
    s.set_defaults(func=cmd_diagnose)

    s = sub.add_parser("synth", help=COMMANDS["synth"],
                       description="Simulate the nominal model plus effects (ID[=PARAMS][@onset_s=T], e.g. "
                                   "lift_coefficient=scale:0.9, lift_coefficient=failure@onset_s=30, "
                                   "atmosphere_density=scale_height:7800, gravity_j2, actuator_lag=time_constant_s:0.8, "
                                   "sensor_bias=A_deg:0.01, aero_force_scale=0.95) on a seeded random-steps alpha, "
                                   "add the sensor noise of docs/vehicle.md times --noise and keep --channels.")
    s.add_argument("--effect", action="append", metavar="ID[=PARAMS]", help="concealed effect (repeatable)")
    add_option(s, SynthParams, "seed")
    add_option(s, SynthParams, "noise")
    s.add_argument("--channels", default=None, help="comma-separated channels to keep (default all)")
    add_option(s, SynthParams, "steps")
    add_option(s, SynthParams, "drop_fraction")
    add_option(s, SynthParams, "slow", nargs="+", metavar="CHANNEL:K")
    s.add_argument("--model", metavar="MODEL",
                   help="nominal model description (default: the paper's) or a model file (docs/model-file.md)")
    s.add_argument("--controls", metavar="IN.csv", help="with a model file: CSV with t and the model's controls")
    s.add_argument("--alternative", action="append", metavar="NAME",
                   help="with a model file: a named alternative switched on in the truth (concealed)")
    s.add_argument("--set", action="append", metavar="CONSTANT=VALUE",
                   help="with a model file: a constant of the truth changed (concealed; file units)")
    s.add_argument("--out", required=True, metavar="REC.csv", help="output recording CSV")
    s.add_argument("--truth-out", metavar="TRUTH.csv", help="also write the noise-free truth (every channel)")
    s.add_argument("--truth-model-out", metavar="TRUTH.json", help="also write the truth model description")
    s.set_defaults(func=cmd_synth)
