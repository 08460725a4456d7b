"""Sensor corruptions for the benchmarks: AR(1) coloured noise and spikes on a noise-free truth.

:func:`corrupt` turns noise-free columns (``truth``, from :func:`semidae.core.data.synth.synthesize`
with its noise) into a recording whose channels carry stationary AR(1) noise with marginal σ
(``sigma``, boundary units) and lag-1 correlation ``rho``, and a fraction ``spike_fraction`` of
samples replaced by ± ``spike_sigma`` σ spikes (random sign, random rows, per channel).
"""

from __future__ import annotations

import numpy as np

from semidae.core.data.recordings import Recording


def ar1_noise(n: int, rho: float, rng: np.random.Generator) -> np.ndarray:
    """(n,) stationary AR(1) series with unit marginal variance."""
    e = rng.standard_normal(n) * np.sqrt(1 - rho**2)
    x = np.empty(n)
    x[0] = rng.standard_normal()
    for k in range(1, n):
        x[k] = rho * x[k - 1] + e[k]
    return x


def corrupt(truth: dict, channels, sigma: dict, seed: int, rho: float = 0.0, spike_fraction: float = 0.0,
            spike_sigma: float = 20.0, name: str = "rec") -> tuple[Recording, list[tuple[str, int]]]:
    """(recording, [(channel, row) of every spike])."""
    rng = np.random.default_rng(seed)
    t = np.asarray(truth["t"], float)
    n = len(t)
    cols = {"alpha_deg": np.asarray(truth["alpha_deg"], float)}
    spikes = []
    for c in channels:
        x = np.asarray(truth[c], float) + sigma[c] * ar1_noise(n, rho, rng)
        if spike_fraction > 0:
            k = rng.choice(n, size=int(round(spike_fraction * n)), replace=False)
            x[k] += rng.choice([-1.0, 1.0], size=len(k)) * spike_sigma * sigma[c]
            spikes += [(c, int(j)) for j in k]
        cols[c] = x
    return Recording(t, cols, name=name), spikes
