"""Which formula a neural term becomes (``model_neural.formula_of``'s variants).

The aircraft's extra drag −2e-3 (V − 50)² m/s² (the model-file sweep's ``additive`` case) was
kept as a network (holdout 1.87 σ of the noise) on seed 1, whose located drivers are derived
quantities (the dynamic pressure ρV²/2 and the drag): over them the library needs roots and cross
terms, among which the network's wiggles pick. Seed 2's drivers (V, q) gave c0 + a1 cos(ω V)
with the cosine's crest at 50 m/s, a parabola there with its curvature 8 % off. Now a quadratic
in the drivers' own variables is a variant, and of variants within a BIC difference of 2 the one
without fitted knees, rates or frequencies is kept.

The whole diagnosis of seed 1 (2–3 minutes) is a study in ``benchmarks/bench_diagnose_studies.py``
(``extra_drag``: the formula c0 + a1 V + a2 V², each coefficient within 3σ, from the library "a
quadratic in the drivers' own variables"); the model-file sweep runs both seeds.
"""

from __future__ import annotations

from types import SimpleNamespace

from semidae.core.diagnose.model_neural import BIC_RESOLUTION, simplest_within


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
