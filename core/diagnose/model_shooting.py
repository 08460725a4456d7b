"""A changed constant found by multiple shooting, for the model-file diagnosis.

A free-run (single-shooting) fit of a constant from its nominal value follows the χ² surface of the
whole simulated record. Where the constant moves the system across a bifurcation or sets a phase
(a reactor that ignites at one cooling and not at another, an oscillation whose frequency it
sets), that surface has narrow valleys: the right value's valley can be narrower than the coarse
profile's grid (:func:`semidae.core.diagnose.model_fit.constant_profile`) and Levenberg–Marquardt
from the nominal value ends elsewhere. Multiple shooting (Bock 1981; Bock & Plitt 1984; for system
identification e.g. Peifer & Timmer, *IET Syst. Biol.* 1 (2007) 78–88) cuts each recording into
segments, each started from a state of its own that the fit estimates with the constant. A segment
is too short for a wrong constant to drift far, so the surface is close to quadratic over a much
wider range, and the states the segments need tell the fit where the trajectory must go.

Here the segments are not coupled by continuity constraints: the relaxed problem only gives a
*starting point*. The constant it finds is then fitted by the ordinary free run of the whole record
(:func:`semidae.core.diagnose.model_fit.fit_terms`), and the diagnosis keeps whichever of the
fits has the lower BIC, so the evidence stays that of a free-run fit on the same data.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from semidae.core.diagnose.hypotheses import Hypothesis
from semidae.core.diagnose.model_fit import HypFit, Setting, Term, _Start, fit_terms, objective_for, start_theta
from semidae.core.learning.train import Infeasible, Recorded, levenberg_marquardt
from semidae.core.models.model_file import unit_scale
from semidae.core.numerics.dae import SemidaeError

#: segments per recording, and the fewest samples a segment has (fewer segments on a short record)
SEGMENTS = 8
MIN_SEGMENT = 20


def segments(rec: Recorded, n: int = SEGMENTS, min_len: int = MIN_SEGMENT) -> list[tuple[int, Recorded]]:
    """(first row, segment) of ``rec`` cut into at most ``n`` consecutive pieces of ≥ ``min_len``
    steps each; a piece ends on the row the next one starts on."""
    N = rec.n_steps
    m = max(1, min(n, N // min_len))
    edges = np.linspace(0, N, m + 1).round().astype(int)
    out = []
    for k, (a, b) in enumerate(zip(edges[:-1], edges[1:])):
        seg = replace(rec.rows(a, b), name=f"{rec.name}#{k}")
        out.append((int(a), seg))
    return out


def _start_states(setting: Setting, start: HypFit) -> dict[int, np.ndarray]:
    """Recording index -> (N+1, n) SI states of ``start``'s free run (one simulation, cached on
    ``setting``: every hypothesis' segments start from the same run, a hypothesis at its
    neutral values reproducing the nominal model)."""
    if setting.shooting_starts is None:
        _, fm, full = objective_for(setting, [])
        full.predict(start_theta(full, fm, [], start))
        setting.shooting_starts = {i: tr.y[b] for idx, tr in full.last_trajectories for b, i in enumerate(idx)}
    return setting.shooting_starts


def shooting_fit(setting: Setting, hyp: Hypothesis | None, start: HypFit,
                 max_iterations: int = 8) -> tuple[float, dict] | None:
    """(χ², parameter values) of a multiple-shooting fit of nominal + ``hyp`` (None: the nominal
    alone) on the estimation records: segments of :func:`segments`, every state of each segment
    started where ``start``'s free run is at that row (:func:`_start_states`) and fitted (no prior), the model's parameters
    (``hyp``'s and the calibrated constants) shared. None when the segments cannot be simulated.
    Cached on ``setting`` by hypothesis id."""
    key = "" if hyp is None else hyp.id
    if key in setting.shooting:
        return setting.shooting[key]
    terms = [] if hyp is None else [Term(hyp)]
    out = None
    try:
        states = _start_states(setting, start)
        pieces = [(i, a, seg) for i, rec in enumerate(setting.recs) for a, seg in segments(rec)]
        _, fm_s, obj = objective_for(setting, terms, [seg for _, _, seg in pieces])
        obj = replace(obj, initial_states=tuple(range(len(fm_s.model.variables[0]))), initial_prior_sigma={})
        th = start_theta(obj, fm_s, terms, start)
        n_x = len(obj.initial_states)
        for k, (i, a, _) in enumerate(pieces):
            th[obj.n_model + k * n_x: obj.n_model + (k + 1) * n_x] = states[i][a]
        lm = levenberg_marquardt(obj, th, max_iterations=max_iterations, ftol=1e-7)
        if lm.status != "infeasible_start":  # χ² = 2 × LM's ½‖r‖² at its θ
            out = (2.0 * lm.cost, dict(zip(obj.parameter_names()[: obj.n_model], lm.theta[: obj.n_model])))
    except (SemidaeError, ValueError, TypeError, FloatingPointError, np.linalg.LinAlgError, Infeasible):
        out = None
    setting.shooting[key] = out
    return out


def shooting_gain(setting: Setting, hyp: Hypothesis, nominal: HypFit) -> float:
    """χ² reduction a changed constant achieves when every segment's state is free (0 when a
    shooting fit fails): a ranking of constant changes that a drifting phase or a bifurcation
    does not hide, where the score test and a short free-run fit from the nominal value see only
    their neighbourhood (the right value's valley can lie beyond it)."""
    base, with_hyp = shooting_fit(setting, None, nominal), shooting_fit(setting, hyp, nominal)
    if base is None or with_hyp is None:
        return 0.0
    return max(base[0] - with_hyp[0], 0.0)


def fit_constant_shooting(setting: Setting, hyp: Hypothesis, nominal: HypFit) -> HypFit | None:
    """``hyp`` (a changed constant) fitted by the free run from the value multiple shooting finds
    (:func:`shooting_fit`); None when shooting fails or returns the nominal value."""
    found = shooting_fit(setting, hyp, nominal)
    if found is None:
        return None
    p = hyp.params[0]
    old = nominal.named().get(p.name, p.neutral / unit_scale(p.unit))
    if p.name not in found[1] or np.isclose(found[1][p.name], old, rtol=1e-6, atol=0.0):
        return None
    return fit_terms(setting, [Term(hyp)], _Start({**nominal.named(), **found[1]}))
