"""Spikes in the recordings of a diagnosis: found by a local score, down-weighted by a Huber loss.

The score and the weights are :mod:`semidae.core.learning.robust`'s (the same as training with
``--robust huber``): z_t is the residual's deviation from the median of its neighbours (the
adjacent present samples when some are missing) over a robust scale, w_t = min(1, k / |z_t|),
k = HUBER_K = 2.0. Here the residual is that of the nominal fit; the square roots of the weights
multiply the data rows of every hypothesis' residual (weights frozen at the nominal fit, so χ² and
BIC of the hypotheses compare). Samples with |z_t| > OUTLIER_Z = 4.5 (Gaussian noise: ~7e-6 of the
samples) are *outliers*: listed in the report with their size in σ, and left out of the mismatch
tests (:mod:`semidae.core.diagnose.detect`), so a spike can neither raise an alarm nor be named as
physics.
"""

from __future__ import annotations

import numpy as np

from semidae.core.learning.robust import (HUBER_K, OUTLIER_Z, ROBUST, SWITCH_ROWS, huber_weight, outlier_entry,
                                          spike_scores)

__all__ = ["HUBER_K", "OUTLIER_Z", "ROBUST", "SWITCH_ROWS", "spike_scores", "find_outliers"]


def find_outliers(residual: np.ndarray, rows, n_rows, recs, names=None) -> tuple[np.ndarray, np.ndarray, list[dict]]:
    """Huber √weights (K,), outlier mask (K,) and the list for the report, over stacked blocks
    (one per (recording, channel), on the time grid; missing samples are neither scored nor listed).
    ``recs``: the vehicle's recordings (control α) or a model file's (controls ``u``)."""
    K = len(residual)
    sw = np.ones(K)
    mask = np.zeros(K, bool)
    listed = []
    s = 0
    for (i, c), m in zip(rows, n_rows):
        rec = recs[i]
        present = rec.present(c) if hasattr(rec, "present") else None
        z, dev = spike_scores(residual[s:s + m], rec.alpha_rad if rec.alpha_rad is not None else rec.u, present)
        w = huber_weight(z)
        sw[s:s + m] = np.sqrt(w)
        big = np.abs(z) > OUTLIER_Z
        mask[s:s + m] = big
        for k in np.where(big)[0]:
            listed.append(outlier_entry(rec.name, rec.t0_s, rec.dt_s, k, c, z[k], dev[k]))
        s += m
    return sw, mask, listed
