"""Noise models of the model-file diagnosis: what the residual of a fit says about the sensors.

Per-channel AR(p) noise models of a fit's residual with what the hypotheses, the initial states
and (in the output-error iteration) the located drivers' functions can explain removed
(:func:`noise_of`, on :func:`semidae.core.diagnose.noise.noise_models`, as for the vehicle);
the loud-channel rule (:data:`MODEL_ERROR_RMS`: a channel whose residual is many times its sensor
noise holds model error and keeps a white model); and the process-noise statement of the report
(:func:`process_noise_of`). Used by :mod:`semidae.core.diagnose.model_diagnosis`.
"""

from __future__ import annotations

import numpy as np

from semidae.core.diagnose import hypotheses as hy
from semidae.core.diagnose import model_locate
from semidae.core.diagnose.model_fit import HypFit, Setting, data_residual, residual_blocks
from semidae.core.diagnose.noise import Prewhitener, noise_models
from semidae.core.diagnose.residuals import (channel_stride, channel_strides, median_sigma, second_differences,
                                             trimmed_sigma)
from semidae.core.models.model_builder import FileModel

#: nominal residual RMS (in units of the channel's noise σ from second differences) above which
#: the channel keeps a white noise model under ``auto``/``ar``: AR(1) sensor noise reaches it only
#: for a lag-1 correlation above ~0.985 (at ρ = 0.9 the ratio is 3.8)
MODEL_ERROR_RMS = 10.0


def noise_of(setting: Setting, nominal: HypFit, info: dict, mode: str, listed: list[dict],
             extra: np.ndarray | None = None) -> Prewhitener:
    """Per-channel AR(p) noise models of the nominal residual with the screening's hypothesis
    columns and nuisance basis removed (:func:`semidae.core.diagnose.noise.noise_models`, as for the
    vehicle), and their prewhitening; outliers (``listed``) are left out. ``nominal`` may be any fit
    (the output-error iteration passes a selected correction). A channel whose residual RMS exceeds
    :data:`MODEL_ERROR_RMS` noise σ keeps a white model; the returned Prewhitener's ``kept_white``
    is {channel: that RMS} of those channels. ``extra`` (n_data, q): more columns removed before
    the AR fit (the output-error iteration's functions of the located drivers)."""
    recs = nominal.objective.recordings
    rows = [(i, c) for i, r in enumerate(recs) for c in sorted(r.observed)]
    n_rows = [len(recs[i].observed[c]) for i, c in rows]
    nd = int(sum(n_rows))
    offsets = np.cumsum([0] + n_rows[:-1]).astype(int)
    starts = dict(zip(rows, offsets))
    index = {r.name: i for i, r in enumerate(recs)}
    mask = np.zeros(nd, bool)
    for o in listed:
        mask[starts[(index[o["recording"]], o["channel"])] + o["row"]] = True
    w = setting.row_weight
    # what the hypotheses explain, from the start and, for a step of an output (a sensor's bias)
    # the screening found from an onset, from there: a sensor that reads 6 σ off from mid-record
    # left in, an AR model takes the step for colour (ρ near 1) and whitens it to one innovation,
    # and the bias from its onset is not seen. (A change through the dynamics from an onset is not
    # removed: on the Cascaded Tanks that moved the output-error iteration's noise models and its
    # choice, 0.215 → 0.459 V on the validation record.)
    cols = ([info["Q"][:nd]] + [v[:nd] for v in info["columns"].values()]
            + [v[:nd] for v in info.get("onset_columns", {}).values()])
    explain = np.concatenate(cols, axis=1)
    if w is not None:
        explain = explain / w[:, None]
    if extra is not None:
        explain = np.concatenate([explain, extra], axis=1)
    r = data_residual(nominal)
    dts = [r_.dt_s for r_ in recs]
    # the recorded samples (rows of a lost sample or of a slow sensor's skipped rows are zeros)
    present = np.concatenate([np.isfinite(recs[i].observed[c]) for i, c in rows])
    present = None if present.all() else present
    strides = channel_strides(recs)
    models = noise_models(r, rows, n_rows, dts, nominal.objective.sigma, mode, explain, mask, present, strides)
    # a channel whose nominal residual is many times its sensor noise holds model error: an AR
    # model fitted to it would take the mismatch for coloured noise and whiten it away
    used = ~mask if present is None else ~mask & present
    rms = {c: float(np.sqrt(np.mean(np.concatenate([r[starts[b]:starts[b] + m][used[starts[b]:starts[b] + m]]
                                                    for b, m in zip(rows, n_rows) if b[1] == c]) ** 2)))
           for c in models}
    loud = {c for c, v in rms.items() if v > MODEL_ERROR_RMS and models[c].p > 0}
    why = {c: f"nominal residual RMS {rms[c]:.3g} σ > {MODEL_ERROR_RMS:g}: model error, noise model kept white"
           for c in loud}
    beyond = beyond_recorded_range(r, rows, offsets, n_rows, recs, nominal.objective.sigma, used, models)
    for c, share in beyond.items():
        if models[c].p > 0 and c not in loud:
            loud.add(c)
            why[c] = (f"the nominal predicts {100 * share:.2g} % of the samples beyond the recorded range by more "
                      f"than {BEYOND_RANGE_Z:g} σ of the AR noise model, which its noise makes nearly impossible "
                      "(a sensor that clips, a state that cannot go that far): model error, noise model kept white")
    if loud and mode != "white":
        white = noise_models(r, rows, n_rows, dts, nominal.objective.sigma, "white", explain, mask, present, strides)
        models = {c: white[c] if c in loud else m for c, m in models.items()}
    pw = Prewhitener(rows, n_rows, models, mask, present, mode)
    pw.kept_white = {c: rms[c] for c in sorted(loud)} if mode != "white" else {}
    pw.kept_white_why = {c: why[c] for c in pw.kept_white}
    return pw


#: a prediction this many σ of the channel's noise model beyond the recorded range needs noise below
#: −BEYOND_RANGE_Z σ at that sample (or above, below the range): Φ(−3) = 0.13 % of Gaussian samples
BEYOND_RANGE_Z = 3.0
#: level of the binomial test of :func:`beyond_recorded_range`
BEYOND_RANGE_LEVEL = 1e-3


def beyond_recorded_range(r: np.ndarray, rows, starts, n_rows, recs, sigma: dict[str, float], used: np.ndarray,
                          models: dict) -> dict[str, float]:
    """{channel: share of its samples} for the channels that a fit predicts beyond their recorded
    range more often than their noise model allows.

    Every reading y_t lies within [min y, max y]. Where the prediction p_t exceeds max y by more
    than Z m σ (m the noise model's marginal σ in noise units, Z = :data:`BEYOND_RANGE_Z`), then
    p_t − y_t > Z m σ too: the noise at t would be below −Z m σ, which the noise model gives with
    probability Φ(−Z) per sample; the same below min y. More such samples than a binomial test at
    :data:`BEYOND_RANGE_LEVEL` allows (probability 2 Φ(−Z) each) contradict the noise model: the
    prediction is wrong there. An AR model fitted to that residual takes the mismatch for colour
    (a tachometer clipped at 25 rad/s on 9 % of its readings, up to 40 σ: AR(2) with lag-1 0.97,
    and "no significant mismatch").

    ``r`` (n_data,): (prediction − reading)/σ in the row order ``rows`` [(recording, channel)],
    each block at offset ``starts[k]`` with length ``n_rows[k]``; ``used`` (n_data,): the rows that
    are readings and not spikes; ``sigma``: channel -> σ (the readings' units)."""
    from scipy.stats import binom, norm

    pred, read = {}, {}
    for (i, c), a, m in zip(rows, starts, n_rows):
        ok = used[a:a + m]
        y = np.asarray(recs[i].observed[c], float)[ok]
        read.setdefault(c, []).append(y)
        pred.setdefault(c, []).append(y + r[a:a + m][ok] * sigma[c])
    out = {}
    p0 = 2.0 * float(norm.sf(BEYOND_RANGE_Z))
    for c, m in models.items():
        if c not in read:
            continue
        y, p = np.concatenate(read[c]), np.concatenate(pred[c])
        if y.size < 10:
            continue
        z = BEYOND_RANGE_Z * m.marginal_sigma_units() * sigma[c]
        k = int(np.sum((p > y.max() + z) | (p < y.min() - z)))
        if k and float(binom.sf(k - 1, y.size, p0)) < BEYOND_RANGE_LEVEL:
            out[c] = k / y.size
    return out


#: the nominal residual's σ replaces the recording's only below this share of it: both estimates
#: hold the same noise and differ by sampling by a few per cent where the signal is smooth (0.95–1.15
#: on the sweep's channels), and a smaller change of a channel's weight changes nothing else
RESIDUAL_SIGMA_RATIO = 0.9


def residual_sensor_sigma(nominal: HypFit, sig: dict[str, float]) -> dict[str, float]:
    """σ of every channel (boundary units) from second differences of the nominal fit's residual
    on the channel's own grid, where that is below :data:`RESIDUAL_SIGMA_RATIO` times ``sig`` (the
    recordings' own second differences); pooled over the recordings, with the estimator the
    recording's σ used (the median square for a complete channel, the trimmed mean with lost
    samples or a slow sensor).

    The recorded signal's second differences hold its own curvature besides the noise: k² times
    it for a slow sensor recorded every k rows (a quarter car's travel sensor at 1/4 of the rate
    read 0.0044 m for noise of 0.0005 m), and on a fast channel whose signal moves within a few
    samples (the quarter car's body accelerometer read 0.146 m/s² for 0.05). The nominal
    prediction carries the same curvature, so its residual's second differences are the noise
    plus the far smaller curvature of the model error (the vehicle's rule,
    :func:`semidae.core.diagnose.residuals.residual_noise`); where the model error is the
    larger, the recording's σ stays. Stencils spanning a control switch count (the prediction
    has the switch's kink)."""
    out = dict(sig)
    acc: dict[str, list[np.ndarray]] = {}
    complete: dict[str, bool] = {}
    recs = nominal.objective.recordings
    for i, c, e in residual_blocks(nominal):
        x = recs[i].observed[c]
        k = channel_stride(x)
        full = bool(np.all(np.isfinite(x)))
        complete[c] = complete.get(c, True) and full and k == 1
        r = np.where(np.isfinite(x), e * sig[c], np.nan)
        acc.setdefault(c, []).append(second_differences(r, np.zeros(len(r)), k, switch_free=False))
    for c, parts in acc.items():
        d2 = np.concatenate(parts)
        if len(d2) >= 10:
            v = median_sigma(d2) if complete[c] else trimmed_sigma(d2)
            if v < RESIDUAL_SIGMA_RATIO * sig[c]:
                out[c] = float(v)
    return out


def process_noise_of(f: HypFit, fm: FileModel, models: dict, excluded: np.ndarray) -> dict:
    """Does what the diagnosis leaves look like process noise? The vehicle's cross-sensor test
    (:func:`semidae.core.diagnose.process_noise.cross_sensor_test`) on the model file: per state
    equation that may take an unknown term (not an exact one), the outputs' response to a
    disturbance held over each of :data:`process_noise.BINS` pieces of each recording (the per-step
    linearisation of :mod:`semidae.core.diagnose.model_locate` at the fit ``f``), the fit's own
    directions projected out, each channel whitened by its noise model (``models``), outliers and
    missing samples (``excluded``) left out. It needs two channels the equation reaches: with one
    sensor there is no other to estimate the disturbance from, and the entry says so."""
    from semidae.core.diagnose.process_noise import BINS, cross_sensor_test, held_pieces

    exact = set(hy.exact_equations(fm.spec))
    try:
        sc = model_locate.screen_model(f.fm, f.objective, f.theta)
    except Exception as exc:  # noqa: BLE001 — a report entry, the diagnosis goes on without it
        return {"detected": False, "equation": None, "equations": {},
                "verdict": f"not tested: the linearisation failed ({type(exc).__name__}: {exc})"}
    eqs = [x for x in fm.spec.states if x not in exact and x in sc.states]
    sizes = [len(tj["t"]) for tj in sc.traj]
    bins = [min(BINS, m) for m in sizes]

    def columns(e: int) -> np.ndarray:
        j = model_locate.state_index(sc, eqs[e])
        cols = []
        for i in range(len(sizes)):  # one disturbance per recording and piece (independent recordings)
            def basis(k, s, i=i):
                return held_pieces(sizes[i], bins[i]) if k == i else np.zeros((sizes[k], bins[i]))
            cols.append(model_locate.parameter_columns(sc, j, basis))
        return np.concatenate(cols, axis=1)

    nd = f.n_data
    J = f.J[:nd]
    if f.objective.row_weight is not None:
        J = J / f.objective.row_weight[:, None]
    out = cross_sensor_test(eqs, columns, sc.rows, sc.n_rows, data_residual(f), ~np.asarray(excluded, bool), J,
                            models, sc.dt[0] * sizes[0] / bins[0])
    if len({c for _, c in sc.rows}) < 2:
        out["verdict"] = ("not tested: one sensor only — the cross-sensor test estimates a disturbance from the other "
                          "sensors, and there is none")
    return out


#: quantile knots of each located driver in the functions :func:`driver_functions` removes
DRIVER_KNOTS = 10


def driver_functions(located: dict) -> np.ndarray | None:
    """(n_data, q) output columns of an additive error that is a function of a located driver
    (piecewise linear on :data:`DRIVER_KNOTS` quantile bins, :func:`model_locate.rank_drivers`'s
    basis), in each of the (at most two) located equations with its (at most two) drivers,
    linearised at the nominal fit; None without the linearised location.

    The output-error iteration removes them before fitting a noise model to a selected
    correction's residual: a missing function the selection has not (fully) explained is, in
    the located equation, a function of the located drivers, and must not be taken for colour.
    Sensor noise is no function of the states: removing q ≈ 20–40 columns from hundreds of samples
    takes little of it (the noise estimator's bias correction accounts for the projection)."""
    sc = located.get("_screening")
    if sc is None:
        return None
    values = model_locate.driver_values(sc)
    ones = [np.ones(len(tj["t"])) for tj in sc.traj]
    cols = []
    for eq, drivers in list((located.get("drivers_of") or {}).items())[:2]:
        for d in drivers[:2]:
            if d in values and eq in sc.states:
                basis = model_locate._quantile_bins(values[d]["values"], ones, DRIVER_KNOTS, "linear")
                cols.append(model_locate.parameter_columns(sc, model_locate.state_index(sc, eq), basis))
    return np.concatenate(cols, axis=1) if cols else None


def coloured(pw: Prewhitener) -> bool:
    """Whether some channel of ``pw`` has an AR noise model (p ≥ 1)."""
    return any(m.p > 0 for m in pw.models.values())
