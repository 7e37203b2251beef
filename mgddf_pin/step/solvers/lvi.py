"""LVI solver: the projection-contraction method of the paper's eq. (36) (section IV.C).

Derived primal-dual form
------------------------
The step QP (see :mod:`mgddf_pin.step.solvers.base`) is, with ``x`` the joint velocities [rad/s]::

    minimise 1/2 x^T M x + c^T x   s.t.   A x = b,   lb <= x <= ub.

(The paper prints the linear term as ``c^T Theta``; it is ``c^T Theta-dot`` = ``c^T x``.)
With the Lagrangian ``L = 1/2 x^T M x + c^T x - lam^T (A x - b)`` (the paper's multiplier
``iota``/``K`` sign, the one that gives the ``-J^T`` block of its Gamma), the KKT conditions are::

    M x + c - A^T lam  in  -N_box(x)       (stationarity; N_box the normal cone of the box)
    A x - b = 0                            (equality, lam free)

which is the linear variational inequality LVI(Gamma, q, Omega): find ``d* in Omega`` with
``(d - d*)^T (Gamma d* + q) >= 0`` for all ``d in Omega``, where::

    d     = [x; lam]                    x [rad/s], lam in the dual units of b
    Gamma = [[M, -A^T],                 (n+m) x (n+m)
             [A,  0  ]]
    q     = [c; -b]
    Omega = {lb <= x <= ub, -omega <= lam <= omega}     (omega = 1e10 stands for infinity)

and equivalently the projection equation ``P_Omega(d - (Gamma d + q)) - d = 0``. ``Gamma`` is
not symmetric but monotone: ``Gamma + Gamma^T = blkdiag(2 M, 0)`` is positive semidefinite.
(The paper's eq. nn-1 prints this Gamma with ``I`` for ``M``, i.e. the case ``M = I``; its
eq. nn-2 flips the off-diagonal signs, ``[[I, J], [-J^T, 0]]``, which is the sign pattern of
``Gamma^T``, the matrix the recurrent network needs, see below and :mod:`.rnn`.)

Conversion to the ``base`` convention ``M x + c + A^T y + z = 0``: ``y = -lam`` and
``z = -(M x + c - A^T lam)``, which lies in the normal cone of the box at ``x`` (``z >= 0`` at
an upper bound, ``<= 0`` at a lower bound, 0 in between).

The iteration
-------------
``eps(d) = d - P_Omega(d - (Gamma d + q))`` and, for ``d not in Omega*``::

    sigma(d) = (Gamma^T + I) eps(d)
    d       <- d - ||eps(d)||^2 / ||sigma(d)||^2 * sigma(d)

This is He's projection-contraction method for a monotone LVI. The paper prints
``sigma = (Gamma + I) eps``; we use ``Gamma^T``, because the descent property that gives the
lemma after eq. (36), ``||d+ - d*||^2 <= ||d - d*||^2 - ||eps||^4 / ||sigma||^2``, rests on
``(d - d*)^T (Gamma^T + I) eps(d) >= ||eps(d)||^2`` (add the projection inequality at ``d`` to
the VI at ``d*`` and use monotonicity), which holds for ``Gamma^T`` and, Gamma not being
symmetric, not for ``Gamma`` in general. ``tests/test_solvers.py`` checks the monotone decrease
of ``||d - d*||`` and convergence.

Stopping rule: ``||eps(d)||_2 <= tol``. The paper uses ``1e-5``; the default here is
``tol = 1e-10`` so that ``x`` agrees with ProxSuite to better than ``1e-6`` relative to the
velocity norm on the planner's problems (``||x - x*|| <= C ||eps||`` with a problem-dependent
error-bound constant ``C``; on the ball-catch run ``C`` is ~100). When ``max_iter``
iterations (default 200000, ~1 s) are reached first the result has ``converged=False`` and the
planner counts that step as a fallback, exactly as for a ProxSuite failure: it relaxes the step
and clips ``x`` into the box. A problem whose equality cannot be met inside the box has no LVI
solution with finite ``lam``: ``lam`` drifts towards ``+-omega`` and the cap is hit, so such a
step also comes back ``converged=False`` (slowly: after ``max_iter`` iterations). Note that the
planner's relaxed box-only QP, with Hessian ``M + w J^T J`` (``w = 1e6``), is so badly
conditioned that this method does not converge on it within the cap either.

Warm start (``warm_start=True``): each solve starts from the ``d`` of the last *converged* solve
of the same shape ``(n, m)`` (an unconverged ``d`` is not kept); otherwise from ``d = 0``.
``reset()`` forgets it. The method converges linearly, so a warm start from the previous
control step saves only about a third of the iterations.

Returned values, all from the last iterate ``d`` (with ``w = d - (Gamma d + q)``):
``x = P_box(w_x)`` (inside the box exactly), ``y = -lam``, ``z = w_x - P_box(w_x)`` (in the
normal cone at ``x`` exactly); then ``M x + c + A^T y + z = (I - M) eps_x`` and
``A x - b = eps_lam - A eps_x``, both of the order of ``tol``.

Equality scaling (option ``equality_scale = s``, default 1 = the paper's form): the LVI is
built for the equivalent QP with ``A x = b`` replaced by ``(s A) x = s b``; ``x*`` is the same,
``lam = lam_s * s``. The projection-contraction rate depends on the conditioning of Gamma, whose
dual block is ``A`` [m/rad] (singular values ~0.02-0.7 on the humanoid). With ``M = I``
(MVN, RMP) ``s`` of 4-8 cuts the iteration count several-fold; with the MKE inertia matrix
(eigenvalues down to ~1e-3 kg m^2) it can make it worse, hence the default 1. The tolerance
then applies to ``||eps||`` of the scaled system.

Implementation: the state is ``[d; w]`` with ``w = d - (Gamma d + q)``, so ``eps = d -
clip(w)``; one stacked matrix-vector product per iteration, ``K eps`` with ``K = [I + Gamma^T;
(I - Gamma)(I + Gamma^T)]``, gives ``sigma`` and the change of ``w`` at once. ``w`` is
recomputed exactly every 64 iterations and before convergence (or the cap) is declared. All
work arrays are preallocated per problem shape; about 4 us per iteration for n + m = 20.
"""

from __future__ import annotations

import math
import time

import numpy as np
from numba import float64, int64, njit, types

from ...exceptions import SolverError
from .base import SolverResult, StepProblem

TIME_LIMIT = math.inf  # [s] no wall-time cap by default: the iteration cap bounds a solve

__all__ = ["LVISolver", "lvi_system", "projection_residual"]


def lvi_system(problem: StepProblem, omega: float = 1e10
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(Gamma, q, lo, hi)`` of the problem's LVI, ``d = [x; lam]`` (see the module docstring).

    ``Gamma = [[M, -A^T], [A, 0]]``, ``q = [c; -b]``, ``lo = [lb; -omega]``, ``hi = [ub; omega]``.
    """
    n, m = problem.n, problem.m
    N = n + m
    gamma = np.zeros((N, N))
    gamma[:n, :n] = problem.M
    if m:
        gamma[:n, n:] = -problem.A.T
        gamma[n:, :n] = problem.A
    q = np.concatenate([problem.c, -problem.b])
    lo = np.concatenate([problem.lb, np.full(m, -omega)])
    hi = np.concatenate([problem.ub, np.full(m, omega)])
    return gamma, q, lo, hi


def projection_residual(gamma: np.ndarray, q: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                        d: np.ndarray) -> np.ndarray:
    """``eps(d) = d - P_Omega(d - (Gamma d + q))`` (zero exactly at the LVI's solutions)."""
    return d - np.clip(d - (gamma @ d + q), lo, hi)


def check_problem(problem: StepProblem) -> None:
    """Raise :class:`.SolverError` when the problem's arrays are inconsistent or not finite,
    or when it has general inequality rows (the projection solvers take a box only)."""
    n, m = problem.n, problem.m
    if problem.n_in:
        raise SolverError(f"the LVI/RNN solvers take no inequality rows (this step problem has "
                          f"{problem.n_in}, e.g. collision dampers); use --solver proxsuite or "
                          f"daqp")
    shapes = {"M": (problem.M.shape, (n, n)), "c": (problem.c.shape, (n,)),
              "A": (problem.A.shape, (m, n)), "b": (problem.b.shape, (m,)),
              "lb": (problem.lb.shape, (n,)), "ub": (problem.ub.shape, (n,))}
    for name, (got, want) in shapes.items():
        if got != want:
            raise SolverError(f"step problem: {name} has shape {got}, expected {want} "
                              f"(n={n}, m={m}); build the StepProblem with consistent sizes")
    for name in ("M", "c", "A", "b"):
        if not np.all(np.isfinite(getattr(problem, name))):
            raise SolverError(f"step problem: {name} contains NaN or inf")
    if np.any(np.isnan(problem.lb)) or np.any(np.isnan(problem.ub)):
        raise SolverError("step problem: velocity bounds contain NaN")
    if np.any(problem.lb > problem.ub):
        i = int(np.argmax(problem.lb > problem.ub))
        raise SolverError(f"step problem: lb[{i}] = {problem.lb[i]} > ub[{i}] = "
                          f"{problem.ub[i]}; the velocity box is empty")


class _Workspace:
    """Preallocated arrays of one problem shape ``(n, m)``."""

    def __init__(self, n: int, m: int) -> None:
        N = n + m
        self.n, self.m, self.N = n, m, N
        self.gamma = np.zeros((N, N))
        self.K = np.zeros((2 * N, N))
        self.q = np.zeros(N)
        self.lo = np.zeros(N)
        self.hi = np.zeros(N)
        self.dw = np.zeros(2 * N)  # [d; w], w = d - (Gamma d + q)
        self.d_saved = np.zeros(N)  # d of the last converged solve (the warm start)
        self.p = np.zeros(N)
        self.e = np.zeros(N)
        self.s = np.zeros(2 * N)  # K e = [sigma; (I - Gamma) sigma]
        self.t = np.zeros(2 * N)

    def load(self, problem: StepProblem, omega: float, scale: float = 1.0) -> None:
        """Fill Gamma, K, q and the bounds for ``problem``, equality rows times ``scale``."""
        n, m, N = self.n, self.m, self.N
        g = self.gamma
        g[:n, :n] = problem.M
        if m:
            np.multiply(problem.A.T, -scale, out=g[:n, n:])
            np.multiply(problem.A, scale, out=g[n:, :n])
        # K = [I + Gamma^T; (I - Gamma)(I + Gamma^T)]: sigma and the change of w at once
        top = self.K[:N]
        np.copyto(top, g.T)
        top[np.diag_indices(N)] += 1.0
        np.dot(g, top, out=self.K[N:])
        np.subtract(top, self.K[N:], out=self.K[N:])
        self.q[:n] = problem.c
        np.multiply(problem.b, -scale, out=self.q[n:])
        self.lo[:n] = problem.lb
        self.lo[n:] = -omega
        self.hi[:n] = problem.ub
        self.hi[n:] = omega

    def refresh(self) -> None:
        """Recompute ``w = d - (Gamma d + q)`` exactly from ``d``."""
        N = self.N
        d, w = self.dw[:N], self.dw[N:]
        np.dot(self.gamma, d, out=w)
        w += self.q
        np.subtract(d, w, out=w)

    def spectral_norm_top(self) -> float:
        """``||I + Gamma^T||_2``."""
        return float(np.linalg.norm(self.K[:self.N], 2))


_V = types.Array(float64, 1, "C")
_M = types.Array(float64, 2, "C", readonly=True)
_RV = types.Array(float64, 1, "C", readonly=True)


@njit(types.Tuple((int64, float64))(_M, _M, _RV, _RV, _RV, _V, _V, _V, _V, float64, int64,
                                     float64, int64), cache=True,
      fastmath={"reassoc", "contract", "nsz"})  # reductions vectorised; NaN and inf kept
def _contract(K, gamma, q, lo, hi, dw, p, e, s, tol2, max_iter, fixed_step, refresh):
    """The loop of :func:`contraction_loop`, compiled (``fixed_step <= 0``: adaptive step)."""
    N = lo.shape[0]

    def exact_w():  # w = d - (Gamma d + q)
        for i in range(N):
            acc = q[i]
            for j in range(N):
                acc += gamma[i, j] * dw[j]
            dw[N + i] = dw[i] - acc

    exact_w()
    k = 0
    since = 0
    r2 = 0.0
    while True:
        r2 = 0.0
        for i in range(N):
            pi = min(max(dw[N + i], lo[i]), hi[i])
            p[i] = pi
            ei = dw[i] - pi
            e[i] = ei
            r2 += ei * ei
        if r2 <= tol2 or k >= max_iter:
            if since == 0:
                break
            exact_w()  # confirm with an exact w
            since = 0
            continue
        for r in range(2 * N):  # s = K e = [sigma; (I - Gamma) sigma]
            acc = 0.0
            for j in range(N):
                acc += K[r, j] * e[j]
            s[r] = acc
        if fixed_step > 0.0:
            alpha = fixed_step
        else:
            s2 = 0.0
            for i in range(N):
                s2 += s[i] * s[i]
            if s2 == 0.0:  # cannot happen: I + Gamma^T is nonsingular (Gamma is monotone)
                break
            alpha = r2 / s2
        for r in range(2 * N):
            dw[r] -= alpha * s[r]
        k += 1
        since += 1
        if since >= refresh:
            exact_w()
            since = 0
    return k, r2


def contraction_loop(ws: _Workspace, tol: float, max_iter: int,
                     fixed_step: float | None = None, refresh: int = 64,
                     time_limit: float = math.inf) -> tuple[int, float]:
    """Iterate ``d <- d - alpha (I + Gamma^T) eps(d)`` on ``ws.dw`` until ``||eps|| <= tol``.

    Stops early (unconverged) after ``max_iter`` iterations, so one call's work is bounded
    (about 0.3 us an iteration at ``n + m = 20``, compiled). ``time_limit`` [s]: an optional
    wall-clock cap as well (default none; it makes the result depend on the machine's speed),
    checked every ``refresh`` iterations.
    ``alpha = ||eps||^2 / ||sigma||^2`` (projection-contraction, eq. (36)) when ``fixed_step``
    is None, else ``alpha = fixed_step`` (explicit Euler of the recurrent network).
    Returns ``(iterations, ||eps||_2)``; on return ``w = d - (Gamma d + q)`` (exactly
    recomputed), ``ws.p = P_Omega(w)`` and ``ws.e = eps(d)`` belong to the returned ``d``.
    """
    step = -1.0 if fixed_step is None else float(fixed_step)
    if not math.isfinite(time_limit):
        k, r2 = _contract(ws.K, ws.gamma, ws.q, ws.lo, ws.hi, ws.dw, ws.p, ws.e, ws.s,
                          tol * tol, int(max_iter), step, int(refresh))
        return int(k), math.sqrt(r2)
    deadline = time.perf_counter() + time_limit  # chunks of `refresh` iterations
    done = 0
    while True:
        chunk = min(int(max_iter) - done, int(refresh))
        k, r2 = _contract(ws.K, ws.gamma, ws.q, ws.lo, ws.hi, ws.dw, ws.p, ws.e, ws.s,
                          tol * tol, chunk, step, int(refresh))
        done += int(k)
        if r2 <= tol * tol or done >= max_iter or time.perf_counter() > deadline:
            return done, math.sqrt(r2)


class WarmStartedLoopSolver:
    """Shared state handling of the LVI and RNN solvers (workspace per shape, warm start)."""

    name = "base"

    def __init__(self, tol: float, max_iter: int, omega: float, warm_start: bool,
                 equality_scale: float, time_limit: float = TIME_LIMIT) -> None:
        if not (tol > 0.0 and math.isfinite(tol)):
            raise SolverError(f"{self.name}: tol must be a positive number, got {tol!r}")
        if int(max_iter) < 1:
            raise SolverError(f"{self.name}: max_iter must be >= 1, got {max_iter!r}")
        if not omega > 0.0:
            raise SolverError(f"{self.name}: omega must be positive, got {omega!r}")
        if not (equality_scale > 0.0 and math.isfinite(equality_scale)):
            raise SolverError(f"{self.name}: equality_scale must be a positive number, "
                              f"got {equality_scale!r}")
        if not time_limit > 0.0:
            raise SolverError(f"{self.name}: time_limit must be > 0 s, got {time_limit!r}")
        self.time_limit = float(time_limit)
        self.equality_scale = float(equality_scale)
        self.tol = float(tol)
        self.max_iter = int(max_iter)
        self.omega = float(omega)
        self.warm_start = bool(warm_start)
        self._ws: dict[tuple[int, int], _Workspace] = {}
        self._have_d: set[tuple[int, int]] = set()

    def reset(self) -> None:
        """Forget the previous solutions (the next solve starts from ``d = 0``)."""
        self._have_d.clear()

    def _prepare(self, problem: StepProblem) -> tuple[_Workspace, bool]:
        check_problem(problem)
        key = (problem.n, problem.m)
        ws = self._ws.get(key)
        if ws is None:
            ws = self._ws[key] = _Workspace(*key)
        ws.load(problem, self.omega, self.equality_scale)
        warm = self.warm_start and key in self._have_d
        if warm:
            ws.dw[:ws.N] = ws.d_saved
        else:
            ws.dw[:ws.N] = 0.0
        return ws, warm

    def _result(self, ws: _Workspace, key: tuple[int, int], iterations: int, residual: float,
                extra: dict) -> SolverResult:
        n = ws.n
        converged = residual <= self.tol
        if converged:  # an unconverged d (e.g. lam drifting on an infeasible step) is dropped
            ws.d_saved[:] = ws.dw[:ws.N]
            self._have_d.add(key)
        return SolverResult(
            x=ws.p[:n].copy(), y=ws.dw[n:ws.N] * -self.equality_scale,
            z=ws.dw[ws.N:ws.N + n] - ws.p[:n],
            iterations=int(iterations), converged=bool(converged), residual=float(residual),
            extra=extra,
        )


class LVISolver(WarmStartedLoopSolver):
    """Projection-contraction LVI solver of eq. (36) with ``sigma = (Gamma^T + I) eps``.

    Options: ``tol`` on ``||eps(d)||_2`` (default 1e-10, see the module docstring for why not
    the paper's 1e-5), ``max_iter`` iteration cap (default 200000; reaching it gives
    ``converged=False``), ``omega`` the bound standing for infinity on the multipliers (1e10),
    ``warm_start`` start from the ``d`` of the last converged call with the same ``(n, m)``
    (default True),
    ``equality_scale`` a factor ``s > 0`` on the equality rows (default 1: the paper's form;
    see the module docstring), ``time_limit`` a wall-time cap per solve [s] (default
    ``TIME_LIMIT``; reaching it gives ``converged=False``, like the iteration cap).
    """

    name = "lvi"

    def __init__(self, tol: float = 1e-10, max_iter: int = 200_000, omega: float = 1e10,
                 warm_start: bool = True, equality_scale: float = 1.0,
                 time_limit: float = TIME_LIMIT) -> None:
        super().__init__(tol, max_iter, omega, warm_start, equality_scale, time_limit)

    def solve(self, problem: StepProblem) -> SolverResult:
        """Solve one step problem; ``x`` [rad/s], ``y``/``z`` in the ``base`` convention."""
        ws, warm = self._prepare(problem)
        k, res = contraction_loop(ws, self.tol, self.max_iter, time_limit=self.time_limit)
        return self._result(ws, (problem.n, problem.m), k, res, {"warm_started": warm})
