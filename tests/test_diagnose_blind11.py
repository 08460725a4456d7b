"""What the blind checks of branch blind11 (systems written for the check: a pH neutralisation
reactor with its pH algebraic, a magnetic levitation loop, a hydraulic cylinder with Coulomb
friction, a quadrotor's altitude near the ground, a greenhouse with a slow humidity sensor) found,
on small synthetic cases.

- **A model file writing exact numbers (``log(10)``, ``sqrt(2)``, ``pi/2``) did not compile**: the
  pH reactor writes 10^−pH as ``exp(-log(10)*pH)``; SymPy's C99 printer writes ``log(10)`` as
  ``M_LN10``, a POSIX constant that glibc's math.h leaves undeclared under ``-std=c99``, and
  ``semidae model check`` and every simulation stopped with a gcc error. The generated C now
  defines every such constant (``native.MATH_MACROS``).
"""

from __future__ import annotations

import numpy as np
import pytest

from semidae.core.flayer import native
from semidae.core.flayer.simulate import simulate

EXACT_NUMBERS = """
schema_version = 1
name = "exact_numbers"
[states.x]
derivative = "-log(10)*x + sqrt(2)*u + 0*pi/2"
[controls.u]
range = [0.0, 2.0]
[outputs.y]
equation = "x/sqrt(2) + log(2) - log(2)"
sigma = 0.01
[initial_state]
x = 0.0
[integrator]
dt_s = 0.05
"""


@pytest.mark.skipif(not native.available(), reason="no C compiler")
def test_exact_numbers_in_a_model_file_compile_and_match_the_solution(built, tmp_path):
    """x' = −ln 10 x + √2 u from x(0) = 0 under u = 1: x(t) = √2/ln 10 (1 − e^(−ln 10 t)). The
    compiled loop must build (before: gcc "'M_LN10' undeclared") and follow the solution to the
    Radau IIA error of a 0.05 s step (order 5: ~1e-9 here, far below the 1e-6 asserted)."""
    path = tmp_path / "exact.toml"
    path.write_text(EXACT_NUMBERS)
    fm = built.model_file(path)
    assert native.library(fm.model, fm.setup.form) is not None
    n = 40
    traj = simulate(fm.model, np.ones(n + 1), np.zeros(1), h=0.05, backend="native")
    t = 0.05 * np.arange(n + 1)
    exact = np.sqrt(2) / np.log(10) * (1 - np.exp(-np.log(10) * t))
    np.testing.assert_allclose(np.asarray(traj.y)[0, :, 0], exact, atol=1e-6)


ALGEBRAIC = """
schema_version = 1
name = "algebraic_incidence"
[states.x]
derivative = "-x + z1"
[algebraic.z1]
guess = 0.0
[algebraic.z2]
guess = 0.0
[algebraic.z3]
guess = 0.0
[algebraic_equations]
{equations}
[controls.u]
range = [0.0, 1.0]
[outputs.y]
equation = "x"
sigma = 0.01
[initial_state]
x = 0.0
[integrator]
dt_s = 0.1
"""


@pytest.mark.parametrize("equations, message", [
    ('g1 = "z1 - u"\ng2 = "x - u"\ng3 = "z1 + z2 + z3"', "algebraic_equations.g2: uses none of the algebraic variables"),
    ('g1 = "z1 - u"\ng2 = "z1 - x"\ng3 = "z1 + z2 + z3"', "unpaired: g2"),
])
def test_algebraic_equations_that_cannot_determine_their_variables_are_refused(built, tmp_path, equations, message):
    """Before: accepted, then "dG/dz is singular at z = … (start the solve elsewhere)" at the
    consistent solve, which no start can cure. Now refused when the file is read, naming the
    equation (and so its line): an equation without algebraic variables, or (z2, z3 used by g3
    alone) no pairing of each variable with an equation using it."""
    from semidae.core.models.model_file import ModelFileError

    path = tmp_path / "alg.toml"
    path.write_text(ALGEBRAIC.format(equations=equations))
    with pytest.raises(ModelFileError, match=message) as err:
        built.model_file(path)
    assert err.value.line is not None


def test_a_structurally_sound_algebraic_system_still_builds(built, tmp_path):
    """z1 = u, z2 = z1 − x, z3 = −z1 − z2: each variable paired with an equation (lower triangular)."""
    path = tmp_path / "alg.toml"
    path.write_text(ALGEBRAIC.format(equations='g1 = "z1 - u"\ng2 = "z2 - z1 + x"\ng3 = "z1 + z2 + z3"'))
    fm = built.model_file(path)
    assert fm.model.n_z == 3


ONE_ROOT = """
schema_version = 1
name = "one_root"
[states.x]
derivative = "-x + z"
[algebraic.z]
guess = {guess}
range = [{low}, 14.0]
[algebraic_equations]
g = "z - 4.76 - 0*u"
[controls.u]
range = [0.0, 1.0]
[outputs.y]
equation = "x"
sigma = 0.01
[initial_state]
x = 0.0
[integrator]
dt_s = 0.1
"""


def test_a_guess_outside_its_range_is_refused_naming_the_key(built, tmp_path):
    """Before: "consistent algebraic variables not found at t = 0 s (last correction …)"."""
    from semidae.core.models.model_file import ModelFileError

    path = tmp_path / "root.toml"
    path.write_text(ONE_ROOT.format(guess=15.0, low=0.0))
    with pytest.raises(ModelFileError, match=r"algebraic\.z\.guess: guess 15 is outside"):
        built.model_file(path)


@pytest.mark.parametrize("low, problem", [(0.0, False), (6.0, True)])
def test_the_model_check_names_a_consistent_value_outside_its_range(built, tmp_path, low, problem):
    """The root z = 4.76 of 0 = z − 4.76 lies outside a declared range [6, 14]: before, "model
    check: ok", then every compiled simulation stopped at its first algebraic solve."""
    from semidae.core.interfaces.cli_model import model_report

    path = tmp_path / "root.toml"
    path.write_text(ONE_ROOT.format(guess=7.0, low=low))
    _, problems = model_report(built.model_file(path))
    assert any("outside its declared range [6, 14]" in p for p in problems) is problem, problems


def test_a_column_differing_only_by_case_is_suggested(built, tmp_path):
    """'QA_Lps' for 'qa_Lps': difflib's ratio is 0.67, under the hint's 0.75: no suggestion before."""
    from semidae.core.data.recordings import model_schema, read_recording

    path = tmp_path / "alg.toml"
    path.write_text(ONE_ROOT.format(guess=7.0, low=0.0).replace("[controls.u]", "[controls.qa]\nunit = \"L/s\"")
                    .replace("0*u", "0*qa"))
    csv = tmp_path / "rec.csv"
    csv.write_text("t,QA_Lps,y\n0,0.5,0.1\n0.1,0.5,0.2\n")
    with pytest.raises(ValueError, match=r"unknown column 'QA_Lps' \(did you mean 'qa_Lps'\?\)"):
        read_recording(csv, schema=model_schema(built.model_file(path).model))
