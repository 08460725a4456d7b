"""The compiled F-layer: the simulation loop of :mod:`semidae.core.flayer.simulate` in C, per model.

Python's cost per Radau step (~5 ms for a batch, dozens of small NumPy calls) dominated
training; this module moves the whole fixed-step loop — stage Newton, stage matrix and its LU,
the predictor, the algebraic re-solve after a control switch and the exact RTRL sensitivities —
into C (``native_radau.c``), with the model's kernels printed as C from the same SymPy
expressions and common sub-expressions the NumPy kernels use (:func:`semidae.core.kernels.codegen.c_kernel_source`).
Modules in slots (MLP, RBF network, closed-form law, law + network) are passed at every call as
a small program of ints and doubles, so new weights never need a recompile.

Trajectories of a batch are independent in the C loop, so :func:`run` splits a batch into
contiguous blocks run by threads at once (ctypes releases the GIL during the call; the C code
keeps no state outside its arguments): as many threads as the process may use cores,
``$SEMIDAE_THREADS`` to set the number (1: one thread).

The shared library is compiled once per model structure and form with the system C compiler
(``$CC``, default ``cc``; flags ``$SEMIDAE_CFLAGS``, default ``-O1``: it compiles in half the
time of ``-O2`` and gives the same loop speed, ``benchmarks/bench_first_run.py``) and kept in ``$SEMIDAE_CACHE_DIR`` (default ``~/.cache/semidae``),
keyed by a hash of its source; processes load it in milliseconds. Without a compiler, for
modules it cannot express, or in the paper's ``h_identity`` sensitivity mode, :func:`run`
returns None and the caller uses the NumPy path. A step the C loop cannot finish (Newton
failure, infeasible constraint) also returns None, so the NumPy path raises its error
messages, which name time and step.
"""

from __future__ import annotations

import ctypes
import os
import tempfile
import threading
import time
import warnings
from pathlib import Path

import numpy as np

from semidae.core.flayer import native_build
from semidae.core.kernels.codegen import c_kernel_source
from semidae.core.numerics.dae import ParameterSelection
from semidae.core.kernels import kernel_cache
from semidae.core.modules.laws import (LAWS, CorrectedLaw, ExpressionLaw, FormulaLaw, NeuralModule, declared_range,
                                       expression_kernel_spec, formula_expression, law_kernel_spec)

TEMPLATE = Path(__file__).with_name("native_radau.c")
#: activations of semidae.core.modules.mlp.MLP by their number in native_radau.c
ACTIVATION_CODES = {"tanh": 0, "sigmoid": 1, "softplus": 2, "relu": 3, "linear": 4}
MAX_LAYERS, MAX_UNITS = 16, 4096
_LAW_IDS = {name: k for k, name in enumerate(sorted(LAWS))}
_LOCK = threading.Lock()
_SOURCE_LOCK = threading.Lock()
_LIBRARIES: dict[str, object] = {}
#: (digest, loaded library) by (source, compiler, flags): what :func:`library` finds on every call
#: after the first (valid while the digest's entry in :data:`_LIBRARIES` is that library)
_LOADED: dict[tuple, tuple[str, object]] = {}
_SOURCES: dict[tuple, str] = {}
_WARNED: set[str] = set()


class _Unsupported(Exception):
    """The compiled path cannot run this model or module (the NumPy path will)."""


# ------------------------------------------------------------------ source and library
_compiler, cflags, enabled, cache_dir = (native_build.compiler, native_build.cflags, native_build.native_enabled,
                                         native_build.cache_dir)
DEFAULT_CFLAGS = native_build.DEFAULT_CFLAGS


def available() -> bool:
    """Whether a model may be compiled here: the path is enabled and a C compiler is found."""
    return enabled() and _compiler() is not None


#: the math.h constants SymPy's C99 printer writes for exact numbers (``log(10)`` → ``M_LN10``,
#: ``sqrt(2)`` → ``M_SQRT2``, ``pi/2`` → ``M_PI_2``: ``sympy.printing.c.get_math_macros``). They
#: are POSIX, not C99: under ``-std=c99`` glibc's math.h leaves them undeclared, and a model file
#: writing ``exp(-log(10)*pH)`` failed to compile (a blind pH reactor, branch blind11).
MATH_MACROS = {
    "M_E": "2.71828182845904523536", "M_LOG2E": "1.44269504088896340736",
    "M_LOG10E": "0.434294481903251827651", "M_LN2": "0.693147180559945309417",
    "M_LN10": "2.30258509299404568402", "M_PI": "3.14159265358979323846",
    "M_PI_2": "1.57079632679489661923", "M_PI_4": "0.785398163397448309616",
    "M_1_PI": "0.318309886183790671538", "M_2_PI": "0.636619772367581343076",
    "M_2_SQRTPI": "1.12837916709551257390", "M_SQRT2": "1.41421356237309504880",
    "M_SQRT1_2": "0.707106781186547524401",
}


def source(model, form: str) -> str:
    """The complete C source of ``model``'s compiled F-layer integrating ``form``."""
    with _SOURCE_LOCK:  # one generation at a time: a caller waits for :func:`prepare`'s instead of repeating it
        return _source(model, form)


def _source(model, form: str) -> str:
    # models without a structural cache key keep their sources on themselves (an id() could be reused)
    store = _SOURCES if model.cache_key is not None else model.__dict__.setdefault("_native_sources", {})
    formulas = _formulas(model)
    key = (model.cache_key, form, tuple(sorted(LAWS)), tuple(formulas))
    if key in store:
        return store[key]
    # the laws by name (their definitions are in laws.py, part of every key) and the formulas by
    # their text: strings only, so a warm process finds the source without SymPy
    disk_key = kernel_cache.fingerprint(model.structure_key(), "native", form, *sorted(LAWS),
                                        *(repr(f) for f in formulas))
    entry = kernel_cache.load(disk_key)
    if entry is not None and "source" in entry:
        store[key] = entry["source"]
        return store[key]
    n, m, nu, nc, ns = model.n_y, model.n_z, model.n_u, len(model.constants), len(model.slots)
    nins = [len(s.inputs) for s in model.slots]
    pos = np.concatenate([[0], np.cumsum(nins)]).astype(int)
    nx = int(pos[-1])
    parts = ["/* generated by core/native.py: do not edit */",
             f"#define NY {n}\n#define NZ {m}\n#define NU {nu}\n#define NC {nc}\n#define NS {ns}\n#define NX {nx}"]
    for name, v in (("NY1", n), ("NZ1", m), ("NU1", nu), ("NC1", nc), ("NS1", ns), ("NX1", nx)):
        parts.append(f"#define {name} {max(1, v)}")
    parts.append("#include <math.h>\n#include <string.h>\n" + "\n".join(
        f"#ifndef {name}\n#define {name} {value}\n#endif" for name, value in MATH_MACROS.items()))
    parts.append(f"static const int SLOT_POS[{max(1, ns)}] = {{{', '.join(map(str, pos[:-1])) or '0'}}};")
    parts.append(f"static const int SLOT_NIN[{max(1, ns)}] = {{{', '.join(map(str, nins)) or '0'}}};")
    if ns:
        specs = model.slot_kernel_specs()
        parts.append(c_kernel_source(*specs["values"], "slot_x"))
        parts.append(c_kernel_source(*specs["jacobian"], "slot_xjac"))
    else:
        parts.append("#define slot_x(...) ((void)0)\n#define slot_xjac(...) ((void)0)")
    forms = [("F", form)] + ([("A", model.index1_form)] if model.index1_form != form else [])
    for prefix, fm in forms:
        specs = model.kernel_specs(fm)
        for kind, suffix in (("values", "values"), ("jacobian", "jac"), ("constants", "const")):
            parts.append(c_kernel_source(*specs[kind], f"{prefix}_{suffix}"))
    if model.index1_form == form:
        parts.append("#define A_values F_values\n#define A_jac F_jac\n#define A_const F_const")
    cases = []
    for name, k in _LAW_IDS.items():
        law = LAWS[name]
        nin, npar = max(1, len(law.inputs)), len(law.params)
        args, outs = law_kernel_spec(name, nin)
        parts.append(c_kernel_source(args, outs, f"law_{k}"))
        call = f"law_{k}(x, p, v, dx{', dp' if npar else ''})"
        cases.append(f"    case {k}: {call}; nin = {nin}; np_ = {npar}; break;")
    for j, sig in enumerate(formulas):  # the model's formulas: law cases after the built-in laws
        k = len(_LAW_IDS) + j
        xs, ps, expr = formula_expression(*sig)
        parts.append(c_kernel_source(*expression_kernel_spec(xs, ps, expr), f"law_{k}"))
        call = f"law_{k}(x, p, v, dx{', dp' if ps else ''})"
        cases.append(f"    case {k}: {call}; nin = {len(xs)}; np_ = {len(ps)}; break;")
    parts.append("static void law_eval(int id, const double *x, const double *p, double *v, double *dv_dx, double *dv_dp)\n{\n"
                 "    double dx[16], dp[64];\n    int nin = 0, np_ = 0;\n    switch (id) {\n" + "\n".join(cases) +
                 "\n    default: *v = 0.0; break;\n    }\n"
                 "    if (dv_dx) for (int i = 0; i < nin; i++) dv_dx[i] = dx[i];\n"
                 "    if (dv_dp) for (int i = 0; i < np_; i++) dv_dp[i] = dp[i];\n}")
    parts.append(TEMPLATE.read_text())
    src = "\n".join(parts) + "\n"
    store[key] = src
    kernel_cache.save(disk_key, {"source": src})
    return src


def _compile(src: str, target: Path, cc: str) -> None:
    try:
        native_build.compile_library(src, target, cc, cflags())
    except native_build.CompileError as exc:
        raise _Unsupported(str(exc)) from None


def library(model, form: str):
    """The loaded library for (model structure, form), compiling it on first use; or None."""
    cc = _compiler()
    if cc is None:
        _warn_once("no C compiler (set CC or install gcc): simulations use the slower NumPy path")
        return None
    src = source(model, form)
    flags = cflags()
    loaded = _LOADED.get((src, cc, flags))  # a call's fast path: no paths, no lock (the text's hash is cached)
    if loaded is not None and _LIBRARIES.get(loaded[0]) is loaded[1]:
        return loaded[1]
    target = native_build.library_path(src, cc, flags)
    digest = target.stem
    with _LOCK:
        if digest in _LIBRARIES:
            _LOADED[(src, cc, flags)] = (digest, _LIBRARIES[digest])
            return _LIBRARIES[digest]
        try:
            # an early compile of this source (the CLI starts the seed's before its imports) is waited for
            if not target.exists() and not native_build.finish_early(target):
                _compile(src, target, cc)
        except OSError:  # unwritable cache directory: compile into a private temporary one
            target = Path(tempfile.mkdtemp(prefix="semidae-native-")) / target.name
            _compile(src, target, cc)
        lib = ctypes.CDLL(str(target))
        fn = lib.semidae_run
        fn.restype = ctypes.c_int
        fn.argtypes = ([ctypes.c_int] * 3 + [ctypes.c_double] + [ctypes.c_void_p] * 8 + [ctypes.c_int] * 2
                       + [ctypes.c_void_p] * 7 + [ctypes.c_double] * 2 + [ctypes.c_int] + [ctypes.c_void_p] * 4 + [ctypes.c_int])
        ev = lib.semidae_eval
        ev.restype = ctypes.c_int
        ev.argtypes = [ctypes.c_int, ctypes.c_double] + [ctypes.c_void_p] * 7 + [ctypes.c_int] * 2 + [ctypes.c_void_p] * 2
        fn.evaluate = ev
        _LIBRARIES[digest] = fn
        _LOADED[(src, cc, flags)] = (digest, fn)
        return fn


def prepare(model, form: str) -> threading.Thread | None:
    """Start getting ``model``'s library for ``form`` (generating its C source and compiling it when
    it is not cached) in a background thread, and return the thread; None when the compiled path is
    off. A later :func:`library` call waits for it (the same lock) and gets the loaded library.

    The first run on a machine spends seconds in gcc, a separate process: a caller with other work
    before its first simulation (pretraining a module) does that work meanwhile. The thread changes
    nothing a result depends on; its failures are left to the later call, which reports them.
    """
    if not available():
        return None

    def work() -> None:
        try:
            library(model, form)
        except Exception:  # noqa: BLE001 - reported by the caller's own library() call
            pass

    thread = threading.Thread(target=work, name="semidae-native-prepare", daemon=True)
    thread.start()
    return thread


def _warn_once(message: str) -> None:
    if message not in _WARNED:
        _WARNED.add(message)
        warnings.warn(message, RuntimeWarning, stacklevel=3)


# ------------------------------------------------------------------ modules as programs
def _network_term(net, ints: list, doubles: list, trainable: bool) -> tuple:
    from semidae.core.modules.mlp import MLP
    from semidae.core.modules.rbf import RBFNetwork

    ioff, doff = len(ints), len(doubles)
    if isinstance(net, MLP):
        if len(net.sizes) - 1 > MAX_LAYERS or sum(net.sizes[:-1]) > MAX_UNITS or max(net.sizes) > MAX_UNITS:
            raise _Unsupported(f"MLP {net.describe()} is larger than the compiled path allows")
        ints += [len(net.sizes) - 1, ACTIVATION_CODES[net.activation], *net.sizes]
        doubles += [*net._mid, *net._inv_half, net.output_scale, net.output_offset, *net.get_params()]
        return (1, ioff, doff, int(trainable))
    if isinstance(net, RBFNetwork):
        ints += [net.n_centers, net.n_inputs]
        doubles += [net.output_scale, net.output_offset, *net.widths, *net.center_grid.reshape(-1), *net.get_params()]
        return (2, ioff, doff, int(trainable))
    raise _Unsupported(f"network {type(net).__name__} has no compiled form")


def _law_term(law: ExpressionLaw, ints: list, doubles: list, trainable: bool) -> tuple:
    if law.law.name not in _LAW_IDS or law.n_params > 64:
        raise _Unsupported(f"law {law.law.name!r} has no compiled form")
    ioff, doff = len(ints), len(doubles)
    ints += [_LAW_IDS[law.law.name]]
    doubles += [*law.get_params()]
    return (0, ioff, doff, int(trainable))


def _formulas(model) -> list[tuple]:
    """Signatures (expression, inputs, parameter names) of the distinct formulas in the model's
    slots, in slot order: compiled as the law cases after the built-in laws."""
    out: list[tuple] = []
    for s in model.slots:
        mod = model.modules[s.name]
        if isinstance(mod, FormulaLaw) and mod.signature not in out:
            out.append(mod.signature)
    return out


def _formula_term(mod: FormulaLaw, formulas: list[tuple], ints: list, doubles: list) -> tuple:
    ioff, doff = len(ints), len(doubles)
    ints += [len(_LAW_IDS) + formulas.index(mod.signature)]
    doubles += [*mod.get_params()]
    return (0, ioff, doff, 1)


def _window_term(mod: CorrectedLaw, ints: list, doubles: list) -> tuple:
    """The fade window of a law + correction (``core.modules.laws.fade_window``) as term type 3."""
    lo, hi = declared_range(mod.correction.mlp)
    ioff, doff = len(ints), len(doubles)
    ints += [len(lo)]
    doubles += [*mod.visited.low, *mod.visited.high, *(mod.fade * (hi - lo))]
    return (3, ioff, doff, 0)


def _encode_modules(model) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(mspec int32, mdata float64, slot_spec int32): each slot's module as terms (see the C file)."""
    ints: list = []
    doubles: list = []
    tables = []
    formulas = _formulas(model)
    for s in model.slots:
        mod = model.modules[s.name]
        if isinstance(mod, FormulaLaw):  # a frozen base law (when given) plus the formula
            terms = ([_law_term(mod.base, ints, doubles, False)] if mod.base is not None else [])
            terms.append(_formula_term(mod, formulas, ints, doubles))
        elif isinstance(mod, ExpressionLaw):
            terms = [_law_term(mod, ints, doubles, True)]
        elif isinstance(mod, NeuralModule):
            terms = [_network_term(mod.mlp, ints, doubles, True)]
        elif isinstance(mod, CorrectedLaw):
            terms = [_law_term(mod.base, ints, doubles, False)]
            if mod.visited is not None and mod.fade is not None:  # faded outside its visited range
                terms.append(_window_term(mod, ints, doubles))
            terms.append(_network_term(mod.correction.mlp, ints, doubles, True))
        else:
            raise _Unsupported(f"module {type(mod).__name__} in slot {s.name!r} has no compiled form")
        tables.append(terms)
    slot_spec = []
    for terms in tables:
        slot_spec.append(len(ints))
        ints.append(len(terms))
        for t in terms:
            ints.extend(t)
    return (np.asarray(ints, dtype=np.int32), np.asarray(doubles, dtype=float),
            np.asarray(slot_spec or [0], dtype=np.int32))


def _encode_parameters(model, selection: ParameterSelection) -> np.ndarray:
    slot_index = {s.name: j for j, s in enumerate(model.slots)}
    const_index = {c.name: i for i, c in enumerate(model.constants)}
    rows = []
    for kind, name, sl in selection.slices():
        if kind == "module":
            rows.append((0, slot_index[name], sl.start, sl.stop - sl.start))
        else:
            rows.append((1, const_index[name], sl.start, 1))
    return np.asarray(rows or [(0, 0, 0, 0)], dtype=np.int32).reshape(-1)


# ------------------------------------------------------------------ the run
def _ptr(a: np.ndarray | None):
    return None if a is None else a.ctypes.data


#: arrays that stay the same over a process's calls (tableau, extrapolation, typical magnitudes,
#: bounds), kept alive here with their addresses: a short call's argument packing is a fixed cost
_FIXED: dict[bytes, tuple[np.ndarray, int]] = {}


def _fixed_pointers(*arrays: np.ndarray) -> tuple[list[int], list[np.ndarray]]:
    """Addresses of C-contiguous float64 copies of ``arrays``, each made once per distinct value and
    kept for the process (past 256 values, made per call), and the copies the caller must hold."""
    out, held = [], []
    for a in arrays:
        a = np.ascontiguousarray(a, dtype=float)
        key = a.tobytes() + repr(a.shape).encode()
        kept = _FIXED.get(key)
        if kept is None:
            kept = (a, a.ctypes.data)
            if len(_FIXED) < 256:
                _FIXED[key] = kept
        out.append(kept[1])
        held.append(kept[0])
    return out, held


def _algebraic_bounds(model) -> tuple[np.ndarray, np.ndarray]:
    """The algebraic variables' (low, high) bounds as arrays (at least one entry each)."""
    alg = model.variables[1]
    return (np.array([v.low for v in alg] or [0.0], dtype=float), np.array([v.high for v in alg] or [0.0], dtype=float))


def run(model, form: str, tab, h: float, t0: np.ndarray, u: np.ndarray, y: np.ndarray, z: np.ndarray,
        dy: np.ndarray | None, dz: np.ndarray | None, selection: ParameterSelection, settings,
        typical: np.ndarray, extrapolation: np.ndarray, required: bool = False,
        solve_start: bool = False) -> dict | None:
    """Fill y, z (and dy, dz) in place for all steps; row 0 must be set (with ``solve_start`` row 0
    of z is a guess, and the consistent start is solved in C, as after a switch). Returns the counters;
    None when the compiled path cannot run; or, when a step fails, ``{"failed": code, "step": k,
    "trajectory": b}`` with code 2 for the algebraic re-solve after a switch (rows up to k of
    trajectory b are valid), another code for the stage Newton iteration. ``required``: raise
    RuntimeError instead of returning None when the compiled path is unavailable.

    Shapes: t0 (B,), u (B, N+1, n_u), y (B, N+1, n), z (B, N+1, m), dy (B, N+1, n, P),
    dz (B, N+1, m, P).
    """
    reason = fn = None
    if not enabled():
        reason = "SEMIDAE_NATIVE turns the compiled path off"
    else:
        try:
            mspec, mdata, slot_spec = _encode_modules(model)
            fn = library(model, form)
            if fn is None:
                reason = "no C compiler"
        except _Unsupported as exc:
            reason = str(exc)
            _warn_once(f"compiled F-layer not used: {exc}")
    if reason is not None:
        if required:
            raise RuntimeError(f"compiled F-layer unavailable: {reason}")
        return None
    B, N1, n = y.shape
    P = dy.shape[3] if dy is not None else 0
    entries = _encode_parameters(model, selection)
    n_entries = len(selection.entries) if dy is not None else 0
    zlow, zhigh = _algebraic_bounds(model)
    t0c, uc, cc = (np.ascontiguousarray(a, dtype=float) for a in (t0, u, model.constant_values))
    (Ac, cn, Ec, typ), held = _fixed_pointers(tab.A, tab.c, extrapolation, typical)  # noqa: F841 - alive for fn
    for a in (y, z, dy, dz):
        if a is not None and not a.flags.c_contiguous:
            raise ValueError("native.run: y, z, dy and dz must be C-contiguous (they are filled in place)")
    whole = (_ptr(t0c), _ptr(uc), _ptr(y), _ptr(z), _ptr(dy), _ptr(dz))
    shared = (_ptr(cc), _ptr(mspec), _ptr(mdata), _ptr(slot_spec), _ptr(entries), _ptr(zlow), _ptr(zhigh))

    def block(b0: int, b1: int) -> tuple[int, np.ndarray, np.ndarray, dict]:
        """Trajectories b0..b1-1: (status, counters, fail (step, trajectory in the block), its
        share of the work: trajectories, Newton iterations, thread CPU and wall seconds)."""
        counters = np.zeros(7, dtype=np.int64)
        fail = np.zeros(2, dtype=np.int32)
        if b0 == 0 and b1 == B:
            pt, pu, py, pz, pdy, pdz = whole
        else:
            at = lambda a: None if a is None else a[b0:b1]  # noqa: E731 - contiguous rows of a C array
            pt, pu, py, pz, pdy, pdz = (_ptr(at(a)) for a in (t0c, uc, y, z, dy, dz))
        p_c, p_mspec, p_mdata, p_slots, p_entries, p_zlow, p_zhigh = shared
        wall, cpu = time.perf_counter(), (time.thread_time() if _THREAD_CPU[0] else None)
        status = fn(b1 - b0, N1 - 1, tab.s, float(h), pt, pu, py, pz, p_c, p_mspec, p_mdata, p_slots, P, n_entries,
                    p_entries, pdy, pdz, Ac, cn, Ec, typ, float(settings.rtol), float(settings.atol),
                    int(settings.max_iterations), p_zlow, p_zhigh, _ptr(counters), _ptr(fail), int(solve_start))
        share = {"trajectories": b1 - b0, "newton_iterations": int(counters[2]),
                 "cpu_seconds": None if cpu is None else time.thread_time() - cpu,
                 "wall_seconds": time.perf_counter() - wall}
        return status, counters, fail, share

    k = 1 if B == 1 else min(threads(), B)
    bounds = [(B * i // k, B * (i + 1) // k) for i in range(k)]
    results = [block(*bounds[0])] if k == 1 else list(_pool(k).map(lambda bb: block(*bb), bounds))
    global _LAST_SPLIT
    _LAST_SPLIT = [share for *_, share in results]
    for (b0, _), (status, _, fail, _) in zip(bounds, results):
        if status != 0:
            return {"failed": int(status), "step": int(fail[0]), "trajectory": b0 + int(fail[1])}
    counters = np.sum([c for _, c, _, _ in results], axis=0)
    names = ("steps", "rejected", "newton_iterations", "function_evaluations", "jacobian_evaluations",
             "factorizations", "algebraic_solves")
    out = {k: int(v) for k, v in zip(names, counters)}
    out["steps"] = N1 - 1  # steps of the batch, as the NumPy path counts them
    out["backend"] = "native"
    return out


_LAST_SPLIT: list[dict] = []
#: whether each block reads its thread's CPU clock (:func:`measure_thread_cpu`)
_THREAD_CPU = [False]


def measure_thread_cpu(on: bool = True) -> None:
    """Let :func:`work_split` report each thread's CPU seconds (for benchmarks). Off by default:
    a thread's CPU clock is a system call, 0.03-0.4 ms on a virtual machine under load, read
    twice per block of every run — the largest part of a short simulation's fixed cost."""
    _THREAD_CPU[0] = bool(on)


def work_split() -> list[dict]:
    """How the last batch this process ran was shared among threads, one dict per thread's
    block: trajectories, newton_iterations, cpu_seconds (that thread's CPU time; None unless
    :func:`measure_thread_cpu` is on) and wall_seconds (for benchmarks: equal shares with CPU ≈
    wall mean the split is even and each thread had a core to itself)."""
    return [dict(d) for d in _LAST_SPLIT]


def threads() -> int:
    """Threads a batch is spread over: ``$SEMIDAE_THREADS``, else the cores this process may use."""
    text = os.environ.get("SEMIDAE_THREADS", "").strip()
    if text:
        try:
            return max(1, int(text))
        except ValueError:
            raise ValueError(f"SEMIDAE_THREADS must be a whole number of threads, got {text!r}") from None
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


_POOLS: dict[int, object] = {}


def _pool(k: int):
    """A process-wide pool of ``k`` threads (made once; its threads wait idle between runs)."""
    from concurrent.futures import ThreadPoolExecutor

    with _LOCK:
        if k not in _POOLS:
            _POOLS[k] = ThreadPoolExecutor(max_workers=k, thread_name_prefix="semidae-native")
        return _POOLS[k]


def evaluate_point(model, form: str, which: int, t: float, y, z, u, selection: ParameterSelection | None = None):
    """The compiled kernels at one point (for tests): dict f, G, f_y, f_z, G_y, G_z[, f_p, G_p].

    ``which`` 0 evaluates ``form``, 1 the index-1 form the re-solve uses.
    """
    fn = library(model, form)
    if fn is None:
        raise RuntimeError("compiled F-layer unavailable: no C compiler")
    mspec, mdata, slot_spec = _encode_modules(model)
    selection = selection or ParameterSelection(())
    entries = _encode_parameters(model, selection)
    n, m, P = model.n_y, model.n_z, selection.size
    sizes = [("f", (n,)), ("G", (m,)), ("f_y", (n, n)), ("f_z", (n, m)), ("G_y", (m, n)), ("G_z", (m, m)),
             ("f_p", (n, P)), ("G_p", (m, P))]
    out = np.zeros(sum(int(np.prod(s)) for _, s in sizes))
    args = [np.ascontiguousarray(a, dtype=float) for a in (y, z, u, model.constant_values)]
    fn.evaluate(which, float(t), *(_ptr(a) for a in args), _ptr(mspec), _ptr(mdata), _ptr(slot_spec), P,
                len(selection.entries), _ptr(entries), _ptr(out))
    res, pos = {}, 0
    for name, shape in sizes:
        k = int(np.prod(shape))
        res[name] = out[pos:pos + k].reshape(shape)
        pos += k
    return res
