"""Exact ties between hypotheses in the model-file diagnosis: a named effect before a generic term.

When the model makes two hypotheses observationally equivalent (the pendulum's g enters vy' as a
constant, so ``constant:g`` and ``additive:vy`` predict the same to LM's tolerance: ΔBIC 4e-12 in
``benchmarks/bench_diagnose_models.py``), the BIC order between them is rounding; the diagnosis
states the named one (and reports the ambiguity). Outside a tie (ΔBIC above
``EXACT_TIE_BIC · max(1, |BIC|)``) the BIC order stands.
"""

from __future__ import annotations

from types import SimpleNamespace

from semidae.core.diagnose import model_diagnosis as md


def _fit(kind: str, bic: float):
    hyp = SimpleNamespace(kind=kind, id=f"{kind}:x")
    return SimpleNamespace(terms=[SimpleNamespace(hyp=hyp)], bic=lambda K, b=bic: b, kind=kind)


def _order(*fits):
    return [f.kind for f in md.named_first_in_ties(sorted(fits, key=lambda f: f.bic(0)), 100)]


def test_a_named_effect_goes_first_in_an_exact_tie():
    b = 1234.5
    assert _order(_fit("additive", b), _fit("constant", b + 4e-12), _fit("sensor_bias", b + 50)) == \
        ["constant", "additive", "sensor_bias"]
    # two named effects tied, and two generic ones: their BIC order is kept
    assert _order(_fit("control_bias", b), _fit("constant", b + 1e-11), _fit("formula", b + 2e-11)) == \
        ["control_bias", "constant", "formula"]
    assert _order(_fit("formula", b), _fit("additive_neural", b + 1e-12)) == ["formula", "additive_neural"]


def test_outside_a_tie_the_bic_order_stands():
    b = 1234.5
    tol = md.EXACT_TIE_BIC * b
    assert _order(_fit("additive", b), _fit("constant", b + 10 * tol)) == ["additive", "constant"]
    assert _order(_fit("additive", b), _fit("constant", b + 0.5 * tol)) == ["constant", "additive"]
    assert _order(_fit("constant", b)) == ["constant"]
