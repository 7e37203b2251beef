"""Bad input: each case is an error of the package's own naming the problem and the fix; on the
command line one stderr line and exit code 2."""

from __future__ import annotations

from pathlib import Path

import pytest
from test_robots import BENT, two_arm_urdf  # tests/ is on sys.path under pytest

from mgddf_pin.commands.cli import main
from mgddf_pin.exceptions import (
    FrameError,
    GestureError,
    JointError,
    MGDDFError,
    ParameterError,
    RobotModelError,
    TaskError,
)
from mgddf_pin.io.taskfile import load_gesture, load_task
from mgddf_pin.loops.planner import Planner, PlannerConfig
from mgddf_pin.model.robot import DualArm


@pytest.fixture
def urdf(tmp_path) -> Path:
    return two_arm_urdf(tmp_path / "arms.urdf")


@pytest.fixture
def robot(urdf) -> DualArm:
    return DualArm(urdf, "l_hand", "r_hand", BENT)


def task_file(tmp_path: Path, body: str) -> Path:
    two_arm_urdf(tmp_path / "arms.urdf")
    p = tmp_path / "task.toml"
    p.write_text('[robot]\nurdf = "arms.urdf"\nleft_frame = "l_hand"\nright_frame = "r_hand"\n'
                 + body)
    return p


# --------------------------------------------------------------------- files
def test_urdf_file_does_not_exist(tmp_path):
    with pytest.raises(RobotModelError, match="nope.urdf.*does not exist"):
        DualArm(tmp_path / "nope.urdf", "a", "b")


def test_task_file_does_not_exist(tmp_path):
    with pytest.raises(TaskError, match="nope.toml.*does not exist"):
        load_task(tmp_path / "nope.toml")


def test_urdf_malformed_xml(tmp_path):
    p = tmp_path / "bad.urdf"
    p.write_text('<robot name="x"><link name="a"/>')
    with pytest.raises(RobotModelError, match="bad.urdf.*not well-formed XML.*line 1"):
        DualArm(p, "a", "b")


@pytest.mark.parametrize("text, why", [
    ('<robot name="x"><link name="a"/><joint name="j" type="revolute"><parent link="a"/>'
     '<child link="b"/></joint><link name="b"/></robot>', "does not specify limits"),
    ("<foo/>", "not <robot>"),
])
def test_urdf_does_not_parse(tmp_path, text, why):
    p = tmp_path / "bad.urdf"
    p.write_text(text)
    with pytest.raises(RobotModelError, match=why):
        DualArm(p, "a", "b")


def test_task_file_not_toml(tmp_path):
    p = tmp_path / "t.toml"
    p.write_text("[robot\n")
    with pytest.raises(TaskError, match="t.toml.*not valid TOML"):
        load_task(p)


# --------------------------------------------------------------------- robot structure
def test_unknown_frame_lists_close_names(urdf):
    with pytest.raises(FrameError, match="unknown frame 'l_hnd'.*close frames: l_hand"):
        DualArm(urdf, "l_hnd", "r_hand")


def test_both_hands_on_the_same_chain(urdf):
    with pytest.raises(RobotModelError, match="'l_pitch_link'.*same chain"):
        DualArm(urdf, "l_pitch_link", "l_hand")


def test_arm_with_no_movable_joint(tmp_path, urdf):
    text = urdf.read_text().replace("</robot>", (
        '<link name="stump"/><joint name="stump_joint" type="fixed"><parent link="torso"/>'
        '<child link="stump"/><origin xyz="0 0.3 0"/></joint></robot>'))
    p = tmp_path / "stump.urdf"
    p.write_text(text)
    with pytest.raises(RobotModelError, match="left arm \\(frame 'stump'\\) has no movable"):
        DualArm(p, "stump", "r_hand")


# --------------------------------------------------------------------- goal bands
def test_goal_band_outside_urdf_limits(robot):
    gl, gu = robot.q_min.copy(), robot.q_max.copy()
    gu[1] = 3.0  # l_pitch limit is 2 rad
    with pytest.raises(GestureError, match="l_pitch.*outside its URDF limits"):
        Planner(robot, gl, gu)


def test_goal_band_lower_above_upper(robot, tmp_path):
    gl, gu = robot.q_min.copy(), robot.q_max.copy()
    gl[0], gu[0] = 0.5, 0.2
    with pytest.raises(GestureError, match="l_yaw.*lower.*> upper.*swap"):
        Planner(robot, gl, gu)
    g = tmp_path / "g.toml"
    g.write_text("l_yaw = { lower = 20.0, upper = 10.0 }\n")
    with pytest.raises(TaskError, match="gesture.l_yaw.*lower 20 > upper 10"):
        load_gesture(g)


def test_goal_band_outside_limits_in_task_file(tmp_path):
    task = load_task(task_file(tmp_path, "[gesture]\nl_elbow = { lower = 0.0, upper = 200.0 }\n"))
    robot = task.build_robot()
    with pytest.raises(GestureError, match="l_elbow.*outside its URDF limits"):
        Planner(robot, *task.goal_band(robot))


# --------------------------------------------------------------------- joint names
def test_unknown_joint_in_gesture(tmp_path):
    task = load_task(task_file(tmp_path, "[gesture]\nl_elbw = { goal = 10.0 }\n"))
    with pytest.raises(JointError, match="gesture joint 'l_elbw'.*close arm joints: l_elbow"):
        task.goal_band(task.build_robot())


def test_unknown_joint_in_posture(urdf):
    with pytest.raises(JointError, match="unknown joint 'l_elbw' in the posture.*l_elbow"):
        DualArm(urdf, "l_hand", "r_hand", {"l_elbw": 0.1})


# --------------------------------------------------------------------- NaN / inf
@pytest.mark.parametrize("body, key", [
    ("[planner]\nrho = nan\n", "planner.rho"),
    ("[trajectory]\namplitude = inf\n", "trajectory.amplitude"),
    ("[robot.posture]\nl_elbow = nan\n", "robot.posture.l_elbow"),
    ("[gesture]\nl_elbow = { lower = -inf, upper = 10.0 }\n", "gesture.l_elbow.lower"),
    ("[trajectory]\nkind = 'waypoints'\ntimes = [1.0]\nleft = [[0, 0, nan]]\n"
     "right = [[0, 0, 0]]\n", r"trajectory.left\[0\]\[2\]"),
    ("[planner]\nrho = 'fast'\n", "planner.rho"),
])
def test_nan_inf_or_non_number_in_task_file(tmp_path, body, key):
    with pytest.raises(TaskError, match=f"{key} = .* (not a finite number|not a number)"):
        load_task(task_file(tmp_path, body))


def test_nan_in_posture(urdf):
    with pytest.raises(JointError, match="'l_elbow' is nan"):
        DualArm(urdf, "l_hand", "r_hand", {"l_elbow": float("nan")})


def test_nan_parameter():
    with pytest.raises(ParameterError, match="kappa = nan"):
        PlannerConfig().bounds.__class__(kappa=float("nan")).validate()


# --------------------------------------------------------------------- posture and path
def test_start_posture_outside_limits(urdf):
    robot = DualArm(urdf, "l_hand", "r_hand", {**BENT, "l_elbow": 2.5})
    with pytest.raises(JointError, match="start posture of joint 'l_elbow'.*outside its limits"):
        robot.start_posture()


def test_locked_posture_outside_limits(urdf):
    # hand at l_pitch_link: l_elbow is locked, at the posture's value
    with pytest.raises(JointError, match="locked joint 'l_elbow' is outside its limits"):
        DualArm(urdf, "l_pitch_link", "r_hand", {"l_elbow": 5.0})


def test_waypoint_time_goes_backwards(tmp_path):
    body = ("[trajectory]\nkind = 'waypoints'\ntimes = [1.0, 0.5]\n"
            "left = [[0, 0, 0], [0, 0, 0]]\nright = [[0, 0, 0], [0, 0, 0]]\n")
    with pytest.raises(TaskError, match=r"times\[1\] = 0.5 s does not come after.*increase"):
        load_task(task_file(tmp_path, body))


# --------------------------------------------------------------------- CLI: one line, exit 2
@pytest.mark.parametrize("argv, needle", [
    (["run", "missing.toml"], "missing.toml"),
    (["run", "--urdf", "missing.urdf", "--left-frame", "a", "--right-frame", "b"],
     "missing.urdf"),
    (["run", "--robot", "baxter", "--left-frame", "left_grippr"], "left_grippr"),
    (["run", "--amplitude", "nan"], "amplitude = nan"),
    (["run", "--dt", "inf"], "dt = inf"),
    (["run", "--robot", "talos", "--posture", "arm_lft_4_joint=0.1"], "arm_lft_4_joint"),
    (["run", "--robot", "nosuchrobot"], "nosuchrobot"),
])
def test_cli_bad_input_one_line_exit_2(argv, needle, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err, err


def test_cli_bad_posture_syntax_exits_2(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["run", "--robot", "talos", "--posture", "arm_left_4_joint"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "arm_left_4_joint" in err


def test_cli_unknown_key_in_task_file(tmp_path, capsys):
    p = task_file(tmp_path, "[trajectory]\nampltude = 0.1\n")
    assert main(["run", str(p)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "'ampltude'" in err and "valid keys: kind" in err


def test_every_error_is_an_mgddf_error():
    for cls in (FrameError, GestureError, JointError, ParameterError, RobotModelError, TaskError):
        assert issubclass(cls, MGDDFError)
