"""Train a neural module of a described model on recordings: what ``semidae train`` and the
``train`` job run. Writes ``model.json`` (loadable by ``semidae simulate --model``) and
``history.json`` (one row per Levenberg–Marquardt iteration)."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import TYPE_CHECKING, Sequence

import numpy as np

from semidae.core.common.progress import Progress
from semidae.core.common.files import write_json
from semidae.core.flayer import native
from semidae.core.models.description_data import default_document, trained_document, write_document
from semidae.core.modules.laws import CorrectedLaw, NeuralModule, SlotModule
from semidae.core.modules.mlp import MLP
from semidae.core.data.runs import simulate_model
from semidae.core.learning.train import Objective, recorded_from, train, transfer

if TYPE_CHECKING:
    from semidae.core.models.description import ModelDescription


def neural_module(kind: str, hidden: int, base: SlotModule, low: float, high: float, seed: int = 0) -> SlotModule:
    """A module for a one-input slot.

    ``kind`` "mlp": a 1–hidden–1 tanh MLP pretrained on ``base`` (the paper's way: the module
    starts as the nominal law). "correction": ``base`` plus a 1–hidden–1 correction whose output
    layer starts at zero, so the model starts exactly at the nominal law. "rbf": ``base`` plus an
    RBF-network correction with ``hidden`` Gaussian units (weights start at zero; train it with
    :func:`module_penalty` as the smoothness penalty).
    """
    if kind == "rbf":
        from semidae.core.modules.rbf import RBFNetwork

        # fade=None: no window beyond the visited range, so the paper's experiment keeps its figures
        return CorrectedLaw(base, NeuralModule(RBFNetwork(hidden, low, high, output_scale=0.01)), fade=None)
    if kind == "mlp":
        mlp = MLP(1, (hidden,), input_low=[low], input_high=[high], seed=seed)
        mlp.pretrain(lambda x: base.value(x), restarts=2, seed=seed)
        return NeuralModule(mlp)
    if kind == "correction":
        mlp = MLP(1, (hidden,), input_low=[low], input_high=[high], seed=seed, output_scale=0.01)
        params = mlp.get_params()
        params[-1 - hidden:] = 0.0  # output weights and bias: the correction starts at zero
        mlp.set_params(params)
        return CorrectedLaw(base, NeuralModule(mlp), fade=None)
    raise ValueError(f"module kind must be 'mlp', 'correction' or 'rbf', not {kind!r}")


def module_penalty(module: SlotModule) -> np.ndarray | None:
    """The roughness penalty matrix of an RBF correction (None for other modules: plain ridge)."""
    net = getattr(getattr(module, "correction", None), "mlp", None)
    return net.smoothness_matrix() if hasattr(net, "smoothness_matrix") else None


def train_from_recordings(
    desc: ModelDescription | None,
    recordings: list,
    validation: list,
    *,
    out_dir: str | os.PathLike,
    module: str = "lift_coefficient",
    module_kind: str = "mlp",
    hidden: int = 5,
    observe: list[str] = ("A_deg",),
    max_iterations: int = 30,
    seed: int = 0,
    ridge: float = 0.0,
    restarts: int = 0,
    optimizer: str = "lm",
    robust: str = "none",
    progress: Progress | None = None,
) -> dict:
    """Train; returns the job result (history, metrics, plots, files). ``desc`` None: the paper's model
    (:func:`~semidae.core.models.reentry.paper_model`, no pydantic). ``robust``: see
    :func:`semidae.core.learning.train.train` (``huber``: IRLS, the outliers listed in the result)."""
    say = progress or (lambda f, m, e=None: None)
    if desc is None:  # the paper's model, from the model cache: no description to validate (no pydantic)
        from semidae.core.models.reentry import paper_model

        model, setup = paper_model()
    else:
        from semidae.core.models.description import build_model

        model, setup = build_model(desc)
    native.prepare(model, setup.form)  # a first run compiles the loop while the module is pretrained
    slot = model.slot(module)
    (low, high), = slot.input_ranges
    say(0.02, f"pretraining the {module} module on the current law", None)
    base = model.modules[module]
    if isinstance(base, CorrectedLaw):
        base = base.base
    model.modules[module] = neural_module(module_kind, hidden, base, low, high, seed)
    sel = model.select(modules=[module])
    train_recs = [recorded_from(r, observe) for r in recordings]
    val_recs = [recorded_from(r, observe) for r in validation]
    obj = Objective(model, setup, sel, train_recs, ridge=ridge, penalty=module_penalty(model.modules[module]))
    val = Objective(model, setup, sel, val_recs) if val_recs else None

    def on_row(fraction: float, message: str, row: dict | None = None) -> None:
        say(0.05 + 0.9 * fraction, message, {"type": "loss", "iteration": row["iteration"], "train": row["train_rmse"],
                                             "validation": row.get("validation_rmse")})

    def fresh_start(k: int) -> np.ndarray:
        """Restart k: the same module kind initialised (and pretrained) from seed + k."""
        return np.concatenate([neural_module(module_kind, hidden, base, low, high, seed + k).get_params(),
                               obj.initial_theta()[obj.n_model:]])

    res = train(obj, validation=val, max_iterations=max_iterations, progress=on_row, restarts=restarts,
                initializer=fresh_start, optimizer=optimizer, robust=robust)
    model.set_parameter_vector(sel, res.theta)
    base = default_document() if desc is None else desc.model_dump(mode="json")
    trained = trained_document(model, setup, name=f"{base['name']}-trained", base=base,
                               description=f"{base['name']} with {module} trained on {len(recordings)} recording(s)")
    if desc is not None:  # a user's description: the written document is validated as before
        from semidae.core.models.description import parse_description

        trained = parse_description(trained).model_dump(mode="json")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_document(trained, out / "model.json")
    history = [{"iteration": r["iteration"], "train_rmse_deg": r["train_rmse"],
                "validation_rmse_deg": r.get("validation_rmse"), "seconds": r["seconds"]} for r in res.history]
    write_json(out / "history.json", history)
    files = ["model.json", "history.json"]
    robust_info = _robust_summary(res, obj)
    if robust == "huber":
        write_json(out / "outliers.json", robust_info)
        files.append("outliers.json")

    def metrics(errors: dict | None) -> dict | None:
        if errors is None:
            return None
        return {c: {"mse": e["mse"], "rmse": e["rmse"], "rms_noise_units": e["rms_noise_units"]} for c, e in errors.items()}

    # the paper's Fig. 2 on the first training recording: alpha, recorded vs model, beta, |error|
    first = train_recs[0]
    sim = simulate_model(model, setup, np.degrees(first.alpha_rad), t0_s=first.t0_s, dt_s=first.dt_s).columns[0]
    channel = observe[0]
    plots = {"t": sim["t"].tolist(), "alpha_deg": sim["alpha_deg"].tolist(), "beta_deg": sim["beta_deg"].tolist(),
             # missing samples are NaN here and null in JSON: plotted as gaps
             f"{channel}_recorded": first.observed[channel].tolist(), f"{channel}_model": sim[channel].tolist(),
             "error_deg": np.abs(sim[channel] - first.observed[channel]).tolist()}
    if channel == "A_deg":
        plots["A_recorded_deg"], plots["A_model_deg"] = plots["A_deg_recorded"], plots["A_deg_model"]
    return {"history": history, "metrics": {"train": metrics(res.train_errors), "validation": metrics(res.validation_errors)},
            "files": files, "plots": plots, "seconds": res.seconds,
            "module": {"slot": module, "kind": module_kind, "hidden": hidden, "parameters": int(sel.size)},
            "status": res.status, "restarts": res.restarts, "best_restart": res.best_restart, "optimizer": optimizer,
            "jacobians": int(obj.stats["jacobians"]), **robust_info}


def _robust_summary(res, obj: Objective) -> dict:
    """The training report's robust-loss entries: the loss, IRLS rounds, samples per channel, outliers."""
    samples = {c: sum(r.n_present(c) for r in obj.recordings if c in r.observed) for c in obj.channels}
    out = {"robust": res.robust, "samples": samples}
    if res.robust == "huber":
        from semidae.core.learning.robust import HUBER_K, OUTLIER_Z

        out.update(robust_rounds=res.robust_rounds, huber_k=HUBER_K, outlier_threshold_z=OUTLIER_Z,
                   n_outliers=len(res.outliers), outliers=res.outliers[:500])
    return out


def _block_penalty(model, selection) -> np.ndarray | None:
    """R of the penalty over the whole selection: each RBF module's roughness (second
    differences), each other module's identity (ridge), constants unpenalised; None without modules."""
    blocks = []
    for kind, name, sl in selection.slices():
        if kind != "module":
            continue
        mod = model.modules[name]
        net = getattr(mod, "mlp", None) or getattr(getattr(mod, "correction", None), "mlp", None)
        D = net.smoothness_matrix() if hasattr(net, "smoothness_matrix") else np.eye(sl.stop - sl.start)
        block = np.zeros((D.shape[0], selection.size))
        block[:, sl] = D
        blocks.append(block)
    return np.vstack(blocks) if blocks else None


def train_model_file(
    fm,
    recordings: list,
    validation: list,
    *,
    out_dir: str | os.PathLike,
    test: Sequence = (),
    modules: Sequence[str] = (),
    constants: Sequence[str] = (),
    observe: Sequence[str] = (),
    max_iterations: int = 30,
    ridge: float = 0.0,
    restarts: int = 0,
    seed: int = 0,
    optimizer: str = "lm",
    robust: str = "none",
    progress: Progress | None = None,
) -> dict:
    """Train neural modules in slots (and/or constants) of a model file's model on recordings.

    ``fm`` is a :class:`~semidae.core.models.model_builder.FileModel`; ``recordings`` and
    ``validation`` are :class:`~semidae.core.data.recordings.Recording` with the model's columns;
    ``validation`` stops training early, ``test`` recordings are only evaluated at the end (free
    run from the first training recording's fitted initial state: the benchmark protocol).
    The observed channels are weighted by the outputs' ``sigma``; the initial states the file
    marks ``estimate`` are fitted per training recording (with their priors), and the validation
    recordings start from the first training recording's fitted state (one rig, one start).
    Writes DIR/model.json (the model file with the trained weights, constants and initial state,
    JSON), DIR/history.json and DIR/results.json; returns the results.
    """
    from semidae.core.models.model_builder import network_for

    say = progress or (lambda f, m, e=None: None)
    model, setup = fm.model, fm.setup
    modules = list(modules)
    if not modules and not constants:
        raise ValueError("nothing to train: give --module SLOT and/or --constants NAME ...")
    for module in modules:
        if module not in model.modules:
            raise ValueError(f"--module {module!r} is not a neural slot of {model.name}; neural slots: "
                             f"{sorted(model.modules) or 'none'}")
    unknown = [c for c in constants if c not in {k.name for k in model.constants}]
    if unknown:
        raise ValueError(f"--constants {unknown}: not constants of {model.name}; constants: "
                         f"{[k.name for k in model.constants]}")
    sel = model.select(modules=modules, constants=list(constants))
    channels = [v.column for v in (*model.variables[0], *model.variables[1], *model.output_variables)]
    observe = list(observe) or [v.column for v in model.output_variables]
    unknown = [c for c in observe if c not in channels]
    if unknown:
        raise ValueError(f"--observe {unknown}: not a channel of {model.name}; channels: {channels}")
    no_sigma = [c for c in observe if c not in fm.sigma]
    if no_sigma:
        raise ValueError(f"--observe {no_sigma}: declare the sensor noise ('sigma') of these outputs in the model file")
    sigma = {c: fm.sigma[c] for c in observe}
    train_recs = [recorded_from(r, observe, model) for r in recordings]
    val_recs = [recorded_from(r, observe, model) for r in validation]
    penalty = _block_penalty(model, sel) if ridge > 0 else None
    obj = Objective(model, setup, sel, train_recs, sigma=sigma, initial_states=fm.estimated,
                    initial_prior_sigma=fm.prior_sigma, ridge=ridge, penalty=penalty)
    val = Objective(model, setup, sel, val_recs, sigma=sigma, initial_state_of=obj) if val_recs else None

    def on_row(fraction: float, message: str, row: dict | None = None) -> None:
        say(0.05 + 0.9 * fraction, message, {"type": "loss", "iteration": row["iteration"], "train": row["train_rmse"],
                                             "validation": row.get("validation_rmse")})

    start = obj.initial_theta()

    def fresh_start(k: int) -> np.ndarray:
        """Restart k: the modules' networks initialised from seed + k (an RBF starts at zero again)."""
        theta = start.copy()
        for kind, name, sl in sel.slices():
            if kind == "module":
                slot = fm.spec.slots[name]
                net = network_for(slot.neural.model_copy(update={"seed": seed + k, "weights": None}),
                                  [tuple(i.range) for i in slot.inputs.values()], slot.law is not None)
                theta[sl] = net.get_params()
        return theta

    say(0.02, f"training {', '.join(sel.names()[:1] + list(constants))} of {model.name}", None)
    res = train(obj, validation=val, max_iterations=max_iterations, progress=on_row, restarts=restarts,
                initializer=fresh_start if modules else None, optimizer=optimizer, robust=robust)
    test_errors = None
    if test:
        test_obj = Objective(model, setup, sel, [recorded_from(r, observe, model) for r in test], sigma=sigma,
                             initial_state_of=obj)
        test_errors = test_obj.errors(transfer(obj, test_obj, res.theta))
    y0s, _ = obj.use(res.theta)
    doc = trained_model_file(fm, y0s[0])
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "model.json", doc)
    history = [{"iteration": r["iteration"], "train_rmse": r["train_rmse"], "validation_rmse": r.get("validation_rmse"),
                "seconds": r["seconds"]} for r in res.history]
    write_json(out / "history.json", history)
    states = model.variables[0]
    result = {
        "model": model.name, "modules": modules, "constants": {c: model.constant(c) for c in constants},
        "observe": observe, "status": res.status, "seconds": res.seconds, "optimizer": optimizer,
        "jacobians": int(obj.stats["jacobians"]),
        "metrics": {"train": res.train_errors, "validation": res.validation_errors, "test": test_errors},
        "initial_states": {r.name: {states[i].column: float(y0s[b, i] * states[i].scale) for i in fm.estimated}
                           for b, r in enumerate(train_recs)},
        "parameters": int(sel.size), "restarts": res.restarts, "best_restart": res.best_restart,
        "visited_ranges": res.visited_ranges, "extrapolation": res.extrapolation,
        "clamped_constants": at_bounds(model, constants),
        "files": ["model.json", "history.json", "results.json"], **_robust_summary(res, obj)}
    write_json(out / "results.json", result)
    return result


def at_bounds(model, names: Sequence[str]) -> dict:
    """Fitted constants that ended at a declared bound (within the optimizer's margin of 1e-5
    relative): name -> {side, bound (SI)}; the fit wanted to go further."""
    out = {}
    for c in model.constants:
        if c.name not in names:
            continue
        v = model.constant(c.name)
        for side, b in (("lower", c.low), ("upper", c.high)):
            if np.isfinite(b) and abs(v - b) <= 1e-5 * max(abs(b), abs(v), 1e-9):
                out[c.name] = {"side": side, "bound": float(b)}
    return out


def trained_model_file(fm, y0: np.ndarray) -> dict:
    """The model file (as a JSON document) of ``fm`` as it is now: network weights in the
    neural slots, the constants' current values and ``y0`` (SI) as the initial state."""
    from semidae.core.models.model_edit import apply_alternative  # SymPy: model files only

    model = fm.model
    spec = fm.spec
    for a in fm.alternatives:  # switched-on alternatives become part of the trained model
        spec = apply_alternative(spec, a)
    doc = spec.model_dump(mode="json", exclude_none=True)
    for name, mod in model.modules.items():
        doc["slots"][name]["neural"]["weights"] = [float(w) for w in mod.get_params()]
        if getattr(mod, "visited", None) is not None:  # what the training saw: flags and the fade use it
            doc["slots"][name]["neural"]["visited"] = mod.visited.to_dict()
    for c in model.constants:
        scale = 180.0 / np.pi if c.unit == "deg" else 1.0
        spec = doc["constants"][c.name]
        value = float(model.constant(c.name) * scale)
        if spec.get("bounds") is not None:  # the written file must validate: never outside its bounds
            value = min(max(value, spec["bounds"][0]), spec["bounds"][1])
        spec["value"] = value
    for v, value in zip(model.variables[0], y0):
        init = doc["initial_state"][v.name]
        if isinstance(init, dict):
            init["value"] = float(value * v.scale)
        else:
            doc["initial_state"][v.name] = float(value * v.scale)
    return doc
