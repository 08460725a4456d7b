"""Neural correction when the library does not explain the mismatch.

The located equation (largest gain of the equation × time map) gets an additive correction
δf = MLP(drivers) (a ``correction_<state>`` slot of :mod:`semidae.core.models.reentry`), with the
located drivers as inputs (at most two), trained through the dynamics with RTRL + LM from a zero
output layer, and kept when it lowers the BIC. It is described by its inputs, size and shape
(its values over each input's range, the others at their mean).
"""

from __future__ import annotations

import numpy as np

from semidae.core.diagnose.effects import Candidate, _zero_mlp
from semidae.core.diagnose.residuals import FitResult, Term
from semidae.core.diagnose.select import Explained, fit_terms
from semidae.core.models.reentry import INPUT_RANGES

_UNITS = {"H": "m/s", "xi": "rad/s", "lambda": "rad/s", "V": "m/s^2", "gamma": "rad/s", "A": "rad/s"}


def neural_candidate(state: str, inputs: list[str], lows, highs, scale: float, hidden: int = 5) -> Candidate:
    slot = f"correction_{state}"
    mlp = _zero_mlp(len(inputs), hidden, lows, highs, scale, seed=7)
    n = (len(inputs) + 2) * hidden + 1
    return Candidate("neural_correction", f"{state}({','.join(inputs)})",
                     f"unexplained additive term in d{state}/dt learned by a {len(inputs)}–{hidden}–1 tanh network "
                     f"of {', '.join(inputs)}",
                     corrections=((state, tuple(inputs)),), modules={slot: {"kind": "mlp", "mlp": mlp}},
                     fit_modules=(slot,), onset_ok=False, extra={"n_module_params": {slot: n}})


def neural_fallback(nominal_fit: FitResult, best: Explained | None, sc, eqmap: dict, drivers: list[dict],
                    budget_s: float = 20.0) -> dict | None:
    """Fit a neural correction on the located equation; return {"explained", "report"} or None."""
    from semidae.core.diagnose.locate import EQUATIONS, driver_features

    order = np.argsort(eqmap["gain"])[::-1]
    state = EQUATIONS[int(order[0])]
    if state in ("xi", "lambda"):  # kinematic equations: a correction there is not physical; next best
        state = next(EQUATIONS[int(k)] for k in order if EQUATIONS[int(k)] not in ("xi", "lambda"))
    # q = ρV²/2 is not available as a correction input (ρ is itself a slot): use H and V for it
    ins: list[str] = []
    for d in drivers:
        for x in (("H", "V") if d["driver"] == "q" else (d["driver"],)):
            if x not in ins and len(ins) < 2 and d["gain"] > 0:
                ins.append(x)
    ins = ins or ["tau"]
    lows, highs = [], []
    for d in ins:
        x = np.concatenate([driver_features(sc, i, d) for i in range(len(sc.traj))])
        lo, hi = float(x.min()), float(x.max())
        if hi - lo < 1e-9 * max(1.0, abs(hi)):
            lo, hi = INPUT_RANGES[d]
        lows.append(lo)
        highs.append(hi)
    est = np.abs(np.asarray(eqmap["estimate_si"][EQUATIONS.index(state)]))
    scale = float(max(est.max(), 1e-8))
    cand = neural_candidate(state, ins, lows, highs, scale)
    terms = (best.terms if best is not None else []) + [Term(cand)]
    ex = fit_terms(nominal_fit, terms, prev=best, max_iterations=10)
    if ex is None:
        return None
    ref = best.fit if best is not None else nominal_fit
    gain_bic = ref.bic - ex.fit.bic
    mod = ex.fit.objective.model.modules[f"correction_{state}"]
    shape = {}
    mid = np.array([(a + b) / 2 for a, b in zip(lows, highs)])
    for j, d in enumerate(ins):
        grid = np.linspace(lows[j], highs[j], 9)
        X = np.tile(mid, (9, 1))
        X[:, j] = grid
        shape[d] = {"x": grid.tolist(), "correction": mod.value(X).tolist()}
    report = {"equation": state, "inputs": ins, "size": f"{len(ins)}–5–1 tanh, {mod.n_params} weights",
              "unit": _UNITS[state], "shape": shape, "delta_bic": float(gain_bic), "kept": bool(gain_bic > 6.0),
              "description": (f"additive correction to d{state}/dt as a function of {', '.join(ins)}; "
                              f"range {min(min(v['correction']) for v in shape.values()):.3g} to "
                              f"{max(max(v['correction']) for v in shape.values()):.3g} {_UNITS[state]}")}
    return {"explained": ex if gain_bic > 6.0 else None, "report": report}
