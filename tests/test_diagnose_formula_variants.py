"""Which formula a neural term becomes (``model_neural.formula_of``'s variants).

The aircraft's extra drag −2e-3 (V − 50)² m/s² (the model-file sweep's ``additive`` case) was
kept as a network (holdout 1.87 σ of the noise) on seed 1, whose located drivers are derived
quantities (the dynamic pressure ρV²/2 and the drag): over them the library needs roots and cross
terms, among which the network's wiggles pick. Seed 2's drivers (V, q) gave c0 + a1 cos(ω V)
with the cosine's crest at 50 m/s, a parabola there with its curvature 8 % off. Now a quadratic
in the drivers' own variables is a variant, and of variants within a BIC difference of 2 the one
without fitted knees, rates or frequencies is kept.
"""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from semidae.core.data.model_truth import recording
from semidae.core.diagnose.model_diagnosis import diagnose_model
from semidae.core.diagnose.model_neural import BIC_RESOLUTION, simplest_within
from semidae.core.models import model_edit as me

AIRCRAFT = Path(__file__).resolve().parents[1] / "examples" / "aircraft" / "aircraft.toml"


def _fit(bic: float, *params: str):
    hyp = SimpleNamespace(kind="formula", params=[SimpleNamespace(name=p) for p in params])
    return SimpleNamespace(bic=lambda K: bic, terms=[SimpleNamespace(hyp=hyp)])


def test_of_formulas_the_data_cannot_tell_apart_the_one_without_fitted_frequencies_is_kept():
    cos = ("whole", _fit(2279.39, "delta_V_c0", "delta_V_a1", "delta_V_omega"), {})
    quad = ("quadratic", _fit(2279.42, "delta_V_c0", "delta_V_a1", "delta_V_a2"), {})
    assert simplest_within([cos, quad], 600)[0] == "quadratic"
    far = ("quadratic", _fit(2279.39 + BIC_RESOLUTION + 0.01, "delta_V_c0", "delta_V_a1", "delta_V_a2"), {})
    assert simplest_within([cos, far], 600)[0] == "whole"  # beyond the resolution the BIC decides
    small = ("line", _fit(2279.5, "delta_V_c0", "delta_V_a1"), {})
    assert simplest_within([cos, quad, small], 600)[0] == "line"  # then the fewest parameters


def test_an_extra_drag_through_derived_drivers_is_named_as_the_quadratic_in_speed_it_is(built):
    """Seed 1 of the sweep: the formula is c0 + a1 V + a2 V² over the speed the dynamic pressure
    and the drag are made of; each coefficient within 3σ of −2e-3 (V − 50)² expanded."""
    fm = built.model_file(AIRCRAFT)
    truth = me.add_term(fm.spec, "V", "-2e-3*(V - 50)**2")

    def rec(seed, name):
        rng = np.random.default_rng(seed)
        u = np.repeat(1.35 + rng.uniform(-2.5, 2.5, 600 // 20 + 2), 20)[:601, None]
        return recording(truth, fm, u, seed + 1000, name)

    rep = diagnose_model(fm, [rec(1, "est")], [rec(501, "holdout")])
    (e,) = rep["explanation"]
    assert e["effect"] == "formula:V", rep["selection_path"]
    assert rep["formula"]["library"] == "a quadratic in the drivers' own variables", rep["formula"]["variants"]
    formula = e["description"].split("as the formula delta_V = ")[1].split(":")[0]
    powers = {}  # coefficient -> power of V
    for term in formula.split(" + "):
        name, _, rest = term.partition("*")
        powers[name] = 0 if not rest else 2 if rest == "V**2" else 1 if rest == "V" else None
    assert sorted(powers.values()) == [0, 1, 2], formula
    truth_by_power = {0: -5.0, 1: 0.2, 2: -2e-3}  # -2e-3 (V - 50)^2 expanded
    for name, k in powers.items():
        v = e["parameters"][f"delta_V_{name}"]
        assert abs(v["value"] - truth_by_power[k]) < 3 * v["std"], (name, v, truth_by_power[k])
    err = rep["fit"]["holdouts"][0]["errors_noise_units"]
    assert np.sqrt(np.mean([c["corrected"] ** 2 for c in err.values()])) < 1.2, err
