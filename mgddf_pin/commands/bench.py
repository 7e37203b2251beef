"""``mgddf bench``: time one control step of the planner against Pink and against the floor.

All in one process and one run, on the same 14-DOF ball-catch task (embedded humanoid,
dt = 1 ms, 18 s by default):

* **ours**: the time of one :meth:`.Controller.step` as the planner calls it
  (``Trajectory.step_us``: input checks, kinematics, moving limits, box, QP, relaxation if
  needed, clip; the planner's Euler step and record are outside it) for MVN, RMP and MKE;
* **Pink** (``pin-pink``, optional): the same task the way a Pink user writes it:
  ``pink.Configuration`` on the reduced model, two position-only ``FrameTask``s (orientation
  cost 0) whose targets move along the same path, ``ConfigurationLimit`` and ``VelocityLimit``,
  ``solve_ik(configuration, tasks, dt, solver=...)`` then ``integrate_inplace``; once with
  ``proxqp`` and once with ``daqp``. A step where Pink raises is counted and gets zero velocity;
* **PlaCo** 0.10.2 (issue 17, optional, in its own environment: it pins ``pin==3.8.0``): the
  same task the way a PlaCo user writes it: ``KinematicsSolver`` with two hard position tasks
  whose targets move along the path, joint and velocity limits enabled (``dt`` and our
  ``qd_max``), floating base, torso and head masked, ``solve(True)`` then
  ``update_kinematics()`` per step. ``mgddf_pin.commands.placo_worker`` runs it in a child
  process
  (one per round, between our rows) and returns the joint trajectory; its metrics are computed
  here with our code (:mod:`mgddf_pin.commands.placo_row`). ``mgddf bench --placo-setup`` makes the
  environment; with no PlaCo python (``--placo-python``, ``MGDDF_PLACO_PYTHON``, that cached
  venv) the row is skipped. A step where PlaCo raises (infeasible QP) is counted, its state kept;
* **floor**: Pinocchio's Jacobians and frame placements (``computeJointJacobians``,
  ``updateFramePlacements``, two ``getFrameJacobian``; for MKE also ``crba``, the inertia its
  cost needs) plus one bare, warm-started ProxSuite
  update-and-solve of the very QPs our run produced (recorded with ``problem_log``, replayed
  with our solver settings), nothing else;
* **orientation** (issue 12): our step with the hands' orientations as a soft cost
  (``PlannerConfig(orientation="soft", orientation_weight=1.0)``: the six rows
  ``J_w qd = K log3(R_0 R^T)`` holding the start orientations, weight 1 against MVN's
  ``1/2 |qd|^2``; positions hard), with ProxSuite and with DAQP, beside Pink's same two
  ``FrameTask``s with ``orientation_cost = 1.0`` (its positions are costs too).
* **collision rows** (issue 13): our MVN step on the same ball catch with the self-collision
  dampers on (``PlannerConfig(collision=True)``: two shoulder-torso pairs stay inside ``d_i``
  all along, so every step has rows), with ProxSuite and DAQP: what the limit costs a step;
* **floor DAQP**: the same kinematics plus a bare warm-started DAQP ``update`` + ``solve`` of
  the QPs our DAQP run produced;
* **collision** (issue 13, ``mgddf bench --collision``, a table of its own): the hands-cross
  task (``robots/hands_cross.toml``) with our velocity dampers (ProxSuite, DAQP) and without,
  beside Pink with its ``SelfCollisionBarrier`` on the same collision model and pairs
  (``d_min = d_s``, gain ``xi / (d_i - d_s)`` [1/s], the same 24 closest pairs).
  Then (issue 31, :func:`run_collision_targets`) the ball catch's DAQP and ProxSuite MVN step
  with the dampers over the step without them (``collision_ratio``,
  ``collision_ratio_proxsuite``), the Baxter and Talos crossings with the dampers (DAQP;
  ``baxter_cross_us``, ``talos_cross_us``), and (:func:`run_collision_scaling`) the step's
  cost by robot (controlled joints, kept pairs) and by the number of pairs with a damper row;
* **core floor** (issue 31): Pinocchio's two calls of the fused step plus DAQP's C work on the
  QPs our DAQP run produced, in one compiled call (:func:`run_core_floor`):
  ``core_floor_median_us`` and ``ours_daqp_over_core_floor`` by scheme.

Every row but the floors reports the run's URDF-limit excess, tracking error and the hands'
largest orientation error against their start orientations (``orient.``; with no orientation
task it is the drift).

The runs are interleaved in rounds (ours MVN, RMP, MKE, floors, PlaCo, ours with DAQP, Pink
backends, again ...) and their step times pooled, so that a machine shared with other work
loads every row alike; the first ``warmup`` steps of every run are dropped. The ratios are what
to read on a busy machine.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import math
import platform
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin

from ..checks.counts import MAX_ROUNDS, MAX_STEPS, check_count
from ..exceptions import MGDDFError, ParameterError
from ..io import humanoid
from ..io.record import peer_scores
from ..loops.planner import Planner, PlannerConfig, solver_options
from ..maths.hand_paths import HandPath, ball_catch
from ..model.robot import DualArm, embedded_urdf
from ..step.solvers import StepProblem
from ..step.solvers.daqp_ import DAQPSolver
from ..step.solvers.proxsuite_ import ProxSuiteSolver
from . import placo_row
from .cliargs import dumps_json

SCHEMES = ("mvn", "rmp", "mke")
PINK_BACKENDS = ("proxqp", "daqp")
ORIENT_SOLVERS = ("proxsuite", "daqp")   # our soft-orientation rows
ORIENT_CONFIG = {"orientation": "soft", "orientation_weight": 1.0}
PINK_ORIENTATION_COST = 1.0              # Pink's FrameTask orientation_cost in its twin rows


@dataclass
class Row:
    """Step times [us] of one benchmark row, pooled over rounds, and its task metrics."""

    name: str
    step_us: list[np.ndarray] = field(default_factory=list)
    limit_excess_deg: float = 0.0
    tracking_error_m: float = 0.0
    failures: int = 0
    relaxed: int = 0
    orientation_error_deg: float = 0.0
    wall_s: list[float] = field(default_factory=list)

    def add_peer_run(self, res: dict, step_us: np.ndarray, wall_s: float) -> None:
        """One run of a peer (Pink, PlaCo): its step times [us], wall time [s], and its scores
        (``peer_scores`` plus ``failures``) kept as the worst over the rounds."""
        self.step_us.append(step_us)
        self.wall_s.append(wall_s)
        self.limit_excess_deg = max(self.limit_excess_deg, res["limit_excess_deg"])
        self.tracking_error_m = max(self.tracking_error_m, res["tracking_error_m"])
        self.failures = max(self.failures, res["failures"])
        self.orientation_error_deg = max(self.orientation_error_deg,
                                         res["orientation_error_deg"])

    def stats(self) -> dict[str, float]:
        """Percentiles of the pooled step times [us], and ``best_us``: the lowest of the
        rounds' medians (this machine runs in fast and slow phases, ~1.5x apart, that last
        seconds to minutes; a round's median is in one phase or the other)."""
        a = np.concatenate(self.step_us) if self.step_us else np.zeros(0)
        if not a.size:
            nan = float("nan")
            return {"median_us": nan, "p90_us": nan, "p99_us": nan, "best_us": nan}
        p50, p90, p99 = np.percentile(a, [50, 90, 99])
        best = min(float(np.median(r)) for r in self.step_us if r.size)
        return {"median_us": float(p50), "p90_us": float(p90), "p99_us": float(p99),
                "best_us": best}


@dataclass
class Setup:
    robot: DualArm
    q0: np.ndarray
    path: HandPath
    goal_lower: np.ndarray
    goal_upper: np.ndarray
    duration: float
    dt: float


def make_setup(duration: float = humanoid.BALL_CATCH_DURATION) -> Setup:
    """The embedded humanoid's ball-catch task (the one ``run_embedded`` plans)."""
    robot = DualArm(embedded_urdf(), humanoid.LEFT_FRAME, humanoid.RIGHT_FRAME)
    q0 = humanoid.start_posture()
    path = ball_catch(robot.hand_positions(q0), humanoid.BALL_CATCH_AMPLITUDE, duration)
    gl, gu = humanoid.goal_band()
    return Setup(robot, q0, path, gl, gu, duration, PlannerConfig().dt)


# ------------------------------------------------------------------------------------ ours
def run_ours(setup: Setup, scheme: str, problem_log: list[StepProblem] | None = None,
             solver: str = "proxsuite", **config: Any):
    """One planner run (``config``: more :class:`.PlannerConfig` fields, e.g.
    ``orientation="soft"``); returns ``(trajectory, wall seconds)``."""
    planner = Planner(setup.robot, setup.goal_lower, setup.goal_upper,
                      PlannerConfig(scheme=scheme, solver=solver, **config))
    t0 = time.perf_counter()
    traj = planner.run(setup.path, setup.q0, problem_log=problem_log)
    return traj, time.perf_counter() - t0


# ------------------------------------------------------------------------------------ floor
def _hot_buffers(p0: StepProblem, q0: np.ndarray) -> dict[str, np.ndarray]:
    """One set of arrays each recorded step is copied into before a floor's clock starts, so
    the floor reads its data from the cache as the step does (the recorded problems, 18 000
    separate allocations, do not fit in it: read in place they cost the floor ~0.7 us).
    ``rows`` is DAQP's ``[A; C]`` (``A``, ``C`` views of it), ``bounds`` its ``[[lb | b | l],
    [ub | b | u]]``."""
    n, m, k = p0.n, p0.m, p0.n_in
    rows, bounds = np.zeros((m + k, n)), np.zeros((2, n + m + k))
    return {"H": np.array(p0.M, float, order="C"), "g": p0.c.copy(), "rows": rows,
            "A": rows[:m], "C": rows[m:], "b": p0.b.copy(), "bounds": bounds,
            "lb": bounds[0, :n], "ub": bounds[1, :n], "q": q0.copy()}


def _load(buf: dict[str, np.ndarray], p: StepProblem, qk: np.ndarray, send_H: bool,
          send_g: bool) -> None:
    """Step ``p`` at posture ``qk`` into ``buf`` (:func:`_hot_buffers`), DAQP's bounds too."""
    n, e = p.n, p.n + p.m
    buf["q"][...], buf["A"][...], buf["b"][...] = qk, p.A, p.b
    buf["lb"][...], buf["ub"][...] = p.lb, p.ub
    bounds = buf["bounds"]
    bounds[:, n:e] = p.b
    if p.n_in:
        buf["C"][...] = p.C
        bounds[0, e:], bounds[1, e:] = p.l, p.u
    if send_H:
        buf["H"][...] = p.M
    if send_g:
        buf["g"][...] = p.c


def run_floor(setup: Setup, scheme: str, q: np.ndarray, problems: list[StepProblem]
              ) -> np.ndarray:
    """Per-step ns of: Pinocchio kinematics at ``q[k]`` + bare warm-started ProxSuite update
    and solve of ``problems[k]`` (ProxQP built on ``problems[0]`` with our settings; each step's
    data copied into one set of buffers before the clock starts)."""
    robot = setup.robot
    m, d = robot.model, pin.Data(robot.model)
    lid, rid, lwa = robot.left_frame_id, robot.right_frame_id, pin.LOCAL_WORLD_ALIGNED
    cjj, ufp, gfj = pin.computeJointJacobians, pin.updateFramePlacements, pin.getFrameJacobian
    opts = solver_options(PlannerConfig(scheme=scheme))
    solver = ProxSuiteSolver(**opts)
    qp = solver.qp_for(problems[0])
    qp.solve()
    upd, slv = qp.update, qp.solve
    send_H, send_g = scheme == "mke", scheme == "rmp"
    buf = _hot_buffers(problems[0], q[0])
    qk, A, b, lb, ub = buf["q"], buf["A"], buf["b"], buf["lb"], buf["ub"]
    H, g = (buf["H"] if send_H else None), (buf["g"] if send_g else None)
    crba = pin.crba
    clock = time.perf_counter_ns
    out = np.empty(len(problems) - 1, np.int64)
    for i, (qi, p) in enumerate(zip(q[1:len(problems)], problems[1:], strict=True)):
        _load(buf, p, qi, send_H, send_g)
        t0 = clock()
        cjj(m, d, qk)
        ufp(m, d)
        gfj(m, d, lid, lwa)
        gfj(m, d, rid, lwa)
        if send_H:  # MKE's inertia is Pinocchio work the scheme needs (its upper triangle)
            crba(m, d, qk)
        upd(H=H, g=g, A=A, b=b, l_box=lb, u_box=ub, update_preconditioner=False)
        slv()
        out[i] = clock() - t0
    return out


def _daqp_floor_workspace(scheme: str, q: np.ndarray, problems: list[StepProblem]):
    """The DAQP floors' shared set-up: hot buffers loaded with ``problems[0]`` at ``q[0]``, a
    DAQP workspace on them with our step's settings (solved once), its update mask (the rows
    and bounds; H for MKE, g for RMP) and whether H / g are sent each step."""
    from ..step.solvers.daqp_workspace import (
        UPDATE_D,
        UPDATE_M,
        UPDATE_RINV,
        UPDATE_V,
        DAQPWorkspace,
        equality_sense,
    )

    p0 = problems[0]
    send_H, send_g = scheme == "mke", scheme == "rmp"
    buf = _hot_buffers(p0, q[0])
    _load(buf, p0, q[0], True, True)
    ours = DAQPSolver(**solver_options(PlannerConfig(scheme=scheme, solver="daqp")))
    ws = DAQPWorkspace(buf["H"], buf["g"], buf["rows"], buf["bounds"][1], buf["bounds"][0],
                       equality_sense(p0.n, p0.m, p0.n_in), **ours.settings())  # our settings
    ws.solve()
    mask = (UPDATE_D | UPDATE_M | (UPDATE_RINV if send_H else 0)
            | (UPDATE_V if send_g else 0))
    return buf, ws, mask, send_H, send_g


def run_floor_daqp(setup: Setup, scheme: str, q: np.ndarray, problems: list[StepProblem]
                   ) -> np.ndarray:
    """Per-step ns of: the same Pinocchio kinematics at ``q[k]`` + a bare warm-started DAQP
    update + solve of ``problems[k]``: the floor of our DAQP step. One DAQP workspace
    (:class:`~mgddf_pin.step.solvers.daqp_workspace.DAQPWorkspace`, our settings) reads
    ``problems[0]``'s buffers ``A``, ``[lb | b]``, ``[ub | b]`` (each step's data copied into
    them before the clock starts); each step makes the two C calls our step makes, with its
    mask (the rows and bounds; H for MKE, g for RMP)."""
    robot = setup.robot
    m, d = robot.model, pin.Data(robot.model)
    lid, rid, lwa = robot.left_frame_id, robot.right_frame_id, pin.LOCAL_WORLD_ALIGNED
    cjj, ufp, gfj, crba = (pin.computeJointJacobians, pin.updateFramePlacements,
                           pin.getFrameJacobian, pin.crba)
    buf, ws, mask, send_H, send_g = _daqp_floor_workspace(scheme, q, problems)
    qk = buf["q"]
    update, work, qp, solve, res, result = ws.calls()
    clock = time.perf_counter_ns
    out = np.empty(len(problems) - 1, np.int64)
    for i, (qi, p) in enumerate(zip(q[1:len(problems)], problems[1:], strict=True)):
        _load(buf, p, qi, send_H, send_g)
        t0 = clock()
        cjj(m, d, qk)
        ufp(m, d)
        gfj(m, d, lid, lwa)
        gfj(m, d, rid, lwa)
        if send_H:
            crba(m, d, qk)
        update(mask, work, qp)
        solve(res, work)
        result.exitflag, result.iter  # noqa: B018 - read as our step reads them
        out[i] = clock() - t0
    return out


def run_core_floor(setup: Setup, scheme: str, q: np.ndarray, problems: list[StepProblem],
                   exitflags: np.ndarray | None = None) -> np.ndarray:
    """Per-step ns of the step's irreducible floor (issue 31): Pinocchio's two calls the
    fused step makes (``computeJointJacobians``, ``updateFramePlacements``; MKE also
    ``crba``) plus DAQP's C work on the QPs our DAQP run produced (their inequality rows
    too), made by one compiled call
    (:func:`~mgddf_pin.step.compiled.fused.daqp_core`: ``daqp_update_ldp`` + ``daqp_solve``
    through their addresses, as the fused step makes them) -- no Python between them, no
    frame Jacobians (the fused step computes the hands' rows from the joint Jacobians).
    ``exitflags`` (len(problems) - 1,) int, when given: DAQP's exit flag of each timed solve
    (> 0 solved, <= 0 not: an infeasible QP, whose detection the floor counts)."""
    from ..step.compiled.fused import daqp_core

    robot = setup.robot
    m, d = robot.model, pin.Data(robot.model)
    cjj, ufp, crba = pin.computeJointJacobians, pin.updateFramePlacements, pin.crba
    buf, ws, mask, send_H, send_g = _daqp_floor_workspace(scheme, q, problems)
    qk = buf["q"]
    update, solve, work, qp, res = ws.addresses()
    ip = np.array([update, mask, work, qp, solve, res, res + ws.result_offset("exitflag")],
                  np.int64)
    daqp_core(ip)
    clock = time.perf_counter_ns
    out = np.empty(len(problems) - 1, np.int64)
    for i, (qi, p) in enumerate(zip(q[1:len(problems)], problems[1:], strict=True)):
        _load(buf, p, qi, send_H, send_g)
        t0 = clock()
        if send_H:
            crba(m, d, qk)
        cjj(m, d, qk)
        ufp(m, d)
        flag = daqp_core(ip)
        out[i] = clock() - t0
        if exitflags is not None:
            exitflags[i] = flag
    del ws  # (after the last call through its addresses)
    return out


# ------------------------------------------------------------------------------------ pink
def pink_version() -> str | None:
    """Installed pin-pink version, or None when Pink cannot be imported."""
    try:
        import pink  # noqa: F401
    except ImportError:
        return None
    try:
        return importlib.metadata.version("pin-pink")
    except importlib.metadata.PackageNotFoundError:
        return "?"


def run_pink(setup: Setup, backend: str, orientation_cost: float = 0.0) -> dict:
    """The task with Pink and QP backend ``backend``; step times, excess, tracking, failures,
    orientation error [deg]. ``orientation_cost``: the FrameTasks' (their targets keep the
    start orientations)."""
    import pink
    from pink.limits import ConfigurationLimit, VelocityLimit
    from pink.tasks import FrameTask

    robot = setup.robot
    model = robot.model
    dt = setup.dt
    K = int(round(setup.duration / dt))
    t = np.arange(K + 1) * dt
    pdes, _ = setup.path.sample(t)  # (K+1, 2, 3)
    configuration = pink.Configuration(model, model.createData(), robot.configuration(setup.q0))
    tasks = [FrameTask(robot.left_frame, position_cost=1.0, orientation_cost=orientation_cost),
             FrameTask(robot.right_frame, position_cost=1.0, orientation_cost=orientation_cost)]
    for task in tasks:
        task.set_target_from_configuration(configuration)
    targets = [task.transform_target_to_world for task in tasks]
    limits = [ConfigurationLimit(model), VelocityLimit(model, robot.qd_max)]
    zero = np.zeros(model.nv)
    lid, rid = robot.left_frame_id, robot.right_frame_id
    Q = np.empty((K + 1, model.nq))
    P = np.empty((K + 1, 2, 3))
    R = np.empty((K + 1, 2, 3, 3))
    Q[0] = configuration.q
    P[0] = configuration.data.oMf[lid].translation, configuration.data.oMf[rid].translation
    R[0] = configuration.data.oMf[lid].rotation, configuration.data.oMf[rid].rotation
    step_ns = np.empty(K, np.int64)
    failures = 0
    clock = time.perf_counter_ns
    for k in range(K):
        t0 = clock()
        targets[0].translation = pdes[k + 1, 0]
        targets[1].translation = pdes[k + 1, 1]
        try:
            velocity = pink.solve_ik(configuration, tasks, dt, solver=backend, limits=limits)
        except Exception:  # noqa: BLE001 - Pink's and the backends' errors alike
            failures += 1
            velocity = zero
        configuration.integrate_inplace(velocity, dt)
        step_ns[k] = clock() - t0
        Q[k + 1] = configuration.q
        data = configuration.data
        P[k + 1] = data.oMf[lid].translation, data.oMf[rid].translation
        R[k + 1] = data.oMf[lid].rotation, data.oMf[rid].rotation
    # angles of continuous joints are not compared; position limits are what matters
    q_arm = Q if robot._identity else Q[:, robot._idx_q]
    return {"step_ns": step_ns, "failures": failures, **peer_scores(robot, q_arm, P, pdes, R)}


# ------------------------------------------------------------------------------------ collision
def run_pink_collision(task_path: str, backend: str, rows: int) -> dict:
    """The hands-cross task with Pink, position ``FrameTask``s, Configuration and Velocity
    limits and a ``SelfCollisionBarrier`` on the controller's collision model (module doc)."""
    import pink
    from pink.barriers import SelfCollisionBarrier
    from pink.limits import ConfigurationLimit, VelocityLimit
    from pink.tasks import FrameTask

    from ..io.taskfile import load_task
    from ..step.limits.collision import CollisionModel

    s = load_task(task_path).setup()
    cfg, robot = s.config, s.robot
    cm = CollisionModel(robot, cfg.collision_ignore)
    cm.start_check(s.q0, warn=False)
    gm = cm.geom_model.copy()
    gm.removeAllCollisionPairs()
    for i, k in cm.pairs:
        gm.addCollisionPair(pin.CollisionPair(int(i), int(k)))
    gd = pin.GeometryData(gm)
    model, dt = robot.model, cfg.dt
    K = int(round(s.duration / dt))
    pdes, _ = s.path.sample(np.arange(K + 1) * dt)
    conf = pink.Configuration(model, model.createData(), robot.configuration(s.q0),
                              collision_model=gm, collision_data=gd)
    tasks = [FrameTask(robot.left_frame, position_cost=1.0, orientation_cost=0.0),
             FrameTask(robot.right_frame, position_cost=1.0, orientation_cost=0.0)]
    for task in tasks:
        task.set_target_from_configuration(conf)
    targets = [task.transform_target_to_world for task in tasks]
    limits = [ConfigurationLimit(model), VelocityLimit(model, robot.qd_max)]
    barrier = SelfCollisionBarrier(min(rows, len(cm.pairs)),
                                   gain=cfg.collision_gain / (cfg.influence_distance
                                                              - cfg.security_distance),
                                   d_min=cfg.security_distance)
    Q = np.empty((K + 1, model.nq))
    Q[0] = conf.q
    P = np.empty((K + 1, 2, 3))
    lid, rid = robot.left_frame_id, robot.right_frame_id
    P[0] = conf.data.oMf[lid].translation, conf.data.oMf[rid].translation
    step_ns, failures, clock = np.empty(K, np.int64), 0, time.perf_counter_ns
    for k in range(K):
        t0 = clock()
        targets[0].translation = pdes[k + 1, 0]
        targets[1].translation = pdes[k + 1, 1]
        try:
            v = pink.solve_ik(conf, tasks, dt, solver=backend, limits=limits,
                              barriers=[barrier])
        except Exception:  # noqa: BLE001 - Pink's and the backends' errors alike
            failures += 1
            v = np.zeros(model.nv)
        conf.integrate_inplace(v, dt)
        step_ns[k] = clock() - t0
        Q[k + 1] = conf.q
        P[k + 1] = conf.data.oMf[lid].translation, conf.data.oMf[rid].translation
    q_arm = Q if robot._identity else Q[:, robot._idx_q]
    return {"step_ns": step_ns, "failures": failures, **peer_scores(robot, q_arm, P, pdes),
            "min_distance_m": cm.min_distance(q_arm)}


def run_collision_bench(rounds: int = 3, warmup: int = 200, pink: bool = True,
                        task_path: str | None = None) -> dict:
    """Step times of the hands-cross task: ours without / with the dampers (ProxSuite, DAQP),
    Pink with its SelfCollisionBarrier (proxqp, daqp); interleaved rounds, medians [us]."""
    from dataclasses import replace

    from ..io.taskfile import load_task
    from ..model.robot import ROBOTS_DIR
    from ..step.limits.collision import MAX_ROWS

    task_path = task_path or str(ROBOTS_DIR / "hands_cross.toml")
    s = load_task(task_path).setup()
    variants = {"ours, no collision": replace(s.config, collision=False),
                "ours + dampers, proxsuite": replace(s.config, collision=True),
                "ours + dampers, daqp": replace(s.config, collision=True, solver="daqp")}
    backends = PINK_BACKENDS if pink and pink_version() is not None else ()
    times: dict[str, list[np.ndarray]] = {k: [] for k in [*variants,
                                                         *(f"Pink + {b}" for b in backends)]}
    info: dict[str, dict] = {}
    for _ in range(rounds):
        for name, cfg in variants.items():
            traj = Planner(s.robot, s.goal_lower, s.goal_upper, cfg).run(
                s.path, s.q0, duration=s.duration)
            times[name].append(traj.step_us[warmup:])
            m = traj.metrics()
            info[name] = {"tracking_error_m": m.max_tracking_error_m,
                          "limit_excess_deg": m.max_limit_excess_deg,
                          "relaxed": m.relaxed_steps, "failures": m.budget_hits,
                          "min_distance_m": traj.meta["min_collision_distance_m"]}
        for bk in backends:
            res = run_pink_collision(task_path, bk, MAX_ROWS)
            times[f"Pink + {bk}"].append(res.pop("step_ns")[warmup:] / 1e3)
            info[f"Pink + {bk}"] = {**res, "relaxed": 0}
    rows = {}
    for name, ts in times.items():
        a = np.concatenate(ts)
        p50, p90 = np.percentile(a, [50, 90])
        rows[name] = {"median_us": float(p50), "p90_us": float(p90), **info[name]}
    return {"task": task_path, "rounds": rounds, "rows": rows}


def format_collision_table(res: dict) -> str:
    lines = [f"task: {res['task']} ({res['rounds']} rounds)", "",
             f"{'step':30s}{'median':>8s}{'p90':>8s}{'min dist':>10s}{'track err':>11s}"
             f"{'limit exc.':>11s}{'relaxed':>8s}{'failed':>7s}",
             f"{'':30s}{'[us]':>8s}{'[us]':>8s}{'[mm]':>10s}{'[mm]':>11s}{'[deg]':>11s}"]
    for name, r in res["rows"].items():
        d = r["min_distance_m"]
        lines.append(f"{name:30s}{r['median_us']:8.1f}{r['p90_us']:8.1f}"
                     f"{(d * 1e3 if d is not None else float('nan')):10.2f}"
                     f"{r['tracking_error_m'] * 1e3:11.3g}{r['limit_excess_deg']:11.3g}"
                     f"{r['relaxed']:8d}{r['failures']:7d}")
    return "\n".join(lines)


# ------------------------------------------------------------------------------------ torso
TORSO_TASKS = ("talos_task.toml", "talos_reach.toml")  # the ball catch; the forward reach


def run_torso_bench(rounds: int = 3, warmup: int = 200) -> dict:
    """Talos with its torso on (``--torso auto``: torso_1, torso_2 and the arms, n = 16) beside
    the arms alone (n = 14), ProxSuite and DAQP, MVN, on the ball catch of
    ``robots/talos_task.toml`` (both track it: the same work) and the forward reach of
    ``robots/talos_reach.toml`` (the arms alone relax and miss); interleaved rounds, medians
    [us]. ``fused``: whether the step ran fused (:mod:`mgddf_pin.step.compiled.fused`) or
    fell back to the interpreted step. ``torso_over_arms``: the ball catch's step with the
    torso over the step without, per solver."""
    from dataclasses import replace

    from ..io.taskfile import load_task
    from ..model.robot import ROBOTS_DIR
    from ..step.controller import Controller

    setups = {}
    for task_name in TORSO_TASKS:
        for torso in ("off", "auto"):
            task = load_task(ROBOTS_DIR / task_name)
            task.robot.torso = torso
            setups[(task_name, torso)] = task.setup()
    variants = {}
    for (task_name, torso), s in setups.items():
        for solver in ORIENT_SOLVERS:
            label = (f"{task_name.removesuffix('.toml')}, "
                     f"{'torso on' if torso == 'auto' else 'arms only'}, {solver}")
            variants[label] = (s, replace(s.config, solver=solver), task_name, torso, solver)
    times: dict[str, list[np.ndarray]] = {k: [] for k in variants}
    info: dict[str, dict] = {}
    for name, (s, cfg, task_name, _torso, solver) in variants.items():  # fused or not
        ctrl = Controller(s.robot, s.goal_lower, s.goal_upper, cfg, duration=s.duration)
        ctrl.reset(s.q0)
        for k in range(2):
            p, v = s.path.sample(k * cfg.dt)
            ctrl.step(k * cfg.dt, s.q0, p, v)
        info[name] = {"task": task_name, "torso": list(s.robot.torso_names), "solver": solver,
                      "dof": s.robot.n, "fused": ctrl._fused_step is not None}
    for _ in range(rounds):
        for name, (s, cfg, *_rest) in variants.items():
            traj = Planner(s.robot, s.goal_lower, s.goal_upper, cfg).run(
                s.path, s.q0, duration=s.duration)
            times[name].append(traj.step_us[warmup:])
            m = traj.metrics()
            info[name].update(tracking_error_m=m.max_tracking_error_m,
                              limit_excess_deg=m.max_limit_excess_deg,
                              band_excess_deg=m.max_band_excess_deg,
                              relaxed=m.relaxed_steps, failures=m.budget_hits)
    rows = {}
    for name, ts in times.items():
        a = np.concatenate(ts)
        p50, p90 = np.percentile(a, [50, 90])
        rows[name] = {"median_us": float(p50), "p90_us": float(p90), **info[name]}

    def med(task_name: str, torso: str, solver: str) -> float:
        return next(r["median_us"] for r in rows.values() if r["task"] == task_name
                    and bool(r["torso"]) == (torso == "auto") and r["solver"] == solver)

    ratio = {sv: med(TORSO_TASKS[0], "auto", sv) / med(TORSO_TASKS[0], "off", sv)
             for sv in ORIENT_SOLVERS}
    return {"robot": "talos", "rounds": rounds, "warmup": warmup, "rows": rows,
            "torso_over_arms": ratio}


def format_torso_table(res: dict) -> str:
    """The result of :func:`run_torso_bench` as a plain-text table."""
    lines = [f"Talos, torso on (--torso auto) and arms only; MVN, {res['rounds']} interleaved "
             f"rounds, first {res['warmup']} steps of each run dropped", "",
             f"{'step':40s}{'DOF':>4s}{'fused':>6s}{'median':>8s}{'p90':>8s}{'track err':>11s}"
             f"{'limit exc.':>11s}{'relaxed':>8s}",
             f"{'':40s}{'':>10s}{'[us]':>8s}{'[us]':>8s}{'[mm]':>11s}{'[deg]':>11s}"]
    for name, r in res["rows"].items():
        lines.append(f"{name:40s}{r['dof']:4d}{'yes' if r['fused'] else 'no':>6s}"
                     f"{r['median_us']:8.1f}{r['p90_us']:8.1f}"
                     f"{r['tracking_error_m'] * 1e3:11.3g}{r['limit_excess_deg']:11.3g}"
                     f"{r['relaxed']:8d}")
    lines.append("")
    lines.append("torso on / arms only, ball catch (medians): " + ", ".join(
        f"{sv} {r:.2f}x" for sv, r in res["torso_over_arms"].items()))
    return "\n".join(lines)


# ------------------------------------------------------------------------------ collision cost
CROSS_TASKS = {"baxter": 0.55, "talos": 0.45}  # the presets' crossings (tests/test_collision)
CROSS_DURATION = 3.0  # [s]
SCALING_BINS = ((0, 0), (1, 2), (3, 5), (6, 10), (11, 20), (21, 10**9))  # pairs with a row


def crossing_setup(name: str, torso: str = "off"):
    """The hands of preset ``name`` (``baxter``, ``talos``) driven through each other:
    ``tests/test_collision.py``'s crossing (each hand ``CROSS_TASKS[name]`` m across, in
    2.5 s, 3 s in all), with the torso ``torso`` (``off`` | ``auto``); the task's set-up
    (:meth:`.Task.setup`)."""
    from ..io.taskfile import parse_task
    from ..model.robot import ROBOTS_DIR

    c = CROSS_TASKS[name]
    return parse_task({"robot": {"name": name, "torso": torso}, "trajectory": {
        "kind": "waypoints", "times": [2.5], "left": [[0.1, -c, 0.03]],
        "right": [[0.1, c, -0.03]], "duration": CROSS_DURATION}}, ROBOTS_DIR).setup()


def timed_steps(s, cfg) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A closed loop of :meth:`.Controller.step` on set-up ``s`` with config ``cfg`` (``q <-
    q + dt qd``, as the planner integrates): per step its ns, how many pairs had a damper
    row (:attr:`.CollisionLimit.pairs_with_rows`; 0 without the limit) and whether it was
    relaxed (``info.relaxed``)."""
    from ..step.controller import Controller

    ctrl = Controller(s.robot, s.goal_lower, s.goal_upper, cfg, duration=s.duration)
    ctrl.reset(s.q0)
    dt, n = cfg.dt, s.robot.n
    K = int(round(s.duration / dt))
    P, V = s.path.sample(np.arange(K) * dt)
    q, qd = s.q0.copy(), np.empty(n)
    ns, rows = np.empty(K, np.int64), np.zeros(K, np.int64)
    relaxed = np.zeros(K, bool)
    lim, step, clock, info = ctrl.collision, ctrl.step, time.perf_counter_ns, ctrl.info
    for k in range(K):
        t, p_k, v_k = k * dt, P[k], V[k]  # (the path's rows: the loop's, not timed)
        t0 = clock()
        step(t, q, p_k, v_k, out=qd)
        ns[k] = clock() - t0
        if lim is not None:
            rows[k] = lim.pairs_with_rows
        relaxed[k] = info.relaxed
        q += dt * qd
    return ns, rows, relaxed


def recorded_run(s, cfg: PlannerConfig) -> tuple[Any, list[StepProblem]]:
    """One planner run of set-up ``s`` (a task's :meth:`.Task.setup`) with ``cfg``, its QPs
    recorded (``problem_log``): ``(trajectory, problems)``, what a core floor replays."""
    log: list[StepProblem] = []
    traj = Planner(s.robot, s.goal_lower, s.goal_upper, cfg).run(s.path, s.q0, problem_log=log)
    return traj, log


FILED_CORE_FLOOR_US = 2.35  # [us] the ball catch's core floor on the host issue 31 was filed on


def run_collision_targets(rounds: int = 3, warmup: int = 200,
                          duration: float = humanoid.BALL_CATCH_DURATION) -> dict:
    """Issue 31's targets in one run, interleaved rounds, medians [us]: the ball catch's MVN
    step with and without the dampers (DAQP, ProxSuite), the Baxter and Talos crossings with
    the dampers (DAQP). Returns the medians, the ratios and the JSON keys
    ``collision_ratio`` (DAQP, with / without), ``collision_ratio_proxsuite``,
    ``baxter_cross_us``, ``talos_cross_us``, and per crossing (``crossing_paths``) the share
    of relaxed steps and the medians of the relaxed and the other steps: a crossing's median
    lies where the faster kind ends, and moves between the two with the share.

    The crossings' targets are microseconds of the host the issue was filed on, where the ball
    catch's core floor (:func:`run_core_floor`) was ``FILED_CORE_FLOOR_US``; so the ball
    catch's core floor is timed in the same rounds (``ball_catch_core_floor_us``), and each
    crossing's median over it (``baxter_cross_over_core_floor``, ``talos_cross_over_core_floor``)
    is compared with the targets over that floor (15 / 2.35 = 6.4x, 30 / 2.35 = 12.8x): the
    same targets, in a unit the host's speed does not move. Beside each crossing, in the same
    rounds, its own core floor (on the postures and QPs of one recorded DAQP run of it, rows
    included): Pinocchio's two calls plus DAQP's C work on each step's QP as the step left it
    (for a relaxed step the hard QP DAQP finds infeasible, which the step itself mostly proves
    infeasible by a certificate instead; its relaxed QP is not counted), so
    no distance, verify or relaxation: ``cross_core_floor_us`` (medians) and
    ``cross_over_own_floor`` (crossing / its floor)."""
    from dataclasses import replace

    setup = make_setup(duration)
    crossings = {name: crossing_setup(name) for name in CROSS_TASKS}
    variants = {f"ball catch, {sv}, {'dampers' if col else 'no collision'}": (sv, col)
                for sv in ORIENT_SOLVERS for col in (False, True)}
    times: dict[str, list[np.ndarray]] = {k: [] for k in variants}
    relaxed: dict[str, list[np.ndarray]] = {name: [] for name in crossings}
    for name in crossings:
        times[f"{name} crossing, daqp, dampers"] = []
    # the ball catch's DAQP step and each crossing's, recorded once: their floors' postures
    # and QPs (the ball catch's as the main bench's core floor: no collision rows)
    ball_log: list[StepProblem] = []
    ball_traj, _wall = run_ours(setup, "mvn", problem_log=ball_log, solver="daqp")
    times["ball catch, daqp, core floor"] = []
    recorded = {}
    for name, cs in crossings.items():
        cfg = replace(cs.config, collision=True, solver="daqp")
        traj, log = recorded_run(cs, cfg)
        recorded[name] = (cfg.scheme, traj.q, log)
        times[f"{name} crossing, daqp, core floor"] = []
    for _ in range(rounds):
        for key, (sv, col) in variants.items():
            traj, _wall = run_ours(setup, "mvn", solver=sv, collision=col)
            times[key].append(traj.step_us[warmup:])
        ns = run_core_floor(setup, "mvn", ball_traj.q, ball_log)
        times["ball catch, daqp, core floor"].append(ns[warmup:] / 1e3)
        for name, cs in crossings.items():
            ns, _rows, rx = timed_steps(cs, replace(cs.config, collision=True, solver="daqp"))
            times[f"{name} crossing, daqp, dampers"].append(ns[warmup:] / 1e3)
            relaxed[name].append(rx[warmup:])
            ns = run_core_floor(cs, *recorded[name])
            times[f"{name} crossing, daqp, core floor"].append(ns[warmup:] / 1e3)
    paths = {}  # a crossing's median falls where its unrelaxed steps end: both, apart
    for name in crossings:
        us = np.concatenate(times[f"{name} crossing, daqp, dampers"])
        rx = np.concatenate(relaxed[name])
        paths[name] = {"relaxed_share": float(rx.mean()),
                       "relaxed_us": float(np.median(us[rx])) if rx.any() else math.nan,
                       "unrelaxed_us": float(np.median(us[~rx])) if not rx.all() else math.nan}
    med = {k: float(np.median(np.concatenate(v))) for k, v in times.items()}
    p90 = {k: float(np.percentile(np.concatenate(v), 90)) for k, v in times.items()}
    floor = med["ball catch, daqp, core floor"]
    ratio = med["ball catch, daqp, dampers"] / med["ball catch, daqp, no collision"]
    ratio_px = (med["ball catch, proxsuite, dampers"]
                / med["ball catch, proxsuite, no collision"])
    return {"median_us": med, "p90_us": p90, "collision_ratio": ratio,
            "collision_ratio_proxsuite": ratio_px,
            "baxter_cross_us": med["baxter crossing, daqp, dampers"],
            "talos_cross_us": med["talos crossing, daqp, dampers"],
            "ball_catch_core_floor_us": floor,
            "baxter_cross_over_core_floor": med["baxter crossing, daqp, dampers"] / floor,
            "talos_cross_over_core_floor": med["talos crossing, daqp, dampers"] / floor,
            "cross_core_floor_us": {name: med[f"{name} crossing, daqp, core floor"]
                                    for name in crossings},
            "cross_over_own_floor": {name: med[f"{name} crossing, daqp, dampers"]
                                     / med[f"{name} crossing, daqp, core floor"]
                                     for name in crossings},
            "crossing_paths": paths,
            "targets": {"collision_ratio": 2.0, "collision_ratio_proxsuite": 1.5,
                        "baxter_cross_us": 15.0, "talos_cross_us": 30.0,
                        "baxter_cross_over_core_floor": 15.0 / FILED_CORE_FLOOR_US,
                        "talos_cross_over_core_floor": 30.0 / FILED_CORE_FLOOR_US}}


def run_collision_scaling(warmup: int = 200) -> dict:
    """How the DAQP MVN step's cost grows (issue 31 item 4): on the embedded humanoid's
    hands-cross task and the Baxter and Talos crossings (Talos also with its torso, n = 16),
    without and with the dampers, the
    robot's controlled joints and kept pairs, the medians [us], and the step's median by the
    number of pairs that had a damper row that step (``SCALING_BINS``)."""
    from dataclasses import replace

    from ..io.taskfile import load_task
    from ..model.robot import ROBOTS_DIR
    from ..step.limits.collision import checked_pairs_model

    tasks = {"humanoid": load_task(ROBOTS_DIR / "hands_cross.toml").setup()}
    tasks.update({name: crossing_setup(name) for name in CROSS_TASKS})
    tasks["talos+torso"] = crossing_setup("talos", torso="auto")
    robots, by_rows = {}, {}
    for name, s in tasks.items():
        off, _, _ = timed_steps(s, replace(s.config, collision=False, solver="daqp"))
        ns, rows, _ = timed_steps(s, replace(s.config, collision=True, solver="daqp"))
        ns, rows, off = ns[warmup:] / 1e3, rows[warmup:], off[warmup:] / 1e3
        cm = checked_pairs_model(s.robot, s.config.collision_ignore, s.q0)
        robots[name] = {"joints": s.robot.n, "pairs": 0 if cm is None else len(cm.index),
                        "no_collision_us": float(np.median(off)),
                        "dampers_us": float(np.median(ns)),
                        "max_pairs_with_rows": int(rows.max()) if rows.size else 0}
        for lo, hi in SCALING_BINS:
            sel = (rows >= lo) & (rows <= hi)
            if sel.any():
                by_rows.setdefault(f"{lo}-{hi}" if hi < 10**9 else f">={lo}", {})[name] = {
                    "median_us": float(np.median(ns[sel])), "steps": int(sel.sum())}
    return {"robots": robots, "by_pairs_with_rows": by_rows}


def format_collision_targets(res: dict) -> str:
    """:func:`run_collision_targets`'s and :func:`run_collision_scaling`'s tables."""
    t = res["targets"]
    lines = ["", "collision rows at the step's speed (issue 31; DAQP unless named)",
             f"{'step':36s}{'median':>8s}{'p90':>8s}", f"{'':36s}{'[us]':>8s}{'[us]':>8s}"]
    for k, v in t["median_us"].items():
        lines.append(f"{k:36s}{v:8.1f}{t['p90_us'][k]:8.1f}")
    g = t["targets"]
    lines.append(
        f"ball catch, dampers / none: DAQP {t['collision_ratio']:.2f}x (target <= "
        f"{g['collision_ratio']:g}x), ProxSuite {t['collision_ratio_proxsuite']:.2f}x "
        f"(<= {g['collision_ratio_proxsuite']:g}x); Baxter crossing {t['baxter_cross_us']:.1f}"
        f" us (<= {g['baxter_cross_us']:g}); Talos crossing {t['talos_cross_us']:.1f} us "
        f"(<= {g['talos_cross_us']:g})")
    if "ball_catch_core_floor_us" in t:
        lines.append(
            f"in units of the ball catch's core floor ({t['ball_catch_core_floor_us']:.2f} us "
            f"here, {FILED_CORE_FLOOR_US:g} us where the targets were set): Baxter crossing "
            f"{t['baxter_cross_over_core_floor']:.2f}x (<= "
            f"{g['baxter_cross_over_core_floor']:.1f}x), Talos crossing "
            f"{t['talos_cross_over_core_floor']:.2f}x (<= "
            f"{g['talos_cross_over_core_floor']:.1f}x)")
        lines.append("crossings / their own core floor (Pinocchio's two calls + DAQP's C work "
                     "on each step's QP, medians): " + ", ".join(
                         f"{name.capitalize()} {r:.2f}x"
                         for name, r in t["cross_over_own_floor"].items()))
    for name, c in t.get("crossing_paths", {}).items():
        lines.append(f"{name} crossing: {100 * c['relaxed_share']:.0f} % of the steps relaxed "
                     f"(median {c['relaxed_us']:.1f} us: the relaxed QP, corrective rows), "
                     f"the others' median "
                     f"{c['unrelaxed_us']:.1f} us")
    sc = res.get("scaling")
    if sc:
        lines += ["", f"{'robot':12s}{'joints':>7s}{'pairs':>7s}{'no coll.':>10s}"
                      f"{'dampers':>9s}{'most rows':>10s}",
                  f"{'':12s}{'':>7s}{'':>7s}{'[us]':>10s}{'[us]':>9s}{'[pairs]':>10s}"]
        for name, r in sc["robots"].items():
            lines.append(f"{name:12s}{r['joints']:7d}{r['pairs']:7d}{r['no_collision_us']:10.1f}"
                         f"{r['dampers_us']:9.1f}{r['max_pairs_with_rows']:10d}")
        names = list(sc["robots"])
        lines += ["", "step median [us] by pairs with a damper row that step (steps):",
                  f"{'pairs':>8s}" + "".join(f"{n:>18s}" for n in names)]
        for b, per in sc["by_pairs_with_rows"].items():
            cells = "".join(f"{per[n]['median_us']:10.1f} ({per[n]['steps']:5d})" if n in per
                            else f"{'-':>18s}" for n in names)
            lines.append(f"{b:>8s}{cells}")
    return "\n".join(lines)


# ------------------------------------------------------------------------------------ scene
def far_scene(count: int = 20, table: bool = True) -> list:
    """``count`` primitive obstacles about the embedded humanoid (issue 30's cost case): the
    table of ``robots/table_reach.toml`` (3 cm under the hands: inside ``d_i`` at every step,
    its rows written, not in the way; left out with ``table=False``) and the others 1.5 to
    3 m away (boxes, spheres, capsules, cylinders, a third of them moving at up to 0.2 m/s;
    seeded)."""
    from ..step.limits.obstacles import Obstacle

    rng = np.random.default_rng(30)
    out = [Obstacle("table", "box", [0.8, 1.2, 0.04], [0.72, 0.0, 0.1705])] if table else []
    shapes = [("box", [0.3, 0.2, 0.1]), ("sphere", [0.1]), ("capsule", [0.05, 0.3]),
              ("cylinder", [0.08, 0.2])]
    for i in range(count - len(out)):
        shape, size = shapes[i % 4]
        u = rng.normal(size=3)
        p = u / np.linalg.norm(u) * rng.uniform(1.5, 3.0)
        vel = rng.uniform(-0.2, 0.2, 3).tolist() if i % 3 == 0 else None
        out.append(Obstacle(f"far_{i}", shape, size, p.tolist(),
                            rng.uniform(-np.pi, np.pi, 3).tolist(), velocity=vel))
    return out


def run_scene_bench(rounds: int = 3, warmup: int = 200, duration: float = 18.0) -> dict:
    """Step times of the ball catch without a scene, with the obstacles' rows against
    :func:`far_scene`'s 20 obstacles (a table under the hands, 19 far: the broad phase skips
    those without a distance call), and with the scene but ``--obstacles off`` (the rows'
    cost alone), each with the self-collision rows off and on; ProxSuite and DAQP;
    interleaved rounds, medians [us], the ratios to the same step without a scene, and what
    a computed pair costs
    (``us_per_pair``: the step's extra median over the mean number of pairs coal computed a
    step)."""
    from dataclasses import replace

    from ..io.taskfile import load_task
    from ..model.robot import ROBOTS_DIR

    task = load_task(ROBOTS_DIR / "ball_catch.toml")
    task.trajectory.duration = float(duration)
    s = task.setup()
    scene, far = far_scene(), far_scene(table=False)
    variants = {}
    for sv in ("proxsuite", "daqp"):
        for col in (False, True):
            cfg = replace(s.config, solver=sv, collision=col)
            tag = f"{sv}{', self-collision' if col else ''}"
            variants[f"{tag}: no scene"] = (cfg, ())
            variants[f"{tag}: 20 far obstacles"] = (cfg, far)
            variants[f"{tag}: 20 obstacles"] = (cfg, scene)
            variants[f"{tag}: 20 obstacles, rows off"] = (
                replace(cfg, obstacle_avoidance=False), scene)
    times: dict[str, list[np.ndarray]] = {k: [] for k in variants}
    info: dict[str, dict] = {}
    for _ in range(rounds):
        for name, (cfg, obstacles) in variants.items():
            planner = Planner(s.robot, s.goal_lower, s.goal_upper, cfg, obstacles)
            traj = planner.run(s.path, s.q0, duration=s.duration)
            times[name].append(traj.step_us[warmup:])
            m = traj.metrics()
            info[name] = {"tracking_error_m": m.max_tracking_error_m,
                          "limit_excess_deg": m.max_limit_excess_deg,
                          "relaxed": m.relaxed_steps,
                          "min_obstacle_distance_m": traj.meta.get("min_obstacle_distance_m"),
                          "pairs_per_step": traj.meta.get("obstacle_pairs_computed", 0)
                          / max(traj.meta["steps"], 1)}
    rows = {}
    for name, ts in times.items():
        a = np.concatenate(ts)
        p50, p90 = np.percentile(a, [50, 90])
        rows[name] = {"median_us": float(p50), "p90_us": float(p90), **info[name]}
    for name, r in rows.items():
        base = rows[name.split(":")[0] + ": no scene"]["median_us"]
        r["over_no_scene"] = r["median_us"] / base
        pairs = r["pairs_per_step"]
        r["us_per_pair"] = ((r["median_us"] - base) / pairs if pairs > 0 else None)
    return {"task": "robots/ball_catch.toml", "obstacles": len(scene), "rounds": rounds,
            "duration_s": float(duration), "rows": rows}


def format_scene_table(res: dict) -> str:
    lines = [f"task: {res['task']} with {res['obstacles']} obstacles, {res['duration_s']:g} s "
             f"({res['rounds']} rounds)", "",
             f"{'step':48s}{'median':>8s}{'p90':>8s}{'ratio':>7s}{'pairs':>7s}{'min dist':>10s}"
             f"{'relaxed':>8s}",
             f"{'':48s}{'[us]':>8s}{'[us]':>8s}{'':>7s}{'/step':>7s}{'[mm]':>10s}"]
    for name, r in res["rows"].items():
        d = r["min_obstacle_distance_m"]
        lines.append(f"{name:48s}{r['median_us']:8.1f}{r['p90_us']:8.1f}"
                     f"{r['over_no_scene']:7.2f}{r['pairs_per_step']:7.2f}"
                     f"{(d * 1e3 if d is not None else float('nan')):10.2f}{r['relaxed']:8d}")
    return "\n".join(lines)


# ------------------------------------------------------------------------------------ bench
def machine() -> dict[str, str | int]:
    """CPU model name (``lscpu``) and core count."""
    name = platform.processor() or platform.machine()
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=5).stdout
        for line in out.splitlines():
            if line.startswith("Model name:"):
                name = line.split(":", 1)[1].strip()
    except (OSError, subprocess.SubprocessError):
        pass
    import os
    return {"cpu": name, "cores": os.cpu_count() or 0}


def versions() -> dict[str, str]:
    out = {"python": platform.python_version(), "numpy": np.__version__,
           "pinocchio": pin.__version__}
    for dist in ("proxsuite", "pin-pink", "daqp", "qpsolvers"):
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            pass
    return out


def run_bench(duration: float = humanoid.BALL_CATCH_DURATION, rounds: int = 3,
              warmup: int = 200, pink: bool = True, log=None, placo: bool = True,
              placo_python: str | None = None) -> dict:
    """Run every row ``rounds`` times, interleaved; return the result dictionary.

    duration [s]; warmup: steps dropped at the start of every run; pink / placo: False skips
    those rows; placo_python: PlaCo's interpreter (default:
    :func:`~mgddf_pin.commands.placo_row.find_placo_python`; the row is skipped when there is none).
    """
    def say(msg: str) -> None:
        if log is not None:
            print(msg, file=log, flush=True)

    python = placo_row.find_placo_python(placo_python) if placo else None
    placo_info: dict[str, Any] = {"python": python, "skipped": None}
    if not placo:
        placo_info["skipped"] = "--no-placo"
    elif python is None:
        placo_info["skipped"] = f"no PlaCo python found: {placo_row.SETUP_HINT}"
        say(f"PlaCo row skipped ({placo_info['skipped']})")
    setup = make_setup(duration)
    short = make_setup(min(1.0, duration))
    if python is not None:  # warm-up first: a python without PlaCo fails before the long runs
        warm = placo_row.run_placo(short, python, 1)
        placo_info.update(version=warm["version"], pin_version=warm["pin_version"],
                          world_frame_error_m=warm["world_frame_error_m"])
    have_pink = pink and pink_version() is not None
    backends = PINK_BACKENDS if have_pink else ()
    if have_pink:
        import qpsolvers
        backends = tuple(b for b in PINK_BACKENDS if b in qpsolvers.available_solvers)
    rows: dict[str, Row] = {}
    for s in SCHEMES:
        rows[f"ours:{s}"] = Row(f"ours {s.upper()}")
    for s in SCHEMES:
        rows[f"daqp:{s}"] = Row(f"ours {s.upper()} DAQP")
    for sv in ORIENT_SOLVERS:
        rows[f"orient:{sv}"] = Row(f"ours MVN soft orientation {sv}")
    for sv in ORIENT_SOLVERS:
        rows[f"collision:{sv}"] = Row(f"ours MVN collision rows {sv}")
    for sv in ORIENT_SOLVERS:
        rows[f"interp:{sv}"] = Row(f"ours MVN interpreted {sv}")
    for s in SCHEMES:
        rows[f"floor:{s}"] = Row(f"floor {s.upper()}")
    for s in SCHEMES:
        rows[f"floordaqp:{s}"] = Row(f"floor {s.upper()} DAQP")
    for s in SCHEMES:
        rows[f"corefloor:{s}"] = Row(f"core floor {s.upper()}")
    for bk in backends:
        rows[f"pink:{bk}"] = Row(f"Pink {bk}")
    if python is not None:
        rows["placo:placo"] = Row(f"PlaCo {placo_info['version']}")
    for bk in backends:
        rows[f"pinkorient:{bk}"] = Row(f"Pink {bk} orientation_cost 1")

    # the QPs our runs produce (deterministic: the same in every round), recorded once
    problems, qs = {}, {}
    for s in SCHEMES:
        log_s: list[StepProblem] = []
        traj, _ = run_ours(setup, s, problem_log=log_s)
        problems[s], qs[s] = log_s, traj.q
    problems_daqp, qs_daqp = {}, {}
    for s in SCHEMES:
        log_s = []
        traj, _ = run_ours(setup, s, problem_log=log_s, solver="daqp")
        problems_daqp[s], qs_daqp[s] = log_s, traj.q
    # warm-up: one short run of every row (PlaCo's: above)
    for s in SCHEMES:
        run_ours(short, s)
        run_ours(short, s, solver="daqp")
    for sv in ORIENT_SOLVERS:
        run_ours(short, "mvn", solver=sv, **ORIENT_CONFIG)
        run_ours(short, "mvn", solver=sv, collision=True)
        run_ours(short, "mvn", solver=sv, compiled=False)
    for bk in backends:
        run_pink(short, bk)
        run_pink(short, bk, PINK_ORIENTATION_COST)

    def record(row: Row, traj, wall: float) -> None:
        row.step_us.append(traj.step_us[warmup:])
        row.wall_s.append(wall)
        m = traj.metrics()
        row.limit_excess_deg = max(row.limit_excess_deg, m.max_limit_excess_deg)
        row.tracking_error_m = max(row.tracking_error_m, m.max_tracking_error_m)
        row.relaxed = max(row.relaxed, m.relaxed_steps)
        row.orientation_error_deg = max(row.orientation_error_deg,
                                        m.max_orientation_error_deg or 0.0)

    for r in range(rounds):
        say(f"round {r + 1}/{rounds}")
        for s in SCHEMES:
            traj, wall = run_ours(setup, s)
            record(rows[f"ours:{s}"], traj, wall)
            ns = run_floor(setup, s, qs[s], problems[s])
            rows[f"floor:{s}"].step_us.append(ns[warmup:] / 1e3)
            ns = run_floor_daqp(setup, s, qs_daqp[s], problems_daqp[s])
            rows[f"floordaqp:{s}"].step_us.append(ns[warmup:] / 1e3)
            ns = run_core_floor(setup, s, qs_daqp[s], problems_daqp[s])
            rows[f"corefloor:{s}"].step_us.append(ns[warmup:] / 1e3)
        if python is not None:  # one worker process per round, between our rows
            res = placo_row.run_placo(setup, python, 1)
            row = rows["placo:placo"]
            row.add_peer_run(res, res["step_ns"][0, warmup:] / 1e3, res["wall_s"])
            placo_info["max_speed_ratio"] = max(placo_info.get("max_speed_ratio", 0.0),
                                                res["max_speed_ratio"])
            placo_info["base_moved_m"] = max(placo_info.get("base_moved_m", 0.0),
                                             res["base_moved_m"])
            say(f"  {row.name}: {row.stats()['median_us']:.1f} us")
        for s in SCHEMES:
            traj, wall = run_ours(setup, s, solver="daqp")
            record(rows[f"daqp:{s}"], traj, wall)
        for sv in ORIENT_SOLVERS:
            traj, wall = run_ours(setup, "mvn", solver=sv, **ORIENT_CONFIG)
            record(rows[f"orient:{sv}"], traj, wall)
            traj, wall = run_ours(setup, "mvn", solver=sv, collision=True)
            record(rows[f"collision:{sv}"], traj, wall)
            traj, wall = run_ours(setup, "mvn", solver=sv, compiled=False)
            record(rows[f"interp:{sv}"], traj, wall)
        for kind, cost in (("pink", 0.0), ("pinkorient", PINK_ORIENTATION_COST)):
            for bk in backends:
                t0 = time.perf_counter()
                res = run_pink(setup, bk, cost)
                row = rows[f"{kind}:{bk}"]
                row.add_peer_run(res, res["step_ns"][warmup:] / 1e3, time.perf_counter() - t0)
                say(f"  {row.name}: {row.stats()['median_us']:.1f} us")

    stats = {k: row.stats() for k, row in rows.items()}
    ours = {s: stats[f"ours:{s}"]["median_us"] for s in SCHEMES}
    ours_daqp = {s: stats[f"daqp:{s}"]["median_us"] for s in SCHEMES}
    floors = {s: stats[f"floor:{s}"]["median_us"] for s in SCHEMES}
    floors_daqp = {s: stats[f"floordaqp:{s}"]["median_us"] for s in SCHEMES}
    floors_core = {s: stats[f"corefloor:{s}"]["median_us"] for s in SCHEMES}
    pink_med = {bk: stats[f"pink:{bk}"]["median_us"] for bk in backends}
    ours_solver = {"proxsuite": ours["mvn"], "daqp": ours_daqp["mvn"]}
    placo_med = stats["placo:placo"]["median_us"] if "placo:placo" in stats else None
    best = {k: st["best_us"] for k, st in stats.items()}
    steps = int(round(duration / setup.dt))
    vers = versions()
    if placo_med is not None:
        vers["placo"] = placo_info["version"]
        vers["placo_pin"] = placo_info["pin_version"]
    return {
        "machine": machine(), "versions": vers,
        "task": {"name": "ball-catch", "dof": setup.robot.n, "dt_s": setup.dt,
                 "duration_s": duration, "steps": steps, "rounds": rounds, "warmup": warmup},
        "pink_installed": pink_version() is not None,
        "rows": {k: {"name": row.name, **stats[k], "limit_excess_deg": row.limit_excess_deg,
                     "tracking_error_m": row.tracking_error_m, "failures": row.failures,
                     "relaxed": row.relaxed, "orientation_error_deg": row.orientation_error_deg,
                     "wall_s": float(np.median(row.wall_s)) if row.wall_s else None}
                 for k, row in rows.items()},
        "orientation": {
            "ours_median_us": {sv: stats[f"orient:{sv}"]["median_us"] for sv in ORIENT_SOLVERS},
            "pink_median_us": {bk: stats[f"pinkorient:{bk}"]["median_us"] for bk in backends},
            "pink_over_ours": {bk: stats[f"pinkorient:{bk}"]["median_us"]
                               / stats["orient:proxsuite"]["median_us"] for bk in backends},
            "pink_over_ours_daqp": {bk: stats[f"pinkorient:{bk}"]["median_us"]
                                    / stats["orient:daqp"]["median_us"] for bk in backends},
        },
        "collision": {  # the ball catch with the self-collision rows on, MVN
            "ours_median_us": {sv: stats[f"collision:{sv}"]["median_us"] for sv in ORIENT_SOLVERS},
            "over_without": {sv: stats[f"collision:{sv}"]["median_us"]
                             / (ours["mvn"] if sv == "proxsuite" else ours_daqp["mvn"])
                             for sv in ORIENT_SOLVERS},
        },
        "interpreted": {  # the same MVN step with the fused step off (compiled=False)
            "ours_median_us": {sv: stats[f"interp:{sv}"]["median_us"] for sv in ORIENT_SOLVERS},
            "over_fused": {sv: stats[f"interp:{sv}"]["median_us"]
                           / (ours["mvn"] if sv == "proxsuite" else ours_daqp["mvn"])
                           for sv in ORIENT_SOLVERS},
        },
        "ours_median_us": ours,
        "ours_daqp_median_us": ours_daqp,
        "ours_solver_median_us": ours_solver,
        "placo_median_us": placo_med,
        "placo_over_ours": ({sv: placo_med / v for sv, v in ours_solver.items()}
                            if placo_med is not None else {}),
        "placo": placo_info,
        "pink_over_ours_daqp": {bk: v / ours_daqp["mvn"] for bk, v in pink_med.items()},
        "proxsuite_over_daqp": {s: ours[s] / ours_daqp[s] for s in SCHEMES},
        "pink_median_us": pink_med,
        "floor_median_us": floors["mvn"],
        "floor_median_us_by_scheme": floors,
        "pink_over_ours": {bk: v / ours["mvn"] for bk, v in pink_med.items()},
        "ours_over_floor": {s: ours[s] / floors[s] for s in SCHEMES},
        "floor_daqp_median_us_by_scheme": floors_daqp,
        "ours_daqp_over_floor": {s: ours_daqp[s] / floors_daqp[s] for s in SCHEMES},
        "core_floor_median_us": floors_core,
        "ours_daqp_over_core_floor": {s: ours_daqp[s] / floors_core[s] for s in SCHEMES},
        "pink_over_ours_by_scheme": {bk: {s: v / ours[s] for s in SCHEMES}
                                     for bk, v in pink_med.items()},
        "pink_over_ours_daqp_by_scheme": {bk: {s: v / ours_daqp[s] for s in SCHEMES}
                                          for bk, v in pink_med.items()},
        "task_wall_s": float(np.median(rows["ours:mvn"].wall_s)),
        "task_wall_s_by_scheme": {s: float(np.median(rows[f"ours:{s}"].wall_s))
                                  for s in SCHEMES},
        "solver_options": {s: solver_options(PlannerConfig(scheme=s)) for s in SCHEMES},
        # the headline ratios again from each row's best round (Row.stats)
        "best_round": {
            "ours_daqp_mvn_us": best["daqp:mvn"],
            "pink_over_ours_daqp": {bk: best[f"pink:{bk}"] / best["daqp:mvn"]
                                    for bk in backends},
            "placo_over_ours_daqp": (best["placo:placo"] / best["daqp:mvn"]
                                     if "placo:placo" in best else None),
            "ours_over_floor": {s: best[f"ours:{s}"] / best[f"floor:{s}"] for s in SCHEMES},
            "task_wall_s_daqp": min(rows["daqp:mvn"].wall_s),
        },
    }


def format_table(res: dict) -> str:
    """The result of :func:`run_bench` as a plain-text table (the README's)."""
    mach, task = res["machine"], res["task"]
    v = res["versions"]
    lines = [
        f"machine: {mach['cpu']}, {mach['cores']} cores; python {v['python']}, numpy "
        f"{v['numpy']}, pinocchio {v['pinocchio']}, proxsuite {v.get('proxsuite', '?')}"
        + (f", pin-pink {v['pin-pink']}, daqp {v.get('daqp', '?')}" if "pin-pink" in v else "")
        + (f"; placo {v['placo']} (own venv, pin {v.get('placo_pin', '?')})"
           if "placo" in v else ""),
        f"task: ball-catch, {task['dof']} DOF, dt = {task['dt_s'] * 1e3:g} ms, "
        f"{task['duration_s']:g} s ({task['steps']} steps); {task['rounds']} interleaved "
        f"rounds, first {task['warmup']} steps of each run dropped",
        "",
        f"{'step':<34}{'median':>8}{'best':>8}{'p90':>8}{'p99':>8}  {'limit exc.':>10}"
        f"{'track err':>11}{'raised':>8}{'relaxed':>8}{'orient.':>9}",
        f"{'':<34}{'[us]':>8}{'rnd':>8}{'[us]':>8}{'[us]':>8}  {'[deg]':>10}{'[mm]':>11}"
        f"{'':>16}{'[deg]':>9}",
    ]
    labels = {
        "ours": "ours {s} (Controller.step)",
        "daqp": "ours {s} (step, DAQP)",
        "floor": "floor {s} (pin kin + bare QP)",
        "floordaqp": "floor {s} (pin kin + bare DAQP)",
        "corefloor": "core floor {s} (pin 2 + DAQP C)",
        "pink": "Pink + {s}",
        "orient": "ours MVN, soft orient. ({s})",
        "collision": "ours MVN, collision ({s})",
        "interp": "ours MVN, interpreted ({s})",
        "pinkorient": "Pink + {s}, orient. cost 1",
        "placo": "{name} (hard tasks)",
    }
    for key, row in res["rows"].items():
        kind, what = key.split(":")
        upper = kind in ("ours", "daqp", "floor", "floordaqp", "corefloor")
        label = labels[kind].format(s=what.upper() if upper else what, name=row["name"])
        metrics = "" if kind.startswith(("floor", "corefloor")) else (
            f"  {row['limit_excess_deg']:>10.3g}{row['tracking_error_m'] * 1e3:>11.3g}"
            f"{row['failures']:>8d}{row['relaxed']:>8d}"
            f"{row.get('orientation_error_deg', 0.0):>9.3g}")
        lines.append(f"{label:<34}{row['median_us']:>8.1f}{row['best_us']:>8.1f}"
                     f"{row['p90_us']:>8.1f}{row['p99_us']:>8.1f}{metrics}")
    lines.append("")
    if res["pink_median_us"]:
        lines.append("Pink / ours (MVN, medians): " + ", ".join(
            f"{bk} {r:.1f}x" for bk, r in res["pink_over_ours"].items())
            + "; Pink / ours with DAQP: " + ", ".join(
            f"{bk} {r:.1f}x" for bk, r in res["pink_over_ours_daqp"].items()))
    orient = res.get("orientation", {})
    if orient.get("pink_over_ours"):
        lines.append("soft orientation, Pink / ours (medians): " + ", ".join(
            f"{bk} {r:.1f}x" for bk, r in orient["pink_over_ours"].items())
            + "; Pink / ours with DAQP: " + ", ".join(
            f"{bk} {r:.1f}x" for bk, r in orient["pink_over_ours_daqp"].items()))
    if not res["pink_median_us"] and not res["pink_installed"]:
        lines.append("Pink (pin-pink) is not installed: its rows are skipped "
                     "(pip install 'mgddf_pin[bench]')")
    if res.get("placo_median_us") is not None:
        lines.append("PlaCo / ours (MVN, medians): " + ", ".join(
            f"{sv} {r:.2f}x" for sv, r in res["placo_over_ours"].items()))
    elif res.get("placo", {}).get("skipped") not in (None, "--no-placo"):
        lines.append(f"PlaCo row skipped: {res['placo']['skipped']}")
    lines.append("collision rows on / off (MVN, medians): " + ", ".join(
        f"{sv} {r:.2f}x" for sv, r in res["collision"]["over_without"].items()))
    if "interpreted" in res:
        lines.append("interpreted / fused step (MVN, medians): " + ", ".join(
            f"{sv} {r:.2f}x" for sv, r in res["interpreted"]["over_fused"].items()))
    lines.append("ours / floor (medians, ProxSuite): " + ", ".join(
        f"{s.upper()} {r:.2f}x" for s, r in res["ours_over_floor"].items()))
    lines.append("ours / floor (medians, DAQP): " + ", ".join(
        f"{s.upper()} {r:.2f}x" for s, r in res["ours_daqp_over_floor"].items()))
    if "ours_daqp_over_core_floor" in res:
        lines.append("ours DAQP / core floor (Pinocchio's two calls + DAQP's C work, medians): "
                     + ", ".join(f"{s.upper()} {r:.2f}x"
                                 for s, r in res["ours_daqp_over_core_floor"].items()))
    lines.append("ProxSuite / DAQP step (medians): " + ", ".join(
        f"{s.upper()} {r:.2f}x" for s, r in res["proxsuite_over_daqp"].items()))
    walls = res["task_wall_s_by_scheme"]
    lines.append(f"whole {task['duration_s']:g} s task, planner.run wall time: " + ", ".join(
        f"{s.upper()} {w:.2f} s" for s, w in walls.items()) + "; with DAQP: " + ", ".join(
        f"{s.upper()} {res['rows'][f'daqp:{s}']['wall_s']:.2f} s" for s in walls))
    b = res["best_round"]
    lines.append(
        f"best round (each row's fastest round median): ours DAQP MVN {b['ours_daqp_mvn_us']:.1f}"
        f" us; Pink / ours with DAQP: " + (", ".join(
            f"{bk} {r:.1f}x" for bk, r in b["pink_over_ours_daqp"].items()) or "-")
        + (f"; PlaCo / ours with DAQP {b['placo_over_ours_daqp']:.2f}x"
           if b["placo_over_ours_daqp"] is not None else "")
        + "; ours / floor (ProxSuite): " + ", ".join(
            f"{s.upper()} {r:.2f}x" for s, r in b["ours_over_floor"].items())
        + f"; DAQP MVN wall {b['task_wall_s_daqp']:.2f} s")
    return "\n".join(lines)


# ------------------------------------------------------------------------------------ CLI
def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--duration", type=float, default=humanoid.BALL_CATCH_DURATION,
                   help=f"task time [s] (default {humanoid.BALL_CATCH_DURATION:g})")
    p.add_argument("--rounds", type=int, default=3, help="interleaved rounds (default 3)")
    p.add_argument("--warmup", type=int, default=200,
                   help="steps dropped at the start of every run (default 200)")
    p.add_argument("--no-pink", action="store_true", help="skip the Pink rows")
    p.add_argument("--placo-python", default=None, metavar="PATH",
                   help="python of PlaCo's own environment (placo==0.10.2; default: "
                        f"${placo_row.ENV_VAR}, else the venv --placo-setup makes)")
    p.add_argument("--no-placo", action="store_true", help="skip the PlaCo row")
    p.add_argument("--placo-setup", action="store_true",
                   help="create PlaCo's environment (python -m venv + pip install "
                        f"placo=={placo_row.PLACO_VERSION} numpy) in "
                        "~/.cache/mgddf_pin, print its python and exit")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--collision", action="store_true", help="the self-collision table "
                   "instead: robots/hands_cross.toml with our dampers and Pink's "
                   "SelfCollisionBarrier")
    p.add_argument("--scene", action="store_true", help="the scene table instead: the ball "
                   "catch with 20 primitive obstacles (a table under the hands, 19 far), "
                   "rows on / off, against no scene")
    p.add_argument("--torso", action="store_true", help="the torso table instead: Talos "
                   "with its torso on (--torso auto) and arms only, ProxSuite and DAQP, on "
                   "robots/talos_task.toml and robots/talos_reach.toml")


def _cmd_bench(args: argparse.Namespace) -> int:
    if getattr(args, "placo_setup", False):
        print(placo_row.setup_placo())
        return 0
    placo_python = getattr(args, "placo_python", None)
    if placo_python is not None:  # a bad path is an error before anything runs
        placo_python = placo_row.find_placo_python(placo_python)
    dt = PlannerConfig().dt
    if not math.isfinite(args.duration) or args.duration < 2 * dt:
        raise ParameterError(f"--duration {args.duration} must be a finite time of at least "
                             f"two steps ({2 * dt:g} s)")
    if args.rounds < 1 or args.warmup < 0:
        raise ParameterError("need --rounds >= 1 and --warmup >= 0")
    check_count(f"--duration {args.duration:g} s in steps of {dt:g} s", args.duration / dt,
                MAX_STEPS, "shorten --duration")
    check_count("--rounds", args.rounds, MAX_ROUNDS, f"give at most {MAX_ROUNDS}")
    if getattr(args, "collision", False):
        res = run_collision_bench(args.rounds, args.warmup, pink=not args.no_pink)
        t = run_collision_targets(args.rounds, args.warmup, args.duration)
        res["targets"] = t
        res["scaling"] = run_collision_scaling(args.warmup)
        for key in ("collision_ratio", "collision_ratio_proxsuite", "baxter_cross_us",
                    "talos_cross_us", "ball_catch_core_floor_us",
                    "baxter_cross_over_core_floor", "talos_cross_over_core_floor",
                    "cross_core_floor_us", "cross_over_own_floor"):
            res[key] = t[key]
        print(dumps_json(res) if args.json else
              format_collision_table(res) + "\n" + format_collision_targets(res))
        return 0
    if getattr(args, "torso", False):
        res = run_torso_bench(args.rounds, args.warmup)
        print(dumps_json(res) if args.json else format_torso_table(res))
        return 0
    steps = int(round(args.duration / dt))
    warmup = min(args.warmup, max(steps - 2, 0))
    if getattr(args, "scene", False):
        res = run_scene_bench(args.rounds, warmup, args.duration)
        print(dumps_json(res) if args.json else format_scene_table(res))
        return 0
    res = run_bench(args.duration, args.rounds, warmup, pink=not args.no_pink,
                    log=None if args.json else sys.stderr,
                    placo=not getattr(args, "no_placo", False), placo_python=placo_python)
    if args.json:
        print(dumps_json(res))
    else:
        print(format_table(res))
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``bench`` subcommand."""
    p = subparsers.add_parser("bench", help="time one step: ours vs Pink vs the floor")
    add_arguments(p)
    p.set_defaults(func=_cmd_bench)


def main(argv: Sequence[str] | None = None) -> int:
    """``python scripts/bench.py`` entry point (same options as ``mgddf bench``)."""
    parser = argparse.ArgumentParser(prog="bench.py", description=__doc__.splitlines()[0])
    add_arguments(parser)
    try:
        return _cmd_bench(parser.parse_args(argv))
    except MGDDFError as exc:
        print(f"bench.py: error: {exc}", file=sys.stderr)
        return 2
