"""Residuals of a hypothesis (nominal model + effects) with initial states re-estimated.

:class:`HypothesisObjective` is the weighted output error r = (model − recorded)/σ over every
recorded sample of every recording, with its exact Jacobian from RTRL (:func:`semidae.core.flayer.simulate.simulate`
sensitivities), for θ = (effect parameters, sensor offsets, per-recording initial states H, ξ, λ,
V, A). γ0 is not estimated: it sits on the prescribed path (the constraint). Effects with an
onset are off (at their neutral values) before the onset sample and on after it: the flight is
simulated in segments and the sensitivities are chained through the state at the onset
(dy(t)/dθ = S_θ(t) + S_y0(t) dy(t_on)/dθ). It offers ``residuals(theta, jacobian)`` so
:func:`semidae.core.learning.train.levenberg_marquardt` minimises it.

:func:`estimate_noise` gives σ per channel from the data alone: the median of squared second
differences (stencils that straddle an α switch are left out, since β jumps and V' kinks
there), scaled by the χ²₁ median so it is unbiased for white Gaussian noise.

Missing samples (NaN in ``Recorded.observed``: lost frames, a slow sensor) keep their rows on the
time grid with residual and Jacobian rows 0 (:func:`semidae.core.learning.train.weighted_rows`
``missing="zero"``): they add nothing to χ² or JᵀJ, the sample count K of BIC and of the variance
is the number of *present* samples (:attr:`HypothesisObjective.n_present`), and
:attr:`HypothesisObjective.row_mask` tells the tests, noise models and screening which rows
hold data. Second differences for the noise level are taken over present samples on the
channel's own sub-grid (:func:`channel_stride`: a sensor at one fifth of the rate has its
stencil five rows wide).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from semidae.core.numerics.dae import DEG, SemidaeError
from semidae.core.models.description import ModelDescription, build_model, parse_description
from semidae.core.models.reentry import STATES, gamma_ref
from semidae.core.flayer.simulate import simulate
from semidae.core.learning.objective import RecordingsObjective
from semidae.core.learning.train import DEFAULT_SIGMA, Recorded, levenberg_marquardt, weighted_rows
from semidae.core.diagnose.noise import coloured_covariance as noise_coloured_covariance
from semidae.core.diagnose.effects import Candidate, apply_candidates

#: states whose initial value is estimated per recording (γ0 is fixed by the constraint)
EST_STATES = (0, 1, 2, 3, 5)
#: 1 σ of the prior on each estimated initial state (boundary units), centred on the first
#: recorded sample, or on the description's initial state for a channel not recorded: what
#: navigation knows at the start of a recording, taken as ten sensor noise levels (docs/vehicle.md).
#: Without it an unrecorded initial state absorbs effects: with A alone, a 3 % lift loss is
#: matched by starting 220 m higher (ρ ∝ exp(−H/Hs)).
INIT_PRIOR_SIGMA = {"H_m": 50.0, "xi_deg": 5e-4, "lambda_deg": 5e-4, "V_mps": 1.0, "A_deg": 1e-2}
ALL_CHANNELS = ("H_m", "xi_deg", "lambda_deg", "V_mps", "gamma_deg", "A_deg", "beta_deg")


def initial_state_prior(overrides: dict | None) -> dict[str, float]:
    """:data:`INIT_PRIOR_SIGMA` with the user's values (boundary units, > 0; inf: no prior).

    Raises ValueError naming the key for an unknown channel or a value that is not positive."""
    out = dict(INIT_PRIOR_SIGMA)
    for k, v in (overrides or {}).items():
        if k not in INIT_PRIOR_SIGMA:
            raise ValueError(f"initial_state_sigma.{k}: not an estimated initial state; use {sorted(INIT_PRIOR_SIGMA)}")
        try:
            v = float(v)
        except (TypeError, ValueError):
            raise ValueError(f"initial_state_sigma.{k}: must be a number, got {v!r}") from None
        if not v > 0:
            raise ValueError(f"initial_state_sigma.{k}: must be positive (inf for no prior), got {v!r}")
        out[k] = v
    return out


_CHI2_1_MEDIAN = 0.454936423119572


def switch_mask(alpha: np.ndarray) -> np.ndarray:
    """(N+1,) bool: True at interior samples k whose stencil k−1..k+1 has no α switch."""
    a = np.asarray(alpha)
    ok = np.zeros(len(a), bool)
    same = a[1:] == a[:-1]
    ok[1:-1] = same[:-1] & same[1:]
    return ok


def channel_stride(x: np.ndarray) -> int:
    """Row spacing of a channel's own sampling grid: 1 for a channel sampled at every row (gaps or
    not), k for a slow sensor present on every k-th row (the most common spacing between present
    samples)."""
    idx = np.flatnonzero(np.isfinite(x))
    if len(idx) < 3:
        return 1
    d = np.diff(idx)
    vals, counts = np.unique(d, return_counts=True)
    return int(vals[np.argmax(counts)])


def channel_strides(recs) -> dict[str, int]:
    """Channel -> :func:`channel_stride` of its first recording that records it."""
    out: dict[str, int] = {}
    for r in recs:
        for c, x in r.observed.items():
            out.setdefault(c, channel_stride(x))
    return out


def estimate_noise(rec: Recorded) -> dict[str, float]:
    """σ per recorded channel from masked second differences (robust, unbiased for white noise).

    With missing samples the stencil x_{t−k}, x_t, x_{t+k} uses present samples only, k the
    channel's :func:`channel_stride` (its own sub-grid); stencils spanning an α switch are left out.
    For a slow sensor (k > 1) this is only a start: the diagnosis re-estimates it from the nominal
    fit's residual (:func:`residual_noise`)."""
    ok = switch_mask(rec.alpha_rad)
    out = {}
    for c, x in rec.observed.items():
        if np.all(np.isfinite(x)):
            d2 = x[2:] - 2 * x[1:-1] + x[:-2]
            d2 = d2[ok[1:-1]]
            if len(d2) < 10:
                d2 = x[2:] - 2 * x[1:-1] + x[:-2]
        else:
            d2 = second_differences(x, rec.alpha_rad, channel_stride(x))
            out[c] = float(max(trimmed_sigma(d2), 1e-3 * DEFAULT_SIGMA.get(c, 1.0))) if len(d2) else \
                float(DEFAULT_SIGMA.get(c, 1.0))
            continue
        out[c] = float(max(median_sigma(d2), 1e-3 * DEFAULT_SIGMA.get(c, 1.0)))
    return out


def median_sigma(d2: np.ndarray) -> float:
    """σ of white noise from its second differences d2 (variance 6σ²) by their median square
    (robust to up to half of the stencils holding a spike or a kink); used for complete channels."""
    return float(np.sqrt(np.median(d2**2) / (6 * _CHI2_1_MEDIAN)))


#: share of the largest squared second differences left out by :func:`trimmed_sigma`
TRIM = 0.1


def trimmed_sigma(d2: np.ndarray) -> float:
    """σ of white noise from its second differences d2 (variance 6σ²): the mean of the smallest
    90 % of d2², divided by its expectation E[χ²₁ | χ²₁ < q₀.₉] = P(χ²₃ < q₀.₉)/0.9 (for χ²₁,
    x f₁(x) = f₃(x)). Used where samples are missing: with a slow sensor's few dozen stencils the
    median of the complete-channel estimator varies by ±25 % (it uses 37 % of the information), the
    trimmed mean by about half that, and still ignores the largest 10 % (a spike, a kink)."""
    from semidae.core.diagnose import chi2

    q = np.sort(d2**2)
    keep = q[: max(1, int(np.ceil((1 - TRIM) * len(q))))]
    expect = chi2.cdf(chi2.ppf(1 - TRIM, 1), 3) / (1 - TRIM)
    return float(np.sqrt(np.mean(keep) / (6 * expect)))


def second_differences(x: np.ndarray, alpha: np.ndarray, stride: int, switch_free: bool = True) -> np.ndarray:
    """x_{t+k} − 2x_t + x_{t−k} (k = ``stride``) over stencils of present samples; ``switch_free``:
    only those with no α switch inside (all present stencils when fewer than 10 are switch free)."""
    a = np.asarray(alpha)
    k = int(stride)
    csw = np.concatenate([[0], np.cumsum(a[1:] != a[:-1])])
    t = np.arange(k, len(x) - k)
    d2 = x[t + k] - 2 * x[t] + x[t - k]
    fin = np.isfinite(d2)
    same = csw[t + k] == csw[t - k]
    return d2[fin & same] if switch_free and (fin & same).sum() >= 10 else d2[fin]


def residual_noise(fit: "FitResult", channels) -> dict[str, float]:
    """σ (boundary units) of ``channels`` from second differences of the fit's residual
    (prediction − recorded) on each channel's own grid, pooled over the recordings.

    For a slow sensor the recorded signal's own second differences over k rows hold k² times its
    curvature and the kinks at every α switch (V' jumps with the drag); the nominal prediction has
    the same kinks, so its residual's second differences are noise plus the far smaller curvature
    of the model error. The level is the trimmed mean of :func:`trimmed_sigma`."""
    obj = fit.objective
    r = fit.data_residual()
    acc: dict[str, list] = {c: [] for c in channels}
    pos = 0
    for rec in obj.recs:
        for c in sorted(rec.observed):
            x = rec.observed[c]
            m = len(x)
            if c in acc:
                e = np.where(np.isfinite(x), r[pos:pos + m] * obj.sigma[c], np.nan)
                # the prediction has the switches' kinks too: every stencil of the residual counts
                acc[c].append(second_differences(e, rec.alpha_rad, channel_stride(x), switch_free=False))
            pos += m
    out = {}
    for c, parts in acc.items():
        d2 = np.concatenate(parts) if parts else np.zeros(0)
        if len(d2):
            out[c] = float(max(trimmed_sigma(d2), 1e-3 * DEFAULT_SIGMA.get(c, 1.0)))
    return out


def pooled_noise(recs: list[Recorded]) -> dict[str, float]:
    """σ per channel pooled over recordings (root of the mean of the per-recording variances)."""
    acc: dict[str, list[float]] = {}
    for r in recs:
        for c, s in estimate_noise(r).items():
            acc.setdefault(c, []).append(s**2)
    return {c: float(np.sqrt(np.mean(v))) for c, v in acc.items()}


@dataclass
class Term:
    """A candidate in a hypothesis, with its onset (s after the first sample) or None."""

    cand: Candidate
    onset_s: float | None = None


@dataclass
class HypothesisObjective(RecordingsObjective):
    """Weighted residuals of nominal + ``terms`` over ``recs``, θ = (model params, offsets, initial states).

    Evaluating it leaves its model as it was (:class:`semidae.core.learning.objective.RecordingsObjective`);
    :meth:`set_theta` puts a θ into the model (after a fit)."""

    nominal: ModelDescription
    terms: list[Term]
    recs: list[Recorded]
    sigma: dict[str, float]
    start: dict = field(default_factory=dict)
    stats: dict = field(default_factory=lambda: {"simulations": 0, "jacobians": 0})
    init_prior_sigma: dict = field(default_factory=lambda: dict(INIT_PRIOR_SIGMA))
    #: (n_data,) √ of the robust (Huber) weight of each data row, or None (see
    #: :mod:`semidae.core.diagnose.outliers`); frozen, so χ² of hypotheses on the same rows compare
    row_weight: np.ndarray | None = None
    #: channel -> :class:`semidae.core.diagnose.noise.NoiseModel`: the fit's covariance is corrected
    #: for coloured residuals (:func:`fit`); None: white residuals
    noise: dict | None = None

    def row_scale(self) -> np.ndarray | None:
        """(n_data,) what multiplies the data rows before regressing: √ robust weight × presence (0 at a
        missing sample); None when neither applies."""
        if self.row_mask is None:
            return self.row_weight
        m = self.row_mask.astype(float)
        return m if self.row_weight is None else self.row_weight * m

    def weighting(self) -> dict:
        """The keyword arguments that give another hypothesis on the same rows the same weighting."""
        return {"row_weight": self.row_weight, "noise": self.noise}

    def set_row_weight(self, w: np.ndarray | None) -> None:
        self.row_weight = None if w is None else np.asarray(w, float)
        self._cache = None

    def __post_init__(self) -> None:
        cands = [t.cand for t in self.terms]
        self.desc_dict = apply_candidates(self.nominal, cands, self.start)
        self.desc = parse_description(self.desc_dict)
        self.model, self.setup = build_model(self.desc)
        mods, consts, offs = [], [], []
        self._owner: list[int] = []  # term index per selection entry
        for j, c in enumerate(cands):
            for s in c.fit_modules:
                mods.append((s, j))
            for k in c.fit_constants:
                consts.append((k, j))
            offs += [(ch, j) for ch in c.offsets]
        self.sel = self.model.select(modules=[m for m, _ in mods], constants=[k for k, _ in consts])
        self._entry_term = [j for _, j in mods] + [j for _, j in consts]
        self.neutral = self.model.parameter_vector(self.sel)
        sizes = [n for (_, _, n) in self.sel.entries]
        self._col_term = np.repeat(self._entry_term, sizes) if sizes else np.zeros(0, int)
        self.offsets = offs
        self.n_model = self.sel.size
        self.n_off = len(offs)
        self.n_init_each = len(EST_STATES)
        self.n_params = self.n_model + self.n_off + self.n_init_each * len(self.recs)
        self._group_recordings(self.recs)
        self.n_y = self.model.n_y
        # the data rows come first in every residual vector, then one prior row per initial state
        self.n_data = sum(len(v) for r in self.recs for v in r.observed.values())
        #: (n_data,) bool, True where a sample is present; None when every sample is (the common case)
        masks = [np.isfinite(r.observed[c]) for r in self.recs for c in sorted(r.observed)]
        self.row_mask = None if all(m.all() for m in masks) else np.concatenate(masks)
        #: present samples: the K of BIC and of the residual variance
        self.n_present = self.n_data if self.row_mask is None else int(self.row_mask.sum())
        self._prior_mean = np.concatenate([first_row_state(r, self.nominal)[list(EST_STATES)] for r in self.recs])
        sd = [self.init_prior_sigma.get(STATES[k].column, np.inf) / STATES[k].scale for k in EST_STATES]
        self._prior_sd = np.tile(np.asarray(sd, float), len(self.recs))

    # ----------------------------------------------------------------- θ
    def initial_theta(self, init_states: np.ndarray | None = None) -> np.ndarray:
        """Neutral model parameters, zero offsets, initial states from the first rows (or given)."""
        th = [self.neutral, np.zeros(self.n_off)]
        if init_states is not None:
            th.append(np.asarray(init_states, float).ravel())
        else:
            th.append(np.concatenate([first_row_state(r, self.nominal)[list(EST_STATES)] for r in self.recs]))
        return np.concatenate(th)

    def parameter_names(self) -> list[str]:
        """Law parameter names (``C_L0``), ``slot.w<i>`` for neural weights, constants by their
        description field (``reference_area_m2``), ``offset_<channel>``, ``<rec>:<state>0``."""
        from semidae.core.models.description import CONSTANT_FIELDS

        field_of = {v: k for k, v in CONSTANT_FIELDS.items()}
        names = []
        for kind, name, size in self.sel.entries:
            if kind == "constant":
                names.append(field_of.get(name, name))
            else:
                mod = self.model.modules[name]
                names += list(mod.param_names) if getattr(mod, "kind", "") in ("law", "formula") else [
                    f"{name}.w{i}" for i in range(size)]
        names += [f"offset_{ch}" for ch, _ in self.offsets]
        for r in self.recs:
            names += [f"{r.name}:{STATES[i].name}0" for i in EST_STATES]
        return names

    def init_slice(self) -> slice:
        return slice(self.n_model + self.n_off, self.n_params)

    def _onset_index(self, j: int, rec: Recorded) -> int:
        o = self.terms[j].onset_s
        return 0 if o is None else int(np.clip(round(o / rec.dt_s), 0, rec.n_steps))

    # ----------------------------------------------------------------- simulation
    freeze_model: bool = False  # True: no sensitivities for model parameters (their J columns are 0)

    def predict(self, theta: np.ndarray, jacobian: bool = False, all_channels: bool = False):
        """Per recording {channel: (N+1,)} and with ``jacobian`` {channel: (N+1, P)} (boundary units).

        ``all_channels``: predictions of every output channel, recorded or not (no Jacobian)."""
        chans = list(ALL_CHANNELS) if all_channels else self.channels
        jacobian = jacobian and not all_channels
        theta = np.asarray(theta, float)
        preds: list = [None] * len(self.recs)
        jacs: list = [None] * len(self.recs)
        with self.evaluating(self.sel):  # each segment sets its parameters; the model's come back after
            self._simulate_groups(theta, chans, preds, jacs, jacobian, all_channels)
        return preds, jacs

    def _simulate_groups(self, theta: np.ndarray, chans: list, preds: list, jacs: list, jacobian: bool,
                         all_channels: bool) -> None:
        """Fill ``preds``/``jacs`` per recording: one batched simulation per group and onset segment."""
        th_model = theta[: self.n_model]
        th_off = theta[self.n_model:self.n_model + self.n_off]
        th_init = theta[self.n_model + self.n_off:].reshape(len(self.recs), self.n_init_each)
        P = self.n_params
        n = self.n_y
        for idx in self._groups:
            recs = [self.recs[i] for i in idx]
            B, N = len(idx), recs[0].n_steps
            ons = sorted({self._onset_index(j, recs[0]) for j in range(len(self.terms))} - {0, N})
            bounds = [0] + ons + [N]
            y0 = np.stack([first_row_state(r, self.nominal) for r in recs])
            y0[:, list(EST_STATES)] = th_init[idx]
            if n > y0.shape[1]:
                y0 = np.concatenate([y0, np.full((B, n - y0.shape[1]), np.nan)], axis=1)
            u = np.stack([r.alpha_rad for r in recs])[:, :, None]
            t0s = np.array([r.t0_s for r in recs])
            out = {c: np.zeros((B, N + 1)) for c in chans}
            J = {c: np.zeros((B, N + 1, P)) for c in chans} if jacobian else None
            sens_sel = self.sel if (jacobian and not self.freeze_model) else None
            dY = None
            if jacobian:
                dY = np.zeros((B, n, P))
                for b, i in enumerate(idx):
                    for k, s in enumerate(EST_STATES):
                        dY[b, s, self.n_model + self.n_off + i * self.n_init_each + k] = 1.0
            y_start = y0
            for seg in range(len(bounds) - 1):
                k0, k1 = bounds[seg], bounds[seg + 1]
                active = np.array([self._onset_index(j, recs[0]) <= k0 for j in range(len(self.terms))], bool)
                th_seg = th_model.copy()
                if len(th_seg):
                    off_cols = ~active[self._col_term]
                    th_seg[off_cols] = self.neutral[off_cols]
                self.model.set_parameter_vector(self.sel, th_seg)
                tr = simulate(self.model, u[:, k0:k1 + 1], y_start, t0=t0s + k0 * recs[0].dt_s, h=recs[0].dt_s,
                              stages=self.setup.stages, form=self.setup.form,
                              parameters=sens_sel,
                              initial_state_parameters=tuple(range(n)) if jacobian else ())
                y_start = tr.y[:, -1]
                lo = k0 if seg == 0 else k0  # the onset sample belongs to the new segment
                for c in chans:
                    out[c][:, lo:k1 + 1] = tr.channel(c)
                if jacobian:
                    ps = self.sel.size if sens_sel is not None else 0
                    act_cols = np.where(active[self._col_term])[0] if ps else np.zeros(0, int)
                    for c in chans:
                        S = tr.channel_sensitivity(c)  # (B, M, ps + n)
                        Jc = np.einsum("bmk,bkp->bmp", S[:, :, ps:], dY)
                        Jc[:, :, act_cols] += S[:, :, act_cols]
                        J[c][:, lo:k1 + 1] = Jc
                    dYn = np.einsum("bik,bkp->bip", tr.dy_dp[:, -1, :, ps:], dY)
                    dYn[:, :, act_cols] += tr.dy_dp[:, -1][:, :, act_cols]
                    dY = dYn
            self.stats["jacobians" if jacobian else "simulations"] += 1
            for b, i in enumerate(idx):
                r = self.recs[i]
                preds[i] = {c: out[c][b].copy() for c in (chans if all_channels else r.observed)}
                if jacobian:
                    jacs[i] = {c: J[c][b] for c in r.observed}
                for q, (ch, j) in enumerate(self.offsets):
                    if ch in preds[i]:
                        k_on = self._onset_index(j, r)
                        preds[i][ch][k_on:] += th_off[q]
                        if jacobian and ch in r.observed:
                            jacs[i][ch][k_on:, self.n_model + q] += 1.0

    def residuals(self, theta: np.ndarray, jacobian: bool = False):
        """r (K,) = (prediction − recorded)/σ, then the initial-state prior rows; J (K, P) with ``jacobian``.

        The first ``n_data`` entries are the data (recording by recording, channels sorted)."""
        theta = np.asarray(theta, float)
        cached = getattr(self, "_cache", None)
        if cached is not None and np.array_equal(cached[0], theta) and (cached[2] is not None or not jacobian):
            return cached[1], (cached[2] if jacobian else None)
        preds, jacs = self.predict(theta, jacobian)
        rs, Js = self.weighted_data_rows(*weighted_rows(self.recs, preds, jacs if jacobian else None, self.sigma,
                                                        missing="zero"), self.row_weight)
        rs.append((theta[self.init_slice()] - self._prior_mean) / self._prior_sd)
        if jacobian:
            Jp = np.zeros((len(self._prior_sd), self.n_params))
            Jp[:, self.init_slice()] = np.diag(1.0 / self._prior_sd)
            Js.append(Jp)
        r = np.concatenate(rs)
        if not np.all(np.isfinite(r)):
            raise SemidaeError("non-finite prediction")
        Jall = np.concatenate(Js, axis=0) if jacobian else None
        self._cache = (theta.copy(), r, Jall)
        return r, Jall

    def set_theta(self, theta: np.ndarray) -> None:
        """Leave the model at the post-onset (fully active) parameters of θ."""
        self.model.set_parameter_vector(self.sel, np.asarray(theta)[: self.n_model])


def first_row_state(rec: Recorded, nominal: ModelDescription) -> np.ndarray:
    """Initial state guess (SI, (6,)): recorded first-row values where recorded, the description's else;
    γ0 on the prescribed path at the recording's start."""
    st = nominal.initial_state
    y = np.array([getattr(st, v.column) / v.scale for v in STATES])
    for k, v in enumerate(STATES):
        if v.column in rec.observed and k in EST_STATES:
            y[k] = first_value(rec.observed[v.column]) / v.scale
    y[4] = gamma_ref(rec.t0_s - st.t0_s)
    return y


def first_value(x: np.ndarray) -> float:
    """The channel's value at the first row: the sample there, or, when it is missing, the line
    through the first two present samples extrapolated back to it."""
    if np.isfinite(x[0]):
        return float(x[0])
    idx = np.flatnonzero(np.isfinite(x))[:2]
    if len(idx) < 2:
        return float(x[idx[0]])
    slope = (x[idx[1]] - x[idx[0]]) / (idx[1] - idx[0])
    return float(x[idx[0]] - slope * idx[0])


@dataclass
class FitResult:
    """A fitted hypothesis: θ, χ² (= ‖r‖², prior rows included), K data samples, P parameters,
    covariance, residual vector (data rows first, :attr:`HypothesisObjective.n_data`)."""

    objective: HypothesisObjective
    theta: np.ndarray
    chi2: float
    n_samples: int
    n_params: int
    cov: np.ndarray
    residual: np.ndarray
    jacobian: np.ndarray
    iterations: int
    status: str
    n_onsets: int = 0

    @property
    def bic(self) -> float:
        """χ² + (P + onsets) ln K: an onset time searched over the flight is a fitted parameter too."""
        return self.chi2 + (self.n_params + self.n_onsets) * np.log(self.n_samples)

    def std(self) -> np.ndarray:
        return np.sqrt(np.maximum(np.diag(self.cov), 0.0))

    def data_residual(self) -> np.ndarray:
        """(n_data,) (prediction − recorded)/σ, without the robust weights (0 at a missing sample)."""
        r = self.residual[: self.objective.n_data]
        w = self.objective.row_weight
        return r / w if w is not None else r.copy()

    @property
    def n_present(self) -> int:
        return self.objective.n_present


def coloured_covariance(obj: HypothesisObjective, r: np.ndarray, J: np.ndarray, G_inv: np.ndarray) -> np.ndarray:
    """Parameter covariance of a least-squares fit whose residuals are coloured: the blocks
    (recording × channel) of ``obj`` with its noise models, :func:`semidae.core.diagnose.noise.coloured_covariance`."""
    blocks = [(c, len(rec.observed[c]), int(np.isfinite(rec.observed[c]).sum()))
              for rec in obj.recs for c in sorted(rec.observed)]
    return noise_coloured_covariance(J, r, blocks, obj.noise or {}, G_inv, obj.n_data)


def parameter_covariance(obj: HypothesisObjective, r: np.ndarray, J: np.ndarray, s2: float) -> np.ndarray:
    """(P, P) covariance of a fit with residual r (K,) and Jacobian J (K, P): the Fisher information
    (JᵀJ)⁻¹ × ``s2`` (the residual variance), or, with a coloured noise model on ``obj``,
    :func:`coloured_covariance`. Columns are scaled before inverting (parameters span many orders
    of magnitude)."""
    d = np.sqrt(np.maximum(np.einsum("ij,ij->j", J, J), 1e-300))
    Js = J / d
    G_inv = np.linalg.pinv(Js.T @ Js, rcond=1e-12) / np.outer(d, d)
    if obj.noise and any(m.p > 0 for m in obj.noise.values()):
        return coloured_covariance(obj, r, J, G_inv)
    return G_inv * s2


def fit(obj: HypothesisObjective, theta0: np.ndarray | None = None, max_iterations: int = 12,
        ftol: float = 1e-5) -> FitResult:
    """LM on the hypothesis; covariance from the Fisher information (JᵀJ)⁻¹ scaled by the residual
    variance, or, with a coloured noise model on the objective, :func:`coloured_covariance`."""
    th0 = obj.initial_theta() if theta0 is None else theta0
    lm = levenberg_marquardt(obj, th0, max_iterations=max_iterations, ftol=ftol)
    r, J = obj.residuals(lm.theta, jacobian=True)
    chi2 = float(r @ r)  # data and initial-state prior
    K, P = obj.n_present, len(lm.theta)
    s2 = max(chi2 / max(K - P, 1), 1.0) if K > P else 1.0
    cov = parameter_covariance(obj, r, J, s2)
    obj.set_theta(lm.theta)
    n_on = sum(t.onset_s is not None for t in obj.terms)
    return FitResult(obj, lm.theta, chi2, K, P, cov, r, J, lm.iterations, lm.status, n_on)
