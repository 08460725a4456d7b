"""A built model kept on disk, so a warm process needs no SymPy.

Building a model means constructing its SymPy expressions (0.3 s for the vehicle) after importing
SymPy (0.3-0.5 s), although a process whose kernels are all in the cache
(:mod:`semidae.core.kernels.kernel_cache`) only ever evaluates them. :func:`cached_model` stores,
under a key of the model's source (which built-in model or which model-file text, the build
options and the code that builds and prints it), what a built model is at run time: names,
dimensions, units, constants with their bounds, slots with their inputs' names and ranges, the
algebraic forms, the output variables and the structure fingerprint under which its kernels are
stored. A later process gets a :class:`StoredDAE` from it, with the caller's modules and constant
values, and never touches SymPy unless a kernel is missing from the cache: then the symbolic model
is built (``rebuild``) and generates it. Anything that changes the structure changes the key.

The entry is JSON (``$SEMIDAE_CACHE_DIR/models/<key>.json``), written by this package only; a
missing, unreadable or inconsistent entry is rebuilt.
"""

from __future__ import annotations

import json
from typing import Callable, Mapping, Sequence

from semidae.core.kernels import kernel_cache
from semidae.core.kernels.dae_model import Constant, DAEModel, Slot, SlotModule
from semidae.core.numerics.dae import Variable

#: folder of the cache holding model entries
KIND = "models"
#: version of the entry's layout
FORMAT = 1
#: code every stored model depends on besides the kernel printers (relative to ``core/``)
_CODE = ("kernels/dae_model.py", "kernels/stored.py", "numerics/dae.py")
#: attributes only a symbolic model has; asked of a stored one, they build it (SymPy imported)
_SYMBOLIC_ONLY = frozenset({"time", "rhs", "constraint", "algebraic_equations"})


def _variable(v: Variable) -> dict:
    return {"name": v.name, "column": v.column, "unit": v.unit, "scale": v.scale, "description": v.description,
            "typical": v.typical, "low": v.low, "high": v.high}


def model_entry(model: DAEModel) -> dict:
    """What :class:`StoredDAE` needs of ``model`` at run time, as JSON-able data."""
    return {
        "format": FORMAT,
        "name": model.name,
        "states": [[_variable(v), str(s)] for v, s in model.states],
        "algebraic": [[_variable(v), str(s)] for v, s in model.algebraic],
        "controls": [[_variable(v), str(s)] for v, s in model.controls],
        "constants": [{"name": c.name, "symbol": str(c.symbol), "value": c.value, "unit": c.unit,
                       "description": c.description, "low": c.low, "high": c.high} for c in model.constants],
        "slots": [{"name": s.name, "symbol": str(s.symbol), "inputs": [str(e) for e in s.inputs],
                   "input_names": list(s.input_names), "input_ranges": [list(r) for r in s.input_ranges],
                   "unit": s.unit, "description": s.description} for s in model.slots],
        "outputs": [[_variable(v), str(e)] for v, e in model.outputs],
        "baumgarte": model.baumgarte,
        "substeps": int(getattr(model, "substeps", 1)),
        "forms": list(model.forms()),
        "index1_form": model.index1_form,
        "structure_key": model.structure_key(),
        "outputs_tag": model._outputs_tag(),
        "cache_key": model.cache_key,
    }


class StoredDAE(DAEModel):
    """A model rebuilt from :func:`model_entry` data, with the caller's modules and constants.

    Parameters
    ----------
    entry : dict
        :func:`model_entry` of a model of the same structure.
    modules : dict slot name -> SlotModule
    constants : mapping name -> value (SI), optional
        Values replacing the stored ones (every constant the caller knows).
    rebuild : callable () -> SymbolicDAE
        Builds the symbolic model this entry was taken from; called only when a kernel is not in
        the cache or an expression is asked for (``rhs``, ``kernel_specs``, ...).
    algebraic_initializer, infeasibility_check, initial_state_hook : callable, optional
        The model's hooks (code, not data: the caller gives the same as to the symbolic model).
    """

    def __init__(self, entry: dict, modules: Mapping[str, SlotModule], *, rebuild: Callable[[], DAEModel],
                 constants: Mapping[str, float] | None = None, algebraic_initializer: Callable | None = None,
                 infeasibility_check: Callable | None = None, initial_state_hook: Callable | None = None):
        if entry.get("format") != FORMAT:
            raise ValueError(f"stored model format {entry.get('format')!r}, expected {FORMAT}")
        var = lambda d: Variable(**d)  # noqa: E731
        values = dict(constants or {})
        self.name = entry["name"]
        self.states = [(var(v), s) for v, s in entry["states"]]
        self.algebraic = [(var(v), s) for v, s in entry["algebraic"]]
        self.controls = [(var(v), s) for v, s in entry["controls"]]
        self.constants = [Constant(c["name"], c["symbol"], float(values.get(c["name"], c["value"])), c["unit"],
                                   c["description"], c["low"], c["high"]) for c in entry["constants"]]
        self.slots = [Slot(s["name"], s["symbol"], tuple(s["inputs"]), tuple(s["input_names"]),
                           tuple(tuple(r) for r in s["input_ranges"]), s["unit"], s["description"])
                      for s in entry["slots"]]
        self.outputs = [(var(v), e) for v, e in entry["outputs"]]
        self.modules = dict(modules)
        self.baumgarte = entry["baumgarte"]
        self.substeps = int(entry["substeps"])
        self.cache_key = entry["cache_key"]
        self.algebraic_initializer = algebraic_initializer
        self.infeasibility_check = infeasibility_check
        self.initial_state_hook = initial_state_hook
        self._forms = tuple(entry["forms"])
        self._index1_form = entry["index1_form"]
        self._structure_key = entry["structure_key"]
        self._outputs_tag_text = entry["outputs_tag"]
        self._rebuild = rebuild
        self._symbolic: DAEModel | None = None
        unknown = set(values) - {c.name for c in self.constants}
        if unknown:
            raise ValueError(f"unknown constant(s) {sorted(unknown)}; known: {sorted(c.name for c in self.constants)}")
        self._init_runtime()

    def structure_key(self) -> str:
        return self._structure_key

    def _outputs_tag(self) -> str:
        return self._outputs_tag_text

    def symbolic(self) -> DAEModel:
        """The symbolic model of the same structure (built on first use: imports SymPy)."""
        if self._symbolic is None:
            self._symbolic = self._rebuild()
            if self._symbolic.structure_key() != self._structure_key:
                raise RuntimeError(f"stored model {self.name!r} no longer matches its builder; "
                                   f"clear {kernel_cache.cache_dir() / KIND}")
        return self._symbolic

    def _generate_sources(self, what: str) -> dict[str, str]:
        return self.symbolic()._generate_sources(what)

    def kernel_specs(self, form: str):
        return self.symbolic().kernel_specs(form)

    def slot_kernel_specs(self):
        return self.symbolic().slot_kernel_specs()

    def output_kernel_specs(self):
        return self.symbolic().output_kernel_specs()

    def __getattr__(self, attr: str):
        if attr in _SYMBOLIC_ONLY:
            return getattr(self.symbolic(), attr)
        raise AttributeError(f"{type(self).__name__!s} has no attribute {attr!r}")


def cached_model(source: Sequence[str], build: Callable[[], DAEModel], modules: Mapping[str, SlotModule], *,
                 depends_on: Sequence[str] = (), constants: Mapping[str, float] | None = None,
                 **hooks) -> DAEModel:
    """The model ``build()`` makes, from the model cache when this source was built before.

    Parameters
    ----------
    source : sequence of str
        Everything the model's structure depends on that is not code: the built-in model's name
        and build options, or a model file's text and the alternatives switched on.
    build : callable () -> SymbolicDAE
        The cold path (run on a miss; its model is returned as it is, and stored).
    modules, constants, hooks
        What a :class:`StoredDAE` is given on a hit (see there); they must equal what ``build``
        puts in its model.
    depends_on : sequence of str
        Files (relative to ``core/``) whose code builds the model: part of the key.
    """
    key = kernel_cache.fingerprint("model", kernel_cache.code_version(*_CODE, *depends_on), *source)
    stored = kernel_cache.load(key, KIND)
    if stored is not None and "model" in stored:
        try:
            return StoredDAE(json.loads(stored["model"]), modules, rebuild=build, constants=constants, **hooks)
        except (ValueError, KeyError, TypeError):
            pass  # an entry of another layout: rebuilt below
    model = build()
    kernel_cache.save(key, {"model": json.dumps(model_entry(model))}, KIND)
    return model
