"""A state that cannot rise above a level: a tank that overflows at its rim, an end stop, a
body that boils — the hypothesis ``state_limit_high:x`` of the model-file diagnosis.

The edit adds to the located state's equation a drain of whatever exceeds a fitted level::

    x' = f(...) - max(x - x_limit, 0) / dt

(``dt`` the file's sample time: the excess is drained with a time constant of one sample, a
hard limit as the recordings see it). At a level above every value the fit visits the term is
zero and the edited model *is* the nominal one, but it has no gradient there either, so the
level is not found by a score test: like a declared alternative or a sensor saturation it is
fitted through the dynamics, starting at the :data:`START_QUANTILE` of the values the nominal
fit visits (there the drain acts on the highest tenth and LM has a gradient in both directions),
bounded to the visited range (a level beyond it is not identified). Only the equations the
localisation ranks first get one (``located.equations``): the error of a missing limit is in
that equation, when the state is high.

Why: the Cascaded Tanks' lower tank runs full while its sensor reads its saturated 10 V; the
nominal fit's hidden level rises about 2 V above it and the record after each saturated spell
starts from too high a level. The sensor's clip (an output equation) cannot say that; a bound on
the state can.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from semidae.core.diagnose import hypotheses as hy
from semidae.core.models import model_edit as me

#: the quantile of the state's visited values (along the nominal fit) where the level starts
START_QUANTILE = 0.9
#: the hypothesis kind (the id's prefix)
KIND = "state_limit_high"


def visited(f) -> dict[str, np.ndarray]:
    """{state: the values (file units) it takes along the fit ``f``'s trajectories, all
    recordings concatenated (1-D)}, from one prediction."""
    f.use()
    f.objective.predict(f.theta)
    m = f.fm.model
    return {v.name: np.concatenate([tr.y[..., k].ravel() * v.scale for _, tr in f.objective.last_trajectories])
            for k, v in enumerate(m.variables[0])}


def state_limit(spec, state: str, values: np.ndarray, dt_s: float) -> hy.Hypothesis:
    """``state_limit_high:x``: x cannot rise above a fitted level (``values``: the state's visited
    values along the nominal fit, file units; the level starts at their :data:`START_QUANTILE`,
    bounded to their range)."""
    st = spec.states[state]
    lo, hi = float(np.min(values)), float(np.max(values))
    start = float(np.quantile(values, START_QUANTILE))
    p = hy._fresh(spec, f"{state}_limit")  # noqa: SLF001 — the library's own fresh-name rule
    rate = 1.0 / float(dt_s)

    def edit(s, onset):  # noqa: ARG001 — a function of the state, no onset
        s = me.add_parameter(s, p, start, st.unit, f"level above which {state} ({st.description or 'state'}) "
                                                    f"cannot rise", (lo, hi))
        return me.add_term(s, state, f"-{rate!r}*max({state} - {p}, 0)")

    return hy.Hypothesis(f"{KIND}:{state}", KIND, state,
                         f"{state} ({st.description or 'state'}) cannot rise above a level: whatever exceeds it "
                         f"drains within one sample time (a rim, an end stop; {st.unit})",
                         (hy.Param(p, start, st.unit, (lo, hi)),), edit)


def state_limits(spec, nominal, equations: Sequence[str], dt_s: float, exclude: Sequence[str] = ()) -> list:
    """The ``state_limit_high`` hypotheses of the located ``equations`` (states only; none when
    the kind or the id is excluded, or the state does not vary along the fit)."""
    if KIND in exclude:
        return []
    out = []
    wanted = [x for x in equations if x in spec.states and f"{KIND}:{x}" not in exclude]
    along = visited(nominal) if wanted else {}
    for x in wanted:
        vals = along[x]
        if np.ptp(vals) <= 0:
            continue
        out.append(state_limit(spec, x, vals, dt_s))
    return out
