"""Shared pieces of the benchmark scripts: timing, JSON output and the peers' reentry ODE.

The peers integrate the γ-prescribed ODE form of the reentry model (SPEC.md), written here
with NumPy independently of the core (the same approach as ``tests/reference_reentry.py``,
which benchmarks must not import): γ = γ_ref(τ) exactly, so the DAE becomes an ODE in
x = (H, ξ, λ, V, A), with the bank angle in closed form from γ' = γ'_ref:

    L cos β /(m V) = γ'_ref − [(V/r − g/V) cos γ + 2Ω cos λ sin A + Ω² r cos λ (sin λ cos A sin γ + cos λ cos γ)/V]

The lift and drag coefficients depend on α only, and α is held over each sample interval, so a
peer evaluates C_L and C_D once per interval and passes them in (``rhs(t, x, CL, CD)``).
Every function broadcasts over trailing axes: x may be (5,), (5, k) (scipy's ``vectorized``)
or (5, B) for B trajectories stacked into one system.
"""

from __future__ import annotations

import json
import statistics
import sys
import time
from pathlib import Path
from typing import Callable

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as a script from a source checkout
    sys.path.insert(0, str(ROOT))

from semidae.core.common.files import jsonable  # noqa: E402

S, MASS, AE, OMEGA, MU = 249.9092, 87045.283, 6371203.92, 7.29211585e-5, 3.9860319994e14
RHO0, HS, CL0, CD0, KD, T0 = 1.2255708, 7254.24, 2.7705917645, 0.29344667, 2.0, 419.0
TAU_FAIL, FREQ_FAIL = 0.0128, 80.0
D2R = np.pi / 180
#: initial state (H m, ξ rad, λ rad, V m/s, A rad) of SPEC.md
X0 = np.array([75883.0, 183.83878 * D2R, 34.413 * D2R, 7260.512, 67.681 * D2R])
#: typical magnitudes of x, for absolute tolerances atol = rtol · TYPICAL
TYPICAL = np.array([1e5, 1.0, 1.0, 1e4, 1.0])


def lift_nominal(alpha):
    sa = np.sin(alpha)
    return CL0 * np.abs(sa) * sa * np.cos(alpha)


def lift_failure(alpha):
    return lift_nominal(alpha) + TAU_FAIL * np.sin(FREQ_FAIL * alpha)


def drag_nominal(alpha):
    return CD0 + KD * np.abs(np.sin(alpha)) ** 3


def gamma_ref(tau):
    return -(1 + 9 * (tau / 200) ** 2) * D2R


def gamma_ref_dot(tau):
    return -(18 * tau / 40000) * D2R


def cos_bank(t, x, CL):
    """cos β from the prescribed γ (closed form); x (5, ...), CL broadcastable to x[0]."""
    H, xi, lat, V, A = x[0], x[1], x[2], x[3], x[4]
    tau = t - T0
    gam = gamma_ref(tau)
    r = H + AE
    g = MU / r**2
    L = 0.5 * RHO0 * np.exp(-H / HS) * V**2 * S * CL
    rest = ((V / r - g / V) * np.cos(gam) + 2 * OMEGA * np.cos(lat) * np.sin(A)
            + OMEGA**2 * r * np.cos(lat) / V * (np.sin(lat) * np.cos(A) * np.sin(gam) + np.cos(lat) * np.cos(gam)))
    return (gamma_ref_dot(tau) - rest) * MASS * V / L


def rhs(t, x, CL, CD):
    """x' for x = (H, ξ, λ, V, A) of shape (5, ...); returns an array of the same shape."""
    H, xi, lat, V, A = x[0], x[1], x[2], x[3], x[4]
    gam = gamma_ref(t - T0)
    r = H + AE
    g = MU / r**2
    q = 0.5 * RHO0 * np.exp(-H / HS) * V**2
    L, D = q * S * CL, q * S * CD
    cb = cos_bank(t, x, CL)
    sb = np.sqrt(np.maximum(0.0, 1.0 - cb * cb))  # branch 0 < β < π
    cg, sg = np.cos(gam), np.sin(gam)
    cl_, sl_ = np.cos(lat), np.sin(lat)
    ca, sa = np.cos(A), np.sin(A)
    return np.stack([
        V * sg,
        V * cg * sa / (r * cl_),
        V * cg * ca / r,
        -D / MASS - g * sg - OMEGA**2 * r * cl_ * (sl_ * ca * cg - cl_ * sg),
        L * sb / (MASS * V * cg) + V / r * cg * sa * np.tan(lat) - 2 * OMEGA * (cl_ * ca * np.tan(gam) - sl_)
        + OMEGA**2 * r * cl_ * sl_ * sa / (V * cg),
    ])


def integrate_zoh(alpha_rad: np.ndarray, cl: Callable, *, method: str, rtol: float, h: float = 0.2,
                  atol: np.ndarray | None = None, vectorized: bool = False, carry_step: bool | str = True,
                  x0: np.ndarray = X0, t0: float = T0) -> tuple[np.ndarray, dict]:
    """Integrate B trajectories as one stacked system, one ``solve_ivp`` call per hold interval.

    Parameters
    ----------
    alpha_rad : ndarray, shape (N+1,) or (B, N+1)   controls, row k held over [t_k, t_{k+1})
    cl : callable α (B,) -> C_L (B,)
    method, rtol, atol : solve_ivp settings (atol default rtol · TYPICAL)
    carry_step : True: start each interval with the last step size of the previous one (saves
        the start-up step selection at every control switch; it is what a user would do);
        "interval": try the whole interval as the first step (one step per interval when the
        error test passes, which also makes the result a smooth function of parameters)

    Returns
    -------
    X : ndarray, shape (B, N+1, 5)   states at the samples
    stats : dict  nfev, njev, nlu, intervals
    """
    from scipy.integrate import solve_ivp

    a = np.atleast_2d(np.asarray(alpha_rad, dtype=float))
    B, N1 = a.shape
    atol_v = np.tile((rtol * TYPICAL) if atol is None else np.broadcast_to(atol, (5,)), B)
    X = np.empty((B, N1, 5))
    X[:, 0] = x0
    x = np.tile(np.asarray(x0, dtype=float)[:, None], (1, B))  # (5, B)
    stats = {"nfev": 0, "njev": 0, "nlu": 0, "intervals": N1 - 1}
    first = None
    for k in range(N1 - 1):
        CL, CD = cl(a[:, k]), drag_nominal(a[:, k])
        tk = t0 + h * k
        if vectorized:
            def f(t, y, CL=CL, CD=CD):
                return rhs(t, y.reshape(5, B, -1), CL[:, None], CD[:, None]).reshape(5 * B, -1)
        else:
            def f(t, y, CL=CL, CD=CD):
                return rhs(t, y.reshape(5, B), CL, CD).reshape(-1)
        t_next = t0 + h * (k + 1)
        if carry_step == "interval":
            first = t_next - tk
        kw = {"first_step": first} if first else {}
        sol = solve_ivp(f, (tk, t_next), x.reshape(-1), method=method, rtol=rtol, atol=atol_v,
                        vectorized=vectorized, **kw)
        if sol.status != 0:
            raise RuntimeError(f"solve_ivp {method} failed on interval {k}: {sol.message}")
        x = sol.y[:, -1].reshape(5, B)
        X[:, k + 1] = x.T
        stats["nfev"] += sol.nfev
        stats["njev"] += sol.njev
        stats["nlu"] += sol.nlu
        if carry_step is True and len(sol.t) > 2:
            first = min(t_next - tk, float(sol.t[-2] - sol.t[-3]))
    return X, stats


def outputs(X: np.ndarray, alpha_rad: np.ndarray, cl: Callable, h: float = 0.2, t0: float = T0) -> dict:
    """H_m, A_deg, beta_deg (B, N+1) of stacked states X (B, N+1, 5)."""
    a = np.atleast_2d(alpha_rad)
    t = t0 + h * np.arange(X.shape[1])
    cb = cos_bank(t[None, :], np.moveaxis(X, 2, 0), cl(a))
    return {"H_m": X[:, :, 0], "A_deg": X[:, :, 4] / D2R, "beta_deg": np.arccos(np.clip(cb, -1, 1)) / D2R}


class _Stop(Exception):
    pass


class Watch:
    """Validation early stopping for a peer: call at every Jacobian (= every accepted iterate)."""

    def __init__(self, validation_rmse, patience: int, max_iterations: int):
        self.validation_rmse, self.patience, self.max_iterations = validation_rmse, patience, max_iterations
        self.jacobians, self.since, self.best, self.best_theta, self.history = 0, 0, np.inf, None, []

    def __call__(self, theta: np.ndarray) -> None:
        it = self.jacobians
        self.jacobians += 1
        v = self.validation_rmse(theta)
        self.history.append(v)
        if v < self.best:
            self.best, self.best_theta, self.since = v, theta.copy(), 0
        else:
            self.since += 1
        if (it > 0 and self.since >= self.patience) or it >= self.max_iterations:
            raise _Stop


def least_squares_watched(fun, jac, theta0, watch: Watch | None, **kw) -> dict:
    from scipy.optimize import least_squares

    def jac_watched(th):
        J = jac(th)
        if watch is not None:
            watch(th)
        return J

    """scipy ``least_squares`` with ``watch`` (validation early stopping) called at every Jacobian;
    {"theta": the watch's best (or the solution), "status"}."""
    status = "converged"
    theta = None
    try:
        sol = least_squares(fun, theta0, jac=jac_watched, method="lm", **kw)
        theta, status = sol.x, f"least_squares status {sol.status}"
    except _Stop:
        status = "early_stopping"
    if watch is not None and watch.best_theta is not None:
        theta = watch.best_theta
    return {"theta": theta, "status": status}


def median_time(fn: Callable[[], object], repeats: int, cpu: list | None = None) -> tuple[float, list[float], object]:
    """Run ``fn`` ``repeats`` times; (median wall seconds, all wall seconds, last result).

    ``cpu``, if given, receives the CPU seconds of this process for each run (less sensitive
    than wall time to other jobs on a shared machine; children such as gcc are not included).
    """
    times, out = [], None
    for _ in range(max(1, repeats)):
        t, c = time.perf_counter(), time.process_time()
        out = fn()
        times.append(time.perf_counter() - t)
        if cpu is not None:
            cpu.append(time.process_time() - c)
    return statistics.median(times), times, out


def run_command(argv, env: dict, cwd, check: bool = True) -> tuple[float, float, str]:
    """(wall seconds, CPU seconds (user + system), stdout) of a command in a new process; on a loaded
    machine the wall time is mostly waiting for a core, the CPU time is what the command costs.
    A failure raises RuntimeError with the end of its stderr (``check``)."""
    import resource
    import subprocess

    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    r = subprocess.run(argv, env=env, cwd=cwd, capture_output=True, text=True)
    wall = time.perf_counter() - t
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    if check and r.returncode != 0:
        raise RuntimeError(f"{' '.join(map(str, argv))} failed ({r.returncode}): {r.stderr[-2000:]}")
    return wall, r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime, r.stdout


def emit(obj: dict) -> None:
    """Print one benchmark result as one JSON line on stdout."""
    print(json.dumps(jsonable(obj)), flush=True)


def machine() -> dict:
    import os
    import platform

    import scipy

    import time

    return {"python": platform.python_version(), "numpy": np.__version__, "scipy": scipy.__version__,
            "cpus": os.cpu_count(), "load_average_1min": os.getloadavg()[0],
            "date_utc": time.strftime("%Y-%m-%d", time.gmtime()),
            "note": "shared machine; each timed section run several times, median reported"}
