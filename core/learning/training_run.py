"""Train a neural module of a described model on recordings: what ``semidae train`` and the
``train`` job run. Writes ``model.json`` (loadable by ``semidae simulate --model``) and
``history.json`` (one row per Levenberg–Marquardt iteration)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from semidae.core.common.progress import Progress
from semidae.core.common.files import write_json
from semidae.core.models.description import ModelDescription, build_model, describe_model, save_description
from semidae.core.modules.laws import CorrectedLaw, NeuralModule, SlotModule
from semidae.core.modules.mlp import MLP
from semidae.core.data.runs import simulate_model
from semidae.core.learning.train import Objective, recorded_from, train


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
    desc: ModelDescription,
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
    progress: Progress | None = None,
) -> dict:
    """Train; returns the job result (history, metrics, plots, files)."""
    say = progress or (lambda f, m, e=None: None)
    model, setup = build_model(desc)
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
                initializer=fresh_start, optimizer=optimizer)
    model.set_parameter_vector(sel, res.theta)
    trained = describe_model(model, setup, name=f"{desc.name}-trained",
                             description=f"{desc.name} with {module} trained on {len(recordings)} recording(s)", base=desc)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    save_description(trained, out / "model.json")
    history = [{"iteration": r["iteration"], "train_rmse_deg": r["train_rmse"],
                "validation_rmse_deg": r.get("validation_rmse"), "seconds": r["seconds"]} for r in res.history]
    write_json(out / "history.json", history)

    def metrics(errors: dict | None) -> dict | None:
        if errors is None:
            return None
        return {c: {"mse": e["mse"], "rmse": e["rmse"], "rms_noise_units": e["rms_noise_units"]} for c, e in errors.items()}

    # the paper's Fig. 2 on the first training recording: alpha, recorded vs model, beta, |error|
    first = train_recs[0]
    sim = simulate_model(model, setup, np.degrees(first.alpha_rad), t0_s=first.t0_s, dt_s=first.dt_s).columns[0]
    channel = observe[0]
    plots = {"t": sim["t"].tolist(), "alpha_deg": sim["alpha_deg"].tolist(), "beta_deg": sim["beta_deg"].tolist(),
             f"{channel}_recorded": first.observed[channel].tolist(), f"{channel}_model": sim[channel].tolist(),
             "error_deg": np.abs(sim[channel] - first.observed[channel]).tolist()}
    if channel == "A_deg":
        plots["A_recorded_deg"], plots["A_model_deg"] = plots["A_deg_recorded"], plots["A_deg_model"]
    return {"history": history, "metrics": {"train": metrics(res.train_errors), "validation": metrics(res.validation_errors)},
            "files": ["model.json", "history.json"], "plots": plots, "seconds": res.seconds,
            "module": {"slot": module, "kind": module_kind, "hidden": hidden, "parameters": int(sel.size)},
            "status": res.status, "restarts": res.restarts, "best_restart": res.best_restart, "optimizer": optimizer}
