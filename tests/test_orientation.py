"""Issue 12: the hands' orientation task, the two-hand relative task, their metrics, the task
file keys and flags, the replay page's hand axes and the bench rows.

Jacobians and signs are checked against finite differences of Pinocchio's forward kinematics;
the runs are the embedded humanoid's ball catch (18 s) and the Baxter / Talos presets (3 s).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from browser import changed, needs_chromium, screenshot

from mgddf_pin import Controller
from mgddf_pin.commands.cli import main
from mgddf_pin.exceptions import ParameterError, TaskError
from mgddf_pin.io import humanoid
from mgddf_pin.io.record import Trajectory
from mgddf_pin.io.taskfile import load_task, parse_task
from mgddf_pin.loops.planner import plan_task, run_embedded
from mgddf_pin.model import presets as erd
from mgddf_pin.step.config import PlannerConfig
from mgddf_pin.step.tasks import HandOrientationTask, OrientationPath, RelativePoseTask
from mgddf_pin.step.tasks.orientation import (
    hand_rotations,
    rotation_angle_deg,
    rotation_from_quat,
    rotation_from_rpy_deg,
)
from mgddf_pin.step.tasks.relative import relative_pose

needs_erd = pytest.mark.skipif(erd.prefix() is None, reason="example-robot-data not installed")


def poses(robot, q):
    """(p (2, 3), R (2, 3, 3)) of the hands at q."""
    return robot.hand_positions(q), hand_rotations(robot, q)


def bound_rows(task, robot, q):
    """The task's (A, b) at q, after the position task's kinematics call."""
    A, b = np.zeros((task.rows, robot.n)), np.zeros(task.rows)
    task.bind(A, b)
    robot.kinematics(q)
    task.write(0.0, q)
    return A, b


# the costly module fixtures, each built on one xdist worker (conftest.py)
ONE_WORKER_FIXTURES = ("ball_catch_runs", "axes_run")


@pytest.fixture(scope="module")
def q_test():
    rng = np.random.default_rng(12)
    return humanoid.start_posture() + rng.uniform(-0.3, 0.3, 14)


# ------------------------------------------------------------------------ Jacobians
def test_orientation_rows_are_the_world_angular_velocity(humanoid_robot, q_test):
    """``J_w qd`` = the hands' world angular velocity: ``log3(R(q + h qd) R(q)^T) / h``."""
    robot, q = humanoid_robot, q_test
    A, _ = bound_rows(HandOrientationTask(robot, 0.0), robot, q)
    rng = np.random.default_rng(1)
    h = 1e-6
    for _ in range(3):
        qd = rng.normal(size=robot.n)
        Rp, Rm = hand_rotations(robot, q + h * qd), hand_rotations(robot, q - h * qd)
        fd = np.concatenate([pin.log3(Rp[i] @ Rm[i].T) / (2 * h) for i in range(2)])
        assert np.abs(A @ qd - fd).max() < 1e-7 * max(1.0, np.abs(fd).max())


def test_orientation_error_sign_and_frame(humanoid_robot, q_test):
    """A step that meets ``J_w qd = K log3(R_d R^T)`` exactly shrinks the error by
    ``(1 - K dt)``: the error is the world-frame rotation from the hand to its target."""
    robot, q = humanoid_robot, q_test
    K, dt = 20.0, 1e-3
    task = HandOrientationTask(robot, K)
    R0 = hand_rotations(robot, q)
    offsets = [rotation_from_rpy_deg([2.0, -1.0, 3.0]), rotation_from_rpy_deg([-1.5, 2.5, 0.5])]
    R_des = np.stack([offsets[i] @ R0[i] for i in range(2)])  # world-axes offsets
    task.set_target(lambda t: (R_des, np.zeros((2, 3))))
    A, b = bound_rows(task, robot, q)
    qd = np.linalg.lstsq(A, b, rcond=None)[0]
    R1 = hand_rotations(robot, q + dt * qd)
    for i in range(2):
        e0 = pin.log3(R_des[i] @ R0[i].T)
        e1 = pin.log3(R_des[i] @ R1[i].T)
        assert np.linalg.norm(e1 - (1 - K * dt) * e0) < 1e-3 * np.linalg.norm(e0) * K * dt


def test_relative_jacobian_finite_differences_and_adjoint(humanoid_robot, q_test):
    """The relative-pose rows against finite differences of ``(p_rel, R_rel)`` and against the
    LOCAL-frame form ``diag(R_rel, R_rel) (J_l^L - Ad(T_rel^-1) J_r^L)``."""
    robot, q = humanoid_robot, q_test
    A, _ = bound_rows(RelativePoseTask(robot, 0.0), robot, q)
    rng = np.random.default_rng(2)
    h = 1e-6
    for _ in range(3):
        qd = rng.normal(size=robot.n)
        pp, Rp = relative_pose(*poses(robot, q + h * qd))
        pm, Rm = relative_pose(*poses(robot, q - h * qd))
        fd = np.concatenate([(pp - pm) / (2 * h), pin.log3(Rp @ Rm.T) / (2 * h)])
        assert np.abs(A @ qd - fd).max() < 1e-7 * max(1.0, np.abs(fd).max())
    # the adjoint form
    m, d = robot.model, robot.data
    pin.computeJointJacobians(m, d, q)
    pin.updateFramePlacements(m, d)
    Tl, Tr = d.oMf[robot.left_frame_id], d.oMf[robot.right_frame_id]
    Jl = pin.getFrameJacobian(m, d, robot.left_frame_id, pin.LOCAL)
    Jr = pin.getFrameJacobian(m, d, robot.right_frame_id, pin.LOCAL)
    T_rel = Tr.inverse() * Tl
    body = Jl - T_rel.inverse().action @ Jr
    R_rel = T_rel.rotation
    assert np.abs(np.vstack([R_rel @ body[:3], R_rel @ body[3:]]) - A).max() < 1e-12


def test_jacobians_on_a_robot_with_a_continuous_joint(tmp_path):
    """The column selection of a reduced model whose coordinates are not its velocities
    (a continuous joint stores cos, sin): the rows still match finite differences."""
    from test_robots import BENT, two_arm_urdf  # tests/ is on sys.path under pytest

    from mgddf_pin.model.robot import DualArm

    robot = DualArm(two_arm_urdf(tmp_path / "c.urdf", kinds={"yaw": "continuous"}),
                    "l_hand", "r_hand", posture=BENT)
    assert not robot._identity
    q = robot.start_posture() + 0.2
    rng = np.random.default_rng(3)
    h = 1e-6
    for task in (HandOrientationTask(robot, 0.0), RelativePoseTask(robot, 0.0)):
        A, _ = bound_rows(task, robot, q)
        qd = rng.normal(size=robot.n)
        if task.name == "orientation":
            Rp, Rm = hand_rotations(robot, q + h * qd), hand_rotations(robot, q - h * qd)
            fd = np.concatenate([pin.log3(Rp[i] @ Rm[i].T) / (2 * h) for i in range(2)])
        else:
            pp, Rp = relative_pose(*poses(robot, q + h * qd))
            pm, Rm = relative_pose(*poses(robot, q - h * qd))
            fd = np.concatenate([(pp - pm) / (2 * h), pin.log3(Rp @ Rm.T) / (2 * h)])
        assert np.abs(A @ qd - fd).max() < 1e-7 * max(1.0, np.abs(fd).max())


def test_relative_error_sign(humanoid_robot, q_test):
    robot, q = humanoid_robot, q_test
    K, dt = 20.0, 1e-3
    task = RelativePoseTask(robot, K)
    task.reset(humanoid.start_posture())           # the target: the start's relative pose
    A, b = bound_rows(task, robot, q)
    qd = np.linalg.lstsq(A, b, rcond=None)[0]
    p0, R0 = relative_pose(*poses(robot, q))
    p1, R1 = relative_pose(*poses(robot, q + dt * qd))
    for (e0, e1) in ((task.p_rel0 - p0, task.p_rel0 - p1),
                     (pin.log3(task.R_rel0 @ R0.T), pin.log3(task.R_rel0 @ R1.T))):
        assert np.linalg.norm(e1 - (1 - K * dt) * e0) < 2e-2 * np.linalg.norm(e0) * K * dt


def test_orientation_path_slerps_between_waypoints():
    R1, R2 = rotation_from_rpy_deg([0, 0, 40]), rotation_from_quat([0.9, 0.1, 0.3, 0.0])
    rots = np.stack([np.stack([np.eye(3), np.eye(3)]), np.stack([R1, R2]),
                     np.stack([np.eye(3), R2])])
    path = OrientationPath([0.0, 1.0, 3.0], rots)
    for t, k in ((0.0, 0), (1.0, 1), (3.0, 2), (5.0, 2)):
        assert np.abs(path.sample(t)[0] - rots[k]).max() < 1e-12
    # halfway (h(1/2) = 1/2): the rotation by half the angle about the same axis
    mid = path.sample(0.5)[0][0]
    assert rotation_angle_deg(mid) == pytest.approx(20.0)
    assert rotation_angle_deg(mid.T @ R1) == pytest.approx(20.0)
    # omega is the world angular velocity of R_d(t); zero at the waypoints and after the end
    h = 1e-6
    for t in (0.3, 1.7, 2.2):
        Rp, Rm = path.sample(t + h)[0].copy(), path.sample(t - h)[0].copy()  # buffers reused
        fd = [pin.log3(Rp[i] @ Rm[i].T) / (2 * h) for i in range(2)]
        assert np.abs(path.sample(t)[1] - np.array(fd)).max() < 1e-6
    assert np.abs(path.sample(1.0)[1]).max() == 0.0 and np.abs(path.sample(4.0)[1]).max() == 0


# ------------------------------------------------------------------------ config
def test_config_defaults_and_validation():
    cfg = PlannerConfig()
    assert (cfg.orientation, cfg.relative) == ("off", "off")
    d = PlannerConfig(orientation="soft", relative_weight=3.0).to_dict()
    assert d["orientation"] == "soft" and d["relative_weight"] == 3.0
    for kw, word in ((dict(orientation="full"), "off, soft, hard"),
                     (dict(relative=True), "off, soft, hard"),
                     (dict(orientation_weight=0.0), "orientation_weight"),
                     (dict(relative_weight=float("nan")), "relative_weight")):
        with pytest.raises(ParameterError, match=word):
            PlannerConfig(**kw).validate()


def test_default_controller_has_only_the_position_task(humanoid_robot):
    gl, gu = humanoid.goal_band()
    ctrl = Controller(humanoid_robot, gl, gu, duration=2.0)
    assert ctrl.tasks == [ctrl.position] and ctrl.orientation is None and ctrl.relative is None
    ctrl = Controller(humanoid_robot, gl, gu, PlannerConfig(orientation="hard", relative="soft"),
                      duration=2.0)
    assert [t.name for t in ctrl.tasks] == ["position", "relative", "orientation"]
    assert ctrl.relative.soft and not ctrl.orientation.soft
    assert ctrl.A.shape == (12, 14) and ctrl._As.shape == (6, 14)


# ------------------------------------------------------------------------ runs
@pytest.fixture(scope="module")
def ball_catch_runs():
    return {mode: run_embedded(PlannerConfig(orientation=mode))[1] for mode in ("off", "soft")}


def test_ball_catch_soft_orientation(ball_catch_runs):
    off, soft = (ball_catch_runs[k].metrics() for k in ("off", "soft"))
    for m in (off, soft):
        assert m.max_tracking_error_m < 1e-3
        assert m.relaxed_steps == 0 and m.budget_hits == 0
        assert m.max_limit_excess_deg == 0.0 and m.max_band_excess_deg == 0.0
    # measured, not zero by construction: with the task off the closing wrists turn the hands
    assert off.max_orientation_error_deg > 5.0
    assert soft.max_orientation_error_deg < off.max_orientation_error_deg - 2.0
    assert soft.relaxed_orientation_steps == 0 and soft.relaxed_position_steps == 0


def test_hard_orientation_on_the_humanoid_relaxes_orientation_first(humanoid_robot):
    """The gesture closes the 7-joint arms' wrists: position + orientation (6 rows per arm)
    cannot all be met; the orientation rows are relaxed, never the positions."""
    robot, traj = run_embedded(PlannerConfig(orientation="hard"), duration=3.0)
    m = traj.metrics()
    assert m.relaxed_orientation_steps > 0.9 * m.steps
    assert m.relaxed_position_steps == 0 and m.relaxed_relative_steps == 0
    assert m.max_tracking_error_m < 1e-3
    assert m.max_limit_excess_deg == 0.0 and m.max_band_excess_deg == 0.0
    gl, gu = humanoid.goal_band()
    ctrl = Controller(robot, gl, gu, PlannerConfig(orientation="hard"), duration=3.0)
    q0 = humanoid.start_posture()
    ctrl.reset(q0)
    p = robot.hand_positions(q0)
    ctrl.step(0.0, q0, p, np.zeros((2, 3)))
    assert ctrl.info.relaxed_tasks == ("orientation",)


def run_json(argv, capsys) -> dict:
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


@needs_erd
@pytest.mark.parametrize("robot", ["baxter", "talos"])
def test_presets_hard_orientation(robot, capsys):
    base = ["run", "--robot", robot, "--duration", "3", "--amplitude", "0.05", "--json"]
    off = run_json(base, capsys)
    s = run_json(base + ["--orientation", "hard"], capsys)
    assert s["orientation"] == "hard"
    assert s["max_orientation_error_deg"] < 0.1 < off["max_orientation_error_deg"]
    assert s["max_tracking_error_m"] < 1e-3
    assert s["relaxed_steps"] == 0 and s["budget_hits"] == 0
    assert s["max_limit_excess_deg"] == 0.0


@needs_erd
def test_baxter_relative_hard_keeps_the_hands_apart(capsys, tmp_path):
    out = tmp_path / "rel.npz"
    s = run_json(["run", "--robot", "baxter", "--relative", "hard", "--duration", "3",
                  "--amplitude", "0.05", "--json", "--out", str(out)], capsys)
    traj = Trajectory.load(out)
    dist = np.linalg.norm(traj.p_act[:, 0] - traj.p_act[:, 1], axis=-1)
    assert np.abs(dist - dist[0]).max() < 1e-3
    assert s["max_relative_error_m"] < 1e-4 and s["max_relative_error_deg"] < 0.01
    assert s["relaxed_steps"] == 0 and s["max_limit_excess_deg"] == 0.0
    soft = run_json(["run", "--robot", "baxter", "--relative", "soft", "--relative-weight",
                     "100", "--duration", "3", "--amplitude", "0.05", "--json"], capsys)
    off = run_json(["run", "--robot", "baxter", "--duration", "3", "--amplitude", "0.05",
                    "--json"], capsys)
    assert soft["max_relative_error_m"] < off["max_relative_error_m"]
    assert soft["max_relative_error_deg"] < off["max_relative_error_deg"]


WAYPOINTS = """
[robot]
name = "baxter"
[trajectory]
kind = "waypoints"
times = [1.5, 3.0]
left = [[0, 0, 0.03], [0, 0, 0]]
right = [[0, 0, 0.03], [0, 0, 0]]
left_rpy_deg = [[0, 0, 20], [0, 0, 0]]
right_quat = [[0.9961947, 0.0871557, 0, 0], [1, 0, 0, 0]]
[task]
orientation = "{mode}"
"""


@needs_erd
def test_waypoint_orientations_in_a_task_file(tmp_path):
    results = {}
    for mode in ("hard", "off"):
        path = tmp_path / f"{mode}.toml"
        path.write_text(WAYPOINTS.format(mode=mode))
        task = load_task(path)
        assert task.planner_config().orientation == mode
        robot, traj = plan_task(task)
        results[mode] = traj
    hard, off = results["hard"], results["off"]
    # the targets: the start rotated about world z by 20 deg (left), world x by 10 deg (right)
    R0 = hard.R_act[0]
    k = int(np.argmin(np.abs(hard.t - 1.5)))
    assert rotation_angle_deg(hard.R_des[k, 0] @ R0[0].T) == pytest.approx(20.0, abs=1e-6)
    assert rotation_angle_deg(hard.R_des[k, 1] @ R0[1].T) == pytest.approx(10.0, abs=1e-4)
    assert np.abs(hard.R_des[-1] - R0).max() < 1e-9
    mh, mo = hard.metrics(), off.metrics()
    assert mh.max_orientation_error_deg < 0.1 and mh.relaxed_steps == 0
    assert mh.max_tracking_error_m < 1e-3 and mh.max_limit_excess_deg == 0.0
    assert mo.max_orientation_error_deg > 15.0           # off: the hands did not turn


@pytest.mark.parametrize("table, word", [
    ("[task]\norientation = 'full'", "task.orientation = 'full'; choose one of: off, soft, "
                                     "hard"),
    ("[task]\nrelative = 1", "task.relative = 1 must be a non-empty string"),
    ("[task]\norientation_weight = -2.0", "task.orientation_weight = -2 must be > 0"),
    ("[task]\nrelativ = 'hard'", "unknown key 'relativ' in \\[task\\]"),
    ("[trajectory]\nkind = 'waypoints'\ntimes = [1.0]\nleft = [[0, 0, 0]]\n"
     "right = [[0, 0, 0]]\nleft_rpy_deg = [[0, 0]]", r"left_rpy_deg\[0\] = \[0, 0\]"),
    ("[trajectory]\nkind = 'waypoints'\ntimes = [1.0]\nleft = [[0, 0, 0]]\n"
     "right = [[0, 0, 0]]\nright_quat = [[0, 0, 0, 0]]", "non-zero length"),
    ("[trajectory]\nkind = 'waypoints'\ntimes = [1.0]\nleft = [[0, 0, 0]]\n"
     "right = [[0, 0, 0]]\nleft_quat = [[1, 0, 0, 0]]\nleft_rpy_deg = [[0, 0, 0]]",
     "both left_rpy_deg and left_quat"),
    ("[trajectory]\nkind = 'waypoints'\ntimes = [1.0, 2.0]\nleft = [[0, 0, 0], [0, 0, 0]]\n"
     "right = [[0, 0, 0], [0, 0, 0]]\nleft_rpy_deg = [[0, 0, 0]]", "must list 2 orientations"),
    ("[trajectory]\nleft_rpy_deg = [[0, 0, 0]]", "does not apply to kind = 'ball_catch'"),
])
def test_bad_task_file_values_are_one_line_errors(table, word):
    import tomllib

    with pytest.raises(TaskError, match=word) as exc:
        parse_task(tomllib.loads("[robot]\nurdf = 'a.urdf'\n" + table), Path("."), "t.toml")
    assert "\n" not in str(exc.value)


def _exit_code(argv):
    try:
        return main(argv)
    except SystemExit as exc:
        return int(exc.code)


@pytest.mark.parametrize("args, word", [
    (["--orientation", "full"], "orientation = 'full' is unknown; choose one of: off, soft, "
                                "hard"),
    (["--relative", "yes"], "relative = 'yes' is unknown"),
    (["--orientation-weight", "0"], "orientation_weight"),
    (["--relative-weight", "nan"], "relative_weight"),
    (["--orientation-weight", "abc"], "--orientation-weight"),
])
def test_bad_flags_exit_2_with_one_line(capsys, args, word):
    code = _exit_code(["run", "--duration", "0.05", *args])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1, err
    assert word in err


def test_human_summary_and_old_records(capsys, tmp_path):
    out = tmp_path / "r.npz"
    assert main(["run", "--duration", "0.3", "--orientation", "soft", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "orientation error" in text and "relative pose" in text
    traj = Trajectory.load(out)
    assert traj.R_act.shape == (301, 2, 3, 3) and traj.relaxed_tasks.shape == (300,)
    assert traj.metrics().to_dict() == Trajectory.load(traj.save(tmp_path / "b.npz")
                                                       ).metrics().to_dict()
    # a record written before issue 12 (no R_des, R_act, relaxed_tasks, budget_hit) loads
    with np.load(out) as z:
        old = {k: z[k] for k in z.files
               if k not in ("R_des", "R_act", "relaxed_tasks", "budget_hit")}
    np.savez(tmp_path / "old.npz", **old)
    m = Trajectory.load(tmp_path / "old.npz").metrics()
    assert m.max_orientation_error_deg is None and m.max_relative_error_m is None
    assert m.relaxed_orientation_steps is None
    assert main(["run", "--duration", "0.3", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["orientation"] == "off" and s["max_orientation_error_deg"] > 0.0


# ------------------------------------------------------------------------ replay page
@pytest.fixture(scope="module")
def axes_run():
    return run_embedded(PlannerConfig(), duration=2.0)


@pytest.fixture(scope="module")
def axes_page(axes_run, tmp_path_factory):
    from mgddf_pin.commands import replay as viz

    robot, traj = axes_run
    return viz.write_html(robot, traj, tmp_path_factory.mktemp("axes") / "axes.html")


def test_scene_has_hand_axes_at_the_recorded_placements(axes_run, axes_page):
    import meshcat

    from mgddf_pin.commands import replay as viz

    robot, traj = axes_run
    vis = meshcat.Visualizer(window=viz._RecordingWindow())
    viz._Scene(vis, robot, traj)
    paths = {key[1] for key in vis.window.commands}
    assert {f"/meshcat/axes/{h}/{a}" for h in ("left", "right") for a in "xyz"} <= paths
    frames = viz.hand_frames(robot, traj)
    assert np.abs(frames[:, :, :3, 3] - traj.p_act).max() == 0.0
    old = Trajectory(**{**traj.__dict__, "R_act": None})  # a record without R_act: FK
    assert np.abs(viz.hand_frames(robot, old) - frames).max() < 1e-12
    assert axes_page.stat().st_size < 10_000_000


@needs_chromium
def test_page_draws_hand_axes_that_move(axes_page, tmp_path):
    def shot(query: str, name: str) -> np.ndarray:
        return screenshot(axes_page, tmp_path / f"{name}.png", query)

    others = "robot,ball,paths,limits"
    axes0 = shot(f"t=0.1&gui=0&hide={others}", "a0")
    axes1 = shot(f"t=1.9&gui=0&hide={others}", "a1")
    empty = shot(f"t=0.1&gui=0&hide={others},axes", "e")
    assert changed(axes0, empty) > 300          # two triads of bars are drawn
    assert changed(axes0, axes1) > 100          # and move with the hands


# ------------------------------------------------------------------------ bench
def test_bench_has_the_orientation_rows():
    from mgddf_pin.commands.bench import format_table, pink_version, run_bench

    res = run_bench(duration=1.0, rounds=1, warmup=10)
    rows = res["rows"]
    for key in ("orient:proxsuite", "orient:daqp"):
        assert rows[key]["relaxed"] == 0 and rows[key]["limit_excess_deg"] == 0.0
        assert rows[key]["orientation_error_deg"] < rows["ours:mvn"]["orientation_error_deg"]
    if pink_version() is not None:
        assert "pinkorient:proxqp" in rows and res["orientation"]["pink_over_ours"]
    assert "soft orient." in format_table(res)
