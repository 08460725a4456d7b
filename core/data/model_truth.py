"""Synthetic recordings of a model file's truth (for tests and benchmarks): the truth is the nominal file
edited by :mod:`semidae.core.models.model_edit`, simulated on seeded random steps of the controls,
with Gaussian noise of the outputs' declared σ."""

from __future__ import annotations

import numpy as np

from semidae.core.data.recordings import Recording, model_schema
from semidae.core.flayer.simulate import simulate
from semidae.core.models.model_builder import build_file_model


def random_steps(fm, n: int, seed: int, hold: int = 8) -> np.ndarray:
    """(n + 1, n_u) controls in the file units: random levels in each control's range, held ``hold`` samples."""
    rng = np.random.default_rng(seed)
    cols = []
    for v in fm.model.variables[2]:
        lo, hi = v.low * v.scale, v.high * v.scale
        levels = rng.uniform(lo + 0.1 * (hi - lo), hi - 0.1 * (hi - lo), n // hold + 2)
        cols.append(np.repeat(levels, hold)[: n + 1])
    return np.stack(cols, axis=1)


def recording(spec_truth, nominal_fm, u: np.ndarray, seed: int, name: str, noise: float = 1.0,
              y0: dict | None = None) -> Recording:
    """A recording of ``spec_truth`` (a ModelFile) with the columns of ``nominal_fm``: its controls
    ``u`` (file units) and each output with declared σ plus N(0, (noise σ)²)."""
    truth = build_file_model(spec_truth)
    m = truth.model
    setup = truth.setup
    x0 = setup.y0.copy()
    for k, v in enumerate(m.variables[0]):
        if y0 and v.name in y0:
            x0[k] = y0[v.name] / v.scale
    ctrl = m.variables[2]
    u_si = np.stack([u[:, k] / v.scale for k, v in enumerate(ctrl)], axis=1)
    t0, dt = setup.t0_s, setup.dt_s
    tr = simulate(m, u_si[None], x0, t0=t0, h=dt, stages=setup.stages, form=setup.form,
                  z0_guess=setup.z0_guess[None] if m.n_z else None)
    cols = tr.columns(0)
    rng = np.random.default_rng(seed)
    out = {v.column: u[:, k] for k, v in enumerate(nominal_fm.model.variables[2])}
    for c, sigma in nominal_fm.sigma.items():
        out[c] = cols[c] + rng.normal(0.0, sigma * noise, len(cols["t"]))
    return Recording(np.asarray(cols["t"]), out, name, model_schema(nominal_fm.model, nominal_fm.sigma, bounds=False))
