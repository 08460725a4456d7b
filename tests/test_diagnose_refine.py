"""Evaluation runs of a model-file diagnosis retried with finer integrator steps on a stage
Newton failure (core/diagnose/model_diagnosis.py: _or_failed), and reported as failed beyond."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from semidae.core.diagnose import model_diagnosis as md
from semidae.core.numerics.dae import NewtonError


def _fit(substeps: int):
    return SimpleNamespace(fm=SimpleNamespace(model=SimpleNamespace(substeps=substeps)))


def _recs():
    return [SimpleNamespace(observed={"y_V": np.zeros(5)})]


def test_a_newton_failure_is_retried_with_more_substeps():
    tried = []

    def run(f, recs, *, refine):
        tried.append(refine)
        if refine < 4:
            raise NewtonError("stage Newton iteration failed")
        return {"y_V": {"rmse": 0.1, "rms_noise_units": 1.0, "samples": 5}}, [{"y_V": np.zeros(5)}]

    errs, _ = md._or_failed(run, _fit(2), _recs())
    assert tried == [1, 2, 4]
    assert errs["y_V"]["rmse"] == 0.1 and errs["y_V"]["substeps"] == 8  # the file's 2 times 4


def test_beyond_the_most_refinement_the_run_is_reported_failed():
    tried = []

    def run(f, recs, *, refine):
        tried.append(refine)
        raise NewtonError("contraction rate 1")

    errs, preds = md._or_failed(run, _fit(1), _recs())
    assert tried == [1, 2, 4, md.MAX_REFINE]
    assert errs["y_V"]["rmse"] == float("inf") and "also at 8 times" in errs["y_V"]["failed"]
    assert np.isnan(preds[0]["y_V"]).all()


def test_other_failures_are_not_retried():
    tried = []

    def run(f, recs, *, refine):
        tried.append(refine)
        raise FloatingPointError("overflow")

    errs, _ = md._or_failed(run, _fit(1), _recs())
    assert tried == [1] and errs["y_V"]["failed"].startswith("FloatingPointError")
