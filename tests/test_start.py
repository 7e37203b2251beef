"""The automatic start posture and the pre-flight reach check (issue 11)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from test_robots import BENT, two_arm_urdf  # tests/ is on sys.path under pytest

from mgddf_pin.commands.cli import main
from mgddf_pin.exceptions import TaskError
from mgddf_pin.io.taskfile import DEFAULT_TASK, load_task, parse_task
from mgddf_pin.loops.planner import Planner, PlannerConfig, plan_task
from mgddf_pin.maths.hand_paths import HandPath, ball_catch
from mgddf_pin.model import presets as erd
from mgddf_pin.model.reach import ReachWarning, check_reach
from mgddf_pin.model.robot import DualArm
from mgddf_pin.model.start_posture import auto_start, auto_start_posture, chest_frame, start_box

needs_erd = pytest.mark.skipif(erd.prefix() is None, reason="example-robot-data not installed")

# The example-robot-data robots with two arms and obvious hand frames that the README does not
# name (it names talos, baxter, romeo and the embedded humanoid). Not here: romeo.urdf,
# talos_full_v2* and alex_psyonic_hands do not load (Pinocchio: "the parent joint of the mimic
# joint is not in the kinematic tree"); talos_reduced*, baxter, romeo_small are the presets.
TWO_ARMED = {
    "icub_reduced": ("l_hand", "r_hand"),
    "icub": ("l_hand", "r_hand"),
    "tiago_dual": ("arm_left_tool_link", "arm_right_tool_link"),
    "tiago_pro": ("gripper_left_base_link", "gripper_right_base_link"),
    "pr2": ("l_gripper_palm_link", "r_gripper_palm_link"),
    "g1_29dof_rev_1_0": ("left_rubber_hand", "right_rubber_hand"),
    "g1_29dof_with_hand_rev_1_0": ("left_hand_palm_link", "right_hand_palm_link"),
    "alex_nub_hands": ("leftNub", "rightNub"),
    "alex_sake_hands": ("LeftGripperYawLink", "RightGripperYawLink"),
    "simple_humanoid": ("l_wrist", "r_wrist"),
    "simple_humanoid_classical": ("l_wrist", "r_wrist"),
    "human": ("left_hand", "right_hand"),
    "centauro": ("arm1_8", "arm2_8"),
    "romeo_laas_small": ("l_wrist", "r_wrist"),
}


def erd_robot(name: str) -> DualArm:
    return DualArm(erd.list_urdfs()[name], *TWO_ARMED[name])


def run_cli(argv: list[str], capsys) -> tuple[dict, list[warnings.WarningMessage]]:
    """``mgddf run ... --json``: the summary and the ReachWarnings it gave."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert main(["run", *argv, "--json"]) == 0
    out = capsys.readouterr().out
    return json.loads(out), [w for w in caught if issubclass(w.category, ReachWarning)]


# ---------------------------------------------------------------------- every robot
@needs_erd
@pytest.mark.parametrize("name", list(TWO_ARMED))
def test_auto_start_ball_catch_on_unnamed_erd_robot(name, capsys):
    left, right = TWO_ARMED[name]
    s, reach = run_cli(["--urdf", str(erd.list_urdfs()[name]), "--left-frame", left,
                        "--right-frame", right, "--amplitude", "0.05", "--duration", "3"],
                       capsys)
    assert s["steps"] == 3000
    assert s["relaxed_steps"] <= 0.01 * s["steps"]
    assert s["max_tracking_error_m"] < 1e-3
    assert s["max_limit_excess_deg"] == 0.0
    assert not reach, reach[0].message


@needs_erd
def test_neutral_start_on_icub_is_todays_and_gets_the_warning(capsys):
    robot = erd_robot("icub_reduced")
    argv = ["--urdf", str(robot.urdf_path), "--left-frame", "l_hand", "--right-frame", "r_hand",
            "--amplitude", "0.05", "--duration", "3", "--start", "neutral"]
    s, reach = run_cli(argv, capsys)
    assert s["relaxed_steps"] > 1000 and s["max_tracking_error_m"] > 0.01  # the case
    assert len(reach) == 1 and "--start auto" in str(reach[0].message)


# ---------------------------------------------------------------------- the posture itself
@needs_erd
def test_auto_start_properties_on_icub():
    robot = erd_robot("icub_reduced")
    cfg = PlannerConfig()
    gl, gu = robot.q_min.copy(), robot.q_max.copy()
    res = auto_start(robot, gl, gu, cfg.bounds, 3.0, cfg.dt)
    again = auto_start(robot, gl, gu, cfg.bounds, 3.0, cfg.dt)
    assert np.array_equal(res.q, again.q)  # deterministic
    lo, hi = start_box(robot, gl, gu, cfg.bounds, 3.0, cfg.dt)
    assert np.all(res.q >= lo - 1e-12) and np.all(res.q <= hi + 1e-12)
    chest = res.chest
    # iCub's root frame has x backwards, y to the right: forward is -x, left is -y
    assert np.allclose(chest.forward, [-1, 0, 0], atol=1e-4)
    assert np.allclose(chest.lateral, [0, -1, 0], atol=1e-4)
    rel = res.hands - chest.shoulders
    L = chest.arm_length
    assert np.all(rel @ chest.forward > 0.4 * L)  # in front of the chest
    assert np.all(rel @ chest.up < 0)  # below the shoulders
    sep = (res.hands[0] - res.hands[1]) @ chest.lateral
    assert 0.5 * chest.width < sep < 2.0 * chest.width
    assert np.all(res.sigma_min > 0.05)  # m/rad: far from singular (neutral: straight arms)
    p, J = robot.kinematics(robot.start_posture())
    neutral_sigma = np.linalg.svd(J[:3, :7], compute_uv=False)[-1]
    assert res.sigma_min[0] > neutral_sigma


@needs_erd
def test_pr2_faces_plus_x():
    chest = chest_frame(erd_robot("pr2"))
    assert np.allclose(chest.forward, [1, 0, 0], atol=1e-4)
    assert np.allclose(chest.up, [0, 0, 1])


def test_given_arm_joints_keep_their_values(tmp_path):
    urdf = two_arm_urdf(tmp_path / "arms.urdf")
    robot = DualArm(urdf, "l_hand", "r_hand", {"l_elbow": 0.9, "r_yaw": -0.2})
    cfg = PlannerConfig()
    q = auto_start_posture(robot, robot.q_min, robot.q_max, cfg.bounds, 1.0, cfg.dt)
    names = robot.joint_names
    assert q[names.index("l_elbow")] == 0.9 and q[names.index("r_yaw")] == -0.2
    assert not np.array_equal(q, robot.start_posture())  # the others were searched
    full = DualArm(urdf, "l_hand", "r_hand", {n: 0.1 * i for i, n in enumerate(names)})
    assert np.array_equal(auto_start_posture(full, full.q_min, full.q_max, cfg.bounds, 1.0,
                                             cfg.dt), full.start_posture())


def test_auto_start_inside_the_gesture_band_at_t0(tmp_path):
    urdf = two_arm_urdf(tmp_path / "arms.urdf")
    robot = DualArm(urdf, "l_hand", "r_hand")
    cfg = PlannerConfig()
    gl, gu = robot.q_min.copy(), robot.q_max.copy()
    i = robot.joint_names.index("l_elbow")
    gl[i] = gu[i] = 1.5  # the elbow's band closes on 1.5 rad: at t = 0 it is already narrower
    lo, hi = start_box(robot, gl, gu, cfg.bounds, 1.0, cfg.dt)
    assert lo[i] > robot.q_min[i] + 0.1 * (robot.q_max[i] - robot.q_min[i])
    q = auto_start_posture(robot, gl, gu, cfg.bounds, 1.0, cfg.dt)
    assert lo[i] - 1e-12 <= q[i] <= hi[i] + 1e-12


@needs_erd
def test_absolute_waypoints_start_at_the_first_waypoint(tmp_path):
    robot = erd_robot("icub_reduced")
    cfg = PlannerConfig()
    res = auto_start(robot, robot.q_min, robot.q_max, cfg.bounds, 2.0, cfg.dt)
    first = res.hands + np.array([0.0, 0.0, 0.02])  # 2 cm above the chest-start hands
    second = first + np.array([0.0, 0.0, 0.03])
    text = (f'[robot]\nurdf = "{robot.urdf_path}"\nleft_frame = "l_hand"\n'
            f'right_frame = "r_hand"\n[trajectory]\nkind = "waypoints"\nrelative = false\n'
            f"times = [1.0, 2.0]\nleft = {[first[0].tolist(), second[0].tolist()]}\n"
            f"right = {[first[1].tolist(), second[1].tolist()]}\n")
    path = tmp_path / "abs.toml"
    path.write_text(text)
    with warnings.catch_warnings():
        warnings.simplefilter("error", ReachWarning)
        _, traj = plan_task(load_task(path))
    assert traj.meta["start"] == "auto"
    assert np.linalg.norm(traj.p_act[0] - first, axis=1).max() < 0.01
    m = traj.metrics()
    assert m.max_limit_excess_deg == 0.0 and m.max_tracking_error_m < 1e-3


# ---------------------------------------------------------------------- nothing else changes
def _planner_inputs(task, monkeypatch) -> tuple[DualArm, dict]:
    """Plan ``task`` and catch what :meth:`Planner.run` was given (the run itself is timed
    and so, with the controller's time budget, not bit-reproducible run to run)."""
    got: dict = {}
    run = Planner.run

    def spy(self, path, q0, duration=None, **kwargs):
        got.update(planner=self, path=path, q0=np.array(q0), duration=duration)
        return run(self, path, q0, duration=duration, **kwargs)

    monkeypatch.setattr(Planner, "run", spy)
    robot, traj = plan_task(task)
    got["meta"] = traj.meta
    return robot, got


def _assert_todays_inputs(task, robot: DualArm, got: dict) -> None:
    """Today's plan: the neutral start posture and its path, straight into the planner."""
    q0 = robot.start_posture()
    assert np.array_equal(got["q0"], q0)
    path = task.hand_path(robot, q0)
    assert np.array_equal(got["path"].times, path.times)
    assert np.array_equal(got["path"].points, path.points)
    gl, gu = task.goal_band(robot)
    assert np.array_equal(got["planner"].goal_lower, gl)
    assert np.array_equal(got["planner"].goal_upper, gu)
    assert got["planner"].config == task.planner_config()
    assert got["meta"]["start"] == "neutral"


def test_shipped_ball_catch_keeps_its_start_and_trajectory(monkeypatch):
    task = load_task(DEFAULT_TASK)
    task.trajectory.duration = 1.0
    robot, got = _planner_inputs(task, monkeypatch)
    _assert_todays_inputs(task, robot, got)  # every arm joint has a start value


@needs_erd
@pytest.mark.parametrize("name", list(erd.PRESETS))
def test_presets_keep_their_start_and_trajectory(name, monkeypatch):
    task = parse_task({"robot": {"name": name},
                       "trajectory": {"amplitude": 0.05, "duration": 1.0}})
    robot, got = _planner_inputs(task, monkeypatch)
    _assert_todays_inputs(task, robot, got)  # the preset gives arm start values


def test_start_modes_default_and_explicit(tmp_path, capsys):
    urdf = two_arm_urdf(tmp_path / "arms.urdf")
    base = ["--urdf", str(urdf), "--left-frame", "l_hand", "--right-frame", "r_hand",
            "--duration", "0.5", "--amplitude", "0.02", "--out"]
    for extra, mode in (([], "auto"), (["--start", "neutral"], "neutral"),
                        (["--posture", "l_elbow=0.9"], "neutral"),
                        (["--posture", "l_elbow=0.9", "--start", "auto"], "auto")):
        out = tmp_path / f"{mode}{len(extra)}.npz"
        assert main(["run", *base, str(out), *extra]) == 0
        from mgddf_pin.io.record import Trajectory
        traj = Trajectory.load(out)
        assert traj.meta["start"] == mode, extra
        robot = DualArm(urdf, "l_hand", "r_hand", {"l_elbow": 0.9} if "--posture" in extra
                        else None)
        if mode == "neutral":
            assert np.array_equal(traj.q[0], robot.start_posture())
        else:
            assert not np.array_equal(traj.q[0], robot.start_posture())
    capsys.readouterr()


def test_unknown_start_mode_is_one_line_exit_2(tmp_path, capsys):
    urdf = two_arm_urdf(tmp_path / "arms.urdf")
    assert main(["run", "--urdf", str(urdf), "--left-frame", "l_hand", "--right-frame",
                 "r_hand", "--start", "sideways"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "'sideways'" in err and "auto, neutral" in err
    with pytest.raises(TaskError, match="robot.start = 'bent'.*auto, neutral"):
        parse_task({"robot": {"urdf": "a.urdf", "start": "bent"}}, Path("."), "t.toml")
    task = parse_task({"robot": {"urdf": "a.urdf", "start": "neutral"}}, Path("."), "t.toml")
    assert task.robot.start == "neutral"


# ---------------------------------------------------------------------- reach check
def _far_task(tmp_path: Path) -> Path:
    two_arm_urdf(tmp_path / "arms.urdf")
    path = tmp_path / "far.toml"
    bent = "\n".join(f"{k} = {v}" for k, v in BENT.items())
    path.write_text('[robot]\nurdf = "arms.urdf"\nleft_frame = "l_hand"\nright_frame = "r_hand"'
                    f'\n[robot.posture]\n{bent}\n[trajectory]\nkind = "waypoints"\n'
                    'times = [0.5]\nleft = [[5.0, 0.0, 0.0]]\nright = [[0.0, 0.0, 0.0]]\n')
    return path


def test_waypoint_5m_away_warns_once_before_the_run(tmp_path, monkeypatch):
    task = load_task(_far_task(tmp_path))
    seen: list[int] = []
    run = Planner.run

    def spy(self, *args, **kwargs):
        seen.append(len(caught))
        return run(self, *args, **kwargs)

    monkeypatch.setattr(Planner, "run", spy)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        _, traj = plan_task(task)
    reach = [w for w in caught if issubclass(w.category, ReachWarning)]
    assert seen == [len(caught)] and len(reach) == 1  # emitted before the planner ran
    text = str(reach[0].message)
    assert "\n" not in text
    assert text.startswith("the left hand (l_hand) cannot reach its path")
    assert "m short at t = 0.5 s" in text and "smaller amplitude" in text
    short = float(text.split("limits and the gesture band: ")[1].split(" m short")[0])
    assert 4.0 < short < 5.0
    assert "right hand" not in text  # the right hand stays put: in reach
    m = traj.metrics()  # the run went ahead as before
    assert m.max_limit_excess_deg == 0.0 and 4.0 < m.max_tracking_error_m < 6.0


def test_waypoint_5m_away_is_one_stderr_line(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "PYTHONWARNINGS"}  # Python's defaults
    proc = subprocess.run([sys.executable, "-m", "mgddf_pin.commands.cli", "run",
                           str(_far_task(tmp_path)), "--json"], capture_output=True, text=True,
                          env=env, cwd=tmp_path, timeout=120)
    assert proc.returncode == 0, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "ReachWarning: the left hand (l_hand)" in lines[0], lines
    assert json.loads(proc.stdout)["relaxed_steps"] > 0


def test_reach_check_passes_a_reachable_path(tmp_path):
    robot = DualArm(two_arm_urdf(tmp_path / "arms.urdf"), "l_hand", "r_hand", BENT)
    q0 = robot.start_posture()
    path = ball_catch(robot.hand_positions(q0), 0.03, 1.0)
    report = check_reach(robot, path, q0, robot.q_min, robot.q_max, PlannerConfig().bounds,
                         1.0)
    assert report.ok and report.message() is None
    assert report.times.size == 16 and report.missing.max() < 1e-4
    start = robot.hand_positions(q0)
    far = HandPath(np.array([0.0, 1.0]), np.stack([start, start + [0.0, 0.0, 3.0]]))
    report = check_reach(robot, far, q0, robot.q_min, robot.q_max, PlannerConfig().bounds, 2.0)
    assert not report.ok and report.times[-1] == 2.0  # the hold after the path is checked too
    assert "the right hand up to" in report.message()
