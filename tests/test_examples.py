"""The examples' model files against independent references (examples/*/README sections)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from semidae.core.flayer.simulate import simulate
from semidae.core.models.model_builder import load_model

ROOT = Path(__file__).resolve().parents[1]
PENDULUM = ROOT / "examples" / "pendulum" / "pendulum.toml"

#: the pendulum run: 20 force holds of 0.1 s from the bottom with 1 m/s
HOLD_S, N_HOLDS = 0.1, 20
FORCES_N = np.random.default_rng(0).uniform(-5.0, 5.0, N_HOLDS)


def _pendulum_reference(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """θ(t) and the rod tension T(t) from the angle ODE θ'' = −(g/L) sin θ + F cos θ/(m L)
    (m = L = 1), integrated hold by hold with DOP853 at rtol 1e-13; T = m L θ'² + m g cos θ + F sin θ."""
    g = 9.81
    state = np.array([0.0, 1.0])
    theta, tension = np.empty_like(t), np.empty_like(t)
    for k in range(N_HOLDS):
        a, b = k * HOLD_S, (k + 1) * HOLD_S
        inside = (t >= a - 1e-9) & ((t < b - 1e-9) if k < N_HOLDS - 1 else (t <= b + 1e-9))
        F = FORCES_N[k]
        sol = solve_ivp(lambda _, s: [s[1], -g * np.sin(s[0]) + F * np.cos(s[0])], (a, b), state,
                        method="DOP853", rtol=1e-13, atol=1e-13, dense_output=True)
        th, om = sol.sol(t[inside])
        theta[inside] = th
        tension[inside] = om**2 + g * np.cos(th) + F * np.sin(th)
        state = sol.y[:, -1]
    return theta, tension


def _pendulum_errors(h: float, form: str) -> tuple[float, float]:
    fm = load_model(PENDULUM)
    per = int(round(HOLD_S / h))
    u = np.concatenate([np.repeat(FORCES_N, per), FORCES_N[-1:]])
    tr = simulate(fm.model, u, fm.setup.y0, h=h, form=form)
    theta, tension = _pendulum_reference(tr.t_s)
    # after a force switch the tension jumps: compare the samples carrying the value for the new hold
    e_theta = np.max(np.abs(np.radians(tr.channel("angle_deg")[0]) - theta))
    e_force = np.max(np.abs(tr.channel("rod_force_N")[0] - tension))
    return float(e_theta), float(e_force)


@pytest.mark.parametrize("form, force_order", [("index2", 3), ("baumgarte", 5)])
def test_pendulum_index2_model_file_matches_the_angle_ode(form, force_order):
    """Radau IIA with s = 3: the positions and velocities converge with order 2s − 1 = 5 in both
    forms; the rod force with order s = 3 when the constraint is imposed at every stage ("index2")
    and with order 5 in the reduced index-1 form 0 = 2g' + g ("baumgarte") (Hairer & Wanner,
    Solving ODE II, VI.7 and VII.4). Halving h from 0.05 s must cut each error by at least
    2^(order − 0.5); at h = 0.025 s the angle error is then below 2e-9 rad."""
    e1 = _pendulum_errors(0.05, form)
    e2 = _pendulum_errors(0.025, form)
    assert e2[0] < 2e-9
    assert e1[0] / e2[0] > 2 ** 4.5
    assert e1[1] / e2[1] > 2 ** (force_order - 0.5)


#: ../shared/data beside the repository (or beside the worktrees' folder, for a git worktree)
TANKS_DATA = next((p / "shared" / "data" / "cascaded_tanks.csv" for p in (ROOT.parent, ROOT.parent.parent)
                   if (p / "shared" / "data" / "cascaded_tanks.csv").is_file()),
                  ROOT.parent / "shared" / "data" / "cascaded_tanks.csv")


@pytest.mark.slow
@pytest.mark.skipif(not TANKS_DATA.is_file(), reason="../shared/data/cascaded_tanks.csv is not here")
def test_cascaded_tanks_from_the_cli(tmp_path, capsys):
    """The README's protocol on the real records: the fitted Torricelli + overflow model, then two
    neural outflow corrections; the validation record only evaluated. The neural model must beat
    the nominal one and the issue's target of 0.32 V (measured: 0.360 and 0.263 V)."""
    import json

    from semidae.core.interfaces.cli import main

    model = ROOT / "examples" / "cascaded_tanks" / "tanks.toml"
    run = lambda *a: main([str(x) for x in a])  # noqa: E731
    for rec, u, y in (("est", "uEst", "yEst"), ("val", "uVal", "yVal")):
        assert run("convert", TANKS_DATA, "--model", model, "--column", f"u_V={u}", "--column", f"y_V={y}",
                   "--dt", 4, "--out", tmp_path / f"{rec}.csv") == 0
    est, val = tmp_path / "est.csv", tmp_path / "val.csv"
    assert run("train", "--model", model, "--alternative", "overflow", est, "--test", val, "--constants", "k1", "k2",
               "k3", "k4", "offset", "x1_max", "overflow_share", "--max-iterations", 80, "--out", tmp_path / "nominal") == 0
    assert run("train", "--model", tmp_path / "nominal" / "model.json", est, "--test", val, "--module",
               "upper_outflow", "lower_outflow", "--ridge", 10, "--max-iterations", 30, "--out", tmp_path / "neural") == 0
    rmse = {k: json.loads((tmp_path / k / "results.json").read_text())["metrics"]["test"]["y_V"]["rmse"]
            for k in ("nominal", "neural")}
    assert 0.3 < rmse["nominal"] < 0.42
    assert rmse["neural"] < 0.32 and rmse["neural"] < rmse["nominal"] - 0.05


AIRCRAFT = ROOT / "examples" / "aircraft" / "aircraft.toml"
#: the synthetic truth: C_m with a nonlinear term and a stronger damping than the file's law
AIRCRAFT_TRUTH_LAW = "C_m0 + C_ma*alpha + C_mq*q_hat - 0.6*alpha + 3*alpha**2 - 4*q_hat"


def _aircraft_record(truth, seed: int, path: Path) -> None:
    """30 s of elevator steps around trim, the truth simulated, Gaussian noise of each state's σ."""
    from semidae.core.data.recordings import model_schema, write_recording

    rng = np.random.default_rng(seed)
    n = 600
    elevator = 1.35 + np.repeat(rng.uniform(-2.5, 2.5, n // 20 + 1), 20)[:n + 1]
    cols = simulate(truth.model, np.radians(elevator), truth.setup.y0, h=0.05).columns(0)
    rec = {"elevator_deg": elevator}
    rec.update({c: cols[c] + rng.normal(0.0, s, n + 1) for c, s in truth.sigma.items()})
    write_recording(path, cols["t"], rec, precision=None, schema=model_schema(truth.model, truth.sigma))


@pytest.mark.slow
def test_aircraft_pitching_moment_learned_from_recorded_q_and_alpha(tmp_path):
    """A C_m correction (MLP 2-6-1) trained by the CLI on one noisy record of q and α, stopped on a
    second; on a third record the free-run errors fall from the nominal law's to the noise level
    (σ = 0.05 deg and 0.1 deg/s; measured 0.87 deg before, 0.049 deg and 0.099 deg/s after)."""
    import json

    from semidae.core.interfaces.cli import main

    text = AIRCRAFT.read_text()
    truth_file = tmp_path / "truth.toml"
    truth_file.write_text(text.replace('law = "C_m0 + C_ma*alpha + C_mq*q_hat"', f'law = "{AIRCRAFT_TRUTH_LAW}"'))
    truth = load_model(truth_file)
    for k in (1, 2, 3):
        _aircraft_record(truth, k, tmp_path / f"rec{k}.csv")
    out = tmp_path / "run"
    assert main([str(a) for a in ("train", "--model", AIRCRAFT, tmp_path / "rec1.csv", "--val", tmp_path / "rec2.csv",
                                  "--test", tmp_path / "rec3.csv", "--module", "pitching_moment", "--observe",
                                  "q_degps", "alpha_deg", "--max-iterations", 30, "--out", out)]) == 0
    history = json.loads((out / "history.json").read_text())
    test = json.loads((out / "results.json").read_text())["metrics"]["test"]
    assert history[0]["validation_rmse"] > 10 * history[-1]["validation_rmse"]
    assert test["alpha_deg"]["rms_noise_units"] < 1.1 and test["q_degps"]["rms_noise_units"] < 1.1
