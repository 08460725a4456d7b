"""NARX baseline: exact Jacobians, free-run behaviour, metrics and persistence.

Data: the paper's scenario (failure lift law, 400 steps of 0.2 s from t0 = 419 s, random α steps
in [38°, 65°]) simulated by the core, noise-free. Sequences: 3 training, 1 validation, 2 unseen.
Run with ``-s`` to see the measured free-run RMSE of A beside the trivial predictors.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from semidae.core.learning.narx import NARX, evaluate

N_STEPS = 400
SEEDS = (101, 102, 103, 104, 105, 106)      # train 3 | validation 1 | test 2


@pytest.fixture(scope="module")
def recordings(built):
    from semidae.core.modules.laws import ExpressionLaw
    from semidae.core.data.runs import simulate_model
    from semidae.core.data.signals import random_steps

    model, setup = built.paper()
    model.modules["lift_coefficient"] = ExpressionLaw("lift_failure")
    alpha = np.stack([random_steps(N_STEPS, seed=s) for s in SEEDS])
    res = simulate_model(model, setup, alpha)
    seqs = [(alpha[b], np.asarray(res.columns[b]["A_deg"], float)) for b in range(len(SEEDS))]
    return {"train": seqs[:3], "validation": seqs[3:4], "test": seqs[4:]}


@pytest.fixture(scope="module")
def trained(recordings):
    """The default NARX trained as the reproduce step does (one-step fit + free-run refinement)."""
    return NARX(seed=0).fit(recordings["train"], recordings["validation"], mode="parallel")


def _untrained(seqs, **kw) -> NARX:
    """A NARX with initial (random) weights and the data's input/output maps."""
    m = NARX(**kw)
    X, y = m.regression(seqs)
    m.mlp = m._new_mlp(X, y, seed=3)
    return m


def _short(recordings, n=60):
    return [(a[:n + 1], A[:n + 1]) for a, A in recordings["train"][:2]]


@pytest.mark.parametrize("increments,differences", [(True, True), (False, False)])
def test_one_step_jacobian_matches_central_differences(recordings, increments, differences):
    seqs = _short(recordings)
    m = _untrained(seqs, output_lags=3, input_lags=2, hidden=(4,),
                   predict_increments=increments, difference_lags=differences)
    th = m.mlp.get_params()
    _, J, _ = m.one_step(seqs, th)
    h = 1e-6
    fd = np.stack([(m.one_step(seqs, th + h * e)[0] - m.one_step(seqs, th - h * e)[0]) / (2 * h)
                   for e in np.eye(th.size)], axis=1)
    # central differences: truncation O(h^2 f''') ~ 1e-12, rounding ~ eps |f| / h ~ 1e-10
    assert np.max(np.abs(J - fd)) <= 1e-7 * np.max(np.abs(J))


@pytest.mark.parametrize("increments,differences", [(True, True), (True, False), (False, True)])
def test_free_run_jacobian_matches_central_differences(recordings, increments, differences):
    seqs = _short(recordings)
    m = _untrained(seqs, output_lags=3, input_lags=2, hidden=(4,),
                   predict_increments=increments, difference_lags=differences)
    alpha = np.stack([a for a, _ in seqs])
    A0 = np.zeros(len(seqs))         # relative output: rounding not dominated by A ~ 70 deg
    th = m.mlp.get_params()
    _, S = m.free_run_jacobian(alpha, A0, th)
    assert np.all(S[:, 0] == 0)      # the initial value does not depend on the weights
    h = 1e-6
    fd = np.stack([(m.simulate(alpha, A0, th + h * e) - m.simulate(alpha, A0, th - h * e)) / (2 * h)
                   for e in np.eye(th.size)], axis=2)
    # the recursion feeds outputs back: a chain-rule slip would show as an O(1) relative error
    assert np.max(np.abs(S - fd)) <= 1e-6 * np.max(np.abs(S))


def test_one_step_and_free_run_agree_on_the_models_own_output(recordings):
    """On a sequence the model generated itself, every one-step residual vanishes.

    This ties the training regressors (``regression``) to the simulation recursion: lag order,
    constant history and the alpha_k -> A_{k+1} timing must all match.
    """
    seqs = _short(recordings)
    for kw in ({"output_lags": 3, "input_lags": 2}, {"output_lags": 1, "input_lags": 4,
                                                      "predict_increments": False}):
        m = _untrained(seqs, hidden=(4,), **kw)
        alpha = seqs[0][0]
        A = m.simulate(alpha, 67.681)
        pred, _, target = m.one_step([(alpha, A)])
        # target differences of numbers ~70 deg: rounding ~ 1e-14 deg
        assert np.max(np.abs(pred - target)) < 1e-11


@pytest.mark.slow
def test_free_run_reproduces_training_sequences_far_better_than_constant(recordings, trained):
    train = recordings["train"]
    m = evaluate(trained, train)
    const = np.concatenate([A[0] - A for _, A in train])
    const_rmse = float(np.sqrt(np.mean(const ** 2)))        # A drifts ~8 deg: about 4 deg
    assert const_rmse > 3.0
    # The one-step error is ~1e-5 deg; over 400 fed-back steps it grows, but a model that had
    # learnt the dynamics stays within a few hundredths of a degree of a sequence it was fit on.
    assert m["rmse_deg"] < 0.01 * const_rmse


@pytest.mark.slow
def test_evaluate_on_unseen_sequences(recordings, trained):
    test = recordings["test"]
    m = evaluate(trained, test)
    assert set(m) >= {"mse_deg2", "rmse_deg"}
    assert np.isfinite(m["mse_deg2"]) and m["rmse_deg"] == pytest.approx(np.sqrt(m["mse_deg2"]), rel=1e-15)
    assert m["n_samples"] == sum(a.size for a, _ in test)
    const = np.concatenate([A[0] - A for _, A in test])
    mean_traj = np.mean([A - A[0] for _, A in recordings["train"]], axis=0)
    naive = np.concatenate([mean_traj + A[0] - A for _, A in test])
    train_rmse = evaluate(trained, recordings["train"])["rmse_deg"]
    print(f"\nNARX {trained.describe()} chosen={trained.report_['chosen']}: free-run RMSE(A) "
          f"train {train_rmse:.3e} deg, test {m['rmse_deg']:.3e} deg (MSE {m['mse_deg2']:.3e} deg^2); "
          f"constant-A {np.sqrt(np.mean(const ** 2)):.3e}, mean training trajectory "
          f"{np.sqrt(np.mean(naive ** 2)):.3e}")
    # the free run must at least have learnt the drift of A (4 deg RMS)
    assert m["rmse_deg"] < 0.1 * np.sqrt(np.mean(const ** 2))


def test_select_picks_the_best_validation_candidate(recordings):
    grid = ((1, 1, (3,)), (2, 2, (5,)))
    m = NARX(seed=1).fit(recordings["train"], recordings["validation"], mode="series-parallel",
                         restarts=1, max_nfev=60, select=True, grid=grid)
    tried = m.report_["selection"]
    assert len(tried) == 2
    best = min(tried, key=lambda t: t["validation_mse_deg2"])
    assert (m.output_lags, m.input_lags, list(m.hidden)) == (
        best["output_lags"], best["input_lags"], best["hidden"])
    # the reported score is the chosen model's own validation free run
    assert evaluate(m, recordings["validation"])["mse_deg2"] == pytest.approx(
        best["validation_mse_deg2"], rel=1e-12)


@pytest.mark.slow
def test_to_dict_round_trip_is_exact(recordings, trained):
    d = json.loads(json.dumps(trained.to_dict()))
    back = NARX.from_dict(d)
    assert back.to_dict() == trained.to_dict()
    alpha, A = recordings["test"][0]
    assert np.array_equal(back.simulate(alpha, A[0]), trained.simulate(alpha, A[0]))


def test_bad_input_names_the_entry(recordings):
    alpha, A = recordings["train"][0]
    with pytest.raises(ValueError, match=r"sequences\[1\]: alpha_deg and A_deg"):
        NARX().fit([(alpha, A), (alpha, A[:-1])])
    bad = A.copy()
    bad[7] = np.nan
    with pytest.raises(ValueError, match=r"validation\[0\]\.A_deg row 7"):
        NARX().fit([(alpha, A)], [(alpha, bad)])
    with pytest.raises(ValueError, match="mode"):
        NARX().fit([(alpha, A)], mode="closed")
    with pytest.raises(RuntimeError, match="not fitted"):
        NARX().simulate(alpha, A[0])


def test_narx_baseline_reports_every_set(recordings):
    from semidae.core.learning.narx import narx_baseline

    r = narx_baseline(recordings["train"], None, recordings["test"], select=False,
                      mode="series-parallel", restarts=1, max_nfev=50)
    assert set(r) >= {"train", "test", "architecture", "model"} and "validation" not in r
    m = NARX.from_dict(r["model"])
    assert evaluate(m, recordings["test"]) == r["test"]
