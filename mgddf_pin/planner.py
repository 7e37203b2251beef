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
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from .bounds import BoundParams, moving_limits, validate_goal_band, velocity_bounds
from .exceptions import ParameterError
from .robot import DualArm
from .schemes import SCHEMES, make_scheme
from .solvers import StepProblem, make_solver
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
        if self.scheme not in SCHEMES:
            raise ParameterError(
                f"unknown scheme {self.scheme!r}; choose one of: {', '.join(SCHEMES)}")
        for name, value in (("gain", self.gain), ("rmp_lambda", self.rmp_lambda),
                            ("relax_weight", self.relax_weight)):
            if not math.isfinite(value) or value < 0:
                raise ParameterError(f"{name} = {value} must be a finite number >= 0")
        if self.relax_weight <= 0:
            raise ParameterError("relax_weight must be > 0")

    def to_dict(self) -> dict:
        d = asdict(self)
        d.update(d.pop("bounds"))
        return d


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
        gddf = BoundParams("gddf", b.rho, b.N, b.kappa, b.nu)
        band = moving_limits(gddf, t, r.q_min, r.q_max, self.goal_lower, self.goal_upper,
                             duration)
        return L[0], L[1], band[0], band[1]

    def run(self, path: HandPath, q0: np.ndarray, duration: float | None = None,
            problem_log: list[StepProblem] | None = None) -> Trajectory:
        """Plan ``path`` from posture ``q0`` [rad] and return the record.

        duration: task time T_d [s] (default: the path's); the sigmoid's tau is T_d / N.
        problem_log: when a list is given, a copy of every step's QP is appended to it.
        """
        cfg, robot = self.config, self.robot
        T_d = path.duration if duration is None else float(duration)
        cfg.validate(T_d)
        q0 = np.array(q0, float)
        robot.check_posture(q0)
        n, dt = robot.n, cfg.dt
        K = int(round(T_d / dt))
        t = np.arange(K + 1) * dt
        Llo, Lhi, Blo, Bhi = self.limits(t, T_d)
        pdes, vdes = path.sample(t)
        pdes6, vdes6 = pdes.reshape(K + 1, 6), vdes.reshape(K + 1, 6)

        Q = np.empty((K + 1, n))
        QD = np.empty((K, n))
        ZLO, ZHI = np.empty((K, n)), np.empty((K, n))
        PACT = np.empty((K + 1, 6))
        relaxed = np.zeros(K, bool)
        step_ns = np.empty(K, np.int64)

        scheme = make_scheme(cfg.scheme, robot, q0, cfg.rmp_lambda)
        solver = make_solver(cfg.solver)
        qd_min, qd_max = -robot.qd_max, robot.qd_max
        J = np.empty((6, n))
        b = np.empty(6)
        lo, hi = np.empty(n), np.empty(n)
        M0, c0 = scheme.objective(q0)
        prob = StepProblem(M0, c0, J, b, lo, hi)
        no_eq = np.zeros((0, n))
        nu, gain = cfg.bounds.nu, cfg.gain
        Q[0] = q0
        clock = time.perf_counter_ns

        for k in range(K):
            t0 = clock()
            q = Q[k]
            robot.kinematics(q, PACT[k], J)
            np.subtract(pdes6[k], PACT[k], out=b)
            b *= gain
            b += vdes6[k]
            velocity_bounds(q, Llo[k], Lhi[k], qd_min, qd_max, nu, out=(lo, hi))
            prob.M, prob.c = scheme.objective(q)
            res = solver.solve(prob)
            if not res.converged or not np.isfinite(res.x).all():
                relaxed[k] = True
                res = solver.solve(self._relaxed(prob, no_eq, cfg.relax_weight))
            x = res.x if np.isfinite(res.x).all() else np.zeros(n)
            qd = QD[k]
            np.clip(x, lo, hi, out=qd)
            np.multiply(qd, dt, out=Q[k + 1])
            Q[k + 1] += q
            step_ns[k] = clock() - t0
            if problem_log is not None:
                problem_log.append(StepProblem(prob.M.copy(), prob.c.copy(), J.copy(), b.copy(),
                                               lo.copy(), hi.copy()))
            ZLO[k], ZHI[k] = lo, hi

        PACT[K] = robot.hand_positions(Q[K]).reshape(6)
        return Trajectory(
            t=t, q=Q, qd=QD, qd_lower=ZLO, qd_upper=ZHI,
            limit_lower=Llo, limit_upper=Lhi, band_lower=Blo, band_upper=Bhi,
            p_des=pdes, p_act=PACT.reshape(K + 1, 2, 3), relaxed=relaxed,
            step_us=step_ns / 1e3, q_min=robot.q_min.copy(), q_max=robot.q_max.copy(),
            qd_max=robot.qd_max.copy(), joint_names=list(robot.joint_names),
            meta={
                "robot": robot.model.name, "urdf": str(robot.urdf_path),
                "left_frame": robot.left_frame, "right_frame": robot.right_frame,
                "duration": T_d, **cfg.to_dict(),
            },
        )

    @staticmethod
    def _relaxed(p: StepProblem, no_eq: np.ndarray, w: float) -> StepProblem:
        """Box-only QP ``min 1/2 x^T (M + w J^T J) x + (c - w J^T b)^T x`` s.t. the same box."""
        return StepProblem(p.M + w * (p.A.T @ p.A), p.c - w * (p.A.T @ p.b), no_eq,
                           np.zeros(0), p.lb, p.ub)
