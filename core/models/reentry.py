"""The reentry vehicle of docs/vehicle.md (paper eq. 4-5) as a :class:`~semidae.core.kernels.symbolic.SymbolicDAE`.

States y = (H, ξ, λ, V, γ, A), algebraic z = (β), control u = (α). The flight-path angle is
prescribed, g(t, y) = γ − γ_ref(t − t0) = 0, which makes the DAE index 2; the paper's reduction
0 = 2 g' + g (default form "baumgarte") and the direct index-2 form ("index2") are both offered.

Physics as named, switchable terms (``ReentryPhysics``):

- ``earth_rotation``: Coriolis and centrifugal terms with Ω (docs/vehicle.md keeps them);
- ``gravity``: "spherical" μ/r², or "j2" with the oblateness term J2 (radial and northward
  components, derived from the potential Φ = −μ/r [1 − J2/2 (a_e/r)² (3 sin²λ − 1)]);
- slots for the aerodynamic laws and the atmosphere: ``lift_coefficient`` C_L(α),
  ``drag_coefficient`` C_D(α), ``atmosphere_density`` ρ(H) — each filled by a law, a neural
  module or a law plus a neural correction (:mod:`semidae.core.modules.laws`);
- ``corrections``: optional additive neural corrections to any state equation, with any model
  variables as inputs (slots named ``correction_<state>``).

β is kept on the branch 0 < β < π. G is affine in cos β (no slot depends on β unless a
correction asks for it), so the consistent β comes in closed form from two evaluations of G;
an infeasible constraint (|cos β| > 1) is a :class:`~semidae.core.numerics.dae.ConstraintError` naming the time.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from semidae.core.numerics.dae import DEG, ConstraintError, Variable
from semidae.core.modules.laws import ExpressionLaw, SlotModule
from semidae.core.kernels.dae_model import DAEModel
from semidae.core.kernels.symbolic import Constant, Slot, SymbolicDAE
from semidae.core.common.lazy import lazy_module

sp = lazy_module("sympy")

RAD2DEG = 180.0 / np.pi

#: Paper/docs/vehicle.md initial state (boundary units) and the paper's (inconsistent) bank angle.
#: the vehicle's sensor noise levels (1 σ, boundary units), used as residual weights
SENSOR_SIGMA = {"H_m": 5.0, "xi_deg": 5e-5, "lambda_deg": 5e-5, "V_mps": 0.1, "gamma_deg": 1e-3,
                "A_deg": 1e-3, "beta_deg": 0.05}

INITIAL_STATE = {"H_m": 75883.0, "xi_deg": 183.83878, "lambda_deg": 34.413, "V_mps": 7260.512,
                 "gamma_deg": -1.0, "A_deg": 67.681}
PAPER_BETA0_DEG = 62.0399
T0_S = 419.0
#: the paper's integrator: step (s), Radau IIA stages, algebraic form (the description's defaults)
DT_S, STAGES, REDUCTION = 0.2, 3, "baumgarte"

#: Constants of docs/vehicle.md: (name, value SI, unit, meaning)
CONSTANTS = (
    ("reference_area", 249.9092, "m^2", "wing reference area S"),
    ("mass", 87045.283, "kg", "vehicle mass m"),
    ("earth_radius", 6371203.92, "m", "Earth radius a_e"),
    ("earth_rotation_rate", 7.29211585e-5, "1/s", "Earth rotation rate Ω"),
    ("gravitational_parameter", 3.9860319994e14, "m^3/s^2", "gravitational constant μ"),
    ("t0", T0_S, "s", "start of the constrained segment"),
    ("J2", 1.08263e-3, "1", "Earth oblateness coefficient (used when gravity = j2)"),
    ("actuator_time_constant", 0.5, "s", "first-order lag of the flown α behind the command (actuator_lag)"),
)

STATES = (
    Variable("H", "H_m", "m", 1.0, "altitude", 1e5),
    Variable("xi", "xi_deg", "deg", RAD2DEG, "longitude", 1.0),
    Variable("lambda", "lambda_deg", "deg", RAD2DEG, "geocentric latitude", 1.0),
    Variable("V", "V_mps", "m/s", 1.0, "relative velocity", 1e4),
    Variable("gamma", "gamma_deg", "deg", RAD2DEG, "relative flight-path angle", 1.0),
    Variable("A", "A_deg", "deg", RAD2DEG, "relative azimuth (heading from north)", 1.0),
)
ALGEBRAIC = (Variable("beta", "beta_deg", "deg", RAD2DEG, "bank angle", 1.0, 0.0, np.pi),)
CONTROLS = (Variable("alpha", "alpha_deg", "deg", RAD2DEG, "angle of attack", 1.0),)
#: the extra state of the actuator_lag term: α actually flown (its column is not in the CSV schema)
ALPHA_FLOWN = Variable("alpha_flown", "alpha_flown_deg", "deg", RAD2DEG, "angle of attack flown (lagged)", 1.0)

#: Typical ranges (SI) of quantities a module may take as input, for input scaling.
INPUT_RANGES = {
    "alpha": (38 * DEG, 65 * DEG), "H": (60e3, 80e3), "V": (6.8e3, 7.3e3), "beta": (60 * DEG, 110 * DEG),
    "gamma": (-5 * DEG, 0.0), "A": (65 * DEG, 75 * DEG), "xi": (183 * DEG, 186 * DEG),
    "lambda": (34 * DEG, 36 * DEG), "q": (1e3, 2e4), "tau": (0.0, 80.0), "mach": (20.0, 26.0),
}


@dataclass(frozen=True)
class ReentryPhysics:
    """Which physics terms are in the model (structure, not values)."""

    earth_rotation: bool = True
    gravity: str = "spherical"  # "spherical" | "j2"
    baumgarte: float = 2.0
    corrections: tuple[tuple[str, tuple[str, ...]], ...] = ()  # (state, input names)
    actuator_lag: bool = False  # α flown lags the command: α_f' = (α − α_f)/T

    def key(self) -> str:
        return (f"reentry|rot={self.earth_rotation}|grav={self.gravity}|k={self.baumgarte}|corr={self.corrections}"
                f"|lag={self.actuator_lag}")


def gamma_ref(tau_s: np.ndarray | sp.Expr, lib=np):
    """Prescribed flight-path angle γ_ref(τ) = −(1 + 9 (τ/200)²) deg, in radians."""
    return -(1 + 9 * (tau_s / 200) ** 2) * (lib.pi / 180)


def default_modules() -> dict[str, SlotModule]:
    """The nominal laws of docs/vehicle.md in their slots."""
    return {
        "lift_coefficient": ExpressionLaw("lift_nominal"),
        "drag_coefficient": ExpressionLaw("drag_nominal"),
        "atmosphere_density": ExpressionLaw("density_exponential"),
    }


def _consistent_bank_angle(model: SymbolicDAE, t, y, u, step=None) -> np.ndarray:
    """β from G(β) = a cos β + b = 0 on the branch 0 < β < π (G is affine in cos β)."""
    M = len(y)
    S = model.slot_values_free_of_z(t, y, u)  # the slots' values once for both (None: they change with β)
    b = model.algebraic_residual(t, y, np.full((M, 1), np.pi / 2), u, slot_values=S)[:, 0]
    a = model.algebraic_residual(t, y, np.zeros((M, 1)), u, slot_values=S)[:, 0] - b
    with np.errstate(divide="ignore", invalid="ignore"):
        cos_beta = -b / a
    bad = ~np.isfinite(cos_beta) | (np.abs(cos_beta) > 1.0)
    if bad.any():
        k = int(np.argmax(bad))
        tk = float(np.ravel(t)[k])
        where = f" (step {step})" if step is not None else ""
        raise ConstraintError(
            f"constraint infeasible at t = {tk:.6g} s{where}: following γ_ref needs cos β = {cos_beta[k]:.6g}, "
            f"but |cos β| ≤ 1; the lift L = q S C_L is too small for the prescribed flight-path angle "
            f"(check mass, reference area, C_L, density and α)", t=tk, step=step)
    return np.arccos(cos_beta)[:, None]


def build_reentry(
    physics: ReentryPhysics = ReentryPhysics(),
    modules: dict[str, SlotModule] | None = None,
    constants: dict[str, float] | None = None,
) -> SymbolicDAE:
    """Build the reentry DAE.

    Parameters
    ----------
    physics : ReentryPhysics
        Switchable terms and correction slots.
    modules : dict slot name -> SlotModule, optional
        Override modules (default: nominal laws; corrections default to zero laws).
    constants : dict name -> value (SI), optional
        Override constants of :data:`CONSTANTS`.
    """
    t = sp.Symbol("t", real=True)
    H, xi, lat, V, gam, A = sp.symbols("H xi lambda V gamma A", real=True)
    beta, alpha = sp.symbols("beta alpha", real=True)
    S, m, ae, Om, mu, t0, J2, T_lag = sp.symbols("S m a_e Omega mu t_0 J_2 T_alpha", real=True)
    CL, CD, rho = sp.symbols("C_L C_D rho", real=True)
    alpha_f = sp.Symbol("alpha_f", real=True)
    alpha_aero = alpha_f if physics.actuator_lag else alpha  # the α the aerodynamics see
    named = {"alpha": alpha_aero, "H": H, "V": V, "beta": beta, "gamma": gam, "A": A, "xi": xi, "lambda": lat,
             "tau": t - t0}

    r = H + ae
    q = rho * V**2 / 2
    # q as a module input is a feature, computed with the reference atmosphere of docs/vehicle.md: slot
    # inputs cannot depend on another slot's value (the density slot may hold any module)
    named["q"] = sp.Float(1.2255708) * sp.exp(-H / sp.Float(7254.24)) * V**2 / 2
    L = q * S * CL
    D = q * S * CD
    if physics.gravity == "spherical":
        g_r, g_n = mu / r**2, sp.Integer(0)
    elif physics.gravity == "j2":
        g_r = mu / r**2 * (1 + sp.Rational(3, 2) * J2 * (ae / r) ** 2 * (1 - 3 * sp.sin(lat) ** 2))
        g_n = -3 * mu * J2 * ae**2 * sp.sin(lat) * sp.cos(lat) / r**4
    else:
        raise ValueError(f"gravity must be 'spherical' or 'j2', not {physics.gravity!r}")
    Omr = Om if physics.earth_rotation else sp.Integer(0)

    dH = V * sp.sin(gam)
    dxi = V * sp.cos(gam) * sp.sin(A) / (r * sp.cos(lat))
    dlat = V * sp.cos(gam) * sp.cos(A) / r
    dV = (-D / m - g_r * sp.sin(gam) + g_n * sp.cos(gam) * sp.cos(A)
          - Omr**2 * r * sp.cos(lat) * (sp.sin(lat) * sp.cos(A) * sp.cos(gam) - sp.cos(lat) * sp.sin(gam)))
    dgam = (L * sp.cos(beta) / (m * V) + (V / r - g_r / V) * sp.cos(gam) - g_n * sp.sin(gam) * sp.cos(A) / V
            + 2 * Omr * sp.cos(lat) * sp.sin(A)
            + Omr**2 * r * sp.cos(lat) / V * (sp.sin(lat) * sp.cos(A) * sp.sin(gam) + sp.cos(lat) * sp.cos(gam)))
    dA = (L * sp.sin(beta) / (m * V * sp.cos(gam)) + V / r * sp.cos(gam) * sp.sin(A) * sp.tan(lat)
          - g_n * sp.sin(A) / (V * sp.cos(gam))
          - 2 * Omr * (sp.cos(lat) * sp.cos(A) * sp.tan(gam) - sp.sin(lat))
          + Omr**2 * r * sp.cos(lat) * sp.sin(lat) * sp.sin(A) / (V * sp.cos(gam)))
    rhs = [dH, dxi, dlat, dV, dgam, dA]

    slots = [
        Slot("lift_coefficient", CL, (alpha_aero,), ("alpha",), (INPUT_RANGES["alpha"],), "1", "lift coefficient C_L(α)"),
        Slot("drag_coefficient", CD, (alpha_aero,), ("alpha",), (INPUT_RANGES["alpha"],), "1", "drag coefficient C_D(α)"),
        Slot("atmosphere_density", rho, (H,), ("H",), (INPUT_RANGES["H"],), "kg/m^3", "air density ρ(H)"),
    ]
    state_names = [v.name for v in STATES]
    for state, inputs in physics.corrections:
        if state not in state_names:
            raise ValueError(f"correction for unknown state {state!r}; states: {state_names}")
        unknown = [i for i in inputs if i not in named]
        if unknown or not inputs:
            raise ValueError(f"correction inputs {list(inputs)} must be a non-empty subset of {sorted(named)}")
        sym = sp.Symbol(f"Delta_{state}", real=True)
        k = state_names.index(state)
        rhs[k] = rhs[k] + sym
        slots.append(Slot(f"correction_{state}", sym, tuple(named[i] for i in inputs), tuple(inputs),
                          tuple(INPUT_RANGES[i] for i in inputs), "SI/s", f"additive correction to d{state}/dt"))
    mods = _slot_modules(physics, modules)
    values = _constant_values(constants)
    consts = [Constant(name, sym, values[name], unit, desc)
              for (name, _, unit, desc), sym in zip(CONSTANTS, (S, m, ae, Om, mu, t0, J2, T_lag))]

    tau = t - t0
    constraint = [gam - gamma_ref(tau, lib=sp)]
    states = list(zip(STATES, (H, xi, lat, V, gam, A)))
    hook = None
    if physics.actuator_lag:
        states.append((ALPHA_FLOWN, alpha_f))
        rhs.append((alpha - alpha_f) / T_lag)
        hook = _alpha_flown_starts_at_command
    return SymbolicDAE(
        name="reentry", time=t,
        states=states,
        algebraic=[(ALGEBRAIC[0], beta)], controls=[(CONTROLS[0], alpha)],
        constants=consts, rhs=rhs, constraint=constraint, slots=slots, modules=mods,
        baumgarte=physics.baumgarte, algebraic_initializer=_consistent_bank_angle,
        initial_state_hook=hook, cache_key=physics.key(),
    )


def _slot_modules(physics: ReentryPhysics, modules: dict[str, SlotModule] | None) -> dict[str, SlotModule]:
    """The nominal laws, a zero law in each correction slot, then the caller's ``modules``."""
    mods = default_modules()
    for state, inputs in physics.corrections:
        mods[f"correction_{state}"] = ExpressionLaw("zero", n_inputs=len(inputs))
    mods.update(modules or {})
    return mods


def _constant_values(constants: dict[str, float] | None) -> dict[str, float]:
    """Every constant of :data:`CONSTANTS` by name (SI), the caller's overrides applied."""
    overrides = dict(constants or {})
    names = {c[0] for c in CONSTANTS}
    unknown = set(overrides) - names
    if unknown:
        raise ValueError(f"unknown constant(s) {sorted(unknown)}; known: {sorted(names)}")
    return {name: float(overrides.get(name, value)) for name, value, _, _ in CONSTANTS}


def reentry_model(
    physics: ReentryPhysics = ReentryPhysics(),
    modules: dict[str, SlotModule] | None = None,
    constants: dict[str, float] | None = None,
) -> DAEModel:
    """:func:`build_reentry`'s model, taken from the model cache when this physics was built
    before (:mod:`semidae.core.kernels.stored`: no SymPy in a warm process); same arguments.

    The key is the physics (:meth:`ReentryPhysics.key`) and this file's code; module weights and
    constant values are not structure and are applied to the stored model as given.
    """
    from semidae.core.kernels.stored import cached_model

    # corrections are checked by build_reentry: a stored entry exists only for physics it built
    return cached_model(("reentry", physics.key()), lambda: build_reentry(physics, modules, constants),
                        _slot_modules(physics, modules), depends_on=("models/reentry.py",),
                        constants=_constant_values(constants), algebraic_initializer=_consistent_bank_angle,
                        initial_state_hook=_alpha_flown_starts_at_command if physics.actuator_lag else None)


def paper_model() -> tuple[DAEModel, "Setup"]:
    """The model and setup of the default description (docs/vehicle.md's scenario), as
    ``build_model(default_description())`` gives them, without validating a description
    document (a command run on the paper's model needs no pydantic)."""
    from semidae.core.models.setup import Setup

    model = reentry_model(constants={"t0": T0_S})
    setup = Setup(T0_S, initial_state_si(), DT_S, STAGES, REDUCTION, np.array([PAPER_BETA0_DEG * DEG]), {})
    return model, setup


def _alpha_flown_starts_at_command(y0: np.ndarray, u0: np.ndarray) -> np.ndarray:
    """With actuator lag, a missing (NaN) initial α flown starts at the first command (trim)."""
    y0 = np.array(y0, dtype=float)
    if y0.shape[1] == len(STATES):
        y0 = np.concatenate([y0, np.full((len(y0), 1), np.nan)], axis=1)
    missing = ~np.isfinite(y0[:, -1])
    y0[missing, -1] = u0[missing, 0]
    return y0


def initial_state_si(state: dict[str, float] | None = None) -> np.ndarray:
    """Initial y (SI, radians), shape (6,), from boundary-unit values (default docs/vehicle.md's)."""
    s = dict(INITIAL_STATE)
    s.update(state or {})
    return np.array([s[v.column] / v.scale for v in STATES])
