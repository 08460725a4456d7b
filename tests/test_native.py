"""The compiled F-layer (semidae.core.flayer.native) against the NumPy path it replaces.

Point kernels must agree to round-off (same SymPy expressions, same CSE, C instead of NumPy);
whole simulations to the Newton tolerance (each trajectory iterates on its own in C, the batch
jointly in NumPy); sensitivities likewise. Where the compiled path cannot run, the NumPy path
must take over without changing results; a step it cannot finish must surface the NumPy
path's error, naming time and step.
"""

import os
import warnings

import numpy as np
import pytest

from semidae.core.flayer import native
from semidae.core.numerics.dae import DEG, ConstraintError
from semidae.core.modules.laws import CorrectedLaw, ExpressionLaw, FormulaLaw, NeuralModule
from semidae.core.models.reentry import ReentryPhysics, build_reentry, initial_state_si
from semidae.core.modules.mlp import MLP
from semidae.core.numerics.radau import NewtonSettings
from semidae.core.modules.rbf import RBFNetwork
from semidae.core.data.signals import random_steps
from semidae.core.flayer.simulate import simulate

T0 = 419.0
TIGHT = NewtonSettings(rtol=1e-13, atol=1e-13)
pytestmark = pytest.mark.skipif(native._compiler() is None, reason="no C compiler (cc) on this machine")


def _mlp(n_in, hidden, act, seed, offset=0.9):
    """A random network near the nominal coefficients (C_L, C_D ≈ 0.9 at α ≈ 40°)."""
    lo = [38 * DEG, 0.0, 0.0][:n_in]
    hi = [65 * DEG, 1.0, 2.0][:n_in]
    return MLP(n_in, hidden, act, input_low=lo, input_high=hi, output_scale=0.05, output_offset=offset, seed=seed)


def _models(built):
    """Models covering every module kind the compiled path encodes."""
    rbf = RBFNetwork(12, 30 * DEG, 70 * DEG, output_scale=0.05, output_offset=0.9)
    rbf.set_params(np.random.default_rng(1).normal(size=12))
    corr_mlp = MLP(2, (4,), "sigmoid", input_low=[30 * DEG, 0.0], input_high=[70 * DEG, 1e5], output_scale=1e-4,
                   seed=4)
    return {
        "laws": built.reentry(),
        "mlp_2_layers": built.reentry(modules={"lift_coefficient": NeuralModule(_mlp(1, (4, 3), "tanh", 2))}),
        "softplus_relu": built.reentry(
            modules={"lift_coefficient": NeuralModule(_mlp(1, (5,), "softplus", 3)),
                     "drag_coefficient": NeuralModule(_mlp(1, (3,), "relu", 5))}),
        "rbf": built.reentry(modules={"lift_coefficient": NeuralModule(rbf)}),
        "law_plus_mlp_correction": built.reentry(
            ReentryPhysics(corrections=(("A", ("alpha", "H")),)),
            modules={"lift_coefficient": CorrectedLaw(ExpressionLaw("lift_nominal"),
                                                      NeuralModule(_mlp(1, (3,), "linear", 6, 0.01))),
                     "correction_A": NeuralModule(corr_mlp)}),
        "formulas": built.reentry(modules={
            "lift_coefficient": FormulaLaw("a1*sin(omega*alpha) + a2*max(0, alpha - knee)", ["alpha"],
                                           {"a1": 0.0128, "omega": 80.0, "a2": 0.05, "knee": 50 * DEG},
                                           base=ExpressionLaw("lift_nominal")),
            "drag_coefficient": FormulaLaw("C_D0 + k*abs(sin(a))**3", ["a"], {"C_D0": 0.29, "k": 2.0})}),
    }


#: the models of :func:`_models`, by name
MODEL_NAMES = ("laws", "mlp_2_layers", "softplus_relu", "rbf", "law_plus_mlp_correction", "formulas")


@pytest.fixture(scope="module")
def models(built):
    out = _models(built)
    assert tuple(out) == MODEL_NAMES
    return out


def _selection(model):
    mods = [s.name for s in model.slots]
    return model.select(modules=mods, constants=["mass", "reference_area"])


@pytest.mark.parametrize("name", MODEL_NAMES)
@pytest.mark.parametrize("form", ["baumgarte", "index2"])
def test_point_kernels_equal_numpy_to_roundoff(models, name, form):
    model = models[name]
    sel = _selection(model)
    rng = np.random.default_rng(0)
    y = initial_state_si() * (1 + 0.01 * rng.normal(size=6))
    z = np.array([1.2])
    u = np.array([47 * DEG])
    ev = model.evaluate(np.array([T0 + 3.0]), y[None], z[None], u[None], form=form, jacobian=True, parameters=sel)
    got = native.evaluate_point(model, form, 0, T0 + 3.0, y, z, u, sel)
    for key in ("f", "G", "f_y", "f_z", "G_y", "G_z", "f_p", "G_p"):
        ref = getattr(ev, key)[0]
        scale = np.max(np.abs(ref)) or 1.0
        assert np.max(np.abs(got[key] - ref)) <= 1e-13 * scale, (key, got[key], ref)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_simulation_and_sensitivities_equal_numpy(models, name):
    model = models[name]
    sel = _selection(model)
    u = np.stack([random_steps(80, seed=k) for k in (1, 2, 3)])[:, :, None] * DEG
    kw = dict(t0=T0, h=0.2, stages=3, newton=TIGHT, parameters=sel, initial_state_parameters=(3, 5))
    a = simulate(model, u, initial_state_si(), backend="native", **kw)
    b = simulate(model, u, initial_state_si(), backend="numpy", **kw)
    assert a.counters["backend"] == "native" and "backend" not in b.counters
    # both solve the same stage equations to rtol 1e-13: the trajectories agree to ~1e-11
    for col in ("H_m", "V_mps", "gamma_deg", "A_deg", "xi_deg", "beta_deg"):
        x, r = a.channel(col), b.channel(col)
        assert np.max(np.abs(x - r)) <= 1e-10 * max(1.0, np.max(np.abs(r))), col
    for col in ("A_deg", "beta_deg", "V_mps"):
        x, r = a.channel_sensitivity(col), b.channel_sensitivity(col)
        scale = np.maximum(np.max(np.abs(r), axis=(0, 1)), 1e-300)
        assert np.all(np.max(np.abs(x - r), axis=(0, 1)) <= 1e-7 * scale), col


@pytest.mark.parametrize("s", [1, 2, 3, 5])
@pytest.mark.parametrize("form", ["baumgarte", "index2"])
def test_every_stage_count_and_form(models, s, form):
    model = models["laws"]
    u = random_steps(40, seed=9)[:, None] * DEG
    kw = dict(t0=T0, h=0.2, stages=s, form=form, newton=TIGHT)
    a = simulate(model, u, initial_state_si(), backend="native", **kw)
    b = simulate(model, u, initial_state_si(), backend="numpy", **kw)
    assert np.max(np.abs(a.y - b.y) / np.maximum(1.0, np.abs(b.y))) <= 1e-11
    assert np.max(np.abs(a.z - b.z)) <= 1e-10


def test_trajectories_are_independent_of_the_batch(models):
    """Each trajectory iterates on its own: simulating it alone gives the same bits."""
    model = models["laws"]
    u = np.stack([random_steps(60, seed=k) for k in (4, 5)])[:, :, None] * DEG
    both = simulate(model, u, initial_state_si(), t0=T0, h=0.2, backend="native")
    one = simulate(model, u[1:], initial_state_si(), t0=T0, h=0.2, backend="native")
    assert np.array_equal(both.y[1], one.y[0]) and np.array_equal(both.z[1], one.z[0])


def test_switch_off_and_no_compiler_fall_back_to_numpy(models, monkeypatch):
    model = models["laws"]
    u = random_steps(20, seed=3)[:, None] * DEG
    ref = simulate(model, u, initial_state_si(), t0=T0, h=0.2, backend="numpy")
    monkeypatch.setenv("SEMIDAE_NATIVE", "0")
    off = simulate(model, u, initial_state_si(), t0=T0, h=0.2)
    assert "backend" not in off.counters and np.array_equal(off.y, ref.y)
    with pytest.raises(RuntimeError, match="SEMIDAE_NATIVE"):
        simulate(model, u, initial_state_si(), t0=T0, h=0.2, backend="native")
    monkeypatch.delenv("SEMIDAE_NATIVE")
    monkeypatch.setenv("CC", "/nonexistent/cc")
    with warnings.catch_warnings(record=True):
        warnings.simplefilter("always")
        nocc = simulate(model, u, initial_state_si(), t0=T0, h=0.2)
    assert "backend" not in nocc.counters and np.array_equal(nocc.y, ref.y)
    with pytest.raises(RuntimeError, match="no C compiler"):
        simulate(model, u, initial_state_si(), t0=T0, h=0.2, backend="native")


def test_h_identity_mode_runs_in_numpy(models):
    model = models["laws"]
    u = random_steps(20, seed=3)[:, None] * DEG
    sel = model.select(constants=["mass"])
    tr = simulate(model, u, initial_state_si(), t0=T0, h=0.2, parameters=sel, sensitivity_mode="h_identity")
    assert "backend" not in tr.counters
    with pytest.raises(RuntimeError, match="exact sensitivities only"):
        simulate(model, u, initial_state_si(), t0=T0, h=0.2, parameters=sel, sensitivity_mode="h_identity",
                 backend="native")


class Foreign:
    """A slot module of a kind the compiled path does not know (delegates to a law)."""

    kind = "foreign"

    def __init__(self):
        self.inner = ExpressionLaw("lift_nominal")

    def __getattr__(self, name):
        return getattr(self.inner, name)


def test_unsupported_module_falls_back_with_a_warning(built):
    model = built.reentry(modules={"lift_coefficient": Foreign()})
    u = random_steps(10, seed=3)[:, None] * DEG
    with pytest.warns(RuntimeWarning, match="compiled F-layer not used"):
        tr = simulate(model, u, initial_state_si(), t0=T0, h=0.2)
    assert "backend" not in tr.counters
    # the fallback computes what the NumPy path computes with the module it delegates to
    ref = simulate(built.reentry(modules={"lift_coefficient": ExpressionLaw("lift_nominal")}), u,
                   initial_state_si(), t0=T0, h=0.2, backend="numpy")
    np.testing.assert_array_equal(tr.y, ref.y)
    np.testing.assert_array_equal(tr.z, ref.z)


@pytest.mark.parametrize("threads", ["2", "3", "8"])
def test_a_batch_split_over_threads_gives_the_same_bits(models, monkeypatch, threads):
    """Blocks of trajectories run by threads at once (SEMIDAE_THREADS): trajectories are
    independent in C, so values, sensitivities and counters equal the one-thread run's."""
    model = models["mlp_2_layers"]
    sel = _selection(model)
    u = np.stack([random_steps(40, seed=k) for k in range(1, 6)])[:, :, None] * DEG
    monkeypatch.setenv("SEMIDAE_THREADS", "1")
    one = simulate(model, u, initial_state_si(), t0=T0, h=0.2, parameters=sel, backend="native")
    monkeypatch.setenv("SEMIDAE_THREADS", threads)
    monkeypatch.setattr(native, "_THREAD_CPU", [False])
    native.measure_thread_cpu()
    split = simulate(model, u, initial_state_si(), t0=T0, h=0.2, parameters=sel, backend="native")
    assert native.threads() == int(threads)
    for a, b in ((one.y, split.y), (one.z, split.z), (one.dy_dp, split.dy_dp), (one.dz_dp, split.dz_dp)):
        assert np.array_equal(a, b)
    assert one.counters == split.counters
    shares = native.work_split()                      # the split run's blocks, as the benchmark prints them
    k = min(int(threads), 5)
    assert [b["trajectories"] for b in shares] == [5 * (i + 1) // k - 5 * i // k for i in range(k)]
    assert sum(b["newton_iterations"] for b in shares) == split.counters["newton_iterations"]
    assert all(b["cpu_seconds"] >= 0 and b["wall_seconds"] > 0 for b in shares)
    monkeypatch.setenv("SEMIDAE_THREADS", "two")
    with pytest.raises(ValueError, match="SEMIDAE_THREADS"):
        native.threads()


def test_a_failure_in_a_later_block_names_its_trajectory(monkeypatch, built):
    """The failing trajectory's index is counted over the whole batch, not within its block."""
    model = built.reentry()
    good = np.full(21, 40 * DEG)
    bad = good.copy()
    bad[10:] = 5 * DEG  # too little lift to follow γ_ref from step 10
    import semidae.core.flayer.simulate as flayer_simulate

    seen = []
    original = flayer_simulate._raise_native_failure

    def spy(model, failure, *rest):
        seen.append(failure)
        return original(model, failure, *rest)

    monkeypatch.setattr(flayer_simulate, "_raise_native_failure", spy)
    monkeypatch.setenv("SEMIDAE_THREADS", "2")
    with pytest.raises(ConstraintError, match=r"t = "):
        simulate(model, np.stack([good, good, good, bad])[:, :, None], initial_state_si(), t0=T0, h=0.2)
    assert seen and seen[0]["trajectory"] == 3 and seen[0]["step"] >= 10


def test_infeasible_constraint_reports_the_numpy_error(built):
    """A failing step in C hands over to NumPy, whose error names the time."""
    model = built.reentry()
    u = np.full(20, 40 * DEG)
    u[10:] = 5 * DEG  # too little lift to follow γ_ref: |cos β| > 1 from step 10
    with pytest.raises(ConstraintError, match=r"t = "):
        simulate(model, u[:, None], initial_state_si(), t0=T0, h=0.2)


BLOWUP = """schema_version = 1
name = "blowup"
description = "x' = x^2 + u from x = 1: x = 1/(1 - t) leaves every bound at t = 1"
[states.x]
unit = "1"
description = "state"
range = [-1e6, 1e6]
derivative = "x**2 + u"
[controls.u]
unit = "1"
description = "input"
range = [-1.0, 1.0]
[outputs.y]
unit = "1"
description = "reading"
equation = "x"
sigma = 0.01
[initial_state]
x = { value = 1.0 }
[integrator]
dt_s = 0.1
stages = 3
"""


def test_a_later_stage_failure_is_named_without_simulating_again_in_numpy(tmp_path, monkeypatch):
    """A stage Newton failure at step k of the compiled loop is checked by NumPy at that step
    alone (the states before it are valid) and raised with its time and step, as the NumPy
    backend names it; the NumPy loop does not run the trajectory again from the start (a formula's
    failed trials spent 85 % of a greenhouse diagnosis doing that)."""
    import semidae.core.flayer.simulate as flayer_simulate
    from semidae.core.models.model_builder import load_model
    from semidae.core.numerics.dae import NewtonError

    path = tmp_path / "blowup.toml"
    path.write_text(BLOWUP)
    model = load_model(path).model
    u = np.zeros((40, 1))
    with pytest.raises(NewtonError) as numpy_error:
        simulate(model, u, np.array([1.0]), h=0.1, backend="numpy")
    loops = []
    original = flayer_simulate._numpy_loop
    monkeypatch.setattr(flayer_simulate, "_numpy_loop", lambda *a, **k: loops.append(1) or original(*a, **k))
    with pytest.raises(NewtonError) as compiled_error:
        simulate(model, u, np.array([1.0]), h=0.1, backend="auto")
    assert not loops
    assert compiled_error.value.step == numpy_error.value.step == 9  # t = 0.9 s: x = 10, h·2x = 2
    assert compiled_error.value.t == pytest.approx(0.9)


def test_library_is_cached_on_disk_and_survives_an_unwritable_cache(tmp_path, monkeypatch, built):
    model = built.reentry(ReentryPhysics(gravity="j2"))
    u = random_steps(10, seed=3)[:, None] * DEG
    monkeypatch.setenv("SEMIDAE_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setattr(native, "_LIBRARIES", {})
    simulate(model, u, initial_state_si(), t0=T0, h=0.2, backend="native")
    libs = list((tmp_path / "cache" / "native").glob("semidae_*.so"))
    assert len(libs) == 1
    stamp = libs[0].stat().st_mtime_ns
    monkeypatch.setattr(native, "_LIBRARIES", {})
    simulate(model, u, initial_state_si(), t0=T0, h=0.2, backend="native")
    assert libs[0].stat().st_mtime_ns == stamp  # loaded, not rebuilt
    blocked = tmp_path / "blocked"
    blocked.write_text("a file where the cache directory should be")
    monkeypatch.setenv("SEMIDAE_CACHE_DIR", str(blocked))
    monkeypatch.setattr(native, "_LIBRARIES", {})
    tr = simulate(model, u, initial_state_si(), t0=T0, h=0.2, backend="native")
    assert tr.counters["backend"] == "native"


@pytest.mark.slow
def test_distinct_structures_get_distinct_libraries_after_sources_are_freed(monkeypatch):
    """The library is found by its source text, never by an object id: once a source is freed its
    id can be reused by another model's source (this loaded a wrong library and crashed once)."""
    import gc

    monkeypatch.setattr(native, "_SOURCES", {})
    lib_a = native.library(build_reentry(), "baumgarte")
    native._SOURCES.clear()
    gc.collect()
    other = build_reentry(ReentryPhysics(corrections=(("V", ("alpha",)),)),
                          modules={"correction_V": NeuralModule(_mlp(1, (2,), "tanh", 1, 0.0))})
    for _ in range(20):  # many fresh strings: one of them may take a freed id
        native._SOURCES.clear()
        assert native.library(other, "baumgarte") is not lib_a
    u = random_steps(10, seed=1)[:, None] * DEG
    a = simulate(other, u, initial_state_si(), t0=T0, h=0.2, backend="native")
    b = simulate(other, u, initial_state_si(), t0=T0, h=0.2, backend="numpy")
    assert np.max(np.abs(a.y - b.y) / np.maximum(1.0, np.abs(b.y))) <= 1e-11


def test_prepare_compiles_in_the_background_and_the_run_uses_that_library(tmp_path, monkeypatch, built):
    model = built.reentry(ReentryPhysics(gravity="j2"))
    monkeypatch.setenv("SEMIDAE_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setattr(native, "_LIBRARIES", {})
    compiles = []
    real_compile = native._compile
    monkeypatch.setattr(native, "_compile", lambda *a: (compiles.append(a[1]), real_compile(*a)))
    thread = native.prepare(model, "baumgarte")
    u = random_steps(10, seed=3)[:, None] * DEG
    tr = simulate(model, u, initial_state_si(), t0=T0, h=0.2, backend="native")  # waits for it, or finds it
    thread.join()
    assert tr.counters["backend"] == "native" and len(compiles) == 1  # compiled once, by whichever came first
    assert list(native._LIBRARIES.values()) == [native.library(model, "baumgarte")]
    monkeypatch.setenv("SEMIDAE_NATIVE", "0")
    assert native.prepare(model, "baumgarte") is None
