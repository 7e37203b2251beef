"""The offline planner: a loop over :meth:`.Controller.step`, Euler integration and the record.

Each step k at time ``t_k = k dt`` asks the controller (:mod:`mgddf_pin.step.controller`) for the
command at the planned posture ``q_k`` and the path's target, then integrates it::

    qd_k    = ctrl.step(t_k, q_k, p_d(t_k), pd_dot(t_k))
    q_{k+1} = q_k + dt qd_k

and records the posture, the command, the box, the moving limits, the hands and the step's
wall time. The planner adds nothing to the step: the simulator loop, ``scripts/control_loop.py``
and the benchmark call the same ``Controller.step``.

The record's size is known before the run starts (:func:`record_bytes`); a run whose record
would not fit in the memory available is refused (:class:`~mgddf_pin.exceptions.ParameterError`)
with the size and the fix; ``record_every`` keeps every k-th sample only (the metrics are then
over the kept samples, plus the final one).
"""

from __future__ import annotations

import math
import time
import warnings
from collections import Counter
from collections.abc import Sequence

import numpy as np

from ..checks.counts import available_memory
from ..exceptions import ParameterError
from ..io.record import Trajectory, relaxed_task_bits
from ..io.taskfile import DEFAULT_TASK, Task, TaskSetup, load_task, override_trajectory
from ..maths.bounds import gesture_band, validate_goal_band, validate_safe_margin
from ..maths.hand_paths import HandPath
from ..model.robot import DualArm
from ..step.config import SOLVER_OPTIONS, PlannerConfig, solver_options
from ..step.controller import Controller
from ..step.limits.obstacles import Obstacle
from ..step.solvers import StepProblem, make_solver
from ..step.tasks import OrientationPath

__all__ = ["SOLVER_OPTIONS", "Planner", "PlannerConfig", "record_bytes", "solver_options"]

CHUNK = 4096  # steps whose targets are sampled at once
BIG_LIMIT = 1e299  # |L| above this is the controller's stand-in for an unbounded limit


def record_bytes(steps: int, n: int, record_every: int = 1) -> int:
    """Bytes of the record of a run of ``steps`` steps on ``n`` joints (see ``Trajectory``)."""
    samples = steps // max(1, record_every) + 2
    per_sample = 8 * (9 * n + 50) + 3  # q, qd, box, limits, band (2n each), hands, R, flags
    return samples * per_sample + 8 * steps  # + every step's wall time (int64 ns)


class Planner:
    """MGDDF/GDDF planner for a :class:`.DualArm` and a goal band.

    goal_lower, goal_upper: goal ("gesture") band per arm joint (n,) [rad]; a joint whose band
    equals its URDF limits is unconstrained by the gesture.
    """

    def __init__(self, robot: DualArm, goal_lower: np.ndarray, goal_upper: np.ndarray,
                 config: PlannerConfig | None = None, obstacles: Sequence[Obstacle] = ()
                 ) -> None:
        self.robot = robot
        self.obstacles = list(obstacles)  # the scene (limits.obstacles), moved by its motions
        self.config = config or PlannerConfig()
        self.goal_lower = np.asarray(goal_lower, float)
        self.goal_upper = np.asarray(goal_upper, float)
        for g in (self.goal_lower, self.goal_upper):
            if g.shape != (robot.n,):
                raise ParameterError(f"goal band has shape {g.shape}; expected ({robot.n},)")
        validate_goal_band(robot.q_min, robot.q_max, self.goal_lower, self.goal_upper,
                           robot.joint_names)

    def controller(self, duration: float) -> Controller:
        """The :class:`.Controller` this planner steps, for a task time ``duration`` [s]."""
        return Controller(self.robot, self.goal_lower, self.goal_upper, self.config,
                          duration=duration, obstacles=self.obstacles)

    def check(self, path: HandPath, q0: np.ndarray, duration: float | None = None,
              record_every: int = 1) -> tuple[float, int]:
        """Every check of :meth:`run` before it plans: the parameters and the number of steps
        (:meth:`.PlannerConfig.validate`), the start posture, the solver's name and the
        record's size against the memory available. Returns ``(T_d, steps)``; raises the
        package's errors."""
        cfg, robot = self.config, self.robot
        T_d = path.duration if duration is None else float(duration)
        cfg.validate(T_d)
        if (isinstance(record_every, bool) or not isinstance(record_every, int)
                or record_every < 1):
            raise ParameterError(f"record_every = {record_every!r} must be an integer >= 1")
        q0 = np.array(q0, float)
        robot.check_posture(q0)
        if cfg.bounds.method == "mgddf-safe":  # (S0)-(S3) of bounds.safe_band, joints named
            validate_safe_margin(cfg.bounds, robot.q_min, robot.q_max, self.goal_lower,
                                 self.goal_upper, robot.qd_max, cfg.dt,
                                 names=robot.joint_names, q0=q0, duration=T_d)
        make_solver(cfg.solver, **solver_options(cfg))  # an unknown name: a one-line error
        K = int(round(T_d / cfg.dt))
        need, have = record_bytes(K, robot.n, record_every), available_memory()
        if need > have // 2:
            every = math.ceil(need / max(have // 4, 1) * record_every)
            raise ParameterError(
                f"the record of {K:.3g} steps would take {need / 2**30:.3g} GiB, more than half "
                f"of the {have / 2**30:.3g} GiB available; shorten the run, raise dt, or keep "
                f"every k-th sample (--record-every {every:.3g})")
        return T_d, K

    def run(self, path: HandPath, q0: np.ndarray, duration: float | None = None,
            problem_log: list[StepProblem] | None = None, record_every: int = 1,
            orientation: OrientationPath | None = None) -> Trajectory:
        """Plan ``path`` from posture ``q0`` [rad] and return the record.

        duration: task time T_d [s] (default: the path's); the sigmoid's tau is T_d / N.
        problem_log: when a list is given, a copy of every step's QP is appended to it.
        record_every: keep every k-th sample of the record (default: all).
        orientation: the hands' target orientations (default: the start orientations held);
        followed when ``config.orientation`` is on, recorded (``R_des``) either way.
        """
        cfg, robot = self.config, self.robot
        T_d, K = self.check(path, q0, duration, record_every)
        q0 = np.array(q0, float)
        n, dt = robot.n, cfg.dt
        ctrl = self.controller(T_d)
        ctrl.problem_log = problem_log
        ctrl.reset(q0)
        if orientation is not None and ctrl.orientation is not None:
            ctrl.orientation.set_target(orientation.sample)
        kept = np.unique(np.append(np.arange(0, K + 1, record_every), K))  # sample indices
        S = kept.size
        t_kept = kept * dt
        Q, QD = np.empty((S, n)), np.empty((max(S - 1, 0), n))
        BOX, LIM = np.empty((max(S - 1, 0), 2, n)), np.empty((S, 2, n))
        PDES, PACT = np.empty((S, 2, 3)), np.empty((S, 2, 3))
        relaxed, budget = np.zeros(max(S - 1, 0), bool), np.zeros(max(S - 1, 0), bool)
        RACT, rtasks = np.empty((S, 2, 3, 3)), np.zeros(max(S - 1, 0), np.uint8)
        # the hands' rotations at the step's q: views Pinocchio refreshes in every step
        R_l = robot.data.oMf[robot.left_frame_id].rotation
        R_r = robot.data.oMf[robot.right_frame_id].rotation
        step_ns = np.empty(K, np.int64)
        info = ctrl.info
        p_act, box = ctrl.position.p_act.reshape(2, 3), ctrl.info.box  # views, set by step
        step, clock = ctrl.step, time.perf_counter_ns
        q, qd, dq, dts = q0.copy(), np.empty(n), np.empty(n), np.full(n, dt)
        multiply, add = np.multiply, np.add  # positional out: the ufuncs' cheapest call
        kept_at = kept.tolist()  # Python ints: the loop compares k with them
        j, at = 0, kept_at[0]  # the next kept sample and its step
        gave_way: Counter[str] = Counter()  # steps each hard limit gave way in (C3)
        # absurd targets (1e300 m) overflow squares inside the step: inf there is handled
        # (the hand's velocity is capped, the check falls back to np.isfinite), not an error
        with np.errstate(over="ignore"):
            for k in range(K):
                c = k % CHUNK
                if c == 0:  # the path's targets, sampled a chunk of steps at a time
                    P, V = path.sample(np.arange(k, min(k + CHUNK, K)) * dt)
                    j1 = int(np.searchsorted(kept, k + len(P)))
                    PDES[j:j1] = P[kept[j:j1] - k]  # the kept samples' targets, at once
                t, p_k, v_k = k * dt, P[c], V[c]  # (the path's rows: the loop's, not timed)
                t0 = clock()
                step(t, q, p_k, v_k, out=qd)
                step_ns[k] = clock() - t0
                if info.limit_conflicts:
                    gave_way.update(info.limit_conflicts)
                if k == at:
                    Q[j], QD[j], PACT[j], BOX[j] = q, qd, p_act, box
                    RACT[j, 0], RACT[j, 1] = R_l, R_r
                    if info.relaxed or info.budget_hit:  # both arrays start all False
                        relaxed[j], budget[j] = info.relaxed, info.budget_hit
                        if info.relaxed:
                            rtasks[j] = relaxed_task_bits(info.relaxed_tasks)
                    j += 1
                    at = kept_at[j]  # the last kept sample is K, after the loop
                multiply(qd, dts, dq)
                add(q, dq, q)
        # the final sample, after the last step
        Q[S - 1], PDES[S - 1] = q, path.sample(K * dt)[0]
        PACT[S - 1] = robot.hand_positions(q)
        RACT[S - 1, 0], RACT[S - 1, 1] = R_l, R_r
        RDES = (orientation.sample_many(t_kept) if orientation is not None
                else np.repeat(RACT[:1], S, axis=0))
        LIM[...] = ctrl.gesture.limits_over(t_kept)  # L(t) of every kept sample, at once
        LIM[np.abs(LIM) >= BIG_LIMIT] = np.copysign(np.inf, LIM[np.abs(LIM) >= BIG_LIMIT])
        collision = collision_metrics(robot, cfg, ctrl, Q, q0, t_kept)
        collision.update(obstacle_metrics(ctrl, Q, t_kept))
        if gave_way:
            warn_limit_conflicts(ctrl.counters.limit_conflicts, K, gave_way)
        band = gesture_band(t_kept, robot.q_min, robot.q_max, self.goal_lower, self.goal_upper,
                            cfg.bounds.tau(T_d), cfg.bounds.rho)
        return Trajectory(
            t=t_kept, q=Q, qd=QD, qd_lower=BOX[:, 0], qd_upper=BOX[:, 1],
            limit_lower=LIM[:, 0], limit_upper=LIM[:, 1], band_lower=band[0],
            band_upper=band[1], p_des=PDES, p_act=PACT, relaxed=relaxed,
            step_us=step_ns / 1e3, q_min=robot.q_min.copy(), q_max=robot.q_max.copy(),
            qd_max=robot.qd_max.copy(), joint_names=list(robot.joint_names),
            meta={
                "robot": robot.model.name, "urdf": str(robot.urdf_path),
                "left_frame": robot.left_frame, "right_frame": robot.right_frame,
                "posture": {k: float(v) for k, v in robot.posture.items()},
                "torso": list(robot.torso_names),
                "package_dirs": list(robot.package_dirs),
                "duration": T_d, "record_every": record_every, "steps": K,
                "relaxed_steps": ctrl.counters.relaxed_steps,
                "budget_hits": ctrl.counters.budget_hits,
                "limit_conflicts": ctrl.counters.limit_conflicts,
                "limits_gave_way": dict(gave_way), **cfg.to_dict(), **collision,
            },
            budget_hit=budget, R_des=RDES, R_act=RACT, relaxed_tasks=rtasks,
        )


class LimitConflictWarning(UserWarning):
    """One line after a run in which the hard limits could not all be met in some steps."""


def warn_limit_conflicts(steps: int, total: int, gave_way: Counter[str]) -> None:
    """The one line saying that ``steps`` of ``total`` steps could not meet every hard limit
    at once, and which limits gave way in how many (the controller's order: the moving limits,
    then the row limits; the velocity, acceleration and URDF limits never)."""
    which = ", ".join(f"{name} in {count}" for name, count in gave_way.items())
    warnings.warn_explicit(
        f"{steps} of {total} steps could not meet every hard limit at once; gave way: {which} "
        f"(the moving limits first, then the collision dampers; the URDF, velocity and "
        f"acceleration limits held)", LimitConflictWarning, "mgddf", 0,
        module="mgddf_pin.loops.planner")


def collision_metrics(robot: DualArm, cfg: PlannerConfig, ctrl: Controller, Q: np.ndarray,
                      q0: np.ndarray, t: np.ndarray | None = None) -> dict:
    """The run's collision figures for its record: ``min_collision_distance_m`` (the smallest
    signed distance [m] over the samples ``Q`` and the checked pairs; negative: penetration;
    None without collision geometry), ``start_collision_distance_m`` (the same at ``q0``),
    ``collision_pairs`` (pairs checked) and ``collision_active_steps`` (steps with a damper row
    active; 0 without ``collision``). When collision avoidance is on and the smallest distance
    is below ``d_s`` (a crossing, :func:`~mgddf_pin.io.record.limit_crossing`), every sample
    is searched for the closest one: ``min_collision_pair`` (``"link_a|link_b"``) and
    ``min_collision_time_s`` (``t`` [s] of the sample times).

    Measured whether collision avoidance is on or off, on the same pairs (the structural ones
    of the start posture left out, :class:`~mgddf_pin.step.limits.collision.CollisionModel`)."""
    from ..step.limits.collision import checked_pairs_model

    lim = ctrl.collision
    cm = lim.model if lim is not None else checked_pairs_model(robot, cfg.collision_ignore, q0)
    pairs = len(cm.index) if cm is not None else 0
    d = cm.min_distance(Q) if pairs else math.inf
    if lim is not None:
        d = min(d, lim.min_distance)
    d0 = cm.closest(q0)[0] if pairs else math.inf
    out = {"min_collision_distance_m": None if math.isinf(d) else float(d),
           "start_collision_distance_m": None if math.isinf(d0) else float(d0),
           "collision_pairs": pairs,
           "collision_active_steps": lim.active_steps if lim is not None else 0}
    if lim is not None and pairs and d < min(cfg.security_distance, d0):
        data = robot.model.createData()  # the failure path only: where the minimum was
        best = (math.inf, "", None)
        for s in range(len(Q)):
            ds, _a, _b, name = cm.closest(Q[s], data)
            if ds < best[0]:
                best = (ds, name, float(t[s]) if t is not None else None)
        out["min_collision_pair"], out["min_collision_time_s"] = best[1], best[2]
    return out


def obstacle_metrics(ctrl: Controller, Q: np.ndarray, t: np.ndarray) -> dict:
    """The run's obstacle figures: ``min_obstacle_distance_m`` (the smallest signed distance
    [m] over the samples ``Q`` at their times ``t`` [s], every moving robot geometry against
    every obstacle at its pose then, and the distances the rows computed in between; None
    without a scene), ``min_obstacle_pair`` (``"link|obstacle"``), ``obstacle_active_steps``
    (steps with an obstacle row; 0 with ``--obstacles off``), ``obstacle_pairs``,
    ``obstacle_verify_rejections`` and ``obstacles`` (the scene, as plain data, for the replay
    and the export). Measured whether the rows are on or off."""
    scene, lim = ctrl.scene, ctrl.obstacle_limit
    if scene is None:
        return {"min_obstacle_distance_m": None, "obstacle_active_steps": 0,
                "obstacle_pairs": 0}
    data = ctrl.robot.model.createData()
    best, name = math.inf, ""
    external = any(o.external for o in scene.obstacles)
    for s in range(len(Q)):  # (after the run: the obstacles' own motions replayed)
        d, nm = scene.min_distance(Q[s], float(t[s]), data)
        if d < best:
            best, name = d, nm
    if lim is not None and lim.min_distance < best and not external:
        best = lim.min_distance
    return {"min_obstacle_distance_m": None if math.isinf(best) else float(best),
            "min_obstacle_pair": name, "obstacle_pairs": len(scene.pairs),
            "obstacle_active_steps": lim.active_steps if lim is not None else 0,
            "obstacle_verify_rejections": lim.verify_rejections if lim is not None else 0,
            "obstacle_pairs_computed": lim.pairs_computed if lim is not None else 0,
            "obstacles": [o.describe() for o in scene.obstacles]}


def plan_task(task: Task, config: PlannerConfig | None = None, check_reach: bool = True,
              record_every: int = 1, setup: TaskSetup | None = None
              ) -> tuple[DualArm, Trajectory]:
    """Build ``task``'s robot and plan it (what ``mgddf run TASK`` does); ``config`` default:
    the task's ``[planner]`` (:meth:`~mgddf_pin.io.taskfile.Task.planner_config`). ``setup``:
    ``task.setup(config)`` when the caller made it already (``mgddf run`` does, so that a bad
    task is refused before this module's compiled step is loaded): it holds its config, so
    ``config`` is not given with it (:class:`.ParameterError` when both are).

    With ``check_reach`` the path is checked first (:meth:`~.Task.check_reach`: one warning line
    when part of it is out of reach). ``record_every``: keep
    every k-th sample of the record (:meth:`Planner.run`). Returns the robot and the record.
    """
    if setup is not None and config is not None:
        raise ParameterError("plan_task: give config or setup, not both (a setup holds the "
                             "config it was made with: task.setup(config))")
    s = task.setup(config) if setup is None else setup
    planner = Planner(s.robot, s.goal_lower, s.goal_upper, s.config, s.obstacles)
    planner.check(s.path, s.q0, s.duration, record_every)  # bad input: no warning first
    if check_reach:
        task.check_reach(s)
    traj = planner.run(s.path, s.q0, duration=s.duration, record_every=record_every,
                       orientation=s.orientation)
    traj.meta["task"] = task.source
    traj.meta["start"] = s.start_mode
    traj.meta["path_kind"] = task.trajectory.kind  # the replay draws a ball for ball_catch
    return s.robot, traj


def run_embedded(config: PlannerConfig, duration: float | None = None,
                 amplitude: float | None = None) -> tuple[DualArm, Trajectory]:
    """Plan the paper's ball-catch task on the embedded humanoid (``robots/ball_catch.toml``).

    ``config`` replaces the task file's planner parameters; ``duration`` [s] and
    ``amplitude`` [m] override the file's when given.
    """
    task = load_task(DEFAULT_TASK)
    override_trajectory(task, duration, amplitude)
    return plan_task(task, config)
