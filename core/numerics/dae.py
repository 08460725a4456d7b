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
from typing import Callable, Optional, Protocol, runtime_checkable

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


@runtime_checkable
class DAE(Protocol):
    """What the integrators need from a model (:mod:`semidae.core.flayer.simulate`,
    :mod:`semidae.core.numerics.adaptive`); :class:`semidae.core.kernels.symbolic.SymbolicDAE`
    is the implementation. Shapes: M points, n states, m algebraic variables, n_u controls.
    """

    name: str
    #: ``y0 (B, n), u0 (B, n_u) -> y0`` completing an initial state (e.g. a state the model
    #: derives from the controls), or None
    initial_state_hook: Optional[Callable[[np.ndarray, np.ndarray], np.ndarray]]

    @property
    def n_y(self) -> int: ...

    @property
    def n_z(self) -> int: ...

    @property
    def n_u(self) -> int: ...

    @property
    def variables(self) -> tuple[tuple[Variable, ...], tuple[Variable, ...], tuple[Variable, ...]]:
        """(states, algebraic variables, controls), each in the model's order."""
        ...

    def forms(self) -> tuple[str, ...]:
        """Algebraic forms available: ("index1",) or ("baumgarte", "index2")."""
        ...

    @property
    def index1_form(self) -> str:
        """The form whose algebraic equation is index 1 (``"index1"`` or ``"baumgarte"``)."""
        ...

    def evaluate(
        self,
        t: np.ndarray,
        y: np.ndarray,
        z: np.ndarray,
        u: np.ndarray,
        *,
        form: Optional[str] = None,
        jacobian: bool = False,
        parameters: Optional["ParameterSelection"] = None,
    ) -> Evaluation:
        """f and the residual of ``form`` (default :attr:`index1_form`) at M points:
        t (M,), y (M, n), z (M, m), u (M, n_u); derivatives when asked."""
        ...

    def solve_algebraic(self, t: np.ndarray, y: np.ndarray, u: np.ndarray, z_guess: Optional[np.ndarray] = None,
                        *, step: Optional[int] = None) -> np.ndarray:
        """Consistent z (M, m) for the index-1 equation at (t, y, u); errors name ``step``."""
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
