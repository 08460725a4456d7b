"""Model-file alternatives of every kind (core/models/model_file.py AlternativeSpec): parameters,
added terms, substitutions, replaced slot laws, scaled equations/definitions and added states.

Each alternative switched on (:func:`~semidae.core.models.model_edit.apply_alternative`, or by
name in :func:`~semidae.core.models.model_builder.build_file_model`) must give the same equations
as a hand-written file of the alternative physics: right-hand sides and outputs compared at
random points to rtol 1e-13 (rounding only: both sides are the same expression up to
reassociation), and a short simulation to rtol 1e-11 (the Newton iterations of both kernels stop
on the same tolerance; the equations agree to rounding so the trajectories agree far tighter).
"""

from __future__ import annotations

import numpy as np
import pytest

from semidae.core.flayer.simulate import simulate
from semidae.core.models import model_edit as me
from semidae.core.models.model_builder import build_file_model
from semidae.core.models.model_file import ModelFileError, read_model_file

BASE = '''
schema_version = 1
name = "tanks"

[states.x1]
unit = "V"
range = [0.0, 12.0]
derivative = "-outflow + k4*u"

[states.x2]
unit = "V"
range = [0.0, 12.0]
derivative = "{x2}"

[controls.u]
unit = "V"
range = [0.0, 10.0]

[outputs.y]
unit = "V"
equation = "{y}"
sigma = 0.05

[constants]
k1 = {{ value = 0.05, unit = "V^0.5/s" }}
k2 = {{ value = 0.06, unit = "V^0.5/s" }}
k3 = {{ value = 0.04, unit = "V^0.5/s" }}
k4 = {{ value = 0.03, unit = "1/s" }}
offset = {{ value = 0.1, unit = "V" }}
{extra_constants}

[slots.outflow]
unit = "V/s"
inputs.x1 = {{ range = [0.0, 12.0]{input_expr} }}
law = "{law}"

[definitions]
inflow2 = "{inflow2}"

[initial_state]
x1 = 5.0
x2 = 4.0
{extra_initial}

[integrator]
dt_s = 4.0
stages = 3
{extra}
'''
NOMINAL = dict(x2="inflow2 - k3*sqrt(x2)", y="x2 + offset", extra_constants="", input_expr="",
               law="k1*sqrt(x1)", inflow2="k2*sqrt(x1)", extra_initial="", extra="")

ALTERNATIVES = '''
[alternatives.pump_lag]
description = "the pump reaches its voltage through a first-order lag u_f' = (u - u_f)/T_pump"
parameters.T_pump = { value = 12.0, unit = "s" }
substitute.u = "u_f"
states.u_f = { unit = "V", derivative = "(u - u_f)/T_pump", initial = 2.5, follows = "u" }

[alternatives.turbulent]
description = "the upper outlet follows a power law of the level instead of Torricelli's square root"
parameters.outflow_exponent = { value = 0.62, unit = "1" }
law.outflow = "k1*x1**outflow_exponent"

[alternatives.inflow_loss]
description = "a share of the flow between the tanks is lost"
parameters.inflow_share = { value = 0.9, unit = "1" }
scale.inflow2 = "inflow_share"

[alternatives.slow_x2]
description = "the lower tank's equation scaled (its cross-section wrong)"
parameters.area_ratio = { value = 1.25, unit = "1" }
scale.x2 = "1/area_ratio"
add.y = "0.02*x1"

[alternatives.leaky_k3]
description = "the lower outflow coefficient depends on the level"
parameters.k3_slope = { value = 0.003, unit = "V^-0.5/s" }
substitute.k3 = "k3 + k3_slope*x2"
'''

HAND = {  # the hand-written file of each alternative's physics
    "pump_lag": dict(NOMINAL, x2="inflow2 - k3*sqrt(x2)", extra_constants='T_pump = { value = 12.0, unit = "s" }',
                     extra_initial="u_f = 2.5",
                     extra='[states.u_f]\nunit = "V"\nderivative = "(u - u_f)/T_pump"\n'),
    "turbulent": dict(NOMINAL, extra_constants='outflow_exponent = { value = 0.62, unit = "1" }',
                      law="k1*x1**outflow_exponent"),
    "inflow_loss": dict(NOMINAL, extra_constants='inflow_share = { value = 0.9, unit = "1" }',
                        inflow2="inflow_share*k2*sqrt(x1)"),
    "slow_x2": dict(NOMINAL, extra_constants='area_ratio = { value = 1.25, unit = "1" }',
                    x2="(inflow2 - k3*sqrt(x2))/area_ratio", y="x2 + offset + 0.02*x1"),
    "leaky_k3": dict(NOMINAL, extra_constants='k3_slope = { value = 0.003, unit = "V^-0.5/s" }',
                     x2="inflow2 - (k3 + k3_slope*x2)*sqrt(x2)"),
}


def _text(fields: dict, alternatives: str = "") -> str:
    return BASE.format(**fields) + alternatives


@pytest.fixture(scope="module")
def nominal():
    return read_model_file(_text(NOMINAL, ALTERNATIVES), "toml")[0]


def _hand(name: str):
    text = _text(HAND[name])
    if name == "pump_lag":  # the pump's u reaches x1 through u_f
        text = text.replace('derivative = "-outflow + k4*u"', 'derivative = "-outflow + k4*u_f"')
    return read_model_file(text, "toml")[0]


def _points(n_y: int, rng) -> tuple[np.ndarray, np.ndarray]:
    return rng.uniform(0.5, 11.0, (16, n_y)), rng.uniform(0.0, 10.0, (16, 1))


def _compare(a, b, rng):
    ma, mb = a.model, b.model
    assert [v.name for v in ma.variables[0]] == [v.name for v in mb.variables[0]]
    assert sorted(c.name for c in ma.constants) == sorted(c.name for c in mb.constants)
    y, u = _points(ma.n_y, rng)
    t = np.zeros(len(y))
    z = np.zeros((len(y), 0))
    np.testing.assert_allclose(ma.evaluate(t, y, z, u).f, mb.evaluate(t, y, z, u).f, rtol=1e-13, atol=1e-300)
    np.testing.assert_allclose(ma.evaluate_outputs(t, y, z, u), mb.evaluate_outputs(t, y, z, u), rtol=1e-13)
    np.testing.assert_allclose(a.setup.y0, b.setup.y0, rtol=0)
    uu = np.where(np.arange(41) % 10 < 5, 8.0, 2.0)[:, None]
    ta = simulate(ma, uu, a.setup.y0, t0=0.0, h=a.setup.dt_s, stages=3, form=a.setup.form)
    tb = simulate(mb, uu, b.setup.y0, t0=0.0, h=b.setup.dt_s, stages=3, form=b.setup.form)
    np.testing.assert_allclose(ta.y, tb.y, rtol=1e-11)


@pytest.mark.parametrize("name", list(HAND))
def test_each_alternative_kind_equals_its_hand_written_model(nominal, name):
    rng = np.random.default_rng(7)
    applied = me.apply_alternative(nominal, name)
    assert name not in applied.alternatives and set(applied.alternatives) == set(nominal.alternatives) - {name}
    hand = _hand(name)
    _compare(build_file_model(applied), build_file_model(hand), rng)
    # switched on by name (CLI --alternative, job "alternatives") builds the same model
    by_name = build_file_model(nominal, alternatives=(name,))
    assert by_name.alternatives == (name,) and by_name.spec == nominal
    _compare(by_name, build_file_model(hand), rng)


def test_a_substitution_leaves_the_alternatives_own_expressions_and_slot_laws_local(nominal):
    lag = me.apply_alternative(nominal, "pump_lag")
    assert lag.states["x1"].derivative == "-outflow + k4 * u_f"
    assert lag.states["u_f"].derivative == "(u - u_f)/T_pump"  # the lag still sees the command u
    assert lag.initial_state["u_f"] == 2.5
    # two alternatives in sequence: the second sees the first's result
    both = me.apply_alternative(lag, "leaky_k3")
    f = build_file_model(both).model
    y, u = np.array([[4.0, 3.0, 6.0]]), np.array([[9.0]])
    got = f.evaluate(np.zeros(1), y, np.zeros((1, 0)), u).f[0]
    x1, x2, uf = y[0]
    np.testing.assert_allclose(got, [-0.05 * np.sqrt(x1) + 0.03 * uf, 0.06 * np.sqrt(x1) - (0.04 + 0.003 * x2)
                                     * np.sqrt(x2), (9.0 - uf) / 12.0], rtol=1e-13)


def test_the_nominal_file_is_untouched_and_unchanged_by_its_declared_alternatives(nominal):
    plain = read_model_file(_text(NOMINAL), "toml")[0]
    rng = np.random.default_rng(3)
    _compare(build_file_model(nominal), build_file_model(plain), rng)


@pytest.mark.parametrize("snippet, where", [
    ('substitute.nope = "1"', "alternatives.bad.substitute.nope: not a state, algebraic variable, control or constant"),
    ('law.inflow2 = "1"', "alternatives.bad.law.inflow2: not a slot with a law"),
    ('scale.k1 = "2"', "alternatives.bad.scale.k1: not a state, an output or a definition"),
    ('states.x1 = { derivative = "0", initial = 0 }', "already declared"),
    ('states.w = { derivative = "0", initial = 0, follows = "x1" }', "alternatives.bad.states.w.follows"),
    ('parameters.p = { value = 1 }', "at least one of add, substitute, law, scale or states"),
])
def test_a_wrong_alternative_is_refused_naming_its_key_and_line(snippet, where):
    text = _text(NOMINAL) + f'\n[alternatives.bad]\ndescription = "wrong"\n{snippet}\n'
    with pytest.raises(ModelFileError) as err:
        read_model_file(text, "toml")
    line = text.split("\n").index(snippet) + 1 if "at least" not in where else None
    assert where in str(err.value)
    if line is not None and "already declared" not in where:
        assert err.value.line == line, str(err.value)


@pytest.mark.parametrize("snippet, key", [
    ('law.outflow = "k1*sqrt(x1) + undeclared"', "alternatives.bad.law.outflow"),
    ('scale.x2 = "__import__(1)"', "alternatives.bad.scale.x2"),
    ('states.w = { derivative = "w.real", initial = 0 }', "alternatives.bad.states.w.derivative"),
    ('substitute.u = "lambda: 1"', "alternatives.bad.substitute.u"),
])
def test_an_alternative_expression_is_parsed_never_executed_and_errors_name_its_line(snippet, key):
    text = _text(NOMINAL) + f'\n[alternatives.bad]\ndescription = "wrong"\n{snippet}\n'
    spec, src = read_model_file(text, "toml")
    with pytest.raises(ModelFileError) as err:  # even while the alternative is off
        build_file_model(spec, src)
    assert err.value.path == key and err.value.line == text.split("\n").index(snippet) + 1, str(err.value)


# ----------------------------------------------------------------------------- the vehicle's alternatives
@pytest.fixture(scope="module")
def reentry():
    from semidae.core.models.model_builder import BUILTIN

    return read_model_file(BUILTIN["reentry"])[0]


def _vehicle_points(n: int = 8, lag: bool = False):
    rng = np.random.default_rng(11)
    y = np.column_stack([rng.uniform(60e3, 80e3, n), np.radians(rng.uniform(150, 200, n)),
                         np.radians(rng.uniform(20, 45, n)), rng.uniform(5500, 7500, n),
                         np.radians(rng.uniform(-3, 0, n)), np.radians(rng.uniform(40, 90, n))])
    if lag:
        y = np.column_stack([y, np.radians(rng.uniform(38, 65, n))])
    z = np.radians(rng.uniform(20, 80, (n, 1)))
    u = np.radians(rng.uniform(38, 65, (n, 1)))
    return 419.0 + rng.uniform(0, 80, n), y, z, u


def _f(model, t, y, z, u):
    return model.evaluate(t, y, z, u).f


def test_vehicle_actuator_lag_alternative_is_the_python_models_lag(reentry, built):
    from semidae.core.models.reentry import ReentryPhysics

    fm = build_file_model(reentry, alternatives=("actuator_lag",))
    assert [v.name for v in fm.model.variables[0]][-1] == "alpha_f" and fm.estimated == (6,)
    ref = built.reentry(ReentryPhysics(actuator_lag=True), constants={"actuator_time_constant": 0.3})
    t, y, z, u = _vehicle_points(lag=True)
    np.testing.assert_allclose(_f(fm.model, t, y, z, u), _f(ref, t, y, z, u), rtol=1e-13, atol=1e-300)


def test_vehicle_aero_scale_and_rotation_alternatives_are_the_python_models_constants(reentry, built):
    t, y, z, u = _vehicle_points()
    scaled = me.set_constants(me.apply_alternative(reentry, "aero_force_scale"), {"aero_scale": 1.02})
    ref = built.reentry(constants={"reference_area": 249.9092 * 1.02})
    np.testing.assert_allclose(_f(build_file_model(scaled).model, t, y, z, u), _f(ref, t, y, z, u), rtol=1e-13)
    # a nominal model without rotation, the alternative switches it back on at Earth's rate
    norot = me.set_constants(reentry, {"earth_rotation_rate": 0.0})
    on = build_file_model(norot, alternatives=("earth_rotation",)).model
    nominal = built.reentry()
    np.testing.assert_allclose(_f(on, t, y, z, u), _f(nominal, t, y, z, u), rtol=1e-13)
    assert not np.allclose(_f(build_file_model(norot).model, t, y, z, u), _f(nominal, t, y, z, u),
                           rtol=1e-6)


def _slot_law(spec, slot: str, x: np.ndarray) -> np.ndarray:
    """The slot's law (the file's text) at inputs ``x``, through the model-file expression parser."""
    import sympy as sp

    from semidae.core.kernels.expressions import parse_expression

    s = spec.slots[slot]
    (inp,) = s.inputs
    sym = sp.Symbol(inp, real=True)
    names = {inp: sym, **{n: sp.Float(c.value) for n, c in spec.constants.items()}}
    return sp.lambdify(sym, parse_expression(s.law, names), "numpy")(x)


def test_vehicle_us76_alternative_gives_the_standard_atmosphere_table(reentry):
    """US Standard Atmosphere 1976 (NOAA/NASA/USAF 1976, table I): ρ at 60, 65, 70, 75, 80 km
    geometric, five digits; the law in the file reproduces them to the table's rounding."""
    us76 = me.apply_alternative(reentry, "us76_atmosphere")
    H = np.array([60e3, 65e3, 70e3, 75e3, 80e3])
    table = np.array([3.0968e-4, 1.6321e-4, 8.2829e-5, 3.9921e-5, 1.8458e-5])
    np.testing.assert_allclose(_slot_law(us76, "density", H), table, rtol=6e-5)
    # the exponential law differs from it by several per cent at the ends of the flight's range
    assert np.max(np.abs(_slot_law(reentry, "density", H) / table - 1)) > 0.05


def test_vehicle_lift_ripple_alternative_is_the_papers_failure_law(reentry):
    from semidae.core.modules.laws import ExpressionLaw

    rip = me.set_constants(me.apply_alternative(reentry, "lift_ripple"), {"lift_ripple_amplitude": 0.0128})
    alpha = np.radians(np.linspace(38, 65, 28))
    want = ExpressionLaw("lift_failure", {"tau": 0.0128, "frequency": 80.0}).value(alpha[:, None]).ravel()
    np.testing.assert_allclose(_slot_law(rip, "lift_coefficient", alpha), want, rtol=1e-13)
    # the ripple starts at zero: the alternative's declared values are the nominal law
    np.testing.assert_allclose(_slot_law(me.apply_alternative(reentry, "lift_ripple"), "lift_coefficient", alpha),
                               _slot_law(reentry, "lift_coefficient", alpha), rtol=1e-15)
