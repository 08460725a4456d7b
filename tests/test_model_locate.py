"""Localisation on model files (core/diagnose/model_locate.py): the per-step linearisation against
the full RTRL run and against finite differences of simulations with the explicit term, and the
localisation of terms injected into synthetic recordings of the Torricelli tanks."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from semidae.core.diagnose import model_locate as ml
from semidae.core.flayer.simulate import simulate
from semidae.core.learning.train import Objective, Recorded, levenberg_marquardt
from semidae.core.models.model_builder import load_model
from semidae.core.numerics.radau import NewtonSettings

ROOT = Path(__file__).resolve().parents[1]
TORRICELLI = ROOT / "tests" / "support" / "torricelli.toml"
PENDULUM = ROOT / "examples" / "pendulum" / "pendulum.toml"
AIRCRAFT = ROOT / "examples" / "aircraft" / "aircraft.toml"
X1 = 'derivative = "-outflow + k4*u"'
X2 = 'derivative = "k2*sqrt(x1) - k3*sqrt(x2)"'
TIGHT = NewtonSettings(rtol=1e-13, atol=1e-13)


def pump(n: int, hold: int, seed: int, low: float = 1.0, high: float = 5.5) -> np.ndarray:
    """A random staircase pump voltage (N+1, 1) that keeps the upper tank inside its 0..12 V range."""
    rng = np.random.default_rng(seed)
    return np.repeat(rng.uniform(low, high, n // hold + 1), hold)[: n + 1, None]


def with_term(path: Path, old: str, term: str, constants: str = "") -> str:
    """The model file's text with ``term`` added to the derivative ``old`` (and extra constants)."""
    text = path.read_text()
    assert old in text
    text = text.replace(old, old[:-1] + f" + {term}\"")
    return text.replace("[constants]\n", "[constants]\n" + constants, 1) if constants else text


def tanks_screening(truth_text: str | None, n: int, hold: int, seed: int):
    """A noisy synthetic record of the tanks (truth: ``truth_text`` or the file), the nominal file
    fitted to it (initial states), and its screening."""
    fm = load_model(TORRICELLI)
    truth = load_model(truth_text, "toml").model if truth_text else fm.model
    u = pump(n, hold, seed)
    tr = simulate(truth, u, fm.setup.y0, h=fm.setup.dt_s, stages=3)
    rng = np.random.default_rng(100 + seed)
    obs = tr.channel("y_V")[0] + 0.05 * rng.standard_normal(n + 1)
    obj = Objective(fm.model, fm.setup, fm.model.select(), [Recorded("r", 0.0, fm.setup.dt_s, None, {"y_V": obs}, u)],
                    sigma={"y_V": 0.05}, initial_states=fm.estimated, initial_prior_sigma=fm.prior_sigma)
    fit = levenberg_marquardt(obj, obj.initial_theta(), max_iterations=20)
    return fm, obj, ml.screen_model(fm, obj, fit.theta)


# ----------------------------------------------------------------------------- linearisation
@pytest.mark.parametrize("path,newton,controls", [(TORRICELLI, 1e-12, (1.0, 5.5)), (PENDULUM, 1e-13, (-3.0, 3.0))])
def test_per_step_transitions_chain_to_the_full_runs_sensitivity(path, newton, controls):
    """Π A_k (the per-step Jacobians of the batched one-step pass) is dy_k/dy_0 of one full RTRL run:
    both are exact for the discrete map, so they agree to the Newton tolerance (amplified by the
    conditioning of the stage solves: measured ~3e3·tol on the pendulum over 150 steps)."""
    fm = load_model(path)
    m = fm.model
    u = pump(150, 20, 0, *controls)
    full = simulate(m, u, fm.setup.y0, h=fm.setup.dt_s, stages=3, form=fm.setup.form,
                    initial_state_parameters=tuple(range(m.n_y)), newton=NewtonSettings(rtol=newton, atol=newton))
    obs = {c: full.channel(c)[0] for c in fm.output_columns}
    obj = Objective(m, fm.setup, m.select(), [Recorded("r", 0.0, fm.setup.dt_s, None, obs, u)], sigma=fm.sigma,
                    newton_tolerance=newton)
    sc = ml.screen_model(fm, obj, obj.initial_theta())
    Phi = sc.transition(0)
    scale = np.abs(full.dy_dp[0]).max()
    assert np.abs(Phi - full.dy_dp[0]).max() <= 1e5 * newton * scale
    assert np.abs(sc.r0).max() < 1e-6  # the record is the model's own output


def _fd_columns(text: str, fm, u, eps: float, channels: list[str]) -> np.ndarray:
    """(y(+eps) − y(−eps)) / (2 eps σ) of the model ``text`` whose constant ``eps`` scales the term."""
    m = load_model(text, "toml").model
    outs = []
    for e in (eps, -eps):
        m.set_constant("eps", e)
        tr = simulate(m, u, fm.setup.y0, h=fm.setup.dt_s, stages=3, form=fm.setup.form, newton=TIGHT)
        outs.append(np.concatenate([tr.channel(c)[0] / fm.sigma[c] for c in channels]))
    return (outs[0] - outs[1]) / (2 * eps)


@pytest.mark.parametrize("state,old", [("x1", X1), ("x2", X2)])
def test_additive_columns_match_finite_differences_of_the_explicit_term(state, old):
    """An additive error switched on over steps [ka, kb) in one equation: its linearised output
    column against central differences of simulations of the file with the term written out
    (eps*where(t > ta and t <= tb, 1, 0): exactly those steps' Radau stages). Central differences
    err by O(eps²); the Richardson difference of eps and eps/2 bounds that error (for eps/2 it is a
    third of the difference), plus a floor of the Newton tolerance over eps."""
    fm = load_model(TORRICELLI)
    n, ka, kb = 120, 30, 70
    u = pump(n, 4, 1)
    h = fm.setup.dt_s
    term = f"eps*where(t > {ka * h + 0.01 * h} and t <= {kb * h + 0.01 * h}, 1, 0)"
    text = with_term(TORRICELLI, old, term, 'eps = { value = 0.0, unit = "V/s" }\n')
    base = simulate(fm.model, u, fm.setup.y0, h=h, stages=3)
    obj = Objective(fm.model, fm.setup, fm.model.select(), [Recorded("r", 0.0, h, None, {"y_V": base.channel("y_V")[0]}, u)],
                    sigma=fm.sigma, initial_states=fm.estimated)
    sc = ml.screen_model(fm, obj, obj.initial_theta())
    w = np.zeros(n + 1)
    w[ka:kb] = 1.0
    col = ml.additive_columns(sc, state, w)
    assert col.shape == (sc.K,)
    eps = 2e-4
    fd1, fd2 = _fd_columns(text, fm, u, eps, ["y_V"]), _fd_columns(text, fm, u, eps / 2, ["y_V"])
    tol = np.abs(fd1 - fd2).max() + 1e-13 * 12 / (eps / 2) / 0.05
    assert np.abs(col - fd2).max() <= tol
    assert np.abs(col[: ka + 1]).max() == 0.0 and np.abs(col).max() > 100  # causal, and not trivially small
    # the same error as a column of weights of two bins: the columns add up (linearity)
    two = ml.additive_columns(sc, state, np.stack([w * (np.arange(n + 1) < 50), w * (np.arange(n + 1) >= 50)], 1))
    assert two.shape == (sc.K, 2)
    assert np.abs(two.sum(axis=1) - col).max() <= 1e-9 * np.abs(col).max()
    # a transform (prewhitening / row weights) applies to r0, the nuisance basis and the columns:
    # rows weighted by 2 (noise half as large) give four times the χ² gain
    sc2 = ml.screen_model(fm, obj, obj.initial_theta(), transform=lambda c: 2.0 * c)
    noisy = col + np.random.default_rng(0).standard_normal(sc.K)
    sc.r0, sc2.r0 = noisy, 2.0 * noisy
    assert sc2.gain(col)[0] == pytest.approx(4 * sc.gain(col)[0], rel=1e-10)


def test_pendulum_constrained_columns_match_finite_differences_and_the_tools_run():
    """Index-2 pendulum: an additive force per mass in the vx equation, acting after the rod force
    has reacted (the simulation keeps the bob on the circle): angle and rod-force columns against
    central differences (the rod force's sample values are those of the last Radau stage, order s
    in the index-2 form, which the linearisation takes from each step's end); then the map, the rankings and the onset profile run and say the model
    is constrained."""
    fm = load_model(PENDULUM)
    n = 150
    u = pump(n, 20, 2, -3.0, 3.0)
    h = fm.setup.dt_s
    base = simulate(fm.model, u, fm.setup.y0, h=h, stages=3, form=fm.setup.form)
    rng = np.random.default_rng(3)
    obs = {c: base.channel(c)[0] + fm.sigma[c] * rng.standard_normal(n + 1) for c in fm.output_columns}
    obj = Objective(fm.model, fm.setup, fm.model.select(constants=["g"]), [Recorded("r", 0.0, h, None, obs, u)],
                    sigma=fm.sigma)
    sc = ml.screen_model(fm, obj, obj.initial_theta())
    col = ml.additive_columns(sc, "vx", 1.0)
    text = with_term(PENDULUM, 'derivative = "-lam*px + force/m"', "eps", 'eps = { value = 0.0, unit = "m/s^2" }\n')
    chans = sorted(fm.output_columns)
    eps = 1e-4
    fd1, fd2 = _fd_columns(text, fm, u, eps, chans), _fd_columns(text, fm, u, eps / 2, chans)
    # Richardson bound of the O(eps²) error, plus the Newton tolerance 1e-13 amplified by the
    # index-2 stage solve's conditioning (~h⁻² = 1e4 in the rod force) over the 150 steps
    tol = np.abs(fd1 - fd2).max() + 1e-13 * 1e4 * n * np.abs(col).max()
    assert np.abs(col - fd2).max() <= tol
    m = ml.equation_map(sc, 8)
    assert m["equations"] == ["px", "py", "vx", "vy"] and np.all(np.isfinite(m["values"]))
    assert any("constrained" in note for note in m["notes"])
    assert m["units"] == ["m/s", "m/s", "m/s^2", "m/s^2"]
    drivers = ml.rank_drivers(sc, "vx")
    assert {"px", "lam", "force", "angle", "rod_force", "t"} <= {r["driver"] for r in drivers}
    prof = ml.onset_profile(sc, ml.additive_fn(sc, "vx"))
    assert np.isfinite(prof["onset_s"]) and prof["onset_std_s"] >= h / 2


# ----------------------------------------------------------------------------- localisation
@pytest.mark.parametrize("eq,old,sign", [("x1", X1, -1.0), pytest.param("x2", X2, 1.0, marks=pytest.mark.slow)])
def test_injected_function_of_a_state_is_located_in_its_equation_with_its_driver(eq, old, sign):
    """Truth: the tanks with ±0.002 max(x1 − 4, 0) V/s added to one equation (an overflow-like term,
    a function of x1; ~45 % of the record above the knee), 1000 samples, y observed with σ = 0.05 V.
    rank_equations puts that equation first and rank_drivers puts x1 first in it; the amplitude of
    the true shape comes back from the linearisation with its sign."""
    text = with_term(TORRICELLI, old, f"{sign * 0.002}*max(x1 - 4, 0)")
    fm, obj, sc = tanks_screening(text, 1000, 4, 0)
    eqs = ml.rank_equations(sc)
    assert eqs[0]["equation"] == eq and eqs[0]["margin"] > ml.DISTINCT_CHI2
    drivers = ml.rank_drivers(sc, eq)
    assert drivers[0]["driver"] == "x1" and drivers[0]["gain_beyond_trend"] > ml.DISTINCT_CHI2
    shape = lambda i, s: np.maximum(s.traj[i]["y"][:, 0] - 4.0, 0.0)  # noqa: E731
    col = ml.additive_columns(sc, eq, shape)
    gain, coef = sc.gain(col)
    Xp = col - sc.Q @ (sc.Q.T @ col)
    se = 1.0 / np.linalg.norm(Xp)
    # the linearised (one Gauss–Newton step) estimate of the amplitude the model lacks, −coef:
    # 3σ plus the linearisation's bias, measured 15 % low (x1: the term moves x1 by ~0.5 V, where
    # sqrt(x1)'s curvature matters) and 1.5 % high (x2) at this amplitude; 25 % bounds both
    assert abs(-coef[0] / 0.002 - sign) <= 3 * se / 0.002 + 0.25
    m = ml.equation_map(sc)
    assert m["driver"][m["equations"].index(eq)] == "x1"


def test_onset_of_an_injected_term_is_found_within_a_few_samples():
    """Truth: a constant 0.003 V/s inflow into the lower tank from step 250 (t = 1000 s) on.
    The onset profile of an additive error in x2's equation peaks there; its std covers the truth.
    A null record (no term) gives a small gain."""
    k_on = 250
    text = with_term(TORRICELLI, X2, f"0.003*where(t > {k_on * 4.0 + 0.04}, 1, 0)")
    fm, obj, sc = tanks_screening(text, 500, 6, 4)
    prof = ml.onset_profile(sc, ml.additive_fn(sc, "x2"))
    err = abs(prof["onset_s"] - k_on * 4.0)
    assert err <= 3 * 4.0 and err <= 2 * prof["onset_std_s"] + 1e-9
    assert max(prof["gain"]) - prof["gain_from_start"] > 50
    cols = ml.onset_columns(sc, ml.additive_fn(sc, "x2"), k_on)
    assert np.abs(cols[:k_on + 1]).max() == 0.0  # nothing before the onset (output lags the step)
    fm0, obj0, sc0 = tanks_screening(None, 500, 6, 4)
    null = ml.onset_profile(sc0, ml.additive_fn(sc0, "x2"))
    assert max(null["gain"]) < 25  # max over ~50 onsets of a χ²₁: far below the injected case


@pytest.mark.slow
def test_definitions_are_evaluated_as_drivers_and_channels_are_tabled():
    """The aircraft's definitions (dynamic pressure, lift coefficient, ...) become candidate
    drivers evaluated from their parsed expressions along the fitted trajectory."""
    fm = load_model(AIRCRAFT)
    m = fm.model
    n = 60
    rng = np.random.default_rng(5)
    u = np.repeat(rng.uniform(-3, 3, n // 10 + 1), 10)[: n + 1, None] * np.pi / 180
    tr = simulate(m, u, fm.setup.y0, h=fm.setup.dt_s, stages=3)
    obs = {c: tr.channel(c)[0] + fm.sigma[c] * rng.standard_normal(n + 1) for c in sorted(fm.sigma)}
    obj = Objective(m, fm.setup, m.select(), [Recorded("r", 0.0, fm.setup.dt_s, None, obs, u)], sigma=fm.sigma)
    sc = ml.screen_model(fm, obj, obj.initial_theta())
    d = ml.driver_values(sc)
    y = sc.traj[0]["y"]  # the fitted trajectory the drivers are evaluated along
    V, alpha, de = y[:, 2], y[:, 0], u[:, 0]
    assert np.allclose(d["dynamic_pressure"]["values"][0], 1.225 * V**2 / 2, rtol=1e-12)
    assert np.allclose(d["lift_coefficient"]["values"][0], 0.25 + 5.0 * alpha + 0.4 * de, rtol=1e-12)
    assert d["alpha"]["unit"] == "deg" and np.allclose(d["alpha"]["values"][0], np.degrees(alpha))
    ranking = ml.rank_drivers(sc, "q", n_bins=4)
    assert "dynamic_pressure" in {r["driver"] for r in ranking}
    table = ml.channel_table(obj, obj.initial_theta())
    assert set(table) == set(obs) and all(0.7 < v["rms_noise_units"] < 1.4 for v in table.values())
