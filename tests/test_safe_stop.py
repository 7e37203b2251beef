"""The step's contract (controller module docstring, C1-C3): every command lies in the hard box
H (velocity, acceleration and URDF limits), in the step's box B and the rows unless the
limits that gave way are named, in the stated order; the safe stop is what a starved step
returns; the work of a step is capped; the command does not depend on the clock."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mgddf_pin import Controller, StepInputError
from mgddf_pin.exceptions import ParameterError
from mgddf_pin.io import humanoid
from mgddf_pin.maths.bounds import BoundParams, velocity_bounds
from mgddf_pin.maths.viability import ViableBox, max_viable_speed
from mgddf_pin.step.config import PlannerConfig
from mgddf_pin.step.controller import DAQP_ITER_LIMIT, MAX_VERIFY, ROW_TOL
from mgddf_pin.step.solvers import make_solver

DT = 1e-3


class JointRow:
    """A row limit of the user's (the public ``row_limits`` API): ``qd[joint] >= v`` [rad/s]."""

    name = "joint_row"
    rows = 1

    def __init__(self, joint: int, v: float) -> None:
        self.joint, self.v = joint, v

    def reset(self, q0, qd0) -> None:
        pass

    def write(self, t, q, C_rows, l_rows) -> None:
        C_rows[0] = 0.0
        C_rows[0, self.joint] = 1.0
        l_rows[0] = self.v

    def commit(self, qd) -> None:
        pass


def _hard_box(robot, cfg: PlannerConfig, q, qd_prev, a_max) -> tuple[np.ndarray, np.ndarray]:
    """H computed on its own (not the controller's buffers): eq. (34) on the URDF limits, or
    the viable box's hard part under the acceleration limit."""
    if a_max is None:
        return velocity_bounds(q, robot.q_min, robot.q_max, -robot.qd_max, robot.qd_max,
                               cfg.bounds.nu)
    box = ViableBox(robot.n)
    box(q, qd_prev, robot.q_min, robot.q_max, robot.q_min, robot.q_max, robot.qd_max, a_max,
        cfg.dt, cfg.bounds.nu)
    return box.hard_lo.copy(), box.hard_hi.copy()


def _starve(ctrl: Controller) -> None:
    """Real solvers with a one-iteration cap for the main, repair and relaxed QPs: most steps
    then end in the safe stop (whose own solver keeps its cap)."""
    if ctrl.config.solver == "daqp":
        ctrl.solver = make_solver("daqp", iter_limit=1)
    else:
        ctrl.solver = make_solver("proxsuite", max_iter=1, max_iter_in=1)
    ctrl._relax_solver = make_solver("daqp", iter_limit=1)
    ctrl._repair_solver = make_solver("daqp", iter_limit=1)


def _start(robot, rng, a_max):
    """A start near the limits: four joints within 1 deg of one, moving towards it as fast
    as they can and still stop (viable) when there is an acceleration limit."""
    q = humanoid.start_posture().copy()
    qd = np.zeros(robot.n)
    for i in rng.choice(robot.n, size=4, replace=False):
        upper = rng.random() < 0.5
        gap = math.radians(rng.uniform(0.0, 1.0))
        q[i] = robot.q_max[i] - gap if upper else robot.q_min[i] + gap
        if a_max is not None:
            v = min(robot.qd_max[i], float(max_viable_speed(gap, a_max[i], DT)))
            qd[i] = v * rng.uniform(0.0, 1.0) * (1 if upper else -1)
    return q, qd


@settings(max_examples=24, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 100_000), solver=st.sampled_from(["daqp", "proxsuite"]),
       scheme=st.sampled_from(["mvn", "rmp", "mke"]), accel=st.booleans(),
       collision=st.booleans(), orientation=st.sampled_from(["off", "soft", "hard"]),
       method=st.sampled_from(["gddf", "mgddf", "mgddf-safe"]), starve=st.booleans(),
       reach=st.sampled_from([0.02, 0.3, 2.0]))
def test_every_command_obeys_the_hard_limits(humanoid_robot, seed, solver, scheme, accel,
                                             collision, orientation, method, starve, reach):
    """Random compositions, random starts next to the limits, random far targets, and solvers
    starved to one iteration: each command lies in H; in B and in the rows unless the
    conflict names them (moving limits first); no URDF, velocity or acceleration limit is
    crossed; a step's work stays within its caps."""
    robot = humanoid_robot
    rng = np.random.default_rng(seed)
    a_max = rng.uniform(1.0, 50.0, robot.n) if accel else None
    cfg = PlannerConfig(
        BoundParams(method, rho=1.0), scheme=scheme, solver=solver, orientation=orientation,
        collision=collision,
        accel_max=None if a_max is None else dict(zip(robot.joint_names, a_max.tolist(),
                                                      strict=True)))
    gl, gu = humanoid.goal_band()
    ctrl = Controller(robot, gl, gu, cfg, duration=1.0)
    if starve:
        _starve(ctrl)
    q, qd_prev = _start(robot, rng, a_max)
    ctrl.reset(q, qd_prev)
    p0 = robot.hand_positions(q)
    target = p0 + rng.normal(0.0, reach, (2, 3))
    stops = conflicts = 0
    for k in range(120):
        if k % 40 == 0:
            target = p0 + rng.normal(0.0, reach, (2, 3))
        lo_h, hi_h = _hard_box(robot, cfg, q, qd_prev, a_max)
        qd = ctrl.step(k * DT, q, target, np.zeros((2, 3)))
        info = ctrl.info
        stops += info.budget_hit
        conflicts += bool(info.limit_conflicts)
        # H, always; the box the command lies in (B, or H when the moving limits gave way)
        assert (qd >= lo_h - 1e-12).all() and (qd <= hi_h + 1e-12).all(), k
        assert (qd >= info.lo - 1e-15).all() and (qd <= info.hi + 1e-15).all(), k
        assert info.limit_conflicts in ((), ("gesture",), ("gesture", "collision"))
        if "collision" not in info.limit_conflicts and ctrl.C.shape[0]:
            assert (ctrl.C @ qd >= ctrl.l - ROW_TOL).all(), k
        if a_max is not None:
            assert (np.abs(qd - qd_prev) <= a_max * DT + 1e-12).all(), k
        assert (np.abs(qd) <= robot.qd_max + 1e-12).all()
        # the main solve, up to MAX_VERIFY repairs, a relaxation per priority, the stop's 2
        assert info.work <= (15_000 + (MAX_VERIFY + 3 * (1 + MAX_VERIFY)
                                       + 2 * (1 + MAX_VERIFY)) * DAQP_ITER_LIMIT)
        q = q + DT * qd
        qd_prev = qd.copy()
        assert (q <= robot.q_max + 1e-12).all() and (q >= robot.q_min - 1e-12).all(), k
    assert ctrl.counters.budget_hits == stops and ctrl.counters.limit_conflicts == conflicts
    if starve:
        assert stops > 0  # the safe stop did run


def test_the_safe_stop_without_rows_brakes_inside_the_box(setup):
    """No row limit: the safe stop is clip(0, B), the point of the step's box nearest rest."""
    robot, q0, path, gl, gu = setup
    for accel in (None, 3.0):
        ctrl = Controller(robot, gl, gu, PlannerConfig(solver="daqp", accel_max=accel),
                          duration=18.0)
        _starve(ctrl)
        qd0 = np.full(robot.n, 0.05) if accel else None
        ctrl.reset(q0, qd0)
        q = q0.copy()
        for k in range(50):
            p, v = path.sample(k * DT)
            qd = ctrl.step(k * DT, q, p + 0.5, v)  # far: the equality cannot be met
            if ctrl.info.budget_hit:
                assert np.array_equal(qd, np.clip(0.0, ctrl.info.lo, ctrl.info.hi))
                assert ctrl.info.limit_conflicts == ()
            q = q + DT * qd
        assert ctrl.counters.budget_hits > 0


def test_a_row_the_moving_limits_cannot_meet_makes_them_give_way(setup):
    """A row inside H but outside B: the moving limits give way (named, counted) and the
    command is the least-norm one in H that meets the row."""
    robot, q0, path, gl, gu = setup
    j = robot.joint_names.index("L_wrist_pitch")
    ctrl = Controller(robot, gl, gu, PlannerConfig(solver="daqp"), duration=18.0,
                      row_limits=[JointRow(j, 0.0)])
    ctrl.reset(q0)
    p, v = path.sample(0.0)
    ctrl.step(0.0, q0, p, v)
    B = ctrl.info.box.copy()
    H = velocity_bounds(q0, robot.q_min, robot.q_max, -robot.qd_max, robot.qd_max, 2.0)
    v_row = 0.5 * (B[1, j] + H[1][j])  # above B's upper end, below H's
    assert B[1, j] < v_row < H[1][j]
    ctrl.row_limits[0].v = v_row
    ctrl.reset(q0)
    qd = ctrl.step(0.0, q0, p, v)
    assert ctrl.info.budget_hit and ctrl.info.limit_conflicts == ("gesture",)
    assert ctrl.counters.limit_conflicts == 1
    assert qd[j] == pytest.approx(v_row, abs=1e-9)
    others = np.delete(qd, j)
    assert np.abs(others - np.delete(np.clip(0.0, H[0], H[1]), j)).max() <= 1e-9
    assert np.array_equal(ctrl.info.lo, H[0]) and np.array_equal(ctrl.info.hi, H[1])


def test_a_row_no_hard_box_can_meet_gives_way_after_the_moving_limits(setup):
    """A row beyond the velocity limit: the row gives way too; the command is clip(0, H) and
    the velocity and URDF limits hold."""
    robot, q0, path, gl, gu = setup
    j = 3
    ctrl = Controller(robot, gl, gu, PlannerConfig(solver="proxsuite"), duration=18.0,
                      row_limits=[JointRow(j, 2.0 * float(robot.qd_max[j]))])
    ctrl.reset(q0)
    p, v = path.sample(0.0)
    qd = ctrl.step(0.0, q0, p, v)
    H = velocity_bounds(q0, robot.q_min, robot.q_max, -robot.qd_max, robot.qd_max, 2.0)
    assert ctrl.info.limit_conflicts == ("gesture", "joint_row")
    assert np.array_equal(qd, np.clip(0.0, H[0], H[1]))


def test_the_work_budget_is_not_the_clock(setup):
    """The same steps with the machine's clock out of the picture: a watchdog is off by
    default; with one so short that it always fires the relaxation is skipped and the safe
    stop (inside every limit) returned."""
    robot, q0, path, gl, gu = setup
    assert PlannerConfig().watchdog is None
    with pytest.raises(ParameterError, match="watchdog"):
        PlannerConfig(watchdog=-1.0).validate()
    for watchdog in (1e-12, None):
        ctrl = Controller(robot, gl, gu, PlannerConfig(watchdog=watchdog), duration=18.0)
        ctrl.reset(q0)
        q = q0.copy()
        for k in range(30):
            p, v = path.sample(k * DT)
            far = p + (1.0 if 10 <= k < 20 else 0.0)  # ten steps that need the relaxation
            qd = ctrl.step(k * DT, q, far, v)
            assert (qd >= ctrl.info.lo).all() and (qd <= ctrl.info.hi).all()
            q = q + DT * qd
        c = ctrl.counters
        if watchdog:  # always fired: no relaxation, the safe stop instead
            assert c.relaxed_steps == 0 and c.budget_hits >= 10
        else:
            assert c.relaxed_steps >= 10 and c.budget_hits == 0


def test_relaxed_steps_are_repeatable(setup):
    """Relaxed steps (DAQP's exact active set, whatever the main solver) give the same
    commands in a second controller of the same process, bit for bit. (With ProxSuite as the
    main solver two controllers of one process need not agree bit for bit: ProxQP rounds by
    where its own buffers sit in memory; tests/test_bounded_work.py compares ProxSuite runs to
    its tolerance.)"""
    robot, q0, path, gl, gu = setup
    runs = []
    for _ in range(2):
        ctrl = Controller(robot, gl, gu, PlannerConfig(solver="daqp", collision=True),
                          duration=18.0)
        ctrl.reset(q0)
        q, out = q0.copy(), []
        for k in range(200):
            p, v = path.sample(k * DT)
            qd = ctrl.step(k * DT, q, p + (0.3 if k >= 50 else 0.0), v)
            out.append(qd)
            q = q + DT * qd
        assert ctrl.counters.relaxed_steps > 100
        runs.append(np.array(out))
    assert np.array_equal(runs[0], runs[1])


@pytest.mark.parametrize("solver", ["daqp", "proxsuite"])
def test_starved_closed_loop_keeps_every_limit(setup, solver):
    """The ball catch with the collision dampers and an acceleration limit, every solver but
    the safe stop's starved: hundreds of safe stops, no limit crossed."""
    robot, q0, path, gl, gu = setup
    cfg = replace(PlannerConfig(), solver=solver, collision=True, accel_max=5.0)
    ctrl = Controller(robot, gl, gu, cfg, duration=18.0)
    _starve(ctrl)
    ctrl.reset(q0)
    q, prev = q0.copy(), np.zeros(robot.n)
    for k in range(400):
        p, v = path.sample(k * DT)
        qd = ctrl.step(k * DT, q, p, v)
        assert (np.abs(qd - prev) <= 5.0 * DT + 1e-12).all()
        q, prev = q + DT * qd, qd.copy()
        assert (q <= robot.q_max).all() and (q >= robot.q_min).all()
    assert ctrl.counters.budget_hits > 100
    d = ctrl.collision.model.distances(q)
    assert d.min() >= ctrl.collision.d_s - 1e-6


@pytest.mark.parametrize("accel", [None, 2.0])
def test_brake_stops_inside_every_limit(setup, accel):
    """``brake``: the safe stop without a target (a stale measurement): the joints come to
    rest as fast as the limits allow, inside them (with a moving limit that still pushes a
    joint, the least motion that keeps it)."""
    robot, q0, path, _gl, _gu = setup
    free_band = (robot.q_min, robot.q_max)  # no gesture: rest is inside every box
    ctrl = Controller(robot, *free_band, PlannerConfig(accel_max=accel, collision=True),
                      duration=18.0)
    ctrl.reset(q0)
    q = q0.copy()
    for k in range(100):
        p, v = path.sample(k * DT)
        moving = ctrl.step(k * DT, q, p + 0.02 * k, v)  # the hands moving off fast
        q = q + DT * moving
    assert np.abs(moving).max() > 0.05
    prev = moving
    for k in range(100, 400):
        qd = ctrl.brake(k * DT, q)
        if accel is None:
            assert not qd.any()  # rest is in the box: a stop
        else:
            assert (np.abs(qd - prev) <= accel * DT + 1e-12).all()
            assert (np.abs(qd) <= np.abs(prev) + 1e-12).all()  # never faster: braking
        q, prev = q + DT * qd, qd.copy()
    assert not prev.any()  # at rest (0.3 s at 2 rad/s^2 is enough from <= 0.6 rad/s)
    assert ctrl.counters.brakes == 300 and ctrl.counters.steps == 400
    with pytest.raises(StepInputError):
        ctrl.brake(0.0, q)  # time goes backwards: refused like a step
