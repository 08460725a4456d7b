"""NARX black-box baseline: an MLP autoregression of the azimuth A on the control alpha.

The paper (its introduction) contrasts the semi-empirical model with the black-box dynamic
networks of the NARX type, whose weakness is the long-term forecast. This module gives that
baseline on the same recordings, evaluated the fair way: as a *free run* (its own past
predictions fed back, never the recorded outputs) from the recorded initial value only.

Model
-----
With ``a_k = A_k - A_0`` (deg, relative to the first value of the sequence), ``n_y`` output lags
and ``n_u`` input lags, the regressor at step k is ::

    x_k = [T @ (a_k, a_{k-1}, ..., a_{k-n_y+1}),  alpha_k, ..., alpha_{k-n_u+1}]   (deg)

and one step is ``a_{k+1} = a_k + f(x_k)`` (``predict_increments=True``) or ``a_{k+1} = f(x_k)``,
f an :class:`semidae.core.modules.mlp.MLP` with scaled inputs (declared ranges = the training regressors'
range plus a 5 % margin) and output map ``mean + std`` of the training targets. ``alpha_k``
applies over [t_k, t_{k+1}) (docs/vehicle.md), so it drives ``A_{k+1}``. Before the first sample the
history is constant (``A_0``, ``alpha_0``), in training and in simulation alike.

``T`` is the identity (``difference_lags=False``: the plain lags) or, by default, the invertible
map to ``(a_k, a_k - a_{k-1}, ..., a_{k-n_y+2} - a_{k-n_y+1})``: the same NARX up to a fixed
linear change of the regressor, but the increments (~0.03 deg) are no longer invisible beside
the level (~8 deg) after input scaling.

Training
--------
``series-parallel``: one-step-ahead least squares on the recorded regressors
(``scipy.optimize.least_squares``, Levenberg-Marquardt, exact Jacobian from
``MLP.value_and_grads``), with restarts. ``parallel``: then a free-run refinement (output
error), whose exact Jacobian comes from forward sensitivities of the recursion, ::

    dA_{k+1}/dθ = [dA_k/dθ] + ∂f/∂θ + Σ_j ∂f/∂a_{k-j} · dA_{k-j}/dθ,

batched over the sequences. The candidate with the best free run on the validation sequences
(training sequences if none) is kept. ``select=True`` chooses lags and width on validation.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
from scipy.optimize import least_squares

from semidae.core.modules.mlp import MLP

__all__ = ["NARX", "evaluate", "narx_baseline", "sequences_from_recordings", "SELECTION_GRID"]

#: (output_lags, input_lags, hidden) candidates tried by ``fit(select=True)``. Measured on the
#: paper's scenario (3 training sequences): (4, 4, (10,)), (6, 6, (10,)) and (2, 2, (10, 10))
#: fit the training data as well but free-run worse on unseen sequences, some diverging by degrees.
SELECTION_GRID: tuple[tuple[int, int, tuple[int, ...]], ...] = (
    (1, 1, (5,)), (1, 1, (10,)), (2, 2, (5,)), (2, 2, (10,)), (4, 2, (5,)),
)

Seq = tuple[np.ndarray, np.ndarray]


def _check_sequences(sequences: Any, name: str = "sequences") -> list[Seq]:
    """List of (alpha_deg (N+1,), A_deg (N+1,)) float arrays; ValueError naming the entry."""
    if sequences is None or len(sequences) == 0:
        raise ValueError(f"{name}: need at least one (alpha_deg, A_deg) sequence")
    out = []
    for i, s in enumerate(sequences):
        try:
            alpha, A = s
        except (TypeError, ValueError):
            raise ValueError(f"{name}[{i}]: expected a pair (alpha_deg, A_deg)") from None
        alpha = np.asarray(alpha, dtype=float).reshape(-1)
        A = np.asarray(A, dtype=float).reshape(-1)
        if alpha.shape != A.shape or alpha.size < 2:
            raise ValueError(f"{name}[{i}]: alpha_deg and A_deg need the same length >= 2, "
                             f"got {alpha.size} and {A.size}")
        for field, arr in (("alpha_deg", alpha), ("A_deg", A)):
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"{name}[{i}].{field} row {int(np.argmax(~np.isfinite(arr)))}: "
                                 "not a finite number")
        out.append((alpha, A))
    return out


def _groups(sequences: list[Seq]) -> list[list[int]]:
    """Indices of the sequences grouped by length (each group is simulated as one batch)."""
    by_len: dict[int, list[int]] = {}
    for i, (alpha, _) in enumerate(sequences):
        by_len.setdefault(alpha.size, []).append(i)
    return list(by_len.values())


def sequences_from_recordings(recordings: Sequence[Any]) -> list[Seq]:
    """(alpha_deg, A_deg) pairs from :class:`semidae.core.data.recordings.Recording` objects (need A_deg)."""
    out = []
    for r in recordings:
        if "A_deg" not in r.columns:
            raise ValueError(f"recording {r.name!r}: the NARX baseline needs an A_deg column")
        out.append((np.asarray(r.alpha_deg, float), np.asarray(r.columns["A_deg"], float)))
    return out


class NARX:
    """MLP NARX model of A_deg from alpha_deg (see the module docstring).

    Parameters
    ----------
    output_lags, input_lags : int
        n_y >= 1 and n_u >= 1.
    hidden : tuple of int
        Hidden widths of the MLP.
    activation : str
        Hidden activation (:data:`semidae.core.modules.mlp.ACTIVATIONS`).
    seed : int
        Seed of the first initialisation; restart r uses ``seed + r``.
    predict_increments : bool
        Predict ``A_{k+1} - A_k`` (default) rather than ``A_{k+1} - A_0``.
    difference_lags : bool
        Feed the output lags as level + successive differences (default) or plain lags.
    """

    def __init__(self, output_lags: int = 2, input_lags: int = 2, hidden: Sequence[int] = (10,),
                 activation: str = "tanh", seed: int = 0, predict_increments: bool = True,
                 difference_lags: bool = True) -> None:
        for field, v in (("output_lags", output_lags), ("input_lags", input_lags)):
            if isinstance(v, bool) or int(v) != v or v < 1:
                raise ValueError(f"NARX {field} must be an integer >= 1, got {v!r}")
        self.output_lags = int(output_lags)
        self.input_lags = int(input_lags)
        self.hidden = tuple(int(h) for h in hidden)
        self.activation = activation
        self.seed = int(seed)
        self.predict_increments = bool(predict_increments)
        self.difference_lags = bool(difference_lags)
        ny = self.output_lags
        T = np.eye(ny)
        if self.difference_lags:
            for j in range(1, ny):
                T[j, j - 1], T[j, j] = 1.0, -1.0
        self._T = T
        self.mlp: MLP | None = None
        self.report_: dict[str, Any] = {}

    @property
    def n_inputs(self) -> int:
        """Regressor length n_y + n_u."""
        return self.output_lags + self.input_lags

    @property
    def n_params(self) -> int:
        """Number of MLP weights (after fit)."""
        return self._require().n_params

    def describe(self) -> str:
        """Tag such as ``'NARX(ny=2, nu=2, 4-10-1 tanh, increments)'``."""
        arch = "-".join(str(s) for s in (self.n_inputs, *self.hidden, 1)) + f" {self.activation}"
        return (f"NARX(ny={self.output_lags}, nu={self.input_lags}, {arch}, "
                f"{'increments' if self.predict_increments else 'levels'})")

    __repr__ = describe

    def _require(self) -> MLP:
        if self.mlp is None:
            raise RuntimeError(f"{self.describe()}: not fitted (call fit or from_dict)")
        return self.mlp

    # ---------------------------------------------------------------- regressors
    def _lagged(self, x: np.ndarray, n: int) -> np.ndarray:
        """(N, n) matrix of x_k, x_{k-1}, ..., x_{k-n+1} for k = 0..N-1, constant history."""
        N = x.size - 1
        padded = np.concatenate([np.full(n - 1, x[0]), x[:N]])
        return np.stack([padded[n - 1 - j: n - 1 - j + N] for j in range(n)], axis=1)

    def regression(self, sequences: Sequence[Seq]) -> tuple[np.ndarray, np.ndarray]:
        """One-step regressors and targets of recorded sequences.

        Returns
        -------
        X : ndarray, shape (sum N_i, n_y + n_u)
        y : ndarray, shape (sum N_i,)
            ``A_{k+1} - A_k`` or ``A_{k+1} - A_0`` (deg).
        """
        Xs, ys = [], []
        for alpha, A in _check_sequences(sequences):
            a = A - A[0]
            XA = self._lagged(a, self.output_lags) @ self._T.T
            Xs.append(np.hstack([XA, self._lagged(alpha, self.input_lags)]))
            ys.append(a[1:] - a[:-1] if self.predict_increments else a[1:])
        return np.vstack(Xs), np.concatenate(ys)

    def one_step(self, sequences: Sequence[Seq], theta: Any = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One-step-ahead (series-parallel) predictions on recorded regressors.

        Returns
        -------
        prediction : ndarray, shape (M,)
            Predicted targets (same convention as :meth:`regression`), M = sum N_i.
        d_prediction_d_theta : ndarray, shape (M, P)
            Exact (backpropagation through the MLP).
        target : ndarray, shape (M,)
        """
        X, y = self.regression(sequences)
        v, _, dth = self._require().value_and_grads(X, None if theta is None else np.asarray(theta, float))
        return v, dth, y

    def _new_mlp(self, X: np.ndarray, y: np.ndarray, seed: int) -> MLP:
        lo, hi = X.min(axis=0), X.max(axis=0)
        span = np.maximum(hi - lo, 1e-6 * np.maximum(np.abs(hi), 1.0))
        sd = float(np.std(y))
        return MLP(self.n_inputs, self.hidden, self.activation, lo - 0.05 * span, hi + 0.05 * span,
                   output_scale=sd if sd > 0 else 1.0, output_offset=float(np.mean(y)), seed=seed)

    # ---------------------------------------------------------------- free run
    def _run(self, alpha: np.ndarray, A0: np.ndarray, theta: np.ndarray | None,
             sensitivities: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """Batched free run: alpha (B, N+1), A0 (B,) -> A (B, N+1) and dA/dθ (B, N+1, P)."""
        mlp = self._require()
        B, N1 = alpha.shape
        ny, nu, P = self.output_lags, self.input_lags, mlp.n_params
        a = np.zeros((B, ny))                               # a_k, ..., a_{k-ny+1}
        U = np.concatenate([np.repeat(alpha[:, :1], nu - 1, axis=1), alpha], axis=1)
        out = np.zeros((B, N1))
        S = np.zeros((B, ny, P)) if sensitivities else None
        dA = np.zeros((B, N1, P)) if sensitivities else None
        for k in range(N1 - 1):
            u = U[:, k:k + nu][:, ::-1]                         # alpha_k .. alpha_{k-nu+1}
            x = np.hstack([a @ self._T.T, u])
            if sensitivities:
                v, dx, dth = mlp.value_and_grads(x, theta)
                dv_da = dx[:, :ny] @ self._T                    # (B, ny)
                tot = dth + np.einsum("bj,bjp->bp", dv_da, S)
                new_S = S[:, 0] + tot if self.predict_increments else tot
                S = np.concatenate([new_S[:, None], S[:, :-1]], axis=1)
                dA[:, k + 1] = new_S
            else:
                v = mlp.value(x, theta)
            new = a[:, 0] + v if self.predict_increments else v
            a = np.concatenate([new[:, None], a[:, :-1]], axis=1)
            out[:, k + 1] = new
        return out + A0[:, None], dA

    def simulate(self, alpha_deg: Any, A0_deg: float | Any, theta: Any = None) -> np.ndarray:
        """Free-run simulation from the initial value only.

        Parameters
        ----------
        alpha_deg : array_like, shape (N+1,) or (B, N+1)
            Control, degrees (row k applies over [t_k, t_{k+1})).
        A0_deg : float or array_like, shape (B,)
            Initial azimuth; the history before it is constant.
        theta : array_like, shape (P,), optional
            Weights to use instead of the stored ones.

        Returns
        -------
        ndarray, shape (N+1,) or (B, N+1)
            A_deg, with row 0 equal to A0_deg.
        """
        a = np.asarray(alpha_deg, dtype=float)
        single = a.ndim == 1
        a2 = a[None] if single else a
        if a2.ndim != 2 or a2.shape[1] < 2 or not np.all(np.isfinite(a2)):
            raise ValueError(f"alpha_deg: need finite values of shape (N+1,) or (B, N+1) with N >= 1, "
                             f"got shape {a.shape}")
        A0 = np.broadcast_to(np.asarray(A0_deg, dtype=float), (a2.shape[0],)).copy()
        if not np.all(np.isfinite(A0)):
            raise ValueError("A0_deg: must be finite")
        out, _ = self._run(a2, A0, None if theta is None else np.asarray(theta, float), False)
        return out[0] if single else out

    def free_run_jacobian(self, alpha_deg: np.ndarray, A0_deg: np.ndarray, theta: Any = None
                          ) -> tuple[np.ndarray, np.ndarray]:
        """Free run and its exact parameter sensitivities, alpha (B, N+1) -> (B, N+1), (B, N+1, P)."""
        a = np.atleast_2d(np.asarray(alpha_deg, dtype=float))
        A0 = np.broadcast_to(np.asarray(A0_deg, dtype=float), (a.shape[0],)).copy()
        return self._run(a, A0, None if theta is None else np.asarray(theta, float), True)

    def _free_residuals(self, sequences: list[Seq], theta: np.ndarray, jac: bool):
        rs, Js = [], []
        for idx in _groups(sequences):
            alpha = np.stack([sequences[i][0] for i in idx])
            A = np.stack([sequences[i][1] for i in idx])
            sim, dA = self._run(alpha, A[:, 0], theta, jac)
            rs.append((sim - A)[:, 1:].reshape(-1))
            if jac:
                Js.append(dA[:, 1:].reshape(-1, dA.shape[2]))
        return np.concatenate(rs), (np.vstack(Js) if jac else None)

    def _score(self, sequences: list[Seq], theta: np.ndarray) -> float:
        """Free-run MSE (deg^2) over every row (row 0 is exact) of every sequence."""
        r, _ = self._free_residuals(sequences, theta, False)
        n = sum(s[0].size for s in sequences)
        return float(r @ r / n) if np.all(np.isfinite(r)) else np.inf

    # ---------------------------------------------------------------- training
    def fit(self, sequences: Sequence[Seq], validation: Sequence[Seq] | None = None,
            mode: str = "parallel", max_nfev: int = 200, restarts: int = 2,
            parallel_nfev: int = 40, method: str = "lm", ridge: float = 0.0,
            select: bool = False, grid: Sequence[tuple[int, int, tuple[int, ...]]] = SELECTION_GRID
            ) -> "NARX":
        """Train on recorded sequences; see the module docstring.

        Parameters
        ----------
        sequences : list of (alpha_deg (N+1,), A_deg (N+1,))
            Training recordings (lengths may differ).
        validation : list of pairs, optional
            Used to choose between restarts, the parallel refinement and (``select``) the grid.
        mode : {"series-parallel", "parallel"}
            ``parallel`` adds the free-run refinement after the one-step fit.
        max_nfev, parallel_nfev : int
            Evaluation budgets of one one-step fit and of the free-run refinement.
        restarts : int
            Number of one-step fits (>= 1), seeds ``seed .. seed + restarts - 1``.
        method : {"lm", "trf"}
            ``least_squares`` method for both stages.
        ridge : float
            Weight decay: adds ``sqrt(ridge) * theta`` to the residuals of both stages.
        select : bool
            Choose (output_lags, input_lags, hidden) from ``grid`` by validation free run.

        Returns
        -------
        self
            ``report_`` holds the stage scores (free-run MSE, deg^2) and the choice.
        """
        train = _check_sequences(sequences)
        val = _check_sequences(validation, "validation") if validation is not None else None
        if mode not in ("series-parallel", "parallel"):
            raise ValueError(f"mode must be 'series-parallel' or 'parallel', got {mode!r}")
        if method not in ("lm", "trf"):
            raise ValueError(f"method must be 'lm' or 'trf', got {method!r}")
        if int(restarts) < 1:
            raise ValueError(f"restarts must be >= 1, got {restarts!r}")
        if not (np.isfinite(ridge) and ridge >= 0):
            raise ValueError(f"ridge must be >= 0, got {ridge!r}")
        if select:
            return self._select(train, val, grid, mode=mode, max_nfev=max_nfev, restarts=restarts,
                                parallel_nfev=parallel_nfev, method=method, ridge=ridge)
        judge = val if val is not None else train
        X, y = self.regression(train)
        sq = np.sqrt(ridge)

        def pad(r, J, th):
            if ridge == 0:
                return r, J
            return (np.concatenate([r, sq * th]),
                    None if J is None else np.vstack([J, sq * np.eye(th.size)]))

        report: dict[str, Any] = {"restarts": [], "judged_on": "validation" if val else "training"}
        best = (np.inf, None, "")
        for r_ in range(int(restarts)):
            self.mlp = self._new_mlp(X, y, self.seed + r_)
            mlp = self.mlp
            fun = lambda th: pad(mlp.value(X, th) - y, None, th)[0]
            jac = lambda th: pad(np.empty(0), mlp.value_and_grads(X, th)[2], th)[1]
            sol = least_squares(fun, mlp.get_params(), jac=jac, method=method, max_nfev=max_nfev,
                                x_scale=1.0)
            score = self._score(judge, sol.x)
            report["restarts"].append({"one_step_mse": float(np.mean((mlp.value(X, sol.x) - y) ** 2)),
                                       "free_run_mse_deg2": score, "nfev": int(sol.nfev)})
            if score < best[0]:
                best = (score, sol.x.copy(), f"series-parallel restart {r_}")
        # restarts share the input/output maps (they depend on the data only)
        self.mlp.set_params(best[1])
        if mode == "parallel":
            def fun_p(th):
                r, _ = self._free_residuals(train, th, False)
                return pad(r, None, th)[0]

            def jac_p(th):
                _, J = self._free_residuals(train, th, True)
                return pad(np.empty(0), J, th)[1]

            try:
                sol = least_squares(fun_p, best[1], jac=jac_p, method=method, max_nfev=parallel_nfev)
                score = self._score(judge, sol.x)
                report["parallel"] = {"free_run_mse_deg2": score, "nfev": int(sol.nfev)}
                if score < best[0]:
                    best = (score, sol.x.copy(), "parallel")
            except (ValueError, np.linalg.LinAlgError) as exc:   # non-finite free run
                report["parallel"] = {"error": str(exc)}
        self.mlp.set_params(best[1])
        report.update(chosen=best[2], free_run_mse_deg2=best[0], architecture=self.describe())
        self.report_ = report
        return self

    def _select(self, train, val, grid, **fit_kw) -> "NARX":
        if val is None:
            raise ValueError("fit(select=True) needs validation sequences to choose by")
        tried, best = [], None
        for ny, nu, hid in grid:
            cand = NARX(ny, nu, hid, self.activation, self.seed, self.predict_increments,
                        self.difference_lags).fit(train, val, **fit_kw)
            tried.append({"output_lags": ny, "input_lags": nu, "hidden": list(hid),
                          "validation_mse_deg2": cand.report_["free_run_mse_deg2"]})
            if best is None or cand.report_["free_run_mse_deg2"] < best.report_["free_run_mse_deg2"]:
                best = cand
        self.__init__(best.output_lags, best.input_lags, best.hidden, self.activation, self.seed,
                      self.predict_increments, self.difference_lags)
        self.mlp, self.report_ = best.mlp, dict(best.report_, selection=tried)
        return self

    # ---------------------------------------------------------------- persistence
    def to_dict(self) -> dict[str, Any]:
        """JSON-able description; ``NARX.from_dict`` of it simulates bit-identically."""
        return {"type": "narx", "output_lags": self.output_lags, "input_lags": self.input_lags,
                "hidden": list(self.hidden), "activation": self.activation, "seed": self.seed,
                "predict_increments": self.predict_increments,
                "difference_lags": self.difference_lags,
                "mlp": None if self.mlp is None else self.mlp.to_dict()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "NARX":
        """Rebuild a model written by :meth:`to_dict`."""
        if not isinstance(d, dict) or d.get("type") != "narx":
            raise ValueError("NARX.from_dict: expected a dict with type 'narx'")
        m = cls(d["output_lags"], d["input_lags"], tuple(d["hidden"]), d["activation"], d["seed"],
                d["predict_increments"], d.get("difference_lags", True))
        if d.get("mlp") is not None:
            m.mlp = MLP.from_dict(d["mlp"])
            if m.mlp.n_inputs != m.n_inputs:
                raise ValueError(f"NARX.from_dict: mlp.n_inputs={m.mlp.n_inputs}, expected {m.n_inputs}")
        return m


def evaluate(model: NARX, sequences: Sequence[Seq]) -> dict[str, float]:
    """Free-run errors of A over every row of every sequence, started from its recorded A_0.

    Returns
    -------
    dict
        ``mse_deg2``, ``rmse_deg``, ``max_abs_deg`` and ``n_samples``.
    """
    seqs = _check_sequences(sequences)
    e = np.concatenate([model.simulate(alpha, A[0]) - A for alpha, A in seqs])
    mse = float(np.mean(e * e))
    return {"mse_deg2": mse, "rmse_deg": float(np.sqrt(mse)), "max_abs_deg": float(np.max(np.abs(e))),
            "n_samples": int(e.size)}


def narx_baseline(train: Sequence[Seq], validation: Sequence[Seq] | None, test: Sequence[Seq] | None,
                  *, select: bool = True, seed: int = 0, **fit_kw: Any) -> dict[str, Any]:
    """Fit a NARX the default way and report free-run errors per set (results.json shape).

    Returns
    -------
    dict
        ``{"train": {mse_deg2, rmse_deg, ...}, "validation": {...}, "test": {...},
        "architecture": str, "model": NARX.to_dict(), "report": fit report}``; sets that are
        None are left out. ``select`` needs ``validation``.
    """
    fit_kw.setdefault("mode", "parallel")
    m = NARX(seed=seed).fit(train, validation, select=select and validation is not None, **fit_kw)
    out: dict[str, Any] = {"train": evaluate(m, train)}
    if validation is not None:
        out["validation"] = evaluate(m, validation)
    if test is not None:
        out["test"] = evaluate(m, test)
    out.update(architecture=m.describe(), model=m.to_dict(), report=m.report_)
    return out
