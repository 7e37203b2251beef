"""The planner end to end on the embedded humanoid: the bounds it promises hold at every step."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mgddf_pin.io import humanoid
from mgddf_pin.io.record import Trajectory
from mgddf_pin.loops.planner import Planner, PlannerConfig
from mgddf_pin.maths.bounds import BoundParams
from mgddf_pin.maths.hand_paths import ball_catch
from mgddf_pin.step.schemes import MKE, objective


def plan(robot, config, q0=None, duration=humanoid.BALL_CATCH_DURATION,
         amplitude=humanoid.BALL_CATCH_AMPLITUDE):
    q0 = humanoid.start_posture() if q0 is None else q0
    path = ball_catch(robot.hand_positions(q0), amplitude, duration)
    gl, gu = humanoid.goal_band()
    return Planner(robot, gl, gu, config).run(path, q0)


def check_invariants(traj: Trajectory, tol: float = 1e-9) -> None:
    """No URDF limit crossed, velocity box ordered and inside the velocity limits."""
    assert (traj.q >= traj.q_min - tol).all() and (traj.q <= traj.q_max + tol).all()
    assert (traj.qd_lower <= traj.qd_upper).all()
    assert (np.abs(traj.qd) <= traj.qd_max + 1e-12).all()
    assert (traj.qd >= traj.qd_lower - 1e-12).all() and (traj.qd <= traj.qd_upper + 1e-12).all()


# the costly module fixtures, each built on one xdist worker (conftest.py)
ONE_WORKER_FIXTURES = ("default_runs",)


@pytest.fixture(scope="module")
def default_runs(humanoid_robot):
    return {method: plan(humanoid_robot, PlannerConfig(BoundParams(method)))
            for method in ("mgddf", "gddf")}


@pytest.mark.parametrize("scheme", ["mvn", "rmp", "mke"])
def test_ball_catch_defaults_hold_every_bound_and_track(humanoid_robot, default_runs, scheme):
    traj = (default_runs["mgddf"] if scheme == "mvn"
            else plan(humanoid_robot, PlannerConfig(scheme=scheme)))
    m = traj.metrics()
    check_invariants(traj)
    assert m.steps == 18000
    assert m.max_limit_excess_deg <= 1e-9
    assert m.budget_hits == 0
    assert m.max_tracking_error_m < 1e-3
    assert m.relaxed_steps == 0
    # the gesture actually happened: the wrists moved toward their goals
    i = traj.joint_names.index("L_wrist_pitch")
    assert traj.q[-1, i] - traj.q[0, i] > np.radians(5)


def test_gddf_holds_urdf_limits_and_mgddf_band_excess_is_no_larger(default_runs):
    g, m = default_runs["gddf"].metrics(), default_runs["mgddf"].metrics()
    check_invariants(default_runs["gddf"])
    assert g.max_limit_excess_deg <= 1e-9
    assert g.max_band_excess_deg > 0.1  # GDDF lags its moving band (the paper's finding)
    assert m.max_band_excess_deg <= g.max_band_excess_deg


def test_mke_uses_the_crba_inertia(humanoid_robot):
    q = humanoid.start_posture()
    M, c = objective(MKE(humanoid_robot), q, humanoid_robot.n)
    assert np.allclose(M, M.T) and np.all(np.linalg.eigvalsh(M) > 0)
    # arms are independent once the torso is locked
    assert np.allclose(M[:7, 7:], 0.0)
    # kinetic energy of a velocity equals 1/2 qd^T M qd computed by Pinocchio's RNEA route
    import pinocchio as pin
    qd = np.linspace(-1, 1, 14)
    m, d = humanoid_robot.model, humanoid_robot.data
    pin.computeKineticEnergy(m, d, q, qd)
    assert d.kinetic_energy == pytest.approx(0.5 * qd @ M @ qd, rel=1e-9)


def test_jacobian_matches_finite_differences(humanoid_robot):
    rng = np.random.default_rng(3)
    r = humanoid_robot
    for _ in range(3):
        q = r.q_min + rng.uniform(0.2, 0.8, r.n) * (r.q_max - r.q_min)
        p, J = r.kinematics(q)
        eps = 1e-6
        Jfd = np.empty_like(J)
        for i in range(r.n):
            dq = np.zeros(r.n)
            dq[i] = eps
            Jfd[:, i] = (r.kinematics(q + dq)[0] - r.kinematics(q - dq)[0]) / (2 * eps)
        assert np.allclose(J, Jfd, atol=1e-7)
        assert np.allclose(p.reshape(2, 3), r.hand_positions(q))


def test_trajectory_roundtrip(tmp_path, humanoid_robot):
    traj = plan(humanoid_robot, PlannerConfig(), duration=0.2)
    path = traj.save(tmp_path / "traj.npz")
    back = Trajectory.load(path)
    assert back.joint_names == traj.joint_names
    assert np.array_equal(back.q, traj.q) and np.array_equal(back.relaxed, traj.relaxed)
    assert back.meta["method"] == "mgddf"
    assert back.metrics().to_dict() == traj.metrics().to_dict()


def test_unreachable_target_degrades_tracking_not_limits(humanoid_robot):
    q0 = humanoid.start_posture()
    traj = plan(humanoid_robot, PlannerConfig(dt=0.01), q0=q0, duration=0.5, amplitude=5.0)
    m = traj.metrics()
    check_invariants(traj)
    assert m.relaxed_steps > 0
    assert m.max_tracking_error_m > 0.1


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    method=st.sampled_from(["gddf", "mgddf"]),
    scheme=st.sampled_from(["mvn", "rmp", "mke"]),
    rho=st.floats(0.05, 5.0),
    N=st.floats(1.0, 20.0),
    kappa=st.floats(0.05, 0.95),
    nu=st.floats(0.5, 100.0),
    frac=st.lists(st.floats(0.0, 1.0), min_size=14, max_size=14),
    amplitude=st.floats(0.0, 0.3),
)
def test_no_urdf_limit_is_ever_crossed(humanoid_robot, method, scheme, rho, N, kappa, nu, frac,
                                       amplitude):
    """Random parameter groups and random start postures inside the limits: bounds hold."""
    r = humanoid_robot
    dt = min(0.01, 1.0 / nu)
    q0 = np.clip(r.q_min + np.array(frac) * (r.q_max - r.q_min), r.q_min, r.q_max)
    cfg = PlannerConfig(BoundParams(method, rho, N, kappa, nu), scheme=scheme, dt=dt)
    traj = plan(r, cfg, q0=q0, duration=0.6, amplitude=amplitude)
    check_invariants(traj)
    assert traj.metrics().max_limit_excess_deg == 0.0
