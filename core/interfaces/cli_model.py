"""CLI for model files: ``semidae model check|show``, ``semidae convert``, and the model-file
branches of ``simulate`` and ``train`` (registered by :mod:`semidae.core.interfaces.cli`).

A ``--model`` argument is a model file (docs/model-file.md) when it ends in ``.toml`` or is a
JSON document with ``states``; otherwise it is the vehicle's model description, as before.
"""

from __future__ import annotations

import json
from pathlib import Path

from semidae.core.interfaces.cli import CliError, _positive_float


def is_model_file(path: str | None) -> bool:
    """Whether ``--model PATH`` names a model file (not a vehicle description)."""
    if path is None:
        return False
    p = Path(path)
    if p.suffix.lower() == ".toml":
        return True
    if p.suffix.lower() != ".json" or not p.is_file():
        return False
    try:
        doc = json.loads(p.read_text())
    except (OSError, ValueError):
        return False
    return isinstance(doc, dict) and "states" in doc


def load_file_model(path: str, option: str = "--model", alternatives=(), stored: bool = False):
    """The :class:`~semidae.core.models.model_builder.FileModel` of a file; CliError naming the line.
    ``stored``: from the model cache when the file's text was built before (no SymPy)."""
    from semidae.core.models.model_builder import load_model
    from semidae.core.models.model_file import ModelFileError

    if not Path(path).is_file():
        raise CliError(f"{option}: no such file {path}")
    try:
        return load_model(path, alternatives=alternatives, stored=stored)
    except ModelFileError as exc:
        raise CliError(f"{option} {exc}") from None


def read_model_recording(fm, path: str, option: str, require_controls: bool = True):
    """A recording validated against the model's own columns and units."""
    from semidae.core.data.recordings import RecordingError, model_schema, read_recording

    p = Path(path)
    if not p.is_file():
        raise CliError(f"{option}: no such file {path}")
    try:
        return read_recording(p, name=p.stem, require_alpha=require_controls, schema=model_schema(fm.model, fm.sigma))
    except RecordingError as exc:
        raise CliError(f"{option} {path}: {exc}") from None


# ---------------------------------------------------------------------------- model check / show
def _variables_table(fm) -> list[str]:
    import numpy as np  # here, not at import: `semidae --help` loads no numerics

    states, algebraic, controls = fm.model.variables
    lines = []
    for kind, vs in (("state", states), ("algebraic", algebraic), ("control", controls),
                     ("output", fm.model.output_variables)):
        for v in vs:
            rng = "" if not np.isfinite(v.low) else f"  range [{v.low * v.scale:g}, {v.high * v.scale:g}]"
            sigma = f"  sigma {fm.sigma[v.column]:g}" if v.column in fm.sigma else ""
            lines.append(f"  {kind:10s} {v.name:16s} [{v.unit}]  column {v.column}{rng}{sigma}"
                         + (f"  ({v.description})" if v.description else ""))
    for c in fm.model.constants:
        lines.append(f"  {'constant':10s} {c.name:16s} [{c.unit}]  = {c.value:.10g}" + (f"  ({c.description})" if c.description else ""))
    for s in fm.model.slots:
        ins = ", ".join(f"{n} in [{lo:g}, {hi:g}]" for n, (lo, hi) in zip(s.input_names, s.input_ranges))
        lines.append(f"  {'slot':10s} {s.name:16s} [{s.unit}]  {fm.model.modules[s.name].describe()} of {ins}")
    return lines


def _equations(fm) -> list[str]:
    import sympy as sp

    m = fm.model
    lines = [f"  d{v.name}/dt = {sp.sstr(e)}" for (v, _), e in zip(m.states, m.rhs)]
    if m.constraint is not None:
        lines += [f"  0 = {sp.sstr(g)}   (index-2 constraint)" for g in m.constraint]
    for G in m.algebraic_equations or ():
        lines.append(f"  0 = {sp.sstr(G)}")
    lines += [f"  {v.name} = {sp.sstr(e)}   (output)" for v, e in m.outputs]
    for s in m.slots:
        lines.append(f"  {sp.sstr(s.symbol)} = {s.name}({', '.join(sp.sstr(e) for e in s.inputs)})   (module in slot)")
    return lines


def model_report(fm, u0: np.ndarray | None = None) -> tuple[list[str], list[str]]:
    """(report lines, problems) of ``semidae model check``: index, consistency at t0, kernels."""
    import numpy as np  # here, not at import: `semidae --help` loads no numerics

    from semidae.core.flayer import native
    from semidae.core.numerics.dae import SemidaeError

    m, setup = fm.model, fm.setup
    lines, problems = [], []
    controls = m.variables[2]
    if u0 is None:
        u0 = np.array([0.5 * (v.low + v.high) if np.isfinite(v.low) and np.isfinite(v.high) else 0.0 for v in controls])
    t0 = np.array([setup.t0_s])
    y0, u = setup.y0[None], np.asarray(u0, dtype=float).reshape(1, -1)
    if m.n_z == 0:
        lines.append(f"index: ODE ({m.n_y} states, no algebraic variables)")
    else:
        kind = "index 2 (constraints; reduction 0 = k g' + g)" if m.constraint is not None else "index 1"
        lines.append(f"index: {kind}; integrated in form {setup.form!r}")
    z0 = np.zeros((1, m.n_z))
    try:
        z0 = m.solve_algebraic(t0, y0, u, setup.z0_guess[None] if m.n_z else None, step=0)
        if m.n_z:
            ev = m.evaluate(t0, y0, z0, u, jacobian=True)
            cond = float(np.linalg.cond(ev.G_z[0]))
            lines.append(f"consistent algebraic variables at t0 = {setup.t0_s:g} s: " + ", ".join(
                f"{v.name} = {z0[0, k] * v.scale:.10g} {v.unit}" for k, v in enumerate(m.variables[1]))
                + f" (condition number of dG/dz {cond:.3g})")
            if not np.isfinite(cond) or cond > 1e12:
                problems.append("dG/dz is singular at the initial state: the DAE is not of the declared index there")
            for k, v in enumerate(m.variables[1]):
                if not v.low < z0[0, k] < v.high:  # the compiled solve refuses it: "another root"
                    problems.append(f"the consistent {v.name} = {z0[0, k] * v.scale:.10g} {v.unit} at the initial "
                                    f"state is outside its declared range [{v.low * v.scale:g}, {v.high * v.scale:g}]: "
                                    "simulations treat leaving the range as another root and stop")
    except (SemidaeError, np.linalg.LinAlgError) as exc:
        problems.append(f"no consistent algebraic variables at the initial state: {exc}")
    if m.constraint is not None:
        import sympy as sp

        g = sp.lambdify([m.time] + [s for _, s in m.states] + [c.symbol for c in m.constants], list(m.constraint))
        gv = np.array(g(setup.t0_s, *setup.y0, *m.constant_values), dtype=float)
        lines.append(f"constraint at the initial state: g = {np.array2string(gv, precision=3)}")
        scale = np.array([max(abs(v.typical), 1e-300) for v in m.variables[0]]).max()
        if np.any(np.abs(gv) > 1e-8 * max(1.0, scale)):
            problems.append(f"the initial state violates the constraint (g = {gv.tolist()}); "
                            "the reduction pulls it back at rate 1/k, not at once")
    ev = m.evaluate(t0, y0, z0, u)
    if not np.all(np.isfinite(ev.f)):
        problems.append(f"the right-hand side is not finite at the initial state: {ev.f[0].tolist()}")
    if m.outputs:
        h = m.evaluate_outputs(t0, y0, z0, u)[0]
        lines.append("outputs at the initial state: " + ", ".join(
            f"{v.column} = {h[k] * v.scale:.6g}" for k, v in enumerate(m.output_variables)))
    if native.available():
        lib = native.library(m, setup.form)
        lines.append("kernels: NumPy generated; compiled C loop " + ("built" if lib is not None else "not built"))
    else:
        lines.append("kernels: NumPy generated; no C compiler (the NumPy path is used)")
    return lines, problems


def cmd_model(args) -> int:
    fm = load_file_model(args.file, "FILE", args.alternative or ())
    m = fm.model
    print(f"{m.name}: {fm.spec.description}".rstrip(": "))
    print("variables:")
    print("\n".join(_variables_table(fm)))
    print("equations:")
    print("\n".join(_equations(fm)))
    if fm.spec.alternatives:
        print("alternatives (off unless --alternative NAME):")
        for a, spec in fm.spec.alternatives.items():
            print(f"  {a}{' (on)' if a in fm.alternatives else ''}: {spec.description}")
    if args.action == "show":
        return 0
    lines, problems = model_report(fm)
    print("\n".join(lines))
    if problems:
        raise CliError("model check found problems: " + "; ".join(problems))
    print("model check: ok")
    return 0


# ---------------------------------------------------------------------------- simulate / train with a model file
def simulate_file(args) -> int:
    import numpy as np  # here, not at import: `semidae --help` loads no numerics

    from semidae.core.data.recordings import model_schema, write_recording
    from semidae.core.flayer.simulate import simulate

    fm = load_file_model(args.model, alternatives=getattr(args, "alternative", None) or (), stored=True)
    source = args.controls or args.alpha
    if source is None:
        raise CliError("--controls: give a CSV with t and the model's control columns "
                       f"({', '.join(fm.control_columns) or 'none'})")
    rec = read_model_recording(fm, source, "--controls")
    controls = fm.model.variables[2]
    u = (np.stack([rec.columns[v.column] / v.scale for v in controls], axis=1) if controls
         else np.zeros((len(rec.t_s), 0)))
    tr = simulate(fm.model, u[None], fm.setup.y0, t0=float(rec.t_s[0]), h=float(rec.dt_s),
                  stages=args.stages or fm.setup.stages, form=args.reduction or fm.setup.form,
                  z0_guess=fm.setup.z0_guess[None] if fm.model.n_z else None)
    cols = tr.columns(0)
    write_recording(args.out, cols.pop("t"), cols, precision=15, schema=model_schema(fm.model, fm.sigma, bounds=False))
    print(f"wrote {len(rec.t_s)} samples of {', '.join(cols)} to {args.out}")
    for f in tr.extrapolation:
        print(f"warning: extrapolation: {f['slot']}({f['input']}) leaves the range its training visited "
              f"[{f['visited_low']:.6g}, {f['visited_high']:.6g}] at t = {f['first_time_s']:g} s "
              f"(up to {f['worst_value']:.6g})")
    ranges = model_schema(fm.model).channels
    for c, values in cols.items():
        info = ranges[c]
        low = info.lower if info.lower is not None else -np.inf
        high = info.upper if info.upper is not None else np.inf
        outside = np.flatnonzero((values < low) | (values > high))
        if outside.size:
            print(f"warning: {c} leaves its declared range [{low:g}, {high:g}] at {outside.size} sample(s), "
                  f"first at t = {tr.t_s[outside[0]]:g} s ({values[outside[0]]:.6g})")
    return 0


def train_file(args) -> int:
    from semidae.core.interfaces.cli_train import ProgressBar
    from semidae.core.learning.training_run import train_model_file

    fm = load_file_model(args.model, alternatives=args.alternative or (), stored=True)
    recs = [read_model_recording(fm, p, "REC.csv") for p in args.recordings]
    vals = [read_model_recording(fm, p, "--val") for p in (args.val or [])]
    tests = [read_model_recording(fm, p, "--test") for p in (args.test or [])]
    observe = args.observe or fm.output_columns
    for r in recs + vals + tests:
        missing = [c for c in observe if c not in r.columns]
        if missing:
            raise CliError(f"{r.name}.csv does not record {missing} (--observe); it has {r.channels}")
    res = train_model_file(fm, recs, vals, out_dir=args.out, test=tests, modules=args.module or (), constants=args.constants or (),
                           observe=observe, max_iterations=args.max_iterations, ridge=args.ridge,
                           restarts=args.restarts, seed=args.seed, optimizer=args.optimizer, robust=args.robust,
                           progress=ProgressBar("train", args.verbose))
    for name in ("train", "validation", "test"):
        errs = res["metrics"].get(name)
        if errs:
            print(f"{name}: " + ", ".join(f"{c} RMSE {e['rmse']:.4g}" for c, e in errs.items()))
    for c, v in res["constants"].items():
        print(f"  {c} = {v:.8g}")
    for c, b in res.get("clamped_constants", {}).items():
        print(f"  {c} stopped at its {b['side']} bound {b['bound']:.8g}: the data want it further")
    for slot, inputs in res.get("visited_ranges", {}).items():
        print(f"  {slot}: training visited " + ", ".join(f"{i} in [{lo:.6g}, {hi:.6g}]" for i, (lo, hi) in inputs.items()))
    for f in res.get("extrapolation", []):
        print(f"warning: extrapolation on {f['recording']}: {f['slot']}({f['input']}) leaves the visited range "
              f"[{f['visited_low']:.6g}, {f['visited_high']:.6g}] from t = {f['first_time_s']:g} s "
              f"(up to {f['worst_value']:.6g})")
    print(f"wrote {Path(args.out) / 'model.json'}, history.json and results.json ({res['status']})")
    return 0


def synth_file(args) -> int:
    """A recording of a model file's truth: its controls, every channel with a declared σ plus
    Gaussian noise of σ × ``--noise``; the truth may carry concealed alternatives and constants."""
    import numpy as np  # here, not at import: `semidae --help` loads no numerics

    from semidae.core.data.recordings import model_schema, write_recording
    from semidae.core.flayer.simulate import simulate
    from semidae.core.models.model_file import unit_scale

    truth = load_file_model(args.model, alternatives=args.alternative or ())
    for item in args.set or []:
        name, sep, value = item.partition("=")
        const = {c.name: c for c in truth.model.constants}.get(name.strip())
        if not sep or const is None:
            raise CliError(f"--set {item!r}: write CONSTANT=VALUE with a constant of the model "
                           f"({', '.join(c.name for c in truth.model.constants)})")
        try:
            truth.model.set_constant(const.name, float(value) / unit_scale(const.unit))
        except ValueError:
            raise CliError(f"--set {item!r}: {value!r} is not a number") from None
    if args.controls is None:
        raise CliError(f"--controls: give a CSV with t and the model's controls ({', '.join(truth.control_columns)})")
    rec = read_model_recording(truth, args.controls, "--controls")
    controls = truth.model.variables[2]
    u = np.stack([rec.columns[v.column] / v.scale for v in controls], axis=1) if controls else np.zeros((len(rec.t_s), 0))
    tr = simulate(truth.model, u[None], truth.setup.y0, t0=float(rec.t_s[0]), h=float(rec.dt_s),
                  stages=truth.setup.stages, form=truth.setup.form,
                  z0_guess=truth.setup.z0_guess[None] if truth.model.n_z else None)
    cols = tr.columns(0)
    rng = np.random.default_rng(args.seed)
    out = {v.column: rec.columns[v.column] for v in controls}
    for c, sigma in truth.sigma.items():
        out[c] = cols[c] + rng.normal(0.0, sigma * args.noise, len(rec.t_s))
    if getattr(args, "drop_fraction", 0.0) or getattr(args, "slow", None):
        from semidae.core.data.synth import EffectError, lose_samples, parse_slow

        try:  # lost frames and slow sensors, as for the vehicle (controls stay complete)
            out = lose_samples(out, list(truth.sigma), args.drop_fraction, parse_slow(args.slow), args.seed + 20011)
        except EffectError as exc:
            raise CliError(f"--{'slow' if str(exc).startswith('slow') else 'drop-fraction'}: {exc}") from None
    schema = model_schema(truth.model, truth.sigma, bounds=False)
    write_recording(args.out, rec.t_s, out, precision=None, schema=schema)
    if args.truth_out:
        write_recording(args.truth_out, cols.pop("t"), cols, precision=None, schema=schema)
    print(f"wrote {len(rec.t_s)} rows ({', '.join(out)}) of {truth.model.name} with "
          f"[{', '.join([*truth.alternatives, *(args.set or [])]) or 'no concealed changes'}], noise {args.noise:g} x sigma, "
          f"seed {args.seed} to {args.out}")
    return 0


# ---------------------------------------------------------------------------- convert
def cmd_convert(args) -> int:
    """Columns of a foreign CSV (one record per column pair, no time column) to a recording."""
    import numpy as np  # here, not at import: `semidae --help` loads no numerics

    from semidae.core.data.recordings import RecordingError, model_schema, write_recording
    from semidae.core.data.columns import read_columns

    fm = load_file_model(args.model)
    mapping = {}
    for item in args.column:
        if "=" not in item:
            raise CliError(f"--column {item!r}: write MODEL_COLUMN=SOURCE_COLUMN (e.g. u_V=uEst)")
        ours, theirs = item.split("=", 1)
        mapping[ours.strip()] = theirs.strip()
    try:
        data = read_columns(args.input, list(mapping.values()))
    except ValueError as exc:
        raise CliError(f"{args.input}: {exc}") from None
    n = len(next(iter(data.values())))
    t = args.t0 + args.dt * np.arange(n)
    try:
        write_recording(args.out, t, {ours: data[theirs] for ours, theirs in mapping.items()},
                        precision=None, schema=model_schema(fm.model, fm.sigma))
    except RecordingError as exc:
        raise CliError(f"{args.out}: {exc}") from None
    print(f"wrote {n} rows of {', '.join(mapping)} to {args.out}")
    return 0


def register(sub, summary: bool = False) -> None:
    """Add ``model`` and ``convert`` (their options cost nothing to build: ``summary`` changes nothing)."""
    s = sub.add_parser("model", help="check or show a model file (docs/model-file.md)",
                       description="check: parse the model file, list its variables with units and columns, print "
                                   "the equations, check the initial state's consistency, name the index and build "
                                   "the kernels (exit 2 naming the problem). show: the variables and equations.")
    s.add_argument("action", choices=["check", "show"])
    s.add_argument("file", metavar="FILE", help="model file (.toml or .json)")
    s.add_argument("--alternative", action="append", metavar="NAME", help="switch on a named alternative")
    s.set_defaults(func=cmd_model)

    s = sub.add_parser("convert", help="columns of a foreign CSV into a recording of a model file",
                       description="Read named columns of a CSV without a time column (such as the Cascaded Tanks "
                                   "benchmark's uEst, yEst, ...; trailing empty cells are ignored) and write a "
                                   "recording with t = T0 + DT*k and the model's columns, validated against the model.")
    s.add_argument("input", metavar="IN.csv")
    s.add_argument("--model", required=True, metavar="FILE", help="the model file whose columns are written")
    s.add_argument("--column", action="append", required=True, metavar="OURS=THEIRS",
                   help="a model column and the source column it comes from, e.g. u_V=uEst (repeat)")
    s.add_argument("--dt", type=_positive_float("--dt"), required=True, help="sampling period, s")
    s.add_argument("--t0", type=float, default=0.0, help="time of the first row, s (default 0)")
    s.add_argument("--out", required=True, metavar="OUT.csv")
    s.set_defaults(func=cmd_convert)
