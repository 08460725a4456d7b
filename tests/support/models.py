"""The suite's standard built models, built once per session and handed out as private copies.

Many tests only need a built model (the paper's scenario, the nominal vehicle, a support model
file) and then change it: they put another module into a slot, set a constant, train it. The
build (SymPy expressions, kernel generation or the stored-model lookup, the model file's parse and
check) is done once per session here; every call returns a copy whose module weights, module dict
and constant values are the caller's own, so no test sees another test's changes. The generated
kernels are shared, as the run-time cache shares them between equal structures anyway.

``tests/conftest.py`` offers this as the session fixture ``built``::

    def test_x(built):
        model, setup = built.paper()                        # build_model(default_description())
        nominal = built.reentry()                           # build_reentry()
        j2 = built.reentry(ReentryPhysics(gravity="j2"))    # build_reentry(physics)
        heater = built.model_file(SUPPORT / "heater.toml")  # load_model(path)

Tests of building itself (the kernel cache, the stored model, the builders' error messages)
build their models themselves.
"""

from __future__ import annotations

import copy
from dataclasses import replace
from functools import lru_cache
from pathlib import Path


def private_copy(model):
    """A copy of a built ``DAEModel`` that shares its structure and kernels but owns its modules
    (deep copies, in a new dict) and its constant values, so changing one leaves ``model`` as it is."""
    twin = copy.copy(model)
    twin.modules = {name: copy.deepcopy(module) for name, module in model.modules.items()}
    twin.constant_values = model.constant_values.copy()
    return twin


def _private_setup(setup):
    return replace(setup, y0=setup.y0.copy(), z0_guess=setup.z0_guess.copy(),
                   observation_offsets=dict(setup.observation_offsets))


@lru_cache(maxsize=None)
def _paper():
    from semidae.core.models.description import build_model, default_description

    return build_model(default_description())


@lru_cache(maxsize=None)
def _reentry(physics):
    from semidae.core.models.reentry import build_reentry

    return build_reentry(physics)


@lru_cache(maxsize=None)
def _model_file(path: str, alternatives: tuple[str, ...]):
    from semidae.core.models.model_builder import load_model

    return load_model(Path(path), alternatives=alternatives)


class BuiltModels:
    """The standard models of the suite; each method returns a private copy (see the module docstring)."""

    def paper(self):
        """``build_model(default_description())``: the paper's model and its ``Setup``."""
        model, setup = _paper()
        return private_copy(model), _private_setup(setup)

    def reentry(self, physics=None, modules=None, constants=None):
        """``build_reentry(physics, modules, constants)``: the nominal laws in every slot ``modules``
        does not fill, the nominal value of every constant ``constants`` (SI) does not set (default
        physics if None); the modules given are used as they are."""
        from semidae.core.models.reentry import ReentryPhysics

        model = private_copy(_reentry(physics if physics is not None else ReentryPhysics()))
        for slot, module in (modules or {}).items():
            model.slot(slot)  # a KeyError naming the slots, as build_reentry gives
            model.modules[slot] = module
        for name, value in (constants or {}).items():
            model.set_constant(name, value)
        return model

    def model_file(self, path, alternatives=()):
        """``load_model(path, alternatives=...)``: the ``FileModel`` of a model file on disk, its
        built model, setup and σ private copies (the parsed file is shared: pydantic models are edited
        by copies anyway)."""
        fm = _model_file(str(Path(path).resolve()), tuple(alternatives))
        return replace(fm, model=private_copy(fm.model), setup=_private_setup(fm.setup), sigma=dict(fm.sigma))
