"""The step problem every solver takes and the result every solver returns.

One control step of the planner is the strictly convex QP (paper eqs. (32)-(34))::

    minimise    1/2 x^T M x + c^T x          x = joint velocities qd [rad/s], shape (n,)
    subject to  A x = b                      tracking equality, A = J(q) (m, n), b (m,) [m/s]
                lb <= x <= ub                velocity bounds zeta-(t), zeta+(t) [rad/s]
                l <= C x <= u                general inequality rows (e.g. collision dampers)

``m`` may be 0 (the relaxed problem of a step whose equality cannot be met has no equality).
``C`` is optional: by default it has no rows (``n_in = 0``), and every solver then solves the
problem above without them. ProxSuite and DAQP take the rows; LVI and RNN refuse them
(:class:`~mgddf_pin.exceptions.SolverError`). A row that should constrain nothing has
``l = -1e30`` (and ``u = +1e30``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np


@dataclass
class StepProblem:
    """One step's QP. Arrays are float64 and C-contiguous; ``lb <= ub`` element-wise."""

    M: np.ndarray  # (n, n) symmetric positive definite
    c: np.ndarray  # (n,)
    A: np.ndarray  # (m, n)
    b: np.ndarray  # (m,)
    lb: np.ndarray  # (n,)
    ub: np.ndarray  # (n,)
    C: np.ndarray | None = None  # (n_in, n) general inequality rows, or None (no rows)
    l: np.ndarray | None = None  # (n_in,) their lower bounds
    u: np.ndarray | None = None  # (n_in,) their upper bounds
    # optional: when given, A and C are the rows of ``rows`` (m + n_in, n) and lb, b, l / ub,
    # b, u the two rows of ``bounds`` (2, n + m + n_in) (``bounds[0, n:n + m]`` is the solver's
    # to fill): the layout a solver may send as it is (DAQP)
    rows: np.ndarray | None = None
    bounds: np.ndarray | None = None

    @property
    def n(self) -> int:
        return self.M.shape[0]

    @property
    def n_in(self) -> int:
        """Number of general inequality rows (0 when ``C`` is None)."""
        return 0 if self.C is None else self.C.shape[0]

    @property
    def m(self) -> int:
        return self.A.shape[0]

    def objective(self, x: np.ndarray) -> float:
        """Value of ``1/2 x^T M x + c^T x``."""
        return float(0.5 * x @ self.M @ x + self.c @ x)

    def kkt_residual(self, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> float:
        """Infinity norm of the KKT residual of ``(x, y, z)``.

        Sign convention (the one ProxSuite uses): stationarity ``M x + c + A^T y + z = 0``,
        ``z_i >= 0`` where ``x_i = ub_i``, ``z_i <= 0`` where ``x_i = lb_i``, 0 elsewhere.
        Returned: max of stationarity, equality and box violation (complementarity is left to
        the solvers' own tests).
        """
        stat = self.M @ x + self.c + self.A.T @ y + z
        eq = self.A @ x - self.b if self.m else np.zeros(0)
        box = np.maximum(np.maximum(self.lb - x, x - self.ub), 0.0)
        ineq = np.zeros(0)
        if self.n_in:
            Cx = self.C @ x
            ineq = np.maximum(np.maximum(self.l - Cx, Cx - self.u), 0.0)
        return float(max(np.abs(stat).max(initial=0.0), np.abs(eq).max(initial=0.0),
                         box.max(initial=0.0), ineq.max(initial=0.0)))


@dataclass
class SolverResult:
    """What a solver returns for one :class:`StepProblem`.

    ``x`` joint velocities [rad/s]; ``y`` equality multipliers (m,); ``z`` box multipliers (n,)
    in the sign convention of :meth:`StepProblem.kkt_residual`; ``iterations`` the solver's own
    iteration count; ``converged`` whether it met its stopping rule; ``residual`` the value of
    that rule at exit.
    """

    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    iterations: int
    converged: bool
    residual: float
    extra: dict = field(default_factory=dict)


class Solver(Protocol):
    """A stateful solver for a sequence of step problems of fixed sizes.

    ``solve`` may warm-start from the previous call's solution. ``reset`` forgets it.
    """

    name: str

    def solve(self, problem: StepProblem) -> SolverResult: ...

    def reset(self) -> None: ...
