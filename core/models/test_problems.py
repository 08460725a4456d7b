"""DAE test problems with published answers, for the integrator (docs/vehicle.md, "Test problems").

- :func:`closed_form_index2` — y1' = y1 y2² z², y2' = y1² y2² − 3 y2² z, 0 = y1² y2 − 1;
  exact solution y1 = e^t, y2 = e^(−2t), z = e^(2t) (Hairer, Lubich & Roche).
- :func:`robertson` — Robertson's kinetics as an index-1 DAE, y3 = 1 − y1 − y2.
- :func:`chemical_akzo_nobel` — problem ``chemakzo`` of the Test Set for IVP Solvers
  (Mazzia & Magherini), 5 differential + 1 algebraic equation.
- :func:`van_der_pol` — the stiff ODE y1' = y2, y2' = μ (1 − y1²) y2 − y1, for benchmarks.
- :func:`torricelli_tanks` — two cascaded tanks (Torricelli outflows, a law + RBF slot, an
  output equation) written with the Python API: the twin of the model file
  ``tests/support/torricelli.toml``, for comparing the two paths.
- :func:`cascaded_tanks` — two tanks in series (Torricelli outflows), one pump voltage, the
  Cascaded Tanks benchmark's physics (Schoukens & Noël 2017); optionally the upper tank's
  outflow as a slot of one or more inputs, for training modules through the dynamics.
"""

from __future__ import annotations

import numpy as np
import sympy as sp

from semidae.core.numerics.dae import Variable
from semidae.core.kernels.symbolic import Constant, Slot, SymbolicDAE
from semidae.core.modules.laws import ExpressionLaw


def _vars(names: str, kind: str):
    syms = sp.symbols(names, real=True)
    syms = syms if isinstance(syms, tuple) else (syms,)
    return [(Variable(str(s), f"{s}", "1", 1.0, f"{kind} {s}"), s) for s in syms], syms


def closed_form_index2(baumgarte: float = 2.0) -> SymbolicDAE:
    """The index-2 problem with closed-form solution; y(0) = (1, 1), z(0) = 1."""
    t = sp.Symbol("t", real=True)
    yv, (y1, y2) = _vars("y1 y2", "state")
    zv, (z,) = _vars("z", "algebraic")
    return SymbolicDAE(
        name="closed_form_index2", time=t, states=yv, algebraic=zv, controls=[], constants=[],
        rhs=[y1 * y2**2 * z**2, y1**2 * y2**2 - 3 * y2**2 * z],
        constraint=[y1**2 * y2 - 1], baumgarte=baumgarte, cache_key=f"closed_form_index2|k={baumgarte}",
    )


def closed_form_index2_solution(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact y (len(t), 2) and z (len(t), 1)."""
    t = np.asarray(t, dtype=float)
    return np.stack([np.exp(t), np.exp(-2 * t)], axis=-1), np.exp(2 * t)[..., None]


def robertson() -> SymbolicDAE:
    """Robertson as index 1: y1' = −k1 y1 + k3 y2 y3, y2' = k1 y1 − k3 y2 y3 − k2 y2², 0 = y1 + y2 + y3 − 1."""
    t = sp.Symbol("t", real=True)
    yv, (y1, y2) = _vars("y1 y2", "concentration")
    zv, (y3,) = _vars("y3", "concentration")
    k1, k2, k3 = sp.symbols("k1 k2 k3", real=True)
    consts = [Constant("k1", k1, 0.04, "1/s"), Constant("k2", k2, 3e7, "1/s"), Constant("k3", k3, 1e4, "1/s")]
    return SymbolicDAE(
        name="robertson", time=t, states=yv, algebraic=zv, controls=[], constants=consts,
        rhs=[-k1 * y1 + k3 * y2 * y3, k1 * y1 - k3 * y2 * y3 - k2 * y2**2],
        algebraic_equations=[y1 + y2 + y3 - 1], cache_key="robertson",
    )


#: published values at t = 40 and t = 4e5 (docs/vehicle.md, 10 significant digits)
ROBERTSON_REFERENCE = {
    40.0: (0.7158270687, 9.185534765e-6, 0.2841637457),
    4e5: (4.938274521e-3, 1.984994088e-8, 0.9950617056),
}


def chemical_akzo_nobel() -> SymbolicDAE:
    """Chemical Akzo Nobel, t in [0, 180] (Mazzia & Magherini, Test Set for IVP Solvers)."""
    t = sp.Symbol("t", real=True)
    yv, ys = _vars("y1 y2 y3 y4 y5", "concentration")
    zv, (y6,) = _vars("y6", "concentration")
    y1, y2, y3, y4, y5 = ys
    names = ("k1", "k2", "k3", "k4", "K", "klA", "Ks", "pCO2", "H")
    values = (18.7, 0.58, 0.09, 0.42, 34.4, 3.3, 115.83, 0.9, 737.0)
    syms = sp.symbols(" ".join(names), real=True)
    k1, k2, k3, k4, K, klA, Ks, pCO2, Hc = syms
    r1 = k1 * y1**4 * sp.sqrt(y2)
    r2 = k2 * y3 * y4
    r3 = k2 / K * y1 * y5
    r4 = k3 * y1 * y4**2
    r5 = k4 * y6**2 * sp.sqrt(y2)
    F_in = klA * (pCO2 / Hc - y2)
    return SymbolicDAE(
        name="chemical_akzo_nobel", time=t, states=yv, algebraic=zv, controls=[],
        constants=[Constant(n, s, v, "") for n, s, v in zip(names, syms, values)],
        rhs=[-2 * r1 + r2 - r3 - r4, -r1 / 2 - r4 - r5 / 2 + F_in, r1 - r2 + r3, -r2 + r3 - 2 * r4, r2 - r3 + r5],
        algebraic_equations=[Ks * y1 * y4 - y6], cache_key="chemakzo",
    )


AKZO_Y0 = np.array([0.444, 0.00123, 0.0, 0.007, 0.0])
AKZO_Z0 = np.array([115.83 * 0.444 * 0.007])
AKZO_REFERENCE_T180 = np.array([
    0.1150794920661702, 0.1203831471567715e-2, 0.1611562887407974,
    0.3656156421249283e-3, 0.1708010885264404e-1, 0.4873531310307455e-2,
])


def van_der_pol(mu: float = 1000.0) -> SymbolicDAE:
    """Van der Pol y1' = y2, y2' = μ (1 − y1²) y2 − y1 as an ODE (no algebraic variables); y(0) = (2, 0)."""
    t = sp.Symbol("t", real=True)
    yv, (y1, y2) = _vars("y1 y2", "state")
    m = sp.Symbol("mu", real=True)
    return SymbolicDAE(
        name="van_der_pol", time=t, states=yv, algebraic=[], controls=[],
        constants=[Constant("mu", m, float(mu), "1")],
        rhs=[y2, m * (1 - y1**2) * y2 - y1], cache_key="van_der_pol",
    )


def torricelli_tanks() -> SymbolicDAE:
    """x1' = −(k1 √x1 + Δ(x1)) + k4 u, x2' = k2 √x1 − k3 √x2, y = x2 + offset (levels in V);
    Δ an RBF network of 10 units on [0, 12] V (weights 0): the outflow slot "outflow"."""
    from semidae.core.modules.laws import NeuralModule
    from semidae.core.modules.rbf import RBFNetwork

    t = sp.Symbol("t", real=True)
    x1, x2, u = (sp.Symbol(n, real=True) for n in ("x1", "x2", "u"))
    k1, k2, k3, k4, offset = (sp.Symbol(n, real=True) for n in ("k1", "k2", "k3", "k4", "offset"))
    delta = sp.Symbol("Delta_outflow", real=True)
    consts = [Constant("k1", k1, 0.05, "V^0.5/s"), Constant("k2", k2, 0.05, "V^0.5/s"),
              Constant("k3", k3, 0.05, "V^0.5/s"), Constant("k4", k4, 0.03, "1/s"), Constant("offset", offset, 0.0, "V")]

    def level(n: str) -> Variable:
        return Variable(n, f"{n}_V", "V", 1.0, "", 12.0, 0.0, 12.0)

    return SymbolicDAE(
        name="cascaded_tanks", time=t, states=[(level("x1"), x1), (level("x2"), x2)], algebraic=[],
        controls=[(Variable("u", "u_V", "V", 1.0, "", 10.0, 0.0, 10.0), u)], constants=consts,
        rhs=[-(k1 * sp.sqrt(x1) + delta) + k4 * u, k2 * sp.sqrt(x1) - k3 * sp.sqrt(x2)],
        slots=[Slot("outflow", delta, (x1,), ("x1",), ((0.0, 12.0),), "V/s")],
        modules={"outflow": NeuralModule(RBFNetwork(10, 0.0, 12.0, output_scale=0.01))},
        outputs=[(Variable("y", "y_V", "V", 1.0, "", 1.0), x2 + offset)])


#: the pump voltage (V) and tank levels (V) the rig's recordings stay in
TANK_LEVEL_RANGE_V = (0.0, 10.0)
PUMP_RANGE_V = (0.0, 10.0)


def cascaded_tanks(outflow_slot: bool = False, slot_inputs: tuple[str, ...] = ("x1",), module=None) -> SymbolicDAE:
    """Torricelli's two tanks: x1' = −k1 √x1 + k4 u, x2' = k2 √x1 − k3 √x2 (levels and u in V, t in s).

    The sensor reads y = x2 (column ``x2_V``). √ of a negative level is outside the law's domain
    (NaN): a simulation whose parameters drain a tank below zero fails, which is what the
    optimizers must survive. With ``outflow_slot`` the upper tank's √x1 becomes the slot
    ``upper_outflow`` (unit √V) of the inputs ``slot_inputs`` (any of "x1", "u"; input ranges
    :data:`TANK_LEVEL_RANGE_V`, :data:`PUMP_RANGE_V`), filled by ``module`` (default: the
    law ``sqrt_level``).
    """
    t = sp.Symbol("t", real=True)
    x1, x2, u = sp.symbols("x1 x2 u", real=True)
    k = sp.symbols("k1 k2 k3 k4", real=True)
    states = [(Variable("x1", "x1_V", "V", 1.0, "upper tank level", 1.0, low=0.0), x1),
              (Variable("x2", "x2_V", "V", 1.0, "lower tank level (the sensor)", 1.0, low=0.0), x2)]
    controls = [(Variable("u", "u_V", "V", 1.0, "pump voltage"), u)]
    defaults = (0.05, 0.05, 0.05, 0.05)
    consts = [Constant(f"k{i + 1}", k[i], v, "√V/s" if i < 3 else "1/s", low=0.0) for i, v in enumerate(defaults)]
    outflow = sp.sqrt(x1)
    slots, modules, key = [], {}, "cascaded_tanks"
    if outflow_slot:
        known = {"x1": (x1, TANK_LEVEL_RANGE_V), "u": (u, PUMP_RANGE_V)}
        unknown = [n for n in slot_inputs if n not in known]
        if unknown or not slot_inputs:
            raise ValueError(f"slot_inputs must be a non-empty choice of {sorted(known)}, got {slot_inputs!r}")
        outflow = sp.Symbol("q_upper", real=True)
        slots = [Slot("upper_outflow", outflow, tuple(known[n][0] for n in slot_inputs), tuple(slot_inputs),
                      tuple(known[n][1] for n in slot_inputs), "√V", "upper tank outflow √x1")]
        modules = {"upper_outflow": module if module is not None else ExpressionLaw("sqrt_level", n_inputs=len(slot_inputs))}
        key = f"cascaded_tanks|slot={','.join(slot_inputs)}"
    return SymbolicDAE(
        name="cascaded_tanks", time=t, states=states, algebraic=[], controls=controls, constants=consts,
        rhs=[-k[0] * outflow + k[3] * u, k[1] * outflow - k[2] * sp.sqrt(x2)], slots=slots, modules=modules,
        cache_key=key,
    )
