"""Joint kinds on small URDFs written here, and the example-robot-data robots (issue 5)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import yourdfpy

from mgddf_pin.loops.planner import Planner, PlannerConfig
from mgddf_pin.maths.hand_paths import HandPath, ball_catch
from mgddf_pin.model import presets as erd
from mgddf_pin.model.robot import DEFAULT_VELOCITY_LIMIT, DualArm, embedded_urdf

INERTIAL = ('<inertial><mass value="1"/><origin xyz="0.15 0 0"/><inertia ixx="0.01" ixy="0" '
            'ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>')
AXES = {"yaw": "0 0 1", "pitch": "0 1 0", "lift": "0 1 0"}


def joint_xml(name: str, parent: str, child: str, origin: str, axis: str, kind: str = "revolute",
              limit: str = 'lower="-2" upper="2" velocity="2"', mimic: str = "") -> str:
    lim = f'<limit effort="10" {limit}/>' if limit is not None else ""
    return (f'<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="{origin}"/><axis xyz="{axis}"/>{lim}{mimic}</joint>')


def two_arm_urdf(path: Path, kinds: dict[str, str] | None = None,
                 limits: dict[str, str | None] | None = None, mimic: bool = False) -> Path:
    """A torso and two arms ``{l,r}_yaw, {l,r}_pitch, {l,r}_elbow`` (+ ``{l,r}_wrist`` mimicking
    the elbow when ``mimic``), hands ``l_hand``/``r_hand``. ``kinds`` / ``limits``: per joint
    suffix (``yaw``, ``pitch``, ``elbow``) the URDF type and the <limit> attributes."""
    kinds, limits = kinds or {}, limits or {}
    parts = ['<robot name="two_arm">', f'<link name="torso">{INERTIAL}</link>']
    for side, y in (("l", 0.2), ("r", -0.2)):
        prev = "torso"
        chain = [("yaw", f"0 {y} 0.5", "0 0 1"), ("pitch", "0 0 0", "0 1 0"),
                 ("elbow", "0.3 0 0", "0 1 0")] + ([("wrist", "0.2 0 0", "0 1 0")] if mimic else [])
        for suffix, origin, axis in chain:
            kind = kinds.get(suffix, "revolute")
            if kind == "prismatic":
                axis = "0 1 0"
            link = f"{side}_{suffix}_link"
            parts.append(f'<link name="{link}">{INERTIAL}</link>')
            lim = limits.get(suffix, 'lower="-2" upper="2" velocity="2"')
            if kind == "prismatic" and suffix not in limits:
                lim = 'lower="-0.2" upper="0.2" velocity="0.5"'
            mim = ""
            if suffix == "wrist":
                lim = 'lower="-0.5" upper="0.5" velocity="1"'
                mim = f'<mimic joint="{side}_elbow" multiplier="0.5" offset="0.0"/>'
            parts.append(joint_xml(f"{side}_{suffix}", prev, link, origin, axis, kind,
                                   None if kind == "continuous" and suffix not in limits else lim,
                                   mim))
            prev = link
        parts.append(f'<link name="{side}_hand"/>')
        parts.append(f'<joint name="{side}_hand_joint" type="fixed"><parent link="{prev}"/>'
                     f'<child link="{side}_hand"/><origin xyz="0.3 0 0"/></joint>')
    parts.append("</robot>")
    path.write_text("\n".join(parts))
    return path


BENT = {"l_pitch": -0.3, "l_elbow": 0.9, "r_pitch": -0.3, "r_elbow": 0.9}


def plan_ball_catch(robot: DualArm, posture=None, duration=1.0, amplitude=0.03,
                    config: PlannerConfig | None = None):
    q0 = robot.start_posture() if posture is None else posture
    path = ball_catch(robot.hand_positions(q0), amplitude, duration)
    traj = Planner(robot, robot.q_min, robot.q_max, config).run(path, q0)
    return traj, traj.metrics()


def assert_safe(m, tracking=1e-3) -> None:
    assert m.max_limit_excess_deg == 0.0
    assert m.budget_hits == 0
    assert math.isfinite(m.max_tracking_error_m)
    assert m.max_tracking_error_m < tracking


# --------------------------------------------------------------------- joint kinds
def test_revolute_fixed_root(tmp_path):
    robot = DualArm(two_arm_urdf(tmp_path / "r.urdf"), "l_hand", "r_hand", BENT)
    assert robot.joint_names == ["l_yaw", "l_pitch", "l_elbow", "r_yaw", "r_pitch", "r_elbow"]
    assert np.allclose(robot.q_min, -2) and np.allclose(robot.q_max, 2)
    _traj, m = plan_ball_catch(robot)
    assert_safe(m)
    assert m.relaxed_steps == 0


def test_continuous_joint_unbounded_position_velocity_held(tmp_path):
    urdf = two_arm_urdf(tmp_path / "c.urdf", kinds={"yaw": "continuous"},
                        limits={"yaw": 'velocity="1.5"'})
    robot = DualArm(urdf, "l_hand", "r_hand", BENT)
    i = robot.joint_names.index("l_yaw")
    assert robot.continuous[i] and robot.q_min[i] == -np.inf and robot.q_max[i] == np.inf
    assert robot.qd_max[i] == 1.5
    q0 = robot.start_posture()
    q0[i] = 3.0  # any angle is a valid start for a continuous joint
    traj, m = plan_ball_catch(robot, q0, amplitude=0.04)
    assert_safe(m)
    assert np.isfinite(traj.qd_lower).all() and np.isfinite(traj.qd_upper).all()
    assert np.all(traj.qd_lower[:, i] >= -1.5) and np.all(traj.qd_upper[:, i] <= 1.5)
    assert np.isinf(traj.limit_lower[:, i]).all()


def test_prismatic_joint(tmp_path):
    urdf = two_arm_urdf(tmp_path / "p.urdf", kinds={"yaw": "prismatic"})
    robot = DualArm(urdf, "l_hand", "r_hand", BENT)
    i = robot.joint_names.index("l_yaw")
    assert (robot.q_min[i], robot.q_max[i], robot.qd_max[i]) == (-0.2, 0.2, 0.5)
    _traj, m = plan_ball_catch(robot)
    assert_safe(m)


def test_mimic_joint_follows_its_primary_and_tightens_its_limits(tmp_path):
    posture = {**BENT, "l_elbow": 0.4, "r_elbow": 0.4}
    robot = DualArm(two_arm_urdf(tmp_path / "m.urdf", mimic=True), "l_hand", "r_hand", posture)
    assert "l_wrist" not in robot.joint_names and len(robot.joint_names) == 6
    assert robot.mimics["l_wrist"] == ("l_elbow", 0.5, 0.0)
    i = robot.joint_names.index("l_elbow")
    # wrist = 0.5 elbow in [-0.5, 0.5]  ->  elbow in [-1, 1]; wrist speed 1 -> elbow 2
    assert (robot.q_min[i], robot.q_max[i]) == (-1.0, 1.0)
    # the Jacobian includes the mimic joint's motion: compare with finite differences
    q = robot.start_posture()
    p, J = robot.kinematics(q)
    p, J = p.copy(), J.copy()
    e = 1e-7
    dq = np.zeros(robot.n)
    dq[i] = e
    fd = (robot.hand_positions(q + dq).reshape(6) - p) / e
    assert np.allclose(J[:, i], fd, atol=1e-5)
    _traj, m = plan_ball_catch(robot)
    assert_safe(m)


def test_free_flyer_root_is_locked(tmp_path):
    urdf = two_arm_urdf(tmp_path / "f.urdf")
    robot = DualArm(urdf, "l_hand", "r_hand", BENT, root_joint=pin.JointModelFreeFlyer())
    assert robot.full_model.nq == 6 + 7 and robot.model.nq == 6
    fixed = DualArm(urdf, "l_hand", "r_hand", BENT)
    q = robot.start_posture()
    assert np.allclose(robot.hand_positions(q), fixed.hand_positions(q))
    _traj, m = plan_ball_catch(robot)
    assert_safe(m)


@pytest.mark.parametrize("kind", ["revolute", "continuous"])
def test_zero_or_missing_velocity_limit_defaults_with_warning(tmp_path, kind):
    # revolute: velocity="0"; continuous: no <limit> element at all (urdfdom refuses a
    # revolute <limit> without velocity: that is a parse error, see test_bad_input)
    limits = {"elbow": 'lower="-2" upper="2" velocity="0"'} if kind == "revolute" else {}
    urdf = two_arm_urdf(tmp_path / "v.urdf", kinds={"elbow": kind}, limits=limits)
    with pytest.warns(UserWarning, match="velocity limit"):
        robot = DualArm(urdf, "l_hand", "r_hand", BENT)
    i = robot.joint_names.index("l_elbow")
    assert robot.qd_max[i] == DEFAULT_VELOCITY_LIMIT


def test_default_start_posture_inside_middle_80_percent(tmp_path):
    urdf = two_arm_urdf(tmp_path / "s.urdf", limits={"elbow": 'lower="0.5" upper="2.5" '
                                                             'velocity="2"'})
    robot = DualArm(urdf, "l_hand", "r_hand")
    q0 = robot.start_posture()
    i = robot.joint_names.index("l_elbow")
    assert q0[i] == pytest.approx(0.5 + 0.1 * 2.0)  # neutral 0 clipped to 10% above the limit
    assert q0[robot.joint_names.index("l_yaw")] == 0.0  # neutral inside: kept


# --------------------------------------------------------------------- example-robot-data
def test_erd_lists_and_resolves():
    urdfs = erd.list_urdfs()
    assert "talos_reduced" in urdfs and urdfs["baxter"].is_file()
    r = erd.resolve("ur5_robot")
    assert r.urdf.is_file() and r.left_frame is None
    assert erd.package_dirs()[0].joinpath("example-robot-data").is_dir()


@pytest.mark.parametrize("name", ["talos", "baxter", "romeo"])
def test_ball_catch_on_erd_robot(name):
    r = erd.resolve(name)
    robot = DualArm(r.urdf, r.left_frame, r.right_frame, r.posture, r.package_dirs)
    assert robot.n_left == robot.n_right == 7
    traj, m = plan_ball_catch(robot, duration=2.0, amplitude=0.05)
    assert_safe(m)
    assert m.relaxed_steps == 0
    assert np.all(np.abs(traj.qd) <= robot.qd_max + 1e-12)


# --------------------------------------------------------------------- yourdfpy cross-check
def _yourdfpy_limits(urdf: Path, names: list[str]):
    model = yourdfpy.URDF.load(str(urdf), build_scene_graph=False, load_meshes=False)
    joints = {j.name: j for j in model.robot.joints}
    lo, hi, vel = [], [], []
    for n in names:
        j = joints[n]
        if j.type == "continuous":
            lo.append(-np.inf)
            hi.append(np.inf)
        else:
            lo.append(j.limit.lower)
            hi.append(j.limit.upper)
        vel.append(j.limit.velocity if j.limit is not None and j.limit.velocity else
                   DEFAULT_VELOCITY_LIMIT)
    return np.array(lo, float), np.array(hi, float), np.array(vel, float)


@pytest.mark.parametrize("which", ["embedded", "talos", "baxter"])
def test_limits_match_yourdfpy(which):
    if which == "embedded":
        robot = DualArm(embedded_urdf(), "L_hand", "R_hand")
    else:
        r = erd.resolve(which)
        robot = DualArm(r.urdf, r.left_frame, r.right_frame, r.posture)
    lo, hi, vel = _yourdfpy_limits(robot.urdf_path, robot.joint_names)
    assert np.array_equal(robot.q_min, lo)
    assert np.array_equal(robot.q_max, hi)
    assert np.array_equal(robot.qd_max, vel)


# --------------------------------------------------------------------- unreachable target
def test_unreachable_waypoint_holds_limits_and_reports(tmp_path):
    robot = DualArm(two_arm_urdf(tmp_path / "u.urdf"), "l_hand", "r_hand", BENT)
    q0 = robot.start_posture()
    start = robot.hand_positions(q0)
    far = start + np.array([5.0, 0.0, 0.0])
    path = HandPath(np.array([0.0, 0.5]), np.stack([start, far]))
    traj = Planner(robot, robot.q_min, robot.q_max).run(path, q0)
    m = traj.metrics()
    assert m.max_limit_excess_deg == 0.0
    assert m.budget_hits == 0
    assert m.relaxed_steps > 0
    assert 4.0 < m.max_tracking_error_m < 6.0
    assert np.isfinite(traj.q).all()
