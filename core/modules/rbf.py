"""A radial-basis-function network: a neural module that is linear in its trained weights.

    v(x) = offset + scale · Σ_k w_k exp(−½ ‖(x − c_k)/s‖²)

with centres c_k on a uniform grid over the declared input range (one input) and a width s equal
to the grid spacing. Trained through the dynamics, the output error is then nearly linear in w,
so Levenberg–Marquardt converges in a few iterations where an MLP's ill-conditioned
parametrisation crawls (see SPEC.md's identifiability notes); a second-difference penalty
(:meth:`RBFNetwork.smoothness_matrix`) regularises the shape between visited inputs.
Interface as :class:`semidae.core.modules.mlp.MLP`: value, value_and_grads, flat parameters, to_dict.
"""

from __future__ import annotations

from typing import Any

import numpy as np


class RBFNetwork:
    """Gaussian RBF network of one input with ``n_centers`` centres (weights start at zero)."""

    def __init__(self, n_centers: int, input_low: float, input_high: float, output_scale: float = 1.0,
                 output_offset: float = 0.0, width_factor: float = 1.0, params: Any = None) -> None:
        if int(n_centers) != n_centers or n_centers < 2:
            raise ValueError(f"RBF n_centers must be an integer >= 2, got {n_centers!r}")
        if not (np.isfinite(input_low) and np.isfinite(input_high) and input_high > input_low):
            raise ValueError(f"RBF input range must be finite with high > low, got [{input_low}, {input_high}]")
        if not width_factor > 0:
            raise ValueError("RBF width_factor must be positive")
        self.n_inputs = 1
        self.n_centers = int(n_centers)
        self.input_low, self.input_high = float(input_low), float(input_high)
        self.centers = np.linspace(self.input_low, self.input_high, self.n_centers)
        self.width_factor = float(width_factor)
        self.width = width_factor * (self.centers[1] - self.centers[0])
        self.output_scale, self.output_offset = float(output_scale), float(output_offset)
        self._w = np.zeros(self.n_centers)
        if params is not None:
            self.set_params(params)

    @property
    def n_params(self) -> int:
        return self.n_centers

    def get_params(self) -> np.ndarray:
        return self._w.copy()

    def set_params(self, theta: Any) -> None:
        arr = np.asarray(theta, dtype=float).reshape(-1)
        if arr.shape != (self.n_centers,) or not np.all(np.isfinite(arr)):
            raise ValueError(f"RBF {self.describe()}: expected {self.n_centers} finite weights, got shape {arr.shape}")
        self._w[:] = arr

    def _basis(self, x: Any) -> tuple[np.ndarray, np.ndarray]:
        x = np.asarray(x, dtype=float).reshape(-1, 1)
        d = (x - self.centers[None, :]) / self.width
        phi = np.exp(-0.5 * d * d)
        return phi, -d / self.width * phi  # (M, K) basis and its derivative in x

    def value(self, x: Any, theta: Any = None) -> np.ndarray:
        w = self._w if theta is None else np.asarray(theta, dtype=float)
        phi, _ = self._basis(x)
        return self.output_offset + self.output_scale * (phi @ w)

    def value_and_grads(self, x: Any, theta: Any = None):
        """(value (M,), d value/d x (M, 1), d value/d w (M, K))."""
        w = self._w if theta is None else np.asarray(theta, dtype=float)
        phi, dphi = self._basis(x)
        return (self.output_offset + self.output_scale * (phi @ w), (self.output_scale * (dphi @ w))[:, None],
                self.output_scale * phi)

    def smoothness_matrix(self) -> np.ndarray:
        """Second differences of the weights, shape (K − 2, K): a roughness penalty."""
        K = self.n_centers
        D = np.zeros((K - 2, K))
        for i in range(K - 2):
            D[i, i:i + 3] = (1.0, -2.0, 1.0)
        return D

    def describe(self) -> str:
        return f"RBF network, {self.n_centers} Gaussian units"

    def to_dict(self) -> dict:
        return {"type": "rbf", "n_centers": self.n_centers, "input_low": self.input_low, "input_high": self.input_high,
                "output_scale": self.output_scale, "output_offset": self.output_offset,
                "width_factor": self.width_factor, "params": [float(v) for v in self._w]}

    @classmethod
    def from_dict(cls, d: dict) -> "RBFNetwork":
        try:
            return cls(d["n_centers"], d["input_low"], d["input_high"], d.get("output_scale", 1.0),
                       d.get("output_offset", 0.0), d.get("width_factor", 1.0), d.get("params"))
        except KeyError as exc:
            raise ValueError(f"RBF network description misses {exc}") from None
