"""The semi-explicit DAE contract every model and every integrator agrees on.

    y' = f(t, y, z, u, θ),    0 = G(t, y, z, u, θ)

y: differential states (n), z: algebraic variables (m), u: controls (n_u), θ: parameters
(physical constants and the weights of neural modules). Everything is batched over a leading
axis of M points (trajectories × stages), so one call advances many trajectories.

For an index-2 model the user gives the constraint 0 = g(t, y); the index-1 equation
G = k (g_t + g_y f) + g (the paper's reduction with k = 2, "Baumgarte") is derived from it, and
integrators may instead impose 0 = g(t, y) at every stage ("index2" form).

Units: inside the core everything is SI and radians. Each :class:`Variable` carries the scale
to its boundary unit (degrees for angles) and its CSV column name.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

DEG = np.pi / 180.0


@dataclass(frozen=True)
class Variable:
    """A named model variable.

    Attributes
    ----------
    name : str
        Code name (``"A"``); also the symbol name in printed formulas.
    column : str
        Boundary name carrying the unit (``"A_deg"``); the CSV column.
    unit : str
        Boundary unit (``"deg"``); values at the boundary are ``scale * si_value``.
    scale : float
        Factor from the internal SI value to the boundary unit (``180/pi`` for degrees).
    description : str
        What it is, in the user's words.
    typical : float
        Typical magnitude in SI units; floor of the scale used in Newton convergence tests.
    low, high : float
        Open interval the value must lie in (SI), e.g. the bank angle's branch 0 < β < π; a
        solver that lands outside has found another root.
    """

    name: str
    column: str
    unit: str
    scale: float = 1.0
    description: str = ""
    typical: float = 1.0
    low: float = -np.inf
    high: float = np.inf


@dataclass(frozen=True)
class Evaluation:
    """f and the algebraic residual at M points, with optional partial derivatives.

    Shapes: f (M, n), G (M, m); f_y (M, n, n), f_z (M, n, m), f_u (M, n, n_u),
    G_y (M, m, n), G_z (M, m, m), G_u (M, m, n_u); f_p (M, n, P), G_p (M, m, P) for the P
    selected parameters. Absent derivatives are None.
    """

    f: np.ndarray
    G: np.ndarray
    f_y: np.ndarray | None = None
    f_z: np.ndarray | None = None
    f_u: np.ndarray | None = None
    G_y: np.ndarray | None = None
    G_z: np.ndarray | None = None
    G_u: np.ndarray | None = None
    f_p: np.ndarray | None = None
    G_p: np.ndarray | None = None


class SemidaeError(Exception):
    """Base of the numerical errors; the message says where and what to try."""


class ConstraintError(SemidaeError):
    """No algebraic value satisfies the constraint (for the reentry model: |cos β| > 1)."""

    def __init__(self, message: str, t: float | None = None, step: int | None = None):
        super().__init__(message)
        self.t = t
        self.step = step


class NewtonError(SemidaeError):
    """The stage Newton iteration did not converge."""

    def __init__(self, message: str, t: float | None = None, step: int | None = None):
        super().__init__(message)
        self.t = t
        self.step = step


class DAE(Protocol):
    """What an integrator needs from a model (see :class:`semidae.core.kernels.symbolic.SymbolicDAE`)."""

    states: tuple[Variable, ...]
    algebraic: tuple[Variable, ...]
    controls: tuple[Variable, ...]

    @property
    def n_y(self) -> int: ...

    @property
    def n_z(self) -> int: ...

    @property
    def n_u(self) -> int: ...

    def forms(self) -> tuple[str, ...]:
        """Algebraic forms available: ("index1",) or ("baumgarte", "index2")."""
        ...

    def evaluate(
        self,
        t: np.ndarray,
        y: np.ndarray,
        z: np.ndarray,
        u: np.ndarray,
        *,
        form: str,
        jacobian: bool = False,
        parameters: "ParameterSelection | None" = None,
    ) -> Evaluation:
        """Evaluate at M points: t (M,), y (M, n), z (M, m), u (M, n_u)."""
        ...

    def solve_algebraic(self, t: np.ndarray, y: np.ndarray, u: np.ndarray, z_guess: np.ndarray) -> np.ndarray:
        """Consistent z for the index-1 equation at given (t, y, u); shape (M, m)."""
        ...


@dataclass(frozen=True)
class ParameterSelection:
    """Which parameters a sensitivity or a fit is about, in a fixed order.

    ``entries`` holds (kind, name, size): kind "module" (all weights of the module in slot
    ``name``) or "constant" (a physical constant). The flat vector is their concatenation.
    """

    entries: tuple[tuple[str, str, int], ...] = field(default_factory=tuple)

    @property
    def size(self) -> int:
        return sum(e[2] for e in self.entries)

    def names(self) -> list[str]:
        """One readable name per flat entry (``lift_coefficient[3]``, ``mass``)."""
        out: list[str] = []
        for kind, name, size in self.entries:
            out.extend([name] if kind == "constant" else [f"{name}[{k}]" for k in range(size)])
        return out

    def slices(self) -> list[tuple[str, str, slice]]:
        out, pos = [], 0
        for kind, name, size in self.entries:
            out.append((kind, name, slice(pos, pos + size)))
            pos += size
        return out
