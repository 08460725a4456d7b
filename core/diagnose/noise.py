"""Sensor noise models from residuals: AR(p) per channel, the order by BIC; prewhitening.

A channel's residual (noise units, the rows of :class:`semidae.core.diagnose.residuals.FitResult`)
is modelled as an autoregression

    x_t = φ_1 x_{t−1} + … + φ_p x_{t−p} + e_t,   e white, variance σ_e²,

pooled over the recordings that record the channel: conditional least squares on the samples
t ≥ P_MAX of each recording whose stencil t−P_MAX..t holds no outlier (a common sample for every
order, so the criteria compare), p ∈ {0, …, P_MAX} chosen by the Bayesian information criterion
n ln σ̂²_p + p ln n (Schwarz 1978; Box, Jenkins & Reinsel, *Time Series Analysis*, ch. 6–7).
``mode``: ``white`` (p = 0), ``ar`` (p ≥ 1, by BIC), ``auto`` (p ≥ 0 by BIC: AR only where the
data support it). An estimate that is not stationary has its roots pulled inside radius 0.98.

σ_e is estimated from the residual for every order the data chose, white included (``auto`` and
``ar``): the σ from second differences that sets the weights is unbiased only for white noise
(it is (1 − 4ρ/3 + ρ²/3)^½ of the true σ for AR(1) noise of lag-1 correlation ρ: 0.79 at
ρ = 0.3), so a coloured channel that BIC on a short series calls white would otherwise carry a
variance 1.6 times its stated one into the score test. With ``white`` σ_e = 1 (the second
differences' σ, not inflated by model error).

How well the noise model is known (:meth:`Prewhitener.gain_scale_log_moments`): a test statistic
that is a whitened quadratic form in the residual scales with the noise spectrum the whitening
assumes; with estimated coefficients its scale R is itself random. Slow columns (a sensor bias,
a scale) sit where |A(1)| = 1 − Σφ is small and poorly known: for AR(1) the scale of a constant
column is R = ((1 − φ̂)/(1 − φ))², and at φ = 0.9 on 150 samples (sd φ̂ ≈ 0.05) a φ̂ of 0.75 makes
it 6, so a χ² reference is far too light in its tail. R is convex in φ, so it is evaluated on
noise models drawn around the estimate rather than linearised at it. The covariance of φ̂ is the
larger (by trace) of the regression formula σ_e²(XᵀX)⁻¹ and the spread of the bias correction's
refits (which pass through the same projection and masks).

What the model is fitted to: the nominal residual with its projection on everything the effect
library and the initial states can explain removed (the screening's linearised columns and a
constant per channel), so that a library effect in the data does not pass for coloured noise;
σ_e² is corrected for the removed columns (× K/(K − q)). For a channel found white (p = 0)
σ_e = 1: the σ from second differences (:func:`semidae.core.diagnose.residuals.estimate_noise`)
is unbiased for white noise and, unlike the residual's RMS, not inflated by model error.

The prewhitening filter A(q) = 1 − Σ φ_k q^{−k} applied to a residual series and to regression
columns turns the output-error least squares into generalised least squares (the prediction-error
form of an output-error model with an AR noise model; Ljung, *System Identification*, 2nd ed.,
§4.2, 7.3; Morelli & Klein, *Aircraft System Identification*, 2nd ed., ch. 6); the first p rows of a
series and the p rows after an outlier are left out (``valid``).

Missing samples (lost frames, slow sensors): a channel's AR model lives on its own sampling grid,
every ``stride`` rows (:func:`semidae.core.diagnose.residuals.channel_stride`: 1 for a channel
sampled at every row, k for a sensor at 1/k of the rate), so φ_j multiplies the sample j·stride
rows back and the model's dt is stride·dt. A missing sample is treated like an outlier: no
stencil of the fit contains it, it enters the whitening filter as zero, and it and the p
grid samples after it are not valid whitened rows, i.e. each contiguous run of the sub-grid is
used on its own. Present samples off the channel's grid (an irregular sensor) are never valid.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from semidae.core.diagnose import arfilter

P_MAX = 5
MODES = ("white", "ar", "auto")
#: simulated series of the AR coefficients' bias correction (:func:`noise_models`)
BIAS_DRAWS = 16
#: iterations of the bias correction towards its fixed point
BIAS_ITERATIONS = 3
#: noise models drawn around the estimate by :meth:`Prewhitener.gain_scale_log_moments`, their seed,
#: and the rows of zeros before a series standing in for its stationary past (0.98^200 ≈ 0.02)
SCALE_DRAWS = 32
SCALE_SEED = 4243
SCALE_PAD = 200


#: impulse responses of 1/A(q) by AR coefficients (:func:`_impulse`), kept for the command's life
_IMPULSES: dict[bytes, np.ndarray] = {}


def _impulse(phi: np.ndarray, n: int = 4000) -> np.ndarray:
    """ψ (n,): the first n samples of the impulse response of 1/A(q) (a model's own grid); cached
    (a model's autocorrelation is asked for by every covariance and report entry)."""
    key = np.asarray(phi, float).tobytes() + n.to_bytes(4, "little")
    psi = _IMPULSES.get(key)
    if psi is None:
        if len(_IMPULSES) > 512:
            _IMPULSES.clear()
        imp = np.zeros(n)
        imp[0] = 1.0
        psi = _IMPULSES[key] = arfilter.ar(phi, imp)
        psi.flags.writeable = False
    return psi


@dataclass
class NoiseModel:
    """AR(p) noise of one channel; the residual was in units of ``sigma_units`` (boundary units)."""

    channel: str
    phi: np.ndarray          # (p,) AR coefficients
    sigma_e: float           # innovation σ in noise units (weights' σ)
    sigma_units: float       # the weights' σ, boundary units
    dt_s: float
    n: int                   # samples in the estimate
    bic: list = field(default_factory=list)  # per order 0..P_MAX (None for orders not tried)
    stride: int = 1          # rows between the channel's samples (its own grid); dt_s is stride·row step
    phi_cov: np.ndarray | None = None  # (p, p) covariance of the estimated φ (None: not estimated)
    alt_phi: np.ndarray | None = None  # a white channel's AR(1) alternative (the order is uncertain)
    alt_cov: np.ndarray | None = None
    sigma_estimated: bool = False      # σ_e estimated from the residual (not the weights' σ taken as is)

    @property
    def p(self) -> int:
        return len(self.phi)

    def autocorrelation(self, lags: int) -> np.ndarray:
        """ρ(0..lags) of the AR process (from its impulse response)."""
        if self.p == 0:
            out = np.zeros(lags + 1)
            out[0] = 1.0
            return out
        n_imp = 4000
        psi = _impulse(self.phi, n_imp)
        g = np.array([psi[: n_imp - k] @ psi[k:] for k in range(lags + 1)])
        return g / g[0]

    def marginal_sigma_units(self) -> float:
        """σ of the noise itself (not the innovation), noise units."""
        if self.p == 0:
            return self.sigma_e
        psi = _impulse(self.phi)
        return float(self.sigma_e * np.sqrt(psi @ psi))

    def filter_taps(self) -> np.ndarray:
        """FIR taps of A(q^stride) on the row grid: 1, then −φ_j at row lag j·stride."""
        b = np.zeros(self.p * self.stride + 1)
        b[0] = 1.0
        b[self.stride::self.stride] = -self.phi
        return b

    def whiten(self, x: np.ndarray) -> np.ndarray:
        """A(q^stride) x / σ_e along axis 0 (x (m,) or (m, q)), on the row grid (rows t < p·stride
        come out as zero: they are not valid)."""
        x = np.asarray(x, float)
        if self.p == 0:
            return x / self.sigma_e
        taps = np.concatenate([[1.0], -self.phi]) if self.stride == 1 else self.filter_taps()
        y = arfilter.fir(taps, x) / self.sigma_e
        y[: self.p * self.stride] = 0.0
        return y

    def correlation_time_s(self) -> float:
        """dt (1/2 + Σ_{k≥1} ρ(k)): the time constant of the equivalent first-order process
        (−dt/ln ρ for AR(1) as dt → 0); dt/2 for white noise."""
        rho = self.autocorrelation(2000)
        return float(self.dt_s * (0.5 + rho[1:].sum()))

    def bandwidth_hz(self) -> float:
        """Half-power (−3 dB) frequency of the noise spectrum σ_e²/|A(e^{iωdt})|²; Nyquist when flat."""
        nyq = 0.5 / self.dt_s
        if self.p == 0:
            return nyq
        f = np.linspace(0.0, nyq, 2001)
        z = np.exp(-2j * np.pi * f * self.dt_s)
        A = 1 - sum(self.phi[k] * z ** (k + 1) for k in range(self.p))
        S = 1.0 / np.abs(A) ** 2
        below = np.where(S <= S[0] / 2)[0]
        return float(f[below[0]]) if len(below) and S[0] >= S.max() * 0.999 else nyq

    def summary(self) -> dict:
        """The report's entry for this channel (boundary units where it says so)."""
        rho = self.autocorrelation(1)
        return {"order": self.p, "white": self.p == 0, "sample_stride": int(self.stride), "ar_coefficients": [float(v) for v in self.phi],
                "sigma": float(self.marginal_sigma_units() * self.sigma_units),
                "innovation_sigma": float(self.sigma_e * self.sigma_units),
                "lag1_correlation": float(rho[1]), "correlation_time_s": self.correlation_time_s(),
                "bandwidth_hz": self.bandwidth_hz(), "samples": int(self.n),
                "bic_by_order": [None if b is None else float(b) for b in self.bic]}


def _stationary(phi: np.ndarray, radius: float = 0.98) -> np.ndarray:
    """φ with the roots of its characteristic polynomial inside ``radius`` (scaled when outside)."""
    if len(phi) == 0:
        return phi
    comp = np.zeros((len(phi), len(phi)))
    comp[0] = phi
    comp[1:, :-1] = np.eye(len(phi) - 1)
    r = np.max(np.abs(np.linalg.eigvals(comp)))
    if r <= radius:
        return phi
    c = radius / r
    return phi * c ** np.arange(1, len(phi) + 1)


def _window(bad: np.ndarray, p: int, stride: int) -> np.ndarray:
    """(m,) bool: a bad row at t, t−stride, …, t−p·stride."""
    m = len(bad)
    kernel = np.zeros(p * stride + 1)
    kernel[::stride] = 1.0
    return np.convolve(bad.astype(float), kernel)[:m] > 0


def fit_ar(channel: str, blocks: list[tuple[np.ndarray, np.ndarray]], dt_s: float, sigma_units: float,
           mode: str = "auto", dof_factor: float = 1.0, stride: int = 1, order: int | None = None,
           phi: np.ndarray | None = None) -> NoiseModel:
    """AR model of one channel from (residual (m,), usable (m,) bool) blocks; see the module docstring.

    ``dt_s``: the row step; the model's lags are ``stride`` rows (the channel's own grid).
    ``order``: fit this order only (the bias correction's refits); ``phi``: take these coefficients
    (the corrected ones) and estimate only σ_e with them, the BIC table kept from the order choice."""
    if mode not in MODES:
        raise ValueError(f"noise_model: must be one of {', '.join(MODES)}, got {mode!r}")
    ys, Xs = [], []
    k0 = int(stride)
    for x, ok in blocks:
        m = len(x)
        if m <= P_MAX * k0 + 5:
            continue
        bad = ~np.asarray(ok, bool)
        badwin = _window(bad, P_MAX, k0)  # any bad in t−P·k..t (on the grid)
        t = np.arange(P_MAX * k0, m)
        t = t[~badwin[t]]
        ys.append(x[t])
        Xs.append(np.stack([x[t - k * k0] for k in range(1, P_MAX + 1)], axis=1))
    dt_s = dt_s * k0
    if not ys or sum(len(y) for y in ys) < 4 * P_MAX:
        return NoiseModel(channel, np.zeros(0), 1.0, sigma_units, dt_s, 0, [None] * (P_MAX + 1), k0)
    y, X = np.concatenate(ys), np.concatenate(Xs)
    n = len(y)
    bic: list = [None] * (P_MAX + 1)
    fits = {}
    given = None if phi is None else np.asarray(phi, float)
    orders = [0] if mode == "white" else (range(1, P_MAX + 1) if mode == "ar" else range(P_MAX + 1))
    if given is not None:
        orders = []
    elif order is not None:
        orders = [order]
    for p in orders:
        if p == 0:
            phi, s2 = np.zeros(0), float(y @ y / n)
        else:
            phi = np.linalg.lstsq(X[:, :p], y, rcond=None)[0]
            e = y - X[:, :p] @ phi
            s2 = float(e @ e / (n - p))
        bic[p] = n * np.log(max(s2, 1e-300)) + p * np.log(n)
        fits[p] = (phi, s2)
    p = min(fits, key=lambda k: bic[k]) if given is None else len(given)
    phi = _stationary(fits[p][0] if given is None else given)
    if p == 0:
        if mode == "white":
            return NoiseModel(channel, np.zeros(0), 1.0, sigma_units, dt_s, n, bic, k0)
        s2 = float(y @ y / n) * dof_factor
        nm = NoiseModel(channel, np.zeros(0), float(np.sqrt(s2)), sigma_units, dt_s, n, bic, k0,
                        phi_cov=np.zeros((0, 0)), sigma_estimated=True)
        if 1 in fits:
            nm.alt_phi = fits[1][0]
            nm.alt_cov = np.atleast_2d(fits[1][1] * dof_factor / float(X[:, 0] @ X[:, 0]))
        return nm
    e = y - X[:, :p] @ phi
    s2 = float(e @ e / (n - p)) * dof_factor
    cov = s2 * np.linalg.pinv(X[:, :p].T @ X[:, :p])
    return NoiseModel(channel, phi, float(np.sqrt(s2)), sigma_units, dt_s, n, bic, k0, phi_cov=cov, sigma_estimated=True)


class Prewhitener:
    """Whitening of stacked residual vectors and columns, block by (recording, channel).

    ``rows``/``n_rows``: the block layout of the data rows (screening order); ``models``: channel →
    :class:`NoiseModel`; ``outlier`` (K,) bool: samples treated as outliers; ``present`` (K,) bool:
    samples recorded (None: all); ``mode``: the noise-model choice the models were fitted with
    (:data:`MODES`), for refitting them on another residual. ``valid`` (K,): rows usable after whitening (present, on the
    channel's grid, not among its first p samples of a block, not within p grid samples after an
    outlier or a missing sample)."""

    def __init__(self, rows, n_rows, models: dict[str, NoiseModel], outlier: np.ndarray | None = None,
                 present: np.ndarray | None = None, mode: str = "auto"):
        self.rows, self.n_rows, self.models, self.mode = list(rows), list(n_rows), models, mode
        K = int(sum(n_rows))
        self.outlier = np.zeros(K, bool) if outlier is None else np.asarray(outlier, bool)
        self.present = None if present is None else np.asarray(present, bool)
        excluded = self.outlier if self.present is None else (self.outlier | ~self.present)
        self.excluded = excluded
        self.starts = np.cumsum([0] + self.n_rows[:-1]).astype(int)
        valid = np.ones(K, bool)
        for (i, c), m, s in zip(self.rows, self.n_rows, self.starts):
            p, k = models[c].p, models[c].stride
            if k == 1:
                bad = excluded[s:s + m].astype(float)
                hit = np.convolve(bad, np.ones(p + 1))[:m] > 0  # outlier in t−p..t
                v = ~hit
                v[:p] = False
            else:  # the channel's own grid: the present samples' lattice, k rows apart
                bad = excluded[s:s + m]
                v = ~_window(bad, p, k) & ~bad
                v[:p * k] = False
            valid[s:s + m] = v
        self.valid = valid
        self.identity = (all(m.p == 0 and m.sigma_e == 1.0 for m in models.values()) and not excluded.any())

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """Whitened copy of x (K,) or (K, q); invalid rows set to zero."""
        if self.identity:
            return x
        x = np.asarray(x, float)
        out = np.zeros_like(x)
        for (i, c), m, s in zip(self.rows, self.n_rows, self.starts):
            blk = x[s:s + m].copy()
            ob = self.excluded[s:s + m]
            if ob.any():  # an outlier enters the filter as zero (its rows are invalid anyway)
                blk[ob] = 0.0
            out[s:s + m] = self.models[c].whiten(blk)
        out[~self.valid] = 0.0
        return out

    def blocks(self, r: np.ndarray) -> list[tuple[int, str, np.ndarray, np.ndarray]]:
        """Whitened residual per block: (recording, channel, e (m,), valid (m,))."""
        e = self(r)
        return [(i, c, e[s:s + m], self.valid[s:s + m]) for (i, c), m, s in zip(self.rows, self.n_rows, self.starts)]

    def stride(self, channel: str) -> int:
        """Rows between ``channel``'s samples (its noise model's grid)."""
        return self.models[channel].stride

    def gain_scale_log_moments(self, x: np.ndarray):
        """(mean, variance) of ln R, R the factor by which a whitened quadratic form along the column
        x (K,) (noise units) is off because the noise models are estimated (module docstring); for
        x (K, q) a list of q such pairs, one per column (the columns filtered together).

        Per channel with an estimated model, :data:`SCALE_DRAWS` noise models are drawn around the
        estimate, φ ~ N(φ̂, Cov φ̂) (for a channel BIC called white in ``auto``/``ar``: φ ~ the
        AR(1) fit's N(φ̂₁, var φ̂₁), the order itself being uncertain), each scaled so that it gives
        the whitened residual the variance seen (σ_e fixed by the data). Under a drawn model the
        variance of wᵀ r_w (w = W x on the valid rows) is ‖A_φ^{-T} Âᵀ w‖² / Σ ψ², ψ the impulse
        response of Â/A_φ, against ‖w‖² assumed; ln R is the log of their ratio summed over the
        channels. σ_e's own sampling error adds Σ_c (E_c/E)² 2/(n_c − p_c). (0, 0) with ``white``."""
        x = np.asarray(x, float)
        if x.ndim == 1:
            return self.gain_scale_log_moments(x[:, None])[0]
        q = x.shape[1]
        E_c: dict[str, np.ndarray] = {}
        N_c: dict[str, np.ndarray] = {}
        for (i, c), m, s in zip(self.rows, self.n_rows, self.starts):
            nm = self.models[c]
            if not nm.sigma_estimated:
                continue
            blk = np.where(self.excluded[s:s + m, None], 0.0, x[s:s + m])
            w = (nm.whiten(blk) * self.valid[s:s + m, None]).T.copy()  # (q, m)
            E_c[c] = E_c.get(c, 0.0) + np.array([float(wj @ wj) for wj in w])
            truths = self._truth_draws(c)
            if truths is None:
                continue
            phis, g2 = truths
            taps = nm.filter_taps()
            pad = np.zeros(SCALE_PAD * nm.stride)
            # Âᵀ w, zero-padded before t = 0, then A_φ^{-T} of it under every drawn model (column d·q + j)
            U = np.stack([arfilter.fir(taps, np.concatenate([pad, wj])[::-1]) for wj in w], axis=1)
            D = len(g2)
            Y = arfilter.ar(np.repeat(phis, q, axis=1), np.tile(U, (1, D)), nm.stride)
            S = (Y.T.copy() ** 2).sum(axis=1).reshape(D, q)
            N_c[c] = N_c.get(c, 0.0) + S / g2[:, None]
        out = []
        for j in range(q):
            Ej = {c: float(e[j]) for c, e in E_c.items()}
            E = sum(Ej.values())
            if E <= 0:
                out.append((0.0, 0.0))
                continue
            known = sum(e for c, e in Ej.items() if c not in N_c)
            R = (known + sum(n[:, j] for n in N_c.values())) / E if N_c else np.ones(1)
            lnR = np.log(np.maximum(R, 1e-300))
            var_sigma = sum((e / E) ** 2 * 2.0 / max(self.models[c].n - self.models[c].p, 1) for c, e in Ej.items())
            out.append((float(np.mean(lnR)), float(np.var(lnR) + var_sigma)))
        return out

    def _truth_draws(self, c: str):
        """(φ of the drawn models (p, SCALE_DRAWS), Σψ² of Â/A_φ for each (SCALE_DRAWS,)) for channel c,
        or None (cached)."""
        cache = self.__dict__.setdefault("_draws", {})
        if c in cache:
            return cache[c]
        nm = self.models[c]
        centre, cov = (nm.phi, nm.phi_cov) if nm.p else (nm.alt_phi, nm.alt_cov)
        if centre is None or cov is None or len(centre) == 0:
            cache[c] = None
            return None
        rng = np.random.default_rng(SCALE_SEED + sorted(self.models).index(c))
        z = rng.standard_normal((SCALE_DRAWS, len(centre)))
        Lc = np.linalg.cholesky(cov + 1e-15 * np.eye(len(centre)))
        k = nm.stride
        n = SCALE_PAD * k * 4
        phis = np.stack([_stationary(centre + Lc @ zz) for zz in z], axis=1)
        if nm.p == 0 and len(phis) == 1:  # AR(1) from a white Â: ψ_{jk} = φ^j, by repeated products as the recursion
            psi = np.zeros((SCALE_DRAWS, n))
            f = np.ones((n // k, SCALE_DRAWS))
            f[1:] = phis[0]
            psi[:, ::k] = np.cumprod(f, axis=0).T
        else:
            imp = np.zeros((n, SCALE_DRAWS))
            imp[0] = 1.0
            psi = (arfilter.arma(np.concatenate([[1.0], -nm.phi]), phis, imp, k) if nm.p else
                   arfilter.ar(phis, imp, k)).T.copy()
        cache[c] = out = (phis, np.array([float(row @ row) for row in psi]))
        return out


def noise_models(residual: np.ndarray, rows, n_rows, dt: list[float], sigma: dict[str, float], mode: str,
                 explain: np.ndarray | None = None, outlier: np.ndarray | None = None,
                 present: np.ndarray | None = None, strides: dict[str, int] | None = None,
                 debias: bool = True) -> dict[str, NoiseModel]:
    """Per channel :class:`NoiseModel` of the data residual (K,) after removing its least-squares
    projection on ``explain`` (K, q) columns (and a constant per block). ``present`` (K,): recorded
    samples (None: all); ``strides``: channel -> rows between its samples (default 1); ``debias``:
    correct the AR coefficients for the projection and the short series (below; white channels
    are untouched)."""
    K = len(residual)
    starts = np.cumsum([0] + list(n_rows[:-1])).astype(int)
    ok = np.ones(K, bool) if outlier is None else ~np.asarray(outlier, bool)
    if present is not None:
        ok = ok & np.asarray(present, bool)
    consts = np.zeros((K, len(rows)))
    for b, (m, s) in enumerate(zip(n_rows, starts)):
        consts[s:s + m, b] = 1.0
    cols = consts if explain is None else np.concatenate([explain, consts], axis=1)
    scale = np.sqrt(np.maximum(np.einsum("ij,ij->j", cols, cols), 1e-300))
    A = (cols / scale)[ok]
    coef, _, rank, _ = np.linalg.lstsq(A, residual[ok], rcond=1e-10)
    r = residual.copy()
    r[ok] = residual[ok] - A @ coef
    K_eff = K if present is None else int(np.asarray(present, bool).sum())
    dof = K_eff / max(K_eff - rank, 1)
    chans = sorted({c for _, c in rows})
    dt_of = {c: dt[next(i for i, cc in rows if cc == c)] for c in chans}

    def fit_all(x, fixed=None):
        res = {}
        for c in chans:
            blocks = [(x[s:s + m], ok[s:s + m]) for (i, cc), m, s in zip(rows, n_rows, starts) if cc == c]
            res[c] = fit_ar(c, blocks, dt_of[c], sigma[c], mode, dof, (strides or {}).get(c, 1),
                            order=None if fixed is None else fixed[c].p)
        return res

    out = fit_all(r)
    if not debias or all(m.p == 0 for m in out.values()):
        return out
    # Parametric bootstrap bias correction (Efron & Tibshirani 1993, §10.6): the projection on the
    # explain columns takes the noise's slow part with it and least squares of a short AR series is
    # biased low anyway (≈ −(1 + 3φ)/n for AR(1)); simulate the fitted models, pass them through
    # the same projection and masks, refit at the same orders, and move φ by the mean shortfall,
    # iterated since the shortfall grows with φ.
    U, sv, _ = np.linalg.svd(A, full_matrices=False)
    Q = U[:, sv > 1e-10 * sv[0]] if len(sv) else U
    rng = np.random.default_rng(20231)
    burn = 50 * P_MAX * max((strides or {}).values(), default=1)
    draws = [[rng.standard_normal(m + burn) for m in n_rows]  # per block; the same for every iteration
             for _ in range(BIAS_DRAWS)]
    by_block = [np.stack([d[b] for d in draws], axis=1) for b in range(len(n_rows))]  # (m + burn, BIAS_DRAWS)
    raw = {c: m.phi.copy() for c, m in out.items()}
    for _ in range(BIAS_ITERATIONS):  # fixed point φ = φ̂ + (φ − E_φ[φ̂*]): the bias depends on φ
        shift = {c: np.zeros(m.p) for c, m in out.items()}
        refits = {c: [] for c, m in out.items() if m.p}
        sims = [arfilter.ar(out[c].phi, e, out[c].stride) if out[c].p else e for (i, c), e in zip(rows, by_block)]
        for d in range(BIAS_DRAWS):
            x = np.zeros(K)
            for (i, c), m, s, e in zip(rows, n_rows, starts, sims):
                x[s:s + m] = e[-m:, d] * out[c].sigma_e
            xo = x[ok]
            x[ok] = xo - Q @ (Q.T @ xo)
            for c, m in fit_all(x, out).items():
                if out[c].p:
                    shift[c] += (out[c].phi - m.phi) / BIAS_DRAWS
                    refits[c].append(m.phi)
        for c, m in list(out.items()):
            if m.p:
                blocks = [(r[s:s + mm], ok[s:s + mm]) for (i, cc), mm, s in zip(rows, n_rows, starts) if cc == c]
                bic = m.bic
                out[c] = fit_ar(c, blocks, dt_of[c], sigma[c], mode, dof, m.stride, phi=raw[c] + shift[c])
                out[c].bic = bic
                spread = np.atleast_2d(np.cov(np.array(refits[c]).T))
                if np.trace(spread) > np.trace(out[c].phi_cov):
                    out[c].phi_cov = spread
    return out


def coloured_covariance(J: np.ndarray, r: np.ndarray, blocks, models: dict, G_inv: np.ndarray,
                        n_data: int) -> np.ndarray:
    """Parameter covariance (P, P) of a least-squares fit whose residuals are coloured.

    (JᵀJ)⁻¹ (Σ_{|k|≤L} Σ_t γ_b(k) J_t J_{t+k}ᵀ) (JᵀJ)⁻¹ over the data blocks b, ``blocks`` =
    [(channel, rows, present samples)] in row order, J (K, P) and r (K,) the fit's rows (data rows
    first, ``n_data`` of them; the rest, prior and ridge rows, independent with γ(0) = 1),
    ``G_inv`` = (JᵀJ)⁻¹; γ_b(k) = ρ_c(k) · mean(r_b²): the autocovariance of the residual from the
    channel's noise model (``models``: channel → :class:`NoiseModel`) scaled by the block's
    residual variance; L where ρ falls below 0.001 (at most 200 lags of the channel's grid). The
    output-error correction of Morelli & Klein, *Aircraft System Identification* (2nd ed., §6.6,
    after Maine & Iliff 1985), with the model's autocorrelation in place of the sample one."""
    nd = n_data
    M = J[nd:].T @ J[nd:]
    s = 0
    for c, m, n_b in blocks:
        Jb, rb = J[s:s + m], r[s:s + m]
        nm = models.get(c)
        stride = getattr(nm, "stride", 1) if nm is not None else 1
        rho = nm.autocorrelation(min(200, (m - 1) // stride)) if nm is not None else np.ones(1)
        cut = np.where(np.abs(rho) < 1e-3)[0]
        L = int(cut[0]) if len(cut) else len(rho)
        g0 = max(float(rb @ rb / max(n_b, 1)), 1.0 if nm is None or nm.p == 0 else 0.0)
        Mb = Jb.T @ Jb
        for k in range(1, L):  # lag k of the channel's own grid: k·stride rows
            C = Jb[:-k * stride].T @ Jb[k * stride:]
            Mb = Mb + rho[k] * (C + C.T)
        M += g0 * Mb
        s += m
    return G_inv @ M @ G_inv


def innovation_likelihood(residual: np.ndarray, pw: Prewhitener, dt: list[float], sigma: dict[str, float]) -> float:
    """Σ_c min_p (n_c ln σ̂²_{e,c}(p) + p ln n_c): the concentrated −2 log-likelihood of a residual
    (K,) (noise units, ``pw``'s block layout) under AR noise models refitted on it, each channel's
    order by BIC (``pw.mode``; the same samples and masks as ``pw``, no bias correction). The
    prediction-error criterion of a hypothesis with its own noise model (Ljung, §7.3)."""
    models = noise_models(residual, pw.rows, pw.n_rows, dt, sigma, pw.mode, None, pw.outlier, pw.present,
                          {c: m.stride for c, m in pw.models.items()}, debias=False)
    return float(sum(min(b for b in m.bic if b is not None) for m in models.values()
                     if any(b is not None for b in m.bic)))
