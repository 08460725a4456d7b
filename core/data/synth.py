"""Concealed-effect generator: recordings from a truth model that differs from the nominal one.

An *effect* is written ``ID[=PARAMS][@onset_s=T]``; PARAMS is a comma-separated list of
``key:value`` items (``key=value`` is accepted too) or bare words. The truth model is the
nominal description with every effect applied; effects with an onset switch on ``T`` seconds
after the first sample (the flight is simulated in segments and the model's modules/constants
are switched at the onset sample; β is re-solved there, as after a control switch).

Effects (ids as in the diagnosis library, :mod:`semidae.core.diagnose.effects`):

===================  =======================================================================
lift_coefficient     ``scale:k`` (C_L × k), ``failure`` (+ τ sin(80 α), ``tau:`` default 0.0128),
                     ``offset:c`` (C_L + c); onset allowed
drag_coefficient     ``scale:k`` (C_D × k), ``offset:c`` (C_D + c); onset allowed
atmosphere_density   ``scale_height:Hs`` (m), ``rho0:ρ0`` (kg/m³), ``scale:k`` (ρ × k)
gravity_j2           J2 oblateness in the truth (``J2:value``, default 1.08263e-3)
earth_rotation       nominal without rotation: truth has it; else ``scale:k`` (Ω × k) or ``off``
actuator_lag         α flown lags the command: ``time_constant_s:T`` (default 0.5)
sensor_bias          ``CHANNEL:value`` in the channel's unit (e.g. ``A_deg:0.01``); onset allowed
aero_force_scale     ``scale:k`` or a bare number (reference area × k: lift and drag together)
===================  =======================================================================

Noise: Gaussian with docs/vehicle.md's 1 σ times ``noise`` on every kept channel (α is the command,
kept exact). ``alpha`` is a seeded random-steps signal (docs/vehicle.md's training signal).

Lost and slow samples (telemetry as it comes): ``drop_fraction`` f empties round(f·N) cells of each
kept channel at rows drawn at random (seed + 20011), and ``slow`` {channel: k} keeps a channel only
on every k-th row (rows 0, k, 2k, …: a sensor at 1/k of the rate). Missing cells are NaN in the
:class:`Recording` and empty in the CSV (docs/recordings.md); α is never dropped.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from semidae.core.numerics.dae import DEG
from semidae.core.models.description import ModelDescription, build_model, default_description, describe_model
from semidae.core.modules.laws import ExpressionLaw, LAWS
from semidae.core.data.recordings import OUTPUT_ORDER, Recording, write_recording
from semidae.core.data.signals import make_signal, signal_times
from semidae.core.flayer.simulate import simulate
from semidae.core.models.reentry import SENSOR_SIGMA as DEFAULT_SIGMA

EFFECT_IDS = ("lift_coefficient", "drag_coefficient", "atmosphere_density", "gravity_j2", "earth_rotation",
              "actuator_lag", "sensor_bias", "aero_force_scale")
ONSET_ALLOWED = ("lift_coefficient", "drag_coefficient", "aero_force_scale", "sensor_bias")
CHANNELS = ("H_m", "xi_deg", "lambda_deg", "V_mps", "gamma_deg", "A_deg", "beta_deg")


class EffectError(ValueError):
    """A malformed effect specification; the message names the effect and what is allowed."""


@dataclass(frozen=True)
class Effect:
    """One concealed effect: id, parameters (numbers) and flags (bare words), optional onset (s from start)."""

    id: str
    params: dict = field(default_factory=dict)
    flags: tuple[str, ...] = ()
    onset_s: float | None = None

    def text(self) -> str:
        items = list(self.flags) + [f"{k}:{v:g}" for k, v in self.params.items()]
        s = self.id + ("=" + ",".join(items) if items else "")
        return s + (f"@onset_s={self.onset_s:g}" if self.onset_s is not None else "")


_KNOWN = {
    "lift_coefficient": ({"scale", "tau", "offset"}, {"failure"}),
    "drag_coefficient": ({"scale", "offset"}, set()),
    "atmosphere_density": ({"scale_height", "rho0", "scale"}, set()),
    "gravity_j2": ({"J2"}, set()),
    "earth_rotation": ({"scale", "rate_radps"}, {"off"}),
    "actuator_lag": ({"time_constant_s"}, set()),
    "sensor_bias": (set(CHANNELS), set()),
    "aero_force_scale": ({"scale"}, set()),
}


def parse_effect(text: str) -> Effect:
    """Parse ``ID[=PARAMS][@onset_s=T]`` (see the module docstring); raises :class:`EffectError`."""
    s = str(text).strip()
    onset = None
    if "@" in s:
        s, _, tail = s.partition("@")
        key, sep, val = tail.partition("=")
        if key.strip() != "onset_s" or not sep:
            raise EffectError(f"effect {text!r}: after '@' expected onset_s=SECONDS, got {tail!r}")
        try:
            onset = float(val)
        except ValueError:
            raise EffectError(f"effect {text!r}: onset_s must be a number, got {val!r}") from None
        if not (np.isfinite(onset) and onset > 0):
            raise EffectError(f"effect {text!r}: onset_s must be positive (seconds after the first sample)")
    eid, _, rest = s.partition("=")
    eid = eid.strip()
    if eid not in EFFECT_IDS:
        raise EffectError(f"effect {text!r}: unknown id {eid!r}; allowed: {', '.join(EFFECT_IDS)}")
    if onset is not None and eid not in ONSET_ALLOWED:
        raise EffectError(f"effect {text!r}: an onset is allowed only for {', '.join(ONSET_ALLOWED)}")
    keys, words = _KNOWN[eid]
    params: dict[str, float] = {}
    flags: list[str] = []
    for item in [i.strip() for i in rest.split(",") if i.strip()]:
        if ":" in item or "=" in item:
            k, _, v = item.replace("=", ":", 1).partition(":")
            k = k.strip()
            if k not in keys:
                raise EffectError(f"effect {text!r}: unknown parameter {k!r}; allowed: {sorted(keys) or 'none'}")
            try:
                params[k] = float(v)
            except ValueError:
                raise EffectError(f"effect {text!r}: parameter {k} must be a number, got {v!r}") from None
            if not np.isfinite(params[k]):
                raise EffectError(f"effect {text!r}: parameter {k} must be finite")
        else:
            try:
                x = float(item)
            except ValueError:
                x = None
            if x is not None and "scale" in keys:
                params["scale"] = x
            elif item in words:
                flags.append(item)
            else:
                raise EffectError(f"effect {text!r}: unknown word {item!r}; allowed: {sorted(words) or 'none'}"
                                  f" or parameters {sorted(keys)}")
    for k in ("scale", "scale_height", "rho0", "time_constant_s"):
        if k in params and params[k] <= 0:
            raise EffectError(f"effect {text!r}: {k} must be positive")
    if eid == "sensor_bias" and not params:
        raise EffectError(f"effect {text!r}: name a channel and value, e.g. sensor_bias=A_deg:0.01")
    if eid in ("lift_coefficient", "drag_coefficient", "aero_force_scale") and not params and not flags:
        raise EffectError(f"effect {text!r}: give scale:K" + (" or failure" if eid == "lift_coefficient" else ""))
    if eid == "atmosphere_density" and not params:
        raise EffectError(f"effect {text!r}: give scale_height:M, rho0:KGM3 or scale:K")
    return Effect(eid, params, tuple(flags), onset)


def apply_effects(desc: ModelDescription, effects: Sequence[Effect]) -> tuple[dict, dict]:
    """Truth description (dict) with ``effects`` applied, and the observation offsets they add."""
    d = copy.deepcopy(desc.model_dump(mode="json"))
    offsets: dict[str, float] = {}
    for e in effects:
        p = e.params
        if e.id == "lift_coefficient":
            mod = d["modules"]["lift_coefficient"]
            if mod.get("kind") != "law" or mod.get("law") not in ("lift_nominal", "lift_failure"):
                raise EffectError("lift_coefficient: the nominal lift slot must hold the lift_nominal law")
            cl0 = mod["params"].get("C_L0", LAWS["lift_nominal"].params[0][1]) * p.get("scale", 1.0)
            tau = p.get("tau", 0.0128) if "failure" in e.flags else mod["params"].get("tau", 0.0)
            newp = {"C_L0": cl0, "tau": tau, "frequency": mod["params"].get("frequency", 80.0)}
            if "offset" in p:
                raise EffectError("lift_coefficient: offset is not representable by the laws; use scale or failure")
            d["modules"]["lift_coefficient"] = {"kind": "law", "law": "lift_failure", "params": newp}
        elif e.id == "drag_coefficient":
            mod = d["modules"]["drag_coefficient"]
            if mod.get("kind") != "law" or mod.get("law") != "drag_nominal":
                raise EffectError("drag_coefficient: the nominal drag slot must hold the drag_nominal law")
            k = p.get("scale", 1.0)
            mod["params"] = {"C_D0": mod["params"]["C_D0"] * k + p.get("offset", 0.0), "k_D": mod["params"]["k_D"] * k}
        elif e.id == "atmosphere_density":
            mod = d["modules"]["atmosphere_density"]
            if mod.get("kind") != "law" or mod.get("law") != "density_exponential":
                raise EffectError("atmosphere_density: the nominal slot must hold density_exponential")
            mod["params"]["rho0"] = p.get("rho0", mod["params"]["rho0"]) * p.get("scale", 1.0)
            mod["params"]["scale_height"] = p.get("scale_height", mod["params"]["scale_height"])
        elif e.id == "gravity_j2":
            d["physics"]["gravity"] = "j2"
            d["constants"]["J2"] = p.get("J2", 1.08263e-3)
        elif e.id == "earth_rotation":
            if "off" in e.flags:
                d["physics"]["earth_rotation"] = False
            elif not d["physics"]["earth_rotation"]:
                d["physics"]["earth_rotation"] = True
                d["constants"]["earth_rotation_rate_radps"] = p.get("rate_radps", 7.29211585e-5) * p.get("scale", 1.0)
            elif p:
                d["constants"]["earth_rotation_rate_radps"] = p.get(
                    "rate_radps", d["constants"]["earth_rotation_rate_radps"]) * p.get("scale", 1.0)
            else:
                raise EffectError("earth_rotation: the nominal model already has rotation; give scale:K, "
                                  "rate_radps:W or off")
        elif e.id == "actuator_lag":
            d["physics"]["actuator_lag"] = True
            d["constants"]["actuator_time_constant_s"] = p.get("time_constant_s", 0.5)
        elif e.id == "sensor_bias":
            for ch, v in p.items():
                offsets[ch] = offsets.get(ch, 0.0) + v
        elif e.id == "aero_force_scale":
            d["constants"]["reference_area_m2"] *= p.get("scale", 1.0)
    return d, offsets


def _simulate_truth(desc: ModelDescription, effects: Sequence[Effect], alpha_deg: np.ndarray,
                    t0_s: float, dt_s: float) -> dict[str, np.ndarray]:
    """Noise-free truth columns; onset effects switch on at their sample (segments)."""
    from semidae.core.models.description import parse_description

    onsets = sorted({round(e.onset_s / dt_s) for e in effects if e.onset_s is not None})
    n = len(alpha_deg) - 1
    onsets = [k for k in onsets if 0 < k < n]
    bounds = [0] + onsets + [n]
    cols: dict[str, np.ndarray] = {}
    y = None
    for j in range(len(bounds) - 1):
        k0, k1 = bounds[j], bounds[j + 1]
        active = [e for e in effects if e.onset_s is None or round(e.onset_s / dt_s) <= k0]
        d, offs = apply_effects(desc, active)
        model, setup = build_model(parse_description(d))
        y0 = setup.y0 if y is None else y
        if y is not None and len(y0) < model.n_y:
            y0 = np.concatenate([y0, [np.nan] * (model.n_y - len(y0))])
        tr = simulate(model, alpha_deg[k0:k1 + 1, None] * DEG, y0, t0=t0_s + k0 * dt_s, h=dt_s,
                      stages=setup.stages, form=setup.form)
        seg = tr.columns(0)
        y = tr.y[0, -1]
        for c in OUTPUT_ORDER:
            if c == "t" or c not in seg:
                continue
            vals = seg[c] + offs.get(c, 0.0)
            prev = cols.get(c)
            # the onset sample belongs to the new segment (β re-solved with the new physics)
            cols[c] = vals if prev is None else np.concatenate([prev[:-1], vals])
    return cols


def synthesize(
    effects: Sequence[str | Effect] = (),
    seed: int = 1,
    noise: float = 1.0,
    channels: Sequence[str] | None = None,
    steps: int = 400,
    *,
    description: ModelDescription | dict | None = None,
    dt_s: float | None = None,
    alpha_deg: np.ndarray | None = None,
    drop_fraction: float = 0.0,
    slow: dict[str, int] | None = None,
) -> tuple[Recording, dict[str, np.ndarray], dict]:
    """A noisy recording of the truth model (nominal + effects).

    Parameters
    ----------
    effects : effect strings (``ID[=PARAMS][@onset_s=T]``) or :class:`Effect`
    seed : int
        Seeds the α signal (random steps) and, offset by 10007, the noise.
    noise : float
        Multiple of docs/vehicle.md's default 1 σ noise (0: noise-free).
    channels : output channels to keep (default all)
    steps : int
        Number of steps (rows − 1).
    description : nominal model (default the paper's)
    alpha_deg : optional control sequence (steps + 1,) instead of the random steps
    drop_fraction : fraction (0 ≤ f < 1) of each kept channel's cells made missing at random rows
    slow : channel -> k: that channel is kept only on every k-th row (k ≥ 1)

    Returns
    -------
    recording : Recording (noisy, kept channels)
    truth : dict column -> noise-free values (every channel, ``t`` and ``alpha_deg``)
    truth_description : dict with ``effects`` (texts), ``model`` (final truth description JSON),
        ``noise``, ``seed``, ``channels``, ``sigma``
    """
    from semidae.core.models.description import parse_description

    desc = parse_description(description) if isinstance(description, dict) else (description or default_description())
    effs = [e if isinstance(e, Effect) else parse_effect(e) for e in effects]
    ids = [e.id for e in effs if e.id != "sensor_bias"]
    dup = {i for i in ids if ids.count(i) > 1}
    if dup:
        raise EffectError(f"effect {sorted(dup)[0]!r} given twice; combine its parameters in one effect")
    chans = list(channels) if channels else list(CHANNELS)
    bad = [c for c in chans if c not in CHANNELS]
    if bad:
        raise EffectError(f"channels: unknown {bad}; allowed: {', '.join(CHANNELS)}")
    if not (np.isfinite(noise) and noise >= 0):
        raise EffectError("noise must be a finite multiple >= 0 of the default noise")
    dt = float(dt_s or desc.integrator.dt_s)
    t0 = float(desc.initial_state.t0_s)
    if alpha_deg is None:
        alpha = make_signal("steps", int(steps), seed=int(seed), dt_s=dt)
    else:
        alpha = np.asarray(alpha_deg, dtype=float)
        steps = len(alpha) - 1
    for e in effs:
        if e.onset_s is not None and not 0 < e.onset_s < steps * dt:
            raise EffectError(f"effect {e.text()!r}: onset_s must lie inside the recording (0, {steps * dt:g}) s")
    t = signal_times(int(steps), t0, dt)
    truth = _simulate_truth(desc, effs, alpha, t0, dt)
    rng = np.random.default_rng(int(seed) + 10007)
    cols = {"alpha_deg": alpha}
    sigma = {c: DEFAULT_SIGMA[c] * noise for c in chans}
    for c in CHANNELS:
        if c in chans:
            cols[c] = truth[c] + (rng.standard_normal(len(t)) * sigma[c] if noise > 0 else 0.0)
    cols = lose_samples(cols, chans, drop_fraction, slow, int(seed) + 20011)
    truth_cols = {"t": t, **truth, "alpha_deg": alpha}
    rec = Recording(t, cols, name=f"synth_seed{seed}")
    final_d, offsets = apply_effects(desc, effs)
    final_d["observation_offsets"] = {**final_d.get("observation_offsets", {}), **offsets}
    final_d["name"] = "truth"
    final_d["description"] = "truth model: nominal + " + (", ".join(e.text() for e in effs) or "no effect")
    info = {"effects": [e.text() for e in effs], "ids": sorted({e.id for e in effs}),
            "onsets_s": {e.id: e.onset_s for e in effs if e.onset_s is not None},
            "model": final_d, "noise": float(noise), "seed": int(seed), "channels": chans, "sigma": sigma,
            "drop_fraction": float(drop_fraction), "slow": dict(slow or {})}
    return rec, truth_cols, info


def lose_samples(cols: dict, channels, drop_fraction: float = 0.0, slow: dict[str, int] | None = None,
                 seed: int = 0) -> dict:
    """Copy of ``cols`` with missing samples (NaN): round(f·N) random rows of each of ``channels``,
    and every row not a multiple of k of each ``slow`` channel (see the module docstring)."""
    if not (np.isfinite(drop_fraction) and 0.0 <= drop_fraction < 1.0):
        raise EffectError(f"drop_fraction must be in [0, 1), got {drop_fraction!r}")
    for c, k in (slow or {}).items():
        if c not in channels:
            raise EffectError(f"slow: {c!r} is not a kept channel; kept: {', '.join(channels)}")
        if not (isinstance(k, (int, np.integer)) and k >= 1):
            raise EffectError(f"slow: {c} rate divisor must be an integer >= 1, got {k!r}")
    out = dict(cols)
    rng = np.random.default_rng(seed)
    for c in channels:
        x = np.array(out[c], dtype=float)
        n = len(x)
        if drop_fraction > 0:
            x[rng.choice(n, size=int(round(drop_fraction * n)), replace=False)] = np.nan
        k = (slow or {}).get(c, 1)
        if k > 1:
            x[np.arange(n) % k != 0] = np.nan
        out[c] = x
    return out


def parse_slow(items) -> dict[str, int]:
    """``["H_m:5", "V_mps:5"]`` (or one comma-separated string) -> {channel: k}; EffectError naming a bad item."""
    if isinstance(items, str):
        items = [i for i in items.split(",") if i.strip()]
    out = {}
    for it in items or []:
        name, sep, k = str(it).partition(":")
        try:
            out[name.strip()] = int(k)
        except ValueError:
            raise EffectError(f"slow: {it!r} must be CHANNEL:K with an integer K >= 1") from None
        if not sep or out[name.strip()] < 1:
            raise EffectError(f"slow: {it!r} must be CHANNEL:K with an integer K >= 1")
    return out


def synth_task(params: dict, out_dir: str, progress: Callable | None = None) -> dict:
    """Job entry: params ``effects`` (list of strings), ``seed``, ``noise``, ``channels``, ``steps``.

    Writes ``recording.csv`` and ``truth.csv``; returns {files, effects, channels, rows}.
    """
    import os

    if progress:
        progress(0.05, "simulating the truth model", None)
    rec, truth, info = synthesize(params.get("effects") or [], int(params.get("seed", 1)),
                                  float(params.get("noise", 1.0)), params.get("channels"),
                                  int(params.get("steps", 400)), drop_fraction=float(params.get("drop_fraction", 0.0)),
                                  slow=parse_slow(params.get("slow") or []))
    write_recording(os.path.join(out_dir, "recording.csv"), rec.t_s, rec.columns)
    write_recording(os.path.join(out_dir, "truth.csv"), truth["t"], {k: v for k, v in truth.items() if k != "t"})
    if progress:
        progress(1.0, "done", None)
    return {"files": ["recording.csv", "truth.csv"], "effects": info["effects"], "channels": info["channels"],
            "rows": int(len(rec.t_s)), "noise": info["noise"], "seed": info["seed"]}
