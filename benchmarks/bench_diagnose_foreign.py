"""Diagnosis on recordings of an independent simulator ("foreign" truth): score table as JSON.

The diagnosis (:func:`semidae.core.diagnose.api.diagnose`) is otherwise tested on recordings of the
project's own simulator (:mod:`semidae.core.data.synth`), which shares the model code, the Radau integrator
and the effect parametrisations with the diagnosis. Here the truth is flown by a separate
reentry simulator written from SPEC.md alone: NumPy right-hand side, scipy ``solve_ivp``
(DOP853, rtol 1e-10) over each zero-order-hold interval, γ held on the prescribed path
γ_ref(τ) with the bank angle in closed form (as in :mod:`benchmarks._common`; it must not
import the vehicle model, the F-layer, the kernels or the synthesiser of semidae). Its concealed effects are
physical changes a real vehicle could show, parametrised its own way (not with the library's
laws): C_L or C_D scaled, the paper's lift failure law, the US Standard Atmosphere 1976 instead
of the exponential one, a heavier vehicle, a small along-track thrust (venting), sensor biases
on A and H, a second-order actuator between commanded and flown α, Earth oblateness (J2,
derived from the potential), a lift loss that starts mid-flight, an angle-of-attack
misalignment (the aerodynamics see α + 0.1°). The initial state of every recording is
off the nominal one by a random offset of about 2 σ of each sensor (the diagnosis re-estimates it).

Recordings follow SPEC.md's CSV schema (t0 = 419 s, dt 0.2 s, 400 steps, random-step α in
[38, 65]°, Gaussian noise with SPEC.md's 1 σ), one training and one holdout recording (other α
and noise seeds) per case, written to ``--out`` (default a temporary directory) and read back
with :func:`semidae.core.data.recordings.read_recording`. The noise level is *not* given to the diagnosis
(it estimates it, as it would on a real flight).

Scores per run (a case is run with several training seeds; the holdout of seed s is seed s + 1000):
  detected_ok   mismatch_detected equals "the truth has an effect"
  ranked_ok     the top explanation names the physics of the truth (``RIGHT`` maps each case to
                the report keys that do; for a ``CONFOUNDED`` case the top one may be the
                confounded id when the report flags the ambiguity and names a right one of the two)
  named_ok      ranked_ok, or the report flags an ambiguity and a right explanation is one of the two
  single_term   where the truth has an exact library equivalent: the explanation has one term only
  param_ok      where the truth has an exact library equivalent (``TRUE_PARAMS``): each fitted
                parameter of the top explanation within 4 of its reported standard deviations
  onset_ok      the reported onset within 3 s of the truth's (lift_loss_onset_40)
  holdout       RMS over channels of the holdout prediction against the noise-free truth, in
                noise units, by the nominal and by the corrected model (initial states
                re-estimated on the holdout); holdout_ok: corrected <= 1 or 5x better than nominal
With ``--channels``, cases whose only effect is a bias on an unrecorded channel are skipped.
The JSON has ``cases`` (one row per case over its seeds), ``runs`` (every run) and ``summary``,
and ``nominal_agreement``: the noise-free nominal flight against semidae.core.data.runs.simulate_model.

Usage: python benchmarks/bench_diagnose_foreign.py [--quick] [--only NAME ...] [--seeds N]
       [--steps N] [--channels CH ...] [--noise-model auto|ar|white] [--out DIR] [--no-check-nominal]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

try:
    from benchmarks import _common as C
except ImportError:  # run as a script: benchmarks/ is sys.path[0]
    import _common as C  # type: ignore[no-redef]

D2R = C.D2R
COLUMNS = ("t", "alpha_deg", "H_m", "xi_deg", "lambda_deg", "V_mps", "gamma_deg", "A_deg", "beta_deg")
#: SPEC.md's navigation-grade noise, 1 σ, boundary units
SIGMA = {"H_m": 5.0, "xi_deg": 5e-5, "lambda_deg": 5e-5, "V_mps": 0.1, "gamma_deg": 1e-3, "A_deg": 1e-3,
         "beta_deg": 0.05}
#: 1 σ of the initial-state offset of each flight from SPEC.md's (H m, ξ rad, λ rad, V m/s, A rad)
X0_SPREAD = np.array([10.0, 1e-4 * D2R, 1e-4 * D2R, 0.2, 2e-3 * D2R])
J2_EARTH = 1.08262668e-3


# ----------------------------------------------------------------------------- truth physics
@dataclass(frozen=True)
class Physics:
    """The truth vehicle and planet (SI, radians). Defaults are SPEC.md's nominal model."""

    cl_scale: float = 1.0  # C_L × k
    cl_ripple: float = 0.0  # + τ sin(ω α) (the paper's failure law), τ
    cl_ripple_freq: float = 80.0  # ω, 1/rad
    cd_scale: float = 1.0  # C_D × k
    atmosphere: str = "exponential"  # or "us76"
    rho0: float = C.RHO0
    scale_height: float = C.HS
    mass: float = C.MASS
    along_track_accel: float = 0.0  # m/s², along the relative velocity (thrust > 0, venting drag < 0)
    j2: float = 0.0  # zonal harmonic of the gravity potential
    omega: float = C.OMEGA
    alpha_offset: float = 0.0  # rad: the aerodynamics see α_flown + offset (misaligned α sensor/rigging)
    actuator: tuple | None = None  # (ω_n rad/s, ζ): α_flown'' = ω_n² (α_cmd − α_flown) − 2 ζ ω_n α_flown'


@dataclass(frozen=True)
class Case:
    name: str
    physics: Physics = field(default_factory=Physics)
    bias: dict = field(default_factory=dict)  # channel -> constant sensor offset (boundary units)
    onset_s: float | None = None  # physics applies from this time after t0 (nominal before)
    seed: int = 1
    note: str = ""


def density(H, p: Physics):
    if p.atmosphere == "exponential":
        return p.rho0 * np.exp(-H / p.scale_height)
    if p.atmosphere == "us76":
        return us76_density(H)
    raise ValueError(f"atmosphere: {p.atmosphere!r}")


#: US Standard Atmosphere 1976, layers above 47 km: (geopotential base m, base T K, lapse K/m, base p Pa)
_US76 = ((47000.0, 270.65, 0.0, 110.90630555496), (51000.0, 270.65, -0.0028, 66.938535373039),
         (71000.0, 214.65, -0.002, 3.9564206879661), (84852.0, 186.946, 0.0, 0.3733834))
_R_STAR, _M_AIR, _G0, _R0_GEOPOT = 8.31432, 0.0289644, 9.80665, 6356766.0


def us76_density(z_m):
    """Density (kg/m³) of the US Standard Atmosphere 1976 at geometric altitude 47–84.8 km."""
    z = np.asarray(z_m, float)
    h = _R0_GEOPOT * z / (_R0_GEOPOT + z)  # geopotential altitude
    k = np.clip(np.searchsorted([b[0] for b in _US76], h, side="right") - 1, 0, len(_US76) - 2)
    hb, Tb, L, pb = (np.asarray([b[i] for b in _US76])[k] for i in range(4))
    T = Tb + L * (h - hb)
    gmr = _G0 * _M_AIR / _R_STAR
    with np.errstate(divide="ignore", invalid="ignore"):
        p_grad = pb * (Tb / T) ** (gmr / np.where(L == 0, 1.0, L))
    p = np.where(L == 0, pb * np.exp(-gmr * (h - hb) / Tb), p_grad)
    return p * _M_AIR / (_R_STAR * T)


def aero(a_flown, p: Physics):
    """(C_L, C_D) at the flown α (rad)."""
    a = a_flown + p.alpha_offset
    s = np.sin(a)
    cl = p.cl_scale * C.CL0 * np.abs(s) * s * np.cos(a) + p.cl_ripple * np.sin(p.cl_ripple_freq * a)
    cd = p.cd_scale * (C.CD0 + C.KD * np.abs(s) ** 3)
    return cl, cd


def gravity(r, lat, p: Physics):
    """(g_r downward, g_n northward component of the acceleration) from Φ = −μ/r [1 − J2/2 (a/r)² (3 sin²λ − 1)]."""
    sl, cl = np.sin(lat), np.cos(lat)
    ar2 = (C.AE / r) ** 2
    g_r = C.MU / r**2 * (1.0 - 1.5 * p.j2 * ar2 * (3 * sl**2 - 1))
    g_n = -3.0 * C.MU / r**2 * p.j2 * ar2 * sl * cl
    return g_r, g_n


def _forces(t, x, a_flown, p: Physics):
    H, lat, V, A = x[0], x[2], x[3], x[4]
    gam = C.gamma_ref(t - C.T0)
    r = H + C.AE
    g_r, g_n = gravity(r, lat, p)
    q = 0.5 * density(H, p) * V**2
    cl, cd = aero(a_flown, p)
    Lm, Dm = q * C.S * cl / p.mass, q * C.S * cd / p.mass  # specific forces
    cg, sg, cla, sla, ca, sa = np.cos(gam), np.sin(gam), np.cos(lat), np.sin(lat), np.cos(A), np.sin(A)
    Om = p.omega
    # γ' without the lift term: gravity (radial and north), curvature, Coriolis, centrifugal
    rest_g = ((V / r - g_r / V) * cg - g_n * sg * ca / V + 2 * Om * cla * sa
              + Om**2 * r * cla / V * (sla * ca * sg + cla * cg))
    cos_b = (C.gamma_ref_dot(t - C.T0) - rest_g) * V / Lm
    return gam, r, g_r, g_n, Lm, Dm, cos_b


def bank_cos(t, x, a_flown, p: Physics):
    """cos β that keeps γ on γ_ref (closed form)."""
    return _forces(t, x, a_flown, p)[-1]


def rhs(t, x, a_cmd, p: Physics):
    """x' for x = (H, ξ, λ, V, A[, α_flown, α_flown']) of shape (5 or 7,)."""
    a_fl = x[5] if p.actuator else a_cmd
    H, xi, lat, V, A = x[0], x[1], x[2], x[3], x[4]
    gam, r, g_r, g_n, Lm, Dm, cb = _forces(t, x, a_fl, p)
    if abs(cb) > 1.0:
        raise RuntimeError(f"t = {t:.3f} s: no bank angle keeps γ on its path (cos β = {cb:.4f} needed)")
    sb = np.sqrt(1.0 - cb * cb)  # branch 0 < β < π
    cg, sg, cla, sla, ca, sa = np.cos(gam), np.sin(gam), np.cos(lat), np.sin(lat), np.cos(A), np.sin(A)
    Om = p.omega
    out = [
        V * sg,
        V * cg * sa / (r * cla),
        V * cg * ca / r,
        -Dm + p.along_track_accel - g_r * sg + g_n * cg * ca - Om**2 * r * cla * (sla * ca * cg - cla * sg),
        Lm * sb / (V * cg) + V / r * cg * sa * np.tan(lat) - g_n * sa / (V * cg)
        - 2 * Om * (cla * ca * np.tan(gam) - sla) + Om**2 * r * cla * sla * sa / (V * cg),
    ]
    if p.actuator:
        wn, zeta = p.actuator
        out += [x[6], wn**2 * (a_cmd - x[5]) - 2 * zeta * wn * x[6]]
    return np.array(out)


def fly(alpha_deg: np.ndarray, physics: Physics, *, x0=C.X0, onset_s: float | None = None,
        dt: float = 0.2, t0: float = C.T0, rtol: float = 1e-10) -> dict:
    """Noise-free truth columns (boundary units) of one flight; α row k held over [t_k, t_{k+1}).

    With ``onset_s`` the flight is nominal before the sample nearest t0 + onset_s and follows
    ``physics`` from there (β at that sample is the one of the new physics, as after a switch).
    """
    from scipy.integrate import solve_ivp

    a = np.asarray(alpha_deg, float) * D2R
    n = len(a) - 1
    k_on = 0 if onset_s is None else int(round(onset_s / dt))
    nominal = replace(physics, cl_scale=1.0, cl_ripple=0.0, cd_scale=1.0, atmosphere="exponential", rho0=C.RHO0,
                      scale_height=C.HS, mass=C.MASS, along_track_accel=0.0, j2=0.0, omega=C.OMEGA,
                      alpha_offset=0.0)
    phys = [nominal if k < k_on else physics for k in range(n + 1)]
    x = np.concatenate([np.asarray(x0, float), [a[0], 0.0] if physics.actuator else []])
    typ = np.concatenate([C.TYPICAL, [1.0, 1.0] if physics.actuator else []])
    X = np.empty((n + 1, len(x)))
    X[0] = x
    for k in range(n):
        tk, tn = t0 + dt * k, t0 + dt * (k + 1)
        sol = solve_ivp(rhs, (tk, tn), x, method="DOP853", rtol=rtol, atol=rtol * typ, args=(a[k], phys[k]))
        if sol.status != 0:
            raise RuntimeError(f"solve_ivp failed on interval {k}: {sol.message}")
        x = sol.y[:, -1]
        X[k + 1] = x
    t = t0 + dt * np.arange(n + 1)
    a_fl = X[:, 5] if physics.actuator else a
    cb = np.array([bank_cos(t[k], X[k], a_fl[k], phys[k]) for k in range(n + 1)])
    if np.any(np.abs(cb) > 1):
        raise RuntimeError("no bank angle keeps γ on its path")
    return {"t": t, "alpha_deg": np.asarray(alpha_deg, float), "H_m": X[:, 0], "xi_deg": X[:, 1] / D2R,
            "lambda_deg": X[:, 2] / D2R, "V_mps": X[:, 3], "gamma_deg": C.gamma_ref(t - t0) / D2R,
            "A_deg": X[:, 4] / D2R, "beta_deg": np.arccos(cb) / D2R}


# ----------------------------------------------------------------------------- recordings
def random_steps(n_steps: int, seed: int, low=38.0, high=65.0, hold_s=(1.0, 5.0), dt=0.2) -> np.ndarray:
    """Piecewise-constant α (deg, n_steps + 1 rows): levels uniform in [low, high], holds uniform in hold_s."""
    rng = np.random.default_rng([seed, 7])
    out = np.empty(n_steps + 1)
    k = 0
    while k < n_steps:
        m = max(1, int(round(rng.uniform(*hold_s) / dt)))
        out[k:k + m] = rng.uniform(low, high)
        k += m
    out[n_steps] = out[n_steps - 1]
    return out


def write_csv(path: Path, cols: dict, channels=None) -> None:
    """SPEC.md recording schema (``t``, ``alpha_deg`` and the channels, default all), 17 significant digits."""
    names = [c for c in COLUMNS if c in ("t", "alpha_deg") or channels is None or c in channels]
    rows = np.column_stack([np.asarray(cols[c], float) for c in names])
    with open(path, "w") as f:
        f.write(",".join(names) + "\n")
        for row in rows:
            f.write(",".join(repr(float(v)) for v in row) + "\n")


def make_recording(case: Case, seed: int, steps: int, out: Path, label: str,
                   channels: list[str] | None = None) -> tuple[Path, dict]:
    """Fly one recording of ``case``; write ``<case>_<label>.csv`` (noisy) and ``..._truth.csv``.

    α comes from ``seed``; the initial-state offset and the noise from independent streams of it.
    Returns the recording's path and the noise-free truth (every channel, sensor biases included).
    """
    alpha = random_steps(steps, seed)
    rng = np.random.default_rng([seed, 1009])
    x0 = C.X0 + rng.standard_normal(5) * X0_SPREAD
    truth = fly(alpha, case.physics, x0=x0, onset_s=case.onset_s)
    for ch, b in case.bias.items():
        truth[ch] = truth[ch] + b
    noisy = dict(truth)
    for ch, s in SIGMA.items():
        noisy[ch] = truth[ch] + rng.standard_normal(len(truth["t"])) * s
    path = out / f"{case.name}_{label}.csv"
    write_csv(path, noisy, channels)
    write_csv(out / f"{case.name}_{label}_truth.csv", truth)
    return path, {k: v for k, v in truth.items() if channels is None or k in channels or k in ("t", "alpha_deg")}


# ----------------------------------------------------------------------------- cases and scoring
CASES = [
    Case("null_a", seed=1, note="nominal physics"),
    Case("null_b", seed=2, note="nominal physics"),
    Case("lift_scale_0.97", Physics(cl_scale=0.97), seed=3),
    Case("drag_scale_1.05", Physics(cd_scale=1.05), seed=4),
    Case("lift_failure", Physics(cl_ripple=C.TAU_FAIL), seed=5, note="the paper's C_L + 0.0128 sin(80 α)"),
    Case("atmosphere_us76", Physics(atmosphere="us76"), seed=6, note="US Standard Atmosphere 1976 density"),
    Case("mass_1.01", Physics(mass=1.01 * C.MASS), seed=7, note="vehicle 1 % heavier"),
    Case("venting_accel", Physics(along_track_accel=-0.012), seed=8,
         note="−0.012 m/s² along track (venting, ~1 kN; 0.5 % of the drag)"),
    Case("bias_A_0.004", bias={"A_deg": 0.004}, seed=9, note="A sensor reads 0.004° high"),
    Case("bias_H_25", bias={"H_m": 25.0}, seed=10, note="H sensor reads 25 m high"),
    Case("actuator_2nd_order", Physics(actuator=(6.0, 0.7)), seed=11,
         note="α flown: 2nd order, ω_n 6 rad/s, ζ 0.7 (equivalent lag 2ζ/ω_n ≈ 0.23 s)"),
    Case("gravity_j2", Physics(j2=J2_EARTH), seed=12, note="Earth oblateness J2"),
    Case("lift_loss_onset_40", Physics(cl_scale=0.98), onset_s=40.0, seed=13, note="C_L × 0.98 from 40 s"),
    Case("alpha_offset_0.1", Physics(alpha_offset=0.1 * D2R), seed=14,
         note="aerodynamics see α + 0.1° (misalignment; no library term for it)"),
]
#: case -> report effect keys ("id" or "id:variant" prefix) that name the right physics
RIGHT = {
    "lift_scale_0.97": ["lift_coefficient"],
    "drag_scale_1.05": ["drag_coefficient"],
    "lift_failure": ["lift_coefficient"],
    "atmosphere_us76": ["atmosphere_density"],
    "mass_1.01": ["aero_force_scale"],  # its description says "or mass"
    "venting_accel": ["neural_correction:V", "drag_coefficient"],  # an along-track force
    "bias_A_0.004": ["sensor_bias:A_deg"],
    "bias_H_25": ["sensor_bias:H_m"],
    "actuator_2nd_order": ["actuator_lag"],
    "gravity_j2": ["gravity_j2"],
    "lift_loss_onset_40": ["lift_coefficient"],
    "alpha_offset_0.1": ["lift_coefficient", "drag_coefficient"],  # C(α) shapes changed
}
#: accepted only when the report flags the ambiguity and names an accepted key among the two
#: (with an exponential atmosphere a constant H-sensor bias b is ρ0 × exp(b/Hs), i.e. S or 1/m scaled,
#: apart from r = H + a_e in gravity and curvature: the three are near-exactly confounded)
CONFOUNDED = {"mass_1.01": ["atmosphere_density", "sensor_bias:H_m"], "atmosphere_us76": ["aero_force_scale"],
              "bias_H_25": ["aero_force_scale", "atmosphere_density"]}
QUICK = ["null_a", "lift_scale_0.97", "drag_scale_1.05"]
QUICK_STEPS = 250


#: case -> report parameter -> true value, where the truth has an exact library equivalent
TRUE_PARAMS = {
    "lift_scale_0.97": {"C_L_scale": 0.97},
    "drag_scale_1.05": {"C_D0": 1.05 * C.CD0, "k_D": 1.05 * C.KD},
    "lift_failure": {"C_L_scale": 1.0, "tau": C.TAU_FAIL, "frequency": C.FREQ_FAIL},
    "mass_1.01": {"aero_scale": 1 / 1.01},
    "bias_A_0.004": {"bias_A_deg": 0.004},
    "bias_H_25": {"bias_H_m": 25.0},
    "gravity_j2": {"J2": J2_EARTH},
    "lift_loss_onset_40": {"C_L_scale": 0.98},
}
#: a fitted parameter is right when within this many of its reported (Fisher) standard deviations
PARAM_STDS = 4.0
ONSET_TOL_S = 3.0  # as bench_diagnose.py


def _matches(key: str, accepted: list[str]) -> bool:
    """``id:variant`` key against accepted ``id`` or ``id:variant-prefix`` entries."""
    return any(key == a or key.startswith(a + ":") or (":" in a and key.startswith(a)) for a in accepted)


def score(case: Case, rep: dict) -> dict:
    has_effect = case.name in RIGHT
    expl = [f"{e['effect']}:{e['variant']}" for e in rep["explanation"]]
    if not has_effect:
        ranked = not expl
    else:
        ranked = bool(expl) and _matches(expl[0], RIGHT[case.name])
        if not ranked and expl and rep.get("ambiguous") and _matches(expl[0], CONFOUNDED.get(case.name, [])):
            ranked = any(_matches(k, RIGHT[case.name]) for k in rep["ambiguity"]["between"])
    # the right physics at least named: first, or one of the two the report flags as ambiguous
    named = ranked or (has_effect and bool(rep.get("ambiguous")) and
                       any(_matches(k, RIGHT[case.name]) for k in rep["ambiguity"]["between"]))
    params = {f"{e['effect']}:{e['variant']}": {k: [v["value"], v["std"]] for k, v in e["parameters"].items()}
              for e in rep["explanation"]}
    param_ok = None
    if case.name in TRUE_PARAMS and ranked and expl:
        got = rep["explanation"][0]["parameters"]
        oks = []
        for k, v in TRUE_PARAMS[case.name].items():
            p = got.get(k)
            oks.append(p is not None and p["std"] is not None and abs(p["value"] - v) <= PARAM_STDS * p["std"])
        param_ok = all(oks)
    onset_ok = None
    if case.onset_s is not None:
        o = rep["located"]["onset_s"]
        onset_ok = o is not None and abs(o - case.onset_s) <= ONSET_TOL_S
    h = rep["fit"]["holdouts"][0]["errors_noise_units"] if rep["fit"]["holdouts"] else {}
    rms = {lab: float(np.sqrt(np.mean([v[f"{lab}_vs_truth"] ** 2 for v in h.values()])))
           for lab in ("nominal", "corrected")} if h else {"nominal": np.nan, "corrected": np.nan}
    return {"case": case.name, "truth_has_effect": has_effect,
            "detected": rep["mismatch_detected"], "detected_ok": rep["mismatch_detected"] == has_effect,
            "explanation": expl, "ranked_ok": bool(ranked), "named_ok": bool(named),
            "single_term": (len(expl) == 1) if case.name in TRUE_PARAMS else None,
            "param_ok": param_ok, "onset_ok": onset_ok,
            "ambiguous": rep["ambiguous"], "ambiguity": (rep["ambiguity"] or {}).get("between"),
            "alternatives": [f"{e['effect']}:{e['variant']}" for e in rep.get("alternatives", [])][:3],
            "params": params, "onset_s": rep["located"]["onset_s"],
            "neural": (rep.get("neural") or {}).get("description"),
            "test": {"whiteness": round(rep["test"]["whiteness"]["statistic"], 1),
                     "whiteness_threshold": round(rep["test"]["whiteness"]["threshold"], 1),
                     "score": round(rep["test"]["score"]["statistic"], 1),
                     "score_threshold": round(rep["test"]["score"]["threshold"], 1),
                     "score_candidate": rep["test"]["score"]["candidate"]},
            "holdout_rms_nominal": rms["nominal"], "holdout_rms_corrected": rms["corrected"],
            "holdout_ok": bool(rms["corrected"] <= 1.0 or 5 * rms["corrected"] <= rms["nominal"]),
            "holdout_channels": {c: {k: round(v[k], 3) for k in ("nominal_vs_truth", "corrected_vs_truth")}
                                 for c, v in h.items()}}


def run_case(case: Case, out: Path, steps: int, seed: int | None = None, channels: list[str] | None = None,
             noise_model: str | None = None) -> dict:
    """Fly a training and a holdout recording of ``case``, diagnose, score (one row)."""
    from semidae.core.diagnose.api import diagnose
    from semidae.core.data.recordings import read_recording

    seed = case.seed if seed is None else seed
    t_sim = time.perf_counter()
    p_rec, _ = make_recording(case, seed, steps, out, f"s{seed}_train", channels)
    p_hold, htruth = make_recording(case, seed + 1000, steps, out, f"s{seed}_holdout", channels)
    t_sim = time.perf_counter() - t_sim
    rec, hold = read_recording(p_rec), read_recording(p_hold)
    t, c = time.perf_counter(), time.process_time()
    rep = diagnose([rec], [hold], holdout_truths=[{k: v for k, v in htruth.items() if k in SIGMA}],
                   **({"noise_model": noise_model} if noise_model else {}))
    row = {"seed": seed, **score(case, rep)}
    row.update(simulate_s=round(t_sim, 1), diagnose_wall_s=round(time.perf_counter() - t, 1),
               diagnose_cpu_s=round(time.process_time() - c, 1))
    return row


def aggregate(case: Case, runs: list[dict]) -> dict:
    """One table row per case over its seeds."""
    ok = [r for r in runs if "error" not in r]

    def frac(k):
        v = [bool(r[k]) for r in ok if r.get(k) is not None]
        return f"{sum(v)}/{len(v)}" if v else None

    med = lambda k: float(np.median([r[k] for r in ok])) if ok else None  # noqa: E731
    return {"case": case.name, "note": case.note, "truth_has_effect": case.name in RIGHT, "seeds": len(runs),
            "detected": frac("detected"), "detected_ok": frac("detected_ok"), "ranked_ok": frac("ranked_ok"),
            "named_ok": frac("named_ok"), "single_term": frac("single_term"),
            "param_ok": frac("param_ok"), "onset_ok": frac("onset_ok"), "holdout_ok": frac("holdout_ok"),
            "holdout_rms_nominal_median": med("holdout_rms_nominal"),
            "holdout_rms_corrected_median": med("holdout_rms_corrected"),
            "top_explanations": [(r["explanation"] or ["-"])[0] for r in ok],
            "n_terms": [len(r["explanation"]) for r in ok], "errors": [r["error"] for r in runs if "error" in r]}


def check_nominal(steps: int = 400, seed: int = 42) -> dict:
    """Noise-free nominal flight of this simulator against the project's model on the same α.

    The only use of the project's simulator here (semidae.core.data.runs → semidae.core.flayer.simulate), as the reference the
    independent one must reproduce when no effect is applied.
    """
    from semidae.core.models.description import build_model, default_description
    from semidae.core.data.runs import simulate_model

    alpha = random_steps(steps, seed)
    mine = fly(alpha, Physics())
    model, setup = build_model(default_description())
    theirs = simulate_model(model, setup, alpha).columns[0]
    diff = {c: float(np.max(np.abs(mine[c] - theirs[c]))) for c in SIGMA}
    return {"alpha_seed": seed, "steps": steps, "max_abs_diff": diff,
            "max_abs_diff_noise_units": {c: diff[c] / SIGMA[c] for c in SIGMA}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help=f"cases {QUICK}, {QUICK_STEPS} steps, one seed")
    ap.add_argument("--only", nargs="*", help="case names")
    ap.add_argument("--seeds", type=int, default=None, help="training seeds per case (default 3; quick 1)")
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--channels", nargs="*", default=None, help=f"record only these of {list(SIGMA)}")
    ap.add_argument("--noise-model", choices=["auto", "ar", "white"], default=None,
                    help="the diagnosis' noise model (default: the diagnosis' own, auto)")
    ap.add_argument("--out", default=None, help="directory for the recordings (default: a temporary one)")
    ap.add_argument("--no-check-nominal", action="store_true", help="skip the comparison with semidae.core.data.runs")
    a = ap.parse_args(argv)
    names = a.only or (QUICK if a.quick else [c.name for c in CASES])
    unknown = sorted(set(names) - {c.name for c in CASES})
    if unknown:
        ap.error(f"unknown case(s) {unknown}; known: {[c.name for c in CASES]}")
    bad = sorted(set(a.channels or ()) - set(SIGMA))
    if bad:
        ap.error(f"unknown channel(s) {bad}; known: {list(SIGMA)}")
    steps = a.steps or (QUICK_STEPS if a.quick else 400)
    n_seeds = a.seeds or (1 if a.quick else 3)
    tmp = None
    if a.out:
        out = Path(a.out)
        out.mkdir(parents=True, exist_ok=True)
    else:
        tmp = tempfile.TemporaryDirectory(prefix="foreign_")
        out = Path(tmp.name)
    t_all = time.perf_counter()
    result: dict = {"benchmark": "diagnose_foreign", "quick": bool(a.quick), "steps": steps, "seeds": n_seeds,
                    "channels": a.channels or list(SIGMA), "noise_model": a.noise_model or "default (auto)"}
    if not a.no_check_nominal:
        result["nominal_agreement"] = check_nominal(steps)
        print(f"nominal agreement (max |Δ| / σ): {result['nominal_agreement']['max_abs_diff_noise_units']}",
              file=sys.stderr, flush=True)
    runs, table, skipped = [], [], []
    for case in CASES:
        if case.name not in names:
            continue
        if a.channels and case.bias and not set(case.bias) & set(a.channels):
            skipped.append(case.name)  # a bias on a channel not recorded is no effect at all
            continue
        mine = []
        for j in range(n_seeds):
            try:
                row = run_case(case, out, steps, case.seed + 100 * j, a.channels, a.noise_model)
            except Exception as exc:  # a row of the table, not a crash of the benchmark
                row = {"case": case.name, "seed": case.seed + 100 * j, "error": f"{type(exc).__name__}: {exc}"}
            mine.append(row)
            print(" ".join(f"{k}={row.get(k)}" for k in ("case", "seed", "detected", "explanation", "ranked_ok",
                                                         "param_ok", "holdout_rms_nominal", "holdout_rms_corrected",
                                                         "diagnose_cpu_s", "error") if k in row),
                  file=sys.stderr, flush=True)
        runs += mine
        table.append(aggregate(case, mine))

    def frac(k):
        v = [bool(r[k]) for r in runs if r.get(k) is not None]
        return f"{sum(v)}/{len(v)}"

    eff = [r for r in runs if r.get("truth_has_effect")]
    summary = {k: frac(k) for k in ("detected_ok", "ranked_ok", "named_ok", "single_term", "param_ok", "onset_ok",
                                    "holdout_ok")}
    summary.update(runs=len(runs), skipped=skipped, false_alarms=[f"{r['case']}/s{r['seed']}" for r in runs
                                                 if r.get("truth_has_effect") is False and r["detected"]],
                   missed=[f"{r['case']}/s{r['seed']}" for r in eff if not r["detected"]],
                   misranked=[f"{r['case']}/s{r['seed']}" for r in eff if r["detected"] and not r["ranked_ok"]],
                   errors=[f"{r['case']}/s{r['seed']}" for r in runs if "error" in r],
                   median_holdout_rms_nominal=float(np.median([r["holdout_rms_nominal"] for r in eff] or [np.nan])),
                   median_holdout_rms_corrected=float(np.median([r["holdout_rms_corrected"] for r in eff]
                                                                or [np.nan])),
                   median_diagnose_cpu_s=float(np.median([r["diagnose_cpu_s"] for r in runs if "diagnose_cpu_s" in r]
                                                         or [np.nan])),
                   total_wall_s=round(time.perf_counter() - t_all, 1))
    result.update(summary=summary, cases=table, runs=runs, recordings_dir=None if tmp else str(out),
                  machine=C.machine())
    C.emit(result)
    if tmp:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
