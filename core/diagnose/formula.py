"""From samples of a neural term to a closed-form formula: sparse regression over a library of functions.

:func:`fit_formula` takes samples ``y (n,)`` of an unknown function of ``d`` inputs ``X (n, d)``
(the values a trained neural module takes over the range the data visited, or any noisy
measurements of a function) and returns the sparsest formula of the candidate library that
explains them, with its parameters and their standard errors, as text in the model-file
grammar (:mod:`semidae.core.kernels.expressions`).

The candidate library (:data:`FAMILIES`; docs/diagnosis-formulas.md), each term a function of
one input x (or two, x and z) with at most two nonlinear parameters, times a linear coefficient:

======================  =================================  ================================
family                  term                               nonlinear parameters (scanned)
======================  =================================  ================================
``const``               1
``poly``                x, x², x³; x z, x² z, x z², x z w  (d ≤ 3 for the cubic cross terms)
``product``             x z (any d)
``abs``                 \\|x\\|
``sqrt``                √\\|x\\|
``power``               \\|x\\|^1.5, x⁻¹, x⁻² (x⁻ᵖ only where the range excludes 0)
``ramp``                max(0, x − c), max(0, c − x)        knee c (quantiles of x)
``saturation``          min(x, c), max(x, c)                knee c
``clip``                clip(x, c₁, c₂)                     knees c₁ < c₂
``exp``                 exp(k x)                            rate k, \\|k\\| (hi − lo) ≤ 12
``sin``, ``cos``        sin(ω x), cos(ω x)                  frequency ω, ≤ n/2 periods
======================  =================================  ================================

Selection (forward stepwise, then backward elimination; a library without nonlinear families
starts from the best subset of up to :data:`SUBSET_TERMS` terms, every subset tried): at each step every family's best
term is found — a linear term by its correlation with the residual orthogonal to the terms
chosen so far, a nonlinear one by scanning its parameter over a grid (sized by the input's
range: knees at quantiles, rates up to 12 e-folds over the range, frequencies up to n/2
(at most :data:`MAX_PERIODS`) periods with a phase step of π/8 at the largest |x|) and refining it — and the term that
lowers the criterion most is added; after each addition all nonlinear parameters are refined
together with the linear ones by variable projection (Golub and Pereyra 1973; the linear
coefficients eliminated in closed form, the nonlinear ones by ``scipy.optimize.least_squares``).
The criterion is the extended BIC (Chen and Chen 2008, Biometrika 95:759)

    EBIC = n log(RSS/n) + k log n + 2 log C(M, m),

k the number of fitted parameters, m the number of terms and M the number of candidate terms,
each scan counted as its number of *distinguishable* grid values (a scan over G independent
frequencies is G chances for noise to look like a term, so it costs like G candidates). It
stops when no term lowers it; the result prefers few terms, and pure noise gives no formula
(or a constant).

Standard errors: from the covariance s² (Jᵀ W J)⁻¹ of all parameters (linear and nonlinear)
at the optimum, s² = RSS_w / (n − k) (Seber and Wild 1989, §2.1); they hold for independent
noise on the samples. Samples of a smooth network are not independent noise: there they say
how well the samples pin the parameters, not how well the data do (the diagnosis refits the
formula through the dynamics for that).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from math import comb, log
from typing import Callable, Mapping, Sequence

import numpy as np

from semidae.core.diagnose.regression import fisher_std

#: most terms a formula may have
MAX_TERMS = 6
#: a library linear in its parameters: every subset of up to this many terms is tried first
SUBSET_TERMS = 3
#: share of an input's range a knee may lie beyond it when a formula is refitted (:func:`theta_bounds`)
KNEE_MARGIN = 0.5
#: most periods of sin(ω x) over an input's range the frequency scan tries (and n/2 for n samples)
MAX_PERIODS = 40


# ------------------------------------------------------------------ the library
@dataclass(frozen=True)
class Family:
    """One kind of candidate term.

    ``value(cols, theta) -> (n,)`` with ``cols`` the term's input columns (n, a) and ``theta``
    its nonlinear parameters (q,); ``text(names, pnames)`` the term in the model-file grammar;
    ``grid(cols, rng, n)`` the scan of ``theta`` (G, q) or None for a linear term;
    ``independent(cols, rng, n)`` the number of distinguishable values of the scan (for EBIC);
    ``param_roles`` the nonlinear parameters' names and what their unit is (``"x"``: the
    input's, ``"1/x"``: its inverse).
    """

    name: str
    arity: int
    value: Callable[[np.ndarray, np.ndarray], np.ndarray]
    text: Callable[[Sequence[str], Sequence[str]], str]
    unit: Callable[[Sequence[str]], str]
    grid: Callable[[np.ndarray, np.ndarray, int], np.ndarray] | None = None
    independent: Callable[[np.ndarray, np.ndarray, int], float] | None = None
    param_roles: tuple[tuple[str, str], ...] = ()
    applies: Callable[[np.ndarray], bool] = lambda rng: True  # rng (a, 2): the inputs' ranges


def _mul_units(units: Sequence[str], powers: Sequence[int]) -> str:
    parts = []
    for u, p in zip(units, powers):
        if u in ("", "1") or p == 0:
            continue
        parts.append(u if p == 1 else f"{u}^{p}")
    return "*".join(parts) or "1"


def _knees(cols: np.ndarray, rng: np.ndarray, n: int) -> np.ndarray:
    return np.unique(np.quantile(cols[:, 0], np.linspace(0.04, 0.96, 24)))[:, None]


def _knee_pairs(cols: np.ndarray, rng: np.ndarray, n: int) -> np.ndarray:
    q = np.unique(np.quantile(cols[:, 0], np.linspace(0.04, 0.96, 10)))
    return np.array([(a, b) for i, a in enumerate(q) for b in q[i + 1:]]).reshape(-1, 2)


def _rates(cols: np.ndarray, rng: np.ndarray, n: int) -> np.ndarray:
    span = max(rng[0, 1] - rng[0, 0], 1e-300)
    k = np.concatenate([-np.geomspace(12, 0.3, 16), np.geomspace(0.3, 12, 16)]) / span
    return k[:, None]


def _omega_max(cols: np.ndarray, rng: np.ndarray, n: int) -> float:
    span = max(rng[0, 1] - rng[0, 0], 1e-300)
    return 2 * np.pi * min(max(2.0, n / 2), MAX_PERIODS) / span


def _omega_step(cols: np.ndarray, rng: np.ndarray) -> float:
    return (np.pi / 8) / max(np.abs(rng[0]).max(), 1e-300)


def _omegas(cols: np.ndarray, rng: np.ndarray, n: int) -> np.ndarray:
    span = max(rng[0, 1] - rng[0, 0], 1e-300)
    lo, hi, step = 0.5 * np.pi / span, _omega_max(cols, rng, n), _omega_step(cols, rng)
    return np.arange(lo, hi + step, step)[:, None]


def _n_omegas(cols, rng, n) -> float:
    # distinguishable frequencies: one per π/2 of phase change at the largest |x|
    return max(1.0, _omega_max(cols, rng, n) * np.abs(rng[0]).max() / (np.pi / 2))


def _excludes_zero(rng: np.ndarray) -> bool:
    return bool(rng[0, 0] > 0 or rng[0, 1] < 0)


def _pos(x):
    return np.maximum(x, 0.0)


#: The candidate library, in the order terms are written. See the module docstring.
FAMILIES: dict[str, Family] = {f.name: f for f in [
    Family("x", 1, lambda c, t: c[:, 0], lambda n, p: n[0], lambda u: u[0]),
    Family("x^2", 1, lambda c, t: c[:, 0] ** 2, lambda n, p: f"{n[0]}**2", lambda u: _mul_units(u, [2])),
    Family("x^3", 1, lambda c, t: c[:, 0] ** 3, lambda n, p: f"{n[0]}**3", lambda u: _mul_units(u, [3])),
    Family("x*z", 2, lambda c, t: c[:, 0] * c[:, 1], lambda n, p: f"{n[0]}*{n[1]}", lambda u: _mul_units(u, [1, 1])),
    Family("x^2*z", 2, lambda c, t: c[:, 0] ** 2 * c[:, 1], lambda n, p: f"{n[0]}**2*{n[1]}",
           lambda u: _mul_units(u, [2, 1])),
    Family("x*z*w", 3, lambda c, t: c[:, 0] * c[:, 1] * c[:, 2], lambda n, p: f"{n[0]}*{n[1]}*{n[2]}",
           lambda u: _mul_units(u, [1, 1, 1])),
    Family("abs", 1, lambda c, t: np.abs(c[:, 0]), lambda n, p: f"abs({n[0]})", lambda u: u[0]),
    Family("sqrt", 1, lambda c, t: np.sqrt(np.abs(c[:, 0])), lambda n, p: f"sqrt(abs({n[0]}))",
           lambda u: "1" if u[0] in ("", "1") else f"{u[0]}^0.5"),
    Family("abs^1.5", 1, lambda c, t: np.abs(c[:, 0]) ** 1.5, lambda n, p: f"abs({n[0]})**1.5",
           lambda u: "1" if u[0] in ("", "1") else f"{u[0]}^1.5"),
    Family("1/x", 1, lambda c, t: 1.0 / c[:, 0], lambda n, p: f"{n[0]}**-1", lambda u: _mul_units(u, [-1]),
           applies=_excludes_zero),
    Family("1/x^2", 1, lambda c, t: c[:, 0] ** -2.0, lambda n, p: f"{n[0]}**-2", lambda u: _mul_units(u, [-2]),
           applies=_excludes_zero),
    Family("ramp_up", 1, lambda c, t: _pos(c[:, 0] - t[0]), lambda n, p: f"max(0, {n[0]} - {p[0]})",
           lambda u: u[0], _knees, lambda c, r, n: 24.0, (("knee", "x"),)),
    Family("ramp_down", 1, lambda c, t: _pos(t[0] - c[:, 0]), lambda n, p: f"max(0, {p[0]} - {n[0]})",
           lambda u: u[0], _knees, lambda c, r, n: 24.0, (("knee", "x"),)),
    Family("min", 1, lambda c, t: np.minimum(c[:, 0], t[0]), lambda n, p: f"min({n[0]}, {p[0]})",
           lambda u: u[0], _knees, lambda c, r, n: 24.0, (("knee", "x"),)),
    Family("max", 1, lambda c, t: np.maximum(c[:, 0], t[0]), lambda n, p: f"max({n[0]}, {p[0]})",
           lambda u: u[0], _knees, lambda c, r, n: 24.0, (("knee", "x"),)),
    Family("clip", 1, lambda c, t: np.clip(c[:, 0], min(t[0], t[1]), max(t[0], t[1])),
           lambda n, p: f"clip({n[0]}, {p[0]}, {p[1]})", lambda u: u[0], _knee_pairs, lambda c, r, n: 45.0,
           (("knee_low", "x"), ("knee_high", "x"))),
    Family("exp", 1, lambda c, t: np.exp(np.clip(t[0] * c[:, 0], -700, 700)), lambda n, p: f"exp({p[0]}*{n[0]})",
           lambda u: "1", _rates, lambda c, r, n: 32.0, (("rate", "1/x"),)),
    Family("sin", 1, lambda c, t: np.sin(t[0] * c[:, 0]), lambda n, p: f"sin({p[0]}*{n[0]})", lambda u: "1",
           _omegas, _n_omegas, (("omega", "1/x"),)),
    Family("cos", 1, lambda c, t: np.cos(t[0] * c[:, 0]), lambda n, p: f"cos({p[0]}*{n[0]})", lambda u: "1",
           _omegas, _n_omegas, (("omega", "1/x"),)),
]}
#: exclusion groups: ``exclude=("poly",)`` leaves out every family listed under it
GROUPS = {"poly": ("x", "x^2", "x^3", "x^2*z", "x*z*w"), "product": ("x*z",), "power": ("abs^1.5", "1/x", "1/x^2"),
          "ramp": ("ramp_up", "ramp_down"), "saturation": ("min", "max", "clip")}


# ------------------------------------------------------------------ terms and fits
@dataclass
class FormulaTerm:
    """One chosen term: ``coefficient × family(inputs; theta)``."""

    family: str
    inputs: tuple[int, ...]
    theta: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def fam(self) -> Family:
        return FAMILIES[self.family]

    def column(self, X: np.ndarray, theta: np.ndarray | None = None) -> np.ndarray:
        return self.fam.value(X[:, list(self.inputs)], self.theta if theta is None else theta)


@dataclass
class FormulaFit:
    """A fitted formula ``y ≈ Σ_k c_k term_k(x)``.

    Attributes
    ----------
    expression : str
        The formula in the model-file grammar over ``inputs`` and the names of ``parameters``
        (``"a1*sin(omega*alpha)"``); parse it with :func:`semidae.core.kernels.expressions.parse_expression`.
    parameters : dict name -> {"value", "std", "unit"} (nonlinear ones also ``"bounds"``: (low, high),
        :func:`theta_bounds`)
        Linear coefficients (``c0`` the constant, ``a1``, ``a2``, … the terms') and nonlinear
        ones (``omega``, ``knee``, ``rate``; numbered when a family repeats), std from the
        least-squares covariance of the samples.
    terms : list of str
        Each term's text, coefficient included, in ``expression`` order.
    rmse : float
        Weighted root-mean-square residual on the samples (unit of y).
    criterion : float
        The extended BIC of the formula (lower is better), ``path`` the criterion after each step.
    """

    expression: str
    parameters: dict[str, dict]
    terms: list[str]
    rmse: float
    criterion: float
    inputs: list[str]
    output: str = "y"
    path: list[dict] = field(default_factory=list)
    _terms: list[FormulaTerm] = field(default_factory=list, repr=False)
    _coef: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    _const: bool = field(default=False, repr=False)

    @property
    def is_empty(self) -> bool:
        """No term at all (the samples are noise about zero)."""
        return not self._terms and not self._const

    def predict(self, X: np.ndarray) -> np.ndarray:
        """The formula at points X (m, d) -> (m,)."""
        X = np.asarray(X, dtype=float).reshape(-1, len(self.inputs))
        A = _design(self._terms, X, self._const)
        return A @ self._coef if A.shape[1] else np.zeros(len(X))

    def values(self) -> dict[str, float]:
        """{parameter name: value}."""
        return {k: v["value"] for k, v in self.parameters.items()}

    def describe(self) -> str:
        """One line: ``ΔC_L = a1 sin(ω α), a1 = 0.0128 ± 0.0002, ω = 80.1 ± 0.3 1/rad``."""
        if self.is_empty:
            return f"{self.output} = 0 (no formula of the library explains the samples beyond noise)"
        return describe_formula(self.output, self.expression, self.parameters)

    def to_dict(self) -> dict:
        return {"expression": self.expression, "inputs": list(self.inputs), "output": self.output,
                "parameters": self.parameters, "terms": self.terms, "rmse": self.rmse,
                "criterion": self.criterion, "description": self.describe(), "path": self.path}


_GREEK = (("omega", "ω"), ("alpha", "α"), ("gamma", "γ"), ("lambda", "λ"), ("xi", "ξ"), ("beta", "β"))


def describe_formula(output: str, expression: str, parameters: Mapping[str, dict]) -> str:
    """``output = expression, name = value ± std unit, ...`` with Greek letters for Greek names."""
    pretty = _greek(expression.replace("**", "^").replace("*", " "))
    items = []
    for k, p in parameters.items():
        std = p.get("std")
        s = "" if std is None else f" ± {std:.2g}"
        u = "" if p.get("unit") in (None, "", "1") else f" {p['unit']}"
        items.append(f"{_greek(k)} = {_fmt(p['value'], std)}{s}{u}")
    return f"{output} = {pretty}" + (", " + ", ".join(items) if items else "")


def _greek(text: str) -> str:
    """Greek letters for the names of Greek letters (``omega2`` -> ``ω2``), not inside longer names."""
    for name, greek in _GREEK:
        text = re.sub(rf"(?<![A-Za-z0-9_]){name}(\d*)(?![A-Za-z_])", greek + r"\1", text)
    return text


def _fmt(v: float, std: float | None = None) -> str:
    """A value to 4 significant digits, or with a standard error to the std's second significant digit."""
    if std is None or not np.isfinite(std) or std <= 0 or not np.isfinite(v):
        return f"{v:.4g}"
    decimals = int(np.floor(-np.log10(std))) + 2
    if decimals < 0 or decimals > 12 or abs(v) >= 1e7:
        return f"{v:.4g}"
    return f"{v:.{decimals}f}"


def _design(terms: list[FormulaTerm], X: np.ndarray, const: bool) -> np.ndarray:
    cols = ([np.ones(len(X))] if const else []) + [t.column(X) for t in terms]
    return np.column_stack(cols) if cols else np.zeros((len(X), 0))


def _lstsq(A: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, float]:
    if A.shape[1] == 0:
        return np.zeros(0), float(y @ y)
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    r = y - A @ coef
    return coef, float(r @ r)


class _Problem:
    """The weighted samples (rows scaled by √w) and the criterion."""

    def __init__(self, X, y, w, ranges, exclude):
        self.X, self.y, self.sw = X, y * np.sqrt(w), np.sqrt(w)
        self.n, self.d = X.shape
        self.ranges = ranges
        self.candidates = self._candidates(exclude)
        self.M = sum(c[2] for c in self.candidates) + 1  # + the constant

    def _candidates(self, exclude) -> list[tuple[str, tuple[int, ...], float]]:
        skip = set()
        for e in exclude:
            skip |= set(GROUPS.get(e, (e,)))
        out = []
        d = self.d
        for name, fam in FAMILIES.items():
            if name in skip:
                continue
            if fam.arity == 1:
                combos = [(i,) for i in range(d)]
            elif fam.arity == 2:
                if name != "x*z" and d > 3:
                    continue
                combos = ([(i, j) for i in range(d) for j in range(d) if i != j] if name == "x^2*z"
                          else [(i, j) for i in range(d) for j in range(i + 1, d)])
            else:
                combos = [(0, 1, 2)] if d == 3 else []
            for ins in combos:
                rng = self.ranges[list(ins)]
                if not fam.applies(rng):
                    continue
                g = 1.0 if fam.grid is None else fam.independent(self.X[:, list(ins)], rng, self.n)
                out.append((name, ins, g))
        return out

    def weighted(self, col: np.ndarray) -> np.ndarray:
        return col * self.sw

    def criterion(self, rss: float, k: int, m: int) -> float:
        n = self.n
        rss = max(rss, 1e-300 * max(float(self.y @ self.y), 1e-300))
        return n * log(rss / n) + k * log(n) + 2 * log(comb(max(int(round(self.M)), m), m))


def _n_params(terms: list[FormulaTerm], const: bool) -> int:
    return int(const) + sum(1 + len(t.theta) for t in terms)


def _refine(p: _Problem, terms: list[FormulaTerm], const: bool) -> tuple[list[FormulaTerm], np.ndarray, float]:
    """Variable projection: nonlinear parameters by least_squares, linear ones in closed form."""
    from scipy.optimize import least_squares  # here: scipy.optimize costs ~0.3 s at a command's start
    nl = [k for k, t in enumerate(terms) if len(t.theta)]

    def design(theta_all):
        cols, pos = ([p.sw] if const else []), 0
        for t in terms:
            q = len(t.theta)
            cols.append(p.weighted(t.column(p.X, theta_all[pos:pos + q] if q else None)))
            pos += q
        return np.column_stack(cols)

    def resid(theta_all):
        A = design(theta_all)
        coef, _ = _lstsq(A, p.y)
        return p.y - A @ coef

    theta0 = np.concatenate([t.theta for t in terms]) if nl else np.zeros(0)
    if len(theta0):
        scale = np.maximum(np.abs(theta0), 1e-8)
        sol = least_squares(lambda s: resid(s * scale), theta0 / scale, method="lm", xtol=1e-10, ftol=1e-12,
                            max_nfev=200 * (len(theta0) + 1))
        theta = sol.x * scale
        if float(resid(theta) @ resid(theta)) <= float(resid(theta0) @ resid(theta0)):
            theta0 = theta
    new, pos = [], 0
    for t in terms:
        q = len(t.theta)
        new.append(FormulaTerm(t.family, t.inputs, theta0[pos:pos + q].copy()))
        pos += q
    A = design(theta0) if new or const else np.zeros((p.n, 0))
    coef, rss = _lstsq(A, p.y)
    return new, coef, rss


def _best_term(p: _Problem, terms: list[FormulaTerm], const: bool, taken: set) -> list[tuple[float, FormulaTerm]]:
    """Each candidate's best single addition: (RSS reduction on the projected residual, term)."""
    A = np.column_stack(([p.sw] if const else []) + [p.weighted(t.column(p.X)) for t in terms]) \
        if (terms or const) else np.zeros((p.n, 0))
    Q = np.linalg.qr(A)[0] if A.shape[1] else np.zeros((p.n, 0))
    r = p.y - Q @ (Q.T @ p.y)
    out = []
    for name, ins, _g in p.candidates:
        fam = FAMILIES[name]
        cols = p.X[:, list(ins)]
        if fam.grid is None:
            if (name, ins) in taken:
                continue
            thetas = np.zeros((1, 0))
        else:
            thetas = fam.grid(cols, p.ranges[list(ins)], p.n)
        if name in ("sin", "cos"):  # vectorised scan
            C = (np.sin if name == "sin" else np.cos)(np.outer(cols[:, 0], thetas[:, 0])) * p.sw[:, None]
        else:
            C = np.column_stack([fam.value(cols, th) for th in thetas]) * p.sw[:, None]
        C = C - Q @ (Q.T @ C)
        nrm = np.einsum("ij,ij->j", C, C)
        ok = nrm > 1e-12 * max(float(np.max(nrm)), 1e-300)
        if not np.any(ok):
            continue
        gain = np.where(ok, (r @ C) ** 2 / np.where(ok, nrm, 1.0), -np.inf)
        j = int(np.argmax(gain))
        out.append((float(gain[j]), FormulaTerm(name, ins, thetas[j].astype(float).copy())))
    return out


def _best_subset(p: _Problem, allow_const: bool, size: int):
    """The best formula of at most ``size`` terms by the criterion, every subset tried (a library
    linear in its parameters: one least-squares solve each). Forward selection misses a pair
    whose members are poor alone — x + x² for a quadratic with a linear part, when a root or a
    cube is the best single term. (criterion, terms, const, coef, rss) or None."""
    from itertools import combinations

    cands = [FormulaTerm(name, ins) for name, ins, _ in p.candidates]
    cols = [p.weighted(t.column(p.X)) for t in cands]
    best = None
    for m in range(1, size + 1):
        for idx in combinations(range(len(cands)), m):
            for const in ((False, True) if allow_const else (False,)):
                A = np.column_stack(([p.sw] if const else []) + [cols[i] for i in idx])
                coef, rss = _lstsq(A, p.y)
                val = p.criterion(rss, m + int(const), m + int(const))
                if best is None or val < best[0] - 1e-6 * (1.0 + abs(best[0])):
                    best = (val, [cands[i] for i in idx], const, coef, rss)
    return best


def fit_formula(X, y, inputs: list[str], ranges=None, *, units: Mapping[str, str] | None = None,
                exclude: Sequence[str] = (), weights=None, output: str = "y",
                max_terms: int = MAX_TERMS) -> FormulaFit:
    """The sparsest formula of the library (:data:`FAMILIES`) explaining samples ``y`` of a function of ``X``.

    Parameters
    ----------
    X : array (n, d)
        Input samples (SI units, radians for angles).
    y : array (n,)
        The function's samples.
    inputs : list of d str
        The inputs' names, as the formula will use them (names of the model file).
    ranges : array (d, 2), optional
        Each input's range (low, high), which sizes the scans of knees, rates and frequencies;
        default the samples' min and max.
    units : mapping, optional
        Unit of each input by name and of the output under ``"output"`` (``{"alpha": "rad",
        "output": "1"}``); the parameters' units follow from them.
    exclude : names of families or groups (:data:`GROUPS`) left out of the library
    weights : array (n,), optional
        Sample weights (inverse variances up to a common factor).
    output : str
        The function's name in :meth:`FormulaFit.describe`.
    max_terms : int
        Most terms tried (the constant not counted).

    Returns
    -------
    FormulaFit
    """
    X = np.asarray(X, dtype=float)
    X = X.reshape(len(X), -1)
    y = np.asarray(y, dtype=float).reshape(-1)
    n, d = X.shape
    if len(y) != n:
        raise ValueError(f"y: {len(y)} samples for {n} rows of X")
    if len(inputs) != d:
        raise ValueError(f"inputs: {len(inputs)} names for {d} columns of X")
    if n < 8:
        raise ValueError(f"fit_formula needs at least 8 samples, got {n}")
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(y))):
        raise ValueError("X and y must be finite")
    unknown = [e for e in exclude if e not in FAMILIES and e not in GROUPS and e != "const"]
    if unknown:
        raise ValueError(f"exclude: unknown families {unknown}; allowed: {sorted(set(FAMILIES) | set(GROUPS))}")
    w = np.ones(n) if weights is None else np.asarray(weights, dtype=float).reshape(-1)
    if len(w) != n or not np.all(np.isfinite(w)) or np.any(w < 0) or not np.any(w > 0):
        raise ValueError("weights: n finite non-negative values, not all zero")
    w = w / w.mean()
    rng = (np.column_stack([X.min(0), X.max(0)]) if ranges is None
           else np.asarray(ranges, dtype=float).reshape(d, 2))
    p = _Problem(X, y, w, rng, exclude)
    allow_const = "const" not in exclude

    # the starting point: nothing, or the constant
    terms: list[FormulaTerm] = []
    const = False
    rss0 = float(p.y @ p.y)
    crit = p.criterion(rss0, 0, 0)
    if allow_const:
        _, rss_c = _lstsq(p.sw[:, None], p.y)
        c_c = p.criterion(rss_c, 1, 1)
        if c_c < crit:
            const, crit, rss0 = True, c_c, rss_c
    path = [{"terms": ["1"] if const else [], "criterion": crit}]
    coef, rss = _lstsq(p.sw[:, None], p.y) if const else (np.zeros(0), rss0)
    if p.candidates and all(FAMILIES[name].grid is None for name, _, _ in p.candidates):
        subset = _best_subset(p, allow_const, min(SUBSET_TERMS, max_terms))
        if subset is not None and subset[0] < crit:
            crit, terms, const, coef, rss = subset
            path.append({"terms": [FAMILIES[t.family].name for t in terms], "criterion": crit, "subset": True})
    while len(terms) < max_terms:
        taken = {(t.family, t.inputs) for t in terms}
        best = None
        order = list(FAMILIES)
        top = sorted(_best_term(p, terms, const, taken), key=lambda g: -g[0])[:4]
        # in library order, a later term replacing an earlier only when clearly better: of two
        # equivalent forms (c + max(x, k) and c' + max(0, x − k)) the one listed first is written
        for gain, term in sorted(top, key=lambda g: order.index(g[1].family)):
            trial, c_t, rss_t = _refine(p, terms + [term], const)
            # a constant that the new term makes worth having
            tried = [(trial, const, c_t, rss_t)]
            if allow_const and not const:
                tr2, c2, r2 = _refine(p, terms + [term], True)
                tried.append((tr2, True, c2, r2))
            for tr, cst, cc, rr in tried:
                val = p.criterion(rr, _n_params(tr, cst), len(tr) + int(cst))
                if best is None or val < best[0] - 1e-6 * (1.0 + abs(best[0])):
                    best = (val, tr, cst, cc, rr)
        if best is None or best[0] >= crit:
            break
        crit, terms, const, coef, rss = best
        path.append({"terms": [FAMILIES[t.family].name for t in terms], "criterion": crit})
    # backward: drop any term (or the constant) whose removal lowers the criterion
    improved = True
    while improved and (terms or const):
        improved = False
        options = [(terms[:k] + terms[k + 1:], const) for k in range(len(terms))] + ([(terms, False)] if const else [])
        for tr, cst in options:
            tr2, c2, r2 = _refine(p, tr, cst)
            val = p.criterion(r2, _n_params(tr2, cst), len(tr2) + int(cst))
            if val < crit:
                crit, terms, const, coef, rss, improved = val, tr2, cst, c2, r2, True
                break
    return _assemble(p, terms, const, coef, rss, crit, list(inputs), units or {}, output, path)


def _assemble(p: _Problem, terms, const, coef, rss, crit, inputs, units, output, path) -> FormulaFit:
    """Names, texts, units and standard errors of the chosen formula."""
    # names: c0 for the constant, a1.. for the coefficients, family parameter names (numbered on repeats)
    roles = [r for t in terms for r, _u in FAMILIES[t.family].param_roles]
    counts = {r: roles.count(r) for r in roles}
    seen: dict[str, int] = {}
    out_unit = units.get("output", "1")
    pnames, pvals, punits, texts = [], [], [], []
    if const:
        pnames.append("c0")
        punits.append(out_unit)
        texts.append("c0")
    nl_names, nl_vals, nl_units = [], [], []
    for k, t in enumerate(terms, start=1):
        fam = FAMILIES[t.family]
        names = [inputs[i] for i in t.inputs]
        in_units = [units.get(nm, "1") for nm in names]
        own = []
        for (role, how), v in zip(fam.param_roles, t.theta):
            seen[role] = seen.get(role, 0) + 1
            nm = role if counts[role] == 1 else f"{role}{seen[role]}"
            own.append(nm)
            nl_names.append(nm)
            nl_vals.append(float(v))
            u = in_units[0]
            nl_units.append(u if how == "x" else ("1" if u in ("", "1") else f"1/{u}"))
        a = f"a{k}"
        pnames.append(a)
        tu = fam.unit(in_units)
        tu = tu if tu in ("", "1") or re.fullmatch(r"[A-Za-z_]+", tu) else f"({tu})"
        punits.append(out_unit if tu in ("", "1") else (f"1/{tu}" if out_unit in ("", "1") else f"{out_unit}/{tu}"))
        texts.append(f"{a}*{fam.text(names, own)}")
    expression = " + ".join(texts) if texts else "0"
    std = _standard_errors(p, terms, const, coef, rss)
    params = {}
    for i, (nm, u) in enumerate(zip(pnames, punits)):
        params[nm] = {"value": float(coef[i]), "std": std[i], "unit": u}
    nl_bounds = [b for t in terms for b in theta_bounds(p, t)]
    for j, (nm, v, u) in enumerate(zip(nl_names, nl_vals, nl_units)):
        params[nm] = {"value": v, "std": std[len(pnames) + j], "unit": u, "bounds": nl_bounds[j]}
    rmse = float(np.sqrt(rss / p.n))
    return FormulaFit(expression, params, texts, rmse, float(crit), inputs, output, path, terms,
                      np.asarray(coef, float), const)


def theta_bounds(p: _Problem, t: FormulaTerm) -> list[tuple[float, float]]:
    """Where a term's nonlinear parameters may go when the formula is refitted elsewhere (through
    the dynamics): a knee inside its input's range widened by :data:`KNEE_MARGIN` of it on each
    side (far outside it the term is linear or constant over the data), a rate or frequency no
    larger in magnitude than the scan's largest (12 e-folds, or the most periods, over the range). A formula fitted inside the range it was sampled on cannot
    then blow up just beyond it by an unbounded exponential rate."""
    fam = FAMILIES[t.family]
    ins = list(t.inputs)
    rng = p.ranges[ins]
    grid = fam.grid(p.X[:, ins], rng, p.n) if fam.grid is not None else None
    out = []
    for j, (_role, how) in enumerate(fam.param_roles):
        if how == "x":
            lo, hi = float(rng[0, 0]), float(rng[0, 1])
            out.append((lo - KNEE_MARGIN * (hi - lo), hi + KNEE_MARGIN * (hi - lo)))
        else:
            m = float(np.abs(grid[:, j]).max())
            out.append((-m, m))
    return out


def _standard_errors(p: _Problem, terms, const, coef, rss) -> list[float | None]:
    """√diag of s² (JᵀJ)⁻¹ over (linear coefficients, nonlinear parameters), weighted rows."""
    k = len(coef) + sum(len(t.theta) for t in terms)
    if k == 0:
        return []
    cols = ([p.sw] if const else []) + [p.weighted(t.column(p.X)) for t in terms]
    J = list(cols)
    off = int(const)
    for i, t in enumerate(terms):
        for q in range(len(t.theta)):
            h = 1e-6 * max(abs(t.theta[q]), 1e-3)
            tp, tm = t.theta.copy(), t.theta.copy()
            tp[q] += h
            tm[q] -= h
            J.append(coef[off + i] * p.weighted(t.column(p.X, tp) - t.column(p.X, tm)) / (2 * h))
    J = np.column_stack(J)
    dof = p.n - k
    if dof <= 0:
        return [None] * k
    try:
        sd = fisher_std(J, rss / dof)
    except np.linalg.LinAlgError:
        return [None] * k
    return [float(v) if np.isfinite(v) else None for v in sd]
