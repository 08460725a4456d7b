"""Control sequences for the angle of attack: random steps, doublets, polyharmonic multisines.

This module owns the excitation signals used to simulate and train (docs/vehicle.md "Control and
sampling", "The paper's experiment"). Every generator returns alpha in degrees, one value per CSV
row: ``n_steps + 1`` values, value ``k`` applies over ``[t_k, t_{k+1})`` (zero-order hold) and the
last value repeats the one before it, so a sequence drops straight into a recording's
``alpha_deg`` column beside :func:`signal_times`.

Randomness comes only from ``numpy.random.Generator(PCG64(seed))``: one seed, one sequence,
on every platform.

Choices written down here because the spec is silent:

* ``random_steps``: each hold is drawn uniform in ``[hold_min_s, hold_max_s]`` and rounded to
  whole steps (at least one); the final hold is cut at the end of the sequence.
* ``doublet``: a doublet is ``+a`` for ``pulse_s`` then ``-a`` for ``pulse_s`` about
  ``center_deg`` (so one doublet lasts ``2 pulse_s``); between doublets alpha rests at the centre
  for a random gap uniform in ``[gap_min_s, gap_max_s]`` (the first gap is the random start
  offset); each amplitude is ``amplitude_deg`` times a factor uniform in
  ``[1 - amplitude_jitter, 1]`` with a random sign; the result is clipped to ``[low, high]``.
* ``polyharmonic``: harmonics ``k = 1..n_harmonics`` of the record length ``T = n_steps dt``
  with Schroeder phases ``phi_k = -pi k (k - 1) / K`` (low crest factor, flat amplitude
  spectrum); the seed picks a circular time shift and a sign, which keep the spectrum and the
  crest factor. Sampled at the step times, then scaled so min and max hit ``low`` and ``high``.
  ``n_harmonics`` must stay below Nyquist, ``K < n_steps / 2``.
"""
from __future__ import annotations

import inspect
import math
import numbers
from typing import Any, Callable

import numpy as np

__all__ = [
    "SIGNAL_KINDS",
    "signal_times",
    "random_steps",
    "doublet",
    "polyharmonic",
    "make_signal",
    "signal_options",
]

#: Paper scenario (docs/vehicle.md): t0 = 419 s, h = 0.2 s, alpha in [38, 65] deg.
T0_S = 419.0
DT_S = 0.2
LOW_DEG = 38.0
HIGH_DEG = 65.0
#: Physical range of the angle of attack accepted for bounds, degrees.
ALPHA_LIMIT_DEG = 90.0


def _count(name: str, value: Any, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    if value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _real(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    out = float(value)
    if not math.isfinite(out):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return out


def _positive(name: str, value: Any) -> float:
    out = _real(name, value)
    if out <= 0.0:
        raise ValueError(f"{name} must be > 0, got {value!r}")
    return out


def _bounds(low_deg: Any, high_deg: Any) -> tuple[float, float]:
    low, high = _real("low_deg", low_deg), _real("high_deg", high_deg)
    if not (-ALPHA_LIMIT_DEG <= low < high <= ALPHA_LIMIT_DEG):
        raise ValueError(
            f"need -{ALPHA_LIMIT_DEG:g} <= low_deg < high_deg <= {ALPHA_LIMIT_DEG:g}, "
            f"got low_deg={low_deg!r}, high_deg={high_deg!r}"
        )
    return low, high


def _rng(seed: Any) -> np.random.Generator:
    seed = _count("seed", seed, 0)
    return np.random.Generator(np.random.PCG64(seed))


def _hold_last(values: np.ndarray) -> np.ndarray:
    """Append the last value: (n_steps,) per-step values -> (n_steps + 1,) per-row values."""
    return np.append(values, values[-1])


def signal_times(n_steps: int, t0_s: float = T0_S, dt_s: float = DT_S) -> np.ndarray:
    """Row times ``t0 + k dt``, k = 0..n_steps.

    Returns
    -------
    ndarray, shape (n_steps + 1,)
        Mission time, s.
    """
    n = _count("n_steps", n_steps, 1)
    t0, dt = _real("t0_s", t0_s), _positive("dt_s", dt_s)
    return t0 + dt * np.arange(n + 1, dtype=np.float64)


def random_steps(
    n_steps: int,
    *,
    seed: int,
    low_deg: float = LOW_DEG,
    high_deg: float = HIGH_DEG,
    hold_min_s: float = 1.0,
    hold_max_s: float = 5.0,
    dt_s: float = DT_S,
) -> np.ndarray:
    """Random piecewise-constant alpha: levels uniform in [low, high], holds uniform in [min, max].

    Returns
    -------
    ndarray, shape (n_steps + 1,)
        Angle of attack, degrees; the last value repeats the one before it.
    """
    n = _count("n_steps", n_steps, 1)
    low, high = _bounds(low_deg, high_deg)
    dt = _positive("dt_s", dt_s)
    hmin, hmax = _positive("hold_min_s", hold_min_s), _positive("hold_max_s", hold_max_s)
    if hmin > hmax:
        raise ValueError(f"need hold_min_s <= hold_max_s, got {hold_min_s!r} > {hold_max_s!r}")
    rng = _rng(seed)
    out = np.empty(n, dtype=np.float64)
    k = 0
    while k < n:
        hold = max(1, int(round(rng.uniform(hmin, hmax) / dt)))
        out[k : k + hold] = rng.uniform(low, high)
        k += hold
    return _hold_last(out)


def doublet(
    n_steps: int,
    *,
    seed: int,
    center_deg: float = 51.5,
    amplitude_deg: float = 10.0,
    pulse_s: float = 4.0,
    dt_s: float = DT_S,
    gap_min_s: float = 1.0,
    gap_max_s: float = 5.0,
    amplitude_jitter: float = 0.3,
    low_deg: float = LOW_DEG,
    high_deg: float = HIGH_DEG,
) -> np.ndarray:
    """Repeated doublets about ``center_deg`` with random gaps, amplitudes and signs.

    Returns
    -------
    ndarray, shape (n_steps + 1,)
        Angle of attack, degrees, clipped to [low_deg, high_deg]; last value repeats.
    """
    n = _count("n_steps", n_steps, 1)
    low, high = _bounds(low_deg, high_deg)
    dt = _positive("dt_s", dt_s)
    center = _real("center_deg", center_deg)
    if not low <= center <= high:
        raise ValueError(f"center_deg must lie in [low_deg, high_deg] = [{low:g}, {high:g}], got {center_deg!r}")
    amp = _real("amplitude_deg", amplitude_deg)
    if amp < 0.0:
        raise ValueError(f"amplitude_deg must be >= 0, got {amplitude_deg!r}")
    pulse = max(1, int(round(_positive("pulse_s", pulse_s) / dt)))
    gmin, gmax = _real("gap_min_s", gap_min_s), _real("gap_max_s", gap_max_s)
    if not 0.0 <= gmin <= gmax:
        raise ValueError(f"need 0 <= gap_min_s <= gap_max_s, got {gap_min_s!r}, {gap_max_s!r}")
    jitter = _real("amplitude_jitter", amplitude_jitter)
    if not 0.0 <= jitter <= 1.0:
        raise ValueError(f"amplitude_jitter must lie in [0, 1], got {amplitude_jitter!r}")
    rng = _rng(seed)
    out = np.full(n, center, dtype=np.float64)
    k = 0
    while k < n:
        k += int(round(rng.uniform(gmin, gmax) / dt))
        a = amp * rng.uniform(1.0 - jitter, 1.0) * (1.0 if rng.random() < 0.5 else -1.0)
        out[k : k + pulse] = center + a
        out[k + pulse : k + 2 * pulse] = center - a
        k += 2 * pulse
    return _hold_last(np.clip(out, low, high))


def polyharmonic(
    n_steps: int,
    *,
    seed: int,
    low_deg: float = LOW_DEG,
    high_deg: float = HIGH_DEG,
    n_harmonics: int = 8,
    dt_s: float = DT_S,
) -> np.ndarray:
    """Schroeder-phased multisine over the record, sampled at the step times, scaled into [low, high].

    Returns
    -------
    ndarray, shape (n_steps + 1,)
        Angle of attack, degrees; min and max equal low_deg and high_deg; last value repeats.
    """
    n = _count("n_steps", n_steps, 1)
    low, high = _bounds(low_deg, high_deg)
    dt = _positive("dt_s", dt_s)
    K = _count("n_harmonics", n_harmonics, 1)
    if 2 * K >= n:
        raise ValueError(
            f"n_harmonics must be below n_steps / 2 = {n / 2:g} (Nyquist), got {n_harmonics!r}"
        )
    rng = _rng(seed)
    period = n * dt
    shift = rng.uniform(0.0, period)
    sign = 1.0 if rng.random() < 0.5 else -1.0
    t = dt * np.arange(n, dtype=np.float64) + shift
    k = np.arange(1, K + 1, dtype=np.float64)
    phases = -math.pi * k * (k - 1.0) / K
    u = sign * np.cos(2.0 * math.pi * np.outer(t, k) / period + phases).sum(axis=1)
    span = u.max() - u.min()
    if not span > 0.0:  # cannot happen below Nyquist; guard the division anyway
        raise ValueError("polyharmonic signal is constant at the step times; use more steps")
    scaled = low + (high - low) * (u - u.min()) / span
    return _hold_last(np.clip(scaled, low, high))


_GENERATORS: dict[str, Callable[..., np.ndarray]] = {
    "steps": random_steps,
    "doublet": doublet,
    "polyharmonic": polyharmonic,
}
SIGNAL_KINDS: tuple[str, ...] = tuple(_GENERATORS)


def signal_options(kind: str) -> tuple[str, ...]:
    """Option names accepted by :func:`make_signal` for ``kind``."""
    if kind not in _GENERATORS:
        raise ValueError(f"unknown signal kind {kind!r}; allowed: {', '.join(SIGNAL_KINDS)}")
    params = inspect.signature(_GENERATORS[kind]).parameters
    return tuple(p for p in params if p not in ("n_steps", "seed"))


def make_signal(kind: str, n_steps: int, *, seed: int, **options: Any) -> np.ndarray:
    """Generate a control sequence by name.

    Parameters
    ----------
    kind : {"steps", "doublet", "polyharmonic"}
    n_steps : int
        Number of steps, >= 1.
    seed : int
        Non-negative seed of the PCG64 generator.
    **options
        Keyword options of the generator (see :func:`signal_options`).

    Returns
    -------
    ndarray, shape (n_steps + 1,)
        Angle of attack, degrees.

    Raises
    ------
    ValueError
        Naming the bad kind, option or value and what is allowed.
    """
    allowed = signal_options(kind)
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise ValueError(
            f"unknown option(s) {', '.join(map(repr, unknown))} for signal {kind!r}; "
            f"allowed: {', '.join(allowed)}"
        )
    return _GENERATORS[kind](n_steps, seed=seed, **options)
