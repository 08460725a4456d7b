"""A model file's parsed summary as JSON: what a form or a plot needs to know about a model.

:func:`model_summary` lists, from a built :class:`~semidae.core.models.model_builder.FileModel`,
every variable (states, algebraic variables, controls, outputs: name, unit, CSV column, typical
magnitude, valid range, sensor σ, description), the constants (value, unit, bounds), the slots
(unit, inputs with their ranges, law, neural module), the alternatives and the integrator. All
numbers are in the file's (boundary) units, as the user wrote them. The service answers
``GET /api/models`` with it and the dashboard builds its forms from it.
"""

from __future__ import annotations

import math

from semidae.core.models.model_file import InitialValue, column_name


def _finite(x):
    return float(x) if x is not None and math.isfinite(x) else None


def _variable(name: str, spec, kind: str, sigma: dict[str, float]) -> dict:
    column = column_name(name, spec)
    return {"name": name, "kind": kind, "unit": spec.unit, "column": column, "description": spec.description,
            "typical": _finite(spec.typical), "range": list(spec.range) if spec.range is not None else None,
            "sigma": sigma.get(column)}


def model_summary(fm) -> dict:
    """JSON summary of a file model (see the module docstring); boundary units throughout."""
    spec = fm.spec
    states = []
    for n, s in spec.states.items():
        init = spec.initial_state[n]
        init = init if isinstance(init, InitialValue) else InitialValue(value=init)
        states.append({**_variable(n, s, "state", fm.sigma), "initial": init.value, "estimate": init.estimate,
                       "prior_sigma": init.sigma})
    slots = []
    for n, s in spec.slots.items():
        slots.append({"name": n, "unit": s.unit, "description": s.description, "law": s.law,
                      "neural": None if s.neural is None else {
                          "type": s.neural.type, "hidden": s.neural.hidden, "centers": s.neural.centers,
                          "trained": s.neural.weights is not None},
                      "trainable": s.neural is not None,
                      "inputs": [{"name": i, "expression": inp.expression or i, "range": list(inp.range)}
                                 for i, inp in s.inputs.items()]})
    return {
        "name": spec.name,
        "description": spec.description,
        "states": states,
        "algebraic": [_variable(n, s, "algebraic", fm.sigma) for n, s in spec.algebraic.items()],
        "controls": [_variable(n, s, "control", fm.sigma) for n, s in spec.controls.items()],
        "outputs": [_variable(n, s, "output", fm.sigma) for n, s in spec.outputs.items()],
        "constants": [{"name": n, "value": c.value, "unit": c.unit, "description": c.description,
                       "bounds": list(c.bounds) if c.bounds is not None else None} for n, c in spec.constants.items()],
        "slots": slots,
        "alternatives": [{"name": a, "description": alt.description,
                          "parameters": [{"name": p, "value": c.value, "unit": c.unit} for p, c in alt.parameters.items()],
                          "adds_to": list(alt.add)} for a, alt in spec.alternatives.items()],
        "alternatives_on": list(fm.alternatives),
        "integrator": {"dt_s": spec.integrator.dt_s, "stages": spec.integrator.stages, "form": fm.setup.form,
                       "t0_s": spec.integrator.t0_s},
        "index": "ode" if fm.model.n_z == 0 else ("index2" if fm.model.constraint is not None else "index1"),
        "observable": [c for c in (v.column for v in (*fm.model.variables[0], *fm.model.variables[1],
                                                      *fm.model.output_variables)) if c in fm.sigma],
    }
