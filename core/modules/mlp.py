"""Neural modules that sit inside the physics.

This module owns the small fully connected networks that stand in for an unknown piece of a
model, e.g. the lift coefficient C_L(alpha) of the reentry vehicle (docs/vehicle.md, section "The
paper's experiment": a 1-5-1 perceptron, tanh hidden layer, linear output). It provides

- :class:`MLP`: a scalar-output multilayer perceptron with a *flat parameter vector*, a fixed
  affine input scaling from a declared input range to [-1, 1], a fixed affine output map,
  batched evaluation and exact, batched derivatives with respect to the inputs and the
  parameters (backpropagation written out), JSON round trip, and least-squares pretraining on
  a known law;
- :func:`lift_coefficient_nominal` and :func:`lift_coefficient_failure`: the paper's C_L laws,
  used for pretraining and tests.

Flat parameter layout
---------------------
Layer sizes are ``[n_inputs, *hidden, 1]``. For each layer ``l`` in order (first hidden layer
first, output layer last) the vector holds ``W_l`` row-major, shape ``(n_out, n_in)``, then
``b_l``, shape ``(n_out,)``. So for a 1-5-1 network: ``W1 (5x1), b1 (5), W2 (1x5), b2 (1)``,
16 parameters. A layer computes ``z = h @ W.T + b``; hidden layers apply the activation,
the output layer is linear.

Forward map for inputs ``x`` of shape ``(M, n_inputs)``::

    s = (x - mid) / half,      mid = (low + high) / 2,  half = (high - low) / 2
    h_0 = s,  h_l = act(h_{l-1} @ W_l.T + b_l)   (hidden layers)
    value = output_offset + output_scale * (h_{L-1} @ W_L.T + b_L)

The input scaling and output map are fixed (not trained): they keep the trainable weights of
order one whatever the physical units, which keeps Levenberg-Marquardt well conditioned.

Why the evaluation path looks the way it does: modules are called at every Radau stage of
every step, so all work is one NumPy call per layer over the whole batch, the stored weights
are views into the flat vector (``set_params`` copies into it; no re-slicing per call), and
evaluating with an explicit ``theta`` only builds views of that array.
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import numpy as np


def expit(z: np.ndarray) -> np.ndarray:
    """The logistic function 1 / (1 + e^-z), overflow-free (as ``scipy.special.expit``, whose
    import costs ~0.5 s of a command's start-up)."""
    return 0.5 * (1.0 + np.tanh(0.5 * z))

__all__ = [
    "ACTIVATIONS",
    "MLP",
    "lift_coefficient_nominal",
    "lift_coefficient_failure",
]

#: C_L0 of the reentry vehicle (docs/vehicle.md, constants); C_L(40 deg) = 0.8769230769 checks it.
C_L0_DEFAULT = 2.7705917645
#: Amplitude of the failure ripple tau * sin(80 alpha) (docs/vehicle.md, "The paper's experiment").
TAU_FAIL_DEFAULT = 0.0128
#: Supported hidden-layer activations. "relu" is non-smooth at 0 (derivative taken as 0 there).
ACTIVATIONS = ("tanh", "sigmoid", "softplus", "relu", "linear")


# --------------------------------------------------------------------------- activations
def _act_and_deriv(name: str, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Activation value and its derivative, elementwise, same shape as ``z``."""
    if name == "tanh":
        a = np.tanh(z)
        return a, 1.0 - a * a
    if name == "sigmoid":
        a = expit(z)
        return a, a * (1.0 - a)
    if name == "softplus":
        # log(1 + e^z) without overflow; derivative is the logistic function
        return np.logaddexp(0.0, z), expit(z)
    if name == "relu":
        return np.maximum(z, 0.0), (z > 0.0).astype(float)
    if name == "linear":
        return z, np.ones_like(z)
    raise ValueError(f"activation must be one of {ACTIVATIONS}, got {name!r}")


def _act(name: str, z: np.ndarray) -> np.ndarray:
    """Activation value only (the cheaper path used by :meth:`MLP.value`)."""
    if name == "tanh":
        return np.tanh(z)
    if name == "sigmoid":
        return expit(z)
    if name == "softplus":
        return np.logaddexp(0.0, z)
    if name == "relu":
        return np.maximum(z, 0.0)
    if name == "linear":
        return z
    raise ValueError(f"activation must be one of {ACTIVATIONS}, got {name!r}")


# --------------------------------------------------------------------------- C_L laws
def lift_coefficient_nominal(alpha_rad: Any, C_L0: float = C_L0_DEFAULT) -> np.ndarray:
    """Nominal lift coefficient ``C_L0 |sin a| sin a cos a``.

    Parameters
    ----------
    alpha_rad : array_like, any shape
        Angle of attack in radians.
    C_L0 : float
        Lift scale (docs/vehicle.md constant).

    Returns
    -------
    ndarray, same shape as ``alpha_rad``
    """
    a = np.asarray(alpha_rad, dtype=float)
    s = np.sin(a)
    return C_L0 * np.abs(s) * s * np.cos(a)


def lift_coefficient_failure(alpha_rad: Any, tau: float = TAU_FAIL_DEFAULT) -> np.ndarray:
    """Failure lift coefficient: nominal + ``tau sin(80 a)`` (period 4.5 deg, zero at 45 deg).

    Parameters
    ----------
    alpha_rad : array_like, any shape
        Angle of attack in radians.
    tau : float
        Ripple amplitude.

    Returns
    -------
    ndarray, same shape as ``alpha_rad``
    """
    a = np.asarray(alpha_rad, dtype=float)
    return lift_coefficient_nominal(a) + tau * np.sin(80.0 * a)


# --------------------------------------------------------------------------- the module
class MLP:
    """Scalar-output multilayer perceptron with a flat parameter vector.

    Parameters
    ----------
    n_inputs : int
        Number of inputs (>= 1).
    hidden : tuple of int
        Hidden layer widths, e.g. ``(5,)`` for the paper's 1-5-1 network. ``()`` gives an
        affine model.
    activation : str
        One of :data:`ACTIVATIONS`, used for every hidden layer. The output layer is linear.
    input_low, input_high : sequence of float, shape (n_inputs,)
        Declared input range; mapped affinely onto [-1, 1]. Required, finite, high > low.
    output_scale, output_offset : float
        Fixed output map: ``value = output_offset + output_scale * (last linear layer)``.
    seed : int
        Seed of the Glorot-uniform initialisation (``numpy.random.default_rng(seed)``);
        biases start at 0.

    Notes
    -----
    The flat layout is described in the module docstring: per layer ``W`` (row-major,
    shape ``(n_out, n_in)``) then ``b``.
    """

    def __init__(
        self,
        n_inputs: int,
        hidden: Sequence[int] = (5,),
        activation: str = "tanh",
        input_low: Sequence[float] | None = None,
        input_high: Sequence[float] | None = None,
        output_scale: float = 1.0,
        output_offset: float = 0.0,
        seed: int = 0,
    ) -> None:
        if isinstance(n_inputs, bool) or int(n_inputs) != n_inputs or n_inputs < 1:
            raise ValueError(f"MLP n_inputs must be an integer >= 1, got {n_inputs!r}")
        self.n_inputs = int(n_inputs)
        hidden = tuple(int(h) for h in hidden)
        if any(h < 1 for h in hidden):
            raise ValueError(f"MLP hidden widths must be integers >= 1, got {hidden!r}")
        self.hidden = hidden
        if activation not in ACTIVATIONS:
            raise ValueError(f"MLP activation must be one of {ACTIVATIONS}, got {activation!r}")
        self.activation = activation
        if input_low is None or input_high is None:
            raise ValueError("MLP input_low and input_high are required (the declared input range)")
        low = np.asarray(input_low, dtype=float).reshape(-1)
        high = np.asarray(input_high, dtype=float).reshape(-1)
        for name, arr in (("input_low", low), ("input_high", high)):
            if arr.shape != (self.n_inputs,):
                raise ValueError(
                    f"MLP {name} must have length n_inputs={self.n_inputs}, got {arr.size}")
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"MLP {name} must be finite, got {arr.tolist()}")
        if not np.all(high > low):
            raise ValueError(
                f"MLP input_high must exceed input_low elementwise, got low={low.tolist()}, "
                f"high={high.tolist()}")
        self.input_low = low
        self.input_high = high
        self._mid = 0.5 * (low + high)
        self._half = 0.5 * (high - low)
        self._inv_half = 1.0 / self._half
        self.output_scale = float(output_scale)
        self.output_offset = float(output_offset)
        if not (np.isfinite(self.output_scale) and np.isfinite(self.output_offset)):
            raise ValueError("MLP output_scale and output_offset must be finite")
        self.seed = int(seed)

        self.sizes = (self.n_inputs, *self.hidden, 1)
        # (W offset, b offset, n_out, n_in) per layer
        self._layout: list[tuple[int, int, int, int]] = []
        off = 0
        for n_in, n_out in zip(self.sizes[:-1], self.sizes[1:]):
            self._layout.append((off, off + n_out * n_in, n_out, n_in))
            off += n_out * n_in + n_out
        self._n_params = off
        self._theta = self._glorot_init(np.random.default_rng(self.seed))
        self._views = self._make_views(self._theta)

    # ---------------------------------------------------------------- parameters
    @property
    def n_params(self) -> int:
        """Length P of the flat parameter vector."""
        return self._n_params

    def _glorot_init(self, rng: np.random.Generator) -> np.ndarray:
        theta = np.zeros(self._n_params)
        for w_off, b_off, n_out, n_in in self._layout:
            limit = np.sqrt(6.0 / (n_in + n_out))
            theta[w_off:b_off] = rng.uniform(-limit, limit, size=n_out * n_in)
        return theta

    def _make_views(self, theta: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        return [(theta[w:b].reshape(n_out, n_in), theta[b:b + n_out])
                for w, b, n_out, n_in in self._layout]

    def get_params(self) -> np.ndarray:
        """Copy of the flat parameter vector, shape (P,)."""
        return self._theta.copy()

    def set_params(self, theta: Any) -> None:
        """Replace the parameters (copied in place into the stored vector).

        Parameters
        ----------
        theta : array_like, shape (P,)
            Must be finite.

        Raises
        ------
        ValueError
            Wrong length or non-finite entries; the message names the module and P.
        """
        arr = np.asarray(theta, dtype=float)
        if arr.shape != (self._n_params,):
            raise ValueError(
                f"MLP {self.describe()} set_params: theta must have shape ({self._n_params},), "
                f"got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            bad = np.flatnonzero(~np.isfinite(arr)).tolist()
            raise ValueError(
                f"MLP {self.describe()} set_params: theta (length {self._n_params}) must be "
                f"finite; non-finite at indices {bad}")
        self._theta[:] = arr  # keeps the layer views valid

    def describe(self) -> str:
        """Short architecture tag such as ``'1-5-1 tanh'``."""
        return "-".join(str(s) for s in self.sizes) + f" {self.activation}"

    def __repr__(self) -> str:
        return f"MLP({self.describe()}, n_params={self._n_params})"

    def _views_for(self, theta: Any) -> list[tuple[np.ndarray, np.ndarray]]:
        if theta is None:
            return self._views
        arr = np.asarray(theta, dtype=float)
        if arr.shape != (self._n_params,):
            raise ValueError(
                f"MLP {self.describe()}: theta must have shape ({self._n_params},), "
                f"got {arr.shape}")
        return self._make_views(arr)

    # ---------------------------------------------------------------- evaluation
    def _as_batch(self, x: Any) -> np.ndarray:
        arr = np.asarray(x, dtype=float)
        if arr.ndim == 1 and self.n_inputs == 1:
            return arr[:, None]
        if arr.ndim != 2 or arr.shape[1] != self.n_inputs:
            allowed = "(M, 1) or (M,)" if self.n_inputs == 1 else f"(M, {self.n_inputs})"
            raise ValueError(f"MLP {self.describe()}: x must have shape {allowed}, got {arr.shape}")
        return arr

    def scale_inputs(self, x: Any) -> np.ndarray:
        """Inputs mapped from the declared range to [-1, 1], shape (M, n_inputs)."""
        return (self._as_batch(x) - self._mid) * self._inv_half

    def value(self, x: Any, theta: Any = None) -> np.ndarray:
        """Module output.

        Parameters
        ----------
        x : array_like, shape (M, n_inputs), or (M,) when n_inputs == 1
        theta : array_like, shape (P,), optional
            Evaluate with this parameter vector; the stored one is not changed.

        Returns
        -------
        ndarray, shape (M,)
        """
        views = self._views_for(theta)
        h = (self._as_batch(x) - self._mid) * self._inv_half
        last = len(views) - 1
        for k, (W, b) in enumerate(views):
            z = h @ W.T
            z += b
            h = z if k == last else _act(self.activation, z)
        out = h[:, 0]
        out *= self.output_scale
        out += self.output_offset
        return out

    def value_and_grads(self, x: Any, theta: Any = None
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Output and its exact derivatives (backpropagation, batched over samples).

        Parameters
        ----------
        x : array_like, shape (M, n_inputs), or (M,) when n_inputs == 1
        theta : array_like, shape (P,), optional
            Evaluate with this parameter vector; the stored one is not changed.

        Returns
        -------
        value : ndarray, shape (M,)
        d_value_d_input : ndarray, shape (M, n_inputs)
            Derivative with respect to the physical (unscaled) inputs.
        d_value_d_theta : ndarray, shape (M, P)
            Columns follow the flat layout (per layer W row-major, then b).
        """
        views = self._views_for(theta)
        h = (self._as_batch(x) - self._mid) * self._inv_half
        M = h.shape[0]
        hs = [h]          # layer inputs h_0 .. h_{L-1}
        dacts = []        # act'(z_l) for hidden layers
        last = len(views) - 1
        for k, (W, b) in enumerate(views):
            z = h @ W.T
            z += b
            if k == last:
                h = z
            else:
                h, d = _act_and_deriv(self.activation, z)
                hs.append(h)
                dacts.append(d)
        value = h[:, 0] * self.output_scale + self.output_offset

        d_theta = np.empty((M, self._n_params))
        delta = np.full((M, 1), self.output_scale)   # d value / d z_L
        for k in range(last, -1, -1):
            w_off, b_off, n_out, n_in = self._layout[k]
            h_in = hs[k]
            d_theta[:, w_off:b_off] = (delta[:, :, None] * h_in[:, None, :]).reshape(M, -1)
            d_theta[:, b_off:b_off + n_out] = delta
            delta = delta @ views[k][0]              # d value / d h_{k}, shape (M, n_in)
            if k > 0:
                delta *= dacts[k - 1]
        d_input = delta * self._inv_half
        return value, d_input, d_theta

    # ---------------------------------------------------------------- persistence
    def to_dict(self) -> dict[str, Any]:
        """JSON-able description; ``MLP.from_dict(json.loads(json.dumps(d)))`` is exact."""
        return {
            "type": "mlp",
            "n_inputs": self.n_inputs,
            "hidden": list(self.hidden),
            "activation": self.activation,
            "input_low": [float(v) for v in self.input_low],
            "input_high": [float(v) for v in self.input_high],
            "output_scale": float(self.output_scale),
            "output_offset": float(self.output_offset),
            "seed": self.seed,
            "params": [float(v) for v in self._theta],
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "MLP":
        """Rebuild a module written by :meth:`to_dict` (parameters included)."""
        if not isinstance(d, dict):
            raise ValueError(f"MLP.from_dict expects a dict, got {type(d).__name__}")
        if d.get("type", "mlp") != "mlp":
            raise ValueError(f"MLP.from_dict: type must be 'mlp', got {d.get('type')!r}")
        missing = [k for k in ("n_inputs", "input_low", "input_high") if k not in d]
        if missing:
            raise ValueError(f"MLP.from_dict: missing keys {missing}")
        mod = cls(
            n_inputs=d["n_inputs"],
            hidden=tuple(d.get("hidden", (5,))),
            activation=d.get("activation", "tanh"),
            input_low=d["input_low"],
            input_high=d["input_high"],
            output_scale=d.get("output_scale", 1.0),
            output_offset=d.get("output_offset", 0.0),
            seed=d.get("seed", 0),
        )
        if "params" in d:
            mod.set_params(d["params"])
        return mod

    # ---------------------------------------------------------------- pretraining
    def fit_grid(self, n_points: int, seed: int = 0) -> np.ndarray:
        """Points over the declared input range, shape (n_points, n_inputs).

        A uniform grid (endpoints included) for one input; a scrambled Sobol sequence
        (first ``n_points`` of the next power of two, seeded) for more.
        """
        if self.n_inputs == 1:
            return np.linspace(self.input_low[0], self.input_high[0], n_points)[:, None]
        from scipy.stats import qmc
        m = int(np.ceil(np.log2(max(n_points, 2))))
        u = qmc.Sobol(self.n_inputs, scramble=True, seed=seed).random_base2(m)[:n_points]
        return self.input_low + u * (self.input_high - self.input_low)

    def pretrain(
        self,
        target: Callable[[np.ndarray], Any],
        *,
        n_points: int = 400,
        restarts: int = 3,
        seed: int = 0,
        max_nfev: int = 2000,
    ) -> dict[str, Any]:
        """Fit the module to a known law by Levenberg-Marquardt on a dense grid.

        Restart 0 starts from the current weights, restarts 1.. from fresh Glorot draws of
        ``default_rng(seed)``; the best (lowest sum of squares) is kept and set. A start equal to
        an earlier one (restart 1 repeats restart 0 when ``seed`` is the module's own seed) is not
        run again: LM is deterministic, so its result is the earlier one's.

        The fit is a pure function of the grid, the law's values on it, the starting weights, the
        architecture and the settings; its result is kept in the on-disk cache
        (:mod:`semidae.core.kernels.kernel_cache`, folder ``pretrain``) under a digest of all of
        them and of this file, so a later process pretraining the same module on the same law
        (every ``semidae train`` of the paper's setup) reads the weights instead of refitting.

        Parameters
        ----------
        target : callable
            Maps x, shape (M, n_inputs), to the law's values, shape (M,).
        n_points : int
            Grid size (see :meth:`fit_grid`); must be >= n_params (LM needs m >= n).
        restarts : int
            Number of starts (>= 1).
        seed : int
            Seed for the grid (several inputs) and the fresh initialisations.
        max_nfev : int
            Function-evaluation budget per restart.

        Returns
        -------
        dict
            ``rmse`` and ``max_abs_error`` on the fit grid, plus ``best_restart``,
            ``restart_max_abs_errors`` (one per restart) and ``nfev`` (total).
        """
        if restarts < 1:
            raise ValueError(f"MLP pretrain: restarts must be >= 1, got {restarts}")
        if n_points < self._n_params:
            raise ValueError(
                f"MLP pretrain: n_points must be >= n_params={self._n_params} "
                f"(Levenberg-Marquardt needs at least as many residuals), got {n_points}")
        X = self.fit_grid(n_points, seed=seed)
        y = np.asarray(target(X), dtype=float).reshape(-1)
        if y.shape != (X.shape[0],) or not np.all(np.isfinite(y)):
            raise ValueError(
                f"MLP pretrain: target must return {X.shape[0]} finite values, got shape "
                f"{np.shape(y)}")

        key = self._pretrain_key(X, y, restarts, seed, max_nfev)
        stored = _read_pretrained(key, self._n_params)
        if stored is not None:
            self.set_params(stored.pop("params"))
            return stored

        def resid(th: np.ndarray) -> np.ndarray:
            return self.value(X, th) - y

        def jac(th: np.ndarray) -> np.ndarray:
            return self.value_and_grads(X, th)[2]

        rng = np.random.default_rng(seed)
        best_theta, best_cost, best_k = None, np.inf, 0
        errors, nfev = [], 0
        from scipy.optimize import least_squares  # imported here: it costs ~0.5 s at start-up

        done: list[tuple[np.ndarray, np.ndarray]] = []  # (start, solution) of the starts run
        for k in range(restarts):
            theta0 = self._theta.copy() if k == 0 else self._glorot_init(rng)
            sol_x = next((x for t0, x in done if np.array_equal(t0, theta0)), None)
            if sol_x is None:
                sol = least_squares(resid, theta0, jac=jac, method="lm", max_nfev=max_nfev,
                                    xtol=1e-15, ftol=1e-15, gtol=1e-15)
                nfev += int(sol.nfev)
                sol_x = sol.x
                done.append((theta0, sol_x))
            r = resid(sol_x)
            errors.append(float(np.max(np.abs(r))))
            cost = float(r @ r)
            if np.all(np.isfinite(sol_x)) and cost < best_cost:
                best_theta, best_cost, best_k = sol_x.copy(), cost, k
        if best_theta is None:
            raise RuntimeError(f"MLP {self.describe()} pretrain: every restart diverged")
        self.set_params(best_theta)
        r = self.value(X) - y
        info = {
            "rmse": float(np.sqrt(np.mean(r * r))),
            "max_abs_error": float(np.max(np.abs(r))),
            "best_restart": best_k,
            "restart_max_abs_errors": errors,
            "nfev": nfev,
        }
        _store_pretrained(key, dict(info, params=best_theta.tolist()))
        return dict(info, cached=False)

    def _pretrain_key(self, X: np.ndarray, y: np.ndarray, restarts: int, seed: int, max_nfev: int) -> str:
        """Digest of everything a pretraining result depends on (see :meth:`pretrain`)."""
        import hashlib
        from pathlib import Path

        import scipy

        h = hashlib.sha256(Path(__file__).read_bytes())
        h.update(f"{np.__version__} {scipy.__version__} {self.sizes} {self.activation} {self.output_scale!r} "
                 f"{self.output_offset!r} {restarts} {seed} {max_nfev}".encode())
        for a in (self.input_low, self.input_high, self._theta, X, y):
            h.update(np.ascontiguousarray(a, dtype=float).tobytes())
        return h.hexdigest()[:32]


def _read_pretrained(key: str, n_params: int) -> dict[str, Any] | None:
    """A stored pretraining result (``params`` and the report of :meth:`MLP.pretrain`) or None."""
    import json

    from semidae.core.kernels import kernel_cache

    entry = kernel_cache.load(key, kind="pretrain")
    try:
        info = json.loads(entry["result"]) if entry else None
        params = np.asarray(info["params"], dtype=float) if info else None
    except (KeyError, TypeError, ValueError):
        return None
    if params is None or params.shape != (n_params,) or not np.all(np.isfinite(params)):
        return None
    return dict(info, params=params, cached=True)


def _store_pretrained(key: str, info: dict[str, Any]) -> None:
    import json

    from semidae.core.kernels import kernel_cache

    kernel_cache.save(key, {"result": json.dumps(info)}, kind="pretrain")
