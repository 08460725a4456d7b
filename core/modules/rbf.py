"""A radial-basis-function network: a neural module that is linear in its trained weights.

    v(x) = offset + scale · Σ_k w_k exp(−½ Σ_i ((x_i − c_ki)/s_i)²)

for x of k ≥ 1 inputs, with centres c_k on a tensor grid over the declared input ranges
(n_i centres along input i, K = Π n_i weights) and a width s_i along each input equal to
``width_factor`` times the grid spacing of that input: each input is scaled by its own declared
range, so a level in volts and a flow in m³/s weigh alike. Trained through the dynamics, the
output error is then nearly linear in w, so Levenberg–Marquardt converges in a few iterations
where an MLP's ill-conditioned parametrisation crawls (see docs/vehicle.md's identifiability notes); a
second-difference penalty along each grid axis (:meth:`RBFNetwork.smoothness_matrix`)
regularises the shape between visited inputs. Weights are ordered as the grid in C order
(the last input varies fastest). Interface as :class:`semidae.core.modules.mlp.MLP`: value,
value_and_grads, flat parameters, to_dict.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def _per_input(value: Any, name: str) -> np.ndarray:
    arr = np.atleast_1d(np.asarray(value, dtype=float)).reshape(-1)
    if arr.size == 0:
        raise ValueError(f"RBF {name} must have at least one entry")
    return arr


class RBFNetwork:
    """Gaussian RBF network of k inputs (``input_low``/``input_high`` of length k, or scalars for
    one input) with ``n_centers`` centres per input (an int for all inputs or one per input);
    weights start at zero."""

    def __init__(self, n_centers: Any, input_low: Any, input_high: Any, output_scale: float = 1.0,
                 output_offset: float = 0.0, width_factor: float = 1.0, params: Any = None) -> None:
        low, high = _per_input(input_low, "input_low"), _per_input(input_high, "input_high")
        if low.shape != high.shape:
            raise ValueError(f"RBF input_low and input_high must have the same length, got {low.size} and {high.size}")
        counts = np.atleast_1d(np.asarray(n_centers)).reshape(-1)
        if counts.size == 1:
            counts = np.repeat(counts, low.size)
        if counts.size != low.size or not all(isinstance(c, (int, np.integer)) or float(c).is_integer() for c in counts) \
                or np.any(counts < 2):
            raise ValueError(f"RBF n_centers must be an integer >= 2 (or one per input), got {n_centers!r}")
        if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high)) and np.all(high > low)):
            raise ValueError(f"RBF input range must be finite with high > low, got [{input_low}, {input_high}]")
        if not width_factor > 0:
            raise ValueError("RBF width_factor must be positive")
        self.n_inputs = int(low.size)
        self.grid_shape = tuple(int(c) for c in counts)
        self.n_centers = int(np.prod(self.grid_shape))
        self.width_factor = float(width_factor)
        self.output_scale, self.output_offset = float(output_scale), float(output_offset)
        axes = [np.linspace(lo, hi, n) for lo, hi, n in zip(low, high, self.grid_shape)]
        if self.n_inputs == 1:  # the one-input form, kept as it was (same arithmetic, same files)
            self.input_low, self.input_high = float(low[0]), float(high[0])
            self.centers = axes[0]
            self.width = width_factor * (self.centers[1] - self.centers[0])
            self.widths = np.array([self.width])
            self.center_grid = self.centers[:, None]
        else:
            self.input_low, self.input_high = low.copy(), high.copy()
            self.center_grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, self.n_inputs)
            self.widths = np.array([width_factor * (a[1] - a[0]) for a in axes])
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
        """Basis (M, K) and its derivative in each input, (M, K, k) — (M, K) for one input."""
        if self.n_inputs == 1:
            x = np.asarray(x, dtype=float).reshape(-1, 1)
            d = (x - self.centers[None, :]) / self.width
            phi = np.exp(-0.5 * d * d)
            return phi, -d / self.width * phi
        x = np.asarray(x, dtype=float)
        if x.ndim != 2 or x.shape[1] != self.n_inputs:
            raise ValueError(f"RBF {self.describe()}: x must have shape (M, {self.n_inputs}), got {x.shape}")
        d = (x[:, None, :] - self.center_grid[None, :, :]) / self.widths
        phi = np.exp(-0.5 * np.einsum("mki,mki->mk", d, d))
        return phi, -d / self.widths * phi[:, :, None]

    def value(self, x: Any, theta: Any = None) -> np.ndarray:
        w = self._w if theta is None else np.asarray(theta, dtype=float)
        phi, _ = self._basis(x)
        return self.output_offset + self.output_scale * (phi @ w)

    def value_and_grads(self, x: Any, theta: Any = None):
        """(value (M,), d value/d x (M, k), d value/d w (M, K))."""
        w = self._w if theta is None else np.asarray(theta, dtype=float)
        phi, dphi = self._basis(x)
        dx = (dphi @ w)[:, None] if self.n_inputs == 1 else np.einsum("mki,k->mi", dphi, w)
        return self.output_offset + self.output_scale * (phi @ w), self.output_scale * dx, self.output_scale * phi

    def smoothness_matrix(self) -> np.ndarray:
        """Second differences of the weights along each grid axis, shape (Σ_i (n_i − 2) Π_{j≠i} n_j, K):
        a roughness penalty."""
        rows = []
        index = np.arange(self.n_centers).reshape(self.grid_shape)
        for axis, n in enumerate(self.grid_shape):
            lines = np.moveaxis(index, axis, -1).reshape(-1, n)
            for line in lines:
                for i in range(n - 2):
                    row = np.zeros(self.n_centers)
                    row[line[i:i + 3]] = (1.0, -2.0, 1.0)
                    rows.append(row)
        return np.array(rows).reshape(-1, self.n_centers)

    def describe(self) -> str:
        grid = "" if self.n_inputs == 1 else f" ({'×'.join(map(str, self.grid_shape))} grid over {self.n_inputs} inputs)"
        return f"RBF network, {self.n_centers} Gaussian units{grid}"

    def to_dict(self) -> dict:
        if self.n_inputs == 1:
            size, low, high = self.n_centers, self.input_low, self.input_high
        else:
            size, low, high = list(self.grid_shape), [float(v) for v in self.input_low], [float(v) for v in self.input_high]
        return {"type": "rbf", "n_centers": size, "input_low": low, "input_high": high,
                "output_scale": self.output_scale, "output_offset": self.output_offset,
                "width_factor": self.width_factor, "params": [float(v) for v in self._w]}

    @classmethod
    def from_dict(cls, d: dict) -> "RBFNetwork":
        try:
            return cls(d["n_centers"], d["input_low"], d["input_high"], d.get("output_scale", 1.0),
                       d.get("output_offset", 0.0), d.get("width_factor", 1.0), d.get("params"))
        except KeyError as exc:
            raise ValueError(f"RBF network description misses {exc}") from None
