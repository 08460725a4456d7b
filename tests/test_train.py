"""Training through the dynamics: the Objective's Jacobian, recovery of C_L from A, save/load."""

import json

import numpy as np
import pytest

from semidae.core.numerics.dae import DEG
from semidae.core.models.description import build_model, describe_model, parse_description, save_description
from semidae.core.learning.experiment import ALPHA_RANGE, lift_module, make_recordings
from semidae.core.modules.laws import ExpressionLaw
from semidae.core.data.runs import simulate_model
from semidae.core.data.signals import random_steps
from semidae.core.learning.train import Objective, Recorded, train
from semidae.core.learning.training_run import module_penalty


@pytest.fixture(scope="module")
def data():
    alphas = [random_steps(200, seed=s) for s in (1, 2, 3, 4, 5, 6)]
    recs = make_recordings(alphas, [f"r{k}" for k in range(6)])
    return recs[:4], recs[4:5], recs[5:]


def test_evaluating_the_objective_leaves_the_model_as_it_was(data, built):
    """Residuals, Jacobians and errors at another θ, and a θ that cannot be simulated, change no
    parameter of the caller's model (bit for bit); ``use`` is the one way θ gets into it."""
    train_recs, _, _ = data
    model, setup = built.paper()
    model.modules["lift_coefficient"] = lift_module("mlp", 3)
    sel = model.select(modules=["lift_coefficient"], constants=["mass"])
    recs = [Recorded(r.name, r.t0_s, r.dt_s, r.alpha_rad[:21], {"A_deg": r.observed["A_deg"][:21]}) for r in train_recs[:2]]
    before = model.parameter_vector(sel).copy()
    obj = Objective(model, setup, sel, recs)
    th = obj.initial_theta() * 1.01
    obj.residuals(th, jacobian=True)
    obj.errors(th)
    assert np.array_equal(model.parameter_vector(sel), before)
    bad = th.copy()
    bad[-1] = -1.0  # a negative mass: the constraint cannot be met, the simulation raises
    with pytest.raises(Exception):
        obj.residuals(bad)
    assert np.array_equal(model.parameter_vector(sel), before)
    obj.use(th)
    assert np.array_equal(model.parameter_vector(sel), th)


def test_objective_jacobian_matches_finite_differences(data, built):
    train_recs, _, _ = data
    model, setup = built.paper()
    model.modules["lift_coefficient"] = lift_module("mlp", 3)
    sel = model.select(modules=["lift_coefficient"])
    recs = [Recorded(r.name, r.t0_s, r.dt_s, r.alpha_rad[:41], {"A_deg": r.observed["A_deg"][:41]}) for r in train_recs[:2]]
    obj = Objective(model, setup, sel, recs, initial_states=(5,), offsets=("A_deg",))
    th = obj.initial_theta()
    th[-1] = 1e-3
    r, J = obj.residuals(th, jacobian=True)
    for j in range(obj.n_params):
        step = 1e-4 * max(1.0, abs(th[j]))
        e = np.zeros_like(th)
        e[j] = step
        fd = (obj.residuals(th + e)[0] - obj.residuals(th - e)[0]) / (2 * step)
        assert np.max(np.abs(J[:, j] - fd)) <= 1e-5 * max(np.max(np.abs(fd)), 1e-3), obj.parameter_names()[j]


def test_training_recovers_lift_law_and_beats_nominal(data, built):
    train_recs, val_recs, test_recs = data
    model, setup = built.paper()
    sel0 = model.select(modules=[])
    nominal_test = Objective(model, setup, sel0, test_recs).errors(np.zeros(0))["A_deg"]["rmse"]
    model.modules["lift_coefficient"] = lift_module("rbf", 40)
    sel = model.select(modules=["lift_coefficient"])
    obj = Objective(model, setup, sel, train_recs, ridge=1.0, penalty=module_penalty(model.modules["lift_coefficient"]))
    res = train(obj, validation=Objective(model, setup, sel, val_recs), max_iterations=6, patience=3)
    test = Objective(model, setup, sel, test_recs).errors(res.theta)["A_deg"]["rmse"]
    # noise-free data: the model must explain most of the failure signature on unseen sequences
    assert test < nominal_test / 4, (test, nominal_test)
    # C_L recovered where the data visit: compare on the alpha levels of the training sequences
    visited = np.unique(np.concatenate([r.alpha_rad for r in train_recs]))
    learned = model.modules["lift_coefficient"].value(visited[:, None])
    truth = ExpressionLaw("lift_failure").value(visited[:, None])
    nominal = ExpressionLaw("lift_nominal").value(visited[:, None])
    err, err0 = np.sqrt(np.mean((learned - truth) ** 2)), np.sqrt(np.mean((nominal - truth) ** 2))
    assert err < err0 / 3, (err, err0)  # the failure term (tau = 0.0128) is mostly recovered


def test_paper_module_trains_and_keeps_best_validation(data, built):
    train_recs, val_recs, _ = data
    model, setup = built.paper()
    model.modules["lift_coefficient"] = lift_module("mlp", 5)
    sel = model.select(modules=["lift_coefficient"])
    obj = Objective(model, setup, sel, train_recs[:2])
    val = Objective(model, setup, sel, val_recs)
    res = train(obj, validation=val, max_iterations=3, patience=2)
    vals = [r["validation_rmse"] for r in res.history]
    assert res.validation_errors["A_deg"]["rmse"] == pytest.approx(min(vals), rel=1e-9)
    assert res.history[0]["iteration"] == 0 and len(res.history) >= 2


def test_minpack_optimizer_trains_keeps_best_validation_and_matches_lm_minimum(data, built):
    """MINPACK's LM with the RTRL Jacobian: on a problem linear in its weights (an RBF module),
    both optimizers must reach the same least-squares minimum; early stopping and the history
    work as with the core's LM."""
    train_recs, val_recs, _ = data
    results = {}
    for optimizer in ("lm", "minpack"):
        model, setup = built.paper()
        model.modules["lift_coefficient"] = lift_module("rbf", 20)
        sel = model.select(modules=["lift_coefficient"])
        obj = Objective(model, setup, sel, train_recs[:2], ridge=1.0,
                        penalty=module_penalty(model.modules["lift_coefficient"]))
        val = Objective(model, setup, sel, val_recs)
        res = train(obj, validation=val, max_iterations=12, patience=12, optimizer=optimizer)
        vals = [r["validation_rmse"] for r in res.history]
        assert res.validation_errors["A_deg"]["rmse"] == pytest.approx(min(vals), rel=1e-9)
        costs = [r["cost"] for r in res.history[1:]]
        assert all(b <= a for a, b in zip(costs, costs[1:])), costs  # accepted iterates only
        results[optimizer] = (obj.residuals(res.last_theta)[0], res)
    (r_lm, _), (r_mp, _) = results["lm"], results["minpack"]
    c_lm, c_mp = 0.5 * r_lm @ r_lm, 0.5 * r_mp @ r_mp
    assert abs(c_lm - c_mp) <= 1e-3 * max(c_lm, c_mp), (c_lm, c_mp)
    with pytest.raises(ValueError, match="optimizer"):
        train(obj, optimizer="adam")


def test_save_and_load_give_bit_identical_simulations(tmp_path, built):
    model, setup = built.paper()
    model.modules["lift_coefficient"] = lift_module("mlp", 5, seed=3)
    th = model.parameter_vector(model.select(modules=["lift_coefficient"]))
    model.set_parameter_vector(model.select(modules=["lift_coefficient"]), th + 1e-3 * np.sin(np.arange(th.size)))
    desc = describe_model(model, setup, name="trained")
    path = save_description(desc, tmp_path / "model.json")
    loaded, setup2 = build_model(parse_description(json.loads(path.read_text())))
    a = random_steps(50, seed=9)
    one = simulate_model(model, setup, a).trajectory
    two = simulate_model(loaded, setup2, a).trajectory
    assert np.array_equal(one.y, two.y) and np.array_equal(one.z, two.z)


def test_rbf_module_round_trips(tmp_path, built):
    model, setup = built.paper()
    mod = lift_module("rbf", 20)
    net = mod.correction.mlp
    net.set_params(np.linspace(-1, 1, 20))
    model.modules["lift_coefficient"] = mod
    desc = describe_model(model, setup, name="rbf")
    loaded, _ = build_model(parse_description(desc.model_dump(mode="json")))
    x = np.linspace(*ALPHA_RANGE, 33)[:, None]
    assert np.array_equal(loaded.modules["lift_coefficient"].value(x), mod.value(x))


def test_the_paper_run_writes_the_validated_document_without_pydantic(tmp_path, monkeypatch):
    """``train_from_recordings(None, ...)`` (the paper's model, no pydantic): the default document
    comes from the cache and the trained one is written unvalidated; both are byte for byte what
    the validated pydantic path writes, from a cold and from a warm cache."""
    from semidae.core.models import description_data
    from semidae.core.models.reentry import paper_model

    monkeypatch.setenv("SEMIDAE_CACHE_DIR", str(tmp_path / "cache"))
    model, setup = paper_model()
    model.modules["lift_coefficient"] = lift_module("mlp", 5, seed=3)
    model.set_parameter_vector(model.select(modules=["lift_coefficient"], constants=["mass"]),
                               np.concatenate([np.linspace(-1, 1, 16), [1.01e5]]))
    setup.observation_offsets["A_deg"] = 0.25
    validated = save_description(describe_model(model, setup, name="paper-trained", description="d"), tmp_path / "a.json")
    for k in range(2):  # a miss, then a hit
        doc = description_data.trained_document(model, setup, name="paper-trained", description="d",
                                                base=description_data.default_document())
        plain = description_data.write_document(doc, tmp_path / f"b{k}.json")
        assert plain.read_bytes() == validated.read_bytes()
    assert list((tmp_path / "cache" / "descriptions").glob("*.json"))
