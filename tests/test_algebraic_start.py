"""The consistent algebraic start of a model file: the file's ``guess`` reaches every simulation
(training and diagnosis objectives included), and a singular dG/dz is a NewtonError that says so.

tests/support/vessel.toml: m_out |m_out| = Cv² (p − p_atm) p has dG/dz = 2|m_out| = 0 at the
zero start; from the file's guess 0.3 kg/s Newton converges to Cv √((p − p_atm) p).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from semidae.core.data.model_truth import random_steps, recording
from semidae.core.diagnose.model_fit import Setting, objective_for
from semidae.core.learning.train import recorded_from
from semidae.core.models.model_builder import load_model
from semidae.core.numerics.dae import NewtonError

VESSEL = Path(__file__).parent / "support" / "vessel.toml"


@pytest.fixture(scope="module")
def vessel():
    return load_model(VESSEL)


def test_a_singular_start_is_a_newton_error_naming_the_guess(vessel):
    m = vessel.model
    y = vessel.setup.y0[None]
    with pytest.raises(NewtonError, match="singular.*guess"):
        m.solve_algebraic(np.zeros(1), y, np.array([[0.3]]), np.zeros((1, 1)))
    z = m.solve_algebraic(np.zeros(1), y, np.array([[0.3]]), vessel.setup.z0_guess[None])
    p, p_atm, cv = 300.0, 101.3, 1e-3
    assert z[0, 0] == pytest.approx(cv * np.sqrt((p - p_atm) * p), rel=1e-12)


def test_objectives_start_the_algebraic_solve_at_the_files_guess(vessel):
    u = random_steps(vessel, 120, 1, hold=30)
    rec = recording(vessel.spec, vessel, u, 3, "est")
    cols = [c for c in rec.columns if c not in ("t", "m_in_kgps")]
    recs = [recorded_from(rec, cols, vessel.model)]
    setting = Setting(vessel.spec, recs, dict(vessel.sigma))
    _, _, obj = objective_for(setting, [])
    r, _ = obj.residuals(obj.initial_theta())
    # the right model with its true initial state: residuals are the noise, χ² ≈ K ± 5√(2K)
    K = r.size - obj.n_params  # minus the initial-state prior rows
    assert abs(float(r @ r) - K) < 5 * np.sqrt(2 * K)


def test_the_compiled_start_is_the_numpy_start_and_its_failure_the_numpy_error(vessel):
    """simulate() solves the consistent start in the C loop (a call's fixed cost): from the file's
    guess it is the NumPy path's start to Newton's tolerance (1e-14 relative, the stopping rule of
    both); from the singular zero guess the C loop fails at step 0 and the NumPy path raises its
    NewtonError, naming the guess."""
    from semidae.core.flayer import native
    from semidae.core.flayer.simulate import simulate

    if not native.available():
        pytest.skip("no C compiler")
    m, setup = vessel.model, vessel.setup
    u = np.full((1, 11, 1), 0.3)
    starts = {b: simulate(m, u, setup.y0, h=setup.dt_s, z0_guess=setup.z0_guess[None], backend=b).z[0, 0]
              for b in ("native", "numpy")}
    assert np.allclose(starts["native"], starts["numpy"], rtol=1e-14, atol=0)
    with pytest.raises(NewtonError, match="singular.*guess"):
        simulate(m, u, setup.y0, h=setup.dt_s, z0_guess=np.zeros((1, 1)), backend="auto")
