"""Readable names for the identifiers of a diagnosis report: channels with units, state
equations, drivers of a mismatch. Used by report.html and the one-page figure; the dashboard
has the same words in ``static/js/labels.js``.

``tau`` as a driver is the elapsed time t − t₀ since the first sample; it is written so, never
as τ, which in this project is the amplitude of the paper's lift failure.
"""
from __future__ import annotations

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
