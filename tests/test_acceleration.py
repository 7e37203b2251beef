"""Acceleration limits in the controller: the ball catch within a_max, random viable starts
near the limits never cross them, and the braking term is what keeps a racing joint inside."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mgddf_pin import Controller, ParameterError
from mgddf_pin.commands.cli import main
from mgddf_pin.io import humanoid
from mgddf_pin.loops.planner import run_embedded
from mgddf_pin.maths.viability import braking_distance, max_viable_speed
from mgddf_pin.step.config import PlannerConfig

DT = 1e-3


def test_ball_catch_within_the_acceleration_limit():
    _robot, free = run_embedded(PlannerConfig())
    _robot, limited = run_embedded(PlannerConfig(accel_max=5.0))
    f, m = free.metrics(), limited.metrics()
    assert f.max_accel > 5.0  # the limit is active: without it the commands jump
    assert m.max_accel <= 5.0 + 1e-9 and m.max_accel_excess <= 1e-9
    assert m.max_limit_excess_deg == 0.0
    assert m.max_band_excess_deg == f.max_band_excess_deg == 0.0
    assert m.max_tracking_error_m < 1e-3 and m.relaxed_steps == 0


def _near_limit_start(robot, rng, a_max):
    """Postures within 1 deg of a limit, velocities towards it that can still stop."""
    q = humanoid.start_posture().copy()
    qd = np.zeros(robot.n)
    for i in rng.choice(robot.n, size=4, replace=False):
        upper = rng.random() < 0.5
        gap = np.radians(rng.uniform(0.0, 1.0))
        q[i] = robot.q_max[i] - gap if upper else robot.q_min[i] + gap
        v = min(robot.qd_max[i], float(max_viable_speed(gap, a_max[i], DT)))
        v *= rng.uniform(0.0, 1.0)
        qd[i] = v if upper else -v
    return q, qd


@settings(max_examples=12, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 10_000), a_scale=st.floats(1.0, 50.0))
def test_random_viable_starts_never_cross_a_limit(humanoid_robot, seed, a_scale):
    robot = humanoid_robot
    rng = np.random.default_rng(seed)
    a_max = rng.uniform(1.0, 50.0, robot.n) * a_scale / 50.0 + 1.0
    cfg = PlannerConfig(accel_max={n: float(a) for n, a in zip(robot.joint_names, a_max,
                                                              strict=True)})
    gl, gu = robot.q_min, robot.q_max  # no gesture: the URDF limits themselves
    ctrl = Controller(robot, gl, gu, cfg, duration=1.0)
    q, qd = _near_limit_start(robot, rng, a_max)
    ctrl.reset(q, qd)
    p0 = robot.hand_positions(q)
    prev = qd.copy()
    for k in range(300):
        target = p0 + rng.normal(0.0, 0.3, (2, 3))  # far, random targets: push the joints
        qd = ctrl.step(k * DT, q, target, np.zeros((2, 3)))
        assert (ctrl.info.lo <= ctrl.info.hi).all()
        assert np.abs(qd - prev).max() <= a_max.max() * DT + 1e-9
        assert (np.abs(qd - prev) <= a_max * DT + 1e-9).all()
        q = q + DT * qd
        assert (q <= robot.q_max + 1e-12).all() and (q >= robot.q_min - 1e-12).all()
        prev = qd.copy()


def test_a_start_that_cannot_stop_is_reported(humanoid_robot):
    robot = humanoid_robot
    q = humanoid.start_posture().copy()
    i = robot.joint_names.index("L_elbow")
    q[i] = robot.q_max[i] - 1e-3
    qd = np.zeros(robot.n)
    qd[i] = robot.qd_max[i]
    ctrl = Controller(robot, robot.q_min, robot.q_max, PlannerConfig(accel_max=2.0),
                      duration=1.0)
    with pytest.raises(ParameterError) as err:
        ctrl.reset(q, qd)
    assert "L_elbow" in str(err.value) and "\n" not in str(err.value)


class AccelBoxOnly:
    """The acceleration box ``qd_prev +- a_max dt`` alone, without the braking term."""

    name = "accel box only"

    def __init__(self, a_max, qd0):
        self.delta, self.prev = a_max * DT, qd0.copy()

    def reset(self, q0, qd0):
        self.prev = qd0.copy()

    def box(self, t, q, out):
        out[0], out[1] = self.prev - self.delta, self.prev + self.delta

    def commit(self, qd):
        self.prev = qd.copy()


def test_the_braking_term_keeps_a_racing_joint_inside(humanoid_robot):
    """A joint at its velocity limit, just far enough from its limit to stop with a_max."""
    robot = humanoid_robot
    i = robot.joint_names.index("L_elbow")
    v, span = robot.qd_max[i], robot.q_max[i] - robot.q_min[i]
    a = v * v / (1.6 * span)  # its stopping distance is ~80 % of its range
    gap = float(DT * v + braking_distance(v, a, DT)) + 1e-9
    assert gap < span and 2.0 * gap > v  # eq. (34) alone lets it race on at first
    q = humanoid.start_posture().copy()
    q[i] = robot.q_max[i] - gap
    qd0 = np.zeros(robot.n)
    qd0[i] = v
    a_max = np.full(robot.n, a)
    p_far = robot.hand_positions(q) + np.array([[0.0, 0.0, 2.0], [0.0, 0.0, 2.0]])

    def run(ctrl):
        ctrl.reset(q, qd0)
        qk, worst = q.copy(), -np.inf
        for k in range(3000):
            qd = ctrl.step(k * DT, qk, p_far, np.zeros((2, 3)))
            qk = qk + DT * qd
            worst = max(worst, qk[i] - robot.q_max[i])
        return worst

    # without the braking term: eq. (34) and the velocity limit, then the acceleration box
    naive = Controller(robot, robot.q_min, robot.q_max, PlannerConfig(), duration=1.0,
                       limits=[AccelBoxOnly(a_max, qd0)])
    # the acceleration box is projected onto eq. (34): eq. (34) wins, the joint obeys a_max
    # only where they agree; run it with the acceleration box first instead:
    naive._set_limits([naive.limits[2], naive.limits[0], naive.limits[1]])
    assert run(naive) > 1e-3  # crosses its URDF limit
    braking = Controller(robot, robot.q_min, robot.q_max, PlannerConfig(accel_max=a),
                         duration=1.0)
    assert run(braking) <= 1e-12


def test_accel_flag_and_task_table(tmp_path, capsys):
    task = tmp_path / "t.toml"
    task.write_text(
        f'[robot]\nurdf = "{humanoid.TASK.robot.urdf}"\nleft_frame = "L_hand"\n'
        'right_frame = "R_hand"\n[trajectory]\namplitude = 0.05\nduration = 1.0\n'
        '[limits.acceleration]\nL_elbow = 3.0\n')
    assert main(["run", str(task), "--json"]) == 0
    assert main(["run", "--accel-max", "-2", "--duration", "0.1"]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    task.write_text(task.read_text().replace("L_elbow", "L_nope"))
    assert main(["run", str(task)]) == 2
    assert "L_nope" in capsys.readouterr().err
