"""What every fitting objective shares: recordings simulated in batches, the model left as it was.

:class:`RecordingsObjective` is the base of the training objective
(:class:`semidae.core.learning.train.Objective`) and of the diagnosis' hypotheses
(:class:`semidae.core.diagnose.residuals.HypothesisObjective`). Both simulate a model over several
recordings and stack weighted residual rows; the base gives them

- the batches: recordings of equal length and step are simulated in one call
  (:func:`simulation_groups`), and the observed channels (:attr:`channels`);
- the parameters for one evaluation (:meth:`RecordingsObjective.evaluating`): θ's model part is
  put into the model for the simulation and the values the model had are put back afterwards,
  so evaluating an objective never changes the caller's model (a fit leaves its result in the
  model only when asked: ``Objective.use``, ``HypothesisObjective.set_theta``);
- the data rows with their robust weights (:meth:`RecordingsObjective.weighted_data_rows`).
"""

from __future__ import annotations

import contextlib
from typing import Sequence

import numpy as np

from semidae.core.numerics.dae import ParameterSelection
from semidae.core.kernels.symbolic import SymbolicDAE


def simulation_groups(recordings: Sequence) -> list[list[int]]:
    """Indices of the recordings that can share one batched simulation: same number of steps and
    same step (to 1e-12 s) and the same grid of controls within a step (``within``, a fractional
    control delay's), in order of first appearance."""
    groups: dict[tuple, list[int]] = {}
    for i, r in enumerate(recordings):
        groups.setdefault((r.n_steps, round(r.dt_s, 12), getattr(r, "within", 1)), []).append(i)
    return list(groups.values())


@contextlib.contextmanager
def parameters_kept(model: SymbolicDAE, selection: ParameterSelection):
    """The ``with`` block may set ``selection``'s parameters of ``model`` (module weights,
    constants); their values from before the block are put back when it ends, also on an error."""
    saved = model.parameter_vector(selection)
    try:
        yield model
    finally:
        model.set_parameter_vector(selection, saved)


class RecordingsObjective:
    """Base of the objectives that simulate ``self.model`` over recordings (see the module docstring).

    A subclass calls :meth:`_group_recordings` once its recordings are known, and simulates inside
    :meth:`evaluating`.
    """

    model: SymbolicDAE

    def _group_recordings(self, recordings: Sequence) -> None:
        """Set :attr:`channels` (sorted observed channels) and the simulation batches."""
        self.channels = sorted({c for r in recordings for c in r.observed})
        self._groups = simulation_groups(recordings)

    def evaluating(self, selection: ParameterSelection, theta_model: np.ndarray | None = None):
        """Context: the model at ``theta_model`` (P_model,) — or at what the block sets — for the
        block, at its previous values after it (:func:`parameters_kept`)."""
        kept = parameters_kept(self.model, selection)
        if theta_model is None:
            return kept

        @contextlib.contextmanager
        def at():
            with kept as model:
                model.set_parameter_vector(selection, theta_model)
                yield model
        return at()

    @staticmethod
    def weighted_data_rows(rs: list[np.ndarray], Js: list[np.ndarray] | None,
                           row_weight: np.ndarray | None) -> tuple[list[np.ndarray], list[np.ndarray] | None]:
        """The data rows of :func:`semidae.core.learning.train.weighted_rows` times the √ robust
        weight of each row (n_data,) when one is set (one block each then); unchanged otherwise.
        ``Js`` is None or [] without a Jacobian."""
        if row_weight is None:
            return rs, Js
        rs = [np.concatenate(rs) * row_weight]
        if Js:  # [] without a Jacobian
            Js = [np.concatenate(Js, axis=0) * row_weight[:, None]]
        return rs, Js
