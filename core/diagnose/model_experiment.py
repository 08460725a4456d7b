"""A separating experiment for two explanations a model-file diagnosis cannot tell apart.

When two fitted hypotheses explain the records about equally well (ΔBIC within the ambiguity
margin), the records do not excite the difference between them. Both fitted models are run on a
few other control programs of the records' length and step, each from the initial state fitted
on the first estimation record, and the program and recorded channel on which their predictions
differ most (RMS in noise units, after removing the difference at the start) is proposed.
Programs (each control at once, SI, inside its declared range shrunk by 10 % at each end): random
steps held a tenth of the record, held low, held high, a slow ramp from low to high, and a
doublet about the recorded mean at twice the recorded spread. The vehicle's engine does the same
over α programs (:func:`semidae.core.diagnose.select.separating_experiment`).
"""

from __future__ import annotations

from typing import Callable, Mapping

import numpy as np

from semidae.core.learning.train import Recorded

#: below this RMS difference (noise units) no program separates the two explanations
SEPARATES = 1.0


def control_programs(rec: Recorded, controls) -> dict[str, np.ndarray]:
    """Candidate control programs, name -> (N+1, n_u) SI, on the grid of ``rec``.

    ``controls``: the model's control variables (``.low``, ``.high`` SI bounds)."""
    n = rec.n_steps + 1
    u_rec = np.asarray(rec.u, dtype=float)
    lo = np.array([v.low for v in controls], dtype=float)
    hi = np.array([v.high for v in controls], dtype=float)
    finite = np.isfinite(lo) & np.isfinite(hi)
    # a control without a declared range keeps to what was recorded
    lo = np.where(finite, lo, u_rec.min(0))
    hi = np.where(finite, hi, u_rec.max(0))
    a, b = lo + 0.1 * (hi - lo), hi - 0.1 * (hi - lo)
    hold = max(1, n // 10)
    rng = np.random.default_rng(0)
    levels = rng.uniform(a, b, (n // hold + 2, len(lo)))
    mean, spread = u_rec.mean(0), u_rec.std(0)
    doublet = np.where((np.arange(n) // max(1, n // 4)) % 2 == 0, 1.0, -1.0)[:, None]
    return {
        "random steps": np.repeat(levels, hold, axis=0)[:n],
        "held low": np.broadcast_to(a, (n, len(lo))).copy(),
        "held high": np.broadcast_to(b, (n, len(lo))).copy(),
        "a slow ramp from low to high": a + (b - a) * np.linspace(0.0, 1.0, n)[:, None],
        "a doublet about the recorded mean": np.clip(mean + 2.0 * spread * doublet, lo, hi),
    }


def separating_experiment(a, b, rec: Recorded, controls, sigma: Mapping[str, float],
                          predict: Callable) -> dict:
    """The control program that separates fits ``a`` and ``b`` most.

    ``predict(fit, recorded) -> {channel: (N+1,) prediction}`` (NaN where the model cannot be
    simulated) runs a fit free on a recording's controls from its fitted initial state;
    ``rec`` gives the grid and the recorded channels; ``sigma`` the channels' noise σ.
    Returns {"text", "best": {"program", "channel", "rms_noise_units"}, "top": [...]}."""
    table = []
    for name, u in control_programs(rec, controls).items():
        trial = Recorded(f"experiment: {name}", rec.t0_s, rec.dt_s, None,
                         {c: np.zeros(len(u)) for c in rec.observed}, u)
        pa, pb = predict(a, trial), predict(b, trial)
        for c in rec.observed:
            d = np.asarray(pa[c], dtype=float) - np.asarray(pb[c], dtype=float)
            if not np.all(np.isfinite(d)):
                continue
            table.append((float(np.sqrt(np.mean((d - d[0]) ** 2)) / sigma[c]), name, c))
    if not table:
        return {"text": "the two explanations cannot both be simulated on other control programs; a record that "
                        "excites their difference is needed"}
    table.sort(reverse=True)
    v, name, c = table[0]
    if v < SEPARATES:
        text = (f"no control program tried separates them (at most {v:.2g} σ RMS, {name}, {c}): they are "
                "confounded for these sensors; another measurement is needed")
    else:
        text = (f"record {c} while the controls follow {name}: the two fitted models then differ by "
                f"{v:.2g} σ RMS (after removing the difference at the start)")
    return {"text": text, "best": {"program": name, "channel": c, "rms_noise_units": v},
            "top": [{"program": n, "channel": ch, "rms_noise_units": x} for x, n, ch in table[:5]]}
