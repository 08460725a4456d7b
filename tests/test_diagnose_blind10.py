"""What the blind checks of issue 12's eleventh stop (systems written for the check: a heat
exchanger whose UA drops from an onset, a heated plate that also radiates, a two-link arm with its
joint accelerations algebraic, a ship whose rudder is late and saturates, Bergman's glucose–insulin
model with a slow, lagging, quantised CGM) found, on small synthetic truths of
tests/support/heater.toml (a thermal RC, 10 s samples).

- **The whiteness test never saw a slow sensor**: the generic engine handed the variance-ratio test
  each channel's residual without its sampling stride, so for a sensor present on every 4th row
  no two samples were neighbours and the test had no difference to use (the blind CGM: statistic
  0 against a threshold 0, on the model error as on the null). The vehicle's engine passed the
  stride; now the model-file engine does too (``model_diagnosis.whiteness``).
- **A formula never made because its network was not worth its weights**: the heated plate (the
  file convection only, the truth also εσA(T⁴ − T_amb⁴), AR(1) noise of lag-1 0.7) got
  ``constant:hA`` + ``control_bias:P`` + ``additive:T`` from an onset: the network of T and P fell
  ~110 short of its 25 ln K penalty, and the formula step only runs on a kept network. Now the
  neural step makes the formula of a network that is not kept and keeps it when the formula
  beats the selection on the BIC (``model_neural.formula_instead``): ``formula:T`` = c0 + a1 T +
  a2 T², the radiation's quadratic over the range visited.
- **Two errors of one actuator, each poor alone**: the ship's rudder, 2 samples late and limited
  to ±20° under commands to ±35°. Alone the delay fitted worse than the nominal (ΔBIC −1.1e6)
  and the lower limit ranked ninth; after ``constant:T1`` and the upper limit neither was tried,
  and a network of the rudder (then a cubic) stood in for both. Now a device's other errors
  (limits, delay, lag of the same control or sensor) join every forward step as companions, a
  companion's delay profiled again on top of the selection; each step is followed by the backward
  step (a term made superfluous leaves and frees its place under the three effects), and a step
  beyond three swaps out the term whose removal costs least when that beats the step before
  (``model_diagnosis.select``, ``_same_device``, ``_swapped``).
- Bad input: of twelve mistakes tried on the blind files (a text cell, a control gap, an empty
  slow channel, a column without its unit, a holdout without a control, an unknown name, a
  negative σ, a missing initial value, a reversed range, a syntax error, a text guess, an
  algebraic equation too few) all were refused naming the key or line and column but the last:
  "2 algebraic variable(s) need as many algebraic equations …" named neither the table nor the
  names. Now it names the table (and so its line) and both lists.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from semidae.core.data.model_truth import random_steps, recording
from semidae.core.diagnose.model_diagnosis import diagnose_model
from semidae.core.models import model_edit as me
from semidae.core.models.model_builder import build_file_model, load_model
from semidae.core.models.model_file import ModelFileError

SUPPORT = Path(__file__).parent / "support"
N = 400
SLOW = 4  # the sensor reports every 4th row


@pytest.fixture(scope="module")
def heater(built):
    return built.model_file(SUPPORT / "heater.toml")


def _slow(heater, truth, seed: int, name: str):
    rec = recording(truth, heater, random_steps(heater, N, seed, hold=30), seed, name)
    y = rec.columns["y_K"]
    keep = np.zeros(len(y), bool)
    keep[::SLOW] = True
    y[~keep] = np.nan
    return rec


@pytest.mark.parametrize("h_truth, rejects", [(2.0, False), (2.3, True)])
def test_the_whiteness_test_uses_a_slow_sensors_own_grid(heater, h_truth, rejects):
    """Before: statistic 0 and threshold 0 whatever the residual (no two present samples adjacent).
    Now the statistic is computed on the every-4th-row grid: it rejects the wrong h far beyond its
    threshold and stays below it on the null (a 0.001-level test; seed fixed)."""
    truth = me.set_constants(heater.spec, {"h": h_truth})
    rep = diagnose_model(heater, [_slow(heater, truth, 3, "est")], [_slow(heater, truth, 4, "hold")])
    w = rep["test"]["whiteness"]
    assert w["threshold"] > 0 and w["statistic"] != 0.0, w
    assert w["reject"] is rejects, w
    if rejects:
        assert w["statistic"] > 10 * w["threshold"], w


RAD = 1.361e-9  # W/K⁴: ε σ A of the truth (ε 0.3, a plate of 0.08 m²)


def _radiating(fm, truth, seed: int, name: str, rho: float = 0.7, sigma_K: float = 0.1):
    """1000 samples, heater power held 70 samples at levels in 0…60 W, AR(1) noise of lag-1 ``rho``."""
    rng = np.random.default_rng(seed)
    u = np.repeat(rng.uniform(0.0, 60.0, 27), 70)[:1001, None]
    rec = recording(truth, fm, u, seed, name, noise=0.0, y0={"T": 298.0})
    e = np.zeros(len(rec.columns["y_K"]))
    e[0] = rng.normal(0.0, sigma_K)
    for k in range(1, len(e)):
        e[k] = rho * e[k - 1] + rng.normal(0.0, sigma_K * np.sqrt(1 - rho**2))
    rec.columns["y_K"] = rec.columns["y_K"] + e
    return rec


def test_a_formula_is_kept_where_its_network_was_not_worth_its_weights(heater):
    """The heated plate in small: C = 450 J/K, h·A = 0.8 W/K in the file; the truth also radiates.
    Named alone as a quadratic in T whose T² coefficient is the radiation's curvature over the
    range visited, −6 k m² (k = εσA/C, m the range's middle; the best quadratic of T⁴ on
    m ± w differs from the Taylor form by 6w²/7 in it, 0.1 % here), within 3σ. Before:
    ``constant:h`` + ``control_bias:P`` (the network's row rejected, no formula). The formula's
    form is the formula stage's (docs/diagnosis-any-model.md, step 6): on another draw of the
    levels and the noise it kept five terms (T³, √P, P among them), still ``formula:T`` alone."""
    spec = me.set_constants(heater.spec, {"C": 450.0, "h": 0.8, "T_amb": 295.0})
    fm = build_file_model(spec)
    truth = me.add_term(me.add_parameter(spec, "eps_sigma_A", RAD, "W/K^4", "radiation", None),
                        "T", "-eps_sigma_A*(T**4 - T_amb**4)/C")
    est = _radiating(fm, truth, 1, "est")
    rep = diagnose_model(fm, [est], [_radiating(fm, truth, 2, "hold")])
    assert [e["effect"] for e in rep["explanation"]] == ["formula:T"], rep["explanation"]
    row = next(p for p in rep["selection_path"] if p["step"] == "formula_instead")
    assert row["accepted"] and row["network_delta_bic"] < 0 < row["delta_bic"]
    params = rep["explanation"][0]["parameters"]
    assert "a2*T**2" in rep["explanation"][0]["description"], params
    (a2,) = [v for n, v in params.items() if n.endswith("_a2")]
    y = est.columns["y_K"]
    m = 0.5 * (np.nanmin(y) + np.nanmax(y))
    assert abs(a2["value"] - (-6 * RAD / 450.0 * m**2)) < 3 * a2["std"], (a2, -6 * RAD / 450.0 * m**2)
    assert rep["formula"]["kept"]


LIMIT_V = 6.0  # the drive's limit (commands reach ±9.6 V)
LATE = 2  # samples the drive is late


@pytest.fixture(scope="module")
def motor(built):
    return built.model_file(SUPPORT / "motor.toml")


def _late_and_limited(fm, seed: int, name: str):
    """The motor driven by clip(V(t − 2 samples), ±6 V); the recording holds the commands V(t)."""
    truth = me.substitute(fm.spec, {"V": f"clip(V, {-LIMIT_V}, {LIMIT_V})"})
    u = random_steps(fm, N, seed, hold=20)
    rec = recording(truth, fm, np.concatenate([np.repeat(u[:1], LATE, axis=0), u[:-LATE]]), seed, name)
    rec.columns["V_V"] = u[:, 0].copy()
    return rec


def test_a_late_actuator_that_saturates_is_named_with_both_limits_and_its_delay(motor):
    """Before: ``control_delay:V`` + a current-sensor scale + ``constant:R`` + two formulas of
    knees and sines (148 CPU s); now the delay and both limits, each within 3σ of the truth.
    Until the selection's delays were profiled again on top of the other terms
    (``model_diagnosis.reprofiled_delays``) the delay kept the 1.875 samples its own profile gave
    before the limits were in, the limits read 5.92 ± 0.02 V and a network of the current took up
    the rest (39 CPU s; now 6)."""
    dt = motor.setup.dt_s
    rep = diagnose_model(motor, [_late_and_limited(motor, 1, "est")], [_late_and_limited(motor, 2, "hold")])
    named = {e["effect"]: e for e in rep["explanation"]}
    assert {"control_delay:V", "control_saturation_high:V", "control_saturation_low:V"} <= set(named), list(named)
    assert not [e for e in named if e.startswith("additive")], list(named)
    (d,) = named["control_delay:V"]["parameters"].values()
    assert abs(d["value"] - LATE * dt) < 3 * d["std"], d
    for side, level in (("high", LIMIT_V), ("low", -LIMIT_V)):
        (p,) = named[f"control_saturation_{side}:V"]["parameters"].values()
        assert abs(p["value"] - level) < 3 * p["std"], (side, p)


def test_an_algebraic_equation_too_few_names_the_table_its_line_and_the_names():
    text = (SUPPORT / "pipe.toml").read_text()
    spec = load_model(SUPPORT / "pipe.toml").spec
    (eq,) = spec.algebraic_equations  # the pipe's one equation, removed
    lines = text.splitlines()
    k = next(i for i, line in enumerate(lines) if line.split("=")[0].strip() == eq)
    header = next(i for i in range(k, -1, -1) if lines[i].strip() == "[algebraic_equations]")
    with pytest.raises(ModelFileError) as info:
        load_model("\n".join(lines[:k] + lines[k + 1:]), "toml")
    err = info.value
    assert err.path == "algebraic_equations" and err.line == header + 1, (err.path, err.line, header)
    for name in spec.algebraic:
        assert name in err.message, err.message
