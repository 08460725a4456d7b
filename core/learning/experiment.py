"""The paper's experiment (its section 3, docs/vehicle.md "The paper's experiment"), end to end.

A failure changes the lift law (C_L + τ sin 80α); recordings of the azimuth A are made with the
failure law from random α steps; the semi-empirical model — the reentry DAE with a neural C_L
module pretrained on the nominal law — is retrained through the dynamics (RTRL + LM) on the
training recordings, stopped on the validation recordings and scored on unseen test recordings.

Arms reported side by side on the same test recordings:

- ``paper``: the paper's published errors (read as RMSE of A in degrees, docs/vehicle.md);
- ``semi_empirical_5``: the paper's protocol — 1–5–1 tanh C_L module, 3 training sequences;
- ``semi_empirical_best``: the module the tool chooses by validation among candidates
  (nominal + RBF-network corrections of several sizes and smoothness weights; an MLP
  correction), trained on a larger training set (``train_sequences_best``) — the data the
  paper's group would record more of. An RBF network is linear in its weights, so training
  through the dynamics is a nearly linear least-squares problem that LM solves in a few
  iterations, where the MLP's parametrisation is ill-conditioned (singular values of the
  RTRL Jacobian spread over 20 decades) and LM crawls;
- ``semi_empirical_shape_paper_data``: the chosen module shape on the paper's 3 sequences, to
  separate the effect of the module from the effect of more data;
- ``nominal``: the untrained nominal model;
- ``narx``: a black-box NARX model (semidae.core.learning.narx) trained on the same data, run free.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from semidae.core.common.progress import Progress
from semidae.core.numerics.dae import DEG
from semidae.core.models.description import build_model, default_description, describe_model
from semidae.core.modules.laws import ExpressionLaw
from semidae.core.data.runs import simulate_model
from semidae.core.data.signals import random_steps
from semidae.core.learning.train import Objective, Recorded, train
from semidae.core.learning.training_run import module_penalty, neural_module

#: The paper's reported errors (training / validation / test), read as RMSE(A) in degrees.
PAPER_RMSE_DEG = {"train": 0.0018368, "validation": 0.0021458, "test": 0.0025168}
ALPHA_RANGE = (38 * DEG, 65 * DEG)


@dataclass
class ExperimentConfig:
    """Sizes and seeds. ``quick`` shrinks everything for tests and demos."""

    steps: int = 400
    train_sequences: int = 3
    validation_sequences: int = 2
    test_sequences: int = 3
    train_sequences_best: int = 12
    hidden_paper: int = 5
    candidates: tuple = (("rbf", 40, 1.0), ("rbf", 60, 0.01), ("rbf", 60, 1.0), ("correction", 20, 0.0))
    max_iterations: int = 30
    patience: int = 6
    noise_A_deg: float = 0.0
    seed: int = 0
    quick: bool = False

    @classmethod
    def quick_config(cls, seed: int = 0) -> "ExperimentConfig":
        return cls(steps=120, train_sequences=2, validation_sequences=1, test_sequences=1, train_sequences_best=3,
                   candidates=(("rbf", 30, 1.0), ("correction", 5, 0.0)), max_iterations=4, patience=2, seed=seed,
                   quick=True)


@dataclass
class Arm:
    name: str
    description: str
    errors: dict = field(default_factory=dict)  # set -> {"mse_deg2", "rmse_deg"}
    history: list = field(default_factory=list)
    seconds: float = 0.0
    extra: dict = field(default_factory=dict)


def _sequences(seed_base: int, count: int, steps: int) -> list[np.ndarray]:
    return [random_steps(steps, seed=seed_base + k) for k in range(count)]


def make_recordings(alphas: list[np.ndarray], names: list[str], noise_A_deg: float = 0.0, seed: int = 0) -> list[Recorded]:
    """A recorded from the failure-law model (noise-free unless ``noise_A_deg``)."""
    truth, setup = build_model(default_description())
    truth.modules["lift_coefficient"] = ExpressionLaw("lift_failure")
    res = simulate_model(truth, setup, np.stack(alphas))
    rng = np.random.default_rng(seed)
    out = []
    for b, (a, name) in enumerate(zip(alphas, names)):
        A = res.columns[b]["A_deg"] + (rng.normal(0, noise_A_deg, len(a)) if noise_A_deg > 0 else 0.0)
        out.append(Recorded(name, setup.t0_s, setup.dt_s, a * DEG, {"A_deg": A}))
    return out


def lift_module(kind: str, hidden: int, seed: int = 0):
    """A C_L module (see :func:`semidae.core.learning.training_run.neural_module`) around the nominal law."""
    return neural_module(kind, hidden, ExpressionLaw("lift_nominal"), *ALPHA_RANGE, seed=seed)


def _module_description(kind: str, hidden: int, ridge: float) -> str:
    return {"mlp": f"1–{hidden}–1 tanh C_L module",
            "correction": f"nominal C_L + 1–{hidden}–1 tanh MLP correction",
            "rbf": f"nominal C_L + {hidden}-unit RBF-network correction (smoothness weight {ridge:g})"}[kind]


def _errors(obj: Objective, theta: np.ndarray) -> dict:
    e = obj.errors(theta)["A_deg"]
    return {"mse_deg2": e["mse"], "rmse_deg": e["rmse"]}


def train_arm(name: str, kind: str, hidden: int, train_recs, val_recs, test_recs, cfg: ExperimentConfig,
              progress: Progress | None = None, ridge: float = 0.0):
    """Train one semi-empirical model; returns (Arm, model, setup)."""
    t_start = time.perf_counter()
    model, setup = build_model(default_description())
    model.modules["lift_coefficient"] = lift_module(kind, hidden, cfg.seed)
    sel = model.select(modules=["lift_coefficient"])
    obj = Objective(model, setup, sel, train_recs, ridge=ridge,
                    penalty=module_penalty(model.modules["lift_coefficient"]))
    val = Objective(model, setup, sel, val_recs)
    tst = Objective(model, setup, sel, test_recs)

    def report(fraction: float, message: str, row: dict | None = None) -> None:
        if progress is not None:
            progress(fraction, f"training {name}: {message}", {**row, "arm": name})

    res = train(obj, validation=val, max_iterations=cfg.max_iterations, patience=cfg.patience, progress=report)
    arm = Arm(name, f"{_module_description(kind, hidden, ridge)}, {len(train_recs)} training sequences",
              {"train": _errors(obj, res.theta), "validation": _errors(val, res.theta), "test": _errors(tst, res.theta)},
              [{"iteration": r["iteration"], "train_rmse_deg": r["train_rmse"], "validation_rmse_deg": r.get("validation_rmse")}
               for r in res.history], time.perf_counter() - t_start,
              {"module": kind, "hidden": hidden, "ridge": ridge, "parameters": int(sel.size), "lm_status": res.status,
               "objective_stats": dict(obj.stats),
               # the last LM iterate, before validation-based stopping chose the kept parameters:
               # shows whether training fitted the training data but generalised worse
               "final_iterate": {"train": _errors(obj, res.last_theta), "validation": _errors(val, res.last_theta),
                                 "test": _errors(tst, res.last_theta), "iterations": len(res.history) - 1}})
    model.set_parameter_vector(sel, res.theta)
    return arm, model, setup


def lift_curve_error(model) -> dict:
    """Max and RMS error of the learned C_L against the failure law on a dense α grid."""
    a = np.linspace(*ALPHA_RANGE, 541)
    learned = model.modules["lift_coefficient"].value(a[:, None])
    truth = ExpressionLaw("lift_failure").value(a[:, None])
    return {"alpha_deg": (a / DEG).tolist(), "learned": learned.tolist(), "truth": truth.tolist(),
            "max_abs_error": float(np.max(np.abs(learned - truth))), "rms_error": float(np.sqrt(np.mean((learned - truth) ** 2)))}


def run_experiment(cfg: ExperimentConfig | None = None, progress: Progress | None = None) -> dict:
    """Run every arm; returns results (JSON-able) plus the best model and test plots."""
    cfg = cfg or ExperimentConfig()
    say = progress or (lambda f, m, e=None: None)
    t_start = time.perf_counter()
    s0 = 1000 * cfg.seed
    train_a = _sequences(s0 + 1, cfg.train_sequences_best, cfg.steps)
    val_a = _sequences(s0 + 101, cfg.validation_sequences, cfg.steps)
    test_a = _sequences(s0 + 201, cfg.test_sequences, cfg.steps)
    say(0.02, "recording the failure-law vehicle", None)
    train_all = make_recordings(train_a, [f"train{k + 1}" for k in range(len(train_a))], cfg.noise_A_deg, cfg.seed)
    val = make_recordings(val_a, [f"validation{k + 1}" for k in range(len(val_a))], cfg.noise_A_deg, cfg.seed + 1)
    test = make_recordings(test_a, [f"test{k + 1}" for k in range(len(test_a))], cfg.noise_A_deg, cfg.seed + 2)
    train_paper = train_all[: cfg.train_sequences]

    n_jobs = 3 + len(cfg.candidates)
    done = [0]

    def arm_progress(fraction: float, message: str, row: dict | None = None) -> None:
        say(min(0.97, 0.05 + 0.9 * (done[0] + fraction) / n_jobs), message,
            {"type": "loss", "arm": row["arm"], "iteration": row["iteration"], "train": row["train_rmse"],
             "validation": row.get("validation_rmse")})

    # nominal, untrained
    model0, setup0 = build_model(default_description())
    sel0 = model0.select(modules=[])
    nominal = Arm("nominal", "nominal C_L law, untrained", {
        k: _errors(Objective(model0, setup0, sel0, r), np.zeros(0))
        for k, r in (("train", train_paper), ("validation", val), ("test", test))})

    paper5, model5, setup5 = train_arm("semi_empirical_5", "mlp", cfg.hidden_paper, train_paper, val, test, cfg, arm_progress)
    done[0] += 1

    best = None
    candidates = []
    for kind, hidden, ridge in cfg.candidates:
        arm, model, setup = train_arm(f"{kind}_{hidden}_{ridge:g}", kind, hidden, train_all, val, test, cfg,
                                      arm_progress, ridge)
        done[0] += 1
        candidates.append(arm)
        if best is None or arm.errors["validation"]["rmse_deg"] < best[0].errors["validation"]["rmse_deg"]:
            best = (arm, model, setup)
    best_arm, best_model, best_setup = best
    kind, hidden, ridge = best_arm.extra["module"], best_arm.extra["hidden"], best_arm.extra["ridge"]
    shape_only, _, _ = train_arm("semi_empirical_shape_paper_data", kind, hidden, train_paper, val, test, cfg,
                                 arm_progress, ridge)
    chosen = Arm("semi_empirical_best", f"chosen by validation RMSE: {best_arm.description}",
                 best_arm.errors, best_arm.history, best_arm.seconds,
                 {**best_arm.extra, "chosen": best_arm.name,
                  "candidates": {a.name: {"validation_rmse_deg": a.errors["validation"]["rmse_deg"],
                                          "test_rmse_deg": a.errors["test"]["rmse_deg"],
                                          "description": a.description} for a in candidates}})

    say(0.97, "training the NARX baseline", None)
    narx = _narx_arm(train_all, val, test, cfg)

    # plots for the paper's Fig. 2: first test sequence, best model
    tst_obj = Objective(best_model, best_setup, best_model.select(modules=[]), test[:1])
    pred = tst_obj.predict(np.zeros(0))[0][0]["A_deg"]
    sim = simulate_model(best_model, best_setup, test[0].alpha_rad / DEG)
    t = sim.columns[0]["t"]
    plots = {"t": t.tolist(), "alpha_deg": (test[0].alpha_rad / DEG).tolist(),
             "A_recorded_deg": test[0].observed["A_deg"].tolist(), "A_model_deg": pred.tolist(),
             "beta_deg": sim.columns[0]["beta_deg"].tolist(),
             "error_deg": np.abs(pred - test[0].observed["A_deg"]).tolist(),
             "A_nominal_deg": Objective(model0, setup0, sel0, test[:1]).predict(np.zeros(0))[0][0]["A_deg"].tolist()}
    arms = {a.name: a for a in (nominal, paper5, chosen, shape_only, narx)}
    results = {
        "paper": {"train": {"rmse_deg": PAPER_RMSE_DEG["train"], "mse_deg2": PAPER_RMSE_DEG["train"] ** 2},
                  "validation": {"rmse_deg": PAPER_RMSE_DEG["validation"], "mse_deg2": PAPER_RMSE_DEG["validation"] ** 2},
                  "test": {"rmse_deg": PAPER_RMSE_DEG["test"], "mse_deg2": PAPER_RMSE_DEG["test"] ** 2},
                  "note": "published 'mean square deviations' read as RMSE(A) in degrees (docs/paper-experiment.md)"},
        **{name: {**a.errors, "description": a.description, "seconds": a.seconds, **a.extra} for name, a in arms.items()},
        "ratios": {"best_over_narx_test_rmse": chosen.errors["test"]["rmse_deg"] / narx.errors["test"]["rmse_deg"]
                   if narx.errors.get("test") else None,
                   "best_over_paper_test_rmse": chosen.errors["test"]["rmse_deg"] / PAPER_RMSE_DEG["test"]},
        "lift_curve": {"semi_empirical_5": lift_curve_error(model5), "semi_empirical_best": lift_curve_error(best_model)},
        "config": {k: v for k, v in cfg.__dict__.items()},
        "data": {"train_paper": [r.name for r in train_paper], "train_best": [r.name for r in train_all],
                 "validation": [r.name for r in val], "test": [r.name for r in test],
                 "signal": "random steps uniform in [38, 65] deg, holds 1-5 s, 0.2 s step, t0 = 419 s"},
        "history": {"semi_empirical_5": paper5.history, "semi_empirical_best": chosen.history},
        "plots": plots,
        "seconds": time.perf_counter() - t_start,
    }
    say(1.0, "done", None)
    return {"results": results, "best_model": describe_model(best_model, best_setup, name="semi_empirical_best",
                                                             description=chosen.description)}


def _narx_arm(train_recs, val_recs, test_recs, cfg: ExperimentConfig) -> Arm:
    t_start = time.perf_counter()
    try:
        from semidae.core.learning.narx import NARX, evaluate
    except ImportError as exc:  # the NARX module is optional only while it is being written
        return Arm("narx", f"unavailable: {exc}")

    def seqs(recs):
        return [(r.alpha_rad / DEG, r.observed["A_deg"]) for r in recs]

    model = NARX(seed=cfg.seed).fit(seqs(train_recs), validation=seqs(val_recs))
    errors = {k: evaluate(model, seqs(r)) for k, r in (("train", train_recs), ("validation", val_recs), ("test", test_recs))}
    return Arm("narx", f"black-box NARX ({model.describe() if hasattr(model, 'describe') else 'MLP'}), "
               f"trained on the same {len(train_recs)} sequences, evaluated as a free-run simulation",
               errors, [], time.perf_counter() - t_start)
