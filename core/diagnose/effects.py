"""The library of candidate physical effects: parametrised extensions of the nominal model.

Each :class:`Candidate` says how the nominal description changes (physics switches, constants,
the module in a slot, a correction slot, a sensor offset) so that at its *neutral* parameters it
is the nominal model (or, for the actuator lag, its limit), and which parameters are fitted.
Ids are the report's: lift_coefficient, drag_coefficient, atmosphere_density, gravity_j2,
earth_rotation, actuator_lag, sensor_bias, aero_force_scale (and ``neural_correction`` for the
fallback of :mod:`semidae.core.diagnose.neural`). Several *variants* of one id are alternative shapes
(for C_L: a scale of C_L0, or C_L0 plus the paper's τ sin(ω α) term, or a neural correction).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from semidae.core.models.description import CONSTANT_FIELDS, ModelDescription
from semidae.core.modules.laws import LAWS

LIBRARY_IDS = ("lift_coefficient", "drag_coefficient", "atmosphere_density", "gravity_j2", "earth_rotation",
               "actuator_lag", "sensor_bias", "aero_force_scale")
_FIELD_OF = {v: k for k, v in CONSTANT_FIELDS.items()}
J2_EARTH = 1.08263e-3
OMEGA_EARTH = 7.29211585e-5


@dataclass(frozen=True)
class Candidate:
    """One parametrised effect.

    Attributes
    ----------
    id, variant : library id and shape variant (``sensor_bias`` variants are channel names)
    meaning : physical meaning (one sentence)
    physics : description ``physics`` overrides
    constants : description constant overrides (boundary names), the neutral/start values
    modules : slot -> module dict (neutral)
    corrections : (state, inputs) correction slots added
    fit_modules, fit_constants : what is fitted (slots, internal constant names)
    offsets : channels with a fitted constant offset
    onset_ok : may switch on mid-flight
    start : internal constant name -> starting value for the fit (default neutral)
    """

    id: str
    variant: str
    meaning: str
    physics: dict = field(default_factory=dict)
    constants: dict = field(default_factory=dict)
    modules: dict = field(default_factory=dict)
    corrections: tuple = ()
    fit_modules: tuple = ()
    fit_constants: tuple = ()
    offsets: tuple = ()
    onset_ok: bool = False
    start: dict = field(default_factory=dict)
    extra: dict = field(default_factory=dict)

    @property
    def key(self) -> str:
        return f"{self.id}:{self.variant}"

    @property
    def n_params(self) -> int:
        n = len(self.fit_constants) + len(self.offsets)
        for slot in self.fit_modules:
            n += int(self.extra.get("n_module_params", {}).get(slot, 0)) or _n_law_params(self.modules.get(slot))
        return n


def _n_law_params(d: dict | None) -> int:
    if not d:
        return 0
    if d.get("kind") == "law":
        return len(LAWS[d["law"]].params)
    return 0


def _law(desc: ModelDescription, slot: str, expected: tuple[str, ...]) -> dict | None:
    d = desc.modules.get(slot)
    if d and d.get("kind") == "law" and d.get("law") in expected:
        return d
    return None


def library(nominal: ModelDescription, channels: list[str]) -> list[Candidate]:
    """Every candidate applicable to this nominal model and these recorded channels."""
    out: list[Candidate] = []
    lift = _law(nominal, "lift_coefficient", ("lift_nominal", "lift_failure"))
    if lift:
        p = dict(lift["params"])
        cl0 = p.get("C_L0", 2.7705917645)
        out.append(Candidate("lift_coefficient", "scale", "the lift coefficient differs by a factor (C_L0 wrong: "
                             "damage, wrong aerodynamic database)",
                             modules={"lift_coefficient": {"kind": "law", "law": lift["law"], "params": p}},
                             fit_modules=("lift_coefficient",), onset_ok=True,
                             extra={"n_module_params": {"lift_coefficient": len(LAWS[lift["law"]].params)},
                                    "fit_law_params": ("C_L0",)}))
        out.append(Candidate("lift_coefficient", "ripple", "C_L(α) has an extra τ sin(ω α) term (the paper's "
                             "failure law) on top of a possibly scaled nominal law",
                             modules={"lift_coefficient": {"kind": "law", "law": "lift_failure",
                                                           "params": {"C_L0": cl0, "tau": p.get("tau", 0.0),
                                                                      "frequency": p.get("frequency", 80.0)}}},
                             fit_modules=("lift_coefficient",), onset_ok=True,
                             extra={"n_module_params": {"lift_coefficient": 3}}))
    drag = _law(nominal, "drag_coefficient", ("drag_nominal",))
    if drag:
        out.append(Candidate("drag_coefficient", "profile", "the drag coefficient differs: C_D = C_D0 + k_D |sin α|³ "
                             "with other C_D0, k_D (scale, offset)",
                             modules={"drag_coefficient": dict(drag)}, fit_modules=("drag_coefficient",), onset_ok=True))
    dens = _law(nominal, "atmosphere_density", ("density_exponential",))
    if dens:
        out.append(Candidate("atmosphere_density", "exponential", "the air density profile differs (surface density "
                             "ρ0 and scale height Hs of the exponential atmosphere)",
                             modules={"atmosphere_density": dict(dens)}, fit_modules=("atmosphere_density",)))
    if nominal.physics.gravity == "spherical":
        out.append(Candidate("gravity_j2", "J2", "Earth oblateness (J2 zonal harmonic) is missing from gravity",
                             physics={"gravity": "j2"}, constants={"J2": 0.0}, fit_constants=("J2",),
                             start={"J2": 0.0}))
    else:
        out.append(Candidate("gravity_j2", "J2", "the oblateness coefficient J2 differs",
                             fit_constants=("J2",)))
    if not nominal.physics.earth_rotation:
        out.append(Candidate("earth_rotation", "omega", "Earth rotation (Coriolis and centrifugal terms) is missing",
                             physics={"earth_rotation": True}, constants={"earth_rotation_rate_radps": 0.0},
                             fit_constants=("earth_rotation_rate",)))
    else:
        out.append(Candidate("earth_rotation", "omega", "the Earth rotation rate in the Coriolis and centrifugal "
                             "terms is wrong", fit_constants=("earth_rotation_rate",)))
    if not nominal.physics.actuator_lag:
        out.append(Candidate("actuator_lag", "first_order", "the recorded α is the command; the α flown lags it "
                             "(first-order actuator, time constant T)", physics={"actuator_lag": True},
                             constants={"actuator_time_constant_s": 0.3}, fit_constants=("actuator_time_constant",)))
    for ch in channels:
        out.append(Candidate("sensor_bias", ch, f"constant offset on the recorded {ch}", offsets=(ch,), onset_ok=True))
    out.append(Candidate("aero_force_scale", "reference_area", "lift and drag scaled together: reference area S "
                         "(equivalently 1/mass, or the dynamic pressure) wrong", fit_constants=("reference_area",),
                         onset_ok=True))
    return out


#: centres of the RBF-network correction of a coefficient slot: one per 0.9° of α over 38..65°,
#: five per period of the paper's τ sin(80 α) (whose period is 4.5°)
RBF_CENTERS = 30


def neural_slot_candidate(nominal: ModelDescription, slot: str, hidden: int = 8, seed: int = 0,
                          network: str = "mlp") -> Candidate | None:
    """C_L(α) or C_D(α) = nominal law + neural correction (the paper's module), starting at zero correction.

    ``network`` "mlp": a 1–``hidden``–1 tanh MLP; "rbf": an RBF network of :data:`RBF_CENTERS`
    Gaussian units over α = 38..65° (linear in its weights: it can follow a shape with several
    periods over the range, which a small MLP cannot; only for the coefficient slots)."""
    laws = {"lift_coefficient": ("lift_nominal", "lift_failure"), "drag_coefficient": ("drag_nominal",),
            "atmosphere_density": ("density_exponential",)}
    law = _law(nominal, slot, laws.get(slot, ()))
    if not law or (network == "rbf" and slot == "atmosphere_density"):
        return None
    if network == "rbf":
        from semidae.core.modules.rbf import RBFNetwork

        net = RBFNetwork(RBF_CENTERS, 38 * np.pi / 180, 65 * np.pi / 180, output_scale=0.02).to_dict()
        what = ("C_L" if slot == "lift_coefficient" else "C_D") + "(α)"
        return Candidate(slot, "neural", f"{what} differs by a shape learned by a neural module "
                         f"({RBF_CENTERS}-unit RBF network) added to the nominal law",
                         modules={slot: {"kind": "law+mlp", "law": dict(law), "mlp": net}},
                         fit_modules=(slot,), onset_ok=True,
                         extra={"n_module_params": {slot: RBF_CENTERS}, "network": "rbf"})
    if slot == "atmosphere_density":
        p = law["params"]
        rho70 = p["rho0"] * np.exp(-70e3 / p["scale_height"])
        mlp = _zero_mlp(1, hidden, [60e3], [80e3], 0.1 * rho70, seed)
        what = "ρ(H)"
    else:
        mlp = _zero_mlp(1, hidden, [38 * np.pi / 180], [65 * np.pi / 180], 0.02, seed)
        what = ("C_L" if slot == "lift_coefficient" else "C_D") + "(α)"
    return Candidate(slot, "neural", f"{what} differs by a shape learned by a neural module "
                     f"(1–{hidden}–1 tanh) added to the nominal law",
                     modules={slot: {"kind": "law+mlp", "law": dict(law), "mlp": mlp}},
                     fit_modules=(slot,), onset_ok=True,
                     extra={"n_module_params": {slot: 3 * hidden + 1}})


def formula_candidate(neural: Candidate, formula) -> Candidate:
    """The neural candidate with its network replaced by a formula (a ``FormulaFit`` of
    :mod:`semidae.core.diagnose.formula` over the slot's input names): same slot, corrections and
    onset rule; the formula's parameters start at their values fitted to the network's samples
    and are then fitted like a law's (the base law, if any, stays frozen)."""
    from dataclasses import replace

    slot = neural.fit_modules[0]
    old = neural.modules[slot]
    mod = {"kind": "formula", "expression": formula.expression, "inputs": list(formula.inputs),
           "params": formula.values(), "units": {k: p["unit"] for k, p in formula.parameters.items()}}
    if old.get("kind") == "law+mlp":
        mod["base"] = dict(old["law"])
    return replace(neural, variant="formula",
                   meaning=f"a term of {', '.join(formula.inputs)} found by sparse regression of the neural "
                           f"module's shape, refitted through the dynamics",
                   modules={**neural.modules, slot: mod},
                   extra={**{k: v for k, v in neural.extra.items() if k != "network"},
                          "n_module_params": {slot: len(formula.parameters)},
                          "formula": {"expression": formula.expression, "output": formula.output}})


def coefficient_shape(model, slot: str, nominal_model) -> dict:
    """Δ of a coefficient slot against the nominal module over α = 38..65° (the fitted shape), every
    0.1°: the paper's ripple τ sin 80α has a period of 4.5°, which a coarser grid draws as a saw."""
    a_deg = np.linspace(38.0, 65.0, 271)
    x = (a_deg * np.pi / 180)[:, None]
    d = model.modules[slot].value(x) - nominal_model.modules[slot].value(x)
    base = nominal_model.modules[slot].value(x)
    return {"alpha_deg": a_deg.tolist(), "delta": [float(v) for v in d],
            "relative": [float(v) for v in d / base],
            "max_abs_delta": float(np.max(np.abs(d)))}


def _zero_mlp(n_in: int, hidden: int, low, high, scale: float, seed: int) -> dict:
    """An MLP dict whose output layer is zero (so the correction starts at 0)."""
    from semidae.core.modules.mlp import MLP

    m = MLP(n_in, (hidden,), "tanh", input_low=low, input_high=high, output_scale=scale, seed=seed)
    th = m.get_params()
    th[-(hidden + 1):] = 0.0
    m.set_params(th)
    return m.to_dict()


def apply_candidates(nominal: ModelDescription, cands: list[Candidate], start: dict | None = None) -> dict:
    """Description dict of the nominal model extended by ``cands`` (neutral values, ``start`` overrides)."""
    d = nominal.model_dump(mode="json")
    for c in cands:
        d["physics"].update(c.physics)
        d["constants"].update(c.constants)
        for slot, m in c.modules.items():
            d["modules"][slot] = m
        for state, inputs in c.corrections:
            d["corrections"].append({"state": state, "inputs": list(inputs)})
    for internal, v in (start or {}).items():
        d["constants"][_FIELD_OF[internal]] = v
    return d


def fitted_names(model, cand: Candidate) -> list[tuple[str, str]]:
    """(parameter name, unit) of a candidate's fitted model parameters, in selection order."""
    out = []
    for slot in cand.fit_modules:
        mod = model.modules[slot]
        if getattr(mod, "kind", "") in ("law", "formula"):
            out += list(zip(mod.param_names, mod.param_units))
        else:
            out += [(f"{slot}.w{i}", "1") for i in range(mod.n_params)]
    units = {"J2": "1", "earth_rotation_rate": "rad/s", "actuator_time_constant": "s", "reference_area": "m^2"}
    out += [(_FIELD_OF[c], units.get(c, "")) for c in cand.fit_constants]
    out += [(f"offset_{ch}", ch.rsplit("_", 1)[-1].replace("mps", "m/s")) for ch in cand.offsets]
    return out


def _implausible(value: float, std: float, known: float, what: str) -> str:
    """A warning when a fitted constant of nature lands far from its known value (> 25 % and > 5 σ):
    the term then stands in for some other force with a similar signature."""
    if abs(value - known) > max(0.25 * abs(known), 5 * (std if np.isfinite(std) else 0.0)):
        return (f"; implausible: {what} is {known:.5g}, so this term probably stands in for another force "
                f"with a similar signature")
    return ""


def physical_parameters(cand: Candidate, values: dict[str, float], stds: dict[str, float],
                        nominal: ModelDescription) -> tuple[dict, str]:
    """Report parameters {name: {value, std, unit}} and a one-line description with numbers."""
    def item(v, s, unit):
        return {"value": float(v), "std": float(s) if np.isfinite(s) else None, "unit": unit}

    P: dict[str, dict] = {}
    nc = nominal.constants
    if cand.variant == "formula":
        from semidae.core.diagnose.formula import describe_formula

        slot = cand.fit_modules[0]
        units = cand.modules[slot].get("units") or {}
        names = list(cand.modules[slot]["params"])
        P = {n: item(values[n], stds[n], units.get(n, "")) for n in names}
        return P, describe_formula(cand.extra["formula"]["output"], cand.extra["formula"]["expression"], P)
    if cand.id == "lift_coefficient" and cand.variant in ("scale", "ripple"):
        cl0_nom = (nominal.modules["lift_coefficient"].get("params") or {}).get("C_L0", 2.7705917645)
        k, sk = values["C_L0"] / cl0_nom, stds["C_L0"] / cl0_nom
        P["C_L_scale"] = item(k, sk, "1")
        text = f"C_L = {k:.4g} × nominal"
        if cand.variant == "ripple":
            P["tau"] = item(values["tau"], stds["tau"], "1")
            P["frequency"] = item(values["frequency"], stds["frequency"], "1/rad")
            text += f" + τ sin(ω α) with τ = {values['tau']:.3g}, ω = {values['frequency']:.4g} /rad"
        return P, text
    if cand.id == "drag_coefficient":
        for n in ("C_D0", "k_D"):
            P[n] = item(values[n], stds[n], "1")
        d0 = nominal.modules["drag_coefficient"]["params"]
        ratio = [values[n] / d0[n] for n in ("C_D0", "k_D")]
        return P, (f"C_D = {values['C_D0']:.4g} + {values['k_D']:.4g} |sin α|³ (C_D0 × {ratio[0]:.4g}, "
                   f"k_D × {ratio[1]:.4g} of nominal)")
    if cand.id == "atmosphere_density":
        P["rho0"] = item(values["rho0"], stds["rho0"], "kg/m^3")
        P["scale_height"] = item(values["scale_height"], stds["scale_height"], "m")
        return P, f"ρ = {values['rho0']:.4g} kg/m³ exp(−H / {values['scale_height']:.5g} m)"
    if cand.id == "gravity_j2":
        P["J2"] = item(values["J2"], stds["J2"], "1")
        return P, f"gravity with J2 = {values['J2']:.4g} (Earth: {J2_EARTH:.5g})" + _implausible(
            values["J2"], stds["J2"], J2_EARTH, "Earth's J2")
    if cand.id == "earth_rotation":
        w, s = values["earth_rotation_rate_radps"], stds["earth_rotation_rate_radps"]
        P["earth_rotation_rate"] = item(w, s, "rad/s")
        P["rotation_scale"] = item(w / OMEGA_EARTH, s / OMEGA_EARTH, "1 (of Earth's)")
        return P, (f"Earth rotation Ω = {w:.4g} rad/s ({w / OMEGA_EARTH:.3g} × Earth's) in the Coriolis/centrifugal "
                   f"terms" + _implausible(w, s, OMEGA_EARTH, "Earth's rotation rate"))
    if cand.id == "actuator_lag":
        P["time_constant"] = item(values["actuator_time_constant_s"], stds["actuator_time_constant_s"], "s")
        return P, f"α flown = first-order lag of the command, T = {values['actuator_time_constant_s']:.3g} s"
    if cand.id == "sensor_bias":
        ch = cand.offsets[0]
        unit = ch.rsplit("_", 1)[-1].replace("mps", "m/s")
        P[f"bias_{ch}"] = item(values[f"offset_{ch}"], stds[f"offset_{ch}"], unit)
        return P, f"{ch} reads {values[f'offset_{ch}']:+.4g} {unit} off (constant sensor bias)"
    if cand.id == "aero_force_scale":
        k, sk = values["reference_area_m2"] / nc.reference_area_m2, stds["reference_area_m2"] / nc.reference_area_m2
        P["aero_scale"] = item(k, sk, "1")
        P["reference_area"] = item(values["reference_area_m2"], stds["reference_area_m2"], "m^2")
        return P, (f"lift and drag × {k:.4g} (S = {values['reference_area_m2']:.5g} m², or mass × {1 / k:.4g}; "
                   f"ρ0 × {k:.4g} is the same on this data)")
    return {n: item(v, stds.get(n, np.nan), "") for n, v in values.items() if not n.startswith(cand.fit_modules)}, \
        cand.meaning
