"""The planner loop: one velocity-level QP per control step, Euler-integrated.

Each step k at time ``t = k dt`` (paper eqs. (32)-(34))::

    minimise    1/2 qd^T M qd + c^T qd                       (M, c) from the scheme
    subject to  J(q) qd = pd_dot(t) + K (p_d(t) - f(q))      both hands' positions, (6,)
                zeta-(t) <= qd <= zeta+(t)                   bounds.velocity_bounds
    q <- q + dt qd

The moving limits ``L(t)`` depend on time only and are evaluated once for the whole horizon.
When the equality cannot be met inside the box (the solver reports no convergence), the step
is *relaxed*: the equality becomes the penalty ``w/2 ||J qd - b||^2`` of a box-only QP, so the
bounds still hold and tracking degrades; such steps are counted. The solution is finally
clipped into the box, so solver tolerances never loosen a bound.

Two implementations of the loop give the same trajectory (to rounding; checked to 1e-9 rad by
``tests/test_fast_path.py``): :meth:`Planner._reference_loop`, the plain one, and
:meth:`Planner._fast_loop` (the default with ProxSuite), the same arithmetic with few numpy
calls on preallocated rows and the ProxSuite QP updated in place (README, section Speed).
Over a long run of relaxed steps the two can drift apart (4e-3 rad after ~400 relaxed steps
seen): the relaxed QP's Hessian ``M + w J^T J`` amplifies rounding differences. Every bound
holds in both.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin

from .bounds import (
    BoundParams,
    gesture_band,
    is_finite_number,
    moving_limits,
    validate_goal_band,
    validate_safe_margin,
    velocity_bounds,
)
from .exceptions import ParameterError
from .robot import DualArm
from .schemes import MKE, MVN, RMP, SCHEMES, make_scheme
from .solvers import StepProblem, make_solver
from .solvers.proxsuite_ import ProxSuiteSolver
from .tasks import HandPath
from .trajectory import Trajectory


@dataclass(frozen=True)
class PlannerConfig:
    """Planner parameters.

    bounds: the gesture-bound parameters (method, rho, N, kappa, nu).
    scheme: ``mvn``, ``rmp`` or ``mke``.
    dt: control period [s]. gain: position feedback gain K [1/s].
    rmp_lambda: RMP's lambda [1/s]. solver: solver name (see ``mgddf_pin.solvers``).
    relax_weight: weight w of the relaxed equality penalty [dimensionless, relative to M].
    """

    bounds: BoundParams = field(default_factory=BoundParams)
    scheme: str = "mvn"
    dt: float = 1e-3
    gain: float = 20.0
    rmp_lambda: float = 1.0
    solver: str = "proxsuite"
    relax_weight: float = 1e6

    def validate(self, duration: float | None = None) -> None:
        """Raise :class:`ParameterError` naming the first bad parameter."""
        self.bounds.validate(self.dt, duration)
        if duration is not None and duration < self.dt:
            raise ParameterError(f"duration = {duration} s is shorter than one step "
                                 f"(dt = {self.dt} s); give a longer task time")
        if self.scheme not in SCHEMES:
            raise ParameterError(
                f"unknown scheme {self.scheme!r}; choose one of: {', '.join(SCHEMES)}")
        for name, value, low in (("gain", self.gain, ">= 0"),
                                 ("rmp_lambda", self.rmp_lambda, ">= 0"),
                                 ("relax_weight", self.relax_weight, "> 0")):
            if (not is_finite_number(value)
                    or (value <= 0 if low == "> 0" else value < 0)):
                raise ParameterError(f"{name} = {value!r} must be a finite number {low}")

    def to_dict(self) -> dict:
        d = asdict(self)
        d.update(d.pop("bounds"))
        return d


# Solver options the planner adds per (solver, scheme), all ProxQP settings that leave the
# problem as it is (see ProxSuiteSolver). BCL off: MVN's well-conditioned QPs (M = I) take 1.1
# ProxQP iterations per step on the ball-catch task instead of 3.4, for the same solution to
# ProxQP's tolerance (the 18 s trajectory moves by 2.3e-10 rad). MKE keeps the BCL rule: its
# inertia Hessian is so badly conditioned that the switch moves its trajectory by 0.4 rad (its
# QP solutions are only determined to ~1e-2 rad/s); RMP's iterations do not change with it.
# Diagonal Hessian (M = I for MVN and RMP): the same iterates, ~5 % less time per solve.
SOLVER_OPTIONS: dict[tuple[str, str], dict[str, Any]] = {
    ("proxsuite", "mvn"): {"bcl_update": False, "diagonal_hessian": True},
    ("proxsuite", "rmp"): {"diagonal_hessian": True},
}


def solver_options(config: PlannerConfig) -> dict[str, Any]:
    """Keyword options :meth:`Planner.run` passes to ``make_solver`` for ``config``."""
    return dict(SOLVER_OPTIONS.get((config.solver, config.scheme), {}))


def _clip_pair(x: np.ndarray, lo: np.ndarray, hi: np.ndarray, out: np.ndarray) -> np.ndarray:
    """``np.clip(x, lo, hi, out=out)`` as two ufuncs (when numpy's clip ufunc is not found)."""
    np.maximum(x, lo, out=out)
    return np.minimum(out, hi, out=out)


# numpy's clip ufunc, without np.clip's Python wrapper: min(max(x, lo), hi), NaN propagating
_clip = getattr(getattr(np, "_core", getattr(np, "core", None)), "umath", None)
_clip = getattr(_clip, "clip", None) or _clip_pair


@dataclass(eq=False)
class _RunState:
    """The preallocated arrays and objects of one :meth:`Planner.run`, shared by its loops."""

    K: int
    n: int
    dt: float
    Llo: np.ndarray
    Lhi: np.ndarray
    pdes6: np.ndarray
    vdes6: np.ndarray
    Q: np.ndarray
    QD: np.ndarray
    ZLO: np.ndarray
    ZHI: np.ndarray
    PACT: np.ndarray
    relaxed: np.ndarray
    step_ns: np.ndarray
    scheme: Any
    solver: Any
    J: np.ndarray
    b: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    problem_log: list[StepProblem] | None
    prob: Any = None


class Planner:
    """MGDDF/GDDF planner for a :class:`DualArm` and a goal band.

    goal_lower, goal_upper: goal ("gesture") band per arm joint (n,) [rad]; a joint whose band
    equals its URDF limits is unconstrained by the gesture.
    """

    def __init__(self, robot: DualArm, goal_lower: np.ndarray, goal_upper: np.ndarray,
                 config: PlannerConfig | None = None) -> None:
        self.robot = robot
        self.config = config or PlannerConfig()
        self.goal_lower = np.asarray(goal_lower, float)
        self.goal_upper = np.asarray(goal_upper, float)
        for g in (self.goal_lower, self.goal_upper):
            if g.shape != (robot.n,):
                raise ParameterError(f"goal band has shape {g.shape}; expected ({robot.n},)")
        validate_goal_band(robot.q_min, robot.q_max, self.goal_lower, self.goal_upper,
                           robot.joint_names)

    def limits(self, t: np.ndarray, duration: float) -> tuple[np.ndarray, ...]:
        """``(L-, L+, Theta_set-, Theta_set+)`` at times ``t`` (T,), each (T, n) [rad]."""
        r, b = self.robot, self.config.bounds
        L = moving_limits(b, t, r.q_min, r.q_max, self.goal_lower, self.goal_upper, duration,
                          qd_max=r.qd_max, dt=self.config.dt)
        band = gesture_band(t, r.q_min, r.q_max, self.goal_lower, self.goal_upper,
                            b.tau(duration), b.rho)
        return L[0], L[1], band[0], band[1]

    def run(self, path: HandPath, q0: np.ndarray, duration: float | None = None,
            problem_log: list[StepProblem] | None = None, fast: bool = True) -> Trajectory:
        """Plan ``path`` from posture ``q0`` [rad] and return the record.

        duration: task time T_d [s] (default: the path's); the sigmoid's tau is T_d / N.
        problem_log: when a list is given, a copy of every step's QP is appended to it.
        fast: use the optimised loop (:meth:`_fast_loop`, ProxSuite only); ``False`` runs the
            plain reference loop (:meth:`_reference_loop`). Both give the same trajectory
            (``tests/test_fast_path.py``); other solvers always take the reference loop.
        """
        cfg, robot = self.config, self.robot
        T_d = path.duration if duration is None else float(duration)
        cfg.validate(T_d)
        q0 = np.array(q0, float)
        robot.check_posture(q0)
        if cfg.bounds.method == "mgddf-safe":  # (S0)-(S3) of bounds.safe_band, joints named
            validate_safe_margin(cfg.bounds, robot.q_min, robot.q_max, self.goal_lower,
                                 self.goal_upper, robot.qd_max, cfg.dt,
                                 names=robot.joint_names, q0=q0, duration=T_d)
        n, dt = robot.n, cfg.dt
        K = int(round(T_d / dt))
        t = np.arange(K + 1) * dt
        Llo, Lhi, Blo, Bhi = self.limits(t, T_d)
        pdes, vdes = path.sample(t)
        s = _RunState(
            K=K, n=n, dt=dt, Llo=Llo, Lhi=Lhi,
            pdes6=pdes.reshape(K + 1, 6), vdes6=vdes.reshape(K + 1, 6),
            Q=np.empty((K + 1, n)), QD=np.empty((K, n)),
            ZLO=np.empty((K, n)), ZHI=np.empty((K, n)), PACT=np.empty((K + 1, 6)),
            relaxed=np.zeros(K, bool), step_ns=np.empty(K, np.int64),
            scheme=make_scheme(cfg.scheme, robot, q0, cfg.rmp_lambda),
            solver=make_solver(cfg.solver, **solver_options(cfg)),
            J=np.empty((6, n)), b=np.empty(6), lo=np.empty(n), hi=np.empty(n),
            problem_log=problem_log)
        M0, c0 = s.scheme.objective(q0)
        s.prob = StepProblem(M0, c0, s.J, s.b, s.lo, s.hi)
        s.Q[0] = q0
        if fast and isinstance(s.solver, ProxSuiteSolver) and K > 1:
            logged = None if problem_log is None else len(problem_log)
            self._reference_loop(s, 0, 1)  # step 0 builds the QP (init + solve)
            if not self._fast_loop(s, 1, K):  # a non-finite solution: redo it the plain way
                if problem_log is not None:
                    del problem_log[logged:]
                return self.run(path, q0, duration, problem_log, fast=False)
        else:
            self._reference_loop(s, 0, K)
        Q, PACT = s.Q, s.PACT
        PACT[K] = robot.hand_positions(Q[K]).reshape(6)
        return Trajectory(
            t=t, q=Q, qd=s.QD, qd_lower=s.ZLO, qd_upper=s.ZHI,
            limit_lower=Llo, limit_upper=Lhi, band_lower=Blo, band_upper=Bhi,
            p_des=pdes, p_act=PACT.reshape(K + 1, 2, 3), relaxed=s.relaxed,
            step_us=s.step_ns / 1e3, q_min=robot.q_min.copy(), q_max=robot.q_max.copy(),
            qd_max=robot.qd_max.copy(), joint_names=list(robot.joint_names),
            meta={
                "robot": robot.model.name, "urdf": str(robot.urdf_path),
                "left_frame": robot.left_frame, "right_frame": robot.right_frame,
                "posture": {k: float(v) for k, v in robot.posture.items()},
                "package_dirs": list(robot.package_dirs),
                "duration": T_d, **cfg.to_dict(),
            },
        )

    def _reference_loop(self, s: _RunState, k0: int, k1: int) -> None:
        """The plain loop, steps ``k0 .. k1-1``: the definition the fast loop must reproduce."""
        cfg, robot = self.config, self.robot
        n, dt = s.n, s.dt
        Q, QD, PACT, J, b, lo, hi, prob = s.Q, s.QD, s.PACT, s.J, s.b, s.lo, s.hi, s.prob
        scheme, solver, problem_log = s.scheme, s.solver, s.problem_log
        qd_min, qd_max = -robot.qd_max, robot.qd_max
        no_eq = np.zeros((0, n))
        nu, gain = cfg.bounds.nu, cfg.gain
        clock = time.perf_counter_ns

        for k in range(k0, k1):
            t0 = clock()
            q = Q[k]
            robot.kinematics(q, PACT[k], J)
            np.subtract(s.pdes6[k], PACT[k], out=b)
            b *= gain
            b += s.vdes6[k]
            velocity_bounds(q, s.Llo[k], s.Lhi[k], qd_min, qd_max, nu, out=(lo, hi))
            prob.M, prob.c = scheme.objective(q)
            res = solver.solve(prob)
            if not res.converged or not np.isfinite(res.x).all():
                s.relaxed[k] = True
                res = solver.solve(self._relaxed(prob, no_eq, cfg.relax_weight))
            x = res.x if np.isfinite(res.x).all() else np.zeros(n)
            qd = QD[k]
            np.clip(x, lo, hi, out=qd)
            np.multiply(qd, dt, out=Q[k + 1])
            Q[k + 1] += q
            s.step_ns[k] = clock() - t0
            if problem_log is not None:
                problem_log.append(StepProblem(prob.M.copy(), prob.c.copy(), J.copy(), b.copy(),
                                               lo.copy(), hi.copy()))
            s.ZLO[k], s.ZHI[k] = lo, hi

    def _fast_loop(self, s: _RunState, k0: int, k1: int) -> bool:
        """Steps ``k0 .. k1-1`` (``k0 >= 1``): :meth:`_reference_loop` with fewer Python calls.

        The same step, computed with few numpy calls on preallocated rows:

        * the state of step k is one row ``[q | f(q)]`` (n + 6) of an array over the horizon;
          the hand positions are copied into it straight from Pinocchio's frame placements
          (cached views), the Jacobians' translation rows into fixed views of ``J``;
        * the raw bounds ``nu (L -+ q)`` of both sides and the tracking right-hand side
          ``pd_dot + K (p_d - f(q))`` are one affine map of that row, ``W = C_k + G [q | f]``:
          one ``matmul`` and one ``add`` with ``C_k = [nu L-, nu L+, pd_dot + K p_d]``
          precomputed over the horizon (the limits and the path depend on time only), then one
          clip of both sides into ``[qd_min, qd_max]`` (that is :func:`velocity_bounds`: its raw
          pair is ordered since ``L- <= L+``, and clipping is monotone). W's rows are the
          record of the box and the QP's ``b``, no copies;
        * the ProxSuite QP built at step 0 is updated in place (A, b, box; g only for RMP,
          H only for MKE; no preconditioner update), warm-started, and its ``x`` / ``info``
          read through views cached once;
        * the solution is clipped into the box with numpy's clip ufunc (``np.clip`` without its
          Python wrapper) and Euler-integrated in place into the next state row.

        Relaxed steps (status not solved) go through the solver's own path, as in the reference.
        The float results differ from the reference loop's by rounding only (``nu L - nu q``
        for ``nu (L - q)``, ``-K f + (pd_dot + K p_d)`` for ``K (p_d - f) + pd_dot``).
        Models whose coordinates are not the arm joints one to one use
        :meth:`DualArm.kinematics` and the scheme's own objective.

        Returns ``False`` if a converged step gave a non-finite solution (never seen: ProxQP's
        residual test fails on NaN/inf); the caller then reruns the reference loop.
        """
        cfg, robot = self.config, self.robot
        m_pin, d_pin = robot.model, robot.data
        n, dt, gain, nu, K = s.n, s.dt, cfg.gain, cfg.bounds.nu, s.K
        scheme, solver, problem_log, prob = s.scheme, s.solver, s.problem_log, s.prob
        J, relaxed, step_ns = s.J, s.relaxed, s.step_ns
        identity = robot._identity
        kinematics = robot.kinematics
        lid, rid = robot.left_frame_id, robot.right_frame_id
        LWA = pin.LOCAL_WORLD_ALIGNED
        cjj, ufp, gfj = pin.computeJointJacobians, pin.updateFramePlacements, pin.getFrameJacobian
        multiply, add, subtract, matmul, clip = (
            np.multiply, np.add, np.subtract, np.matmul, _clip)
        Jl, Jr = J[:3], J[3:]
        # state rows [q | f(q)] and W rows [zeta- | zeta+ | b] over the horizon
        S = np.empty((K + 1, n + 6))
        S[k0, :n] = s.Q[k0]
        W = np.empty((K, 2 * n + 6))
        W2 = W[:, :2 * n].reshape(K, 2, n)  # a view: the box rows [zeta-; zeta+] of each step
        assert np.shares_memory(W2, W)
        C = np.empty((K + 1, 2 * n + 6))
        np.multiply(s.Llo, nu, out=C[:, :n])
        np.multiply(s.Lhi, nu, out=C[:, n:2 * n])
        np.multiply(s.pdes6, gain, out=C[:, 2 * n:])
        C[:, 2 * n:] += s.vdes6
        G = np.zeros((2 * n + 6, n + 6))
        i = np.arange(n)
        G[i, i] = G[n + i, i] = -nu
        G[2 * n + np.arange(6), n + np.arange(6)] = -gain
        qd_max = robot.qd_max
        qd_min = -qd_max
        tl = d_pin.oMf[lid].translation  # views, refreshed by updateFramePlacements
        tr = d_pin.oMf[rid].translation
        # the QP of step 0, updated in place from here on
        qp = solver.qp_for(prob)
        upd, slv = qp.update, qp.solve
        results = qp.results
        x, info = results.x, results.info  # views, refreshed by each solve
        solved = ProxSuiteSolver.SOLVED
        no_eq = np.zeros((0, n))
        w = cfg.relax_weight
        mvn, rmp, mke = isinstance(scheme, MVN), isinstance(scheme, RMP), isinstance(scheme, MKE)
        generic = not (mvn or rmp or (mke and identity))
        if rmp:
            c, q0r, lam = scheme._c, scheme.q0, scheme.lam
        if mke and identity:
            H = np.empty((n, n))
            HT, lower = H.T, np.tril(np.ones((n, n), bool), -1)
            crba, copyto = pin.crba, np.copyto
        if generic and solver._diagonal.get((prob.n, prob.m), False):
            # a scheme unknown here whose M may stop being diagonal: the solver's own path
            # rebuilds a diagonal-Hessian QP then, so take the reference loop
            self._reference_loop(s, k0, k1)
            return True
        clock = time.perf_counter_ns
        QD = s.QD
        r = slice(k0, k1)

        for k, sk, q, pk, pl, pr, qn, wk, box, lo, hi, bk, ck, qd in zip(
                range(k0, k1), S[r], S[r, :n], S[r, n:], S[r, n:n + 3], S[r, n + 3:],
                S[k0 + 1:k1 + 1, :n], W[r], W2[r], W[r, :n], W[r, n:2 * n], W[r, 2 * n:],
                C[r], QD[r], strict=True):
            t0 = clock()
            if identity:  # DualArm.kinematics, inlined
                cjj(m_pin, d_pin, q)
                ufp(m_pin, d_pin)
                pl[...] = tl
                pr[...] = tr
                Jl[...] = gfj(m_pin, d_pin, lid, LWA)[:3]
                Jr[...] = gfj(m_pin, d_pin, rid, LWA)[:3]
            else:
                kinematics(q, pk, J)
            matmul(G, sk, out=wk)
            add(wk, ck, out=wk)
            clip(box, qd_min, qd_max, out=box)
            if mvn:
                upd(A=J, b=bk, l_box=lo, u_box=hi, update_preconditioner=False)
            elif rmp:
                subtract(q, q0r, out=c)
                multiply(c, lam, out=c)
                upd(g=c, A=J, b=bk, l_box=lo, u_box=hi, update_preconditioner=False)
            elif not generic:
                Mf = crba(m_pin, d_pin, q)
                H[...] = Mf
                copyto(H, HT, where=lower)  # = np.triu(Mf) + np.triu(Mf, 1).T
                prob.M = H
                upd(H=H, A=J, b=bk, l_box=lo, u_box=hi, update_preconditioner=False)
            else:  # any other scheme: H re-sent only when M is a new array, as the solver does
                M, cc = scheme.objective(q)
                upd(H=None if M is prob.M else M, g=cc, A=J, b=bk, l_box=lo, u_box=hi,
                    update_preconditioner=False)
                prob.M, prob.c = M, cc
            slv()
            if info.status is solved:
                clip(x, lo, hi, out=qd)
            else:
                relaxed[k] = True
                prob.b, prob.lb, prob.ub = bk, lo, hi
                res = solver.solve(self._relaxed(prob, no_eq, w))
                clip(res.x if np.isfinite(res.x).all() else np.zeros(n), lo, hi, out=qd)
            multiply(qd, dt, out=qn)
            add(qn, q, out=qn)
            step_ns[k] = clock() - t0
            if problem_log is not None:
                problem_log.append(StepProblem(prob.M.copy(), prob.c.copy(), J.copy(),
                                               bk.copy(), lo.copy(), hi.copy()))
        s.Q[k0 + 1:k1 + 1] = S[k0 + 1:k1 + 1, :n]
        s.PACT[r] = S[r, n:]
        s.ZLO[r], s.ZHI[r] = W[r, :n], W[r, n:2 * n]
        return bool(np.isfinite(QD[r]).all())

    @staticmethod
    def _relaxed(p: StepProblem, no_eq: np.ndarray, w: float) -> StepProblem:
        """Box-only QP ``min 1/2 x^T (M + w J^T J) x + (c - w J^T b)^T x`` s.t. the same box."""
        return StepProblem(p.M + w * (p.A.T @ p.A), p.c - w * (p.A.T @ p.b), no_eq,
                           np.zeros(0), p.lb, p.ub)
