"""Training through the dynamics: weighted output errors, their RTRL Jacobian, Levenberg–Marquardt.

:class:`Objective` holds several recordings (any lengths; equal lengths are simulated in one
batched call) and the observed channels, each weighted by its noise level σ, so the residual
vector is r = (model − recorded)/σ over every observed sample. Unknowns θ are, in this order:
the selected model parameters (module weights, physical constants), per-recording initial
states (optional) and constant sensor offsets (optional). Its Jacobian comes from RTRL
(:mod:`semidae.core.numerics.sensitivity`), exact for the discrete Radau map.

:func:`levenberg_marquardt` is a plain Marquardt-scaled LM (Nielsen's damping update) written
out so that each iteration can be watched (loss history, validation error, early stopping,
a progress callback); :func:`minpack` runs MINPACK's trust-region LM (``scipy.optimize.
least_squares(method="lm")``, Moré 1978) with the same RTRL Jacobian and the same callback.
:func:`train` runs either with restarts and keeps the parameters that did best on the
validation recordings (or on the training ones without validation).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from semidae.core.numerics.dae import DEG, ParameterSelection, SemidaeError
from semidae.core.models.description import Setup
from semidae.core.numerics.radau import NewtonSettings
from semidae.core.flayer.simulate import simulate
from semidae.core.common.progress import Progress
from semidae.core.kernels.symbolic import SymbolicDAE
from semidae.core.models.reentry import SENSOR_SIGMA

#: default residual weights: the vehicle's sensor noise levels (1 σ, boundary units)
DEFAULT_SIGMA = SENSOR_SIGMA


@dataclass(frozen=True)
class Recorded:
    """One recording prepared for fitting: the controls (SI) and observed channels (boundary units).

    The vehicle's recordings give α (``alpha_rad``, (N+1,)); any other model's give ``controls``
    (SI, (N+1, n_u)) in the order of the model's controls.
    """

    name: str
    t0_s: float
    dt_s: float
    alpha_rad: np.ndarray | None
    observed: dict[str, np.ndarray]
    controls: np.ndarray | None = None

    @property
    def u(self) -> np.ndarray:
        """Controls, SI, shape (N+1, n_u)."""
        return self.controls if self.controls is not None else np.asarray(self.alpha_rad)[:, None]

    @property
    def n_steps(self) -> int:
        return len(self.u) - 1


def recorded_from(recording, observe: Sequence[str] | None = None, model: SymbolicDAE | None = None) -> Recorded:
    """From a :class:`semidae.core.data.recordings.Recording`; ``observe`` picks channels (default: all
    recorded). With ``model``, the controls are the model's control columns converted to SI."""
    chans = list(observe) if observe else list(recording.channels)
    missing = [c for c in chans if c not in recording.columns]
    if missing:
        raise ValueError(f"recording {recording.name or ''}: observed channel(s) {missing} not recorded; "
                         f"it has {list(recording.channels)}")
    observed = {c: np.asarray(recording.columns[c], dtype=float) for c in chans}
    if model is None:
        return Recorded(recording.name or "recording", float(recording.t_s[0]), float(recording.dt_s),
                        np.asarray(recording.alpha_deg, dtype=float) * DEG, observed)
    controls = model.variables[2]
    absent = [v.column for v in controls if v.column not in recording.columns]
    if absent:
        raise ValueError(f"recording {recording.name or ''}: no control column(s) {absent}")
    u = np.stack([np.asarray(recording.columns[v.column], dtype=float) / v.scale for v in controls], axis=1)
    return Recorded(recording.name or "recording", float(recording.t_s[0]), float(recording.dt_s), None, observed,
                    u.reshape(len(recording.t_s), len(controls)))


@dataclass
class Objective:
    """Weighted residuals over several recordings and their exact Jacobian.

    Parameters
    ----------
    model : SymbolicDAE
    setup : Setup
        Default initial state, stages, form and observation offsets.
    selection : ParameterSelection
        Model parameters to fit (module weights, constants).
    recordings : sequence of Recorded
    sigma : dict channel -> σ (boundary units); defaults to :data:`DEFAULT_SIGMA`.
    initial_states : tuple of int
        Indices of states whose initial value is estimated per recording.
    offsets : tuple of str
        Channels with a constant sensor offset to estimate (shared by all recordings).
    sensitivity_mode : "exact" (default) or "h_identity" (the paper's approximation).
    ridge : float
        Weight of a penalty ‖R (θ_sel − prior)‖² on the selected parameters (0: none).
    penalty : ndarray (q, n_model) or None
        R in the penalty; default the identity (ridge). A second-difference matrix gives a
        smoothness penalty for RBF modules.
    newton_tolerance : float
        Stage Newton rtol/atol. 1e-10 leaves iteration errors (~1e-10 rad) far below any sensor
        noise while saving about a quarter of the iterations of the simulation default 1e-12.
    initial_prior_sigma : dict state index -> σ (SI)
        Gaussian priors on the estimated initial states around ``setup.y0``: one residual row
        (y0_est − y0)/σ per recording and state.
    initial_state_of : Objective or None
        Records that start where the first recording of that objective starts (a validation
        record of the same rig): :func:`transfer` gives them its estimated initial state.
    """

    model: SymbolicDAE
    setup: Setup
    selection: ParameterSelection
    recordings: Sequence[Recorded]
    sigma: dict[str, float] = field(default_factory=dict)
    initial_states: tuple[int, ...] = ()
    offsets: tuple[str, ...] = ()
    sensitivity_mode: str = "exact"
    ridge: float = 0.0
    prior: np.ndarray | None = None
    penalty: np.ndarray | None = None
    newton_tolerance: float = 1e-10
    initial_prior_sigma: dict[int, float] = field(default_factory=dict)
    initial_state_of: "Objective | None" = None
    stats: dict = field(default_factory=lambda: {"simulations": 0, "jacobians": 0, "seconds": 0.0})

    def __post_init__(self) -> None:
        if not self.recordings:
            raise ValueError("at least one recording is needed")
        self.sigma = {**DEFAULT_SIGMA, **(self.sigma or {})}
        self.channels = sorted({c for r in self.recordings for c in r.observed})
        for c in self.channels:
            if c not in self.sigma or not self.sigma[c] > 0:
                raise ValueError(f"no positive noise level for channel {c!r}")
        self.n_model = self.selection.size
        self.n_init = len(self.initial_states) * len(self.recordings)
        self.n_params = self.n_model + self.n_init + len(self.offsets)
        if self.prior is None:
            self.prior = self.model.parameter_vector(self.selection)
        groups: dict[tuple, list[int]] = {}
        for i, r in enumerate(self.recordings):
            groups.setdefault((r.n_steps, round(r.dt_s, 12)), []).append(i)
        self._groups = list(groups.values())
        self._y0_default = np.asarray(self.setup.y0, dtype=float)

    # -------------------------------------------------------------- parameter vector
    def initial_theta(self) -> np.ndarray:
        """Current model parameters, default initial states, current offsets."""
        th = [self.model.parameter_vector(self.selection)]
        th.append(np.tile(self._y0_default[list(self.initial_states)], len(self.recordings)))
        th.append(np.array([self.setup.observation_offsets.get(c, 0.0) for c in self.offsets]))
        return np.concatenate(th)

    def parameter_names(self) -> list[str]:
        names = self.selection.names()
        for r in self.recordings:
            names += [f"{r.name}:{self.model.variables[0][i].name}0" for i in self.initial_states]
        return names + [f"offset:{c}" for c in self.offsets]

    def _unpack(self, theta: np.ndarray):
        theta = np.asarray(theta, dtype=float)
        if theta.shape != (self.n_params,):
            raise ValueError(f"expected {self.n_params} parameters, got {theta.shape}")
        self.model.set_parameter_vector(self.selection, theta[: self.n_model])
        y0s = np.tile(self._y0_default, (len(self.recordings), 1))
        if self.initial_states:
            y0s[:, list(self.initial_states)] = theta[self.n_model:self.n_model + self.n_init].reshape(
                len(self.recordings), -1)
        offsets = dict(self.setup.observation_offsets)
        offsets.update(zip(self.offsets, theta[self.n_model + self.n_init:]))
        return y0s, offsets

    # -------------------------------------------------------------- simulation
    def predict(self, theta: np.ndarray, jacobian: bool = False):
        """Per recording: dict channel -> prediction (N+1,), and with ``jacobian`` dict channel -> (N+1, P)."""
        t_start = time.perf_counter()
        y0s, offsets = self._unpack(theta)
        preds: list = [None] * len(self.recordings)
        jacs: list = [None] * len(self.recordings)
        n_init_each = len(self.initial_states)
        for idx in self._groups:
            recs = [self.recordings[i] for i in idx]
            u = np.stack([r.u for r in recs])
            tr = simulate(self.model, u, y0s[idx], t0=np.array([r.t0_s for r in recs]), h=recs[0].dt_s,
                          stages=self.setup.stages, form=self.setup.form,
                          parameters=self.selection if jacobian else None,
                          initial_state_parameters=self.initial_states if jacobian else (),
                          sensitivity_mode=self.sensitivity_mode,
                          newton=NewtonSettings(rtol=self.newton_tolerance, atol=self.newton_tolerance))
            for b, i in enumerate(idx):
                r = self.recordings[i]
                preds[i] = {c: tr.channel(c)[b] + offsets.get(c, 0.0) for c in r.observed}
                if jacobian:
                    jacs[i] = {}
                    for c in r.observed:
                        S = tr.channel_sensitivity(c)[b]  # (N+1, n_model + n_init_each)
                        J = np.zeros((S.shape[0], self.n_params))
                        J[:, : self.n_model] = S[:, : self.n_model]
                        if n_init_each:
                            col = self.n_model + i * n_init_each
                            J[:, col:col + n_init_each] = S[:, self.n_model:]
                        if c in self.offsets:
                            J[:, self.n_model + self.n_init + self.offsets.index(c)] = 1.0
                        jacs[i][c] = J
        self.stats["jacobians" if jacobian else "simulations"] += 1
        self.stats["seconds"] += time.perf_counter() - t_start
        return preds, (jacs if jacobian else None)

    def residuals(self, theta: np.ndarray, jacobian: bool = False):
        """r (K,) = (prediction − recorded)/σ stacked, plus the ridge rows; J (K, P) with ``jacobian``."""
        preds, jacs = self.predict(theta, jacobian)
        rs, Js = weighted_rows(self.recordings, preds, jacs, self.sigma)
        if self.initial_prior_sigma:
            self._prior_rows(np.asarray(theta, dtype=float), rs, Js if jacobian else None)
        if self.ridge > 0:
            R = np.sqrt(self.ridge) * (self.penalty if self.penalty is not None else np.eye(self.n_model))
            rs.append(R @ (np.asarray(theta)[: self.n_model] - self.prior))
            if jacobian:
                Jr = np.zeros((R.shape[0], self.n_params))
                Jr[:, : self.n_model] = R
                Js.append(Jr)
        r = np.concatenate(rs)
        return (r, np.concatenate(Js, axis=0)) if jacobian else (r, None)

    def _prior_rows(self, theta: np.ndarray, rs: list, Js: list | None) -> None:
        """Append (y0_est − y0)/σ for every recording and estimated state with a prior."""
        n_each = len(self.initial_states)
        for i in range(len(self.recordings)):
            for k, state in enumerate(self.initial_states):
                sigma = self.initial_prior_sigma.get(state)
                if sigma is None:
                    continue
                col = self.n_model + i * n_each + k
                rs.append(np.array([(theta[col] - self._y0_default[state]) / sigma]))
                if Js is not None:
                    row = np.zeros((1, self.n_params))
                    row[0, col] = 1.0 / sigma
                    Js.append(row)

    def errors(self, theta: np.ndarray, residuals: np.ndarray | None = None) -> dict[str, dict[str, float]]:
        """Per channel: MSE and RMSE (boundary units) over all samples of all recordings.

        ``residuals`` from :meth:`residuals` at the same θ saves the simulation.
        """
        if residuals is None:
            preds, _ = self.predict(theta)
            diffs = {(i, c): preds[i][c] - r.observed[c] for i, r in enumerate(self.recordings) for c in r.observed}
        else:
            diffs, pos = {}, 0
            for i, r in enumerate(self.recordings):
                for c in sorted(r.observed):
                    n = len(r.observed[c])
                    diffs[(i, c)] = residuals[pos:pos + n] * self.sigma[c]
                    pos += n
        out = {}
        for c in self.channels:
            e = np.concatenate([diffs[(i, c)] for i, r in enumerate(self.recordings) if c in r.observed])
            mse = float(np.mean(e**2))
            unit = c.rsplit("_", 1)[-1]
            out[c] = {f"mse_{unit}2": mse, f"rmse_{unit}": float(np.sqrt(mse)), "mse": mse, "rmse": float(np.sqrt(mse)),
                      "rms_noise_units": float(np.sqrt(mse)) / self.sigma[c]}
        return out


def weighted_rows(recordings: Sequence, preds: list[dict], jacs: list[dict] | None,
                  sigma: dict[str, float]) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The data rows of a residual vector: (prediction − recorded)/σ per recording and sorted
    channel, and, when ``jacs`` is given, their Jacobian rows (shapes (N+1,) and (N+1, P))."""
    rs, Js = [], []
    for i, r in enumerate(recordings):
        for c in sorted(r.observed):
            rs.append((preds[i][c] - r.observed[c]) / sigma[c])
            if jacs is not None:
                Js.append(jacs[i][c] / sigma[c])
    return rs, Js


def transfer(source: Objective, target: Objective, theta: np.ndarray) -> np.ndarray:
    """θ of ``target`` carrying the model parameters and offsets of ``source``'s θ.

    Initial states are per recording, so ``target`` keeps its own defaults for them.
    """
    if source is target:
        return theta
    if target.initial_state_of is source and source.initial_states:
        y0 = source._y0_default.copy()
        y0[list(source.initial_states)] = theta[source.n_model:source.n_model + len(source.initial_states)]
        target._y0_default = y0
    out = target.initial_theta()
    out[: target.n_model] = theta[: source.n_model]
    for j, c in enumerate(target.offsets):
        if c in source.offsets:
            out[target.n_model + target.n_init + j] = theta[source.n_model + source.n_init + source.offsets.index(c)]
    return out


@dataclass
class LMResult:
    theta: np.ndarray
    cost: float
    iterations: int
    status: str
    history: list[dict]


def levenberg_marquardt(
    objective: Objective,
    theta0: np.ndarray,
    *,
    max_iterations: int = 50,
    ftol: float = 1e-10,
    xtol: float = 1e-10,
    lambda0: float = 1e-3,
    callback: Callable[[int, np.ndarray, float, np.ndarray], bool] | None = None,
) -> LMResult:
    """Minimise ½‖r(θ)‖² by Levenberg–Marquardt with the RTRL Jacobian.

    Steps solve min ‖J δ + r‖² + λ ‖D δ‖², D² = diag(JᵀJ) (Marquardt scaling), through an
    augmented least-squares problem; λ follows Nielsen's update. ``callback(iteration, θ, cost, r)``
    runs after every accepted step (r: the residuals there) and may return True to stop.
    """
    theta = np.asarray(theta0, dtype=float).copy()
    r, J = objective.residuals(theta, jacobian=True)
    cost = 0.5 * float(r @ r)
    lam, nu = lambda0, 2.0
    history = [{"iteration": 0, "cost": cost, "lambda": lam}]
    status = "max_iterations"
    it = 0
    while it < max_iterations:
        d2 = np.maximum(np.einsum("ij,ij->j", J, J), 1e-12 * max(1.0, float(np.max(np.einsum("ij,ij->j", J, J)))))
        A = np.vstack([J, np.diag(np.sqrt(lam * d2))])
        b = np.concatenate([-r, np.zeros(len(theta))])
        delta = np.linalg.lstsq(A, b, rcond=None)[0]
        predicted = -(float(r @ (J @ delta)) + 0.5 * float((J @ delta) @ (J @ delta)))
        try:
            r_new, _ = objective.residuals(theta + delta)
            cost_new = 0.5 * float(r_new @ r_new)
        except SemidaeError:
            cost_new = np.inf  # the trial parameters make the constraint infeasible: a bad step
        rho = (cost - cost_new) / predicted if predicted > 0 else -1.0
        if np.isfinite(cost_new) and rho > 0:
            it += 1
            theta = theta + delta
            improvement = (cost - cost_new) / max(cost, 1e-300)
            r, J = objective.residuals(theta, jacobian=True)
            cost = 0.5 * float(r @ r)
            lam *= max(1 / 3, 1 - (2 * rho - 1) ** 3)
            nu = 2.0
            history.append({"iteration": it, "cost": cost, "lambda": lam})
            if callback is not None and callback(it, theta, cost, r):
                status = "stopped_by_callback"
                break
            if improvement < ftol:
                status = "ftol"
                break
            if np.linalg.norm(delta) <= xtol * (np.linalg.norm(theta) + xtol):
                status = "xtol"
                break
        else:
            lam *= nu
            nu *= 2.0
            if lam > 1e16:
                status = "no_progress"
                break
    return LMResult(theta, cost, it, status, history)


class _Stop(Exception):
    pass


def minpack(
    objective: Objective,
    theta0: np.ndarray,
    *,
    max_iterations: int = 50,
    callback: Callable[[int, np.ndarray, float, np.ndarray], bool] | None = None,
) -> LMResult:
    """Minimise ½‖r(θ)‖² by MINPACK's LM (``lmder``) with the RTRL Jacobian.

    MINPACK asks for the Jacobian once per accepted iterate, so that is where ``callback``
    (same contract as in :func:`levenberg_marquardt`) runs. Each residual evaluation carries
    its sensitivities (one RTRL pass costs about 1.4 plain simulations), so an accepted point
    is not simulated twice. A trial point that makes the constraint infeasible returns large
    residuals, which makes MINPACK shrink its trust region.
    """
    from scipy.optimize import least_squares

    theta0 = np.asarray(theta0, dtype=float).copy()
    r0, J0 = objective.residuals(theta0, jacobian=True)
    cache = {theta0.tobytes(): (r0, J0)}
    state = {"it": 0, "theta": theta0, "cost": 0.5 * float(r0 @ r0), "status": "max_iterations"}
    history = [{"iteration": 0, "cost": state["cost"]}]

    def fun(th):
        key = th.tobytes()
        if key not in cache:
            cache.clear()
            try:
                cache[key] = objective.residuals(th, jacobian=True)
            except SemidaeError:
                return np.full(r0.shape, 1e8)
        return cache[key][0]

    def jac(th):
        key = th.tobytes()
        if key not in cache:
            fun(th)
        if key not in cache:  # only an infeasible point lands here; MINPACK never accepts one
            raise _Stop
        r, J = cache[key]
        if not np.array_equal(th, theta0) or state["it"] > 0:
            state["it"] += 1
            state.update(theta=th.copy(), cost=0.5 * float(r @ r))
            history.append({"iteration": state["it"], "cost": state["cost"]})
            if callback is not None and callback(state["it"], th.copy(), state["cost"], r):
                state["status"] = "stopped_by_callback"
                raise _Stop
            if state["it"] >= max_iterations:
                raise _Stop
        return J

    try:
        sol = least_squares(fun, theta0, jac=jac, method="lm")
        state["status"] = f"converged (MINPACK status {sol.status})"
        if not np.array_equal(sol.x, state["theta"]) and sol.x.tobytes() in cache:
            r = cache[sol.x.tobytes()][0]
            state.update(theta=sol.x.copy(), cost=0.5 * float(r @ r))
    except _Stop:
        pass
    return LMResult(state["theta"], state["cost"], state["it"], state["status"], history)


OPTIMIZERS = {"lm": levenberg_marquardt, "minpack": minpack}


@dataclass
class TrainingResult:
    """The kept parameters and how training went (``history``: one row per LM iteration)."""

    theta: np.ndarray
    history: list[dict]
    train_errors: dict
    validation_errors: dict | None
    restarts: list[dict]
    best_restart: int
    seconds: float
    status: str
    last_theta: np.ndarray | None = None  # the last LM iterate of the kept restart (before early-stopping choice)


def train(
    objective: Objective,
    *,
    validation: Objective | None = None,
    max_iterations: int = 40,
    patience: int = 6,
    restarts: int = 0,
    initializer: Callable[[int], np.ndarray] | None = None,
    progress: Progress | None = None,
    score_channel: str | None = None,
    optimizer: str = "lm",
) -> TrainingResult:
    """Fit with LM, watching a validation set; keep the best parameters seen.

    Parameters
    ----------
    objective : Objective
        Training recordings.
    validation : Objective or None
        Same model and selection, validation recordings. The kept θ is the one with the lowest
        validation RMSE (of ``score_channel``, default the first observed channel); training
        stops after ``patience`` iterations without a validation improvement.
    restarts : int
        Extra starts from ``initializer(k)``, k = 1..restarts (start 0 is the current θ).
    progress : Progress or None
        ``progress(fraction, message, event)`` after each iteration; ``event`` is the history row
        with ``type="loss"`` (iteration, train_rmse, validation_rmse, restart, ...).
    optimizer : "lm" or "minpack"
        :func:`levenberg_marquardt` (Nielsen damping) or :func:`minpack` (MINPACK's trust
        region); both use the RTRL Jacobian and stop on the same validation rule.
    """
    if optimizer not in OPTIMIZERS:
        raise ValueError(f"optimizer must be one of {sorted(OPTIMIZERS)}, not {optimizer!r}")
    t_start = time.perf_counter()
    channel = score_channel or objective.channels[0]

    def score(obj: Objective, theta: np.ndarray, residuals: np.ndarray | None = None) -> float:
        return obj.errors(transfer(objective, obj, theta), residuals)[channel]["rmse"]

    runs = []
    best = None
    for k in range(restarts + 1):
        theta0 = objective.initial_theta() if k == 0 or initializer is None else initializer(k)
        rows: list[dict] = []
        state = {"best_val": np.inf, "best_theta": theta0.copy(), "since": 0}

        def record(it: int, theta: np.ndarray, cost: float, residuals: np.ndarray | None = None) -> bool:
            train_rmse = score(objective, theta, residuals)  # the LM residuals: no extra simulation
            row = {"restart": k, "iteration": it, "cost": cost, "train_rmse": train_rmse}
            value = train_rmse
            if validation is not None:
                value = row["validation_rmse"] = score(validation, theta)
            row["seconds"] = time.perf_counter() - t_start
            rows.append(row)
            if progress is not None:
                done = (k + min(1.0, it / max(1, max_iterations))) / (restarts + 1)
                progress(done, f"iteration {it}" + (f" (restart {k})" if k else ""), {"type": "loss", **row})
            if value < state["best_val"]:
                state.update(best_val=value, best_theta=theta.copy(), since=0)
            else:
                state["since"] += 1
            return validation is not None and state["since"] >= patience

        record(0, theta0, float("nan"))
        lm = OPTIMIZERS[optimizer](objective, theta0, max_iterations=max_iterations, callback=record)
        runs.append({"restart": k, "best": state["best_val"], "iterations": lm.iterations, "status": lm.status,
                     "theta": state["best_theta"], "last_theta": lm.theta, "history": rows})
        if best is None or state["best_val"] < best["best"]:
            best = runs[-1]
    objective._unpack(best["theta"])
    theta = best["theta"]
    val_err = None
    if validation is not None:
        val_err = validation.errors(transfer(objective, validation, theta))
    return TrainingResult(
        theta=theta, history=[row for run in runs for row in run["history"]],
        train_errors=objective.errors(theta), validation_errors=val_err,
        restarts=[{kk: v for kk, v in run.items() if kk not in ("theta", "last_theta", "history")} for run in runs],
        best_restart=best["restart"], seconds=time.perf_counter() - t_start, status=best["status"],
        last_theta=best["last_theta"])
