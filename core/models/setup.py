"""How a model is run: initial state, step, stages, algebraic form (shared by the vehicle's
description and model files; no pydantic, no SymPy)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Setup:
    """How to run a model: t0 (s), y0 (SI, (n,)), step (s), stages, algebraic form, guess for z0."""

    t0_s: float
    y0: np.ndarray
    dt_s: float
    stages: int
    form: str
    z0_guess: np.ndarray
    observation_offsets: dict
