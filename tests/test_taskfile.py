"""Task files (TOML): parsing, the shipped ball-catch file, CLI overrides."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from test_robots import two_arm_urdf  # tests/ is on sys.path under pytest

from mgddf_pin.commands.cli import main
from mgddf_pin.exceptions import ParameterError, TaskError
from mgddf_pin.io import humanoid
from mgddf_pin.io.taskfile import DEFAULT_TASK, load_gesture, load_task, parse_task
from mgddf_pin.loops.planner import PlannerConfig, plan_task

BENT_TOML = """
[robot.posture]
l_pitch = -0.3
l_elbow = 0.9
r_pitch = -0.3
r_elbow = 0.9
"""


def write_task(tmp_path: Path, body: str, robot: str = "") -> Path:
    two_arm_urdf(tmp_path / "arms.urdf")
    text = (f'[robot]\nurdf = "arms.urdf"\nleft_frame = "l_hand"\nright_frame = "r_hand"\n'
            f"{robot}\n{BENT_TOML}\n{body}")
    path = tmp_path / "task.toml"
    path.write_text(text)
    return path


def run_json(argv: list[str], capsys) -> dict:
    assert main(argv + ["--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_shipped_ball_catch_matches_humanoid_module():
    task = load_task(DEFAULT_TASK)
    robot = task.build_robot()
    assert robot.joint_names == humanoid.JOINT_NAMES
    assert np.array_equal(robot.start_posture(), humanoid.start_posture())
    gl, gu = task.goal_band(robot)
    hl, hu = humanoid.goal_band()
    assert np.array_equal(gl, hl) and np.array_equal(gu, hu)
    assert task.planner_config() == PlannerConfig()
    assert (task.trajectory.amplitude, task.trajectory.duration) == (0.06, 18.0)


def test_default_run_uses_ball_catch_toml(capsys):
    s = run_json(["run"], capsys)
    assert s["robot"] == "mgddf_humanoid" and s["steps"] == 18000
    assert s["max_limit_excess_deg"] == 0.0
    assert s["max_tracking_error_m"] < 1e-3
    assert s["relaxed_steps"] == 0


def test_task_file_with_relative_urdf_and_planner_params(tmp_path, capsys):
    path = write_task(tmp_path, """
[trajectory]
kind = "ball_catch"
amplitude = 0.03
duration = 1.0
[planner]
method = "gddf"
dt = 0.002
gain = 10.0
""")
    s = run_json(["run", str(path)], capsys)
    assert (s["method"], s["dt"], s["steps"]) == ("gddf", 0.002, 500)
    assert s["max_limit_excess_deg"] == 0.0 and s["max_tracking_error_m"] < 1e-3
    # command-line flags override the file
    s = run_json(["run", str(path), "--dt", "0.001", "--method", "mgddf", "--duration", "0.5"],
                 capsys)
    assert (s["method"], s["dt"], s["steps"]) == ("mgddf", 0.001, 500)


@pytest.mark.parametrize("relative", [True, False])
def test_waypoints_relative_or_absolute(tmp_path, relative):
    path = write_task(tmp_path, "")
    task = load_task(path)
    robot = task.build_robot()
    start = robot.hand_positions(robot.start_posture())
    offs = np.array([[[0, 0, 0.03], [0, 0, 0.03]], [[0, 0.02, 0.0], [0, 0.02, 0.0]]])
    pts = offs if relative else start[None] + offs
    body = (f"[trajectory]\nkind = 'waypoints'\ntimes = [0.4, 0.8]\nrelative = "
            f"{'true' if relative else 'false'}\nduration = 1.0\n"
            f"left = {pts[:, 0].tolist()}\nright = {pts[:, 1].tolist()}\n")
    task = load_task(write_task(tmp_path, body))
    robot, traj = plan_task(task)
    assert traj.steps == 1000  # duration 1.0 s: the last waypoint is held after 0.8 s
    assert np.allclose(traj.p_des[-1], start + offs[-1])
    m = traj.metrics()
    assert m.max_limit_excess_deg == 0.0 and m.max_tracking_error_m < 1e-3


def test_plan_task_takes_a_config_or_a_setup_not_both(tmp_path):
    """A setup holds the config it was made with: a second config beside it would be
    ignored, so it is refused (the package's own error) before anything is planned."""
    task = load_task(write_task(tmp_path, ""))
    with pytest.raises(ParameterError, match="config or setup, not both"):
        plan_task(task, PlannerConfig(), setup=task.setup())


def test_gesture_in_task_and_gesture_file(tmp_path, capsys):
    path = write_task(tmp_path, """
[gesture]
l_yaw = { lower = -10.0, upper = 10.0 }
r_yaw = { goal = 0.0 }
l_elbow = [20.0, 60.0]
[trajectory]
duration = 1.0
amplitude = 0.02
""")
    task = load_task(path)
    robot = task.build_robot()
    gl, gu = task.goal_band(robot)
    i = robot.joint_names.index("l_yaw")
    assert np.allclose([gl[i], gu[i]], np.radians([-10, 10]))
    j = robot.joint_names.index("r_pitch")
    assert (gl[j], gu[j]) == (robot.q_min[j], robot.q_max[j])  # left out: URDF limits
    gfile = tmp_path / "g.toml"
    gfile.write_text("[gesture]\nl_pitch = { lower = -30.0, upper = 0.0 }\n")
    assert load_gesture(gfile) == {"l_pitch": (-30.0, 0.0)}
    gfile.write_text("l_pitch = { lower = -30.0, upper = 0.0 }\n")  # top-level form
    assert load_gesture(gfile) == {"l_pitch": (-30.0, 0.0)}
    s = run_json(["run", str(path), "--gesture", str(gfile)], capsys)
    assert s["max_limit_excess_deg"] == 0.0


def test_erd_robot_by_name_in_task_file(tmp_path):
    path = tmp_path / "baxter.toml"
    path.write_text('[robot]\nname = "baxter"\n[trajectory]\namplitude = 0.05\nduration = 1.0\n')
    robot, traj = plan_task(load_task(path))
    assert robot.left_frame == "left_gripper"
    m = traj.metrics()
    assert m.max_limit_excess_deg == 0.0 and m.max_tracking_error_m < 1e-3


def test_cli_urdf_flags_and_posture(tmp_path, capsys):
    urdf = two_arm_urdf(tmp_path / "arms.urdf")
    s = run_json(["run", "--urdf", str(urdf), "--left-frame", "l_hand", "--right-frame",
                  "r_hand", "--posture", "l_pitch=-0.3,l_elbow=0.9",
                  "--posture", "r_pitch=-0.3,r_elbow=0.9", "--duration", "1",
                  "--amplitude", "0.03"], capsys)
    assert s["left_frame"] == "l_hand" and s["max_limit_excess_deg"] == 0.0
    assert s["max_tracking_error_m"] < 1e-3


@pytest.mark.parametrize("table, key", [
    ("[robot]\nurdf = 'a.urdf'\ncolour = 'red'", "colour"),
    ("[robot]\nurdf = 'a.urdf'\n[planer]\nrho = 1.0", "planer"),
    ("[robot]\nurdf = 'a.urdf'\n[planner]\nrhoo = 1.0", "rhoo"),
    ("[robot]\nurdf = 'a.urdf'\n[trajectory]\namplitud = 1.0", "amplitud"),
    ("[robot]\nurdf = 'a.urdf'\n[gesture]\nj = { lo = 1.0, upper = 2.0 }", "lo"),
])
def test_unknown_keys_are_named_with_the_valid_ones(table, key):
    import tomllib
    with pytest.raises(TaskError, match=f"unknown key '{key}'.*valid keys: "):
        parse_task(tomllib.loads(table), Path("."), "t.toml")


def test_shipped_talos_task_file_runs():
    """robots/talos_task.toml, the task file the docs show (docs/commands/run.md includes it)."""
    path = Path(__file__).resolve().parents[1] / "robots" / "talos_task.toml"
    robot, traj = plan_task(load_task(path))
    m = traj.metrics()
    assert m.max_limit_excess_deg == 0.0 and m.budget_hits == 0
    assert m.max_tracking_error_m < 1e-3 and m.relaxed_steps == 0
    i = robot.joint_names.index("arm_left_7_joint")
    assert abs(np.degrees(traj.q[-1, i]) - 20.0) < 0.5


def test_run_html_writes_the_replay_page(tmp_path, capsys):
    out = tmp_path / "run.html"
    assert main(["run", "--duration", "0.2", "--html", str(out)]) == 0
    page = out.read_text()
    assert page.lstrip().lower().startswith("<!doctype html") or "<html" in page[:2000].lower()
    assert str(out) in capsys.readouterr().out
