"""Run a described model on a control sequence: the one entry the CLI and the jobs share.

Boundary in, boundary out: α in degrees, times in seconds, every channel of docs/vehicle.md's
recording schema out (observation offsets of the description applied, so the output is what
the sensors of the described model would record).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from semidae.core.common.progress import Progress
from semidae.core.numerics.dae import DEG
from semidae.core.models.reentry import PAPER_BETA0_DEG, paper_model
from semidae.core.models.setup import Setup

if TYPE_CHECKING:
    from semidae.core.models.description import ModelDescription
from semidae.core.flayer.simulate import Trajectory, simulate
from semidae.core.kernels.symbolic import SymbolicDAE

from semidae.core.common.limits import MAX_STEPS  # refuse absurd requests before allocating for them


@dataclass(frozen=True)
class SimulationResult:
    """Columns (boundary units, ``t`` first) of each trajectory, the trajectory, β0 solved and the paper's."""

    columns: list[dict[str, np.ndarray]]
    trajectory: Trajectory
    beta0_deg: list[float]
    beta0_paper_deg: float = PAPER_BETA0_DEG


def check_controls(alpha_deg: np.ndarray) -> np.ndarray:
    """α rows as an array (B, N+1) in degrees; ValueError naming the problem."""
    a = np.asarray(alpha_deg, dtype=float)
    if a.ndim == 1:
        a = a[None]
    if a.ndim != 2 or a.shape[1] < 2:
        raise ValueError(f"alpha_deg needs at least 2 rows (one step); got shape {np.shape(alpha_deg)}")
    if a.shape[1] - 1 > MAX_STEPS:
        raise ValueError(f"steps: {a.shape[1] - 1} exceeds the limit {MAX_STEPS}")
    bad = ~np.isfinite(a)
    if bad.any():
        raise ValueError(f"alpha_deg row {int(np.argwhere(bad)[0][1])}: not a finite number")
    if np.abs(a).max() > 90:
        raise ValueError(f"alpha_deg row {int(np.argmax(np.abs(a).max(0) > 90))}: |alpha| must be <= 90 deg")
    return a


def simulate_model(
    model: SymbolicDAE,
    setup: Setup,
    alpha_deg: np.ndarray,
    *,
    progress: Progress | None = None,
    **overrides,
) -> SimulationResult:
    """Simulate B control sequences (B, N+1) in degrees with the model and its setup.

    ``overrides`` may replace ``t0_s``, ``dt_s``, ``stages``, ``form`` and ``y0`` of the setup.
    """
    a = check_controls(alpha_deg)
    t0 = overrides.get("t0_s", setup.t0_s)
    dt = overrides.get("dt_s", setup.dt_s)
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt: the step must be positive, got {dt}")
    tr = simulate(model, a[:, :, None] * DEG, overrides.get("y0", setup.y0), t0=t0, h=dt,
                  stages=overrides.get("stages", setup.stages), form=overrides.get("form", setup.form),
                  progress=progress)
    from semidae.core.data.recordings import OUTPUT_ORDER

    cols = []
    for b in range(a.shape[0]):
        c = {k: v for k, v in tr.columns(b).items() if k in OUTPUT_ORDER}
        for ch, off in setup.observation_offsets.items():
            c[ch] = c[ch] + off
        cols.append(c)
    return SimulationResult(cols, tr, [float(tr.z[b, 0, 0] / DEG) for b in range(a.shape[0])])


def simulate_description(desc: ModelDescription | None, alpha_deg: np.ndarray, **overrides) -> SimulationResult:
    """Build the described model (None: the paper's, :func:`~semidae.core.models.reentry.paper_model`)
    and simulate (see :func:`simulate_model`)."""
    if desc is None:
        model, setup = paper_model()
    else:
        from semidae.core.models.description import build_model

        model, setup = build_model(desc)
    return simulate_model(model, setup, alpha_deg, **overrides)
