"""Issue 3, speed goals: training the paper's experiment side by side with two peers.

The experiment (SPEC.md): a 1-5-1 tanh MLP (``semidae.core.modules.mlp.MLP``, 16 weights) pretrained on
the nominal C_L law sits in the slot ``lift_coefficient``; it is retrained through the dynamics
on 3 random-step sequences of 400 steps (seeds 101-103), A_deg observed (σ = 1e-3 deg),
truth = the failure law ``ExpressionLaw("lift_failure")`` simulated by the core (noise-free).
Validation: 1 sequence (seed 201); test: 3 sequences (seeds 301-303).

Trainers, all from the same pretrained weights, with the same stopping protocol — keep the
weights with the best validation RMSE(A), stop after 6 iterations without improvement or 40
iterations (``semidae.core.learning.train.train``'s rule; the peers get it through their Jacobian callback,
each Jacobian being evaluated at an accepted iterate):

- ours: ``semidae.core.learning.train.train(optimizer="minpack")``: MINPACK's LM (the peers' optimizer) with the
  exact RTRL Jacobian of the Radau IIA s = 3 map, Baumgarte form, h = 0.2 s, the simulation loop
  compiled (``semidae.core.flayer.native``); also reported: ``optimizer="lm"`` (the core's Nielsen-damped LM)
  and the NumPy loop (``SEMIDAE_NATIVE=0``-equivalent ``backend="numpy"``) for the Jacobian cost;
- peer (a) "scipy_fd": ``scipy.optimize.least_squares(method="lm")`` (MINPACK) with 2-point
  forward-difference Jacobians (step √eps·max(1, |θ_i|), scipy's rule; f(θ) reused), each
  residual a ``solve_ivp`` simulation of the γ-prescribed ODE form (β closed form) with the
  same MLP: RK45, rtol 1e-8, atol 1e-8·typical, one call per hold interval with the whole
  interval as first step, the 3 sequences stacked into one ODE system (fastest settings found);
- peer (b) "casadi": single shooting on the same ODE form, one RK4 step per interval with its
  exact sensitivity recursion, CasADi SX, ``mapaccum``, C code compiled by gcc (each of -O0,
  -O1, -O2 timed; the best compile-included total is the headline), ``least_squares(method="lm")``
  with that Jacobian. Also reported: the same peer run to scipy's default convergence
  tolerances without early stopping;
- peer (c) "casadi_radau", like for like (issue 14): OUR discrete map in CasADi
  (``_casadi_radau_peer``: Radau IIA s = 3 on the 7-variable Baumgarte DAE, h = 0.2 s, the
  same zero-order hold, stages by ``casadi.rootfinder`` (``fast_newton``, the plugin CasADi
  generates as C) from our predictor, exact sensitivities by the implicit function theorem),
  ``mapaccum``, compiled at -O0/-O1/-O2 and fitted as peer (b). Its residuals and Jacobian at
  θ0 are compared with ours in the JSON (``agreement_with_ours_at_theta0``);
  ``ratios.casadi_radau_fit_cpu_over_ours`` takes its fastest fit alone. ``--radau-settings``
  runs only the study of its rootfinder settings (``RADAU_SETTINGS``: step tolerance,
  residual test, predictor, sensitivity mode), each fitted at -O1.

One-time costs of ours are timed separately in this process, with a fresh cache directory: the
SymPy model build, kernel generation (CSE, shared by the NumPy and C kernels) and the C compile.
``seconds_compile_included`` adds generation and compile to the training time. Kernels and the
library are kept on disk per model structure, so ``ours_fresh_process`` runs the training again
in a new Python process with that cache warm and times model build + loading + training (imports
apart), the like of the CasADi peer's build + compile + fit.

Test RMSE(A) of every trained network is measured by one evaluator (the core model on the
test sequences), so "the same or a worse test error" compares like with like.

Also: the cost of one RTRL pass (3 x 400 steps, states + 16 sensitivities) relative to a plain
simulation of the same batch.

Prints one JSON object. The long runs (ours, scipy_fd) are timed once by default
(``--repeats``), CasADi as the median of 3, the RTRL ratio as the median over 5 alternating
plain/RTRL pairs; shared machine.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

# BLAS single-threaded as ``semidae train`` runs it (core/interfaces/cli.py) unless set: with
# OpenBLAS's threads spinning on a busy 2-core machine the Nielsen-LM run took 2.3 CPU s instead of 0.53
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

from _common import D2R, Watch, emit, integrate_zoh, least_squares_watched, machine, median_time  # noqa: E402

from semidae.core.numerics.dae import DEG  # noqa: E402
from semidae.core.flayer import native  # noqa: E402
from semidae.core.models.description import build_model, default_description  # noqa: E402
from semidae.core.modules.laws import ExpressionLaw, NeuralModule  # noqa: E402
from semidae.core.modules.mlp import MLP, lift_coefficient_nominal  # noqa: E402
from semidae.core.data.signals import random_steps  # noqa: E402
from semidae.core.flayer.simulate import simulate  # noqa: E402
from semidae.core.learning.train import Objective, Recorded, train  # noqa: E402

SIGMA_A = 1e-3
TRAIN_SEEDS, VAL_SEEDS, TEST_SEEDS = (101, 102, 103), (201,), (301, 302, 303)
PATIENCE, MAX_ITERATIONS = 6, 40
EPS = np.finfo(float).eps


def fresh_process_training(data_file: str) -> dict:
    """In a new process with the kernel and library caches warm: build the model, load its
    kernels and compiled loop, train as ``ours`` does. Timed from before the model build
    (imports excluded and timed apart, as for the CasADi peer)."""
    t_start = time.perf_counter()
    saved = np.load(data_file)
    alpha, truth, theta0 = saved["alpha_rad"], saved["truth_A_deg"], saved["theta0"]
    max_it = int(saved["max_iterations"])
    t0 = time.perf_counter()
    model, setup = build_model(default_description())
    mlp = MLP(1, (5,), "tanh", input_low=[38 * DEG], input_high=[65 * DEG], seed=0)
    mlp.set_params(theta0)
    model.modules["lift_coefficient"] = NeuralModule(mlp)
    sel = model.select(modules=["lift_coefficient"])

    def objective(rows):
        recs = [Recorded(f"r{i}", setup.t0_s, setup.dt_s, alpha[i], {"A_deg": truth[i]}) for i in rows]
        return Objective(model, setup, sel, recs, sigma={"A_deg": SIGMA_A})

    res = train(objective(range(0, 3)), validation=objective(range(3, 4)), max_iterations=max_it,
                patience=PATIENCE, optimizer="minpack")
    seconds = time.perf_counter() - t0
    return {"seconds": seconds, "data_load_seconds": t0 - t_start, "theta": res.theta.tolist()}


def _fresh_process(alpha_rad, truth_A_deg, theta0, max_it) -> dict:
    import json
    import subprocess
    import sys

    with tempfile.TemporaryDirectory() as tmp:
        data_file = os.path.join(tmp, "data.npz")
        np.savez(data_file, alpha_rad=alpha_rad, truth_A_deg=truth_A_deg, theta0=theta0, max_iterations=max_it)
        code = ("import time; t = time.perf_counter(); import json, sys; sys.path.insert(0, {here!r}); "
                "import bench_training as b, scipy.optimize; imports = time.perf_counter() - t; "
                "r = b.fresh_process_training({f!r}); r['import_seconds'] = imports; print(json.dumps(r))"
                ).format(here=os.path.dirname(os.path.abspath(__file__)), f=data_file)
        t = time.perf_counter()
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=dict(os.environ))
        wall = time.perf_counter() - t
    if out.returncode != 0:
        return {"ok": False, "reason": out.stderr[-2000:]}
    r = json.loads(out.stdout.strip().splitlines()[-1])
    r.update(ok=True, process_wall_seconds=wall)
    return r


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short sequences and few iterations (CI smoke run)")
    ap.add_argument("--repeats", type=int, default=1, help="runs of the long trainings (ours, scipy_fd)")
    ap.add_argument("--skip-fd", action="store_true", help="leave out the finite-difference peer")
    ap.add_argument("--ours-only", action="store_true",
                    help="only our two optimizers (minpack, lm): no peers, NumPy loop or fresh process")
    ap.add_argument("--radau-settings", action="store_true",
                    help="only the settings study of the CasADi Radau peer (rootfinder tolerances, predictor, "
                         "sensitivity mode): each fitted as the peer is, at -O1")
    args = ap.parse_args(argv)
    quick = args.quick
    steps = 60 if quick else 400
    max_it = 4 if quick else MAX_ITERATIONS
    short_repeats = 1 if quick else 3
    opts = ("-O1",) if quick else ("-O0", "-O1", "-O2")

    # ---------------------------------------------------------------- one-time costs, cold cache
    os.environ["SEMIDAE_CACHE_DIR"] = tempfile.mkdtemp(prefix="semidae-bench-cache-")
    t = time.perf_counter()
    model, setup = build_model(default_description())
    t_build = time.perf_counter() - t
    t = time.perf_counter()
    model._kernels_for(setup.form)  # SymPy Jacobians + CSE (shared by the NumPy and the C kernels)
    t_kernels = time.perf_counter() - t
    t = time.perf_counter()
    compiled = native.library(model, setup.form) is not None
    t_compile = time.perf_counter() - t
    one_time = {"model_build_seconds": t_build, "kernel_generation_seconds": t_kernels,
                "c_source_and_compile_seconds": t_compile, "compiled": compiled,
                "compiler_flags": native.cflags(),
                "note": "cold: a fresh compile cache; generation + compile are paid once per model structure "
                        "and machine, later processes load the cached library"}

    # ---------------------------------------------------------------- data and network
    seeds = TRAIN_SEEDS + VAL_SEEDS + TEST_SEEDS
    alpha_deg = np.stack([random_steps(steps, seed=s) for s in seeds])
    model.modules["lift_coefficient"] = ExpressionLaw("lift_failure")
    truth = simulate(model, alpha_deg[:, :, None] * DEG, setup.y0, t0=setup.t0_s, h=setup.dt_s,
                     stages=setup.stages, form=setup.form).channel("A_deg")
    mlp = MLP(1, (5,), "tanh", input_low=[38 * DEG], input_high=[65 * DEG], seed=0)
    pre = mlp.pretrain(lambda x: lift_coefficient_nominal(x[:, 0]))
    theta0 = mlp.get_params()
    model.modules["lift_coefficient"] = NeuralModule(mlp)
    sel = model.select(modules=["lift_coefficient"])
    groups = {"train": slice(0, 3), "validation": slice(3, 4), "test": slice(4, 7)}
    data = {k: (alpha_deg[s] * D2R, truth[s]) for k, s in groups.items()}

    def objective(name, **kw):
        a, A = data[name]
        recs = [Recorded(f"{name}{i}", setup.t0_s, setup.dt_s, a[i], {"A_deg": A[i]}) for i in range(len(a))]
        return Objective(model, setup, sel, recs, sigma={"A_deg": SIGMA_A}, **kw)

    tr_obj, val_obj, test_obj = objective("train"), objective("validation"), objective("test")

    def rmse(obj, theta):
        return obj.errors(np.asarray(theta, dtype=float))["A_deg"]["rmse"]

    def scores(theta):
        return {"train_rmse_A_deg": rmse(tr_obj, theta), "validation_rmse_A_deg": rmse(val_obj, theta),
                "test_rmse_A_deg": rmse(test_obj, theta)}

    nominal = scores(theta0)

    # ---------------------------------------------------------------- RTRL pass vs plain simulation
    u3 = data["train"][0][:, :, None]
    model.set_parameter_vector(sel, theta0)
    kw = dict(t0=setup.t0_s, h=setup.dt_s, stages=setup.stages, form=setup.form)

    def rtrl_ratio(backend):
        simulate(model, u3, setup.y0, parameters=sel, backend=backend, **kw)  # warm-up
        # alternate plain and RTRL runs in pairs so both see the same load; ratio per pair, median
        cpu_plain, cpu_rtrl, runs_plain, runs_rtrl = [], [], [], []
        for _ in range(1 if quick else 5):
            runs_plain.append(median_time(lambda: simulate(model, u3, setup.y0, backend=backend, **kw), 1,
                                          cpu_plain)[0])
            runs_rtrl.append(median_time(lambda: simulate(model, u3, setup.y0, parameters=sel, backend=backend,
                                                          **kw), 1, cpu_rtrl)[0])
        pair = [r / p for r, p in zip(runs_rtrl, runs_plain)]
        return {"backend": backend, "batch": "3 sequences x %d steps in one call" % steps, "parameters": sel.size,
                "plain_seconds": float(np.median(runs_plain)), "rtrl_seconds": float(np.median(runs_rtrl)),
                "ratio": float(np.median(pair)), "ratio_per_pair": pair, "plain_runs": runs_plain,
                "rtrl_runs": runs_rtrl, "cpu_ratio": float(np.median([r / p for r, p in zip(cpu_rtrl, cpu_plain)])),
                "target": "<= 3"}

    rtrl = rtrl_ratio("native" if compiled else "numpy")
    rtrl_numpy = rtrl_ratio("numpy") if compiled else None

    # ---------------------------------------------------------------- ours
    def run_ours(optimizer, use_native=True, repeats=args.repeats):
        def once():
            model.set_parameter_vector(sel, theta0)
            for o in (tr_obj, val_obj):
                o.stats.update(simulations=0, jacobians=0, seconds=0.0)
            res = train(tr_obj, validation=val_obj, max_iterations=max_it, patience=PATIENCE, optimizer=optimizer)
            return res, dict(tr_obj.stats), dict(val_obj.stats)

        if not use_native:
            os.environ["SEMIDAE_NATIVE"] = "0"
        try:
            cpu: list = []
            t_run, runs, (res, st_tr, st_val) = median_time(once, repeats, cpu)
        finally:
            os.environ.pop("SEMIDAE_NATIVE", None)
        name = {"minpack": "MINPACK LM (scipy least_squares method='lm')", "lm": "the core's Nielsen-damped LM"}
        return {"method": f"semidae.core.learning.train.train(optimizer={optimizer!r}): {name[optimizer]} with the exact RTRL "
                          f"Jacobian, Radau IIA s=3, Baumgarte form, h=0.2 s, validation early stopping; simulation "
                          f"loop {'compiled (semidae.core.flayer.native)' if use_native and compiled else 'in NumPy'}",
                "seconds": t_run, "runs": runs, "cpu_seconds": float(np.median(cpu)),
                "seconds_compile_included": t_run + (t_compile if use_native and compiled else 0.0),
                "iterations": max(r["iteration"] for r in res.history), "jacobians": st_tr["jacobians"],
                "simulations": st_tr["simulations"] + st_val["simulations"],
                "seconds_in_simulation_and_rtrl": st_tr["seconds"] + st_val["seconds"], "status": res.status,
                "seconds_per_jacobian_iteration": t_run / max(1, st_tr["jacobians"]), **scores(res.theta),
                "_theta": res.theta}

    ours = run_ours("minpack", repeats=max(args.repeats, short_repeats))
    t_ours = ours["seconds"]
    theta_ours = ours.pop("_theta")
    if args.radau_settings:
        result = {"benchmark": "training_casadi_radau_settings", "quick": quick, "steps": steps,
                  "ours": {k: ours[k] for k in ("cpu_seconds", "seconds", "runs", "jacobians", "test_rmse_A_deg")},
                  "variants": _radau_settings_study(mlp, data, theta0, max_it, short_repeats, scores, tr_obj,
                                                    objective("train", newton_tolerance=1e-12)),
                  "loadavg_1min_at_end": os.getloadavg()[0], "machine": machine()}
        emit(result)
        return result
    fresh = {"ok": False, "reason": "--ours-only"} if args.ours_only else _fresh_process(np.concatenate([data["train"][0], data["validation"][0]]),
                           np.concatenate([data["train"][1], data["validation"][1]]), theta0, max_it)
    if fresh.get("ok"):
        fresh["same_weights_as_ours"] = bool(np.allclose(fresh.pop("theta"), theta_ours, rtol=1e-6, atol=1e-9))
        fresh["note"] = ("a new Python process, kernel and library caches warm (any earlier run on this machine): "
                         "model build + kernel and library load + training; imports timed apart")
    ours_lm = run_ours("lm")
    ours_numpy = run_ours("minpack", use_native=False, repeats=1) if compiled and not (quick or args.ours_only) else None
    for r in (ours_lm, ours_numpy):
        if r:
            r.pop("_theta")

    # ---------------------------------------------------------------- peer (a): scipy FD over solve_ivp
    def peer_sim(name, theta):
        a, _ = data[name]
        X, _ = integrate_zoh(a, lambda al: mlp.value(al[:, None], theta), method="RK45", rtol=1e-8,
                             carry_step="interval")
        return X[:, :, 4] / D2R

    def peer_resid(name, theta):
        return ((peer_sim(name, theta) - data[name][1]) / SIGMA_A).ravel()

    fd = None
    if not (args.skip_fd or args.ours_only):
        def run_fd():
            count = {"residuals": 0}
            cache = {}

            def fun(th):
                count["residuals"] += 1
                r = peer_resid("train", th)
                cache.clear()
                cache[th.tobytes()] = r
                return r

            def jac(th):
                f0 = cache.get(th.tobytes())
                f0 = fun(th) if f0 is None else f0
                J = np.empty((f0.size, th.size))
                for i in range(th.size):
                    hi = EPS**0.5 * max(1.0, abs(th[i]))
                    e = th.copy()
                    e[i] += hi
                    count["residuals"] += 1
                    J[:, i] = (peer_resid("train", e) - f0) / hi
                return J

            def val_rmse(th):
                count["residuals"] += 1
                return float(np.sqrt(np.mean((peer_resid("validation", th) * SIGMA_A) ** 2)))

            watch = Watch(val_rmse, PATIENCE, max_it)
            out = least_squares_watched(fun, jac, theta0.copy(), watch)
            return out, watch, count

        cpu_fd: list = []
        t_fd, runs_fd, (out, watch, count) = median_time(run_fd, args.repeats, cpu_fd)
        fd = {"method": "scipy least_squares(method='lm') with 2-point forward differences; residuals from solve_ivp "
                        "RK45 rtol=1e-8 per hold interval (first_step = interval), 3 sequences stacked; "
                        "same validation early stopping",
              "seconds": t_fd, "runs": runs_fd, "cpu_seconds": float(np.median(cpu_fd)), "jacobians": watch.jacobians, "residual_evaluations": count["residuals"],
              "status": out["status"], **scores(out["theta"]),
              "seconds_per_jacobian_iteration": t_fd / max(1, watch.jacobians),
              "peer_model_train_rmse_at_start_A_deg": float(np.sqrt(np.mean((peer_resid("train", theta0) * SIGMA_A) ** 2)))}

    # ---------------------------------------------------------------- peer (b): CasADi
    cas = {"ok": False, "reason": "--ours-only"} if args.ours_only else _casadi_peer(mlp, data, theta0, max_it, opts,
                                                                                    short_repeats, scores, quick)
    cas.pop("_functions", None)
    cas_radau = {"ok": False, "reason": "--ours-only"} if args.ours_only else _casadi_radau_peer(
        mlp, data, theta0, max_it, opts, short_repeats, scores, quick, tr_obj)

    test_ours = ours["test_rmse_A_deg"]
    # the same test error to 1e-6 relative counts as the same (the Radau peer ends on our iterate)
    condition = {name: (peer["test_rmse_A_deg"] >= test_ours * (1 - 1e-6))
                 for name, peer in (("scipy_fd", fd), ("casadi", cas), ("casadi_radau", cas_radau))
                 if peer and peer.get("ok", True)}
    result = {
        "benchmark": "training_paper_experiment",
        "issue": 3,
        "quick": quick,
        "steps": steps,
        "protocol": f"same data, network and pretrained start; keep best validation RMSE(A), patience {PATIENCE}, "
                    f"at most {max_it} iterations; test RMSE by the core model on the test sequences",
        "pretraining": pre,
        "nominal_start": nominal,
        "one_time_costs": one_time,
        "rtrl_vs_plain": rtrl,
        "rtrl_vs_plain_numpy_loop": rtrl_numpy,
        "peer_test_error_same_or_worse": condition,
        "ours": ours,
        "ours_nielsen_lm": ours_lm,
        "ours_numpy_loop": ours_numpy,
        "ours_fresh_process": fresh,
        "scipy_fd": fd,
        "casadi": cas,
        "casadi_radau": cas_radau,
        "ratios": {
            "scipy_fd_time_over_ours": (fd["seconds"] / t_ours) if fd else None,
            "casadi_time_compile_included_over_ours": (cas["seconds_compile_included"] / t_ours) if cas.get("ok") else None,
            "casadi_time_compile_included_over_ours_compile_included":
                (cas["seconds_compile_included"] / ours["seconds_compile_included"]) if cas.get("ok") else None,
            "casadi_time_compile_included_over_ours_fresh_process":
                (cas["seconds_compile_included"] / fresh["seconds"]) if cas.get("ok") and fresh.get("ok") else None,
            "casadi_time_compile_excluded_over_ours": (cas["seconds_compile_excluded"] / t_ours) if cas.get("ok") else None,
            "scipy_fd_cpu_over_ours": (fd["cpu_seconds"] / ours["cpu_seconds"]) if fd else None,
            "casadi_fit_cpu_over_ours": (cas["fit_cpu_seconds"] / ours["cpu_seconds"]) if cas.get("ok") else None,
            "casadi_radau_fit_cpu_over_ours":
                (cas_radau["best_fit_alone"]["fit_cpu_seconds"] / ours["cpu_seconds"]) if cas_radau.get("ok") else None,
            "casadi_radau_time_compile_excluded_over_ours":
                (cas_radau["seconds_compile_excluded"] / t_ours) if cas_radau.get("ok") else None,
            "casadi_radau_time_compile_included_over_ours":
                (cas_radau["seconds_compile_included"] / t_ours) if cas_radau.get("ok") else None,
            "casadi_radau_fit_cpu_over_casadi_fit_cpu":
                (cas_radau["best_fit_alone"]["fit_cpu_seconds"] / cas["best_fit_alone"]["fit_cpu_seconds"])
                if cas_radau.get("ok") and cas.get("ok") else None,
            "note": "time ratios are peer/ours (above 1: ours faster); 'ours' is training with the compiled library "
                    "loaded, 'ours_compile_included' adds C source generation and gcc from a cold cache; cpu ratios "
                    "use this process's CPU time; casadi_radau_fit_cpu_over_ours takes that peer's fastest fit "
                    "(best_fit_alone, any -O level), casadi_fit_cpu_over_ours the RK4 peer's best compile-included "
                    "variant, as before",
            "targets": {"scipy_fd_time_over_ours": ">= 10", "casadi_time_compile_included_over_ours": ">= 1",
                        "rtrl_vs_plain.ratio": "<= 3"},
        },
        "timing": f"ours: median of {max(args.repeats, short_repeats)}; scipy_fd and the other variants of ours: "
                  f"{args.repeats} run(s); CasADi: median of {short_repeats}; RTRL ratio: "
                  "median over alternating plain/RTRL pairs",
        "loadavg_1min_at_end": os.getloadavg()[0],
        "machine": machine(),
    }
    emit(result)
    return result


def _casadi_peer(mlp, data, theta0, max_it, opts, repeats, scores, quick) -> dict:
    """Peer (b): the RK4 single-shooting peer (``_casadi_peer``), each of ``opts``, early stopping,
    and (full runs) the same to scipy's default convergence."""
    try:
        import casadi  # noqa: F401
    except ImportError:
        return {"ok": False, "reason": "casadi is not installed (pip install casadi; bench extra)"}
    import _casadi_peer as cp

    result = _casadi_fits(lambda: cp.build(mlp, {"train": data["train"], "validation": data["validation"]}, SIGMA_A),
                          theta0, max_it, opts, repeats, scores, to_convergence=not quick)
    result["method"] = ("CasADi SX single shooting, one RK4 step per interval with its exact sensitivity recursion "
                        "(mapaccum), C code by gcc, scipy least_squares(method='lm') with that Jacobian; "
                        "same validation early stopping")
    return result


def _casadi_radau_peer(mlp, data, theta0, max_it, opts, repeats, scores, quick, ours_objective) -> dict:
    """Peer (c): our discrete map in CasADi (``_casadi_radau_peer``: Radau IIA s = 3 on the Baumgarte
    DAE, stages by ``rootfinder``, IFT sensitivities), each of ``opts``, early stopping; with its
    agreement with ours at θ0 (residuals and Jacobian of the training objective)."""
    try:
        import casadi  # noqa: F401
    except ImportError:
        return {"ok": False, "reason": "casadi is not installed (pip install casadi; bench extra)"}
    import _casadi_radau_peer as rp

    settings = dict(rp.DEFAULT)
    result = _casadi_fits(lambda: rp.build(mlp, {"train": data["train"], "validation": data["validation"]}, SIGMA_A,
                                           **settings), theta0, max_it, opts, repeats, scores, to_convergence=False)
    r_ours, J_ours = ours_objective.residuals(theta0, jacobian=True)
    r_peer, J_peer = (np.asarray(x) for x in result.pop("_functions")["train_rJ"](theta0))
    result["method"] = ("CasADi: our discrete map (Radau IIA s=3 on the 7-variable Baumgarte DAE, h=0.2 s, "
                        "zero-order hold) in SX, stages by casadi.rootfinder from our predictor, exact sensitivities "
                        "by the implicit function theorem (forward mode through the rootfinder), mapaccum, C code by "
                        "gcc, scipy least_squares(method='lm') with that Jacobian; same validation early stopping")
    result["settings"] = settings
    result["ours_newton_tolerance"] = ours_objective.newton_tolerance
    result["agreement_with_ours_at_theta0"] = {
        "residuals_relative": float(np.linalg.norm(r_peer.ravel() - r_ours) / np.linalg.norm(r_ours)),
        "jacobian_relative": float(np.linalg.norm(J_peer - J_ours) / np.linalg.norm(J_ours)),
        "note": "‖peer − ours‖/‖ours‖ of the training objective at the pretrained start, ours at its training "
                "Newton tolerance (tests/test_casadi_radau_peer.py checks both at 1e-12)"}
    return result


#: what the settings study tries, each against the peer's defaults (``_casadi_radau_peer.DEFAULT``)
RADAU_SETTINGS = (
    {"abstolStep": 1e-10}, {"abstolStep": 1e-8}, {"abstolStep": 1e-6}, {"abstolStep": 1e-5}, {"abstolStep": 1e-4},
    {"predictor": False}, {"sensitivity": "jacobian"}, {"abstol": 1e-10},
)


def _radau_settings_study(mlp, data, theta0, max_it, repeats, scores, ours_objective, ours_tight) -> list[dict]:
    """The CasADi Radau peer under each of :data:`RADAU_SETTINGS`: fit CPU (gcc -O1, median of
    ``repeats``), test error, and its residuals and Jacobian at θ0 against ours at the training
    Newton tolerance and at 1e-12 (‖peer − ours‖/‖ours‖); then its Newton iterations per step at
    the default settings, with and without the predictor (``newton_iterations``)."""
    import _casadi_radau_peer as rp

    r_ours, J_ours = ours_objective.residuals(theta0, jacobian=True)
    r_tight, J_tight = ours_tight.residuals(theta0, jacobian=True)
    rel = lambda a, b: float(np.linalg.norm(np.ravel(a) - np.ravel(b)) / np.linalg.norm(b))  # noqa: E731
    out = []
    for change in RADAU_SETTINGS:
        settings = {**rp.DEFAULT, **change}
        res = _casadi_fits(lambda: rp.build(mlp, {"train": data["train"], "validation": data["validation"]}, SIGMA_A,
                                            **settings), theta0, max_it, ("-O1",), repeats, scores, to_convergence=False)
        f = res.pop("_functions")
        ts_r, ts_rJ = [], []
        for _ in range(5):
            median_time(lambda: f["train_r"](theta0), 1, ts_r)
            median_time(lambda: f["train_rJ"](theta0), 1, ts_rJ)
        r_p, J_p = (np.asarray(x) for x in f["train_rJ"](theta0))
        out.append({"settings": settings, "fit_cpu_seconds": res["fit_cpu_seconds"], "fit_seconds": res["seconds_compile_excluded"],
                    "compile_seconds": res["compile_seconds"], "jacobians": res["jacobians"],
                    "residual_evaluations": res["residual_evaluations"],
                    "residuals_cpu_seconds": float(np.median(ts_r)), "jacobian_cpu_seconds": float(np.median(ts_rJ)),
                    "test_rmse_A_deg": res["test_rmse_A_deg"],
                    "residuals_vs_ours": rel(r_p, r_ours), "residuals_vs_ours_1e-12": rel(r_p, r_tight),
                    "jacobian_vs_ours": rel(J_p, J_ours), "jacobian_vs_ours_1e-12": rel(J_p, J_tight)})
    for predictor in (True, False):  # CasADi's Newton iterations per step along the training sequences
        out.append({"settings": {**rp.DEFAULT, "predictor": predictor},
                    "newton_iterations_per_step": rp.newton_iterations(mlp, theta0, data["train"][0],
                                                                       predictor=predictor)})
    return out


def _casadi_fits(build, theta0, max_it, opts, repeats, scores, to_convergence: bool) -> dict:
    """A CasADi peer's fits: build its functions (timed), compile them at each of ``opts``, fit
    each with MINPACK and our stopping protocol (median of ``repeats``); the best
    compile-included variant is the headline, every variant listed."""
    import casadi
    import _casadi_peer as cp

    t = time.perf_counter()
    funcs = build()
    t_build = time.perf_counter() - t
    variants = []
    for opt in opts:
        loaded, t_compile, how = cp.compile_functions(funcs, opt)
        r_tr, rJ_tr, r_val = loaded["train_r"], loaded["train_rJ"], loaded["validation_r"]

        def run(early=True):
            count = {"residuals": 0, "jacobians": 0}

            def fun(th):
                count["residuals"] += 1
                return np.asarray(r_tr(th)).ravel()

            def jac(th):
                count["jacobians"] += 1
                return np.asarray(rJ_tr(th)[1])

            def val_rmse(th):
                return float(np.sqrt(np.mean((np.asarray(r_val(th)).ravel() * SIGMA_A) ** 2)))

            watch = Watch(val_rmse, PATIENCE, max_it) if early else None
            out = least_squares_watched(fun, jac, theta0.copy(), watch)
            return out, count

        cpu_fit: list = []
        t_fit, runs_fit, (out, count) = median_time(run, repeats, cpu_fit)
        variants.append({"compiler_flags": opt, "how": how, "compile_seconds": t_compile, "fit_seconds": t_fit,
                         "fit_runs": runs_fit, "fit_cpu_seconds": float(np.median(cpu_fit)),
                         "fit_cpu_runs": cpu_fit,
                         "seconds_compile_included": t_build + t_compile + t_fit,
                         "jacobians": count["jacobians"], "residual_evaluations": count["residuals"],
                         "status": out["status"], "theta": out["theta"], "run": run, "functions": loaded})
    best = min(variants, key=lambda v: v["seconds_compile_included"])
    fastest_fit = min(variants, key=lambda v: v["fit_cpu_seconds"])
    result = {"ok": True,
              "casadi_version": casadi.__version__, "build_seconds": t_build, "compiler_flags": best["compiler_flags"],
              "how": best["how"],
              "seconds_compile_included": best["seconds_compile_included"],
              "seconds_compile_excluded": best["fit_seconds"],
              "compile_seconds": best["compile_seconds"], "fit_cpu_seconds": best["fit_cpu_seconds"],
              "best_fit_alone": {k: fastest_fit[k] for k in ("compiler_flags", "fit_seconds", "fit_cpu_seconds")},
              "jacobians": best["jacobians"],
              "residual_evaluations": best["residual_evaluations"], "status": best["status"],
              "fit_seconds_per_jacobian_iteration": best["fit_seconds"] / max(1, best["jacobians"]),
              **scores(best["theta"]),
              "variants": [{k: v for k, v in x.items() if k not in ("theta", "run", "functions")} for x in variants],
              "_functions": best["functions"]}
    if to_convergence:
        t_conv, _, (out, count) = median_time(lambda: best["run"](early=False), 1)
        result["to_convergence"] = {"note": "no early stopping, scipy's default tolerances and max_nfev",
                                    "fit_seconds": t_conv, "jacobians": count["jacobians"], "status": out["status"],
                                    **scores(out["theta"])}
    return result


if __name__ == "__main__":
    main()
