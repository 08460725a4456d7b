"""Fixed-step simulation with zero-order-hold controls: the F-layer network's forward pass.

One call advances B trajectories of N steps of size h, each with its own control sequence.
Control row k applies over [t_k, t_{k+1}) (docs/vehicle.md); after every control switch the algebraic
variable is re-solved so that the sample at t_k carries the consistent value for u_k (in the
"index2" form it is re-solved at every sample from the hidden constraint G = 2g' + g with g = 0).
Optionally the RTRL sensitivities dy/dθ, dz/dθ ride along (:mod:`semidae.core.numerics.sensitivity`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from semidae.core.common.buffers import output_array
from semidae.core.common.progress import Progress
from semidae.core.flayer import native
from semidae.core.numerics.dae import ParameterSelection
from semidae.core.numerics.radau import Counters, NewtonSettings, radau_tableau, solve_stages
from semidae.core.numerics.sensitivity import MODES, algebraic_sensitivity, h_identity_sensitivity, step_sensitivity
from semidae.core.kernels.symbolic import SymbolicDAE


BACKENDS = ("auto", "native", "numpy")


@dataclass(frozen=True)
class Trajectory:
    """A simulated batch.

    Attributes
    ----------
    t_s : ndarray, shape (N+1,) or (B, N+1)   sample times
    y : ndarray, shape (B, N+1, n)            states (SI)
    z : ndarray, shape (B, N+1, m)            algebraic variables, consistent with u at each sample
    u : ndarray, shape (B, N+1, n_u)          controls (row k held over [t_k, t_{k+1}))
    dy_dp, dz_dp : ndarray (B, N+1, n, P), (B, N+1, m, P) or None
    parameters : ParameterSelection or None   what dy_dp is with respect to
    counters : dict                            cost counters (steps, Newton iterations, ...)
    h : ndarray, shape (B, N+1, n_o) or None   the model's output equations y = h(t, y, z, u)
    dh_dp : ndarray (B, N+1, n_o, P) or None   their sensitivities
    output_variables : tuple of Variable       what h's columns are
    extrapolation : tuple of dict              where slot inputs left the range their module's
        training data visited (:func:`extrapolation_flags`); empty when they never did
    """

    t_s: np.ndarray
    y: np.ndarray
    z: np.ndarray
    u: np.ndarray
    variables: tuple
    dy_dp: np.ndarray | None = None
    dz_dp: np.ndarray | None = None
    parameters: ParameterSelection | None = None
    counters: dict | None = None
    h: np.ndarray | None = None
    dh_dp: np.ndarray | None = None
    output_variables: tuple = ()
    extrapolation: tuple = ()

    def columns(self, b: int = 0) -> dict[str, np.ndarray]:
        """Every channel of trajectory b in boundary units, keyed by CSV column (``t`` first)."""
        states, algebraic, controls = self.variables
        t = self.t_s if self.t_s.ndim == 1 else self.t_s[b]
        out = {"t": t.copy()}
        for k, v in enumerate(controls):
            out[v.column] = self.u[b, :, k] * v.scale
        for k, v in enumerate(states):
            out[v.column] = self.y[b, :, k] * v.scale
        for k, v in enumerate(algebraic):
            out[v.column] = self.z[b, :, k] * v.scale
        for k, v in enumerate(self.output_variables):
            out.setdefault(v.column, self.h[b, :, k] * v.scale)
        return out

    def channel(self, column: str) -> np.ndarray:
        """One channel for all trajectories, shape (B, N+1), boundary units."""
        states, algebraic, controls = self.variables
        for arr, vs in ((self.y, states), (self.z, algebraic), (self.u, controls), (self.h, self.output_variables)):
            for k, v in enumerate(vs):
                if v.column == column:
                    return arr[:, :, k] * v.scale
        raise KeyError(f"no channel {column!r}")

    def channel_sensitivity(self, column: str) -> np.ndarray:
        """d(channel)/dθ in boundary units, shape (B, N+1, P)."""
        states, algebraic, _ = self.variables
        for arr, vs in ((self.dy_dp, states), (self.dz_dp, algebraic), (self.dh_dp, self.output_variables)):
            for k, v in enumerate(vs):
                if v.column == column:
                    return arr[:, :, k, :] * v.scale
        raise KeyError(f"no sensitivity for channel {column!r}")


def extrapolation_flags(model: SymbolicDAE, times: np.ndarray, y: np.ndarray, z: np.ndarray,
                        u: np.ndarray) -> tuple[dict, ...]:
    """Where the slot inputs of a simulated batch leave the range their module's data visited.

    For every slot whose module has a ``visited`` range (:class:`semidae.core.modules.laws.VisitedRange`),
    every input and every trajectory b that leaves it at a sample: ``{"slot", "input",
    "trajectory", "visited_low", "visited_high", "first_time_s", "first_value", "max_excess",
    "worst_value"}`` — the first sample time outside, the input there, the largest distance
    beyond the range and the input at it (SI units of the input). Shapes: times (B, N+1),
    y (B, N+1, n), z (B, N+1, m), u (B, N+1, n_u).
    """
    slots = [s for s in model.slots if getattr(model.modules[s.name], "visited", None) is not None]
    if not slots or not np.all(np.isfinite(y)):
        return ()
    B, N1 = y.shape[:2]
    flat = lambda a: a.reshape(B * N1, -1)  # noqa: E731
    X = model.slot_input_values(times.reshape(-1), flat(y), flat(z), flat(u))
    flags = []
    for s in slots:
        rng = model.modules[s.name].visited
        x = X[s.name].reshape(B, N1, -1)
        for i, name in enumerate(s.input_names):
            lo, hi = rng.low[i], rng.high[i]
            excess = np.maximum(np.maximum(lo - x[:, :, i], x[:, :, i] - hi), 0.0)
            tol = 1e-9 * max(1.0, abs(lo), abs(hi))
            for b in range(B):
                out = np.flatnonzero(excess[b] > tol)
                if out.size:
                    k, worst = int(out[0]), int(np.argmax(excess[b]))
                    flags.append({"slot": s.name, "input": name, "trajectory": b, "visited_low": float(lo),
                                  "visited_high": float(hi), "first_time_s": float(times[b, k]),
                                  "first_value": float(x[b, k, i]), "max_excess": float(excess[b, worst]),
                                  "worst_value": float(x[b, worst, i])})
    return tuple(flags)


_EXTRAPOLATION: dict[tuple, np.ndarray] = {}


def _extrapolation_matrix(c: np.ndarray) -> np.ndarray:
    """P (s, s+1): values at 1 + c_i of the polynomial through (0, c_1..c_s), for the predictor
    (made once per tableau, read-only: a call's fixed cost is kept small)."""
    key = tuple(np.asarray(c, dtype=float).tolist())
    if key not in _EXTRAPOLATION:
        P = _extrapolation_from_nodes(np.asarray(key))
        P.flags.writeable = False
        _EXTRAPOLATION[key] = P
    return _EXTRAPOLATION[key]


def _extrapolation_from_nodes(c: np.ndarray) -> np.ndarray:
    nodes = np.concatenate([[0.0], c])
    targets = 1.0 + c
    P = np.ones((len(c), len(nodes)))
    for j, xj in enumerate(nodes):
        for k, xk in enumerate(nodes):
            if k != j:
                P[:, j] *= (targets - xk) / (xj - xk)
    return P


def simulate(
    model: SymbolicDAE,
    controls: np.ndarray,
    y0: np.ndarray,
    *,
    t0: float = 0.0,
    h: float = 0.2,
    stages: int = 3,
    form: str | None = None,
    z0_guess: np.ndarray | None = None,
    parameters: ParameterSelection | None = None,
    initial_state_parameters: tuple[int, ...] = (),
    sensitivity_mode: str = "exact",
    newton: NewtonSettings | None = None,
    progress: Progress | None = None,
    backend: str = "auto",
    substeps: int | None = None,
) -> Trajectory:
    """Simulate B trajectories with zero-order-hold controls.

    Parameters
    ----------
    model : SymbolicDAE
    controls : ndarray, shape (B, N+1, n_u) or (N+1, n_u) or (N+1,)
        Control samples in SI units; row k is held over [t_k, t_{k+1}).
    y0 : ndarray, shape (B, n) or (n,)
        Initial states (SI).
    t0, h : float
        Start time and step (s).
    stages : int
        Radau IIA stages s (order 2s − 1).
    form : str
        Algebraic form ("baumgarte" or "index2" for an index-2 model); default the index-1 form.
    parameters : ParameterSelection or None
        Compute dy/dθ and dz/dθ for these parameters (RTRL).
    initial_state_parameters : tuple of int
        Also sensitivities with respect to these initial states (appended after ``parameters``).
    sensitivity_mode : "exact" or "h_identity"
    backend : "auto", "native" or "numpy"
        "auto" runs the compiled loop (:mod:`semidae.core.flayer.native`) when it can and NumPy otherwise;
        "native" requires the compiled loop (RuntimeError when unavailable); "numpy" never
        uses it. Both give the same trajectories to the Newton tolerance.
    substeps : int, optional
        Steps of size h / substeps per sample interval, each control row held over all of them;
        the trajectory (and its sensitivities) is returned at the samples only. Default: the
        model's ``substeps`` (1 unless its model file says otherwise). For transients faster than
        the sampling (a reactor igniting between two samples): the error falls as
        substeps^-(2s-1) (Radau IIA's order) and the stage Newton iteration converges where one
        step of size h does not.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, not {backend!r}")
    if sensitivity_mode not in MODES:
        raise ValueError(f"sensitivity_mode must be one of {MODES}, not {sensitivity_mode!r}")
    if not np.isfinite(h) or h <= 0:
        raise ValueError(f"step h must be positive and finite, got {h!r}")
    m_sub = model.substeps if substeps is None else substeps
    if isinstance(m_sub, bool) or not isinstance(m_sub, (int, np.integer)) or m_sub < 1:
        raise ValueError(f"substeps must be a positive integer, got {m_sub!r}")
    if m_sub > 1:
        fine = simulate(model, held_controls(controls, m_sub), y0, t0=t0, h=h / m_sub, stages=stages, form=form,
                        z0_guess=z0_guess, parameters=parameters, initial_state_parameters=initial_state_parameters,
                        sensitivity_mode=sensitivity_mode, newton=newton, progress=progress, backend=backend,
                        substeps=1)
        return at_samples(fine, m_sub)
    form = form or model.index1_form
    if form not in model.forms():
        raise ValueError(f"form {form!r} not offered by model {model.name!r}; offers {model.forms()}")
    u, y0 = _controls_and_start(model, controls, y0)
    B, N = u.shape[0], u.shape[1] - 1
    n, m = model.n_y, model.n_z
    tab = radau_tableau(stages)
    counters = Counters()
    typical = np.array([v.typical for v in model.variables[0]] + [v.typical for v in model.variables[1]])
    settings = replace(newton or NewtonSettings(), typical=typical)  # the caller's settings stay as they were
    t0_arr = np.broadcast_to(np.asarray(t0, dtype=float), (B,)).copy()
    times = t0_arr[:, None] + h * np.arange(N + 1)[None, :]

    use_sens = parameters is not None or bool(initial_state_parameters)
    compiled = backend != "numpy" and not (use_sens and sensitivity_mode != "exact") and native.enabled()

    def consistent_start() -> None:
        z[:, 0] = model.solve_algebraic(times[:, 0], y0, u[:, 0], z0_guess, step=0)
        counters.algebraic_solves += 1

    y = output_array((B, N + 1, n))
    z = output_array((B, N + 1, m))
    y[:, 0] = y0
    if compiled:  # the C loop solves the consistent start from the model's guess (a call's fixed cost)
        z[:, 0] = model.algebraic_guess(times[:, 0], y0, u[:, 0], z0_guess, step=0)
    else:
        consistent_start()

    selection = parameters or ParameterSelection(())
    dy = dz = None
    if use_sens:
        P = selection.size + len(initial_state_parameters)
        # every row after the first is written by the loop (either path), dz's first row too
        dy = output_array((B, N + 1, n, P))
        dz = output_array((B, N + 1, m, P))
        dy[:, 0] = 0.0
        for k, i in enumerate(initial_state_parameters):
            dy[:, 0, i, selection.size + k] = 1.0

    def finish(counts: dict) -> Trajectory:
        h_out, dh = _outputs(model, times, y, z, u, dy, dz, selection) if model.outputs else (None, None)
        return Trajectory(times[0] if (times == times[:1]).all() else times, y, z, u, model.variables,
                          dy, dz, selection if use_sens else None, counts, h_out, dh, model.output_variables,
                          extrapolation_flags(model, times, y, z, u))

    extrap = _extrapolation_matrix(tab.c)
    if backend != "numpy" and not (use_sens and sensitivity_mode != "exact"):
        native_counters = native.run(model, form, tab, h, t0_arr, u, y, z, dy, dz, selection, settings, typical,
                                     extrap, required=backend == "native", solve_start=compiled)
        if native_counters is not None and "failed" in native_counters:
            if native_counters["step"] > 0:
                _raise_native_failure(model, native_counters, times, y, z, u, tab, form, h, settings)
        elif native_counters is not None:
            if progress is not None:
                progress(1.0, "simulated")
            return finish(native_counters)
        if compiled:  # the NumPy path from here on: the start solved here (its errors name the time)
            consistent_start()
    elif backend == "native":
        raise RuntimeError("the compiled F-layer computes exact sensitivities only, not 'h_identity'")
    _numpy_loop(model, form, tab, h, times, u, y, z, dy, dz, selection if use_sens else None,
                sensitivity_mode == "exact", settings, counters, extrap, progress)
    return finish(counters.as_dict())


def held_controls(controls, m: int) -> np.ndarray:
    """Controls (…, N+1, n_u) (or (N+1,)) on the grid refined m times: row k repeated m times, the
    last row once, so that row k·m + j (j < m) is row k — the zero-order hold made explicit."""
    u = np.asarray(controls, dtype=float)
    axis = 0 if u.ndim == 1 else u.ndim - 2
    n1 = u.shape[axis]
    return np.take(np.repeat(u, m, axis=axis), np.arange((n1 - 1) * m + 1), axis=axis)


def at_samples(tr: Trajectory, m: int) -> Trajectory:
    """The samples 0, m, 2m, … of a trajectory simulated on a grid refined m times."""
    def pick(a):
        return None if a is None else a[:, ::m]
    t = tr.t_s[::m] if tr.t_s.ndim == 1 else tr.t_s[:, ::m]
    return replace(tr, t_s=t, y=tr.y[:, ::m], z=tr.z[:, ::m], u=tr.u[:, ::m], dy_dp=pick(tr.dy_dp),
                   dz_dp=pick(tr.dz_dp), h=pick(tr.h), dh_dp=pick(tr.dh_dp),
                   counters={**(tr.counters or {}), "substeps": m})


def _controls_and_start(model: SymbolicDAE, controls, y0) -> tuple[np.ndarray, np.ndarray]:
    """Controls as (B, N+1, n_u) and initial states as (B, n), broadcast to one B, checked."""
    u = np.asarray(controls, dtype=float)
    if u.ndim == 1:
        u = u[:, None]
    if u.ndim == 2:
        u = u[None]
    y0 = np.atleast_2d(np.asarray(y0, dtype=float))
    B = max(u.shape[0], y0.shape[0])
    u = u.copy() if u.shape[0] == B else np.broadcast_to(u, (B,) + u.shape[1:]).copy()
    y0 = y0.copy() if y0.shape[0] == B else np.broadcast_to(y0, (B, y0.shape[1])).copy()
    if model.initial_state_hook is not None:
        y0 = model.initial_state_hook(y0, u[:, 0])
    if y0.shape[1] != model.n_y or not np.isfinite(y0).all():
        raise ValueError(f"initial state must have {model.n_y} finite values, got {y0.shape[1]}: {y0[0]}")
    if u.shape[1] < 2:
        raise ValueError("controls need at least 2 rows (one step)")
    return u, y0


def _numpy_loop(model, form, tab, h, times, u, y, z, dy, dz, selection, exact_mode, settings, counters, extrap,
                progress) -> None:
    """The step loop in NumPy, filling y, z (and dy, dz when ``selection`` is given) in place.

    Each step: predictor from the previous stages, stage Newton reusing the last converged stage
    matrix, the sensitivities (exact through the implicit function theorem, or the paper's h·I),
    and the algebraic re-solve after a control switch.
    """
    N, n, m = u.shape[1] - 1, model.n_y, model.n_z
    use_sens = selection is not None
    P = dy.shape[-1] if use_sens else 0
    exact = use_sens and exact_mode

    def resolve_sens(t_k, y_k, z_k, u_k, S_y):
        ev = model.evaluate(t_k, y_k, z_k, u_k, jacobian=True, parameters=selection)
        counters.jacobian_evaluations += 1
        return algebraic_sensitivity(_pad(ev, P), S_y), ev

    if use_sens:
        dz[:, 0], _ = resolve_sens(times[:, 0], y[:, 0], z[:, 0], u[:, 0], dy[:, 0])
    Minv = None
    prev = None  # (y_n, Y, Z) of the previous step, for the predictor
    report_every = max(1, N // 50)
    for k in range(N):
        t_k = times[:, k]
        predictor = None
        if prev is not None:
            y_prev, Y_prev, Z_prev = prev
            Yp = np.einsum("ij,bjn->bin", extrap, np.concatenate([y_prev[:, None], Y_prev], axis=1))
            predictor = (Yp, np.repeat(z[:, k][:, None, :], tab.s, axis=1))
        sol = solve_stages(model, tab, form, t_k, h, y[:, k], z[:, k], u[:, k], settings, counters,
                           # the stage matrix at the converged stages serves the sensitivities and,
                           # reused, the next step's Newton (fewer iterations than a stale one)
                           matrix_inverse=Minv, predictor=predictor, exact=True,
                           parameters=selection if exact else None,
                           step=k)
        counters.steps += 1
        Minv = sol.matrix_inverse
        prev = (y[:, k], sol.Y, sol.Z)
        y[:, k + 1] = sol.Y[:, -1]
        z_end = sol.Z[:, -1]
        if use_sens:
            if exact:
                dy[:, k + 1], dz_end = step_sensitivity(tab, h, sol, _pad(sol.evaluation, P), dy[:, k], n, m)
            else:
                ev0 = model.evaluate(t_k, y[:, k], z[:, k], u[:, k], jacobian=True, parameters=selection)
                dy[:, k + 1] = h_identity_sensitivity(h, _pad(ev0, P), dy[:, k], dz[:, k])
                dz_end = None
        switched = not np.array_equal(u[:, k + 1], u[:, k])
        if switched or (use_sens and not exact):
            z[:, k + 1] = model.solve_algebraic(times[:, k + 1], y[:, k + 1], u[:, k + 1], z_end, step=k + 1)
            counters.algebraic_solves += 1
            if use_sens:
                dz[:, k + 1], _ = resolve_sens(times[:, k + 1], y[:, k + 1], z[:, k + 1], u[:, k + 1], dy[:, k + 1])
        else:
            z[:, k + 1] = z_end
            if use_sens:
                dz[:, k + 1] = dz_end
        if progress is not None and (k % report_every == 0 or k == N - 1):
            progress((k + 1) / N, f"step {k + 1} of {N}")


def _outputs(model: SymbolicDAE, times, y, z, u, dy, dz, selection: ParameterSelection):
    """The output equations along the batch, (B, N+1, n_o), and with dy, dz their sensitivities
    (B, N+1, n_o, P): dh/dθ = h_y dy/dθ + h_z dz/dθ + ∂h/∂c for the selected constants."""
    B, N1, n = y.shape
    flat = lambda a: a.reshape(B * N1, -1)  # noqa: E731
    args = (times.reshape(-1), flat(y), flat(z), flat(u))
    if dy is None:
        return model.evaluate_outputs(*args).reshape(B, N1, -1), None
    h, h_y, h_z, _, h_c = model.evaluate_outputs(*args, jacobian=True)
    P = dy.shape[-1]
    dh = np.einsum("mon,mnp->mop", h_y, dy.reshape(B * N1, n, P))
    if z.shape[-1]:
        dh += np.einsum("mok,mkp->mop", h_z, dz.reshape(B * N1, -1, P))
    const_index = {c.name: i for i, c in enumerate(model.constants)}
    for kind, name, sl in selection.slices():
        if kind == "constant":
            dh[:, :, sl.start] += h_c[:, :, const_index[name]]
    return h.reshape(B, N1, -1), dh.reshape(B, N1, -1, P)


def _raise_native_failure(model, failure: dict, times, y, z, u, tab, form: str, h: float,
                          settings: NewtonSettings) -> None:
    """Raise the NumPy path's error for a step the compiled loop could not finish.

    The states up to the failed step k of the failed trajectory are valid, so the NumPy solver
    tries that step alone from there and raises its error (NewtonError or ConstraintError naming
    time and step) without simulating the steps before again: the algebraic re-solve after a
    switch (code 2) or the stage Newton iteration from a fresh stage matrix (the other codes).
    Re-running the whole trajectory in NumPy to fail at the same step cost ~2 s per failed trial
    of a formula's fit (1000 steps, the greenhouse of tests/support), 85 % of a 400 s diagnosis.
    If NumPy succeeds there, return: the caller then runs NumPy from the start.
    """
    k, b = failure["step"], failure["trajectory"]
    sl = slice(b, b + 1)
    if failure["failed"] == 2 and k > 0:
        model.solve_algebraic(times[sl, k], y[sl, k], u[sl, k], z[sl, k - 1], step=k)
    elif k > 0:
        solve_stages(model, tab, form, times[sl, k], h, y[sl, k], z[sl, k], u[sl, k], settings, Counters(), step=k)
    y[:, 1:] = np.nan  # nothing from the failed run is kept
    z[:, 1:] = np.nan


def _pad(ev, P: int):
    """Append zero columns for initial-state parameters (they do not enter f or G directly)."""
    if ev.f_p is None or ev.f_p.shape[2] == P:
        return ev
    extra = P - ev.f_p.shape[2]
    return replace(ev, f_p=np.concatenate([ev.f_p, np.zeros(ev.f_p.shape[:2] + (extra,))], axis=2),
                   G_p=np.concatenate([ev.G_p, np.zeros(ev.G_p.shape[:2] + (extra,))], axis=2))
