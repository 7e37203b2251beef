"""RNN solver: the recurrent neural network of the paper's eq. (nn-2), simulated in inner time.

Primal-dual form (derived in :mod:`mgddf_pin.step.solvers.lvi`): state ``u = [x; lam]`` (``x`` the
joint velocities [rad/s], ``lam`` the equality multipliers with the paper's sign, ``y = -lam``
in the ``base`` convention ``M x + c + A^T y + z = 0``)::

    Gamma = [[M, -A^T], [A, 0]],   q = [c; -b],
    Omega = {lb <= x <= ub, -omega <= lam <= omega},  omega = 1e10.

The network (inner time ``tau`` [s], unrelated to the planner's control time)::

    du/dtau = H (I + Gamma^T) (P_Omega(u - (Gamma u + q)) - u) = -H (I + Gamma^T) eps(u)

The paper's eq. (nn-2) prints the matrix as ``E + [[I, J], [-J^T, 0]]``: the sign pattern of
``Gamma^T`` (its ``I`` standing for ``M``; dimensionally the blocks must be ``J^T`` and ``-J``).
``Gamma^T = [[M, A^T], [-A, 0]]`` is the right one: ``V(u) = ||u - u*||^2`` then has ``dV/dtau = -2
H (u - u*)^T (I + Gamma^T) eps(u) <= -2 H ||eps(u)||^2`` (the inequality of :mod:`.lvi`), so every
trajectory converges to a solution ``u*``. With ``Gamma`` in place of ``Gamma^T`` that inequality
fails (Gamma is not symmetric).

Gain and inner step
-------------------
``H`` [1/s] (default 1e4) only sets the network's time scale: the discrete iterates do not
depend on it, the inner time at exit (``extra["inner_time"]``) scales as ``1/H``. The ODE is
integrated by explicit Euler with the fixed step

    dtau = beta / (H ||I + Gamma^T||_2^2),     0 < beta < 2 (default beta = 1),

computed per problem (one SVD of the (n+m)^2 matrix). This is stable for any stiffness of the
problem: with ``alpha = H dtau`` one Euler step gives ``||u+ - u*||^2 <= ||u - u*||^2 -
alpha (2 - alpha ||I + Gamma^T||^2) ||eps(u)||^2``, a strict decrease for ``beta < 2``
(``beta = 1`` maximises the guaranteed decrease). It is the LVI iteration of eq. (36) with
the adaptive step ``||eps||^2/||sigma||^2`` replaced by the fixed lower bound
``1/||I + Gamma^T||^2`` of that step, so it needs more iterations than ``lvi``.

Stopping rule ``||P_Omega(u - (Gamma u + q)) - u||_2 <= tol`` (default ``1e-10``, for the same
1e-6 relative velocity accuracy as ``lvi``); ``max_iter`` Euler steps (default 200000) without
meeting it give ``converged=False``, which the planner counts as a fallback (it relaxes the
step and clips ``x`` into the box). Warm start (``warm_start=True``): the initial state is the
final state of the last converged solve of the same shape ``(n, m)``, else ``u = 0``;
``reset()`` forgets it. Returned ``x``, ``y``, ``z`` as in :mod:`.lvi` (``x`` inside the box
exactly, ``z`` in its normal cone, ``y = -lam``); ``extra`` holds ``dtau`` [s] and the inner
time at exit ``inner_time`` [s].
"""

from __future__ import annotations

import math

from ...exceptions import SolverError
from .base import SolverResult, StepProblem
from .lvi import TIME_LIMIT, WarmStartedLoopSolver, contraction_loop

__all__ = ["RNNSolver"]


class RNNSolver(WarmStartedLoopSolver):
    """Explicit-Euler simulation of the projection recurrent network (nn-2).

    Options: ``gain`` the design gain ``H`` [1/s] (1e4), ``beta`` the step factor in
    ``dtau = beta / (H ||I + Gamma^T||^2)`` (1.0, must be in (0, 2)), ``tol`` on
    ``||eps(u)||_2`` (1e-10), ``max_iter`` Euler-step cap (200000), ``omega`` (1e10),
    ``warm_start`` (True), ``equality_scale`` (1.0, as in :class:`~.lvi.LVISolver`),
    ``time_limit`` wall-time cap per solve [s] (as in :class:`~.lvi.LVISolver`).
    """

    name = "rnn"

    def __init__(self, gain: float = 1e4, beta: float = 1.0, tol: float = 1e-10,
                 max_iter: int = 200_000, omega: float = 1e10, warm_start: bool = True,
                 equality_scale: float = 1.0, time_limit: float = TIME_LIMIT) -> None:
        if not (gain > 0.0 and math.isfinite(gain)):
            raise SolverError(f"rnn: gain H must be a positive number, got {gain!r}")
        if not 0.0 < beta < 2.0:
            raise SolverError(f"rnn: beta must be in (0, 2) for a stable Euler step, "
                              f"got {beta!r}")
        super().__init__(tol, max_iter, omega, warm_start, equality_scale, time_limit)
        self.gain = float(gain)
        self.beta = float(beta)

    def solve(self, problem: StepProblem) -> SolverResult:
        """Integrate the network from the (warm) initial state until ``||eps|| <= tol``."""
        ws, warm = self._prepare(problem)
        norm = ws.spectral_norm_top()
        alpha = self.beta / (norm * norm)  # = H * dtau
        dtau = alpha / self.gain
        k, res = contraction_loop(ws, self.tol, self.max_iter, fixed_step=alpha,
                                  time_limit=self.time_limit)
        extra = {"warm_started": warm, "dtau": dtau, "inner_time": k * dtau}
        return self._result(ws, (problem.n, problem.m), k, res, extra)
