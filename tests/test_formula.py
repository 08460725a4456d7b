"""fit_formula: known formulas recovered from noisy samples, parameters within their stated σ.

Coverage checks: over independent noise seeds, the fraction of fits whose estimate lies within
2 stated σ of the truth is ≈ 95.4 % when the standard errors are right; we require at least
16 of 20 (P(X ≤ 15) < 0.3 % for X ~ Binomial(20, 0.954)), and every fit within 5 σ.
"""

from __future__ import annotations

import numpy as np
import pytest
import sympy as sp

from semidae.core.diagnose.formula import FAMILIES, fit_formula
from semidae.core.kernels.expressions import parse_expression

ALPHA = np.linspace(38.0, 65.0, 200) * np.pi / 180


def _coverage(make, truth: dict, seeds=range(20)):
    """Fits of ``make(rng)`` over seeds; asserts structure and 2σ coverage of each parameter in ``truth``."""
    inside = {k: 0 for k in truth}
    for s in seeds:
        f = make(np.random.default_rng(s))
        for name, true in truth.items():
            p = f.parameters[name]
            assert p["std"] is not None and p["std"] > 0, (s, f.describe())
            z = abs(p["value"] - true) / p["std"]
            assert z < 5.0, (s, name, f.describe())
            inside[name] += z < 2.0
    for name, k in inside.items():
        assert k >= 16, (name, k)


@pytest.mark.slow
def test_paper_ripple_recovered_with_its_frequency():
    def make(rng):
        y = 0.0128 * np.sin(80.0 * ALPHA) + 0.002 * rng.standard_normal(len(ALPHA))
        f = fit_formula(ALPHA[:, None], y, ["alpha"], [[ALPHA[0], ALPHA[-1]]], units={"alpha": "rad", "output": "1"},
                        output="ΔC_L")
        assert f.expression == "a1*sin(omega*alpha)", f.describe()
        assert f.parameters["omega"]["unit"] == "1/rad"
        return f

    _coverage(make, {"a1": 0.0128, "omega": 80.0})
    f = make(np.random.default_rng(0))
    assert f.describe().startswith("ΔC_L = a1 sin(ω α), a1 = 0.01")


@pytest.mark.slow
def test_ramp_knee_and_slope():
    def make(rng):
        x = rng.uniform(0.0, 10.0, 300)
        y = 1.0 + 2.0 * np.maximum(0.0, x - 6.3) + 0.05 * rng.standard_normal(300)
        f = fit_formula(x[:, None], y, ["h"], units={"h": "m", "output": "m^3/s"})
        assert f.expression == "c0 + a1*max(0, h - knee)", f.describe()
        assert f.parameters["knee"]["unit"] == "m" and f.parameters["a1"]["unit"] == "m^3/s/m"
        return f

    _coverage(make, {"c0": 1.0, "a1": 2.0, "knee": 6.3})


def test_square_root_law():
    def make(rng):
        x = rng.uniform(0.05, 10.0, 300)
        y = 0.7 * np.sqrt(x) + 0.02 * rng.standard_normal(300)
        f = fit_formula(x[:, None], y, ["h"])
        assert f.expression == "a1*sqrt(abs(h))", f.describe()
        return f

    _coverage(make, {"a1": 0.7})


@pytest.mark.slow
def test_product_of_two_inputs():
    def make(rng):
        X = rng.uniform(-2.0, 3.0, (300, 2))
        y = 1.5 * X[:, 0] * X[:, 1] + 0.1 * rng.standard_normal(300)
        f = fit_formula(X, y, ["u", "v"])
        assert f.expression == "a1*u*v", f.describe()
        return f

    _coverage(make, {"a1": 1.5})


def test_pure_noise_gives_no_formula_or_a_constant():
    for s in range(10):
        rng = np.random.default_rng(100 + s)
        X = rng.uniform(-2.0, 3.0, (300, 2))
        f = fit_formula(X, 0.1 * rng.standard_normal(300), ["u", "v"])
        assert f.is_empty or f.expression == "c0", f.describe()
        g = fit_formula(ALPHA[:, None], 3.0 + 0.1 * rng.standard_normal(len(ALPHA)), ["alpha"])
        assert g.expression == "c0", g.describe()


def test_expression_parses_to_the_prediction_and_exclusion_removes_a_family():
    rng = np.random.default_rng(3)
    x = rng.uniform(0.5, 4.0, 300)
    y = 0.3 * np.exp(0.8 * x) - 0.5 * np.minimum(x, 2.5) + 0.01 * rng.standard_normal(300)
    f = fit_formula(x[:, None], y, ["q"])
    names = {"q": sp.Symbol("q", real=True)} | {k: sp.Symbol(k, real=True) for k in f.parameters}
    expr = parse_expression(f.expression, names).subs({names[k]: v for k, v in f.values().items()})
    fn = sp.lambdify(names["q"], expr, "numpy")
    grid = np.linspace(0.5, 4.0, 50)
    np.testing.assert_allclose(fn(grid), f.predict(grid[:, None]), rtol=1e-10, atol=1e-12)
    # the residual is at the noise level (0.01): the formula explains the samples
    assert f.rmse < 0.0115, f.describe()
    g = fit_formula(x[:, None], y, ["q"], exclude=("exp",))
    assert "exp" not in g.expression
    with pytest.raises(ValueError, match="exclude"):
        fit_formula(x[:, None], y, ["q"], exclude=("spline",))


def test_weights_and_bad_input():
    rng = np.random.default_rng(4)
    x = rng.uniform(-1, 1, 200)
    y = 2.0 * x + np.where(x > 0, 0.2, 0.01) * rng.standard_normal(200)
    w = 1.0 / np.where(x > 0, 0.2, 0.01) ** 2
    f = fit_formula(x[:, None], y, ["x"], weights=w)
    assert f.expression == "a1*x", f.describe()
    # the weighted fit's σ is near that of the noise-weighted LS estimate, √(1/Σ w x²)
    assert abs(f.parameters["a1"]["std"] / np.sqrt(1 / np.sum(w * x**2)) - 1) < 0.3
    with pytest.raises(ValueError, match="inputs"):
        fit_formula(x[:, None], y, ["x", "z"])
    with pytest.raises(ValueError, match="weights"):
        fit_formula(x[:, None], y, ["x"], weights=-w)
    assert all(f.arity in (1, 2, 3) for f in FAMILIES.values())


def test_nonlinear_parameters_carry_the_bounds_of_the_sampled_range():
    """A knee stays near its input's range, a rate or frequency within the scan's largest
    magnitude (12 e-folds, or the most periods, over the range) when the formula is refitted
    elsewhere; the fitted values lie inside those bounds."""
    rng = np.random.default_rng(3)
    x = rng.uniform(2.0, 8.0, 400)
    y = 0.5 * np.exp(0.4 * x) + 3.0 * np.maximum(0.0, x - 5.0) + 0.01 * rng.standard_normal(400)
    f = fit_formula(x[:, None], y, ["h"], [[2.0, 8.0]], units={"h": "m", "output": "m/s"})
    assert "exp(" in f.expression and "max(0, h - knee" in f.expression, f.describe()
    nonlinear = {k: v for k, v in f.parameters.items() if "bounds" in v}
    assert set(nonlinear) == {k for k in f.parameters if k.startswith(("rate", "knee", "omega"))}
    for name, v in nonlinear.items():
        lo, hi = v["bounds"]
        assert lo <= v["value"] <= hi, (name, v)
        if name.startswith("knee"):
            assert (lo, hi) == (-1.0, 11.0)  # the 6 m range widened by half of it on each side
        else:
            assert hi == -lo and abs(hi * 6.0 - 12.0) < 1e-9  # 12 e-folds over the 6 m range


def test_a_library_linear_in_its_parameters_finds_the_best_pair_forward_selection_misses():
    # y = a v + b v² on [0.92, 4.81]: forward selection takes |v|^1.5 first and never reaches the
    # pair (it ended at c0 + |v|^1.5 + v³ + v⁻²); every subset of up to three terms is tried first
    rng = np.random.default_rng(2)
    v = np.linspace(0.924, 4.806, 300)
    y = -1.343 * v - 0.431 * v**2
    y = y + rng.normal(0.0, 1e-3 * np.std(y), v.size)
    f = fit_formula(v[:, None], y, ["v"], exclude=("ramp", "saturation", "exp", "sin", "cos"))
    assert sorted(f.terms) == ["a1*v", "a2*v**2"], f.expression
    assert f.values()["a1"] == pytest.approx(-1.343, rel=1e-3) and f.values()["a2"] == pytest.approx(-0.431, rel=1e-3)
