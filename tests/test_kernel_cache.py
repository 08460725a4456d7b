"""Generated kernels kept on disk between processes (semidae.core.kernels.kernel_cache): a new process loads
them instead of generating them, with identical results; a corrupt entry is regenerated; the
cache can be switched off."""

import numpy as np
import pytest

from semidae.core.kernels import codegen
from semidae.core.kernels import kernel_cache
from semidae.core.flayer import native
from semidae.core.kernels import dae_model, symbolic
from semidae.core.numerics.dae import DEG
from semidae.core.models.reentry import ReentryPhysics, build_reentry, initial_state_si
from semidae.core.data.signals import random_steps
from semidae.core.flayer.simulate import simulate

#: a cluster, a property-based fuzzer or fresh processes: outside the quick loop (pytest -m 'not slow')
pytestmark = pytest.mark.slow

PHYSICS = ReentryPhysics(gravity="j2", corrections=(("V", ("alpha", "H")),))


def _forget_in_memory(monkeypatch):
    """What a fresh process would not have: every in-memory kernel cache."""
    monkeypatch.setattr(dae_model, "_KERNEL_CACHE", {})
    monkeypatch.setattr(dae_model, "_SLOT_CACHE", {})
    monkeypatch.setattr(codegen, "_CACHE", {})
    monkeypatch.setattr(codegen, "_REDUCED", {})
    monkeypatch.setattr(native, "_SOURCES", {})
    monkeypatch.setattr(native, "_LIBRARIES", {})


def _run(model, backend):
    u = random_steps(30, seed=4)[:, None] * DEG
    sel = model.select(constants=["mass"])
    return simulate(model, u, initial_state_si(), t0=419.0, h=0.2, parameters=sel, backend=backend)


@pytest.fixture()
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("SEMIDAE_CACHE_DIR", str(tmp_path))
    _forget_in_memory(monkeypatch)
    return tmp_path / "kernels"


def test_a_fresh_process_loads_the_kernels_instead_of_generating_them(cache, monkeypatch):
    first = {b: _run(build_reentry(PHYSICS), b) for b in ("numpy", "native")}
    stored = sorted(p.name for p in cache.glob("*.json"))
    assert len(stored) >= 3  # slot inputs, the form's kernels, the C source (and laws)
    _forget_in_memory(monkeypatch)

    def no_generation(*a, **k):
        raise AssertionError("kernels were generated although they are cached")

    monkeypatch.setattr(symbolic, "kernel_source", no_generation)
    monkeypatch.setattr(native, "c_kernel_source", no_generation)
    again = {b: _run(build_reentry(PHYSICS), b) for b in ("numpy", "native")}
    for b in first:
        assert np.array_equal(first[b].y, again[b].y) and np.array_equal(first[b].dy_dp, again[b].dy_dp)
    assert sorted(p.name for p in cache.glob("*.json")) == stored


def test_a_corrupt_entry_is_regenerated(cache, monkeypatch):
    ref = _run(build_reentry(PHYSICS), "numpy")
    for p in cache.glob("*.json"):
        p.write_text("{not json")
    _forget_in_memory(monkeypatch)
    again = _run(build_reentry(PHYSICS), "numpy")
    assert np.array_equal(ref.y, again.y)
    assert all(kernel_cache.load(p.stem) is not None for p in cache.glob("*.json"))


def test_the_cache_can_be_switched_off(cache, monkeypatch):
    monkeypatch.setenv("SEMIDAE_KERNEL_CACHE", "0")
    _run(build_reentry(PHYSICS), "numpy")
    assert not cache.exists() or not list(cache.glob("*.json"))


def test_fingerprint_depends_on_the_expressions():
    import sympy as sp

    x = sp.Symbol("x")
    assert kernel_cache.fingerprint(sp.sin(x)) == kernel_cache.fingerprint(sp.sin(x))
    assert kernel_cache.fingerprint(sp.sin(x)) != kernel_cache.fingerprint(sp.cos(x))
