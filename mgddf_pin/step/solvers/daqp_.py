"""DAQP backend: a dual active-set solver (Arnström, Bemporad, Axehill), warm-started.

One DAQP workspace per problem shape (:class:`~mgddf_pin.step.solvers.daqp_workspace.DAQPWorkspace`,
DAQP's C API): set up on the first problem of that shape; later problems are an update + solve
on it, so the active set of the previous step is the next step's starting point. DAQP takes the
box as its first ``n`` "simple bounds" and the equality rows as general constraints whose
``sense`` is 5 (equality)::

    blower = [lb | b],   bupper = [ub | b],   A = the equality rows,   sense = [0 ... | 5 ...]

General inequality rows ``l <= C x <= u`` (``StepProblem.C``) follow the equality rows with
sense 0: ``A = [A_eq; C]``, ``blower = [lb | b | l]``, ``bupper = [ub | b | u]`` (DAQP takes
``|bound| >= 1e30`` as no bound).

``iter_limit`` and ``time_limit`` [s] are DAQP's own caps (the step budget of the controller);
a solve that hits one, or finds the problem infeasible (``exitflag <= 0``), or an update that
fails (inconsistent bounds), is not converged.
"""

from __future__ import annotations

import numpy as np

from .base import SolverResult, StepProblem
from .daqp_workspace import (
    UPDATE_D,
    UPDATE_M,
    UPDATE_RINV,
    UPDATE_V,
    DAQPWorkspace,
    equality_sense,
    library,
)


class _Own:
    """A workspace set up on its own copies of a problem's arrays (what :meth:`DAQPSolver.
    solve` copies each problem into)."""

    def __init__(self, p: StepProblem, settings: dict) -> None:
        n, m, k = p.n, p.m, p.n_in
        self.H = np.array(p.M, float, order="C")
        self.f = np.array(p.c, float)
        self.rows = np.zeros((m + k, n))
        self.bu, self.bl = np.zeros(n + m + k), np.zeros(n + m + k)
        self.load(p)
        self.ws = DAQPWorkspace(self.H, self.f, self.rows, self.bu, self.bl,
                                equality_sense(n, m, k), **settings)
        self.last_M = p.M
        self.own = True  # the workspace reads these arrays (not a bound problem's)

    def load(self, p: StepProblem) -> None:
        n, e = p.n, p.n + p.m
        self.bu[:n], self.bl[:n] = p.ub, p.lb
        if p.m:
            self.rows[:p.m] = p.A.reshape(p.m, p.n)
            self.bu[n:e], self.bl[n:e] = p.b, p.b
        if p.n_in:
            self.rows[p.m:] = p.C
            self.bu[e:], self.bl[e:] = p.u, p.l


class DAQPSolver:
    """Warm-started DAQP; the same :class:`~mgddf_pin.step.solvers.base.Solver` protocol as the
    rest.

    ``primal_tol`` is DAQP's feasibility tolerance [rad/s on the box, m/s on the equality];
    ``iter_limit`` its iteration cap; ``time_limit`` [s] its wall-time cap (0: none).
    """

    name = "daqp"

    def __init__(self, primal_tol: float = 1e-9, iter_limit: int = 1000,
                 time_limit: float = 0.0) -> None:
        self.primal_tol = float(primal_tol)
        self.iter_limit = int(iter_limit)
        self.time_limit = float(time_limit)
        library()  # DAQP's C API, checked here: a wrong daqp is a one-line error up front
        self._models: dict[tuple[int, int, int], _Own] = {}

    def reset(self) -> None:
        self._models.clear()

    def settings(self) -> dict:
        """The :class:`.DAQPWorkspace` settings of this solver's workspaces."""
        return {"primal_tol": self.primal_tol, "iter_limit": self.iter_limit,
                "time_limit": self.time_limit}

    def solve(self, problem: StepProblem) -> SolverResult:
        p = problem
        key = (p.n, p.m, p.n_in)
        own = self._models.get(key)
        if own is None:
            own = _Own(p, self.settings())
            if own.ws.setup_flag < 0:  # setup refused (e.g. a singular Hessian)
                return SolverResult(np.full(p.n, np.nan), np.zeros(p.m), np.zeros(p.n), 0,
                                    False, np.inf)
            self._models[key] = own
            flag = 0
        else:
            own.load(p)
            mask = UPDATE_D | UPDATE_V
            if p.m + p.n_in:
                mask |= UPDATE_M
            if own.last_M is not p.M or not own.own:
                own.H[...] = p.M
                mask |= UPDATE_RINV
            own.f[...] = p.c
            if not own.own:  # a bind pointed the workspace at its problem: back to ours
                own.ws.point(H=own.H, f=own.f, A=own.rows, bupper=own.bu, blower=own.bl)
                own.own = True
            own.last_M = p.M
            flag = own.ws.update(mask)
        exitflag, iterations = own.ws.solve() if flag >= 0 else (flag, 0)
        lam = own.ws.lam
        return SolverResult(x=own.ws.x.copy(), y=lam[p.n:p.n + p.m].copy(),
                            z=lam[:p.n].copy(), iterations=int(iterations),
                            converged=exitflag > 0, residual=0.0 if exitflag > 0 else np.inf)

    def bound_workspace(self, problem: StepProblem) -> DAQPWorkspace | None:
        """The workspace :meth:`bind` pointed at ``problem``'s own buffers (DAQP's layout),
        or None (not bound, or bound through copies)."""
        own = self._models.get((problem.n, problem.m, problem.n_in))
        return None if own is None or own.own else own.ws

    def bind(self, problem: StepProblem):
        """An in-place solve of ``problem``'s buffers (after a first ``solve`` of it):
        ``f(H_new, g_new) -> (x, solved, iterations)`` re-forms what changed (the bounds and
        the rows every step; H, g when flagged) and solves warm-started.

        When the problem carries DAQP's layout (``problem.rows`` = [A; C], ``problem.bounds`` =
        [[lb | b | l], [ub | b | u]], as :class:`~mgddf_pin.step.controller.Controller` allocates
        them) the workspace reads them where they are and only ``b`` is copied (into the lower
        row); otherwise each step copies the problem into the workspace's own arrays first.
        ``x`` is the workspace's solution array, overwritten by the next solve. None when no
        workspace of the problem's shape exists (its first ``solve`` was refused by DAQP's
        setup, e.g. linearly dependent equality rows): the caller solves through
        ``solve`` again.
        """
        p = problem
        own = self._models.get((p.n, p.m, p.n_in))
        if own is None:
            return None
        n, e = p.n, p.n + p.m
        mask0 = UPDATE_D | (UPDATE_M if p.m + p.n_in else 0)
        shared = p.rows is not None and p.bounds is not None
        if shared:
            lower = p.bounds[0]
            own.ws.point(H=p.M, f=p.c, A=p.rows, bupper=p.bounds[1], blower=lower)
            own.own = False
            own.ws.update(mask0 | UPDATE_RINV | UPDATE_V)  # the problem's own arrays from now
            b_lower, b = lower[n:e], p.b
        update, work, qp, solve, res, result = own.ws.calls()  # work, qp, res: addresses
        # ``load`` (a bound method of ``own``) keeps the workspace alive while the closure
        # lives, whatever ``reset`` does to ``_models``: the addresses stay valid
        x, load, H_own, f_own = own.ws.x, own.load, own.H, own.f
        H, g = p.M, p.c

        def solve_in_place(H_new: bool, g_new: bool):
            if shared:
                b_lower[...] = b
            else:
                load(p)
                if H_new:
                    H_own[...] = H
                if g_new:
                    f_own[...] = g
            if update(mask0 | (UPDATE_RINV if H_new else 0) | (UPDATE_V if g_new else 0),
                      work, qp) < 0:
                return x, False, 0  # inconsistent bounds (lo > hi)
            solve(res, work)
            return x, result.exitflag > 0, result.iter

        return solve_in_place
