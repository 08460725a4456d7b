"""Model files: the expression grammar, the schema and its errors, building the same model as the Python API."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

from semidae.core.flayer.simulate import simulate
from semidae.core.kernels.expressions import FUNCTIONS, ExpressionError, parse_expression
from semidae.core.models.model_builder import build_file_model, load_model
from semidae.core.models.model_file import (SCHEMA_FILE, ModelFileError, json_schema, read_model_file,
                                            validate_model_file)
from semidae.core.models.test_problems import torricelli_tanks

ROOT = Path(__file__).resolve().parents[1]
TANKS = ROOT / "tests" / "support" / "torricelli.toml"

MINIMAL = """schema_version = 1
name = "decay"
[states.x]
unit = "m"
derivative = "-k*x + u"
[controls.u]
unit = "m/s"
[constants]
k = { value = 0.5, unit = "1/s" }
[initial_state]
x = 1.0
[integrator]
dt_s = 0.1
"""


# ----------------------------------------------------------------------------- grammar
X, Y = sp.symbols("x y", real=True)
NAMES = {"x": X, "y": Y}


@pytest.mark.parametrize("text, numeric", [
    ("sqrt(x)", np.sqrt), ("exp(x)", np.exp), ("log(x)", np.log), ("sin(x)", np.sin), ("cos(x)", np.cos),
    ("tan(x)", np.tan), ("asin(x/3)", lambda v: np.arcsin(v / 3)), ("acos(x/3)", lambda v: np.arccos(v / 3)),
    ("atan(x)", np.arctan), ("atan2(x, -1)", lambda v: np.arctan2(v, -1)), ("sinh(x)", np.sinh),
    ("cosh(x)", np.cosh), ("tanh(x)", np.tanh), ("abs(x - 1)", lambda v: np.abs(v - 1)),
    ("min(x, 1)", lambda v: np.minimum(v, 1)), ("max(x, 1)", lambda v: np.maximum(v, 1)),
    ("sign(x - 1)", lambda v: np.sign(v - 1)), ("clip(x, 0.5, 1.5)", lambda v: np.clip(v, 0.5, 1.5)),
    ("softclip(x, 0, 2)", lambda v: 1 + np.tanh(v - 1)),
    ("where(x > 1 and not x >= 2.5, x, -x)", lambda v: np.where((v > 1) & ~(v >= 2.5), v, -v)),
    ("where(0.5 < x <= 1.5 or x < 0.2, 1, 0)", lambda v: np.where(((0.5 < v) & (v <= 1.5)) | (v < 0.2), 1, 0)),
    ("-x**2 / 4 + 3*x - +1 + pi", lambda v: -v**2 / 4 + 3 * v - 1 + np.pi),
])
def test_every_function_and_operator_matches_numpy(text, numeric):
    expr = parse_expression(text, NAMES)
    f = sp.lambdify(X, expr, "numpy")
    v = np.array([0.1, 0.7, 1.2, 2.0, 2.7])
    np.testing.assert_allclose(np.broadcast_to(f(v), v.shape), numeric(v), rtol=1e-14, atol=1e-15)


def test_the_docs_complete_example_is_the_shipped_tanks_file():
    doc = (ROOT / "docs" / "model-file.md").read_text()
    block = doc.split("```toml\n", 1)[1].split("```\n", 1)[0]
    assert block == (ROOT / "examples" / "cascaded_tanks" / "tanks.toml").read_text()


def test_function_table_is_what_the_docs_list():
    doc = (ROOT / "docs" / "model-file.md").read_text()
    for name in FUNCTIONS:
        assert f"`{name}(" in doc, f"docs/model-file.md does not document {name}()"


@pytest.mark.parametrize("text, column, words", [
    ("__import__('os')", 1, "unknown function '__import__'"),
    ("__import__('os').system('ls')", 1, "attribute access"),
    ("x.real", 1, "attribute access"),
    ("(lambda: 1)()", 2, "calling an expression"),
    ("lambda: 1", 1, "lambda"),
    ("x[0]", 1, "subscripts"),
    ("x + z", 5, "unknown name 'z'"),
    ("x**1000", 4, "exponent 1000"),
    ("9**9**9", 4, "exponent 387420489"),
    ("x if y else 1", 1, "where(c, a, b)"),
    ("x > 1", 1, "only in the condition"),
    ("where(x, 1, 2)", 7, "must be a comparison"),
    ("sqrt(x, y)", 1, "takes 1 argument"),
    ("exp(x=1)", 7, "positional"),
    ("'text'", 1, "only numbers"),
    ("x @ y", 1, "operator MatMult"),
    ("1e999", 1, "not finite"),
])
def test_hostile_or_wrong_expressions_are_refused_with_their_column(text, column, words):
    with pytest.raises(ExpressionError) as info:
        parse_expression(text, NAMES)
    assert info.value.column == column and words in str(info.value)


def test_size_and_depth_are_bounded():
    with pytest.raises(ExpressionError, match="longer than"):
        parse_expression("x+" * 3000 + "x", NAMES)
    with pytest.raises(ExpressionError, match="nested deeper"):
        parse_expression("(" * 100 + "x" + ")" * 100 + "+" + "-" * 100 + "x", NAMES)


# ----------------------------------------------------------------------------- the file
def _error(text: str, fmt: str = "toml") -> ModelFileError:
    with pytest.raises(ModelFileError) as info:
        load_model(text, fmt)
    return info.value


def test_hostile_expression_in_a_file_names_line_and_column_in_the_file():
    text = MINIMAL.replace('derivative = "-k*x + u"', 'derivative = "-k*x + __import__(1)"')
    err = _error(text)
    assert (err.line, err.column, err.path) == (5, 22, "states.x.derivative")
    multi = MINIMAL.replace('derivative = "-k*x + u"', 'derivative = """\n-k*x\n  + x.y"""')
    err = _error(multi)
    assert (err.line, err.column) == (7, 5) and "attribute access" in err.message


def test_unknown_keys_are_rejected_with_path_and_line_in_toml_and_json():
    err = _error(MINIMAL.replace('unit = "m"\n', 'unit = "m"\nscal = 2\n'))
    assert (err.path, err.line) == ("states.x.scal", 5) and "unknown key 'scal'" in str(err)
    # a misspelt required key: named as written, with the key it leaves missing
    err = _error(MINIMAL.replace('derivative = "-k*x + u"', 'derivativ = "-k*x + u"'))
    assert err.path == "states.x.derivativ" and "unknown key 'derivativ' (did you mean 'derivative'?)" in str(err)
    doc = json.loads(json.dumps(read_model_file(MINIMAL, "toml")[0].model_dump(mode="json", exclude_none=True)))
    doc["integrator"]["dt"] = 0.1
    text = json.dumps(doc, indent=1)
    err = _error(text, "json")
    want = next(i + 1 for i, line in enumerate(text.splitlines()) if '"dt"' in line)
    assert (err.path, err.line) == ("integrator.dt", want)


@pytest.mark.parametrize("change, path, words", [
    (('dt_s = 0.1', 'dt_s = -1'), "integrator.dt_s", "greater than 0"),
    (('k = { value = 0.5, unit = "1/s" }', 'k = { value = 0.5, bounds = [1, 2] }'), "constants.k", "outside bounds"),
    (('x = 1.0', ''), "initial_state", "no value for state(s) ['x']"),
    (('schema_version = 1', 'schema_version = 2'), "schema_version", "not supported"),
    (('[states.x]', '[states.lambda]'), "states.lambda", "not a valid name"),
    (('[controls.u]', '[controls.sqrt]'), "controls.sqrt", "reserved"),
    (('derivative = "-k*x + u"', 'derivative = "-k*x + v"'), "states.x.derivative", "unknown name 'v'; declared"),
    # a name the file declares in another case, or nearly (a blind check's Cl for the clearance CL)
    (('derivative = "-k*x + u"', 'derivative = "-K*x + u"'), "states.x.derivative",
     "unknown name 'K' (did you mean 'k'?); declared names:"),
    (('derivative = "-k*x + u"', 'derivative = "-k*x + u"\nexact = "yes"'), "states.x.exact", "boolean"),
])
def test_invalid_files_name_the_key(change, path, words):
    err = _error(MINIMAL.replace(*change))
    assert err.path == path and words in err.message and err.line is not None


def test_json_and_toml_give_the_same_model_and_a_dump_round_trips():
    spec, _ = read_model_file(TANKS)
    doc = spec.model_dump(mode="json", exclude_none=True)
    again = validate_model_file(json.loads(json.dumps(doc)))
    assert again == spec
    a = build_file_model(spec).model
    b = load_model(json.dumps(doc), "json").model
    assert a.structure_key() == b.structure_key()


def test_exported_json_schema_is_current():
    stored = json.loads(SCHEMA_FILE.read_text())
    assert stored == json.loads(json.dumps(json_schema())), (
        "core/models/model_file.schema.json is stale: run python -m semidae.core.models.model_file")


# ----------------------------------------------------------------------------- same model as the Python API
def test_file_and_python_api_give_identical_kernels_and_trajectories():
    fm = load_model(TANKS)
    hand = torricelli_tanks()  # the same model written with the Python API
    assert fm.model.structure_key() == hand.structure_key()
    assert fm.model.kernel_specs("index1") == hand.kernel_specs("index1")
    rng = np.random.default_rng(3)
    w = rng.normal(size=10)
    for m in (fm.model, hand):
        m.modules["outflow"].set_params(w)
    u = np.repeat(rng.uniform(2, 8, 26), 4)[:101]
    sel_a = fm.model.select(modules=["outflow"], constants=["k1", "offset"])
    sel_b = hand.select(modules=["outflow"], constants=["k1", "offset"])
    for backend in ("numpy", "auto"):
        a = simulate(fm.model, u, [5.0, 4.0], h=4.0, parameters=sel_a, backend=backend)
        b = simulate(hand, u, [5.0, 4.0], h=4.0, parameters=sel_b, backend=backend)
        np.testing.assert_array_equal(a.y, b.y)
        np.testing.assert_array_equal(a.channel("y_V"), b.channel("y_V"))
        np.testing.assert_array_equal(a.channel_sensitivity("y_V"), b.channel_sensitivity("y_V"))


def test_output_sensitivities_match_finite_differences():
    fm = load_model(TANKS)
    m = fm.model
    m.modules["outflow"].set_params(np.linspace(-1, 1, 10))
    u = np.repeat([3.0, 6.0, 4.5, 7.0, 2.0], 10)
    sel = m.select(modules=["outflow"], constants=["k1", "k3", "offset"])
    tr = simulate(m, u, [5.0, 4.0], h=4.0, parameters=sel, initial_state_parameters=(1,), backend="numpy")
    S = tr.channel_sensitivity("y_V")[0]
    theta = m.parameter_vector(sel)
    eps = 1e-6
    for j in (0, 9, 10, 11, 12):
        th = theta.copy()
        th[j] += eps
        m.set_parameter_vector(sel, th)
        up = simulate(m, u, [5.0, 4.0], h=4.0, backend="numpy").channel("y_V")[0]
        th[j] -= 2 * eps
        m.set_parameter_vector(sel, th)
        down = simulate(m, u, [5.0, 4.0], h=4.0, backend="numpy").channel("y_V")[0]
        m.set_parameter_vector(sel, theta)
        # central differences: error O(eps^2 * y''') plus Newton noise / eps
        np.testing.assert_allclose(S[:, j], (up - down) / (2 * eps), rtol=1e-5, atol=1e-6)
    up = simulate(m, u, [5.0, 4.0 + eps], h=4.0, backend="numpy").channel("y_V")[0]
    down = simulate(m, u, [5.0, 4.0 - eps], h=4.0, backend="numpy").channel("y_V")[0]
    np.testing.assert_allclose(S[:, -1], (up - down) / (2 * eps), rtol=1e-5, atol=1e-6)


def test_alternative_adds_its_term_and_parameters():
    base = load_model(TANKS).model
    alt = load_model(TANKS, alternatives=["overflow"]).model
    assert [c.name for c in alt.constants][-2:] == ["overflow_level", "overflow_gain"]
    alt.set_constant("overflow_gain", 0.1)
    t, y, z, u = np.zeros(1), np.array([[11.0, 3.0]]), np.zeros((1, 0)), np.array([[5.0]])
    diff = alt.evaluate(t, y, z, u).f - base.evaluate(t, y, z, u).f
    np.testing.assert_allclose(diff, [[0.0, 0.1 * (11.0 - 10.0)]], rtol=1e-14)
    with pytest.raises(ModelFileError, match="unknown alternative"):
        load_model(TANKS, alternatives=["leak"])


def test_declared_bounds_are_the_interval_every_fit_keeps_to():
    """A constant's bounds reach the model (SI), so training's projected LM keeps a fitted value
    inside them: data that want k = -0.3 get k at the bound's edge, not beyond it."""
    from semidae.core.learning.train import Objective, Recorded, levenberg_marquardt

    text = MINIMAL.replace('k = { value = 0.5, unit = "1/s" }', 'k = { value = 0.5, unit = "1/s", bounds = [0.0, 2.0] }')
    fm = build_file_model(*read_model_file(text, "toml"))
    (k,) = fm.model.constants
    assert (k.low, k.high) == (0.0, 2.0)
    t = np.arange(51) * 0.1
    rec = Recorded("grow", 0.0, 0.1, None, {"x_m": np.exp(0.3 * t)}, np.zeros((51, 1)))  # x' = +0.3 x
    obj = Objective(fm.model, fm.setup, fm.model.select(constants=["k"]), [rec], sigma={"x_m": 0.01})
    res = levenberg_marquardt(obj, obj.initial_theta(), max_iterations=30)
    assert 0.0 < res.theta[0] < 0.05  # pressed against the lower bound, never below it


@pytest.mark.parametrize("backend", ["numpy", "native"])
def test_a_saturation_of_a_saturation_prints_and_differentiates(backend):
    """min(min(x + offset, 10), y_max): SymPy makes the outer comparison an ITE of the inner
    Piecewise and joins per-point with constant-only conditions; both kernels must print it and
    give the exact sensitivity to y_max (1 where the outer clip holds, 0 elsewhere)."""
    text = MINIMAL.replace('k = { value = 0.5, unit = "1/s" }',
                           'k = { value = 0.5, unit = "1/s" }\ny_max = { value = 3.0, unit = "m" }')
    text += '[outputs.y]\nunit = "m"\nequation = "min(min(x, 10), y_max)"\n'
    fm = build_file_model(*read_model_file(text, "toml"))
    u = np.full((1, 40, 1), 4.0)  # x rises from 1 towards 8 through y_max = 3
    tr = simulate(fm.model, u, fm.setup.y0[None], h=0.1, parameters=fm.model.select(constants=["y_max"]),
                  backend=backend)
    y, x = tr.channel("y_m")[0], tr.y[0, :, 0]
    np.testing.assert_allclose(y, np.minimum(x, 3.0), rtol=0, atol=1e-15)
    np.testing.assert_array_equal(tr.channel_sensitivity("y_m")[0, :, 0], (x > 3.0).astype(float))


# ----------------------------------------------------------------------------- the vehicle as a model file
@pytest.mark.slow
@pytest.mark.parametrize("alternatives, gravity, forms", [((), "spherical", ("baumgarte",)),
                                                          (("j2",), "j2", ("baumgarte",))])
def test_shipped_reentry_file_reproduces_the_python_model(alternatives, gravity, forms, built):
    """core/models/reentry.toml against build_reentry(): same trajectories to rounding (the
    expressions are the same, only their evaluation order differs), J2 as a named alternative."""
    from semidae.core.data.signals import make_signal
    from semidae.core.models.model_builder import BUILTIN
    from semidae.core.models.reentry import PAPER_BETA0_DEG, ReentryPhysics, initial_state_si

    alpha = np.radians(make_signal("steps", 200, seed=3, low_deg=38, high_deg=65, hold_min_s=1, hold_max_s=5,
                                   dt_s=0.2))
    fm = load_model(BUILTIN["reentry"], alternatives=alternatives)
    assert [v.column for v in fm.model.variables[0]] == ["H_m", "xi_deg", "lambda_deg", "V_mps", "gamma_deg", "A_deg"]
    ref = built.reentry(ReentryPhysics(gravity=gravity))
    np.testing.assert_allclose(fm.setup.y0, initial_state_si(), rtol=1e-15)
    for form in forms:
        a = simulate(fm.model, alpha, fm.setup.y0, t0=fm.setup.t0_s, h=fm.setup.dt_s, form=form,
                     z0_guess=fm.setup.z0_guess[None])
        b = simulate(ref, alpha, initial_state_si(), t0=419.0, h=0.2, form=form,
                     z0_guess=np.radians([[PAPER_BETA0_DEG]]))
        np.testing.assert_allclose(a.y, b.y, rtol=1e-12, atol=0)
        np.testing.assert_allclose(a.z, b.z, rtol=1e-12, atol=0)
