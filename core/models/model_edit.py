"""Pure edits of a validated model file: each returns a new :class:`ModelFile`, never mutates.

The diagnosis (:mod:`semidae.core.diagnose.hypotheses`) writes every hypothesis as such an edit,
so a fitted hypothesis is ordinary model-file content (docs/model-file.md) and the corrected
model is a model file a user can read, train and simulate.

Expressions are rewritten on their syntax tree: the text is parsed with :func:`ast.parse` exactly
as :mod:`semidae.core.kernels.expressions` parses it (``"(" + text + "\\n)"`` in eval mode), the
``Name`` nodes of the substituted symbols are replaced by the parsed replacement, and the tree is
written back with :func:`ast.unparse`. Nothing is evaluated; the edited document is validated
again (:func:`semidae.core.models.model_file.validate_model_file`), so an edit that breaks the file
raises :class:`~semidae.core.models.model_file.ModelFileError` naming the key.

Inside a slot's ``law`` the slot's input names are local (they stand for the inputs); a
substitution of such a name changes the input's ``expression`` instead, so the law keeps its
meaning.
"""

from __future__ import annotations

import ast
from typing import Mapping

from semidae.core.models.model_file import ModelFile, column_name, validate_model_file


# ------------------------------------------------------------------------------ expressions
def _parse(text: str) -> ast.expr:
    return ast.parse("(" + text + "\n)", mode="eval").body


class _Replace(ast.NodeTransformer):
    def __init__(self, mapping: Mapping[str, ast.expr]):
        self.mapping = mapping

    def visit_Name(self, node: ast.Name) -> ast.AST:
        rep = self.mapping.get(node.id)
        if rep is None:
            return node
        return ast.copy_location(_Replace({}).visit(_clone(rep)), node)

    def visit_Call(self, node: ast.Call) -> ast.AST:  # function names (sqrt, where) are never substituted
        node.args = [self.visit(a) for a in node.args]
        return node


def _clone(node: ast.expr) -> ast.expr:
    return _parse(ast.unparse(node))


def substitute_expression(text: str, mapping: Mapping[str, str]) -> str:
    """``text`` with every name in ``mapping`` replaced by its (parenthesised) expression.

    >>> substitute_expression("-k1*sqrt(x1) + k4*u", {"u": "u_f"})
    '-k1 * sqrt(x1) + k4 * u_f'
    """
    if not mapping:
        return text
    tree = _parse(text)
    parsed = {k: _parse(v) for k, v in mapping.items()}
    return ast.unparse(_Replace(parsed).visit(tree))


def names_in(text: str) -> set[str]:
    """The variable names an expression uses (function names excluded)."""
    tree = _parse(text)
    funcs = {id(n.func) for n in ast.walk(tree) if isinstance(n, ast.Call)}
    return {n.id for n in ast.walk(tree) if isinstance(n, ast.Name) and id(n) not in funcs}


def lone_name(text: str) -> str | None:
    """The name an expression is, alone or negated (``v``, ``-v``, ``(v)``), else None.

    >>> lone_name("-vx"), lone_name("k*x")
    ('vx', None)
    """
    tree = _parse(text)
    if isinstance(tree, ast.UnaryOp) and isinstance(tree.op, (ast.USub, ast.UAdd)):
        tree = tree.operand
    return tree.id if isinstance(tree, ast.Name) else None


# ------------------------------------------------------------------------------ document helpers
def _doc(spec: ModelFile) -> dict:
    return spec.model_dump(mode="json", exclude_none=True)


def _done(doc: dict) -> ModelFile:
    return validate_model_file(doc)


def _expression_sites(doc: dict):
    """(container, key, local names) of every expression of the document."""
    for s in doc["states"].values():
        yield s, "derivative", set()
    for o in doc.get("outputs", {}).values():
        yield o, "equation", set()
    for group in ("algebraic_equations", "constraints", "definitions"):
        for n in list(doc.get(group, {})):
            yield doc[group], n, set()
    for slot in doc.get("slots", {}).values():
        if slot.get("law") is not None:
            yield slot, "law", set(slot["inputs"])
    for alt in doc.get("alternatives", {}).values():
        for group in ("add", "substitute", "scale"):
            for target in list(alt.get(group, {})):
                yield alt[group], target, set()
        for slot in list(alt.get("law", {})):
            yield alt["law"], slot, set(doc.get("slots", {}).get(slot, {}).get("inputs", {}))
        for st in alt.get("states", {}).values():
            yield st, "derivative", set()


def substitute(spec: ModelFile, mapping: Mapping[str, str]) -> ModelFile:
    """Replace symbols (constants, states, controls, ...) by expressions in every expression of the file.

    ``mapping``: name -> expression text, e.g. ``{"k1": "(k1 + d_k1*where(t >= t_on, 1, 0))"}``.
    A slot input without an ``expression`` that is substituted gets the replacement as its
    expression (its name stays the law's local name)."""
    doc = _doc(spec)
    for box, key, local in _expression_sites(doc):
        m = {k: v for k, v in mapping.items() if k not in local}
        box[key] = substitute_expression(box[key], m)
    for slot in doc.get("slots", {}).values():
        for name, inp in slot["inputs"].items():
            text = inp.get("expression", name)
            new = substitute_expression(text, mapping)
            if new != ast.unparse(_parse(text)) or "expression" in inp:
                inp["expression"] = new
    return _done(doc)


def add_parameter(spec: ModelFile, name: str, value: float, unit: str = "1", description: str = "",
                  bounds: tuple[float, float] | None = None) -> ModelFile:
    """A new constant ``name`` (``value`` in ``unit``; optional admissible ``bounds``)."""
    doc = _doc(spec)
    entry = {"value": float(value), "unit": unit, "description": description}
    if bounds is not None:
        entry["bounds"] = [float(bounds[0]), float(bounds[1])]
    doc.setdefault("constants", {})[name] = entry
    return _done(doc)


def add_term(spec: ModelFile, target: str, term: str) -> ModelFile:
    """``term`` added to the derivative of state ``target``, to the equation of output ``target``,
    to definition ``target`` or to algebraic equation ``target`` (0 = G + term)."""
    doc = _doc(spec)
    if not any(target in doc.get(k, {}) for k in ("states", "outputs", "definitions", "algebraic_equations")):
        raise ValueError(f"add_term: {target!r} is not a state, an output, a definition or an algebraic "
                         f"equation of {spec.name}")
    box, key = _equation_site(doc, target)
    box[key] = f"{box[key]} + ({term})"
    return _done(doc)


def scale_output(spec: ModelFile, output: str, factor: str) -> ModelFile:
    """The equation of ``output`` multiplied by ``factor`` (an expression, e.g. ``"(1 + s_y)"``)."""
    doc = _doc(spec)
    if output not in doc.get("outputs", {}):
        raise ValueError(f"scale_output: {output!r} is not an output of {spec.name}")
    o = doc["outputs"][output]
    o["equation"] = f"({factor})*({o['equation']})"
    return _done(doc)


def add_state(spec: ModelFile, name: str, derivative: str, initial: float, *, unit: str = "1",
              description: str = "", range: tuple[float, float] | None = None, estimate: bool = False,
              sigma: float | None = None, column: str | None = None) -> ModelFile:
    """A new state with its derivative and initial value (estimated per recording when ``estimate``)."""
    doc = _doc(spec)
    st = {"unit": unit, "description": description, "derivative": derivative}
    if range is not None:
        st["range"] = [float(range[0]), float(range[1])]
    if column is not None:
        st["column"] = column
    doc["states"][name] = st
    init: dict = {"value": float(initial), "estimate": bool(estimate)}
    if sigma is not None:
        init["sigma"] = float(sigma)
    doc["initial_state"][name] = init
    return _done(doc)


def measure_state(spec: ModelFile, name: str, output: str) -> ModelFile:
    """A directly recorded state or algebraic variable ``name`` read through a sensor: a new
    output ``output`` = ``name`` takes over its CSV column (and its σ); the variable's own column
    becomes ``<column>_model``, which no recording holds. The model is unchanged; sensor edits
    (:func:`add_term`, :func:`scale_output`) then act on the output."""
    doc = _doc(spec)
    group = "states" if name in doc["states"] else "algebraic" if name in doc.get("algebraic", {}) else None
    if group is None:
        raise ValueError(f"measure_state: {name!r} is not a state or an algebraic variable of {spec.name}")
    var = doc[group][name]
    column = column_name(name, getattr(spec, group)[name])
    out = {"unit": var.get("unit", "1"), "column": column, "equation": name,
           "description": f"recorded {var.get('description') or name}"}
    for key in ("typical", "range", "sigma"):
        if key in var:
            out[key] = var[key]
    var.pop("sigma", None)
    var["column"] = f"{column}_model"
    doc.setdefault("outputs", {})[output] = out
    return _done(doc)


def set_slot(spec: ModelFile, name: str, slot: dict) -> ModelFile:
    """Add slot ``name`` or replace it (``slot``: a slot table as in the file: description, unit,
    inputs {name: {range[, expression]}}, law and/or neural)."""
    doc = _doc(spec)
    doc.setdefault("slots", {})[name] = slot
    return _done(doc)


def correct_slot(spec: ModelFile, name: str, neural: dict) -> ModelFile:
    """A law slot becomes law + neural correction (``neural``: the NeuralSpec table; it starts at zero)."""
    doc = _doc(spec)
    slot = doc.get("slots", {}).get(name)
    if slot is None or slot.get("law") is None:
        raise ValueError(f"correct_slot: {name!r} is not a slot with a law in {spec.name}")
    slot["neural"] = neural
    return _done(doc)


def apply_alternative(spec: ModelFile, name: str) -> ModelFile:
    """The declared alternative ``name`` written into the model; it leaves the list of alternatives.

    In the order of :class:`~semidae.core.models.model_file.AlternativeSpec`: its parameters
    become constants; ``substitute`` replaces symbols in every expression the file already has
    (:func:`substitute`; slot inputs included); ``law`` replaces slot laws; ``scale`` multiplies
    a state's derivative, an output's equation or a definition by its factor; ``add`` adds terms
    to derivatives or outputs; ``states`` become states with their initial values. The
    alternative's own expressions are written in as given."""
    doc = _doc(spec)
    alt = doc.get("alternatives", {}).pop(name, None)
    if alt is None:
        raise ValueError(f"apply_alternative: {name!r} is not an alternative of {spec.name} "
                         f"(alternatives: {list(spec.alternatives) or 'none'})")
    doc.setdefault("constants", {}).update(alt.get("parameters", {}))
    if alt.get("substitute"):
        doc = _doc(substitute(_done(doc), alt["substitute"]))
    for slot, law in alt.get("law", {}).items():
        doc["slots"][slot]["law"] = law
    for target, factor in alt.get("scale", {}).items():
        box, key = _equation_site(doc, target)
        box[key] = f"({factor})*({box[key]})"
    for target, term in alt.get("add", {}).items():
        box, key = _equation_site(doc, target)
        box[key] = f"{box[key]} + ({term})"
    for n, st in alt.get("states", {}).items():
        init = st.pop("initial")
        st.pop("follows", None)
        doc["states"][n] = st
        doc["initial_state"][n] = init
    return _done(doc)


def _equation_site(doc: dict, target: str) -> tuple[dict, str]:
    """(container, key) of the equation of a state, an output, an algebraic equation or a definition."""
    if target in doc["states"]:
        return doc["states"][target], "derivative"
    if target in doc.get("outputs", {}):
        return doc["outputs"][target], "equation"
    if target in doc.get("algebraic_equations", {}):
        return doc["algebraic_equations"], target
    return doc["definitions"], target


def set_constants(spec: ModelFile, values: Mapping[str, float]) -> ModelFile:
    """Constants set to new values (file units), bounds widened to hold them."""
    doc = _doc(spec)
    for n, v in values.items():
        c = doc["constants"][n]
        c["value"] = float(v)
        if "bounds" in c:
            lo, hi = c["bounds"]
            c["bounds"] = [min(lo, float(v)), max(hi, float(v))]
    return _done(doc)


def set_description(spec: ModelFile, name: str | None = None, description: str | None = None) -> ModelFile:
    """The file's name and description replaced (cut to the schema's lengths)."""
    doc = _doc(spec)
    if name is not None:
        doc["name"] = name[:200]
    if description is not None:
        doc["description"] = description[:5000]
    return _done(doc)
