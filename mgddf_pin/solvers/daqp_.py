"""DAQP backend: a dual active-set solver (Arnström, Bemporad, Axehill), warm-started.

One ``daqp.Model`` per problem shape: ``setup`` on the first problem of that shape allocates
its workspace; later problems are ``update`` + ``solve`` on it, so the active set of the
previous step is the next step's starting point. DAQP takes the box as its first ``n``
"simple bounds" and the equality rows as general constraints whose ``sense`` is 5 (equality)::

    blower = [lb | b],   bupper = [ub | b],   A = the equality rows,   sense = [0 ... | 5 ...]

General inequality rows ``l <= C x <= u`` (``StepProblem.C``) follow the equality rows with
sense 0: ``A = [A_eq; C]``, ``blower = [lb | b | l]``, ``bupper = [ub | b | u]`` (DAQP takes
``|bound| >= 1e30`` as no bound).

``iter_limit`` and ``time_limit`` [s] are DAQP's own caps (the step budget of the controller);
a solve that hits one, or finds the problem infeasible (``exitflag <= 0``), is not converged.
"""

from __future__ import annotations

from ctypes import c_int

import daqp
import numpy as np

from .base import SolverResult, StepProblem


class DAQPSolver:
    """Warm-started DAQP; the same :class:`~mgddf_pin.solvers.base.Solver` protocol as the rest.

    ``primal_tol`` is DAQP's feasibility tolerance [rad/s on the box, m/s on the equality];
    ``iter_limit`` its iteration cap; ``time_limit`` [s] its wall-time cap (0: none).
    """

    name = "daqp"

    def __init__(self, primal_tol: float = 1e-9, iter_limit: int = 1000,
                 time_limit: float = 0.0) -> None:
        self.primal_tol = float(primal_tol)
        self.iter_limit = int(iter_limit)
        self.time_limit = float(time_limit)
        self._models: dict[tuple[int, int], tuple] = {}

    def reset(self) -> None:
        self._models.clear()

    @staticmethod
    def _rows(p: StepProblem) -> np.ndarray:
        """The general rows DAQP takes: the equality rows, then the inequality rows."""
        if not p.n_in:
            return p.A if p.m else np.zeros((0, p.n))
        return np.ascontiguousarray(np.concatenate([p.A.reshape(p.m, p.n), p.C]))

    def _model(self, p: StepProblem):
        key = (p.n, p.m, p.n_in)
        entry = self._models.get(key)
        if entry is None:
            model = daqp.Model()
            if p.n_in:
                bu = np.concatenate([p.ub, p.b, p.u])
                bl = np.concatenate([p.lb, p.b, p.l])
            else:
                bu, bl = np.concatenate([p.ub, p.b]), np.concatenate([p.lb, p.b])
            sense = np.zeros(p.n + p.m + p.n_in, dtype=c_int)
            sense[p.n:p.n + p.m] = 5
            A = self._rows(p)
            flag, _ = model.setup(np.ascontiguousarray(p.M), p.c, A, bu, bl, sense)
            if flag < 0:
                model = None
            else:
                s = model.settings
                s["primal_tol"], s["iter_limit"] = self.primal_tol, self.iter_limit
                s["time_limit"] = self.time_limit
                model.settings = s
            entry = self._models[key] = (model, bu, bl, p.M)
            return entry, True
        return entry, False

    def solve(self, problem: StepProblem) -> SolverResult:
        p = problem
        (model, bu, bl, last_M), fresh = self._model(p)
        if model is None:  # setup refused (e.g. a singular Hessian)
            self._models.pop((p.n, p.m, p.n_in), None)
            return SolverResult(np.full(p.n, np.nan), np.zeros(p.m), np.zeros(p.n), 0, False,
                                np.inf)
        if not fresh:
            bu[:p.n], bl[:p.n] = p.ub, p.lb
            e = p.n + p.m
            if p.m:
                bu[p.n:e], bl[p.n:e] = p.b, p.b
            if p.n_in:
                bu[e:], bl[e:] = p.u, p.l
            model.update(H=None if last_M is p.M else np.ascontiguousarray(p.M), f=p.c,
                         A=self._rows(p) if p.m + p.n_in else None, bupper=bu, blower=bl)
            self._models[(p.n, p.m, p.n_in)] = (model, bu, bl, p.M)
        x, _f, flag, info = model.solve()
        lam = np.asarray(info["lam"], float)
        return SolverResult(x=np.array(x), y=lam[p.n:p.n + p.m].copy(), z=lam[:p.n].copy(),
                            iterations=int(info["iterations"]), converged=flag > 0,
                            residual=0.0 if flag > 0 else np.inf)

    def bind(self, problem: StepProblem):
        """An in-place solve of ``problem``'s buffers (after a first :meth:`solve` of it):
        ``f(H_new, g_new) -> (x, solved, iterations)`` re-sends what changed.

        When the problem carries DAQP's layout (``problem.rows`` = [A; C], ``problem.bounds`` =
        [[lb | b | l], [ub | b | u]], as :class:`~mgddf_pin.controller.Controller` allocates
        them) they are sent as they are and only ``b`` is copied (into the lower row);
        otherwise each step copies the problem's arrays into the model's own buffers first.
        """
        p = problem
        model, bu, bl, _ = self._models[(p.n, p.m, p.n_in)]
        n, H, g, b = p.n, p.M, p.c, p.b
        e = n + p.m
        update, solve = model.update, model.solve
        if p.rows is not None and p.bounds is not None:
            rows, lower, upper = (p.rows if p.m + p.n_in else None), p.bounds[0], p.bounds[1]
            copies: tuple = ((lower[n:e], b),)
        else:
            lower, upper, rows = bl, bu, p.A
            copies = ((bu[:n], p.ub), (bl[:n], p.lb), (bu[n:e], b), (bl[n:e], b))
            if p.n_in:  # [A; C] into one buffer, C's bounds after b's
                rows = np.zeros((p.m + p.n_in, n))
                copies += ((bu[e:], p.u), (bl[e:], p.l), (rows[:p.m], p.A), (rows[p.m:], p.C))

        # the model reads both bounds through the pointers of the last update that sent
        # them, and refreshes both when either is sent (DAQP_UPDATE_d): point it at
        # ``lower`` once here, then each step sends ``upper`` alone (one conversion less)
        update(A=rows, bupper=upper, blower=lower)

        def solve_in_place(H_new: bool, g_new: bool):
            for dst, src in copies:
                dst[...] = src
            update(H if H_new else None, g if g_new else None, rows, upper)
            x, _f, flag, info = solve()
            return x, flag > 0, info["iterations"]

        return solve_in_place
