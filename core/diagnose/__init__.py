"""Mismatch diagnosis (issue 4): locate a model–data mismatch, name the missing physics, model it.

Public entry points (:mod:`semidae.core.diagnose.api`): ``diagnose(recordings, holdouts=(), description=None,
progress=None) -> dict``, ``diagnose_to_dir(paths, out_dir, holdouts=(), model=None)`` and
``diagnose_task(params, out_dir, progress)`` for :mod:`semidae.core.interfaces.tasks`. Modules: residuals (noise
estimate, segmented RTRL objective with onsets), effects (the library), locate (linearised score
tests, onset profiles, equation × time map, drivers), detect (the two stated tests), select
(stepwise selection, ambiguity, separating experiments), neural (fallback correction), report
(report.json / report.html / model.json / holdout CSVs).
"""
