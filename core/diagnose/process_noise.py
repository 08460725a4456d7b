"""Does what the diagnosis leaves look like process noise? A cross-sensor test through the dynamics.

Sensor noise, white or coloured, is independent between sensors: the V sensor's error says
nothing about the H sensor's. A random disturbance entering a state equation (turbulence, density
fluctuations: process noise) is not: it moves every output that state reaches, in the proportions
the model's own transition gives. So with the response G_e (K, m) of the outputs to an additive
error δf_e(s) held over each sample s of equation e (:func:`semidae.core.diagnose.locate.equation_columns`
with one basis function per sample: white process noise, a random walk in the state), the
disturbance estimated from every *other* channel predicts channel c:

    ŵ_{−c} = argmin ‖r_{−c} − G_{e,−c} w‖² + ‖w‖²/q̂_e,      p_c = G_{e,c} ŵ_{−c},

a Kalman-smoother (ridge) estimate of a white disturbance of variance q̂_e per piece (held over
1/:data:`BINS` of the record); q̂_e by
maximum likelihood of r = G_e w + s ε (w ~ N(0, q I), ε white; Woodbury with the eigenvalues of
G_eᵀG_e, the scale s profiled out). Under sensor noise p_c is independent of r_c, so the
regression of the whitened r_c on the whitened p_c (each by channel c's noise model: AR(p) as
the diagnosis estimated it) has z_c = ⟨r̃, p̃⟩/(σ̂ ‖p̃‖) ~ N(0, 1) whatever the colour of the
sensors; under process noise in e, r_c and p_c share the disturbance and z_c > 0. The channels'
z are combined (Stouffer, Z_e = Σ z_c/√C over the channels p_c reaches) one-sided, Bonferroni over
the six equations, at :data:`LEVEL`.

Run on the residual the diagnosis leaves (the correction's, or the nominal's when nothing was
explained), with the fit's own parameter and initial-state directions projected out. A term
missing from an equation also moves the outputs coherently through the dynamics; it is a
*missing term* when a term of the library or a neural module explains it (then it is no longer in
this residual) and predicts the holdout; what is left coherent after them is reported as
process noise, or a disturbance no tried term follows, in that equation (the filter-error method
of flight-test practice, an extended Kalman filter in the loop, would then estimate it; Maine &
Iliff, *Identification of Dynamic Systems*, NASA RP-1138, 1985, ch. 7; Jategaonkar,
*Flight Vehicle System Identification*, 2nd ed., ch. 5).

Missing samples and outliers are left out (their rows are dropped before the regressions).
:func:`process_noise_test` runs it on the vehicle's equations
(:data:`semidae.core.diagnose.locate.EQUATIONS`); :func:`cross_sensor_test` is the test for any
model given each equation's columns (the model-file diagnosis:
:func:`semidae.core.diagnose.model_noise.process_noise_of`).
"""

from __future__ import annotations

import numpy as np
from scipy.special import ndtr

from semidae.core.diagnose.locate import EQUATIONS, equation_columns

#: level of the test (per diagnosis; Bonferroni over the equations)
LEVEL = 1e-3
#: pieces of the disturbance per recording: held over 1/BINS of the record each (a force held ~1 s
#: on the paper's 80 s flights; the states' response to a white force is its low-frequency part)
BINS = 80
#: a channel enters an equation's combination when its predicted response carries at least this
#: share of the largest channel's (relative ‖G_{e,c}‖_F): channels the equation barely reaches are left out
REACH = 0.05


def _ml_q(G: np.ndarray, r: np.ndarray) -> tuple[float, float]:
    """(q̂, −2 log L gain over q = 0) of r = G w + s ε, w ~ N(0, q I), s profiled."""
    lam, V = np.linalg.eigh(G.T @ G)
    lam = np.maximum(lam, 0.0)
    b2 = (V.T @ (G.T @ r)) ** 2
    rr = float(r @ r)
    n = len(r)
    if lam.max() <= 0 or rr <= 0:
        return 0.0, 0.0

    def m2ll(lq):
        q = np.exp(lq)
        quad = rr - float(np.sum(q * b2 / (1.0 + q * lam)))
        return n * np.log(max(quad, 1e-300) / n) + float(np.sum(np.log1p(q * lam)))

    grid = np.log(np.logspace(-6, 6, 49) / lam.max())
    vals = [m2ll(g) for g in grid]
    k = int(np.argmin(vals))
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
    from scipy.optimize import minimize_scalar  # here: scipy.optimize costs ~0.3 s at a command's start

    best = minimize_scalar(m2ll, bounds=(lo, hi), method="bounded", options={"xatol": 1e-3})
    m0 = n * np.log(rr / n)
    return float(np.exp(best.x)), float(m0 - best.fun)


def process_noise_test(sc, residual: np.ndarray, usable: np.ndarray, nuisance: np.ndarray, models: dict) -> dict:
    """The cross-sensor test of the module docstring on the vehicle's six equations.

    ``sc``: the screening (:class:`semidae.core.diagnose.locate.Screening`: block layout, the
    sensitivities); ``residual`` (K,) noise units; ``usable`` (K,) bool (present, not an outlier);
    ``nuisance`` (K, P) the fit's own directions (projected out); ``models``: channel ->
    :class:`semidae.core.diagnose.noise.NoiseModel` (the whitening of each channel's regression).
    Returns the report's entry: per equation Z, p, the disturbance's σ (SI/s per √s), the verdict."""
    sizes = [len(sc.traj[i]["t"]) for i in range(len(sc.traj))]
    bins = [min(BINS, m) for m in sizes]

    def columns(e: int) -> np.ndarray:
        cols = []
        for i in range(len(sizes)):  # one disturbance per recording and sample (independent recordings)
            def basis(j, i=i):
                return held_pieces(sizes[i], bins[i]) if j == i else np.zeros((sizes[j], bins[i]))
            cols.append(equation_columns(sc, e, basis))
        return np.concatenate(cols, axis=1)

    return cross_sensor_test(list(EQUATIONS), columns, sc.rows, sc.n_rows, residual, usable, nuisance, models,
                             sc.dt[0] * sizes[0] / bins[0])


def held_pieces(m: int, n_pieces: int) -> np.ndarray:
    """(m, n_pieces): 1 where sample t lies in piece k (equal pieces of the record)."""
    edges = np.linspace(0, m, n_pieces + 1).astype(int)
    B = np.zeros((m, n_pieces))
    for k in range(n_pieces):
        B[edges[k]:edges[k + 1], k] = 1.0
    return B


def cross_sensor_test(equations, columns, rows, n_rows, residual: np.ndarray, usable: np.ndarray,
                      nuisance: np.ndarray, models: dict, piece_s: float) -> dict:
    """The cross-sensor test of the module docstring, for any model.

    ``equations``: names; ``columns(e)`` -> (K, n) the outputs' response (noise units, residual
    order) to a disturbance in equation ``e`` held over each of n pieces of ``piece_s`` seconds;
    ``rows``/``n_rows``: the residual's (recording, channel) blocks; ``residual`` (K,) noise units;
    ``usable`` (K,) bool; ``nuisance`` (K, P) projected out; ``models`` channel -> NoiseModel.
    Bonferroni over ``len(equations)``."""
    starts = np.cumsum([0] + list(n_rows[:-1])).astype(int)
    ok = np.asarray(usable, bool)
    Qn = np.linalg.qr(nuisance[ok])[0] if nuisance.shape[1] else np.zeros((int(ok.sum()), 0))

    def project(x):
        return x - Qn @ (Qn.T @ x)

    r = project(residual[ok])
    block_of = np.concatenate([np.full(m, b) for b, m in enumerate(n_rows)])[ok]
    out = {"test": "cross-sensor prediction through the dynamics (core/diagnose/process_noise.py)", "level": LEVEL,
           "equations": {}}
    best = None
    for e, name in enumerate(equations):
        G = project(columns(e)[ok])
        if not np.any(G):
            continue
        q, gain = _ml_q(G, r)
        reach = np.array([np.linalg.norm(G[block_of == b]) for b in range(len(rows))])
        zs = []
        gram = [G[block_of == b].T @ G[block_of == b] for b in range(len(rows))]
        gr = [G[block_of == b].T @ r[block_of == b] for b in range(len(rows))]
        M, g = sum(gram), sum(gr)
        for b, (i, c) in enumerate(rows):
            if reach[b] < REACH * reach.max() or q <= 0:
                continue
            mine = block_of == b
            w = np.linalg.solve(M - gram[b] + np.eye(G.shape[1]) / q, g - gr[b])  # from the other channels
            p = G[mine] @ w
            m = models[c]
            full_r = np.zeros(n_rows[b])
            full_p = np.zeros(n_rows[b])
            idx = np.flatnonzero(ok[starts[b]:starts[b] + n_rows[b]])
            full_r[idx], full_p[idx] = r[mine], p
            rw, pw_ = m.whiten(full_r), m.whiten(full_p)
            present = np.zeros(n_rows[b], bool)
            present[idx] = True
            valid = present.copy()
            for k in range(1, m.p + 1):  # a whitened row needs its stencil t − k·stride present
                lag = np.zeros(n_rows[b], bool)
                lag[k * m.stride:] = present[:n_rows[b] - k * m.stride]
                valid &= lag
            rw, pw_ = rw[valid], pw_[valid]
            if len(rw) < 10 or pw_ @ pw_ <= 0:
                continue
            beta = float(rw @ pw_ / (pw_ @ pw_))
            s2 = float(np.sum((rw - beta * pw_) ** 2) / max(len(rw) - 1, 1))
            zs.append((c, float(rw @ pw_ / np.sqrt(s2 * (pw_ @ pw_))), beta))
        if not zs:
            continue
        Z = float(sum(z for _, z, _ in zs) / np.sqrt(len(zs)))
        p_one = float(ndtr(-Z))  # the normal upper tail (scipy.special: no scipy.stats import)
        entry = {"Z": Z, "p_value": p_one, "p_bonferroni": min(1.0, p_one * len(equations)),
                 "channels": {c: {"z": z, "slope": bta} for c, z, bta in zs},
                 "disturbance_sigma_si_per_sqrt_s": float(np.sqrt(q / piece_s)),
                 "likelihood_gain": gain}
        out["equations"][name] = entry
        if best is None or Z > out["equations"][best]["Z"]:
            best = name
    found = best is not None and out["equations"][best]["p_bonferroni"] < LEVEL
    out["equation"] = best if found else None
    out["detected"] = bool(found)
    if found:
        e = out["equations"][best]
        out["verdict"] = (f"the residual left looks like process noise entering the {best} equation: a disturbance "
                          f"estimated from the other sensors predicts each sensor's residual through the model's "
                          f"dynamics (Z = {e['Z']:.1f}, p = {e['p_bonferroni']:.2g}; σ ≈ "
                          f"{e['disturbance_sigma_si_per_sqrt_s']:.3g} SI/s per √s), which independent sensor noise "
                          f"does not do, and no tried term explains it: a random disturbance (turbulence, density "
                          f"fluctuations) or a term that does not repeat; a filter-error method (EKF in the loop) "
                          f"would estimate it")
    else:
        out["verdict"] = ("no sign of process noise: no sensor's residual is predicted through the dynamics by the "
                          "others (what is left is consistent with independent sensor noise)")
    return out
