"""Readable names for the identifiers of a diagnosis report: channels with units, state
equations, drivers of a mismatch. Used by report.html and the one-page figure; the dashboard
has the same words in ``static/js/labels.js``.

``tau`` as a driver is the elapsed time t − t₀ since the first sample; it is written so, never
as τ, which in this project is the amplitude of the paper's lift failure.
"""
from __future__ import annotations

import re

#: CSV column -> (symbol, unit)
CHANNELS = {"t": ("t", "s"), "alpha_deg": ("α", "deg"), "H_m": ("H", "m"), "xi_deg": ("ξ", "deg"),
            "lambda_deg": ("λ", "deg"), "V_mps": ("V", "m/s"), "gamma_deg": ("γ", "deg"), "A_deg": ("A", "deg"),
            "beta_deg": ("β", "deg")}
#: model variable -> symbol
VARIABLES = {"H": "H", "xi": "ξ", "lambda": "λ", "V": "V", "gamma": "γ", "A": "A", "alpha": "α", "beta": "β",
             "q": "q", "alpha_flown": "α flown"}
#: the one time convention of the diagnosis outputs
TIME_AXIS = "t − t₀ (s, t₀ = first sample)"


def channel_symbol(channel: str) -> str:
    return CHANNELS.get(channel, (channel, ""))[0]


def channel_unit(channel: str) -> str:
    return CHANNELS.get(channel, (channel, ""))[1]


def channel_label(channel: str) -> str:
    """``"A (deg)"`` for ``A_deg``; unknown names unchanged."""
    sym, unit = CHANNELS.get(channel, (channel, ""))
    return f"{sym} ({unit})" if unit else sym


def equation_label(state: str) -> str:
    """The equation of a state: ``"ξ′"`` for ``xi``."""
    return f"{VARIABLES[state]}′" if state in VARIABLES else str(state)


def driver_label(driver: str) -> str:
    if driver == "tau":
        return "elapsed time t − t₀"
    if driver == "q":
        return "dynamic pressure q"
    return VARIABLES.get(driver, str(driver))


def unit_text(unit: str | None) -> str:
    """A unit for a table cell: ``"1"`` reads as dimensionless."""
    if unit in (None, "", "1"):
        return "dimensionless"
    return str(unit)


#: a fitted parameter of the vehicle's diagnosis (:func:`semidae.core.diagnose.effects.physical_parameters`)
#: -> its readable name; the unit stays in the entry's ``unit``
PARAMETERS = {
    "C_L_scale": "lift coefficient C_L, times nominal",
    "tau": "ripple amplitude τ of C_L",
    "frequency": "ripple frequency ω",
    "C_D0": "zero-lift drag coefficient C_D0",
    "k_D": "drag coefficient k_D of |sin α|³",
    "rho0": "sea-level density ρ0",
    "scale_height": "density scale height",
    "J2": "gravity's J2 coefficient",
    "earth_rotation_rate": "Earth's rotation rate Ω",
    "rotation_scale": "rotation rate, times Earth's",
    "time_constant": "actuator time constant T",
    "aero_scale": "lift and drag, times nominal",
    "reference_area": "reference area S",
    "onset_s": "onset",
    "delay_s": "delay",
}

#: hypothesis kind of a model-file diagnosis (:mod:`semidae.core.diagnose.hypotheses`) -> the
#: readable name of what it fits, ``{}`` the model name it acts on
FILE_PARAMETERS = {
    "additive": "constant term in {}′",
    "sensor_bias": "bias of the {} sensor",
    "sensor_scale": "scale error of the {} sensor",
    "sensor_saturation_high": "upper limit of the {} sensor",
    "sensor_saturation_low": "lower limit of the {} sensor",
    "control_bias": "bias of the control {}",
    "control_lag": "lag time constant of the control {}",
}


def parameter_label(name: str) -> str:
    """The readable name of a vehicle diagnosis' fitted parameter: ``"bias of A (deg)"`` for
    ``bias_A_deg``, :data:`PARAMETERS` for the others, a formula's own symbols unchanged."""
    if name.startswith("bias_") and name[5:] in CHANNELS:
        return f"bias of {channel_symbol(name[5:])}"
    return PARAMETERS.get(name, name)


def file_parameter_label(name: str, kind: str, target: str, constant_description: str = "") -> str:
    """The readable name of a model-file diagnosis' fitted parameter ``name`` of a hypothesis of
    ``kind`` acting on ``target``: a file constant by its description (``"h: heat transfer
    coefficient"``), the added quantities by what they are (:data:`FILE_PARAMETERS`), onset and
    delay as :data:`PARAMETERS` says; otherwise the name."""
    if name in ("onset_s", "delay_s"):
        return PARAMETERS[name]
    if kind in FILE_PARAMETERS:
        return FILE_PARAMETERS[kind].format(target)
    return f"{name}: {constant_description}" if constant_description else name


def candidate_title(candidate_id: str) -> str:
    """A hypothesis id as the explanations are titled: ``lift_coefficient:ripple`` -> "lift
    coefficient (ripple)", ``sensor_bias:T_meas`` -> "sensor bias (T_meas)"."""
    kind, sep, target = str(candidate_id).partition(":")
    return f"{kind.replace('_', ' ')} ({target})" if sep else kind.replace("_", " ")


def holdout_label(name, index: int) -> str:
    """A holdout's row label: its name, or "holdout k" (1-based) when the name is a stored
    recording's hex id, which means nothing to a reader."""
    text = str(name or "")
    if not text or re.fullmatch(r"[0-9a-f]{8,}", text):
        return f"holdout {index + 1}"
    return f"holdout {text}"
