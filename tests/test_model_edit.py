"""Model-file edits (core/models/model_edit.py): each returns a new valid file, never mutates,
rewrites names on the syntax tree, and builds a model whose equations are the edited ones
(checked numerically against the nominal model at random points)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from semidae.core.models import model_edit as me
from semidae.core.models.model_builder import build_file_model
from semidae.core.models.model_file import ModelFileError, read_model_file

SUPPORT = Path(__file__).parent / "support"


@pytest.fixture(scope="module")
def tanks():
    return read_model_file(SUPPORT / "torricelli.toml")[0]


def _rhs(spec, y, u, t=0.0):
    fm = build_file_model(spec)
    m = fm.model
    return m.evaluate(np.array([t]), np.atleast_2d(y), np.zeros((1, m.n_z)), np.atleast_2d(u)).f[0]


def _out(spec, y, u, t=0.0):
    m = build_file_model(spec).model
    return m.evaluate_outputs(np.array([t]), np.atleast_2d(y), np.zeros((1, m.n_z)), np.atleast_2d(u))[0]


def test_substitution_rewrites_names_on_the_syntax_tree_not_function_names():
    assert me.substitute_expression("-k1*sqrt(x1) + k4*u", {"u": "u_f"}) == "-k1 * sqrt(x1) + k4 * u_f"
    # the replacement keeps its grouping; a function name equal to a symbol is never touched
    assert me.substitute_expression("k*x", {"k": "a + b"}) == "(a + b) * x"
    assert me.substitute_expression("sqrt(sqrt)", {"sqrt": "2"}) == "sqrt(2)"
    assert me.names_in("where(t >= t_on, k1*x, 0)") == {"t", "t_on", "k1", "x"}


def test_an_edit_returns_a_new_file_and_leaves_the_original_untouched(tanks):
    before = tanks.model_dump(mode="json")
    edited = me.add_term(me.add_parameter(tanks, "d_x2", 0.01, "V/s"), "x2", "d_x2")
    assert tanks.model_dump(mode="json") == before
    assert edited is not tanks and "d_x2" in edited.constants and "d_x2" not in tanks.constants


def test_control_bias_substitution_moves_the_control_everywhere_slots_included(tanks):
    y, u = np.array([4.0, 3.0]), np.array([5.0])
    edited = me.substitute(me.add_parameter(tanks, "b_u", 0.7, "V"), {"u": "(u + b_u)"})
    np.testing.assert_allclose(_rhs(edited, y, u), _rhs(tanks, y, u + 0.7), rtol=1e-13)
    # a slot input that is substituted keeps the law's local name and gets the expression
    shifted = me.substitute(me.add_parameter(tanks, "dx", 0.5, "V"), {"x1": "(x1 + dx)"})
    assert shifted.slots["outflow"].inputs["x1"].expression == "x1 + dx"
    assert shifted.slots["outflow"].law == tanks.slots["outflow"].law
    f_sh, f_nom = _rhs(shifted, y, u), _rhs(tanks, y + [0.5, 0.0], u)
    np.testing.assert_allclose(f_sh, f_nom, rtol=1e-13)


def test_onset_step_in_a_constant_is_the_nominal_before_and_the_changed_value_after(tanks):
    e = me.add_parameter(me.add_parameter(tanks, "d_k3", 0.02, "V^0.5/s"), "t_on", 100.0, "s")
    e = me.substitute(e, {"k3": "(k3 + d_k3*where(t >= t_on, 1, 0))"})
    y, u = np.array([4.0, 3.0]), np.array([5.0])
    np.testing.assert_allclose(_rhs(e, y, u, t=50.0), _rhs(tanks, y, u), rtol=1e-13)
    changed = me.set_constants(tanks, {"k3": 0.07})
    np.testing.assert_allclose(_rhs(e, y, u, t=150.0), _rhs(changed, y, u), rtol=1e-13)


def test_output_scale_term_state_slot_and_alternative(tanks):
    y, u = np.array([4.0, 3.0]), np.array([5.0])
    scaled = me.scale_output(me.add_parameter(tanks, "s_y", 0.1), "y", "1 + s_y")
    np.testing.assert_allclose(_out(scaled, y, u), 1.1 * _out(tanks, y, u), rtol=1e-13)
    lag = me.add_state(me.add_parameter(me.substitute(tanks, {"u": "u_f"}), "T_u", 8.0, "s"),
                       "u_f", "(u - u_f)/T_u", 2.0, unit="V", estimate=True, sigma=3.0)
    fm = build_file_model(lag)
    assert [v.name for v in fm.model.variables[0]] == ["x1", "x2", "u_f"] and fm.estimated == (0, 1, 2)
    f = _rhs(lag, np.array([4.0, 3.0, 2.0]), u)
    np.testing.assert_allclose(f[2], (5.0 - 2.0) / 8.0, rtol=1e-13)
    np.testing.assert_allclose(f[:2], _rhs(tanks, y, np.array([2.0])), rtol=1e-13)
    alt = me.apply_alternative(me.set_constants(tanks, {}), "overflow")
    assert "overflow" not in alt.alternatives and {"overflow_level", "overflow_gain"} <= set(alt.constants)
    built = build_file_model(alt, alternatives=())
    nominal_with = build_file_model(tanks, alternatives=("overflow",))
    yy = np.array([11.0, 3.0])
    got = built.model.evaluate(np.zeros(1), yy[None], np.zeros((1, 0)), u[None]).f[0]
    want = nominal_with.model.evaluate(np.zeros(1), yy[None], np.zeros((1, 0)), u[None]).f[0]
    np.testing.assert_allclose(got, want, rtol=1e-13)
    slot = me.set_slot(tanks, "leak", {"unit": "V/s", "inputs": {"x2": {"range": [0.0, 12.0]}}, "law": "0",
                                       "neural": {"type": "rbf", "centers": 6, "scale": 0.01}})
    with_leak = me.add_term(slot, "x2", "leak")
    np.testing.assert_allclose(_rhs(with_leak, y, u), _rhs(tanks, y, u), rtol=1e-13)  # zero-start correction


def test_an_edit_that_breaks_the_file_names_the_key(tanks):
    with pytest.raises(ValueError, match="is not a state, an output"):
        me.add_term(tanks, "nope", "1")
    with pytest.raises(ValueError, match="already declared"):
        me.add_parameter(tanks, "x1", 1.0)
    broken = me.add_term(tanks, "x2", "undeclared_name")
    with pytest.raises(ModelFileError, match="states.x2.derivative"):
        build_file_model(broken)


def test_an_edited_file_round_trips_through_json_and_toml_free_validation(tanks, tmp_path):
    import json

    e = me.add_term(me.add_parameter(tanks, "bias_y", 0.2, "V"), "y", "bias_y")
    path = tmp_path / "model.json"
    path.write_text(json.dumps(e.model_dump(mode="json", exclude_none=True)))
    again, _ = read_model_file(path)
    assert again == e
    y, u = np.array([4.0, 3.0]), np.array([5.0])
    np.testing.assert_allclose(_out(again, y, u), _out(tanks, y, u) + 0.2, rtol=1e-13)


def test_a_recorded_state_gets_sensor_hypotheses_on_an_output_that_takes_over_its_column(tanks):
    """measure_state + the library's sensor hypotheses for a state recorded directly: at neutral
    the reading is the state itself; with a bias b and a scale s it is (1 + s)(x1 + b), on the
    state's CSV column; the model's equations do not change."""
    from semidae.core.diagnose import hypotheses as hy

    lib = {h.id: h for h in hy.library(tanks, 4.0, recorded=["x1"])}
    assert {"sensor_bias:x1", "sensor_scale:x1", "sensor_delay:x1"} <= set(lib)
    assert "sensor_bias:x2" not in lib  # not recorded
    both = lib["sensor_scale:x1"].edit(lib["sensor_bias:x1"].edit(tanks, None), None)
    assert set(both.outputs) == {"y", "x1_sensor"} and both.outputs["x1_sensor"].column == "x1_V"
    assert both.states["x1"].column == "x1_V_model"
    y, u = np.array([4.0, 3.0]), np.array([5.0])
    np.testing.assert_allclose(_rhs(both, y, u), _rhs(tanks, y, u), rtol=1e-15)
    np.testing.assert_allclose(_out(both, y, u), [_out(tanks, y, u)[0], 4.0], rtol=1e-15)
    set_ = me.set_constants(both, {"bias_x1": 0.3, "scale_x1": 0.02})
    np.testing.assert_allclose(_out(set_, y, u)[1], 1.02 * (4.0 + 0.3), rtol=1e-14)
    fm = build_file_model(set_)
    assert hy.channel_column(fm.model, "x1") == "x1_V_model" and hy.channel_column(fm.model, "x1_sensor") == "x1_V"
