"""Localising a model–data mismatch on any model file: which equation, from when, driven by what.

The generic counterpart of :mod:`semidae.core.diagnose.locate` (which is bound to the reentry
vehicle). Everything is linearised around the fitted nominal model and costs no extra fit:

**Per-step linearisation.** At the fit, the discrete Radau map of a model file's DAE is
y_{k+1} = F_k(y_k, p) (p: screening parameters held over step k). One batched RTRL call of
N one-step trajectories, started at the fitted samples y_k with their controls, gives the exact
per-step Jacobians

    A_k = ∂y_{k+1}/∂y_k (n, n),   B_k = ∂y_{k+1}/∂p (n, P),
    C_{k+1} = ∂(channel)_{k+1}/∂y_k,   D_{k+1} = ∂(channel)_{k+1}/∂p   (through step k),

for P = n additive terms δ_i (a constant added to the right-hand side of state equation i; see
:func:`augmented_model`) and every declared constant. Taking the channel at sample k+1 through
the step that produced it keeps the algebraic variable the run has there (the last stage's: order
s in the "index2" form, not a fresh consistent solve). A change that acts over step k with weight
w_k moves the state by the linear recursion x_{k+1} = A_k x_k + B_k w_k (x_0 = 0) and the channel
at sample k+1 by C_{k+1} x_k + D_{k+1} w_k. The recursion never inverts the transition
Φ(t) = Π A_k: the form Φ(t) Σ_s Φ(s)⁻¹ B_s w_s that :mod:`~semidae.core.diagnose.locate` uses
breaks down for a decaying system (‖Φ(s)⁻¹‖ grows like exp(s/τ); on the aircraft example's
short-period mode Φ is numerically singular after 15 s, benchmarks/bench_model_locate.py); the
per-step chain is exact for the discrete map and well conditioned. Π A_k equals the full run's
initial-state sensitivity to Newton tolerance (tested).

**Score tests.** Output columns X (K, p) of a candidate change, in the objective's residual order
(recording, then sorted channel; noise units), are regressed against the nominal residual r0 (K,)
orthogonal to the nuisance basis Q (estimated initial states, sensor offsets):
:func:`semidae.core.diagnose.regression.projected_gain` (χ² gain ≈ χ²_p under the null for white
unit noise; ``transform`` prewhitens or re-weights rows, as in locate).

- :func:`additive_columns`: an additive error δf_i(t) = w(t) in state equation i;
- :func:`equation_map`: δf_i piecewise constant on time bins, per equation: an equation × time
  map of z-scores and estimates (SI per second);
- :func:`onset_columns` / :func:`onset_profile`: a change switched on at t_on (the forcing is
  zero before it), the profile of the gain over t_on, its maximiser and a Δχ² = 1 interval;
- :func:`rank_drivers`: δf_i piecewise constant in quantile bins of a candidate driver (every
  state, algebraic variable, control, output, ``definitions`` entry of the file, and time t),
  with its gain over a constant error and beyond a time trend of the same size;
- :func:`rank_equations`: which equation, from the best driver-shaped error of each (the time
  map alone often cannot tell equations apart: see there);
- :func:`channel_table`: RMS and whiteness per channel.

**Constrained (index-2) models.** The additive δ_i enters f_i before the constraint acts: the
one-step map includes the constraint force's reaction (the algebraic variable adjusts so that
the step stays on the manifold g = 0), so B_k is the effect of δf_i *projected on the manifold*,
and D_k the direct change of the constraint force (e.g. a rod tension). An equation error whose
direction the constraint cancels has a zero column (gain 0, the map reports it as unobservable);
equation errors in the velocity equations are what the map estimates there, as the
force-per-mass a free body would need, after the constraint has taken its normal component.

References: the score (Lagrange-multiplier) test, Rao (1948), Silvey (1959); the discrete
sensitivity recursion, e.g. Hairer & Wanner, *Solving ODEs II*, §VII (Radau IIA).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Callable, Sequence

import numpy as np
import sympy as sp

from semidae.core.diagnose.regression import nuisance_basis, projected_gain, ridge_fit
from semidae.core.flayer.simulate import simulate
from semidae.core.kernels.symbolic import Constant, SymbolicDAE
from semidae.core.learning.train import present_samples
from semidae.core.numerics.radau import NewtonSettings

#: a column set as a function of an activity window: per recording (N+1,) weights -> (K, p)
ColumnsFn = Callable[[list[np.ndarray]], np.ndarray]


# ----------------------------------------------------------------------------- the screening
@dataclass
class StepJacobians:
    """The per-step linearisation of one recording (see the module docstring).

    A : (N, n, n)     ∂y_{k+1}/∂y_k
    B : (N, n, P)     ∂y_{k+1}/∂p of a parameter acting over step k
    C : dict channel -> (N+1, n)  row 0: ∂channel_0/∂y_0; row k ≥ 1: ∂channel_k/∂y_{k−1} (through
        step k−1, so that the algebraic variable at sample k is the one the run produces: the last
        stage's, order s in the "index2" form, or the re-solved one after a control switch)
    D : dict channel -> (N+1, P)  row 0: ∂channel_0/∂p; row k ≥ 1: ∂channel_k/∂p with p acting
        over step k−1 (direct effects through the algebraic variables and the outputs)
    """

    A: np.ndarray
    B: np.ndarray
    C: dict[str, np.ndarray]
    D: dict[str, np.ndarray]


@dataclass
class ModelScreening:
    """Sensitivities at the nominal fit of a model file, stacked in the objective's residual order.

    Attributes
    ----------
    fm : FileModel
    objective : Objective
    theta : ndarray (P_obj,)      the fit
    states : list of str          state names (equation order)
    parameters : list of str      screening parameters: ``delta:<state>`` per state, then the constants
    rows : list of (recording, channel)   residual blocks in order
    n_rows : list of int          samples per block
    r0 : ndarray (K,)             nominal residual (model − recorded)/σ (transformed when ``transform``)
    Q : ndarray (K, q)            orthonormal basis of the nuisance columns (initial states, offsets)
    sigma : dict channel -> σ     noise level (boundary units)
    traj : list of dict           per recording: ``t`` (N+1,) s, ``tau`` (N+1,) s since its start,
                                  ``y`` (N+1, n), ``z`` (N+1, m), ``u`` (N+1, n_u), ``outputs`` (N+1, n_o), SI
    steps : list of StepJacobians per recording
    dt : list of float            step per recording (s)
    transform : callable or None  applied to every column set before regressing
    """

    fm: object
    objective: object
    theta: np.ndarray
    states: list[str]
    parameters: list[str]
    rows: list[tuple[int, str]]
    n_rows: list[int]
    r0: np.ndarray
    Q: np.ndarray
    sigma: dict[str, float]
    traj: list[dict]
    steps: list[StepJacobians]
    dt: list[float]
    transform: Callable[[np.ndarray], np.ndarray] | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def K(self) -> int:
        """Samples in the regressions (the ln K of a BIC): the present ones."""
        return present_samples(self.objective.recordings)

    @property
    def n_recordings(self) -> int:
        return len(self.traj)

    def gain(self, cols: np.ndarray) -> tuple[float, np.ndarray]:
        """χ² gain and coefficients of regressing r0 on ``cols`` (K, p) ⟂ the nuisance columns."""
        return projected_gain(self.r0, self.Q, cols, self.transform)

    def transition(self, i: int) -> np.ndarray:  # noqa: D401
        """Φ(t_k) = dy_k/dy_0 of recording i, (N+1, n, n), as the product of the per-step A_k."""
        A = self.steps[i].A
        n = A.shape[1]
        out = np.empty((len(A) + 1, n, n))
        out[0] = np.eye(n)
        for k in range(len(A)):
            out[k + 1] = A[k] @ out[k]
        return out


def augmented_model(model: SymbolicDAE) -> SymbolicDAE:
    """``model`` with a constant δ_i (value 0, unit of x_i per second) added to every state
    equation's right-hand side, after the declared constants; the same modules and constant values."""
    taken = {str(s) for s in (model.time, *_symbols(model), *(c.symbol for c in model.constants),
                              *(s.symbol for s in model.slots))}
    deltas = []
    for v, _ in model.states:
        name = f"delta_{v.name}"
        while name in taken:
            name = "_" + name
        taken.add(name)
        deltas.append(Constant(name, sp.Symbol(name, real=True), 0.0, f"({v.unit})/s",
                               f"additive error in the {v.name} equation"))
    consts = [replace(c, value=model.constant(c.name)) for c in model.constants]
    aug = replace(model, name=f"{model.name}_screen", constants=[*consts, *deltas],
                  rhs=[f + d.symbol for f, d in zip(model.rhs, deltas)], cache_key=None)
    return aug


def _symbols(model: SymbolicDAE) -> list[sp.Symbol]:
    """The symbols of the states, algebraic variables and controls, in that order."""
    return [s for group in (model.states, model.algebraic, model.controls) for _, s in group]


def screen_model(fm, objective, theta: np.ndarray, *, transform: Callable | None = None,
                 project_fitted: bool = False) -> ModelScreening:
    """Linearise the fitted model file along its recordings (see the module docstring).

    Parameters
    ----------
    fm : FileModel (``load_model``)
    objective : Objective (``semidae.core.learning.train``) over ``fm.model`` and its recordings
    theta : ndarray (P_obj,)
        The fit (``objective``'s parameter vector: selected parameters, initial states, offsets).
    transform : callable (K, p) -> (K, p), optional
        Prewhitening / robust row weights, applied to r0, the nuisance columns and every column set.
    project_fitted : bool
        Also project out the columns of the objective's selected parameters (a score test
        conditional on refitting them); default only initial states and offsets.
    """
    theta = np.asarray(theta, dtype=float)
    obj = objective
    model = fm.model
    if obj.n_params:
        r, J = obj.residuals(theta, jacobian=True)  # sets the model to θ; one RTRL pass
    else:  # nothing fitted: no Jacobian to take
        r, _ = obj.residuals(theta)
        J = np.zeros((len(r), 0))
    nd = sum(len(rec.observed[c]) for rec in obj.recordings for c in rec.observed)
    r0 = r[:nd].copy()
    nuis = J[:nd] if project_fitted else J[:nd, obj.n_model:]
    if transform is not None:
        r0, nuis = transform(r0), transform(nuis)
    Q = nuisance_basis(nuis)

    traj: list[dict] = [None] * len(obj.recordings)
    for idx, tr in obj.last_trajectories:
        for b, i in enumerate(idx):
            t = tr.t_s if tr.t_s.ndim == 1 else tr.t_s[b]
            traj[i] = {"t": np.array(t), "tau": np.array(t) - t[0], "y": tr.y[b].copy(), "z": tr.z[b].copy(),
                       "u": tr.u[b].copy(), "outputs": None if tr.h is None else tr.h[b].copy()}

    aug = augmented_model(model)
    n = model.n_y
    names = [c.name for c in model.constants]
    sel = aug.select(constants=[c.name for c in aug.constants[len(names):]] + names)
    # the stage solves of an index-2 step amplify the Newton tolerance by ~1/h² in the algebraic
    # variable; the one-step pass is cheap, so it runs tighter than the fit's simulations
    tol = min(obj.newton_tolerance, 1e-12)
    settings = NewtonSettings(rtol=tol, atol=tol)
    steps = []
    for i, rec in enumerate(obj.recordings):
        tj = traj[i]
        N = len(tj["t"]) - 1
        u = tj["u"]
        u2 = np.stack([u[:-1], u[1:]], axis=1)  # (N, 2, n_u): step k from sample k to k+1
        one = simulate(aug, u2, tj["y"][:-1], t0=tj["t"][:-1], h=rec.dt_s, stages=obj.setup.stages,
                       form=obj.setup.form, z0_guess=tj["z"][:-1], parameters=sel,
                       initial_state_parameters=tuple(range(n)), newton=settings)
        P = sel.size
        A = one.dy_dp[:, 1, :, P:]
        B = one.dy_dp[:, 1, :, :P]
        C, D = {}, {}
        for c in rec.observed:
            S = one.channel_sensitivity(c)  # (N, 2, P + n)
            S = np.concatenate([S[:1, 0], S[:, 1]], axis=0)  # sample 0, then each step's end
            C[c], D[c] = S[:, P:], S[:, :P]
        steps.append(StepJacobians(A, B, C, D))
    rows = [(i, c) for i, rec in enumerate(obj.recordings) for c in sorted(rec.observed)]
    n_rows = [len(obj.recordings[i].observed[c]) for i, c in rows]
    notes = []
    if model.constraint is not None:
        notes.append("constrained (index-2) model: an equation error acts after the constraint force has taken "
                     "its component normal to the constraint manifold; unobservable directions give zero columns")
    return ModelScreening(fm, obj, theta, [v.name for v in model.variables[0]],
                          [f"delta:{v.name}" for v in model.variables[0]] + names, rows, n_rows, r0, Q,
                          {c: obj.sigma[c] for c in obj.channels}, traj, steps, [r.dt_s for r in obj.recordings],
                          transform, notes)


# ----------------------------------------------------------------------------- columns
def _per_recording(sc: ModelScreening, weights, i: int) -> np.ndarray:
    """Weights of recording i as (N+1, p)."""
    if callable(weights):
        w = weights(i, sc)
    elif isinstance(weights, (list, tuple)):
        w = weights[i]
    else:
        w = weights
    w = np.asarray(w, dtype=float)
    m = len(sc.traj[i]["t"])
    if w.ndim == 0:
        w = np.full((m, 1), float(w))
    if w.ndim == 1:
        w = w[:, None]
    if w.shape[0] != m:
        raise ValueError(f"weights of recording {i} have {w.shape[0]} rows; it has {m} samples")
    return w


def _response(sc: ModelScreening, i: int, forcing: np.ndarray, direct: dict[str, np.ndarray]) -> dict:
    """Channel changes (N+1, p) of recording i for a state forcing (N, n, p) applied over each step
    and direct channel effects (N+1, p) (row k: the effect at sample k, see :class:`StepJacobians`):
    x_0 = 0, x_{k+1} = A_k x_k + forcing_k; out_0 = direct_0, out_k = C_k x_{k−1} + direct_k."""
    st = sc.steps[i]
    N, n, p = forcing.shape
    X = np.zeros((N + 1, n, p))
    for k in range(N):
        X[k + 1] = st.A[k] @ X[k] + forcing[k]
    prev = np.concatenate([X[:1], X[:-1]], axis=0)  # x_{k−1} (x_0 for row 0, which C_0 maps from x_0 = 0)
    return {c: np.einsum("kn,knp->kp", st.C[c], prev) + direct[c] for c in st.C}


def _shift(w: np.ndarray) -> np.ndarray:
    """Weights at the samples they reach: row 0 w_0, row k ≥ 1 w_{k−1} (the step that produced it)."""
    return np.concatenate([w[:1], w[:-1]], axis=0)


def parameter_columns(sc: ModelScreening, j: int | Sequence[int], weights=1.0) -> np.ndarray:
    """Output columns (K, p) of screening parameter(s) ``j`` (index into ``sc.parameters``) acting
    with per-step weights: for one index, ``weights`` (N+1,) or (N+1, p) per recording (an array
    for all, a list per recording, or a callable (i, sc) -> array); for several indices, a window
    (N+1,) shared by them. Row k of the weights acts over step k (zero-order hold, like controls)
    and on the sample it produces, k + 1 (row 0 also on sample 0; the last row on nothing else)."""
    parts: list[np.ndarray] = []
    resp = []
    for i in range(sc.n_recordings):
        w = _per_recording(sc, weights, i)
        st = sc.steps[i]
        ws = _shift(w)
        if np.ndim(j) == 0:
            forcing = st.B[:, :, j][:, :, None] * w[:-1, None, :]
            direct = {c: st.D[c][:, j][:, None] * ws for c in st.D}
        else:
            jj = list(j)
            forcing = st.B[:, :, jj] * w[:-1, :1, None]
            direct = {c: st.D[c][:, jj] * ws[:, :1] for c in st.D}
        resp.append(_response(sc, i, forcing, direct))
    for (i, c), m in zip(sc.rows, sc.n_rows):
        parts.append(resp[i][c][:m] / sc.sigma[c])
    return np.concatenate(parts, axis=0)


def state_index(sc: ModelScreening, state: str | int) -> int:
    if isinstance(state, (int, np.integer)):
        return int(state)
    if state not in sc.states:
        raise KeyError(f"unknown state {state!r}; states: {sc.states}")
    return sc.states.index(state)


def additive_columns(sc: ModelScreening, state: str | int, weights=1.0) -> np.ndarray:
    """Output signature of an additive error δf_state(t) = w(t) in one state equation (linearised).

    ``weights``: (N+1,) or (N+1, p) SI values (unit of the state per second) per recording — an
    array for every recording, a list per recording, or a callable (i, sc) -> array; row k acts
    over [t_k, t_{k+1}). Returns (K,) for one column, (K, p) for p, in residual order, noise units.
    """
    cols = parameter_columns(sc, state_index(sc, state), weights)
    first = weights(0, sc) if callable(weights) else weights[0] if isinstance(weights, (list, tuple)) else weights
    return cols[:, 0] if np.ndim(first) < 2 else cols


def additive_fn(sc: ModelScreening, state: str | int, weights=1.0) -> ColumnsFn:
    """:data:`ColumnsFn` of an additive error in ``state``'s equation with ``weights``."""
    e = state_index(sc, state)

    def fn(window: list[np.ndarray]) -> np.ndarray:
        return parameter_columns(sc, e, lambda i, s: _per_recording(s, weights, i) * window[i][:, None])
    return fn


def constant_fn(sc: ModelScreening, names: Sequence[str]) -> ColumnsFn:
    """:data:`ColumnsFn` of a change of declared constants (one column each)."""
    idx = [sc.parameters.index(n) for n in names]

    def fn(window: list[np.ndarray]) -> np.ndarray:
        return np.concatenate([parameter_columns(sc, j, window) for j in idx], axis=1)
    return fn


def _windows(sc: ModelScreening, onset_index) -> list[np.ndarray]:
    out = []
    for i, tj in enumerate(sc.traj):
        m = len(tj["t"])
        k = onset_index[i] if isinstance(onset_index, (list, tuple, np.ndarray)) else onset_index
        w = np.zeros(m)
        w[int(np.clip(k, 0, m - 1)):] = 1.0
        out.append(w)
    return out


def onset_columns(sc: ModelScreening, cols_from_start: ColumnsFn, onset_index) -> np.ndarray:
    """Columns (K, p) of the change ``cols_from_start`` switched on at sample ``onset_index`` (one
    int for every recording, or one per recording): its forcing is zero over the steps before."""
    return cols_from_start(_windows(sc, onset_index))


def _onset_indices(sc: ModelScreening, onset_s: float) -> list[int]:
    """The sample of each recording at ``onset_s`` seconds after its start."""
    return [int(round(onset_s / dt)) for dt in sc.dt]


def onset_profile(sc: ModelScreening, columns_fn: ColumnsFn, grid: Sequence[float] | None = None, *,
                  refine: bool = True) -> dict:
    """Gain of a change as a function of its onset time.

    ``grid``: onset times (s since each recording's start; each recording switches at its sample
    nearest to it); default every ~1/48 of the shortest record from its 3rd to its 4th-last
    sample (in steps of the first recording). With ``refine`` every sample within one grid
    spacing of the best point is added. Returns ``t_s`` (G,) sorted onset times, ``gain`` (G,),
    ``onset_s`` (the maximiser), ``onset_std_s`` (half the width of the Δχ² = 1 profile interval
    around it, at least half a step), ``gain_from_start``, ``coef`` (at the maximiser).
    """
    dt = sc.dt[0]
    n_min = min(len(t["t"]) for t in sc.traj)
    if grid is None:
        lo, hi = 2, n_min - 3
        stride = max(1, (hi - lo) // 48)
        ks = list(range(lo, hi, stride))
    else:
        ks = sorted({int(round(g / dt)) for g in grid})
        stride = max(1, int(np.min(np.diff(ks)))) if len(ks) > 1 else 1
    evals: dict[int, tuple[float, np.ndarray]] = {}

    def at(k: int):
        if k not in evals:
            evals[k] = sc.gain(onset_columns(sc, columns_fn, _onset_indices(sc, k * dt)))
        return evals[k]

    for k in ks:
        at(k)
    if refine and stride > 1:
        kb = max(evals, key=lambda k: evals[k][0])
        for k in range(max(0, kb - stride), min(n_min - 1, kb + stride + 1)):
            at(k)
    order = sorted(evals)
    gains = np.array([evals[k][0] for k in order])
    j = int(np.argmax(gains))
    best = gains[j]
    times = np.array(order, dtype=float) * dt

    def crossing(step: int) -> float:
        """Where the profile falls to best − 1 going ``step`` (±1) from the maximiser (linear)."""
        a = j
        while 0 <= a + step < len(order) and gains[a + step] >= best - 1.0:
            a += step
        b = a + step
        if not 0 <= b < len(order):
            return float(times[a])
        frac = (gains[a] - (best - 1.0)) / max(gains[a] - gains[b], 1e-300)
        return float(times[a] + frac * (times[b] - times[a]))

    std = max((crossing(+1) - crossing(-1)) / 2, dt / 2)
    return {"t_s": [float(k * dt) for k in order], "gain": [float(g) for g in gains],
            "onset_s": float(order[j] * dt), "onset_std_s": float(std),
            "gain_from_start": float(sc.gain(onset_columns(sc, columns_fn, 0))[0]),
            "coef": evals[order[j]][1].tolist()}


# ----------------------------------------------------------------------------- equations
def _rate_unit(unit: str) -> str:
    """Unit of a state's rate from the state's boundary unit, in the units the equations see."""
    u = unit.replace("deg", "rad")
    if u in ("1", ""):
        return "1/s"
    if u.endswith("/s"):
        return u + "^2"
    if "/s^" in u:
        head, _, k = u.rpartition("/s^")
        if k.isdigit():
            return f"{head}/s^{int(k) + 1}"
    return f"{u}/s"


def time_bins(sc: ModelScreening, n_bins: int) -> tuple[Callable, list[float]]:
    """Weights (i, sc) -> (N+1, n_bins) indicators of time bins since each recording's start
    (equal widths over the longest record), and the bin centres (s)."""
    T = max(float(t["tau"][-1]) for t in sc.traj) + min(sc.dt)
    edges = np.linspace(0.0, T, n_bins + 1)

    def fn(i, s):
        tau = s.traj[i]["tau"]
        b = np.clip(np.searchsorted(edges, tau, side="right") - 1, 0, n_bins - 1)
        W = np.zeros((len(tau), n_bins))
        W[np.arange(len(tau)), b] = 1.0
        return W
    return fn, [float(0.5 * (edges[b] + edges[b + 1])) for b in range(n_bins)]


def equation_map(sc: ModelScreening, n_bins: int = 16, *, drivers: bool = True) -> dict:
    """Per state equation, an additive error piecewise constant on ``n_bins`` time bins.

    Returns ``equations`` [state names], ``units`` [rate unit per equation, the units the
    equations see], ``t`` [bin centres, s since the recording's start], ``values`` (n_eq, n_bins)
    z-scores and ``estimate_si`` (n_eq, n_bins) of the error the model lacks (add it to f_i to
    reduce the residual), ``gain`` (n_eq,) χ² gain of each equation's n_bins columns, and
    ``notes`` (unobservable equations, constrained models, equations the map cannot tell apart).
    With ``drivers``, also ``driver`` (n_eq,) and ``driver_gain`` (n_eq,): each equation's best
    driver-shaped error (:func:`rank_equations`), the evidence for *which* equation.
    """
    fn, centres = time_bins(sc, n_bins)
    out = {"equations": [], "units": [], "t": centres, "values": [], "estimate_si": [], "gain": [],
           "notes": list(sc.notes)}
    states = sc.fm.model.variables[0]
    for e, v in enumerate(states):
        cols = parameter_columns(sc, e, fn)
        gain, coef, z = ridge_fit(sc.r0, sc.Q, cols, sc.transform)
        empty = np.linalg.norm(cols, axis=0) == 0
        if np.all(empty):
            out["notes"].append(f"an error in the {v.name} equation does not reach the observed channels")
        coef, z = np.where(empty, 0.0, -coef), np.where(empty, 0.0, -z)
        out["equations"].append(v.name)
        out["units"].append(_rate_unit(v.unit))
        out["values"].append([float(x) for x in z])
        out["estimate_si"].append([float(x) for x in coef])
        out["gain"].append(gain)
    g = sorted(out["gain"], reverse=True)
    if len(g) > 1 and g[0] - g[1] < max(DISTINCT_CHI2, 0.02 * g[0]):
        top = out["equations"][int(np.argmax(out["gain"]))]
        out["notes"].append(f"the time map does not tell the equations apart (best {top}, {g[0]:.1f} against "
                            f"{g[1]:.1f}): an error in time can move between equations; see rank_equations")
    if drivers:
        best = {r["equation"]: r for r in rank_equations(sc)}
        out["driver"] = [best[e]["driver"] for e in out["equations"]]
        out["driver_gain"] = [best[e]["gain"] for e in out["equations"]]
    return out


# ----------------------------------------------------------------------------- drivers
def driver_values(sc: ModelScreening) -> dict[str, dict]:
    """Every candidate driver along each recording: name -> {unit, kind, values: [(N+1,) per
    recording]} in boundary units (states, algebraic variables, controls, model outputs), the
    file's ``definitions`` (evaluated from their parsed SymPy, units the equations see, no unit
    declared) and ``t`` (s since the recording's start)."""
    model = sc.fm.model
    sts, alg, ctl = model.variables
    out: dict[str, dict] = {}

    def add(name, unit, kind, values):
        if name not in out:
            out[name] = {"unit": unit, "kind": kind, "values": values}

    for k, v in enumerate(sts):
        add(v.name, v.unit, "state", [t["y"][:, k] * v.scale for t in sc.traj])
    for k, v in enumerate(alg):
        add(v.name, v.unit, "algebraic", [t["z"][:, k] * v.scale for t in sc.traj])
    for k, v in enumerate(ctl):
        add(v.name, v.unit, "control", [t["u"][:, k] * v.scale for t in sc.traj])
    for k, v in enumerate(model.output_variables):
        add(v.name, v.unit, "output", [t["outputs"][:, k] * v.scale for t in sc.traj])
    for key, expr in sc.fm.equations.items():
        if key.startswith("definitions."):
            add(key.split(".", 1)[1], None, "definition", expression_values(sc, expr))
    add("t", "s", "time", [t["tau"].copy() for t in sc.traj])
    return out


def expression_values(sc: ModelScreening, expr) -> list[np.ndarray]:
    """A parsed expression of the file (SymPy, over time, states, algebraic variables, controls,
    constants and slots, in the units the equations see) along each recording: [(N+1,) per recording]."""
    model = sc.fm.model
    e = sp.sympify(expr).subs({c.symbol: model.constant(c.name) for c in model.constants})
    f = sp.lambdify([model.time, *_symbols(model), *(s.symbol for s in model.slots)], e, modules="numpy")
    vals = []
    for t in sc.traj:
        S = _slot_values(model, t)
        args = [t["t"], *t["y"].T, *t["z"].T, *t["u"].T, *S.T]
        vals.append(np.broadcast_to(np.asarray(f(*args), dtype=float), t["t"].shape).copy())
    return vals


def _slot_values(model: SymbolicDAE, t: dict) -> np.ndarray:
    """Values of the neural slots along a trajectory, (N+1, n_slots)."""
    if not model.slots:
        return np.zeros((len(t["t"]), 0))
    X = model.slot_input_values(t["t"], t["y"], t["z"], t["u"])
    return np.stack([model.modules[s.name].value(X[s.name]) for s in model.slots], axis=1)


def _quantile_bins(values: list[np.ndarray], window: list[np.ndarray], n_bins: int, basis: str = "linear") -> Callable:
    """Weights (i, sc) -> (N+1, p) of a function of x on knots at the quantiles of x (pooled over
    the window's samples): "constant" indicators of the n_bins bins (p = n_bins), or "linear"
    hat functions at the n_bins + 1 knots (p = n_bins + 1; continuous, piecewise linear)."""
    allx = np.concatenate([x[w > 0] for x, w in zip(values, window)])
    edges = np.unique(np.quantile(allx, np.linspace(0, 1, n_bins + 1)))

    def fn(i, s):
        x = values[i]
        if basis == "linear" and len(edges) > 1:
            xc = np.clip(x, edges[0], edges[-1])
            k = np.clip(np.searchsorted(edges, xc, side="right") - 1, 0, len(edges) - 2)
            frac = (xc - edges[k]) / (edges[k + 1] - edges[k])
            B = np.zeros((len(x), len(edges)))
            B[np.arange(len(x)), k] = 1.0 - frac
            B[np.arange(len(x)), k + 1] += frac
            return B * window[i][:, None]
        k = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, max(len(edges) - 2, 0))
        B = np.zeros((len(x), max(len(edges) - 1, 1)))
        B[np.arange(len(x)), k] = 1.0
        return B * window[i][:, None]
    return fn


def _rank(x: np.ndarray) -> np.ndarray:
    return np.argsort(np.argsort(x, kind="stable"), kind="stable").astype(float)


def _spearman(a: np.ndarray, b: np.ndarray) -> float:
    if np.ptp(a) == 0 or np.ptp(b) == 0:
        return 0.0
    return float(np.corrcoef(_rank(a), _rank(b))[0, 1])


#: Δχ² between two fits with as many parameters each below which they are not told apart
#: (a likelihood ratio of 20, 2 ln 20 ≈ 6.0; Royall 1997's "strong evidence" is 32, "fairly strong" 8)
DISTINCT_CHI2 = 2 * np.log(20.0)


def rank_drivers(sc: ModelScreening, state: str | int, onset_s: float | None = None,
                 candidates: Sequence[str] | None = None, n_bins: int = 10,
                 basis: str = "linear") -> list[dict]:
    """Which quantity the error in ``state``'s equation is a function of, best first.

    Per candidate x (default: every entry of :func:`driver_values`, time ``t`` included),
    δf_state = g(x) with g piecewise constant on ``n_bins`` quantile bins of x (fitted after
    ``onset_s`` only, when given). Every candidate has the same number of coefficients, so their
    χ² gains over a constant error compare directly (``gain``, the sort key; the maximum-likelihood
    driver is first). ``gain_beyond_trend`` is the gain of adding x's bins to a time trend with as
    many bins (as :func:`semidae.core.diagnose.locate.rank_drivers` reports): what x explains that
    a slow drift cannot. Rows: ``driver``, ``unit``, ``kind``, ``gain``, ``gain_beyond_trend``
    (None for t), ``collinear_with_time`` (|rank correlation with t| > 0.95: monotone along the
    record), ``same_as`` (candidates with rank correlation > 0.999: indistinguishable from this
    one on these records) and ``note`` saying so, or that x does not beat the time trend by
    :data:`DISTINCT_CHI2`.
    """
    e = state_index(sc, state)
    drivers = driver_values(sc)
    names = list(candidates) if candidates is not None else list(drivers)
    if "t" not in names:
        names.append("t")
    unknown = [d for d in names if d not in drivers]
    if unknown:
        raise KeyError(f"unknown driver(s) {unknown}; candidates: {sorted(drivers)}")
    window = []
    for i, tj in enumerate(sc.traj):
        w = np.ones(len(tj["t"]))
        if onset_s is not None:
            w[: int(round(onset_s / sc.dt[i]))] = 0.0
        window.append(w)

    def cols(fn):
        return parameter_columns(sc, e, fn)

    const = sc.gain(cols(lambda i, s: window[i][:, None]))[0]
    Tcols = cols(_quantile_bins(drivers["t"]["values"], window, n_bins, basis))
    g_time = sc.gain(Tcols)[0]
    pooled = {d: np.concatenate([x[w > 0] for x, w in zip(drivers[d]["values"], window)]) for d in names}
    out = []
    for d in names:
        if d == "t":
            g, beyond = g_time, None
        else:
            Dcols = cols(_quantile_bins(drivers[d]["values"], window, n_bins, basis))
            g = sc.gain(Dcols)[0]
            beyond = float(sc.gain(np.concatenate([Tcols, Dcols], axis=1))[0] - g_time)
        out.append({"driver": d, "unit": drivers[d]["unit"], "kind": drivers[d]["kind"], "gain": float(g - const),
                    "gain_beyond_trend": beyond})
    for row in out:
        d = row["driver"]
        notes = []
        if np.ptp(pooled[d]) == 0:
            notes.append(f"{d} is constant on these records")
        if d != "t":
            row["collinear_with_time"] = bool(abs(_spearman(pooled[d], pooled["t"])) > 0.95)
            if row["collinear_with_time"]:
                notes.append(f"{d} is monotone along the record: indistinguishable from a time trend")
            elif row["gain_beyond_trend"] < DISTINCT_CHI2:
                notes.append(f"{d} explains no more than a time trend does")
        same = [o for o in names if o != d and abs(_spearman(pooled[d], pooled[o])) > 0.999]
        row["same_as"] = same
        if same:
            notes.append(f"{d} is indistinguishable from {', '.join(same)} on these records")
        if notes:
            row["note"] = "; ".join(notes)
    out.sort(key=lambda r: -r["gain"])
    return out


def rank_equations(sc: ModelScreening, onset_s: float | None = None, candidates: Sequence[str] | None = None,
                   n_bins: int = 10, basis: str = "linear", equations: Sequence[str] | None = None) -> list[dict]:
    """Which state equation lacks a term, from the structure of the error: per equation, the best
    driver of :func:`rank_drivers` and its gain, best equation first.

    The time-binned :func:`equation_map` says *when*; it often cannot say *which* equation: when
    the observed channels are downstream of several equations, an error piecewise constant in time
    in one can mimic one in another (any output change can be produced through the equation of the
    observed state). An error that is a function of the model's variables, g(x), cannot be moved
    between equations that way, which is what this ranking uses. Rows: ``equation``, ``unit``,
    ``driver``, ``gain``, ``gain_beyond_trend``, ``drivers`` (the full ranking); the first row
    also ``margin`` (its gain minus the second equation's) and, when that is below
    :data:`DISTINCT_CHI2`, a ``note`` that the data do not tell the two apart. ``equations``:
    the states whose equations are ranked (default every one).
    """
    states = sc.fm.model.variables[0]
    rows = []
    for e, v in enumerate(states):
        if equations is not None and v.name not in equations:
            continue
        ranking = rank_drivers(sc, e, onset_s, candidates, n_bins, basis)
        best = ranking[0]
        rows.append({"equation": v.name, "unit": _rate_unit(v.unit), "driver": best["driver"], "gain": best["gain"],
                     "gain_beyond_trend": best["gain_beyond_trend"], "drivers": ranking})
    rows.sort(key=lambda r: -r["gain"])
    if len(rows) > 1:
        rows[0]["margin"] = float(rows[0]["gain"] - rows[1]["gain"])
        if rows[0]["margin"] < DISTINCT_CHI2:
            rows[0]["note"] = (f"the {rows[0]['equation']} and {rows[1]['equation']} equations are not told apart "
                               f"(gains within {rows[0]['margin']:.1f})")
    return rows


# ----------------------------------------------------------------------------- channels
def channel_table(objective, theta: np.ndarray) -> dict[str, dict]:
    """Per observed channel: RMS residual in noise units and a whiteness z (variance ratio,
    :func:`semidae.core.diagnose.detect.variance_ratio`, differences across control switches left
    out when there are enough others), pooled over recordings as Σ z_b / √B."""
    from semidae.core.diagnose.detect import variance_ratio

    preds, _ = objective.predict(np.asarray(theta, dtype=float))
    out = {}
    for c in objective.channels:
        zs, ms = [], []
        for i, r in enumerate(objective.recordings):
            if c in r.observed:
                e = (preds[i][c] - r.observed[c]) / objective.sigma[c]
                u = np.asarray(r.u)
                switch = np.concatenate([[0], np.cumsum(np.any(u[1:] != u[:-1], axis=1))])
                zs.append(variance_ratio(e, switch)[1])
                ms.append(np.mean(e**2))
        out[c] = {"rms_noise_units": float(np.sqrt(np.mean(ms))), "z": float(np.sum(zs) / np.sqrt(len(zs)))}
    return out
