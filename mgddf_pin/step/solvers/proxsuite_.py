"""ProxSuite (ProxQP dense) backend: the default solver of the planner.

One ``proxsuite.proxqp.dense.QP`` object per problem shape, built on the first call with box
constraints for the velocity bounds, then updated in place each step and warm-started from the
previous solution (``WARM_START_WITH_PREVIOUS_RESULT``). General inequality rows
``l <= C x <= u`` of the problem (``StepProblem.C``, e.g. the collision dampers) are ProxQP's
``n_in`` rows -- only those that constrain something: a row whose bounds are beyond
``INACTIVE_BOUND`` (the limits' free rows, ``-1e30 <= C x <= 1e30``) is left out, and the rows
in use are packed into a QP object of their number (one per count met, each warm-started from
its own last result). The QP is the same (a row that constrains nothing changes no solution);
ProxQP's cost grows with its ``n_in`` and its zero rows slowed its convergence (measured on the
ball catch with the dampers and 20 far obstacles: 40 rows, 2 in use, 33-48 relaxed steps of
18000 against 0 without the obstacles' free rows).
"""

from __future__ import annotations

import numpy as np
import proxsuite

from ...maths.kernels import pack_rows
from .base import SolverResult, StepProblem

_HESSIAN = {False: proxsuite.proxqp.dense.HessianType.Dense,
            True: proxsuite.proxqp.dense.HessianType.Diagonal}


def _is_diagonal(M: np.ndarray) -> bool:
    return bool(np.array_equal(M, np.diag(np.diagonal(M))))


MAX_ITER_IN = 1500  # ProxQP's inner-iteration cap per outer iteration
INACTIVE_BOUND = 1e29  # a row's bound beyond this constrains nothing (the limits write 1e30)


def active_rows(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The indices of the rows ``lo <= C x <= hi`` that constrain something (a bound within
    ``INACTIVE_BOUND``)."""
    return np.flatnonzero((lo > -INACTIVE_BOUND) | (hi < INACTIVE_BOUND))


class ProxSuiteSolver:
    """Warm-started ProxQP dense solver.

    ``eps_abs`` is ProxQP's absolute stopping tolerance on the primal and dual residuals
    [rad/s and its dual units]; ``max_iter`` its iteration cap. A problem whose equality cannot
    be met inside the box is reported as not converged (ProxQP's primal-infeasibility status, or
    the iteration cap when it does not detect it first), which is what the planner's relaxation
    keys on.

    The Hessian is re-sent only when ``problem.M`` is a different array object from the one of
    the previous call: pass a fresh array when M changes (the MKE scheme does).

    Speed options (ProxQP settings that do not change the problem): ``bcl_update`` is ProxQP's
    BCL rule for its penalty parameters (default on; off, its other rule, MVN's ball-catch QPs
    take 1.1 iterations instead of 3.4). ``diagonal_hessian``: a problem whose M is diagonal
    when its QP object is built gets ProxQP's diagonal-Hessian mode; a non-diagonal M sent
    later rebuilds that QP object (cold start).
    """

    name = "proxsuite"
    SOLVED = proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED  # the status that counts as converged

    def __init__(self, eps_abs: float = 1e-9, max_iter: int = 100, bcl_update: bool = True,
                 diagonal_hessian: bool = False, max_iter_in: int = MAX_ITER_IN) -> None:
        self.eps_abs = eps_abs
        self.max_iter = max_iter
        self.max_iter_in = max_iter_in
        self.bcl_update = bcl_update
        self.diagonal_hessian = diagonal_hessian
        # keyed by (n, m) for problems without inequality rows, (n, m, n_in) with them
        self._qps: dict[tuple[int, ...], object] = {}
        self._last_M: dict[tuple[int, ...], np.ndarray] = {}
        self._diagonal: dict[tuple[int, ...], bool] = {}
        self._rows: dict[tuple[int, int], tuple] = {}  # (n, n_in): packed C, l, u, views

    def reset(self) -> None:
        self._qps.clear()
        self._last_M.clear()
        self._diagonal.clear()
        self._rows.clear()

    @staticmethod
    def key(p: StepProblem, k: int | None = None) -> tuple[int, ...]:
        """The shape key of ``p``'s QP object: ``(n, m)``, or ``(n, m, k)`` with ``k`` rows in
        use (default: counted now)."""
        if k is None:
            k = len(active_rows(p.l, p.u)) if p.n_in else 0
        return (p.n, p.m, k) if k else (p.n, p.m)

    def _packed(self, p: StepProblem) -> tuple[np.ndarray, ...] | None:
        """``p``'s rows in use packed into this solver's buffers (``kernels.pack_rows``): views
        C, l, u of their count (the same arrays for the same count), or None (none in use)."""
        full = self._rows.get((p.n, p.n_in))
        if full is None:
            full = self._rows[(p.n, p.n_in)] = (
                np.zeros((p.n_in, p.n)), np.zeros(p.n_in), np.zeros(p.n_in), {})
        C, lo, hi, views = full
        k = pack_rows(p.C, p.l, p.u, INACTIVE_BOUND, C, lo, hi)
        if not k:
            return None
        v = views.get(k)
        if v is None:
            v = views[k] = (C[:k], lo[:k], hi[:k])
        return v

    def built_diagonal(self, p: StepProblem) -> bool:
        """Whether the QP object for ``p``'s shape was built in ProxQP's diagonal-Hessian mode
        (a Hessian that stops being diagonal then needs ``solve`` to rebuild it)."""
        return bool(self._diagonal.get(self.key(p)))

    def _new_qp(self, p: StepProblem, rows: tuple[np.ndarray, ...] | None = None
                ) -> proxsuite.proxqp.dense.QP:
        """A QP object for ``p`` with the packed ``rows`` (C, l, u; None: none in use)."""
        k = 0 if rows is None else len(rows[1])
        diagonal = self.diagonal_hessian and _is_diagonal(p.M)
        self._diagonal[self.key(p, k)] = diagonal
        hessian = _HESSIAN[diagonal]
        n_in = k
        qp = proxsuite.proxqp.dense.QP(p.n, p.m, n_in, True, hessian)
        qp.settings.eps_abs = self.eps_abs
        qp.settings.eps_rel = 0.0
        qp.settings.max_iter = self.max_iter
        qp.settings.max_iter_in = self.max_iter_in
        qp.settings.initial_guess = (
            proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT)
        qp.settings.verbose = False
        qp.settings.bcl_update = self.bcl_update
        A = p.A if p.m else None
        b = p.b if p.m else None
        if n_in:
            qp.init(p.M, p.c, A, b, *rows, p.lb, p.ub)
        else:
            qp.init(p.M, p.c, A, b, None, None, None, p.lb, p.ub)
        return qp

    def qp_for(self, problem: StepProblem) -> proxsuite.proxqp.dense.QP:
        """The ProxQP object that ``solve`` uses for problems of ``problem``'s shape.

        For a caller that updates and solves it in place (the planner's fast loop); built from
        ``problem`` (``init``, no solve) if ``solve`` has not met that shape yet.
        """
        rows = self._packed(problem) if problem.n_in else None
        key = self.key(problem, 0 if rows is None else len(rows[1]))
        qp = self._qps.get(key)
        if qp is None:
            qp = self._qps[key] = self._new_qp(problem, rows)
            self._last_M[key] = problem.M
        return qp

    def bind(self, problem: StepProblem):
        """An in-place solve of ``problem``'s buffers on its QP (after a first ``solve``):
        ``f(H_new, g_new) -> (x, solved, iterations)`` updates A, b, the box and the rows in
        use (packed: module doc; H and g only when they changed since that QP object last
        got them; no preconditioner update), solves warm-started and reads ``x`` and the
        status through views cached once per QP object (``x`` is ProxQP's own array)."""
        H, g, A, b, lb, ub = (problem.M, problem.c, problem.A, problem.b, problem.lb,
                              problem.ub)
        solved = self.SOLVED
        if not problem.n_in:
            qp = self.qp_for(problem)
            update, solve = qp.update, qp.solve
            x, info = qp.results.x, qp.results.info  # views, refreshed by each solve

            def solve_in_place(H_new: bool, g_new: bool):
                update(H=H if H_new else None, g=g if g_new else None, A=A, b=b, l_box=lb,
                       u_box=ub, update_preconditioner=False)
                solve()
                return x, info.status is solved, info.iter

            return solve_in_place

        packed = self._packed
        objects: dict[int, list] = {}  # rows in use -> [update, solve, x, info, H, g sent]
        sent = [0, 0]  # how many times H, g changed (an object that lags is sent them)

        def solve_rows_in_place(H_new: bool, g_new: bool):
            sent[0] += H_new
            sent[1] += g_new
            rows = packed(problem)
            k = 0 if rows is None else len(rows[1])
            o = objects.get(k)
            if o is None:
                qp = self.qp_for(problem)  # (built with these rows if new)
                o = objects[k] = [qp.update, qp.solve, qp.results.x, qp.results.info, -1, -1]
            update, solve, x, info = o[0], o[1], o[2], o[3]
            Hs = H if o[4] != sent[0] else None
            gs = g if o[5] != sent[1] else None
            if k:
                update(H=Hs, g=gs, A=A, b=b, C=rows[0], l=rows[1], u=rows[2], l_box=lb,
                       u_box=ub, update_preconditioner=False)
            else:
                update(H=Hs, g=gs, A=A, b=b, l_box=lb, u_box=ub, update_preconditioner=False)
            o[4], o[5] = sent
            solve()
            return x, info.status is solved, info.iter

        return solve_rows_in_place

    def solve(self, problem: StepProblem) -> SolverResult:
        idx = active_rows(problem.l, problem.u) if problem.n_in else np.zeros(0, int)
        k = len(idx)
        key = self.key(problem, k)
        rows = self._packed(problem) if k else None
        qp = self._qps.get(key)
        if qp is None:
            qp = self._qps[key] = self._new_qp(problem, rows)
        elif self._diagonal.get(key) and self._last_M.get(key) is not problem.M and not (
                _is_diagonal(problem.M)):
            qp = self._qps[key] = self._new_qp(problem, rows)  # M no longer diagonal: rebuild
        else:
            H = None if self._last_M.get(key) is problem.M else problem.M
            if k:
                qp.update(H=H, g=problem.c, A=problem.A if problem.m else None,
                          b=problem.b if problem.m else None, C=rows[0], l=rows[1],
                          u=rows[2], l_box=problem.lb, u_box=problem.ub,
                          update_preconditioner=False)
            elif problem.m:
                qp.update(H=H, g=problem.c, A=problem.A, b=problem.b,
                          l_box=problem.lb, u_box=problem.ub, update_preconditioner=False)
            else:
                qp.update(H=H, g=problem.c, l_box=problem.lb, u_box=problem.ub,
                          update_preconditioner=False)
        self._last_M[key] = problem.M
        qp.solve()
        res = qp.results
        info = res.info
        converged = info.status == self.SOLVED
        # copies: ProxQP's result arrays are overwritten by its next solve
        z_box = np.array(res.z[-problem.n:]) if len(res.z) else np.zeros(problem.n)
        extra = {}
        if problem.n_in:  # the rows' multipliers, 0 on the rows left out
            z_in = np.zeros(problem.n_in)
            z_in[idx] = res.z[:k]
            extra["z_in"] = z_in
        return SolverResult(
            x=np.array(res.x), y=np.array(res.y), z=z_box,
            iterations=int(info.iter), converged=bool(converged),
            residual=float(max(info.pri_res, info.dua_res)), extra=extra,
        )
