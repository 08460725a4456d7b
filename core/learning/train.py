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
from dataclasses import dataclass, field, replace
from typing import Callable, Sequence

import numpy as np

from semidae.core.numerics.dae import DEG, ParameterSelection, SemidaeError
from semidae.core.models.setup import Setup
from semidae.core.numerics.radau import NewtonSettings
from semidae.core.flayer.simulate import at_samples, simulate
from semidae.core.common.progress import Progress
from semidae.core.kernels.symbolic import SymbolicDAE
from semidae.core.models.reentry import SENSOR_SIGMA
from semidae.core.modules.laws import VisitedRange
from semidae.core.learning import robust as robust_loss
from semidae.core.learning.objective import RecordingsObjective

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
    #: the controls within each sample interval, SI, (N·m + 1, n_u) with m = :attr:`within`: the
    #: zero-order hold on the grid refined m times, row k·m + j held over the j-th m-th of interval
    #: k, for a control that switches between samples (a fractional control delay,
    #: :func:`semidae.core.diagnose.hypotheses.delayed`); the simulation then steps on that grid.
    #: None: row k of :attr:`u` held over interval k.
    controls_within: np.ndarray | None = None

    @property
    def u(self) -> np.ndarray:
        """Controls, SI, shape (N+1, n_u)."""
        return self.controls if self.controls is not None else np.asarray(self.alpha_rad)[:, None]

    @property
    def n_steps(self) -> int:
        return len(self.u) - 1

    @property
    def within(self) -> int:
        """The refinement m of :attr:`controls_within` (1 without it)."""
        if self.controls_within is None:
            return 1
        return (len(self.controls_within) - 1) // max(self.n_steps, 1)

    def rows(self, a: int, b: int) -> "Recorded":
        """Samples a … b (inclusive) of the recording, from time t0 + a·dt."""
        m = self.within
        return replace(self, t0_s=self.t0_s + a * self.dt_s,
                       alpha_rad=None if self.alpha_rad is None else self.alpha_rad[a:b + 1],
                       observed={c: x[a:b + 1] for c, x in self.observed.items()},
                       controls=None if self.controls is None else self.controls[a:b + 1],
                       controls_within=None if self.controls_within is None
                       else self.controls_within[a * m:b * m + 1])

    def present(self, channel: str) -> np.ndarray | None:
        """(N+1,) bool: where ``channel`` was sampled; None when every sample is present."""
        return present_mask(self.observed[channel])

    def n_present(self, channel: str) -> int:
        """Present samples of ``channel``."""
        m = self.present(channel)
        return len(self.observed[channel]) if m is None else int(m.sum())


def present_samples(recs) -> int:
    """Present samples over every recording and recorded channel: the K of a BIC's ln K (a missing
    sample is no datum, so it neither lowers χ² nor raises the penalty)."""
    return int(sum(r.n_present(c) for r in recs for c in r.observed))


def present_mask(x: np.ndarray) -> np.ndarray | None:
    """(n,) bool mask of the finite (present) samples of a channel, or None when all are present.

    A missing sample is NaN (:mod:`semidae.core.data.recordings`: an empty cell or ``nan`` in the
    CSV). None keeps the common case, a complete recording, on the unmasked code path."""
    ok = np.isfinite(x)
    return None if ok.all() else ok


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
class Objective(RecordingsObjective):
    """Weighted residuals over several recordings and their exact Jacobian.

    Evaluating it never changes ``model`` (:class:`semidae.core.learning.objective.RecordingsObjective`);
    :meth:`use` puts a θ into the model when asked (after a fit).

    Missing samples (NaN in ``Recorded.observed``: a dropped frame, a slow sensor) have no
    residual row: the rows are those of the present samples only (:func:`weighted_rows`), so the
    fit, its Jacobian and :meth:`errors` use what was recorded and nothing else.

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
    #: (n_data,) √ of the robust (Huber) weight of each data row, or None; frozen during one LM run
    #: (:func:`train` with ``robust="huber"`` sets it between runs: IRLS, :mod:`semidae.core.learning.robust`)
    row_weight: np.ndarray | None = None
    #: rows of a missing sample: ``"drop"`` (none; training) or ``"zero"`` (kept, residual and
    #: Jacobian 0, so the rows stay on each recording's time grid: the model-file diagnosis,
    #: whose tests, noise models and delay columns read residuals channel by channel on that grid)
    missing: str = "drop"

    def __post_init__(self) -> None:
        if not self.recordings:
            raise ValueError("at least one recording is needed")
        self.sigma = {**DEFAULT_SIGMA, **(self.sigma or {})}
        self._group_recordings(self.recordings)
        for c in self.channels:
            if c not in self.sigma or not self.sigma[c] > 0:
                raise ValueError(f"no positive noise level for channel {c!r}")
        self.n_model = self.selection.size
        self.n_init = len(self.initial_states) * len(self.recordings)
        self.n_params = self.n_model + self.n_init + len(self.offsets)
        if self.prior is None:
            self.prior = self.model.parameter_vector(self.selection)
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

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Open box (low, high), shape (P,) each, the parameters must stay in: constants from their
        ``Constant.low/high``, estimated initial states from their state's ``Variable.low/high``
        (SI), module weights and offsets unbounded. The optimizers keep their trials inside."""
        low, high = np.full(self.n_params, -np.inf), np.full(self.n_params, np.inf)
        consts = {c.name: c for c in self.model.constants}
        for kind, name, sl in self.selection.slices():
            if kind == "constant":
                low[sl] = getattr(consts[name], "low", -np.inf)
                high[sl] = getattr(consts[name], "high", np.inf)
        states = self.model.variables[0]
        for k, i in enumerate(self.initial_states * len(self.recordings)):
            low[self.n_model + k], high[self.n_model + k] = states[i].low, states[i].high
        return low, high

    def _unpack(self, theta: np.ndarray):
        """(initial states (R, n) per recording, SI; observation offsets by channel) of θ."""
        theta = np.asarray(theta, dtype=float)
        if theta.shape != (self.n_params,):
            raise ValueError(f"expected {self.n_params} parameters, got {theta.shape}")
        y0s = np.tile(self._y0_default, (len(self.recordings), 1))
        if self.initial_states:
            y0s[:, list(self.initial_states)] = theta[self.n_model:self.n_model + self.n_init].reshape(
                len(self.recordings), -1)
        offsets = dict(self.setup.observation_offsets)
        offsets.update(zip(self.offsets, theta[self.n_model + self.n_init:]))
        return y0s, offsets

    def use(self, theta: np.ndarray):
        """Put θ's model parameters into the model (after a fit: for what is simulated or saved
        next); returns :meth:`_unpack`'s (initial states, offsets) of θ."""
        out = self._unpack(theta)
        self.model.set_parameter_vector(self.selection, np.asarray(theta, dtype=float)[: self.n_model])
        return out

    # -------------------------------------------------------------- simulation
    def predict(self, theta: np.ndarray, jacobian: bool = False):
        """Per recording: dict channel -> prediction (N+1,), and with ``jacobian`` dict channel -> (N+1, P)."""
        t_start = time.perf_counter()
        y0s, offsets = self._unpack(theta)
        preds: list = [None] * len(self.recordings)
        jacs: list = [None] * len(self.recordings)
        self.last_trajectories = []  # (recording indices, Trajectory) of this call, for visited ranges and flags
        self.last_theta = np.array(theta, dtype=float)
        with self.evaluating(self.selection, self.last_theta[: self.n_model]):
            self._simulate_groups(y0s, offsets, preds, jacs, jacobian)
        self.stats["jacobians" if jacobian else "simulations"] += 1
        self.stats["seconds"] += time.perf_counter() - t_start
        return preds, (jacs if jacobian else None)

    def _simulate_groups(self, y0s: np.ndarray, offsets: dict, preds: list, jacs: list, jacobian: bool) -> None:
        """Fill ``preds``/``jacs`` per recording, one batched simulation per group (model already at θ)."""
        n_init_each = len(self.initial_states)
        for idx in self._groups:
            recs = [self.recordings[i] for i in idx]
            m = recs[0].within  # a group shares it (simulation_groups)
            u = np.stack([r.u if m == 1 else r.controls_within for r in recs])
            z0 = getattr(self.setup, "z0_guess", None)
            tr = simulate(self.model, u, y0s[idx], t0=np.array([r.t0_s for r in recs]), h=recs[0].dt_s / m,
                          stages=self.setup.stages, form=self.setup.form,
                          z0_guess=(np.broadcast_to(z0, (len(idx), self.model.n_z)) if self.model.n_z and z0 is not None
                                    and np.size(z0) == self.model.n_z else None),
                          parameters=self.selection if jacobian else None,
                          initial_state_parameters=self.initial_states if jacobian else (),
                          sensitivity_mode=self.sensitivity_mode,
                          newton=NewtonSettings(rtol=self.newton_tolerance, atol=self.newton_tolerance))
            if m > 1:
                tr = at_samples(tr, m)
            self.last_trajectories.append((idx, tr))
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

    def residuals(self, theta: np.ndarray, jacobian: bool = False):
        """r (K,) = (prediction − recorded)/σ stacked, plus the ridge rows; J (K, P) with ``jacobian``."""
        preds, jacs = self.predict(theta, jacobian)
        rs, Js = self.weighted_data_rows(*weighted_rows(self.recordings, preds, jacs, self.sigma, self.missing),
                                         self.row_weight)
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

    def data_rows(self) -> int:
        """Number of data rows of the residual vector: present samples over recordings and channels
        (every sample with ``missing="zero"``)."""
        if self.missing == "zero":
            return sum(len(r.observed[c]) for r in self.recordings for c in r.observed)
        return sum(r.n_present(c) for r in self.recordings for c in r.observed)

    def errors(self, theta: np.ndarray, residuals: np.ndarray | None = None,
               weighted: bool = False) -> dict[str, dict[str, float]]:
        """Per channel: MSE and RMSE (boundary units) over the present samples of all recordings.

        ``residuals`` from :meth:`residuals` at the same θ saves the simulation. The errors are
        plain; ``weighted`` (with :attr:`row_weight` set): of the Huber-weighted rows, what a
        robust fit minimises.
        """
        n_data = self.data_rows()
        diffs, pos = {}, 0
        w = self.row_weight
        if residuals is None:
            preds, _ = self.predict(theta)
            for i, r in enumerate(self.recordings):
                for c in sorted(r.observed):
                    d = preds[i][c] - r.observed[c]
                    m = r.present(c)
                    n = len(d) if self.missing == "zero" or m is None else int(m.sum())  # its rows
                    ws = w[pos:pos + n] if weighted and w is not None else None
                    if m is not None:
                        d = d[m]
                        ws = ws[m] if ws is not None and n == len(m) else ws
                    diffs[(i, c)] = d if ws is None else d * ws
                    pos += n
        else:
            flat = residuals[:n_data]
            if not weighted and w is not None:
                flat = flat / w
            for i, r in enumerate(self.recordings):
                for c in sorted(r.observed):
                    m = r.present(c)
                    n = len(r.observed[c]) if self.missing == "zero" else r.n_present(c)
                    seg = flat[pos:pos + n]
                    if m is not None and self.missing == "zero":
                        seg = seg[m]
                    diffs[(i, c)] = seg * self.sigma[c]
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
                  sigma: dict[str, float], missing: str = "drop") -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The data rows of a residual vector: (prediction − recorded)/σ per recording and sorted
    channel, and, when ``jacs`` is given, their Jacobian rows (shapes (n,) and (n, P)).

    Missing samples (NaN recorded): ``missing="drop"`` leaves their rows out (n = present
    samples); ``"zero"`` keeps every row (n = N+1) with residual and Jacobian rows 0 at a missing
    sample, so the rows stay on the time grid (the diagnosis' tests need that) while adding
    nothing to ‖r‖² or JᵀJ. A complete channel takes the unmasked path: the same numbers, bit for bit.
    """
    if missing not in ("drop", "zero"):
        raise ValueError(f"missing must be 'drop' or 'zero', not {missing!r}")
    rs, Js = [], []
    for i, r in enumerate(recordings):
        for c in sorted(r.observed):
            x = r.observed[c]
            m = present_mask(x)
            row = (preds[i][c] - x) / sigma[c]
            Jc = jacs[i][c] / sigma[c] if jacs is not None else None
            if m is not None and missing == "drop":
                row = row[m]
                Jc = Jc[m] if Jc is not None else None
            elif m is not None:
                row = np.where(m, row, 0.0)
                Jc = np.where(m[:, None], Jc, 0.0) if Jc is not None else None
            rs.append(row)
            if Jc is not None:
                Js.append(Jc)
    return rs, Js


def transfer(source: Objective, target: Objective, theta: np.ndarray, starts: dict[str, str] | None = None) -> np.ndarray:
    """θ of ``target`` carrying the model parameters, offsets and fitted initial states of ``source``'s θ.

    Initial states are per recording: a recording of ``target`` gets the initial states
    ``source`` fitted for the recording of the same name, or for ``starts[its name]`` (e.g.
    ``{"validation": "estimation"}`` when both records start from one unknown state), for the
    states both estimate; other recordings keep ``target``'s defaults (``Setup.y0``).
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
    src_rec = {r.name: i for i, r in enumerate(source.recordings)}
    starts = starts or {}
    unknown = sorted(set(starts.values()) - set(src_rec))
    if unknown:
        raise ValueError(f"initial states of recording(s) {unknown} are not fitted; fitted: {sorted(src_rec)}")
    for i, r in enumerate(target.recordings):
        name = starts.get(r.name, r.name)
        if name not in src_rec:
            continue
        for k, state in enumerate(target.initial_states):
            if state in source.initial_states:
                src = source.n_model + src_rec[name] * len(source.initial_states) + source.initial_states.index(state)
                out[target.n_model + i * len(target.initial_states) + k] = theta[src]
    return out


def fitted_quantities(objective: Objective, theta: np.ndarray) -> dict:
    """The fitted initial states and sensor offsets of θ, by name, in boundary units.

    Returns ``{"initial_states": {recording: {state column (unit in the name): value}},
    "offsets": {channel column: value}}`` — e.g. ``{"estimation": {"x1_V": 2.7, "x2_V": 5.1}}``.
    """
    theta = np.asarray(theta, dtype=float)
    states = objective.model.variables[0]
    init = {}
    for i, r in enumerate(objective.recordings):
        base = objective.n_model + i * len(objective.initial_states)
        init[r.name] = {states[s].column: float(theta[base + k] * states[s].scale)
                        for k, s in enumerate(objective.initial_states)}
    start = objective.n_model + objective.n_init
    return {"initial_states": init, "offsets": {c: float(theta[start + j]) for j, c in enumerate(objective.offsets)}}


@dataclass
class LMResult:
    """Where an optimizer ended: θ, ½‖r‖², accepted iterations, why it stopped.

    ``status`` is one of "ftol", "xtol" (converged), "max_iterations", "stopped_by_callback",
    "no_progress" (every trial was rejected until the damping reached its ceiling),
    "infeasible_start" (θ0 itself cannot be simulated) or, for :func:`minpack`, "converged
    (MINPACK status k)" and the fallback statuses it documents. ``infeasible_trials`` counts
    trial points rejected because they left a function's domain (NaN/inf residuals or
    Jacobian, a NewtonError or ConstraintError of the simulation, a parameter outside its bounds).
    """

    theta: np.ndarray
    cost: float
    iterations: int
    status: str
    history: list[dict]
    infeasible_trials: int = 0
    message: str = ""

    @property
    def converged(self) -> bool:
        """Whether a convergence test ended the run (of the core LM, MINPACK, or the LM MINPACK fell back to)."""
        return self.status.startswith("converged") or self.status.rsplit("lm: ", 1)[-1] in CONVERGED


#: statuses that claim convergence
CONVERGED = ("ftol", "xtol", "stationary_at_bounds")


class Infeasible(Exception):
    """A trial θ outside the domain of the model's functions (see :func:`feasible_residuals`)."""


def feasible_residuals(objective, theta: np.ndarray, jacobian: bool = False,
                       bounds: tuple[np.ndarray, np.ndarray] | None = None):
    """``objective.residuals(θ, jacobian)``, raising :class:`Infeasible` when θ leaves the domain.

    The domain is left when θ is outside ``bounds`` (open box), when the simulation fails
    (:class:`SemidaeError`: a stage Newton iteration met non-finite values, an infeasible
    constraint) or when the residuals or the Jacobian are not all finite (√ of a negative
    level, log of zero). Floating-point warnings of such trials are silenced: the optimizer
    rejects them and retries with more damping, which is their whole consequence.
    """
    theta = np.asarray(theta, dtype=float)
    if not np.all(np.isfinite(theta)):
        raise Infeasible("non-finite parameters")
    if bounds is not None and not np.all((theta > bounds[0]) & (theta < bounds[1])):
        raise Infeasible("parameters outside their bounds")
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        try:
            r, J = objective.residuals(theta, jacobian=jacobian)
        except (SemidaeError, FloatingPointError) as exc:
            raise Infeasible(str(exc)) from None
    if not np.all(np.isfinite(r)) or (J is not None and not np.all(np.isfinite(J))):
        raise Infeasible("non-finite residuals or Jacobian (a function evaluated outside its domain)")
    return r, J


def parameter_bounds(objective) -> tuple[np.ndarray, np.ndarray] | None:
    """The objective's open parameter box (low, high), shape (P,) each, or None when unbounded.

    Objectives expose it as ``bounds()``; without one, or with every bound infinite, None.
    """
    get = getattr(objective, "bounds", None)
    if get is None:
        return None
    low, high = (np.asarray(b, dtype=float) for b in get())
    if not (np.any(np.isfinite(low)) or np.any(np.isfinite(high))):
        return None
    return low, high


def _margins(theta: np.ndarray, bounds) -> tuple[np.ndarray, np.ndarray]:
    """Distances kept from the lower and upper bounds: 1e-6 max(|b|, |θ|, 1e-9) (0 for an infinite b)."""
    out = []
    for b in bounds:
        finite = np.isfinite(b)
        out.append(np.where(finite, 1e-6 * np.maximum(np.maximum(np.abs(np.where(finite, b, 0.0)), np.abs(theta)), 1e-9),
                            0.0))
    return out[0], out[1]


def _inside(theta: np.ndarray, bounds) -> np.ndarray:
    """θ projected into the open box, kept :func:`_margins` away from each finite bound."""
    ml, mh = _margins(theta, bounds)
    return np.minimum(np.maximum(theta, bounds[0] + ml), bounds[1] - mh)


def _start(objective, theta0, bounds):
    """(θ0 inside the box, the box, (r, J) at θ0 — or the "infeasible_start" LMResult)."""
    if isinstance(bounds, str):
        bounds = parameter_bounds(objective)
    theta = np.asarray(theta0, dtype=float).copy()
    if bounds is not None:
        theta = _inside(theta, bounds)
    try:
        return theta, bounds, feasible_residuals(objective, theta, jacobian=True, bounds=bounds)
    except Infeasible as exc:
        return theta, bounds, LMResult(theta, float("nan"), 0, "infeasible_start", [], 0, str(exc))


def levenberg_marquardt(
    objective: Objective,
    theta0: np.ndarray,
    *,
    max_iterations: int = 50,
    ftol: float = 1e-10,
    xtol: float = 1e-10,
    lambda0: float = 1e-3,
    callback: Callable[[int, np.ndarray, float, np.ndarray], bool] | None = None,
    bounds: tuple[np.ndarray, np.ndarray] | None | str = "objective",
) -> LMResult:
    """Minimise ½‖r(θ)‖² by Levenberg–Marquardt with the RTRL Jacobian.

    Steps solve min ‖J δ + r‖² + λ ‖D δ‖², D² = diag(JᵀJ) (Marquardt scaling), through an
    augmented least-squares problem; λ follows Nielsen's update. ``callback(iteration, θ, cost, r)``
    runs after every accepted step (r: the residuals there) and may return True to stop. Each
    trial is one RTRL pass (residuals and Jacobian; its trajectory is a plain pass's, bit for bit),
    so an accepted trial is not simulated again; a rejected one costs its sensitivities in vain
    (the paper's training: 13 of 43 trials rejected, 0.2 s of CPU saved; the same iterates).

    A trial θ + δ outside the domain (:func:`feasible_residuals`: NaN, a failed simulation) is
    rejected like a step that does not decrease the cost: λ grows (λ ← νλ, ν ← 2ν) and a
    shorter, more gradient-like step is tried; when λ passes 1e16 without an accepted step the
    status is "no_progress", never a convergence. With ``bounds`` (default: the objective's
    ``bounds()``, e.g. tank levels above zero; None: none) the method is the projected LM of
    Kanzow, Yamashita & Fukushima (J. Comput. Appl. Math. 172, 2004): parameters at a bound whose
    gradient points out of the box are frozen for the step, the others take the damped step,
    and the trial is projected into the open box, so an unobserved initial level that wants to
    go below zero stops at the boundary while the other parameters keep moving. Without finite
    bounds every operation is the unconstrained method's.
    """
    theta, bounds, start = _start(objective, theta0, bounds)
    if isinstance(start, LMResult):
        return start
    r, J = start
    cost = 0.5 * float(r @ r)
    lam, nu = lambda0, 2.0
    history = [{"iteration": 0, "cost": cost, "lambda": lam}]
    status = "max_iterations"
    it = infeasible = 0
    while it < max_iterations:
        d2 = np.maximum(np.einsum("ij,ij->j", J, J), 1e-12 * max(1.0, float(np.max(np.einsum("ij,ij->j", J, J)))))
        b = np.concatenate([-r, np.zeros(len(theta))])
        if bounds is None:
            A = np.vstack([J, np.diag(np.sqrt(lam * d2))])
            delta = np.linalg.lstsq(A, b, rcond=None)[0]
        else:
            grad = J.T @ r
            ml, mh = _margins(theta, bounds)
            at_low = theta - bounds[0] <= 2 * ml  # on the (projected) lower bound
            at_high = bounds[1] - theta <= 2 * mh
            free = ~((at_low & (grad > 0)) | (at_high & (grad < 0)))
            A = np.vstack([J[:, free], np.diag(np.sqrt(lam * d2[free]))])
            if not free.any():  # every gradient component points out of the box: a bounded stationary point
                status = "stationary_at_bounds"
                break
            delta = np.zeros_like(theta)
            delta[free] = np.linalg.lstsq(A, np.concatenate([-r, np.zeros(int(free.sum()))]), rcond=None)[0]
            delta = _inside(theta + delta, bounds) - theta
        predicted = -(float(r @ (J @ delta)) + 0.5 * float((J @ delta) @ (J @ delta)))
        try:
            # the trial carries its sensitivities: an RTRL pass gives the plain pass's trajectory bit
            # for bit, so an accepted trial (most are) is not simulated again for its Jacobian
            r_new, J_new = feasible_residuals(objective, theta + delta, jacobian=True, bounds=bounds)
            cost_new = 0.5 * float(r_new @ r_new)
            trial_ok = True
        except Infeasible:  # outside the domain, or its sensitivities leave it (an infinite slope)
            cost_new, trial_ok = np.inf, False  # a bad step, more damping
            infeasible += 1
        rho = (cost - cost_new) / predicted if predicted > 0 else -1.0
        accepted = trial_ok and rho > 0
        if accepted:
            it += 1
            theta = theta + delta
            improvement = (cost - cost_new) / max(cost, 1e-300)
            r, J = r_new, J_new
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
    return LMResult(theta, cost, it, status, history, infeasible)


class _Stop(Exception):
    pass


def minpack(
    objective: Objective,
    theta0: np.ndarray,
    *,
    max_iterations: int = 50,
    callback: Callable[[int, np.ndarray, float, np.ndarray], bool] | None = None,
    bounds: tuple[np.ndarray, np.ndarray] | None | str = "objective",
    fallback: bool = True,
) -> LMResult:
    """Minimise ½‖r(θ)‖² by MINPACK's LM (``lmder``) with the RTRL Jacobian.

    MINPACK asks for the Jacobian once per accepted iterate, so that is where ``callback``
    (same contract as in :func:`levenberg_marquardt`) runs. Each residual evaluation carries
    its sensitivities (one RTRL pass costs about 1.4 plain simulations), so an accepted point
    is not simulated twice.

    MINPACK knows no domains: a trial point outside one (:func:`feasible_residuals`; also a
    point outside ``bounds``) gets residuals 100× the current ones, which MINPACK rejects,
    shrinking its trust region tenfold. Its first trial radius is 100 ‖D θ0‖, so a run of such
    rejections can shrink the region below ``xtol`` and MINPACK then reports convergence
    (status 2 or 3) at a point it never tested a feasible step from — on the Cascaded Tanks
    data that was "converged" at iteration 0 with the fit unchanged. Such an ending (MINPACK
    stopped on a test while the trials since its last accepted iterate were infeasible) is
    reported as "minpack: trust region collapsed on infeasible trials" and, with ``fallback``,
    :func:`levenberg_marquardt` continues from that iterate with the remaining iteration
    budget; the status then reads "minpack collapsed at iteration k; lm: <its status>".
    """
    from scipy.optimize import least_squares

    theta0, bounds, start = _start(objective, theta0, bounds)
    if isinstance(start, LMResult):
        return start
    r0, J0 = start
    cache = {theta0.tobytes(): (r0, J0)}
    state = {"it": 0, "theta": theta0, "r": r0, "cost": 0.5 * float(r0 @ r0), "status": "max_iterations",
             "infeasible": 0, "infeasible_since_accept": 0, "trials_since_accept": 0}
    history = [{"iteration": 0, "cost": state["cost"]}]

    def fun(th):
        key = th.tobytes()
        if key not in cache:
            cache.clear()
            state["trials_since_accept"] += 1
            try:
                cache[key] = feasible_residuals(objective, th, jacobian=True, bounds=bounds)
            except Infeasible:
                state["infeasible"] += 1
                state["infeasible_since_accept"] += 1
                return 100.0 * state["r"]  # 10⁴× the cost: rejected, the trust region shrinks tenfold
        return cache[key][0]

    def jac(th):
        key = th.tobytes()
        if key not in cache:
            fun(th)
        if key not in cache:  # only an infeasible point lands here; MINPACK never accepts one
            raise _Stop
        r, J = cache[key]
        moved = not np.array_equal(th, state["theta"])
        if moved:
            state["it"] += 1
            state.update(theta=th.copy(), r=r, cost=0.5 * float(r @ r), infeasible_since_accept=0,
                         trials_since_accept=0)
            history.append({"iteration": state["it"], "cost": state["cost"]})
            if callback is not None and callback(state["it"], th.copy(), state["cost"], r):
                state["status"] = "stopped_by_callback"
                raise _Stop
            if state["it"] >= max_iterations:
                raise _Stop
        return J

    collapsed = False
    try:
        sol = least_squares(fun, theta0, jac=jac, method="lm")
        collapsed = state["infeasible_since_accept"] > 0 and sol.status in (2, 3, 4)
        state["status"] = f"converged (MINPACK status {sol.status})" if not collapsed else \
            "minpack: trust region collapsed on infeasible trials"
        if not collapsed and not np.array_equal(sol.x, state["theta"]) and sol.x.tobytes() in cache:
            r = cache[sol.x.tobytes()][0]
            state.update(theta=sol.x.copy(), cost=0.5 * float(r @ r))
    except _Stop:
        pass
    result = LMResult(state["theta"], state["cost"], state["it"], state["status"], history, state["infeasible"])
    if collapsed and fallback and state["it"] < max_iterations:
        offset = state["it"]

        def shifted(it, th, cost, r):
            return callback(offset + it, th, cost, r) if callback is not None else False

        lm = levenberg_marquardt(objective, state["theta"], max_iterations=max_iterations - offset,
                                 callback=shifted, bounds=bounds)
        history += [{**row, "iteration": offset + row["iteration"], "optimizer": "lm"} for row in lm.history[1:]]
        result = LMResult(lm.theta, lm.cost, offset + lm.iterations,
                          f"minpack collapsed at iteration {offset}; lm: {lm.status}", history,
                          state["infeasible"] + lm.infeasible_trials)
    return result


OPTIMIZERS = {"lm": levenberg_marquardt, "minpack": minpack}


def visited_ranges(objective: Objective, theta: np.ndarray, slots: Sequence[str]) -> dict[str, VisitedRange]:
    """Per slot, the min and max of each of its inputs over the samples of ``objective``'s
    trajectories at θ (SI; one simulation, none when the last one was at θ)."""
    if not slots:
        return {}
    if not np.array_equal(getattr(objective, "last_theta", None), theta):
        objective.predict(theta)
    lows: dict[str, list] = {s: [] for s in slots}
    highs: dict[str, list] = {s: [] for s in slots}
    for _, tr in objective.last_trajectories:
        B, N1 = tr.y.shape[:2]
        t = np.broadcast_to(tr.t_s, (B, N1)).reshape(-1)
        with objective.evaluating(objective.selection, np.asarray(theta, dtype=float)[: objective.n_model]) as model:
            X = model.slot_input_values(t, tr.y.reshape(B * N1, -1), tr.z.reshape(B * N1, -1), tr.u.reshape(B * N1, -1))
        for s in slots:
            lows[s].append(X[s].min(axis=0))
            highs[s].append(X[s].max(axis=0))
    return {s: VisitedRange(np.min(lows[s], axis=0), np.max(highs[s], axis=0)) for s in slots}


def _named_flags(objective: Objective) -> list[dict]:
    """The extrapolation flags of ``objective``'s last simulations, with recording names."""
    out = []
    for idx, tr in objective.last_trajectories:
        for f in tr.extrapolation:
            out.append({"recording": objective.recordings[idx[f["trajectory"]]].name,
                        **{k: v for k, v in f.items() if k != "trajectory"}})
    return out


def robust_weights(objective: Objective, theta: np.ndarray) -> tuple[np.ndarray, list[dict]]:
    """Huber √weights of ``objective``'s data rows at θ and the outliers (:mod:`semidae.core.learning.robust`).

    The spike score of each (recording, channel) series is computed on its residual (prediction −
    recorded)/σ over the time grid, neighbours being the adjacent present samples; one simulation."""
    preds, _ = objective.predict(theta)
    ws, listed = [], []
    for i, r in enumerate(objective.recordings):
        for c in sorted(r.observed):
            m = r.present(c)
            res = np.where(m if m is not None else True, preds[i][c] - r.observed[c], 0.0) / objective.sigma[c]
            z, dev = robust_loss.spike_scores(res, r.u, m)
            w = robust_loss.huber_weight(z)
            ws.append(np.sqrt(w if m is None or objective.missing == "zero" else w[m]))
            for k in np.flatnonzero(np.abs(z) > robust_loss.OUTLIER_Z):
                listed.append(robust_loss.outlier_entry(r.name, r.t0_s, r.dt_s, k, c, z[k], dev[k]))
    return np.concatenate(ws), listed


#: IRLS rounds of a robust training run at most (weights recomputed between LM runs)
ROBUST_ROUNDS = 4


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
    converged: bool = False  # whether a convergence test ended the kept restart (see LMResult.converged)
    initial_states: dict = field(default_factory=dict)  # recording -> {state column: fitted value} (boundary units)
    offsets: dict = field(default_factory=dict)  # channel column -> fitted sensor offset (boundary units)
    parameters: dict = field(default_factory=dict)  # selected parameter name -> fitted value (SI)
    visited_ranges: dict = field(default_factory=dict)  # neural slot -> {input: [min, max]} over the training samples (SI)
    extrapolation: list = field(default_factory=list)  # validation samples outside them (Trajectory.extrapolation + recording)
    robust: str = "none"  # "huber": IRLS with Huber weights (see train)
    outliers: list = field(default_factory=list)  # training samples treated as outliers (robust="huber")
    robust_rounds: int = 0  # IRLS rounds run


def train(objective: Objective, *, robust: str = "none", progress: Progress | None = None, **kwargs) -> TrainingResult:
    """Fit with LM, watching a validation set; keep the best parameters seen (:func:`train_once`).

    ``robust="huber"``: spikes in the training recordings are down-weighted by iteratively
    reweighted least squares of a Huber loss, the same weighting as the diagnosis
    (:mod:`semidae.core.learning.robust`): train, compute the spike scores of the residual at the
    kept θ and the weights √min(1, k/|z|), freeze them on the objective's data rows, train again
    from the kept θ (no restarts after the first round). The LM iteration budget
    ``max_iterations`` is shared, not multiplied: each round gets a 1/:data:`ROBUST_ROUNDS` share,
    and once the weights settle (max |Δ√w| < 0.01 between rounds), or in round ROBUST_ROUNDS, the
    last round gets the rest (more iterations would be a different fit: without validation a
    neural module keeps fitting noise). The spike score is local (a sample against its
    neighbours), so weights from a fit that has not converged already single out the spikes.
    The validation objective stays unweighted. The result lists the training samples treated as outliers
    (|z| > OUTLIER_Z) with row, channel and size in σ; its ``train_errors`` are plain errors over
    every present sample, outliers included. ``"none"`` (default): plain least squares.
    Other keyword arguments: :func:`train_once`.
    """
    if robust not in robust_loss.ROBUST:
        raise ValueError(f"robust must be one of {', '.join(robust_loss.ROBUST)}, not {robust!r}")
    if robust == "none":
        return train_once(objective, progress=progress, **kwargs)
    total = int(kwargs.pop("max_iterations", 40))
    per_round = max(1, -(-total // ROBUST_ROUNDS))
    saved = objective.row_weight
    history: list[dict] = []
    t_start = time.perf_counter()
    try:
        objective.row_weight = None
        res, used, k, settled = None, 0, 0, False
        while used < total:
            last = settled or k == ROBUST_ROUNDS - 1
            budget = total - used if last else min(per_round, total - used)

            def say(f, m, e=None, k=k, used=used, budget=budget):
                if progress is not None:
                    progress((used + f * budget) / total, f"robust round {k + 1}: {m}",
                             None if e is None else {**e, "round": k})
            more = {} if k == 0 else {"restarts": 0, "theta0": res.theta}
            res = train_once(objective, progress=say, max_iterations=budget, **{**kwargs, **more})
            history += [{**row, "round": k} for row in res.history]
            used += budget
            k += 1
            w, listed = robust_weights(objective, res.theta)
            old = objective.row_weight
            objective.row_weight = w
            settled = old is not None and float(np.max(np.abs(old - w))) < 1e-2
            if last or (settled and res.converged):
                break
        res.train_errors = objective.errors(res.theta)
    finally:
        objective.row_weight = saved
    res.history, res.robust, res.outliers, res.robust_rounds = history, "huber", listed, k
    res.seconds = time.perf_counter() - t_start
    return res


def train_once(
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
    theta0: np.ndarray | None = None,
    validation_starts: dict[str, str] | None = None,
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
    theta0 : ndarray (P,) or None
        Start 0 (default ``objective.initial_theta()``: current weights, ``Setup.y0``). Pass a
        previous result's ``theta`` to continue training from a fitted model, its fitted initial
        states and offsets included.
    validation_starts : dict or None
        Validation recording name -> training recording whose fitted initial states it starts
        from (:func:`transfer`; recordings of the same name match without it). The validation
        objective must list those states in its ``initial_states`` (they are carried, not fitted).
    """
    if optimizer not in OPTIMIZERS:
        raise ValueError(f"optimizer must be one of {sorted(OPTIMIZERS)}, not {optimizer!r}")
    t_start = time.perf_counter()
    channel = score_channel or objective.channels[0]
    # neural modules being fitted: their visited ranges are recorded anew at the end; meanwhile
    # no window of an earlier range (CorrectedLaw's fade) holds the correction back
    neural = [name for kind, name, _ in objective.selection.entries
              if kind == "module" and hasattr(objective.model.modules[name], "visited")]
    for name in neural:
        objective.model.modules[name].visited = None

    def score(obj: Objective, theta: np.ndarray, residuals: np.ndarray | None = None) -> float:
        # the training objective is judged by what it minimises (Huber-weighted rows in a robust round)
        return obj.errors(transfer(objective, obj, theta, validation_starts), residuals,
                          weighted=obj is objective)[channel]["rmse"]

    runs = []
    best = None
    for k in range(restarts + 1):
        if k == 0:
            start = objective.initial_theta() if theta0 is None else np.asarray(theta0, dtype=float).copy()
        else:
            start = objective.initial_theta() if initializer is None else initializer(k)
        rows: list[dict] = []
        state = {"best_val": np.inf, "best_theta": start.copy(), "since": 0}

        def record(it: int, theta: np.ndarray, cost: float, residuals: np.ndarray | None = None) -> bool:
            train_rmse = score(objective, theta, residuals)  # the LM residuals: no extra simulation
            row = {"restart": k, "iteration": it, "cost": cost, "train_rmse": train_rmse}
            value = train_rmse
            if validation is not None:
                # judged as it will be used: neural slots know the range this iterate's training
                # trajectories visited (a CorrectedLaw fades its correction beyond it)
                for name, rng in visited_ranges(objective, theta, neural).items():
                    objective.model.modules[name].visited = rng
                value = row["validation_rmse"] = score(validation, theta)
                for name in neural:
                    objective.model.modules[name].visited = None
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

        try:
            with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
                record(0, start, float("nan"))
        except SemidaeError as exc:  # this start cannot be simulated: say so, try the next one
            runs.append({"restart": k, "best": np.inf, "iterations": 0, "status": "infeasible_start",
                         "message": str(exc), "converged": False, "infeasible_trials": 0,
                         "theta": start, "last_theta": start, "history": rows})
            continue
        lm = OPTIMIZERS[optimizer](objective, start, max_iterations=max_iterations, callback=record)
        runs.append({"restart": k, "best": state["best_val"], "iterations": lm.iterations, "status": lm.status,
                     "converged": lm.converged, "infeasible_trials": lm.infeasible_trials,
                     "theta": state["best_theta"], "last_theta": lm.theta, "history": rows})
        if best is None or state["best_val"] < best["best"]:
            best = runs[-1]
    if best is None:
        raise SemidaeError(f"no start of {restarts + 1} could be simulated; the first: {runs[0]['message']}")
    objective.use(best["theta"])  # train leaves the model at the kept θ (the objective itself never changes it)
    theta = best["theta"]
    ranges = visited_ranges(objective, theta, neural)
    for name, rng in ranges.items():
        objective.model.modules[name].visited = rng
    val_err, flags = None, []
    if validation is not None:
        val_err = validation.errors(transfer(objective, validation, theta, validation_starts))
        flags = _named_flags(validation)
    return TrainingResult(
        theta=theta, history=[row for run in runs for row in run["history"]],
        train_errors=objective.errors(theta), validation_errors=val_err,
        restarts=[{kk: v for kk, v in run.items() if kk not in ("theta", "last_theta", "history")} for run in runs],
        best_restart=best["restart"], seconds=time.perf_counter() - t_start, status=best["status"],
        last_theta=best["last_theta"], converged=best["converged"],
        parameters=dict(zip(objective.selection.names(), map(float, theta[: objective.n_model]))),
        visited_ranges={name: {inp: [float(lo), float(hi)] for inp, lo, hi in
                               zip(objective.model.slot(name).input_names, r.low, r.high)} for name, r in ranges.items()},
        extrapolation=flags, **fitted_quantities(objective, theta))
