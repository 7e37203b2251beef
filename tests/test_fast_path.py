"""The planner's fast loop gives the trajectory of the plain reference loop (to 1e-9 rad)."""

from __future__ import annotations

import numpy as np
import pytest

import mgddf_pin.planner as planner_mod
from mgddf_pin import humanoid
from mgddf_pin.planner import Planner, PlannerConfig
from mgddf_pin.robot import DualArm, embedded_urdf
from mgddf_pin.solvers import StepProblem
from mgddf_pin.tasks import HandPath, ball_catch

TOL = 1e-9


@pytest.fixture(scope="module")
def setup():
    robot = DualArm(embedded_urdf(), humanoid.LEFT_FRAME, humanoid.RIGHT_FRAME)
    q0 = humanoid.start_posture()
    path = ball_catch(robot.hand_positions(q0), humanoid.BALL_CATCH_AMPLITUDE,
                      humanoid.BALL_CATCH_DURATION)
    gl, gu = humanoid.goal_band()
    return robot, q0, path, gl, gu


def assert_same(a, b, tol=TOL):
    assert a.q.shape == b.q.shape
    np.testing.assert_allclose(a.q, b.q, rtol=0, atol=tol)
    np.testing.assert_allclose(a.qd, b.qd, rtol=0, atol=1e3 * tol)
    np.testing.assert_allclose(a.qd_lower, b.qd_lower, rtol=0, atol=1e3 * tol)
    np.testing.assert_allclose(a.qd_upper, b.qd_upper, rtol=0, atol=1e3 * tol)
    np.testing.assert_allclose(a.p_act, b.p_act, rtol=0, atol=tol)
    np.testing.assert_array_equal(a.relaxed, b.relaxed)


def assert_invariants(traj):
    assert (traj.qd_lower <= traj.qd_upper).all()  # the box handed to the QP is ordered
    assert (traj.qd >= traj.qd_lower).all() and (traj.qd <= traj.qd_upper).all()  # clipped
    assert np.isfinite(traj.q).all()


@pytest.mark.parametrize("scheme", ["mvn", "rmp", "mke"])
def test_fast_equals_reference(setup, scheme):
    robot, q0, path, gl, gu = setup
    planner = Planner(robot, gl, gu, PlannerConfig(scheme=scheme))
    ref = planner.run(path, q0, duration=2.0, fast=False)
    fast = planner.run(path, q0, duration=2.0)
    assert fast.steps == ref.steps == 2000
    assert_same(ref, fast)
    assert_invariants(fast)
    assert fast.relaxed.sum() == 0


@pytest.mark.parametrize("scheme", ["mvn", "rmp"])
def test_fast_equals_reference_with_relaxed_steps(setup, scheme):
    """An unreachable target: the tracking equality is relaxed; short, relaxed steps cost.

    (MKE is left out: its relaxed ProxSuite steps take ~20 ms each.)
    """
    robot, q0, _path, gl, gu = setup
    start = robot.hand_positions(q0)
    far = start + np.array([[1.5, 1.5, 1.5], [1.5, -1.5, 1.5]])
    path = HandPath(np.array([0.0, 0.05]), np.stack([start, far]))
    planner = Planner(robot, gl, gu, PlannerConfig(scheme=scheme))
    ref = planner.run(path, q0, duration=0.06, fast=False)
    fast = planner.run(path, q0, duration=0.06)
    assert ref.relaxed.sum() > 0
    assert_same(ref, fast)
    assert_invariants(fast)
    assert fast.metrics().relaxed_steps == int(ref.relaxed.sum())


def test_fast_problem_log_equals_reference(setup):
    robot, q0, path, gl, gu = setup
    planner = Planner(robot, gl, gu, PlannerConfig(scheme="rmp"))
    log_ref: list[StepProblem] = []
    log_fast: list[StepProblem] = []
    planner.run(path, q0, duration=0.2, problem_log=log_ref, fast=False)
    planner.run(path, q0, duration=0.2, problem_log=log_fast)
    assert len(log_ref) == len(log_fast) == 200
    for a, b in zip(log_ref, log_fast, strict=True):
        for name in ("M", "c", "A", "b", "lb", "ub"):
            np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=0, atol=1e-12)


def test_mvn_solver_option_keeps_the_trajectory(setup, monkeypatch):
    """MVN runs ProxQP without its BCL update (fewer iterations); the trajectory stays put."""
    robot, q0, path, gl, gu = setup
    planner = Planner(robot, gl, gu, PlannerConfig(scheme="mvn"))
    tuned = planner.run(path, q0, duration=2.0)
    monkeypatch.setattr(planner_mod, "SOLVER_OPTIONS", {})
    default = planner.run(path, q0, duration=2.0, fast=False)
    np.testing.assert_allclose(tuned.q, default.q, rtol=0, atol=TOL)
    np.testing.assert_array_equal(tuned.relaxed, default.relaxed)


@pytest.mark.parametrize("variant", ["continuous", "mimic"])
@pytest.mark.parametrize("scheme", ["mvn", "mke"])
def test_fast_equals_reference_on_other_models(tmp_path, variant, scheme):
    """Models whose coordinates are not the arm joints one to one (continuous, mimic joints)."""
    from test_robots import BENT, two_arm_urdf  # tests/ is on sys.path under pytest

    if variant == "continuous":
        urdf = two_arm_urdf(tmp_path / "c.urdf", kinds={"yaw": "continuous"},
                            limits={"yaw": 'velocity="1.5"'})
    else:
        urdf = two_arm_urdf(tmp_path / "m.urdf", mimic=True)
    robot = DualArm(urdf, "l_hand", "r_hand", BENT)
    q0 = robot.start_posture()
    path = ball_catch(robot.hand_positions(q0), 0.04, 0.5)
    planner = Planner(robot, robot.q_min, robot.q_max, PlannerConfig(scheme=scheme))
    ref = planner.run(path, q0, fast=False)
    fast = planner.run(path, q0)
    assert_same(ref, fast)
    assert_invariants(fast)


def test_bench_smoke():
    """``mgddf bench`` machinery on a short task without Pink: the JSON keys, no timings."""
    from mgddf_pin.bench import format_table, run_bench

    res = run_bench(duration=0.3, rounds=1, warmup=10, pink=False)
    assert set(res["ours_median_us"]) == {"mvn", "rmp", "mke"}
    assert res["pink_median_us"] == {}
    for key in ("floor_median_us", "task_wall_s"):
        assert res[key] > 0
    assert "ours MVN" in format_table(res)
