"""Linearised localisation around the fitted nominal model: channels, effects, onset, equations, drivers.

One RTRL pass of an *augmented* model (the nominal one with every library parameter free at its
neutral value: C_L0 and the τ of τ sin(80 α), C_D0 and k_D, ρ0 and Hs, J2, Ω, S) gives, at every
sample, the output sensitivities X(t) to those parameters, the output sensitivities C(t) to the
initial states, and the state transition Φ(t) = dx(t)/dx(t0) on the constraint manifold
(x = H, ξ, λ, V, A; γ follows its prescribed path). From these, without more simulation:

- **score (Lagrange-multiplier) tests** of each candidate: the χ² gain of regressing the nominal
  residual r0 on the candidate's columns, orthogonal to the initial-state columns;
- **onset profiles**: a change of θ from sample k_on on has output sensitivity
  X(t) − C(t) Φ(k_on)⁻¹ x_θ(k_on) for t ≥ k_on and 0 before (the pre-onset part of the
  perturbation, propagated by the flow, is removed); the gain as a function of k_on locates it;
- **equation errors**: an additive error δf_i(s) in state equation i moves the state by
  h v_i(s) δf_i(s) (v_i = e_i, and for the constrained γ equation the bank angle absorbs it:
  v_γ = e_γ − f_β k/G_β with the direct output δβ = −k/G_β δf_γ); its output signature is
  C(t) Σ_{s<t} Φ(s)⁻¹ h v_i(s) δf_i(s). Fitting δf_i on time bins per equation gives the
  equation × time map; fitting it on features of a candidate driver (α, H, V, q, τ, β) ranks
  the drivers.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from semidae.core.numerics.dae import DEG
from semidae.core.diagnose.effects import Candidate
from semidae.core.diagnose.regression import nuisance_basis, projected_gain, ridge_fit
from semidae.core.diagnose.residuals import EST_STATES, FitResult, HypothesisObjective, Term
from semidae.core.models.reentry import STATES
from semidae.core.flayer.simulate import simulate

MANIFOLD = EST_STATES  # H, xi, lambda, V, A
EQUATIONS = ("H", "xi", "lambda", "V", "gamma", "A")
DRIVERS = ("alpha", "H", "V", "q", "tau", "beta")


@dataclass
class Screening:
    """Sensitivities at the nominal fit, stacked over recordings and channels (noise units)."""

    rows: list[tuple[int, str]]          # (recording, channel) per block, in residual order
    n_rows: list[int]                    # samples per block
    r0: np.ndarray                       # (K,) nominal residual
    Q: np.ndarray                        # (K, q) orthonormal basis of the initial-state columns
    X: dict[str, np.ndarray]             # augmented parameter name -> (K,) output column
    Xs: dict[str, list[np.ndarray]]      # name -> per recording (N+1, 5) manifold state sensitivity
    C: list[dict[str, np.ndarray]]       # per recording: channel -> (N+1, 5) output sens. to x(t0)
    Phi: list[np.ndarray]                # per recording (N+1, 5, 5)
    traj: list[dict]                     # per recording: t, y (N+1, n), z, u, tau
    v_eq: list[np.ndarray]               # per recording (N+1, 6 eq, 5) manifold effect of δf_i
    dbeta_eq: list[np.ndarray]           # per recording (N+1, 6) direct β effect (rad per unit δf_i)
    sigma: dict[str, float]
    dt: list[float]
    #: applied to every column set before regressing (robust row weights; for the mismatch test
    #: also the prewhitening of :mod:`semidae.core.diagnose.noise`); r0 and Q are stored transformed
    transform: Callable[[np.ndarray], np.ndarray] | None = None
    #: True: ``transform`` is a prewhitening of unweighted rows (r0 = transform(raw residual))
    whitened: bool = False
    #: present samples (a missing one is a row of r0 held at zero); 0: every row is one
    n_present: int = 0

    def refit_basis(self, fit: FitResult) -> tuple[np.ndarray, np.ndarray]:
        """(r0, Q) of this screening at another fit of the same rows (for forward selection)."""
        nd = fit.objective.n_data
        if not self.whitened:
            return fit.residual[:nd], np.linalg.qr(fit.jacobian[:nd])[0]
        w = fit.objective.row_weight
        J = fit.jacobian[:nd] if w is None else fit.jacobian[:nd] / w[:, None]
        return self.transform(fit.data_residual()), np.linalg.qr(self.transform(J))[0]

    @property
    def K(self) -> int:
        """Samples in the regressions (the ln K of a BIC): the present ones."""
        return self.n_present or len(self.r0)

    def stack(self, per_rec_channel) -> np.ndarray:
        """Stack a function (i, channel) -> (N+1,) into a column in residual order."""
        return np.concatenate([per_rec_channel(i, c) for i, c in self.rows])

    def gain(self, cols: np.ndarray) -> tuple[float, np.ndarray]:
        """χ² gain and coefficients of regressing r0 on ``cols`` (K, p) ⟂ the initial-state columns."""
        return projected_gain(self.r0, self.Q, cols, self.transform)

    def gains(self, cols: list[np.ndarray]) -> list[tuple[float, np.ndarray]]:
        """:meth:`gain` of each column set, the transform applied to all of them in one call (a
        whitened screening filters each block once, not once per set); the same numbers, since
        the transform acts on each column alone."""
        if self.transform is None or len(cols) < 2:
            return [self.gain(c) for c in cols]
        big = self.transform(np.concatenate(cols, axis=1))
        out, j = [], 0
        for c in cols:
            out.append(projected_gain(self.r0, self.Q, big[:, j:j + c.shape[1]].copy()))
            j += c.shape[1]
        return out


#: augmented parameter names of each candidate (screening columns)
def candidate_columns(cand: Candidate) -> list[str]:
    if cand.id == "lift_coefficient":
        return ["C_L0"] if cand.variant == "scale" else ["C_L0", "tau"]
    return {"drag_coefficient": ["C_D0", "k_D"], "atmosphere_density": ["rho0", "scale_height"],
            "gravity_j2": ["J2"], "earth_rotation": ["earth_rotation_rate_radps"],
            "aero_force_scale": ["reference_area_m2"]}.get(cand.id, [])


def screen(nominal_fit: FitResult, library: list[Candidate]) -> Screening:
    """One RTRL pass of the augmented model at the nominal fit (see the module docstring)."""
    obj0 = nominal_fit.objective
    recs, sigma = obj0.recs, obj0.sigma
    by_key = {c.key: c for c in library}
    aug = [by_key[k] for k in ("lift_coefficient:ripple", "drag_coefficient:profile", "atmosphere_density:exponential",
                               "gravity_j2:J2", "earth_rotation:omega", "aero_force_scale:reference_area")
           if k in by_key]
    obj = HypothesisObjective(obj0.nominal, [Term(c) for c in aug], recs, sigma,
                              init_prior_sigma=obj0.init_prior_sigma)
    model, setup, sel = obj.model, obj.setup, obj.sel
    short = obj.parameter_names()[: sel.size]
    n = model.n_y
    init = nominal_fit.theta[obj0.init_slice()].reshape(len(recs), -1)
    X_rec: list[dict] = []
    Xs: dict[str, list] = {s: [] for s in short}
    C, Phi, traj, v_eq, db_eq = [], [], [], [], []
    kb = float(obj0.desc.physics.baumgarte)
    from semidae.core.diagnose.residuals import first_row_state
    for i, r in enumerate(recs):
        y0 = first_row_state(r, obj0.nominal)
        y0[list(EST_STATES)] = init[i]
        tr = simulate(model, r.alpha_rad[:, None], y0, t0=r.t0_s, h=r.dt_s, stages=setup.stages, form=setup.form,
                      parameters=sel, initial_state_parameters=tuple(range(n)))
        ps = sel.size
        cols = {}
        Ci = {}
        for c in r.observed:
            S = tr.channel_sensitivity(c)[0]
            cols[c] = S[:, :ps]
            Ci[c] = S[:, ps:][:, list(MANIFOLD)]
        X_rec.append(cols)
        C.append(Ci)
        dy = tr.dy_dp[0]  # (N+1, n, ps + n)
        Phi.append(dy[:, list(MANIFOLD)][:, :, [ps + s for s in MANIFOLD]])
        for j, s in enumerate(short):
            Xs[s].append(dy[:, list(MANIFOLD), j])
        t = r.t0_s + r.dt_s * np.arange(r.n_steps + 1)
        y, z, u = tr.y[0], tr.z[0], tr.u[0]
        ev = model.evaluate(t, y, z, u, jacobian=True)
        fz = ev.f_z[:, :, 0]          # (M, n)
        Gz = ev.G_z[:, 0, 0]          # (M,)
        dbeta = np.zeros((len(t), 6))
        dbeta[:, 4] = -kb / Gz
        v = np.zeros((len(t), 6, 5))
        for e in range(6):
            full = np.zeros((len(t), n))
            full[:, e] = 1.0
            full += fz * dbeta[:, e][:, None]
            v[:, e] = full[:, list(MANIFOLD)]
        v_eq.append(v)
        db_eq.append(dbeta)
        rho = model.modules["atmosphere_density"].value(y[:, :1])
        traj.append({"t": t, "y": y, "z": z, "u": u, "tau": t - obj0.desc.initial_state.t0_s,
                     "q": 0.5 * rho * y[:, 3] ** 2})
    rows = [(i, c) for i, r in enumerate(recs) for c in sorted(r.observed)]
    n_rows = [len(recs[i].observed[c]) for i, c in rows]
    X = {}
    for j, s in enumerate(short):
        X[s] = np.concatenate([X_rec[i][c][:, j] / sigma[c] for i, c in rows])
    nd = obj0.n_data  # data rows only: the screening columns have no prior rows
    Jinit = nominal_fit.jacobian[:nd, obj0.init_slice()]
    w = obj0.row_scale()  # robust weights and presence (missing rows are left out of every regression)
    return Screening(rows, n_rows, nominal_fit.residual[:nd].copy(), nuisance_basis(Jinit), X, Xs, C, Phi, traj, v_eq, db_eq,
                     dict(sigma), [r.dt_s for r in recs],
                     None if w is None else (lambda cols: cols * (w[:, None] if cols.ndim == 2 else w)),
                     n_present=obj0.n_present)


def _onset_cols(sc: Screening, names: list[str], offsets: list[str], onset_s: float | None) -> np.ndarray:
    """Columns (K, p) of a candidate switching on at ``onset_s`` (None: from the start)."""
    cols = []
    for nm in names:
        if onset_s is None:
            cols.append(sc.X[nm])
            continue
        parts = []
        start = 0
        for (i, c), m in zip(sc.rows, sc.n_rows):
            k = int(np.clip(round(onset_s / sc.dt[i]), 0, m - 1))
            col = sc.X[nm][start:start + m].copy()
            w = np.linalg.solve(sc.Phi[i][k], sc.Xs[nm][i][k])
            col = col - (sc.C[i][c] @ w) / sc.sigma[c]
            col[:k] = 0.0
            parts.append(col)
            start += m
        cols.append(np.concatenate(parts))
    for ch in offsets:
        parts = []
        for (i, c), m in zip(sc.rows, sc.n_rows):
            col = np.zeros(m)
            if c == ch:
                k = 0 if onset_s is None else int(np.clip(round(onset_s / sc.dt[i]), 0, m - 1))
                col[k:] = 1.0 / sc.sigma[c]
            parts.append(col)
        cols.append(np.concatenate(parts))
    return np.stack(cols, axis=1)


@dataclass
class Score:
    cand: Candidate
    gain: float
    gain_from_start: float
    onset_s: float | None
    onset_std_s: float | None
    coef: np.ndarray
    profile: tuple[np.ndarray, np.ndarray] | None
    n_params: int
    #: (mean, variance) of the log of the gain's noise scale from the estimated noise models
    #: ((0, 0): known noise; :meth:`semidae.core.diagnose.noise.Prewhitener.gain_scale_log_moments`
    #: along :func:`score_direction`, set by the mismatch test on a whitened screening)
    scale_log: tuple[float, float] = (0.0, 0.0)


def score_direction(sc: Screening, s: Score) -> np.ndarray:
    """(K,) the candidate's best direction in the data (its columns, at the onset found, times the
    score's coefficients; not transformed): the column whose gain's noise scale the test needs."""
    names, offs = candidate_columns(s.cand), list(s.cand.offsets)
    if s.cand.id == "actuator_lag":
        cols = sc.X.get("__lag__")[:, None]
    else:
        cols = _onset_cols(sc, names, offs, s.onset_s)
    return cols @ s.coef


def score_candidate(sc: Screening, cand: Candidate, extra_cols: np.ndarray | None = None,
                    onset_threshold: float = 10.0) -> Score:
    """Score test of a candidate (with an onset profile when it may start mid-flight)."""
    names = candidate_columns(cand)
    offs = list(cand.offsets)
    if cand.id == "actuator_lag":
        cols0 = sc.X.get("__lag__")[:, None]
    else:
        cols0 = _onset_cols(sc, names, offs, None)
    g0, b0 = sc.gain(cols0)
    p = cols0.shape[1]
    best = (g0, None, b0)
    profile = None
    dt = sc.dt[0]
    if cand.onset_ok and cand.id != "actuator_lag" and min(sc.n_rows) - 1 > int(round(3.0 / dt)) + 8:
        n_min = min(sc.n_rows)
        lo, hi = max(2, int(round(1.0 / dt))), n_min - max(3, int(round(2.0 / dt)))
        # coarse grid (every `stride` samples), then every sample around the best coarse point
        stride = 4
        evals: dict[int, tuple[float, np.ndarray]] = {}

        def at(ks):
            ks = [k for k in ks if k not in evals]
            evals.update(zip(ks, sc.gains([_onset_cols(sc, names, offs, k * dt) for k in ks])))

        at(range(lo, hi, stride))
        kc = max(evals, key=lambda k: evals[k][0])
        at(range(max(lo, kc - stride), min(hi, kc + stride + 1)))
        ks = np.array(sorted(evals))
        gains = np.array([evals[k][0] for k in ks])
        profile = (ks * dt, gains)
        j = int(np.argmax(gains))
        if gains[j] - g0 > onset_threshold + np.log(sc.K):
            best = (gains[j], float(ks[j] * dt), evals[int(ks[j])][1])
    onset_std = None
    if best[1] is not None and profile is not None:
        fine = np.abs(profile[0] - best[1]) <= 4 * sc.dt[0] + 1e-9
        inside = profile[0][fine & (profile[1] >= best[0] - 1.0)]
        onset_std = float(max((inside.max() - inside.min()) / 2, sc.dt[0] / 2))
        if inside.min() <= profile[0][fine].min() + 1e-9 or inside.max() >= profile[0][fine].max() - 1e-9:
            onset_std = float(max(onset_std, 4 * sc.dt[0]))  # flat profile: at least the refined window
    return Score(cand, best[0], g0, best[1], onset_std, best[2], profile, p + (1 if best[1] is not None else 0))


def lag_column(nominal_fit: FitResult, cand: Candidate, T: float = 0.3) -> np.ndarray:
    """Secant column of the actuator lag: (prediction with lag T − nominal prediction)/σ."""
    obj0 = nominal_fit.objective
    obj = HypothesisObjective(obj0.nominal, [Term(cand)], obj0.recs, obj0.sigma,
                              start={"actuator_time_constant": T}, init_prior_sigma=obj0.init_prior_sigma)
    th = obj.initial_theta(nominal_fit.theta[obj0.init_slice()])
    r, _ = obj.residuals(th)
    return r[: obj0.n_data] - nominal_fit.data_residual()  # unweighted, like every screening column


# ---------------------------------------------------------------------------- equations and drivers
def equation_columns(sc: Screening, eq: int, basis_fn) -> np.ndarray:
    """Output columns (K, p) of δf_eq(s) = Σ_b c_b φ_b(s) with φ = basis_fn(i) -> (N+1, p)."""
    cols = None
    parts: list[list[np.ndarray]] = []
    for i in range(len(sc.traj)):
        phi = basis_fn(i)  # (N+1, p)
        h = sc.dt[i]
        w = np.linalg.solve(sc.Phi[i], sc.v_eq[i][:, eq, :][:, :, None])[:, :, 0]  # (N+1, 5)
        contrib = h * w[:, :, None] * phi[:, None, :]          # (N+1, 5, p)
        cum = np.concatenate([np.zeros((1,) + contrib.shape[1:]), np.cumsum(contrib[:-1], axis=0)])
        parts.append([cum, phi * sc.dbeta_eq[i][:, eq][:, None]])
    blocks = []
    for (i, c), m in zip(sc.rows, sc.n_rows):
        cum, direct = parts[i]
        col = np.einsum("tk,tkp->tp", sc.C[i][c], cum)
        if c == "beta_deg":
            col = col + direct / DEG
        blocks.append(col / sc.sigma[c])
    cols = np.concatenate(blocks, axis=0)
    return cols


def equation_map(sc: Screening, n_bins: int = 16) -> dict:
    """Per equation: χ² gain of a piecewise-constant-in-time additive error, the estimate per bin (SI/s), z."""
    out = {"equations": [], "gain": [], "t": None, "values": [], "estimate_si": [], "units": []}
    N = min(sc.n_rows) - 1
    edges = np.linspace(0, N + 1, n_bins + 1).astype(int)

    def bins(i):
        m = len(sc.traj[i]["t"])
        B = np.zeros((m, n_bins))
        for b in range(n_bins):
            B[edges[b]:edges[b + 1], b] = 1.0
        return B

    t_mid = [float(0.5 * (edges[b] + edges[b + 1] - 1) * sc.dt[0]) for b in range(n_bins)]
    units = {"H": "m/s", "xi": "rad/s", "lambda": "rad/s", "V": "m/s^2", "gamma": "rad/s", "A": "rad/s"}
    for e, name in enumerate(EQUATIONS):
        gain, coef, z = ridge_fit(sc.r0, sc.Q, equation_columns(sc, e, bins), sc.transform)
        out["equations"].append(name)
        out["gain"].append(gain)
        out["values"].append([float(v) for v in z])
        out["estimate_si"].append([float(v) for v in coef])
        out["units"].append(units[name])
    out["t"] = t_mid
    return out


def driver_features(sc: Screening, i: int, name: str) -> np.ndarray:
    tr = sc.traj[i]
    x = {"alpha": tr["u"][:, 0], "H": tr["y"][:, 0], "V": tr["y"][:, 3], "q": tr["q"], "tau": tr["tau"],
         "beta": tr["z"][:, 0]}[name]
    return x


def rank_drivers(sc: Screening, eq: int, onset_s: float | None = None, n_bins: int = 10) -> list[dict]:
    """χ² gain of δf_eq = piecewise constant in x (``n_bins`` quantile bins) over a constant δf_eq,
    per candidate driver x (after the onset only, when there is one)."""
    def window(i):
        w = np.ones(len(sc.traj[i]["t"]))
        if onset_s is not None:
            w[: int(round(onset_s / sc.dt[i]))] = 0.0
        return w

    def feats(name):
        # piecewise-constant in the driver: n_bins quantile bins (any shape, same size for every driver)
        allx = np.concatenate([driver_features(sc, i, name)[window(i) > 0] for i in range(len(sc.traj))])
        edges = np.unique(np.quantile(allx, np.linspace(0, 1, n_bins + 1)))

        def fn(i):
            x = driver_features(sc, i, name)
            k = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, max(len(edges) - 2, 0))
            B = np.zeros((len(x), max(len(edges) - 1, 1)))
            B[np.arange(len(x)), k] = 1.0
            return B * window(i)[:, None]
        return fn

    const = sc.gain(equation_columns(sc, eq, lambda i: window(i)[:, None]))[0]
    Tcols = equation_columns(sc, eq, feats("tau"))
    g_time = sc.gain(Tcols)[0]
    out = [{"driver": "tau", "gain": float(g_time - const), "over": "constant"}]
    for d in DRIVERS:
        if d == "tau":
            continue
        g = sc.gain(np.concatenate([Tcols, equation_columns(sc, eq, feats(d))], axis=1))[0]
        out.append({"driver": d, "gain": float(g - g_time), "over": "time trend"})
    # drivers monotone along the flight are confounded with time: flag them
    for row in out:
        if row["driver"] in ("H", "V", "q"):
            x = np.concatenate([driver_features(sc, i, row["driver"]) for i in range(len(sc.traj))])
            t = np.concatenate([sc.traj[i]["tau"] for i in range(len(sc.traj))])
            row["collinear_with_time"] = bool(abs(np.corrcoef(x, t)[0, 1]) > 0.95)
    out.sort(key=lambda r: -r["gain"])
    return out


def channel_table(fit: FitResult, sigma: dict) -> dict[str, dict]:
    """Per channel: RMS residual in noise units and a whiteness z (see :mod:`semidae.core.diagnose.detect`)."""
    from semidae.core.diagnose.detect import variance_ratio

    from semidae.core.diagnose.residuals import channel_stride

    obj = fit.objective
    preds, _ = obj.predict(fit.theta)
    out = {}
    for c in obj.channels:
        zs, rms = [], []
        for i, r in enumerate(obj.recs):
            if c in r.observed:
                e = (preds[i][c] - r.observed[c]) / sigma[c]
                if np.all(np.isfinite(e)):
                    zs.append(variance_ratio(e, r.alpha_rad)[1])
                    rms.append(np.mean(e**2))
                else:  # missing samples: present rows only, differences on the channel's own grid
                    ok = np.isfinite(e)
                    zs.append(variance_ratio(np.where(ok, e, 0.0), r.alpha_rad, ok,
                                             channel_stride(r.observed[c]))[1])
                    rms.append(np.mean(e[ok] ** 2))
        out[c] = {"rms_noise_units": float(np.sqrt(np.mean(rms))), "z": float(np.sum(zs) / np.sqrt(len(zs)))}
    return out
