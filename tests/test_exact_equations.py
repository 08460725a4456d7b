"""Kinematic identities and equations marked ``exact`` get no unknown-term hypotheses
(core/diagnose/hypotheses.py: is_identity, exact_equations; docs/model-file.md, key ``exact``)."""

from __future__ import annotations

from pathlib import Path

import pytest

from semidae.core.diagnose import hypotheses as hy
from semidae.core.models import model_edit as me
from semidae.core.models.model_file import ModelFileError, read_model_file, validate_model_file

SUPPORT = Path(__file__).parent / "support"
EXAMPLES = Path(__file__).parents[1] / "examples"


def _spec(path: Path):
    return read_model_file(path)[0]


def _doc(spec) -> dict:
    return spec.model_dump(mode="json", exclude_none=True)


def test_a_state_equal_to_another_state_is_an_identity_and_gets_no_unknown_term():
    cart = _spec(SUPPORT / "cart.toml")  # x' = v, v' = (F - k*x - c*v)/m
    assert hy.is_identity(cart, "x") and not hy.is_identity(cart, "v")
    assert hy.exact_equations(cart) == ["x"]
    ids = {h.id for h in hy.library(cart, 0.02)}
    assert "additive:v" in ids and "additive:x" not in ids


def test_the_examples_identities_are_found_and_nothing_with_a_constant_or_control_is():
    pend = _spec(EXAMPLES / "pendulum" / "pendulum.toml")  # px' = vx, py' = vy
    assert hy.exact_equations(pend) == ["px", "py"]
    air = _spec(EXAMPLES / "aircraft" / "aircraft.toml")  # theta' = q
    assert hy.exact_equations(air) == ["theta"]
    tanks = _spec(EXAMPLES / "cascaded_tanks" / "tanks.toml")
    assert hy.exact_equations(tanks) == []


@pytest.mark.parametrize("rhs, identity", [
    ("v", True), ("-v", True), ("(v)", True), ("vel", True),  # vel: a definition that is v
    ("2*v", False), ("v + 0", False), ("F", False), ("k", False), ("gain", False),  # gain: a definition k*v
])
def test_the_identity_rule_on_right_hand_sides(rhs, identity):
    doc = _doc(_spec(SUPPORT / "cart.toml"))
    doc["definitions"] = {"vel": "v", "gain": "k*v"}
    doc["states"]["x"]["derivative"] = rhs
    assert hy.is_identity(validate_model_file(doc), "x") is identity


def test_the_file_can_mark_any_equation_exact_or_open_an_identity():
    doc = _doc(_spec(SUPPORT / "cart.toml"))
    doc["states"]["v"]["exact"] = True
    doc["states"]["x"]["exact"] = False
    spec = validate_model_file(doc)
    assert hy.exact_equations(spec) == ["v"]
    ids = {h.id for h in hy.library(spec, 0.02)}
    assert "additive:x" in ids and "additive:v" not in ids
    # an edit keeps the mark
    assert me.add_term(spec, "v", "1").states["v"].exact is True


def test_a_bad_exact_value_is_refused_naming_the_key_and_line(tmp_path):
    text = (SUPPORT / "cart.toml").read_text().replace('derivative = "v"\n', 'derivative = "v"\nexact = "yes"\n')
    path = tmp_path / "cart.toml"
    path.write_text(text)
    with pytest.raises(ModelFileError) as err:
        read_model_file(path)
    line = next(i + 1 for i, ln in enumerate(text.splitlines()) if ln.startswith("exact"))
    assert err.value.path == "states.x.exact" and err.value.line == line and "boolean" in str(err.value)
