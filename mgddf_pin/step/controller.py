"""The reactive control step: measured state in, joint velocities out.

One call of :meth:`Controller.step` at time ``t`` [s] with the measured posture ``q`` [rad] and
the hands' targets ``p_des`` [m], ``v_des`` [m/s] (each (2, 3), left hand first) solves::

    minimise    1/2 qd^T M qd + c^T qd            the scheme's cost (MVN, RMP, MKE)
    subject to  A qd = b                          the tasks' equality rows (the hands: eq. 32)
                lo <= qd <= hi                    the limits' boxes, intersected by priority
                C qd >= l                         the row limits' inequality rows (optional:
                                                  the collision dampers, config.collision)

and returns ``qd`` (n,) [rad/s] clipped into the box. It does not integrate: the caller does
(``q <- q + dt qd`` in :class:`~mgddf_pin.loops.planner.Planner`), or the robot does.

The QP is assembled from objects: *tasks* (``mgddf_pin.step.tasks``) write equality rows into
their slice of ``A, b``; *limits* (``mgddf_pin.step.limits``) write velocity boxes, projected onto
each other in priority order (velocity limits first, then the MGDDF moving-limit box of
eq. 34). Adding a task or a limit is a new object in the lists given to the constructor, not an
edit of the step. Every buffer is allocated once; the ProxSuite QP is updated in place and
warm-started.

When the equality rows cannot all be met inside the box (the QP is not solved), the step
*relaxes* them, lowest priority first: the task's rows become the penalty
``w/2 ||A_i qd - b_i||^2`` of a QP with the remaining rows; the box and the inequality rows
(collision dampers) stay hard, so an unreachable target degrades tracking, never a limit. When
no relaxed QP is solved either, the step returns its *safe stop* (``Controller._safe_stop``:
the braking command nearest rest inside every hard limit at once), counted as a *budget hit*.
A relaxed solve also leaves a Farkas certificate candidate (``kernels.relaxed_certificate``);
a later step whose hard QP it proves infeasible to DAQP's tolerance
(``kernels.farkas_infeasible``: a QP DAQP could not solve) relaxes without the hard solve
(``certified_steps``), so the same command.

**What every command obeys** (the step's contract; each part is proved where it is built):

* (C1) *Determinism.* The command is a function of the inputs ``(t, q, p_des, v_des)``, the
  controller's state (the previous command, the solvers' warm starts, the moving limits'
  stretch) and the configuration. No clock is read (unless ``PlannerConfig.watchdog`` is set,
  which is off by default and documented as making runs depend on the machine).
* (C2) *Bounded work.* Every solve is capped in iterations: the main solve by its solver's caps
  (ProxQP ``PROXQP_MAX_ITER`` x (``PROXQP_MAX_ITER_IN`` + 1) inner iterations, of
  :mod:`mgddf_pin.step.config`; DAQP ``DAQP_ITER_LIMIT``; LVI / RNN ``REFERENCE_MAX_ITER``);
  the verification's re-solves (``MAX_VERIFY`` per stage), the relaxed QPs (one per task
  priority) and the safe stop (two QPs) are DAQP's, each capped at ``DAQP_ITER_LIMIT``.
  ``info.work`` counts a step's iterations.
* (C3) *Hard limits.* The command always lies in the *hard box* H (the velocity limits, and
  either eq. (34)'s box on the URDF limits or, with ``accel_max``, the viable box's hard part:
  acceleration, velocity and URDF viability), so no URDF, velocity or acceleration limit is
  ever crossed (``bounds.velocity_bounds``, ``viability.ViableBox``). It lies in the step's
  box B (the moving limits as well) and meets every row limit's rows ``C qd >= l`` (to
  ``ROW_TOL``) and its ``verify`` -- unless ``info.limit_conflicts`` names the limits that
  gave way, in this order: first the moving limits (``"gesture"``), then the row limits (their
  names, e.g. ``"collision"``). Proof: ``Controller._safe_stop`` and ``Controller._accept``;
  ``tests/test_safe_stop.py`` tries to break it.

Where the objects are the default ones (hand positions; velocity limits then the moving-limit
box, or the acceleration limit; MVN, RMP or MKE; any row limits; ProxSuite or DAQP), the step
after its input checks runs *fused*:
Pinocchio's calls, then one compiled call on the same buffers with the same kernels
(:mod:`mgddf_pin.step.compiled.fused`); what that call does not cover (bad or far targets, a new
stretch of the moving limits, an unsolved QP) it hands back to the interpreted code here.
``config.compiled = False`` always runs the interpreted code (the same commands).

Bad input (NaN or inf, a wrong shape, ``t`` going backwards) raises
:class:`~mgddf_pin.exceptions.StepInputError` before anything is changed: the next valid call
works as if the bad one never happened. A measured ``q`` outside its band or a little outside a
URDF limit is not bad input: the box stays ordered and points back inside.
"""

from __future__ import annotations

import math
import numbers
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ..exceptions import ControllerUseError, ParameterError, SolverError, StepInputError
from ..maths.bounds import clip as _clip
from ..maths.bounds import validate_goal_band, validate_safe_margin, velocity_bounds
from ..maths.kernels import farkas_infeasible, penalised_cost, relaxed_certificate, rows_met
from ..model.robot import DualArm
from .compiled.fused import (
    CHECK,
    D_COLLISION,
    D_COMPLETE,
    D_OBSTACLES,
    FAR_TARGETS2,
    I_DAQP,
    I_RX,
    PREPARED,
    REDO,
    RELAX_CHECK,
    RELAXED,
    UPDATE_FAILED,
    FusedStep,
)
from .config import PlannerConfig, solver_options
from .limits import AccelerationLimit, BoxLimit, GestureLimit, RowLimit, VelocityLimit
from .limits.collision import CollisionLimit
from .limits.obstacles import Obstacle, ObstacleLimit
from .schemes import MKE, MVN, RMP, make_scheme
from .solvers import StepProblem, make_solver
from .tasks import EqualityTask, HandOrientationTask, HandPositionTask, RelativePoseTask

DAQP_ITER_LIMIT = 1000  # DAQP's iteration cap: the main solve (solver "daqp") and every repair,
#                         relaxed and safe-stop QP (a step's QPs take 1-40 iterations)
MAX_VERIFY = 2  # re-solves after a row limit's verify refused the command, per stage
ROW_TOL = 1e-7  # [m/s for the dampers] how far a command may be short of a row's lower bound
MAX_TIME = 1e9  # [s] the largest step time accepted (about 32 years since reset)
_NO_CONFLICT: tuple[str, ...] = ()
_NO_COPY = ("a Controller cannot be copied or pickled (it holds solver workspaces and compiled "
            "addresses of its own buffers); build another with Controller(robot, goal_lower, "
            "goal_upper, config, duration=...) and reset() it")

_clock = time.perf_counter_ns
_F64 = np.dtype(np.float64)  # the one float64 dtype object (a float64 array's .dtype is it)


@dataclass
class StepInfo:
    """What the last accepted step did (updated in place each step; copy what you keep).

    t: the step's time [s]. relaxed: True when an equality was relaxed; relaxed_tasks: the
    names of the relaxed tasks. budget_hit: no QP was solved within the caps (or the watchdog
    fired): the safe stop was returned. limit_conflicts: the hard limits that gave way this
    step (``"gesture"``: the moving limits; a row limit's name, e.g. ``"collision"``), empty
    when the command meets them all (the module docstring, C3). iterations: the solver's
    iterations of the final solve; work: the step's iterations over all its solves. box (2, n)
    [rad/s]: the box the command lies in (the hard box when the moving limits gave way), rows
    lo, hi (views; ``lo``, ``hi`` are its rows). The moving limits ``L(t)`` of the step:
    ``Controller.gesture.limits_now(out)``.
    """

    t: float = math.nan
    relaxed: bool = False
    relaxed_tasks: tuple[str, ...] = ()
    budget_hit: bool = False
    limit_conflicts: tuple[str, ...] = ()
    iterations: int = 0
    work: int = 0
    box: np.ndarray = field(default_factory=lambda: np.zeros((2, 0)))
    lo: np.ndarray = field(init=False)
    hi: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.lo, self.hi = self.box[0], self.box[1]


@dataclass
class StepCounters:
    """Counts since the last :meth:`Controller.reset`: steps, relaxed steps, budget hits (the
    safe stop returned), rejected calls, limit conflicts (steps where a hard limit gave way,
    C3), brakes (:meth:`Controller.brake` calls, among the steps)."""

    steps: int = 0
    relaxed_steps: int = 0
    budget_hits: int = 0
    rejected: int = 0
    limit_conflicts: int = 0
    brakes: int = 0


class Controller:
    """The MGDDF control step for ``robot`` and a goal band.

    goal_lower, goal_upper: goal ("gesture") band per arm joint (n,) [rad]; config: the
    parameters (:class:`~mgddf_pin.step.config.PlannerConfig`); duration: task time T_d [s], the
    sigmoid's midpoint is ``tau = T_d / N``. tasks, limits: extra task / limit objects, added
    after the default ones (hand positions; velocity limits then the moving-limit box), in
    priority order. ``config.relative`` / ``config.orientation`` other than ``"off"`` add the
    two-hand relative task (``self.relative``, priority 1) and the hands' orientation task
    (``self.orientation``, priority 2; ``set_target`` for moving targets), hard or soft
    (:mod:`mgddf_pin.step.tasks.relative`, :mod:`mgddf_pin.step.tasks.orientation`).
    row_limits: limits that write inequality rows ``C qd >= l`` (:class:`~.RowLimit`), after
    the collision limit that ``config.collision`` adds (``self.collision``,
    :class:`~.CollisionLimit`; None when off or the URDF has no collision geometry, which is a
    one-line warning). obstacles: the scene's :class:`~.Obstacle` objects; the controller keeps
    its own copies in ``self.obstacles`` (move them with ``ctrl.obstacles[i].set_pose(T,
    velocity)``) and, unless ``config.obstacle_avoidance`` is False, their rows
    (``self.obstacle_limit``, :class:`~.ObstacleLimit`, after the collision limit).

    Use::

        ctrl = Controller(robot, goal_lower, goal_upper, config, duration=T_d)
        ctrl.reset(q0)                                  # t = 0; q0 (n,) rad
        qd = ctrl.step(t, q, p_des, v_des)              # (n,) rad/s
        ctrl.info                                       # this step: relaxed, box lo/hi, ...
    """

    def __init__(self, robot: DualArm, goal_lower: np.ndarray, goal_upper: np.ndarray,
                 config: PlannerConfig | None = None, *, duration: float,
                 tasks: Sequence[EqualityTask] = (), limits: Sequence[BoxLimit] = (),
                 row_limits: Sequence[RowLimit] = (),
                 obstacles: Sequence[Obstacle] = ()) -> None:
        cfg = config or PlannerConfig()
        if not isinstance(duration, int | float) or isinstance(duration, bool):
            raise ParameterError(f"duration = {duration!r} must be a number of seconds > 0")
        duration = float(duration)
        cfg.validate(duration)
        n = robot.n
        gl, gu = np.asarray(goal_lower, float), np.asarray(goal_upper, float)
        for g in (gl, gu):
            if g.shape != (n,):
                raise ParameterError(f"goal band has shape {g.shape}; expected ({n},)")
        validate_goal_band(robot.q_min, robot.q_max, gl, gu, robot.joint_names)
        if cfg.bounds.method == "mgddf-safe":
            validate_safe_margin(cfg.bounds, robot.q_min, robot.q_max, gl, gu, robot.qd_max,
                                 cfg.dt, names=robot.joint_names)
        self.robot, self.config, self.duration = robot, cfg, duration
        self.goal_lower, self.goal_upper = gl, gu
        self.n = n
        self.position = HandPositionTask(robot, cfg.gain)
        self.gesture = GestureLimit(robot.q_min, robot.q_max, gl, gu, cfg.bounds, duration,
                                    cfg.dt)
        # the hands' orientations and relative pose (config ``orientation`` / ``relative``),
        # written after the positions, whose kinematics call they read
        self.orientation = (None if cfg.orientation == "off" else HandOrientationTask(
            robot, cfg.gain, cfg.orientation, cfg.orientation_weight))
        self.relative = (None if cfg.relative == "off" else RelativePoseTask(
            robot, cfg.gain, cfg.relative, cfg.relative_weight))
        extra = [task for task in (self.relative, self.orientation) if task is not None]
        self.tasks: list[EqualityTask] = [self.position, *extra, *tasks]
        a_max = cfg.accel_limits(robot.joint_names)
        if a_max is None:
            self.acceleration = None
            self.limits: list[BoxLimit] = [VelocityLimit(robot.qd_max), self.gesture, *limits]
        else:  # its box holds the velocity limits and the moving limits (limits.acceleration)
            self.acceleration = AccelerationLimit(
                self.gesture, robot.q_min, robot.q_max, robot.qd_max, a_max, cfg.dt,
                cfg.bounds.nu, robot.joint_names)
            self.limits = [self.acceleration, *limits]
        self.collision = None
        if cfg.collision:
            from .limits.collision import CollisionLimit, CollisionModel, _warn

            cmodel = CollisionModel(robot, cfg.collision_ignore)
            if cmodel.empty:
                _warn(f"collision: {robot.urdf_path.name} has no collision geometry between the "
                      f"arms and the body; running without collision avoidance")
            else:
                self.collision = CollisionLimit(cmodel, cfg.security_distance,
                                                cfg.influence_distance, cfg.collision_gain,
                                                cfg.dt, a_max=a_max)
        # the scene (limits.obstacles): the controller's own copies, moved by the run's
        # loop (ctrl.obstacles[i].set_pose) or by their motions; rows unless turned off
        self.scene = self.obstacle_limit = None
        self.obstacles: list[Obstacle] = []
        if obstacles:
            from .limits.obstacles import ObstacleLimit, ObstacleScene

            self.scene = ObstacleScene(robot, obstacles,
                                       None if self.collision is None else self.collision.model)
            self.obstacles = self.scene.obstacles
            if cfg.obstacle_avoidance and not self.scene.empty:
                self.obstacle_limit = ObstacleLimit(
                    self.scene, cfg.security_distance, cfg.influence_distance,
                    cfg.collision_gain, cfg.dt, a_max=a_max)
        self.row_limits: list[RowLimit] = [
            lim for lim in (self.collision, self.obstacle_limit, *row_limits)
            if lim is not None]
        if self.row_limits and cfg.solver in ("lvi", "rnn"):
            raise SolverError(f"solver {cfg.solver!r} takes no inequality rows (collision "
                              f"avoidance); use --solver proxsuite or daqp")
        options = solver_options(cfg)
        if cfg.solver == "daqp":
            options.setdefault("iter_limit", DAQP_ITER_LIMIT)
        self.solver = make_solver(cfg.solver, **options)
        # The QPs after the main solve are DAQP's, whatever the main solver: an exact active
        # set, deterministic, capped at DAQP_ITER_LIMIT iterations (C2). The relaxed QPs
        # (Hessian M + 1e6 J^T J, rescaled, dense) take DAQP 1-2 iterations: 49 us median on
        # hands_cross.toml against ProxQP's 88 us; ProxQP's own cap there (100 outer x 1500
        # inner iterations) could cost 0.1 s. The repair re-solves (after a row limit's verify
        # tightened its rows) and the safe stop (min ||qd||^2 in the box and the rows) too.
        self._relax_solver = make_solver("daqp", iter_limit=DAQP_ITER_LIMIT)
        self._repair_solver = make_solver("daqp", iter_limit=DAQP_ITER_LIMIT)
        self._stop_solver = make_solver("daqp", iter_limit=DAQP_ITER_LIMIT)
        # the QP's buffers
        # hard tasks own rows of A qd = b; soft tasks (``soft = True``, ``weight``) own rows of
        # the cost sum_i weight_i / 2 ||A_i qd - b_i||^2, added to the scheme's (M, c)
        self._hard = [task for task in self.tasks if not getattr(task, "soft", False)]
        self._soft = [task for task in self.tasks if getattr(task, "soft", False)]
        m = sum(task.rows for task in self._hard)
        ms = sum(task.rows for task in self._soft)
        self.H, self.g = np.zeros((n, n)), np.zeros(n)
        # the rows [A; C] and the bounds [[lo | b | l], [hi | b | u]] each in one array, the
        # layout DAQP takes (its bind then sends them without copies; StepProblem.rows/bounds)
        m_in = sum(lim.rows for lim in self.row_limits)
        self._rows = np.zeros((m + m_in, n))
        self._bounds = np.zeros((2, n + m + m_in))
        self.A, self.b = self._rows[:m], self._bounds[1, n:n + m]
        self._slices: list[slice] = []
        row = 0
        for task in self._hard:
            sl = slice(row, row + task.rows)
            task.bind(self.A[sl], self.b[sl])
            self._slices.append(sl)
            row += task.rows
        self._As, self._bs = np.zeros((ms, n)), np.zeros(ms)
        self._ws = np.zeros((ms, 1))
        self._WA = np.zeros((ms, n))
        row = 0
        for task in self._soft:
            sl = slice(row, row + task.rows)
            task.bind(self._As[sl], self._bs[sl])
            self._ws[sl] = float(task.weight)
            row += task.rows
        self._M, self._c = (np.zeros((n, n)), np.zeros(n)) if ms else (self.H, self.g)
        # the row limits' inequality rows C qd >= l (u = +1e30: no upper bound)
        self.C, self.l, self.u = self._rows[m:], self._bounds[0, n + m:], self._bounds[1, n + m:]
        self.l[...], self.u[...] = -1e30, 1e30
        rows_views, row = [], 0
        for lim in self.row_limits:
            rows_views.append((lim, self.C[row:row + lim.rows], self.l[row:row + lim.rows]))
            row += lim.rows
        self._row_writes = tuple(rows_views)
        self._box = self._bounds[:, :n]     # the intersected box, rows lo / hi [rad/s]
        self._raw = np.zeros((2, n))        # one limit's raw box
        self._full = np.zeros((2, 2, n))    # the box so far, each row repeated (for the clip)
        self._qd = np.zeros(n)
        self._p2 = self.position.p_des.reshape(2, 3)
        self._v2 = self.position.v_des.reshape(2, 3)
        self._lo, self._hi = self._box[0], self._box[1]
        self._full_lo_hi = (self._full[0], self._full[1])
        self._problem = StepProblem(self.H, self.g, self.A, self.b, self._box[0], self._box[1],
                                    *((self.C, self.l, self.u) if m_in else ()),
                                    rows=self._rows, bounds=self._bounds)
        # the safe stop (_safe_stop): min 1/2 ||qd||^2 in a box and the rows, the hard box H
        self._hbox = np.zeros((2, n))
        self._zero = np.zeros(n)
        eye, none_rows, none_b = np.eye(n), np.zeros((0, n)), np.zeros(0)
        self._stop_in = {
            "box": StepProblem(eye, self._zero, none_rows, none_b, self._box[0], self._box[1],
                               self.C, self.l, self.u),
            "hard": StepProblem(eye, self._zero, none_rows, none_b, self._hbox[0],
                                self._hbox[1], self.C, self.l, self.u)} if m_in else {}
        # the relaxed QPs (_relax): (the relax solver they were built for, one per level)
        self._relaxed: tuple[object, list[_RelaxedQP]] | None = None
        # the Farkas candidate (y, mu) of the last relaxed solve (kernels.relaxed_certificate)
        # and [held, steps it proved infeasible]: a hard QP it proves infeasible (to DAQP's
        # primal_tol) is relaxed without its solve (_solve_with, and the fused kernel's)
        self._cert = np.zeros(2, np.int64)
        self._cert_y, self._cert_mu = np.zeros(m), np.zeros(m_in)
        self._cert_tol = (self.solver.primal_tol if getattr(self.solver, "name", "") == "daqp"
                          else None)
        self._skipped_new = [False, False]  # H, g changed on skipped solves: the next's update
        # the row limits that check a candidate command (RowLimit.verify), with their rows
        self._verifiers = tuple((lim.verify, C_rows, l_rows) for lim, C_rows, l_rows
                                in self._row_writes if getattr(lim, "verify", None) is not None)
        self._row_names = tuple(lim.name for lim in self.row_limits)
        self.info = StepInfo(box=self._box)
        self.counters = StepCounters()
        self.problem_log: list[StepProblem] | None = None
        self._slot = robot.step_slot  # (StepSlot: pop takes it, append gives it back)
        self._out_checked: np.ndarray | None = None  # the last out buffer that passed the check
        self._watchdog = cfg.watchdog
        self._t_prev = math.inf  # no step before reset
        self._scheme = None
        self._scheme_constant = False
        self._fast = None  # the solver's bound in-place solve, after the first step
        self._fused_step: FusedStep | None = None  # compiled.fused, after the first step
        self._fused = self._fused_x = None  # its call, its solver's x
        self._express = None  # the fused call for step's express path (no watchdog)
        self._express_commits: tuple = ()  # the limits it commits after a solved call
        self._diagonal = False
        self._qshape = (n,)
        self._targets = self.position._y[:12]  # [p_des | v_des] of the step
        self._targets_dot = self._targets.dot
        self._writes = tuple(task.write for task in self.tasks)  # bound once: the step's loop
        # what a fused step leaves to Python before the solve: the tasks after the hands'
        # positions (orientation, relative, user tasks), the row limits, the soft costs
        self._writes_after = self._writes[1:]
        self._fused_post = bool(self._writes_after or self._row_writes or self._soft)
        self._kernel_rows = False  # the fused kernel writes the row limits' rows (_fuse)
        self._flagged = False  # the last step was relaxed or a budget hit (info to clear)
        self._set_limits(self.limits)

    def _set_limits(self, limits: Sequence[BoxLimit]) -> None:
        """Use ``limits`` (box limits, in priority order) and cache what the step reads of
        them: the first box when it is constant (each row repeated, for the projection clip),
        the later limits, the ones with a ``commit``."""
        self.limits = list(limits)
        self._fused_step = self._fused = self._fused_x = self._express = None  # old limits
        first = self.limits[0]
        self._first_lo_hi: tuple = (None, None)
        if getattr(first, "constant", False):
            b0 = np.zeros((2, self.n))
            first.box(0.0, np.zeros(self.n), b0)
            self._first_lo_hi = (np.stack([b0[0], b0[0]]), np.stack([b0[1], b0[1]]))
        self._later_limits = tuple(self.limits[1:])
        self._last_limit = self.limits[-1]
        self._stateful_limits = tuple(lim for lim in (*self.limits, *self.row_limits)
                                      if not getattr(lim, "stateless", False))
        # (a fused step that solved with the row limits' rows committed them in its kernel)
        self._stateful_boxes = tuple(lim for lim in self._stateful_limits
                                     if lim not in self.row_limits)

    # ------------------------------------------------------------------ run set-up
    def reset(self, q0: np.ndarray, qd0: np.ndarray | None = None) -> None:
        """Start a run at t = 0 from posture ``q0`` (n,) [rad] and velocity ``qd0`` [rad/s]."""
        n = self.n
        q0 = self._vector(q0, "q0", n)
        qd0 = np.zeros(n) if qd0 is None else self._vector(qd0, "qd0", n)
        self.robot.check_posture(q0)
        cfg = self.config
        self._scheme = make_scheme(cfg.scheme, self.robot, q0, cfg.rmp_lambda,
                                   cfg.torso_weight)
        self._scheme_constant = bool(getattr(self._scheme, "constant", False))
        for task in self.tasks:
            task.reset(q0)
        # the row limits' rows as at construction: each limit's reset takes all its rows as
        # free, so a row the last run left written would bind the next run's QPs unseen
        self.C[...] = 0.0
        self.l[...] = -1e30
        for lim in (*self.limits, *self.row_limits):
            lim.reset(q0, qd0)
        for solver in (self.solver, self._relax_solver, self._repair_solver, self._stop_solver):
            solver.reset()
        self._fast = None
        self._fused_step = self._fused = self._fused_x = self._express = None
        self._relaxed = None  # (their DAQP workspaces' warm starts: the last run's)
        self._cert[:] = 0
        self._skipped_new[:] = [False, False]
        self._t_prev = 0.0
        self.counters = StepCounters()
        self.info.t, self.info.relaxed, self.info.relaxed_tasks = math.nan, False, ()
        self.info.budget_hit, self.info.iterations = False, 0
        self.info.limit_conflicts, self.info.work = (), 0
        self._flagged = False

    # ------------------------------------------------------------------ the step
    def step(self, t: float, q: np.ndarray, p_des: np.ndarray, v_des: np.ndarray,
             out: np.ndarray | None = None) -> np.ndarray:
        """The command ``qd`` (n,) [rad/s] for time ``t`` [s], measured ``q`` (n,) [rad] and
        the hands' targets ``p_des`` [m], ``v_des`` [m/s] (each (2, 3), left hand first).

        Written into ``out`` (a writeable float64 (n,) array) when given (and returned), else
        a new array. Raises :class:`.StepInputError` (controller unchanged) on bad input, and
        :class:`.ControllerUseError` when another thread is stepping a controller on the same
        robot at the same time. The command obeys the module docstring's contract (C1)-(C3).

        *The express path.* With a fused step (its kernel solves with DAQP; with ProxSuite it
        stops at PREPARED) and no watchdog, a float ``t`` in order is handed straight to the
        fused call: its kernel checks the shapes of ``q``, the targets and ``out`` (numba's
        signature their dtype, dimensions and ``out``'s writeability) and their finiteness
        before it reads or writes anything. A solved step (code >= 0) is then committed here
        exactly as ``_checked_step`` commits one; every other outcome -- an input the call
        refused (REDO, or a type numba or Pinocchio does not take: nothing written), or a
        kernel that stopped (PREPARED, CHECK, NOT_SOLVED, UPDATE_FAILED) -- continues in
        ``_checked_step`` from that code, which names the problem of a bad input before
        anything is changed. Only the order of the checks differs, never a command
        (``tests/test_fused.py``).
        """
        slot = self._slot
        try:
            slot.pop()
        except IndexError:
            raise ControllerUseError(
                "another thread is stepping a controller on this robot (DualArm) right now: "
                "a controller and its robot's Pinocchio data serve one thread at a time; give "
                "each thread its own DualArm and Controller") from None
        try:
            express = self._express
            code = None
            if (express is not None and type(t) is float and t >= self._t_prev
                    and t <= MAX_TIME and self.problem_log is None):
                qd = self._qd if out is None else out
                try:
                    code = express(t, q, p_des, v_des, qd)
                except Exception:  # noqa: BLE001 - a type the call refuses: the checked path's
                    code = None    # error (nothing was written)
                # solved, or relaxed, and accepted: committed as _checked_step does
                if code is not None and (code >= 0 or code == RELAXED):
                    for lim in self._express_commits:
                        lim.commit(qd)
                    self._t_prev = t
                    info = self.info
                    info.t = t
                    self.counters.steps += 1
                    if code >= 0:
                        info.iterations = info.work = code
                        if self._flagged:
                            self._count(_NO_CONFLICT, False, _NO_CONFLICT)
                    else:  # (the hard QP's iterations, then the relaxed QPs')
                        fs = self._fused_step
                        info.iterations = fs.iterations()
                        info.work = info.iterations + int(fs.relax_stats[1])
                        self._count(self._relaxed[1][0].names, False, _NO_CONFLICT)
                    return qd if out is not None else qd.copy()
            return self._checked_step(t, q, p_des, v_des, out, code)
        finally:
            slot.append(True)

    def _checked_step(self, t: float, q: np.ndarray, p_des: np.ndarray, v_des: np.ndarray,
                      out: np.ndarray | None, code: int | None) -> np.ndarray:
        """:meth:`step` once it holds the robot's step slot: the inputs checked, then the
        fused call (unless the express path made it: its ``code``), the interpreted step, the
        acceptance, relaxation, safe stop and commit."""
        watchdog = self._watchdog
        t0 = 0 if watchdog is None else _clock()
        # ---- inputs, checked before anything changes
        t, q = self._time_and_posture(t, q)
        if type(p_des) is not np.ndarray or p_des.shape != (2, 3) or p_des.dtype is not _F64:
            p_des = self._target(p_des, "p_des")
        if type(v_des) is not np.ndarray or v_des.shape != (2, 3) or v_des.dtype is not _F64:
            v_des = self._target(v_des, "v_des")
        if out is None:
            qd = self._qd
        else:  # writeable: checked once per buffer object (its flags are ~0.1 us)
            if (out is not self._out_checked or out.shape != self._qshape
                    or out.dtype is not _F64):
                if (not isinstance(out, np.ndarray) or out.shape != self._qshape
                        or out.dtype is not _F64 or not out.flags.writeable):
                    self._reject_out(out)
                self._out_checked = out
            qd = out
        lo, hi = self._lo, self._hi
        # ---- the fused step (compiled.fused): what follows up to the solve, in one call;
        # REDO (bad or far targets, a new stretch of the moving limits) runs it here instead
        if code is None:
            fused = self._fused  # (it checks q and the targets before it writes anything)
            code = REDO if fused is None else fused(t, q, p_des, v_des, qd)
        committed = False
        first = None  # the relaxation's first solve, when the kernel made it
        if code >= 0:  # solved by DAQP, clipped into qd, its rows met and verified (and
            # the row limits' commit done: the command is final)
            x, solved, iterations, checked = qd, True, code, True
            committed = self._kernel_rows
        elif code == PREPARED:  # the hands' rows, the box (and cost) written
            if self._fused_post:  # other tasks, row limits, soft costs; then the solve
                x, solved, iterations, checked = self._after_kernel(t, q)
            else:  # ProxSuite's in-place solve
                x, solved, iterations, checked = self._solve_with(*self._fused_new)
        elif code == CHECK:  # solved by DAQP; its rows or a verify are _accept's to judge
            x, solved, checked = self._fused_x, True, True
            iterations = self._fused_step.iterations()
        elif code <= RELAXED:  # DAQP did not solve it; the kernel made _relax's first solve
            x, solved, checked = qd, code == RELAXED, True
            iterations = self._fused_step.iterations()
            fs = self._fused_step
            stats = fs.relax_stats  # (its attempt, its solves' iterations)
            first = (fs.relaxed_x, code == RELAX_CHECK or code == RELAXED, int(stats[1]),
                     int(stats[0]))
            committed = solved  # (accepted: the kernel committed the rows, as on code >= 0)
        elif code != REDO:  # DAQP did not solve it: relaxation, as below
            x, solved, checked = self._fused_x, False, False
            iterations = 0 if code == UPDATE_FAILED else self._fused_step.iterations()
        else:
            x, solved, iterations, checked = self._assemble_and_solve(t, q, p_des, v_des)
        work = iterations
        relaxed: tuple[str, ...] = ()
        conflicts = _NO_CONFLICT
        budget_hit = False
        if first is not None:  # the kernel relaxed: accepted (its command in qd), or _relax
            work += first[2]    # goes on below from its first solve (the same bits)
            if solved:
                relaxed = self._relaxed[1][0].names
        elif solved and x is not qd:  # clipped into the box, finite, meets the rows: accepted
            if (code == PREPARED and self._kernel_rows
                    and self._fused_step.done[D_COMPLETE]):  # (ProxSuite's solve)
                committed = self._accept_kernel_rows(q, x, lo, hi, qd)
            if not committed:
                solved = self._accept(q, x, lo, hi, qd, checked)
            if not solved and self._verifiers:  # a row limit tightened its rows: repair
                x, solved, more = self._repair(q, lo, hi, qd)
                work += more
        if not solved:
            if watchdog is None or (_clock() - t0) * 1e-9 < watchdog:
                solved, more, relaxed = self._relax(q, lo, hi, qd, first)
                work += more
            if not solved:  # the braking command inside every hard limit (C3)
                budget_hit = True
                conflicts, more = self._safe_stop(q, qd)
                work += more
        # ---- commit
        for lim in (self._stateful_boxes if committed else self._stateful_limits):
            lim.commit(qd)
        self._t_prev = t
        info = self.info
        info.t, info.iterations, info.work = t, iterations, work
        self.counters.steps += 1
        if relaxed or budget_hit or self._flagged:
            self._count(relaxed, budget_hit, conflicts)
        if self.problem_log is not None:
            rows = (self.C.copy(), self.l.copy(), self.u.copy()) if self.C.shape[0] else ()
            self.problem_log.append(StepProblem(self.H.copy(), self.g.copy(), self.A.copy(),
                                                self.b.copy(), lo.copy(), hi.copy(), *rows))
        return qd if out is not None else qd.copy()

    def brake(self, t: float, q: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """The safe stop at time ``t`` [s] and measured posture ``q`` (n,) [rad]: the braking
        command (n,) [rad/s] nearest rest inside every hard limit at once, the command a step
        returns when its QPs are not solved (``_safe_stop``), without tracking anything.

        For a loop that must command something but has no valid input this period (a stale,
        missing or out-of-order measurement: use the last good ``q``): with an acceleration
        limit the joints brake as hard as it allows, without one they stop. Checked and
        committed like a step (``t`` non-decreasing; the acceleration limit sees the command);
        counted in ``counters.steps`` and ``counters.brakes``; ``info.limit_conflicts`` as for
        a step.
        """
        slot = self._slot
        try:
            slot.pop()
        except IndexError:
            raise ControllerUseError(
                "another thread is stepping a controller on this robot (DualArm) right now; "
                "give each thread its own DualArm and Controller") from None
        try:
            t, q = self._time_and_posture(t, q)
            if not math.isfinite(q.dot(q)):
                self._check_finite(q)
            if out is not None and (not isinstance(out, np.ndarray) or out.shape != self._qshape
                                    or out.dtype is not _F64 or not out.flags.writeable):
                self._reject_out(out)
            qd = self._qd if out is None else out
            hold = self.robot.hand_positions(q)  # targets for the rows (not tracked)
            self._rows_and_box(t, q, hold, np.zeros((2, 3)))
            conflicts, work = self._safe_stop(q, qd)
            for lim in self._stateful_limits:
                lim.commit(qd)
            self._t_prev = t
            info = self.info
            info.t, info.iterations, info.work = t, 0, work
            self.counters.steps += 1
            self.counters.brakes += 1
            self._count((), False, conflicts)
            self._flagged = True  # the next step clears the info
            return qd if out is not None else qd.copy()
        finally:
            slot.append(True)

    def _accept(self, q: np.ndarray, x: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                qd: np.ndarray, checked: bool = False) -> bool:
        """Clip the solver's ``x`` into the box ``[lo, hi]`` (into ``qd``) and accept it when it
        is finite, meets every row ``C qd >= l - ROW_TOL`` and every row limit's ``verify``.

        A refusing ``verify`` has tightened its rows (``RowLimit.verify``), so a re-solve may
        succeed; every verifier is asked, so that each writes its rows in the same round.
        ``checked``: ``x`` is a solved result known to be finite (no NaN test needed)."""
        _clip(x, lo, hi, qd)
        if not checked and not math.isfinite(qd.dot(qd)):  # NaN from a solver: not accepted
            return False
        if self._row_writes:
            if not rows_met(self.C, self.l, qd, ROW_TOL):
                return False
            ok = True
            for verify, C_rows, l_rows in self._verifiers:
                if not verify(q, qd, C_rows, l_rows):
                    ok = False
            return ok
        return True

    def _accept_kernel_rows(self, q: np.ndarray, x: np.ndarray, lo: np.ndarray,
                            hi: np.ndarray, qd: np.ndarray) -> bool:
        """:meth:`_accept`'s tests in one compiled call (``fused.accept_rows``) on a step whose
        rows the fused kernel wrote: True when they pass (the row limits then committed);
        False leaves the decision to :meth:`_accept`."""
        fs = self._fused_step  # (the clip, the finiteness test and the tests: one call)
        return fs.accept(q, x, lo, hi, qd, fs.ip, fs.fp) == 1

    def _repair(self, q: np.ndarray, lo: np.ndarray, hi: np.ndarray, qd: np.ndarray
                ) -> tuple[np.ndarray, bool, int]:
        """Re-solve the step's QP (its tasks' rows kept) after a row limit's ``verify``
        tightened its rows, up to ``MAX_VERIFY`` times, by DAQP (exact, capped);
        ``(x, accepted, iterations)``."""
        work = 0
        p = self._problem  # a fresh Hessian object: DAQP re-reads it (MKE's and soft H change)
        problem = StepProblem(self.H.copy(), p.c, p.A, p.b, p.lb, p.ub, p.C, p.l, p.u)
        for _ in range(MAX_VERIFY):
            res = self._repair_solver.solve(problem)
            work += res.iterations
            if not res.converged:
                return res.x, False, work
            if self._accept(q, res.x, lo, hi, qd):
                return res.x, True, work
        return qd, False, work

    def _assemble_and_solve(self, t: float, q: np.ndarray, p_des: np.ndarray,
                            v_des: np.ndarray) -> tuple[np.ndarray, bool, int, bool]:
        """The interpreted step up to the solve: the targets' check, the tasks' rows, the row
        limits, the box, the scheme, the solve; ``(x, solved, iterations, checked)``
        (``checked``: a solved ``x`` that needs no finiteness check)."""
        self._rows_and_box(t, q, p_des, v_des)
        fast = self._fast
        if self._soft:
            self._soft_cost(q, fast is None)
            H_new = g_new = True
        elif fast is not None and self._scheme_constant:  # MVN: M and c written once
            H_new = g_new = False
        else:
            H_new, g_new = self._scheme.write(q, self.H, self.g, fast is None)
        return self._solve_with(H_new, g_new)

    def _rows_and_box(self, t: float, q: np.ndarray, p_des: np.ndarray,
                      v_des: np.ndarray) -> None:
        """The interpreted step's targets' check, the tasks' rows, the row limits' rows and the
        box (the limits' boxes intersected in priority order)."""
        self._p2[...] = p_des
        self._v2[...] = v_des
        yy = self._targets_dot(self._targets)  # ndarray.dot: half of ``@``'s call cost
        if not (math.isfinite(q.dot(q)) and math.isfinite(yy)):
            self._check_finite(q)
        # ---- the QP's rows
        for write in self._writes:
            write(t, q)
        if not yy < FAR_TARGETS2:  # targets beyond 1000 km (or overflowing): a scaled QP
            self._shorten()
        self._write_row_limits(t, q)  # after the tasks: the kinematics are at q
        box, raw = self._box, self._raw
        full_lo, full_hi = self._first_lo_hi  # the first box, each row repeated (for the clip)
        if full_lo is None:
            full, (full_lo, full_hi) = self._full, self._full_lo_hi
            self.limits[0].box(t, q, box)
            full[0, :], full[1, :] = box[0], box[1]
        last = self._last_limit
        for lim in self._later_limits:
            lim.box(t, q, raw)
            # projected onto the boxes before it; clipped in place and then copied, because
            # the box is a strided view of the bounds (DAQP's layout) and the ufunc is 2.5x
            # slower into it than into the contiguous raw (700 -> 290 + 100 ns)
            _clip(raw, full_lo, full_hi, raw)
            box[...] = raw
            if lim is not last:
                full, (full_lo, full_hi) = self._full, self._full_lo_hi
                full[0, :], full[1, :] = box[0], box[1]
        if self._fused_step is not None:  # the moving limits may have a new stretch
            self._fused_step.sync()

    def _write_row_limits(self, t: float, q: np.ndarray) -> None:
        """The row limits' rows ``C qd >= l`` at ``q`` (after the tasks: the kinematics are
        at ``q``)."""
        for lim, C_rows, l_rows in self._row_writes:
            lim.write(t, q, C_rows, l_rows)

    def _soft_cost(self, q: np.ndarray, first: bool) -> None:
        """The scheme's ``(M, c)`` plus the soft tasks' rows into ``H``, ``g``."""
        self._scheme.write(q, self._M, self._c, first)
        self._add_soft_costs()

    def _solve_with(self, H_new: bool, g_new: bool) -> tuple[np.ndarray, bool, int, bool]:
        """The step's solve (``H_new``, ``g_new``: H, g changed since the last); ``(x, solved,
        iterations, checked)``: the bound in-place solve, or the solver's own path (the first
        step, a diagonal Hessian that changed)."""
        fast = self._fast
        if fast is not None and not (H_new and self._diagonal):
            if self._cert[0] and self._proved_infeasible():  # no solve: _relax follows
                skipped = self._skipped_new
                skipped[0], skipped[1] = skipped[0] or H_new, skipped[1] or g_new
                return self._lo, False, 0, False
            skipped = self._skipped_new
            if skipped[0] or skipped[1]:  # what changed on the skipped steps, re-formed too
                H_new, g_new = H_new or skipped[0], g_new or skipped[1]
                skipped[0] = skipped[1] = False
            x, solved, iterations = fast(H_new, g_new)
            if solved:
                self._cert[0] = 0  # (feasible again: no candidate to test until a relaxation)
            return x, solved, iterations, solved  # no success on NaN: a solved x is finite
        x, solved, iterations = self._solve()
        return x, solved, iterations, False

    def _proved_infeasible(self) -> bool:
        """Whether the last relaxed solve's Farkas candidate proves this step's hard QP
        infeasible (``kernels.farkas_infeasible``, to the DAQP solver's ``primal_tol``: its
        solve could not succeed); counted in ``certified_steps``."""
        if self._cert_tol is None or not farkas_infeasible(
                self.A, self.b, self.C, self.l, self._lo, self._hi, self._cert_y,
                self._cert_mu, self._cert_tol):
            return False
        self._cert[1] += 1
        return True

    def _certify(self, qp: _RelaxedQP, x: np.ndarray) -> None:
        """Keep the relaxed solve ``x``'s Farkas candidate for the next steps' hard QPs
        (``kernels.relaxed_certificate``): where the level relaxes every hard task (its
        penalty covers all of ``A qd = b``) and DAQP solved it in its bound workspace (its
        multipliers); the fused kernel makes the same from its relaxed solve."""
        if self._cert_tol is None or len(qp.kept):
            return
        bound = getattr(qp.solver, "bound_workspace", None)
        ws = None if bound is None else bound(qp.problem)
        if ws is None or ws.x is not x:
            return
        n = self.n
        relaxed_certificate(self.A, self.b, x, ws.lam[n:n + self.C.shape[0]], qp.w * qp.scale,
                            self._cert_y, self._cert_mu)
        self._cert[0] = 1

    @property
    def certified_steps(self) -> int:
        """Steps since :meth:`reset` whose hard QP a Farkas certificate from the last relaxed
        solve proved infeasible, so that they relaxed without the hard solve (DAQP, the
        hands' task relaxed as one level)."""
        return int(self._cert[1])

    def _after_kernel(self, t: float, q: np.ndarray) -> tuple[np.ndarray, bool, int, bool]:
        """The interpreted step's work after the fused kernel (PREPARED: the hands' rows and
        the box are written): the other tasks' rows, the row limits' rows, the soft costs, the
        solve; ``(x, solved, iterations, checked)`` as :meth:`_assemble_and_solve`."""
        for write in self._writes_after:  # after the hands' positions, as interpreted
            write(t, q)
        if self._kernel_rows:  # the kernel did part of the row limits' work
            done = self._fused_step.done
            for lim, C_rows, l_rows in self._row_writes:
                if lim is self.collision and done[D_COLLISION]:
                    lim.finish_write()
                elif not (lim is self.obstacle_limit and done[D_OBSTACLES]):
                    lim.write(t, q, C_rows, l_rows)
        else:
            self._write_row_limits(t, q)
        if self._soft:
            self._soft_cost(q, False)
            return self._solve_with(True, True)
        return self._solve_with(*self._fused_new)

    def _count(self, relaxed: tuple[str, ...], budget_hit: bool,
               conflicts: tuple[str, ...]) -> None:
        """The step's relaxation, safe stop and limit conflicts into ``info`` and the
        counters."""
        info, c = self.info, self.counters
        info.relaxed, info.relaxed_tasks, info.budget_hit = bool(relaxed), relaxed, budget_hit
        info.limit_conflicts = conflicts
        self._flagged = bool(relaxed) or budget_hit
        c.relaxed_steps += bool(relaxed)
        c.budget_hits += budget_hit
        c.limit_conflicts += bool(conflicts)

    # ------------------------------------------------------------------ solving
    def _add_soft_costs(self) -> None:
        """``H = M + A_s^T W A_s``, ``g = c - A_s^T W b_s`` (W: the soft rows' weights)."""
        WA = self._WA
        np.multiply(self._As, self._ws, out=WA)
        np.matmul(self._As.T, WA, out=self.H)
        self.H += self._M
        np.matmul(WA.T, self._bs, out=self.g)
        np.subtract(self._c, self.g, out=self.g)

    def _solve(self) -> tuple[np.ndarray, bool, int]:
        """Solve the step's QP through the solver's own path; ``(x, solved, iterations)``.

        The first step of a run builds the solver's QP (ProxSuite: init + solve) and binds its
        in-place solve (``solver.bind``), which every later step uses; a Hessian that stopped
        being diagonal rebuilds it the same way. Solvers without ``bind`` (LVI, RNN) always
        take this path.
        """
        solver = self.solver
        if getattr(solver, "bind", None) is None:
            self._problem.M = self.H.copy()  # they re-send M when it is a new array object
            res = solver.solve(self._problem)
            return res.x, res.converged and bool(np.isfinite(res.x).all()), res.iterations
        res = solver.solve(self._problem)
        self._fast = solver.bind(self._problem)
        built_diagonal = getattr(solver, "built_diagonal", None)  # ProxSuite's mode
        self._diagonal = built_diagonal is not None and built_diagonal(self._problem)
        self._fused_step = self._fuse()  # None unless the step's objects are the default ones
        if self._fused_step is not None:
            self._fused, self._fused_x = self._fused_step.call, self._fused_step.x
            self._fused_new = (self._fused_step.H_new, self._fused_step.g_new)
            if self._watchdog is None:  # the express path (step)
                self._express = self._fused
                self._express_commits = (self._stateful_boxes if self._kernel_rows
                                         else self._stateful_limits)
        return res.x, res.converged and bool(np.isfinite(res.x).all()), res.iterations

    def _fuse(self) -> FusedStep | None:
        """The fused step (:mod:`mgddf_pin.step.compiled.fused`) if the step's objects are the
        default ones (hand positions first, then any tasks; velocity limits, then the
        moving-limit box, or the acceleration limit's box; MVN, RMP or MKE;
        ``DualArm.plain_jacobian``; any row limits) and the solver is
        bound to the buffers (after the run's first step), else None."""
        if not (self.config.compiled and self.robot.plain_jacobian and self._fast is not None
                and type(self._scheme) in (MVN, RMP, MKE) and self.tasks[0] is self.position
                and type(self.position) is HandPositionTask
                and type(self.gesture) is GestureLimit):
            return None
        acc = self.acceleration
        default_box = (acc is None and len(self.limits) == 2
                       and type(self.limits[0]) is VelocityLimit
                       and self.limits[1] is self.gesture and self._first_lo_hi[0] is not None)
        accel_box = (acc is not None and self.limits == [acc]
                     and type(acc) is AccelerationLimit and acc.gesture is self.gesture)
        if not (default_box or accel_box):
            return None
        name = getattr(self.solver, "name", "")
        # the collision and obstacle limits' rows in the kernel too (compiled.fused), unless
        # another row limit (a user's) writes rows: then Python writes them all
        self._kernel_rows = bool(self._row_writes) and all(
            type(lim) in (CollisionLimit, ObstacleLimit) for lim in self.row_limits)
        row_tol = ROW_TOL if self._kernel_rows else None
        if (name == "daqp" and not (self._writes_after or self._soft)
                and (self._kernel_rows or not self._row_writes)):  # DAQP inside the kernel
            workspace = self.solver.bound_workspace(self._problem)
            return None if workspace is None else FusedStep(self, workspace, row_tol)
        # ProxSuite, or Python work before the solve: the kernel stops before the solve
        return FusedStep(self, row_tol=row_tol) if name in ("daqp", "proxsuite") else None

    def _shorten(self) -> None:
        """Cap the tasks' right-hand sides (``HandPositionTask.shorten``: 10 m/s per hand)."""
        for task in self._hard:
            shorten = getattr(task, "shorten", None)
            if shorten is not None:
                shorten()

    def _relax(self, q: np.ndarray, lo: np.ndarray, hi: np.ndarray, qd: np.ndarray,
               first: tuple | None = None) -> tuple[bool, int, tuple[str, ...]]:
        """Relax the equality tasks, lowest priority first, until a QP is solved and its
        command accepted (:meth:`_accept`, with up to ``MAX_VERIFY`` re-solves when a row
        limit's ``verify`` tightens its rows); the command into ``qd``.
        ``(accepted, iterations, relaxed task names)``. The box and the rows stay hard.

        ``first``: ``(x, converged, iterations, attempt)`` of the first level's solve at that
        attempt, which the fused kernel made (``compiled.fused._relaxed``: the same load,
        corrective rows and DAQP calls as the attempts before it here, so the same bits; its
        solves' iterations are the caller's to count); the kernel relaxes on later steps once
        the first level's in-place solve is bound here."""
        if first is None:  # (the kernel shortened them before its solve)
            self._shorten()  # absurd targets: a finite, well-scaled relaxed QP
        work = 0
        names: tuple[str, ...] = ()
        qps = self._relaxed_qps()
        try:
            for qp in qps:  # one relaxation level each, lowest priority first
                names = qp.names
                start = 0
                if first is None:
                    qp.load(lo, hi)
                else:
                    start = first[3]
                for attempt in range(start, 1 + MAX_VERIFY):  # the rows a verify tightened
                    if first is not None:  # are re-read
                        x, converged = first[0], first[1]
                        first = None
                    else:
                        if attempt:
                            qp.load_rows()
                        x, converged, iterations = qp.solve(attempt == 0)
                        work += iterations
                        if converged and attempt == 0 and qp is qps[0]:
                            self._certify(qp, x)
                    if not converged:
                        break
                    if self._accept(q, x, lo, hi, qd):
                        return True, work, names
                    if not self._verifiers:
                        break
            return False, work, names
        finally:
            fs = self._fused_step
            if fs is not None and fs.ip[I_RX] == 0 and fs.ip[I_DAQP] != 0:
                self._bind_relaxed(fs, qps)

    def _bind_relaxed(self, fs: FusedStep, qps: list[_RelaxedQP]) -> None:
        """Let the fused kernel make the relaxation's first solve (``FusedStep.bind_relaxed``)
        where it is the same as :meth:`_relax`'s: one level that keeps no task's rows (the
        kernel's task is the hands' positions alone), its in-place DAQP solve bound, no
        watchdog (the kernel reads no clock)."""
        if self._watchdog is not None or len(qps) != 1 or len(qps[0].kept):
            return
        solve = qps[0].solve
        ws = solve.solver.bound_workspace(solve.problem)
        if solve._fast is None or ws is None or ws is not solve._ws:
            return
        fs.bind_relaxed(qps[0], ws, self.position.max_speed, MAX_VERIFY)

    def _relaxed_qps(self) -> list[_RelaxedQP]:
        """The relaxed QPs of :meth:`_relax`, one per level (the tasks relaxed so far, lowest
        priority first), built on the first relaxed step for the relax solver in use."""
        levels = self._relaxed
        if levels is None or levels[0] is not self._relax_solver:
            tasks = self._hard
            order = sorted(range(len(tasks)), key=lambda i: -tasks[i].priority)
            sets = [order[:k + 1] for k in range(len(order))]
            shapes = [sum(tasks[j].rows for j in range(len(tasks)) if j not in r) for r in sets]
            bind = len(set(shapes)) == len(shapes)  # one DAQP workspace per level
            levels = self._relaxed = (self._relax_solver, [
                _RelaxedQP(self, r, self._relax_solver, bind) for r in sets])
        return levels[1]

    def _hard_box(self, q: np.ndarray) -> np.ndarray:
        """The hard box H (2, n) [rad/s] at ``q`` [rad] (module docstring, C3): with the
        acceleration limit its viable box's hard part (acceleration, velocity and URDF
        viability: ``ViableBox``'s (iii)), else eq. (34)'s box on the URDF limits
        (``velocity_bounds(q, q_min, q_max, -qd_max, qd_max, nu)``: with ``nu dt <= 1`` an
        Euler step inside it never leaves the URDF limits). It contains the step's box B."""
        H, acc = self._hbox, self.acceleration
        if acc is not None:
            H[0], H[1] = acc._box.hard_lo, acc._box.hard_hi  # this step's, from its box()
        else:
            robot = self.robot
            velocity_bounds(q, robot.q_min, robot.q_max, -robot.qd_max, robot.qd_max,
                            self.config.bounds.nu, out=(H[0], H[1]))
        return H

    def _safe_stop(self, q: np.ndarray, qd: np.ndarray) -> tuple[tuple[str, ...], int]:
        """The command of a step whose QPs were not solved: the braking command nearest rest
        inside every hard limit at once, into ``qd``; ``(limits that gave way, iterations)``.

        With B the step's box (the moving limits included), H the hard box
        (:meth:`_hard_box`, B ⊆ H) and R the row limits' rows ``C qd >= l`` with their
        ``verify``:

        1. ``qd = clip(0, B)``, the point of B nearest rest (each joint brakes as hard as B
           allows). Without row limits that is the command (it meets every limit).
           With rows it is taken when it meets them (:meth:`_accept`); else
           ``min 1/2 ||qd||^2 s.t. qd in B, C qd >= l`` (DAQP, capped), accepted the same way,
           with up to ``MAX_VERIFY`` re-solves when a ``verify`` tightens its rows.
        2. None found (B ∩ R empty, or not within the caps): the moving limits give way
           (``"gesture"``), and 1. is repeated in H instead of B; ``info.box`` becomes H.
        3. None found: the row limits give way as well; ``qd = clip(0, H)``.

        **Guarantee** (the module docstring's C3 for the safe stop). Every exit's command is
        ``clip(., B)`` or ``clip(., H)`` of something, so it lies in B in 1. and in H always
        (B ⊆ H); 1. and 2. return only commands that :meth:`_accept` accepted (finite, each
        row met to ``ROW_TOL``, every ``verify`` true). Hence: the command lies in H;
        unless ``"gesture"`` is returned it lies in B; unless the row limits' names are
        returned it meets their rows and checks. That is, the moving limits give way first,
        the row limits second, and the velocity, acceleration and URDF limits (H) never.
        When does 2. or 3. happen? Without an acceleration limit and with ``q`` inside its
        URDF limits, H contains 0, and 0 meets every damper row of a pair at or above ``d_s``
        (``l <= 0``) and keeps every distance (the posture does not move): a conflict needs
        a row with ``l > 0`` (a pair pushed back from below ``d_s``) that B and H cannot meet. With
        an acceleration limit, 0 is within reach only at ``|qd_prev| <= a_max dt``; the dampers then
        keep their pairs able to brake (:mod:`mgddf_pin.step.limits.collision`), and a conflict is
        what remains, counted (``limit_conflicts``). The work is at most two DAQP solves (plus the
        re-solves), each capped at ``DAQP_ITER_LIMIT`` (C2).
        """
        lo, hi = self._lo, self._hi
        _clip(self._zero, lo, hi, qd)
        if not self._row_writes:
            return _NO_CONFLICT, 0
        work = 0
        for stage, (blo, bhi) in (("box", (lo, hi)), ("hard", self._hard_box(q))):
            if stage == "hard":
                _clip(self._zero, blo, bhi, qd)
            if self._accept(q, qd, blo, bhi, qd):
                found = True
            else:
                found = False
                problem = self._stop_in[stage]
                for _ in range(1 + MAX_VERIFY):
                    res = self._stop_solver.solve(problem)
                    work += res.iterations
                    if not res.converged:
                        break
                    if self._accept(q, res.x, blo, bhi, qd):
                        found = True
                        break
                    if not self._verifiers:
                        break
            if found:
                if stage == "box":
                    return _NO_CONFLICT, work
                self._box[...] = self._hbox  # the box the command lies in (info.box)
                return ("gesture",), work
        self._box[...] = self._hbox
        _clip(self._zero, self._hbox[0], self._hbox[1], qd)
        return ("gesture", *self._row_names), work

    # ------------------------------------------------------------------ input checks
    def _time_and_posture(self, t: object, q: object) -> tuple[float, np.ndarray]:
        """``t`` [s] as a float, not before the last step nor past ``MAX_TIME``, and ``q``
        as a float64 (n,) array [rad] (step's and brake's first checks), else
        :class:`.StepInputError` (counted in ``counters.rejected``)."""
        if type(t) is not float:
            t = self._time(t)
        if not t >= self._t_prev or not t <= MAX_TIME:
            self._reject_time(t)
        if type(q) is not np.ndarray or q.shape != self._qshape or q.dtype is not _F64:
            q = self._measured(q)
        return t, q  # type: ignore[return-value]

    def _reject_time(self, t: object) -> None:
        self.counters.rejected += 1
        if math.isinf(self._t_prev) and self._t_prev > 0:
            raise StepInputError("step() before reset(): call ctrl.reset(q0) first")
        if isinstance(t, bool) or not isinstance(t, numbers.Real):
            raise StepInputError(f"step time t = {t!r} is not a real number; give seconds "
                                 f"since reset() as a float")
        try:
            tf = float(t)
        except (TypeError, ValueError, OverflowError):
            raise StepInputError(f"step time t = {t!r} is not a finite number of seconds; "
                                 f"give seconds since reset() as a float") from None
        if not math.isfinite(tf):
            raise StepInputError(f"step time t = {t!r} is not a finite number of seconds")
        if tf > MAX_TIME:
            raise StepInputError(f"step time t = {tf:g} s is beyond {MAX_TIME:g} s (32 years) "
                                 f"since reset(): give seconds since reset() (not a Unix time "
                                 f"or nanoseconds)")
        raise StepInputError(f"step time t = {tf:g} s goes backwards (the last step was at "
                             f"{self._t_prev:g} s); give non-decreasing times, or reset()")

    def _time(self, t: object) -> float:
        """``t`` as a float: any real number (float, int, numpy scalars, Fraction)."""
        if isinstance(t, bool) or not isinstance(t, numbers.Real):
            self._reject_time(t)
        try:
            return float(t)  # type: ignore[arg-type]
        except (TypeError, ValueError, OverflowError):
            self._reject_time(t)
            raise  # (unreachable: _reject_time raises)

    def _reject_out(self, out: object) -> None:
        """Raise for an ``out`` buffer that the step cannot write its (n,) command into
        (nothing written, the controller unchanged)."""
        self.counters.rejected += 1
        n = self.n
        if not isinstance(out, np.ndarray):
            raise StepInputError(f"out is a {type(out).__name__}, not a numpy array; give a "
                                 f"writeable float64 array of shape ({n},), or no out")
        if out.shape != self._qshape:
            raise StepInputError(f"out has shape {out.shape}; give a float64 array of shape "
                                 f"({n},), one value per arm joint")
        if out.dtype is not _F64:
            raise StepInputError(f"out has dtype {out.dtype}; give a float64 array of shape "
                                 f"({n},)")
        raise StepInputError(f"out is read-only; give a writeable float64 array of shape "
                             f"({n},)")

    # a controller holds solver workspaces and compiled addresses of its own buffers: a copy
    # would write into the original's (or freed) memory, so it is refused
    def __copy__(self) -> Controller:
        raise ControllerUseError(_NO_COPY)

    def __deepcopy__(self, memo: dict) -> Controller:
        raise ControllerUseError(_NO_COPY)

    def __reduce_ex__(self, protocol: object) -> tuple:
        raise ControllerUseError(_NO_COPY)

    def _measured(self, q: object) -> np.ndarray:
        try:
            return self._vector(q, "q", self.n)
        except StepInputError:
            self.counters.rejected += 1
            raise

    def _check_finite(self, q: np.ndarray) -> None:
        for name, a in (("q", q), ("p_des", self._p2), ("v_des", self._v2)):
            bad = np.flatnonzero(~np.isfinite(a.ravel()))
            if bad.size:
                self.counters.rejected += 1
                raise StepInputError(
                    f"step input {name} has a non-finite value ({a.ravel()[bad[0]]}) at index "
                    f"{int(bad[0])}; drop the sample or hold the last valid one")

    @staticmethod
    def _vector(x: object, name: str, n: int) -> np.ndarray:
        a = _real_array(x, name, f"({n},) floats")
        if a.shape != (n,):
            raise StepInputError(f"{name} has shape {a.shape}; expected ({n},), one value per "
                                 f"arm joint")
        if name in ("q0", "qd0") and not np.isfinite(a).all():
            raise StepInputError(f"{name} has a non-finite value; give finite numbers")
        return a

    def _target(self, x: object, name: str) -> np.ndarray:
        self.counters.rejected += 1  # undone below when x is a usable (2, 3)
        a = _real_array(x, name, "(2, 3) floats")
        if a.shape != (2, 3):
            raise StepInputError(f"{name} has shape {a.shape}; expected (2, 3): left and right "
                                 f"hand, xyz")
        self.counters.rejected -= 1
        return a


class _InPlaceQP:
    """A DAQP solve of ``problem`` (DAQP's layout: ``problem.rows``, ``problem.bounds``) on
    its own buffers: the first call sets up ``solver``'s workspace for its shape
    (``solver.solve``, copies), later ones re-form that workspace from the buffers
    (``solver.bind``'s in-place solve) and solve it warm-started. The same DAQP calls on the
    same numbers as ``solver.solve(problem)`` each time (so the same ``x``, bit for bit),
    without a copy of the problem. ``bind`` False: always ``solver.solve`` (two problems of
    one shape share the solver's workspace)."""

    def __init__(self, solver, problem: StepProblem, bind: bool = True) -> None:
        self.solver, self.problem, self.bind = solver, problem, bind
        self._fast = self._ws = self._last = None

    def __call__(self, H_new: bool) -> tuple[np.ndarray, bool, int]:
        """``(x, converged, iterations)``; ``H_new``: the Hessian changed since the last call
        (its factorisation is re-formed; the bounds, the rows and the linear term always)."""
        solver, p = self.solver, self.problem
        fast = self._fast
        # (a reset solver has dropped the workspace the in-place solve was bound to)
        if fast is not None and solver.bound_workspace(p) is self._ws:
            return fast(H_new, True)
        last = self._last
        if H_new or last is None:  # a new Hessian object: solve re-forms its factorisation
            last = self._last = StepProblem(p.M.copy(), p.c, p.A, p.b, p.lb, p.ub, p.C, p.l,
                                            p.u)
        res = solver.solve(last)
        if self.bind:
            self._fast = solver.bind(p)
            self._ws = None if self._fast is None else solver.bound_workspace(p)
        return res.x, res.converged, res.iterations


class _RelaxedQP:
    """One relaxation level of :meth:`Controller._relax`: the hard tasks ``relaxed`` (indices,
    in relaxation order) become the penalty ``w/2 ||A_i qd - b_i||^2`` (``w``:
    ``relax_weight``), the other hard tasks keep their rows, the box and the row limits' rows
    stay hard::

        minimise  1/2 qd^T H_r qd + g_r^T qd,   H_r = (H + w sum_i A_i^T A_i) / sqrt(1 + w),
                                                g_r = (g - w sum_i A_i^T b_i) / sqrt(1 + w)
        s.t.      A_keep qd = b_keep,  lo <= qd <= hi,  C qd >= l

    (the same minimiser as unscaled; scaled so that the penalty's 1e6 does not swamp DAQP's
    absolute tolerance). Its buffers are its own, in DAQP's layout, allocated once; a relaxed
    step writes them (:meth:`load`) and solves them in place (:class:`_InPlaceQP`)."""

    def __init__(self, ctrl: Controller, relaxed: list[int], solver, bind: bool) -> None:
        n, tasks = ctrl.n, ctrl._hard
        self.ctrl = ctrl
        self.names = tuple(tasks[j].name for j in relaxed)
        self.scale = 1.0 / math.sqrt(1.0 + ctrl.config.relax_weight)
        self.w = ctrl.config.relax_weight
        self.blocks = np.array([(ctrl._slices[j].start, ctrl._slices[j].stop) for j in relaxed],
                               np.int64).reshape(-1, 2)  # the relaxed tasks' rows of A, b
        keep = [j for j in range(len(tasks)) if j not in relaxed]
        self.kept = np.concatenate([np.arange(ctrl.A.shape[0])[ctrl._slices[j]] for j in keep]
                                   ) if keep else np.zeros(0, np.intp)
        mk, m_in = len(self.kept), ctrl.C.shape[0]
        self.H, self.g = np.zeros((n, n)), np.zeros(n)
        self.rows, self.bounds = np.zeros((mk + m_in, n)), np.zeros((2, n + mk + m_in))
        self._A, self._b = self.rows[:mk], self.bounds[1, n:n + mk]
        self._C, self._l, self._u = (self.rows[mk:], self.bounds[0, n + mk:],
                                     self.bounds[1, n + mk:])
        self._lo, self._hi = self.bounds[0, :n], self.bounds[1, :n]
        self._u[...] = ctrl.u  # (+1e30: the rows have no upper bound; never written)
        ineq = (self._C, self._l, self._u) if m_in else ()
        self.solver, self.problem = solver, StepProblem(
            self.H, self.g, self._A, self._b, self._lo, self._hi, *ineq, rows=self.rows,
            bounds=self.bounds)
        self.solve = _InPlaceQP(solver, self.problem, bind)

    def load(self, lo: np.ndarray, hi: np.ndarray) -> None:
        """This step's relaxed QP from the controller's (the cost, the tasks' rows and the
        row limits' rows, as written this step) and the box ``[lo, hi]`` [rad/s]."""
        c = self.ctrl
        penalised_cost(c.H, c.g, c.A, c.b, self.blocks, self.w, self.scale, self.H, self.g)
        if len(self.kept):
            np.take(c.A, self.kept, axis=0, out=self._A)
            np.take(c.b, self.kept, out=self._b)
        self._lo[...] = lo
        self._hi[...] = hi
        self.load_rows()

    def load_rows(self) -> None:
        """The row limits' rows ``C qd >= l`` as they are now (a ``verify`` tightens them)."""
        c = self.ctrl
        self._C[...] = c.C
        self._l[...] = c.l


def _real_array(x: object, name: str, hint: str) -> np.ndarray:
    """``x`` as a float64 array, or :class:`.StepInputError` naming ``name`` (text, objects,
    complex numbers: numpy would drop an imaginary part with only a warning)."""
    try:
        a = np.asarray(x)
        kind = a.dtype.kind
        if kind in "biuf":
            return np.asarray(a, dtype=float)
    except (TypeError, ValueError, OverflowError):
        kind = "O"
    if kind == "c":
        raise StepInputError(f"{name} has complex values; give real {hint}")
    raise StepInputError(f"{name} is not a numeric array; give {hint}")
