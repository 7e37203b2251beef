"""The controller driven by a robot's messages (mgddf_pin.loops.ros2.live), without DDS: a real
Controller on the embedded humanoid, a robot that executes each command until the next
(Euler), joint states in another order with extra joints, a clock the test advances."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mgddf_pin.io.ros2 import Ros2Error
from mgddf_pin.io.taskfile import DEFAULT_TASK, load_task
from mgddf_pin.loops.ros2.live import START_TOL, LiveController
from mgddf_pin.step.controller import Controller

pytestmark = pytest.mark.xdist_group("dds")  # one worker: DDS traffic on lo, one test at a time

MS = 1_000_000  # [ns]
STAMP0 = 1_734_000_000 * 10**9  # the robot's clock at the start [ns]
EXTRA = ("torso_yaw", "head_yaw", "zz_gripper")  # joints the controller does not control


@pytest.fixture(scope="module")
def ball():
    """The ball-catch task's robot, band, config, start posture and hand path builder."""
    task = load_task(DEFAULT_TASK)
    robot = task.build_robot()
    gl, gu = task.goal_band(robot)
    cfg = task.planner_config()
    q0 = task.setup(cfg).q0
    return task, robot, gl, gu, cfg, q0


def _live(ball, play=False, timeout=0.05, **cfg_changes):
    task, robot, gl, gu, cfg, q0 = ball
    cfg = replace(cfg, **cfg_changes)
    ctrl = Controller(robot, gl, gu, cfg, duration=18.0)
    player = (lambda q: (task.hand_path(robot, q), None)) if play else None
    return LiveController(ctrl, timeout, play=player)


class Robot:
    """Joint states of an Euler-integrated robot, names shuffled and extra joints added."""

    def __init__(self, robot, q0, seed=0):
        rng = np.random.default_rng(seed)
        self.arm = list(robot.joint_names)
        self.names = list(rng.permutation(self.arm + list(EXTRA)))
        self.at = np.array([self.names.index(j) for j in self.arm])
        self.q = q0.copy()
        self.extra = rng.normal(size=len(EXTRA))

    def state(self, q=None):
        pos = np.zeros(len(self.names))
        pos[self.at] = self.q if q is None else q
        pos[[self.names.index(j) for j in EXTRA]] = self.extra
        return pos


def test_one_step_per_state_equals_the_controllers_own_loop(ball):
    """Joint states in any order with extra joints give, bit for bit, the commands of
    Controller.step in a plain loop at t = (stamp - first stamp) / 1e9."""
    task, robot, gl, gu, cfg, q0 = ball
    live = _live(ball, play=True)
    ref = Controller(robot, gl, gu, cfg, duration=18.0)
    path = task.hand_path(robot, q0)
    bot = Robot(robot, q0)
    ref.reset(q0)
    q = q0.copy()
    for k in range(400):
        cmd = live.joint_state(STAMP0 + k * MS, bot.names, bot.state(q), [], k * MS)
        t = (k * MS) / 1e9
        p, v = path.sample(t)
        qd = ref.step(t, q, p, v)
        assert cmd.cause == "step" and cmd.stamp_ns == STAMP0 + k * MS
        assert np.array_equal(cmd.qd, qd)
        q = q + cfg.dt * qd
    assert live.counters.steps == live.counters.states == 400 and live.counters.brakes == 0


def _run(live, bot, steps, k0=0, now0=0):
    """``steps`` good states from period ``k0``; the robot executes each command for dt."""
    cmd = None
    for k in range(k0, k0 + steps):
        cmd = live.joint_state(STAMP0 + k * MS, bot.names, bot.state(), [], now0 + k * MS)
        assert cmd.cause == "step"
        bot.q = bot.q + 1e-3 * cmd.qd
    return cmd


def test_each_fault_brakes_is_counted_and_stepping_resumes(ball):
    task, robot, gl, gu, cfg, q0 = ball
    live = _live(ball, play=True)
    bot = Robot(robot, q0)
    _run(live, bot, 100)
    c = live.counters
    # NaN in a controlled joint: a brake; NaN in an extra joint: ignored, a step
    pos = bot.state()
    pos[bot.at[3]] = math.nan
    assert live.joint_state(STAMP0 + 100 * MS, bot.names, pos, [], 100 * MS).cause == "nan"
    pos = bot.state()
    pos[bot.names.index("zz_gripper")] = math.nan
    step = live.joint_state(STAMP0 + 101 * MS, bot.names, pos, [], 101 * MS)
    assert step.cause == "step"
    qd = step.qd.copy()
    # that state again (its command lost on the way): its command again, no second step
    again = live.joint_state(STAMP0 + 101 * MS, bot.names, pos, [], 101 * MS)
    assert again.cause == "resend" and again.stamp_ns == STAMP0 + 101 * MS
    assert np.array_equal(again.qd, qd)
    # a controlled joint missing; positions not one per name: incomplete
    names = [j for j in bot.names if j != "L_elbow"]
    pos = np.delete(bot.state(), bot.names.index("L_elbow"))
    assert live.joint_state(STAMP0 + 102 * MS, names, pos, [], 102 * MS).cause == "incomplete"
    assert live.joint_state(STAMP0 + 102 * MS, bot.names, bot.state()[:-1], [],
                            102 * MS).cause == "incomplete"
    assert live.joint_state(None, bot.names, bot.state(), [], 102 * MS).cause == "incomplete"
    # an older stamp, the same stamp with other positions: out of order
    assert live.joint_state(STAMP0 + 50 * MS, bot.names, bot.state(), [],
                            103 * MS).cause == "out_of_order"
    stop = live.joint_state(STAMP0 + 101 * MS, bot.names, bot.state(bot.q + 1e-9), [],
                            103 * MS)
    assert stop.cause == "out_of_order"
    stop_qd = stop.qd.copy()
    # ... and again after those safe stops: the last command (the stop's) with its stamp, so
    # that a robot waiting for that state's answer gets one
    again = live.joint_state(STAMP0 + 101 * MS, bot.names, bot.state(), [], 103 * MS)
    assert again.cause == "resend" and again.stamp_ns == STAMP0 + 101 * MS
    assert np.array_equal(again.qd, stop_qd) and not np.array_equal(stop_qd, qd)
    assert c.repeated == 2
    # a stamp 40 years on: the controller rejects the step (t beyond its range), a brake
    assert live.joint_state(STAMP0 + 40 * 365 * 86400 * 10**9, bot.names, bot.state(), [],
                            104 * MS).cause == "rejected"
    assert (c.nan, c.incomplete, c.out_of_order, c.rejected, c.stale) == (1, 3, 2, 1, 0)
    assert c.brakes == 7 and c.steps == 101 and c.states == 110
    assert live.ctrl.counters.rejected == 1 and live.ctrl.counters.brakes == 7
    assert live.new_notes() and not live.new_notes()  # each problem reported once
    # stale: nothing within the timeout, then a brake per period
    assert live.tick(104 * MS + 49 * MS) is None
    stale = [live.tick(104 * MS + (50 + j) * MS) for j in range(20)]
    assert all(s is not None and s.cause == "stale" for s in stale)
    assert live.stale and c.stale == 1 and c.brakes == 27
    assert live.deadline(104 * MS + 70 * MS) == 104 * MS + 70 * MS
    # the stamps of the brakes follow the node's clock from the last good state
    assert stale[0].stamp_ns == STAMP0 + 101 * MS + 53 * MS
    # good states resume
    cmd = _run(live, bot, 5, k0=200, now0=0)
    assert cmd.cause == "step" and not live.stale and c.steps == 106


def test_brakes_run_ahead_of_the_robots_clock_shift_it(ball):
    """When the brakes' time (node clock) passes the robot's next stamp (a simulator whose
    clock stopped), the step happens at the brakes' time: the controller's time never goes
    back, and the next steps keep that shift."""
    task, robot, gl, gu, cfg, q0 = ball
    live = _live(ball)
    bot = Robot(robot, q0)
    _run(live, bot, 10)
    for j in range(30):  # the node's clock runs on 300 ms, the robot's does not
        live.tick(9 * MS + 60 * MS + j * 10 * MS)
    t_brake = live.t
    assert t_brake > 0.3
    cmd = live.joint_state(STAMP0 + 10 * MS, bot.names, bot.state(), [], 400 * MS)
    assert cmd.cause == "step" and live.t == t_brake
    live.joint_state(STAMP0 + 11 * MS, bot.names, bot.state(), [], 401 * MS)
    assert live.t == pytest.approx(t_brake + 1e-3, abs=1e-12)


def test_a_long_stale_spell_stays_inside_the_limits(ball):
    """Stale for 10 s from t = 9 s of the ball catch, where the moving limits still close in:
    braking from q_hat (the last good posture advanced by the commands sent) keeps the robot,
    which executes each brake for its period, inside its URDF limits; q_hat is where the robot
    is. (Braking from the last good posture itself, measured the same way: 1.25 rad past a
    URDF limit after these 10 s; 11.6 rad after 30 s from t = 1 s, where q_hat comes to rest,
    3e-10 rad/s.)"""
    task, robot, gl, gu, cfg, q0 = ball
    live = _live(ball, play=True)
    bot = Robot(robot, q0)
    cmd = _run(live, bot, 9000)
    now0 = 8999 * MS
    bot.q = bot.q + 0.049 * cmd.qd  # the last command held until the timeout
    worst = -math.inf
    for j in range(10_000):
        cmd = live.tick(now0 + 50 * MS + j * MS)
        bot.q = bot.q + 1e-3 * cmd.qd
        worst = max(worst, float(np.max(np.maximum(robot.q_min - bot.q, bot.q - robot.q_max))))
    assert worst <= 0
    assert np.allclose(live._q_hat + 1e-3 * cmd.qd, bot.q, rtol=0, atol=1e-9)
    assert live.counters.stale == 1 and live.counters.brakes == 10_000


def test_start_posture_outside_the_limits(ball):
    task, robot, gl, gu, cfg, q0 = ball
    live = _live(ball)
    bot = Robot(robot, q0)
    q = q0.copy()
    q[2] = robot.q_max[2] + 2 * START_TOL
    assert live.joint_state(STAMP0, bot.names, bot.state(q), [], 0) is None
    assert not live.started and live.counters.not_started == 1
    assert any("outside its URDF limits" in n for n in live.new_notes())
    assert live.tick(10**9) is None  # nothing to brake before the start
    q[2] = robot.q_max[2] + START_TOL / 2  # within the tolerance: starts, clipped
    cmd = live.joint_state(STAMP0 + MS, bot.names, bot.state(q), [], MS)
    assert live.started and cmd.cause == "step"
    assert cmd.qd[2] < 0  # back inside


def test_targets_frames_velocities_and_command_order(ball):
    task, robot, gl, gu, cfg, q0 = ball
    live = _live(ball)
    bot = Robot(robot, q0)
    _run(live, bot, 3)
    c = live.counters
    p = robot.hand_positions(bot.q)
    assert not live.target(0, "world", p[0] + 0.01, (0, 0, 0, 1))  # not the root frame
    assert not live.target(0, "", [math.nan, 0, 0], (0, 0, 0, 1))
    assert live.target(0, live.root_frame, p[0] + [0.0, 0.0, 0.01], (0, 0, 0, 0))
    assert (c.targets, c.targets_rejected) == (3, 2)  # orientation off: the quaternion unused
    assert not live.target_velocity(1, "", [0, math.inf, 0], [0, 0, 0], 3 * MS)
    up = _run(live, bot, 1, k0=3).qd.copy()
    assert live.target_velocity(1, "", [0.0, 0.0, 0.05], [0, 0, 0], 4 * MS)
    state = bot.state()
    fed = live.joint_state(STAMP0 + 4 * MS, bot.names, state, [], 4 * MS).qd.copy()
    assert not np.array_equal(fed, up)
    live2 = _live(ball)  # the same run without the velocity: the command differs only by it
    bot2 = Robot(robot, q0)
    _run(live2, bot2, 3)
    live2.target(0, "", p[0] + [0.0, 0.0, 0.01], (0, 0, 0, 1))
    _run(live2, bot2, 1, k0=3)
    plain = live2.joint_state(STAMP0 + 4 * MS, bot2.names, state, [], 4 * MS).qd.copy()
    assert not np.array_equal(fed, plain)
    # after the timeout the velocity is dropped: the same command as without it (to the
    # solver's tolerance: ProxSuite's warm start differs after the two different steps)
    late = live.joint_state(STAMP0 + 5 * MS, bot.names, state, [], 4 * MS + 51 * MS).qd
    late2 = live2.joint_state(STAMP0 + 5 * MS, bot2.names, state, [], 4 * MS + 51 * MS).qd
    assert np.abs(late - late2).max() < 1e-5 < np.abs(fed - plain).max()
    # a target far out of reach: tracked as far as the limits allow (relaxed, counted)
    assert live.target(1, "", p[1] + [5.0, 0.0, 0.0], (0, 0, 0, 1))
    far = _run(live, bot, 20, k0=10)
    assert live.ctrl.counters.relaxed_steps > 0 and np.isfinite(far.qd).all()
    assert (np.abs(far.qd) <= robot.qd_max).all()
    # the command's joint order
    order = list(reversed(robot.joint_names))
    rev = LiveController(Controller(robot, gl, gu, cfg, duration=18.0), command_joints=order)
    cmd = rev.joint_state(STAMP0, bot.names, Robot(robot, q0).state(), [], 0)
    fwd = _live(ball).joint_state(STAMP0, bot.names, Robot(robot, q0).state(), [], 0)
    assert np.array_equal(cmd.qd, fwd.qd[::-1])
    with pytest.raises(Ros2Error, match="command joint order"):
        LiveController(live.ctrl, command_joints=order[:-1] + order[:1])
    with pytest.raises(Ros2Error, match="timeout"):
        LiveController(live.ctrl, timeout=0.0)


def test_orientation_targets(ball):
    """With the orientation task on, a pose's quaternion is the hand's target (a zero or NaN
    quaternion is refused); the command turns the hand towards it."""
    task, robot, gl, gu, cfg, q0 = ball
    live = _live(ball, orientation="hard")
    bot = Robot(robot, q0)
    _run(live, bot, 2)
    p = robot.hand_positions(bot.q)
    assert not live.target(1, "", p[1], (0, 0, 0, 0))
    assert not live.target(1, "", p[1], (math.nan, 0, 0, 1))
    held = _run(live, bot, 1, k0=2).qd.copy()
    s = math.sin(0.05)
    assert live.target(1, "", p[1], (s, 0, 0, math.cos(0.05)))  # 0.1 rad about x
    turned = _run(live, bot, 1, k0=3).qd
    assert np.abs(turned - held).max() > 1e-3


def test_shutdown_stops_at_the_acceleration_limit(ball):
    task, robot, gl, gu, cfg, q0 = ball
    live = _live(ball, play=True, accel_max=2.0)
    bot = Robot(robot, q0)
    last = _run(live, bot, 3000).qd.copy()
    cmds = []
    for j in range(5000):
        cmd = live.shutdown(3000 * MS + j * MS)
        cmds.append(cmd.qd.copy())
        if not cmd.qd.any():
            break
    steps = np.abs(np.diff(np.array([last] + cmds), axis=0))
    assert not cmds[-1].any() and steps.max() <= 2.0 * 1e-3 * (1 + 1e-12)
    assert live.counters.shutdown == len(cmds) and live.counters.brakes == 0
    nolimit = _live(ball)
    _run(nolimit, Robot(robot, q0), 5)
    assert not nolimit.shutdown(10 * MS).qd.any()  # zero at once


_event = st.one_of(
    st.tuples(st.just("state"), st.integers(-3, 40), st.sampled_from(
        ["good", "good", "good", "nan", "missing", "short", "inf_extra", "no_stamp", "far"]),
        st.floats(-0.3, 0.3)),
    st.tuples(st.just("tick"), st.integers(0, 120)),
    st.tuples(st.just("target"), st.integers(0, 1), st.sampled_from(["", "world"]),
              st.floats(-1e3, 1e3) | st.just(math.nan)),
    st.tuples(st.just("velocity"), st.integers(0, 1), st.floats(-2, 2) | st.just(math.inf)))


@settings(max_examples=25, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(st.lists(_event, min_size=1, max_size=60))
def test_no_message_sequence_breaks_the_node(ball, events):
    """Any sequence of joint states (good, NaN, missing, short, out of order, unstamped,
    absurd), silences, targets and velocities: nothing raises, every command is finite and
    inside the velocity limits, the counters add up, and a good state afterwards steps."""
    task, robot, gl, gu, cfg, q0 = ball
    live = _live(ball, orientation="soft")
    bot = Robot(robot, q0, seed=len(events))
    stamp, now, top = STAMP0, 0, STAMP0
    causes: dict[str, int] = {}
    for ev in events:
        cmd = None
        if ev[0] == "state":
            _, dstamp, kind, dq = ev
            stamp += dstamp * MS
            now += MS
            q = np.clip(bot.q + dq, robot.q_min, robot.q_max)
            pos, names = bot.state(q), list(bot.names)
            s = stamp
            if kind == "nan":
                pos[bot.at[0]] = math.nan
            elif kind == "missing":
                names, pos = names[1:], pos[1:]
            elif kind == "short":
                pos = pos[:-1]
            elif kind == "inf_extra":
                pos[bot.names.index("head_yaw")] = math.inf
            elif kind == "no_stamp":
                s = None
            elif kind == "far":  # the robot's clock jumps 11.6 days on, once
                s = stamp + 10**15
            cmd = live.joint_state(s, names, pos, [], now)
            if s is not None:
                top = max(top, s)
        elif ev[0] == "tick":
            now += ev[1] * MS
            cmd = live.tick(now)
        elif ev[0] == "target":
            p = robot.hand_positions(bot.q)[ev[1]] + ev[3] * 1e-3
            live.target(ev[1], ev[2], p, (0.0, 0.0, 0.0, 1.0))
        else:
            live.target_velocity(ev[1], "", [0.0, ev[2], 0.0], [0.0, 0.0, ev[2]], now)
        if cmd is not None:
            assert np.isfinite(cmd.qd).all()
            assert (np.abs(cmd.qd) <= robot.qd_max * (1 + 1e-12)).all()
            causes[cmd.cause] = causes.get(cmd.cause, 0) + 1
            bot.q = np.clip(bot.q + 1e-3 * cmd.qd, robot.q_min, robot.q_max)
    c = live.counters
    assert c.steps == causes.get("step", 0)
    assert c.brakes == sum(v for k, v in causes.items() if k != "step")
    for cause in ("out_of_order", "incomplete", "nan", "rejected"):
        assert causes.get(cause, 0) <= getattr(c, cause)
    assert c.states == sum(1 for ev in events if ev[0] == "state")
    # a good state after every stamp seen steps (the run starts if it had not)
    q = np.clip(bot.q, robot.q_min, robot.q_max)
    cmd = live.joint_state(top + MS, bot.names, bot.state(q), [], now + MS)
    assert cmd is not None and cmd.cause == "step"
