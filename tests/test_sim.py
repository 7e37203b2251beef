"""``mgddf sim``: the controller in closed loop with MuJoCo (real MuJoCo, short runs)."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest

pytest.importorskip("mujoco")

from mgddf_pin.commands.cli import main
from mgddf_pin.io.record import Trajectory
from mgddf_pin.io.taskfile import DEFAULT_TASK, load_task
from mgddf_pin.loops import sim
from mgddf_pin.model.robot import load_humanoid

DURATION = 3.0  # [s] a short ball catch: the whole gesture and path, 3000 control periods


def short_task():
    task = load_task(DEFAULT_TASK)
    task.trajectory.duration = DURATION
    return task


# the costly module fixtures, each built on one xdist worker (conftest.py)
ONE_WORKER_FIXTURES = ("clean_run",)


@pytest.fixture(scope="module")
def clean_run() -> sim.SimRun:
    return sim.simulate(short_task())


def test_model_of_the_humanoid():
    robot = load_humanoid()
    sm = sim.build_model(robot)  # raises if MuJoCo's kinematics differ from Pinocchio's
    m = sm.model
    assert m.nu == robot.n == 14
    assert m.njnt == 14 and set(sm.locked) == {"torso_yaw", "head_yaw"}  # locked: made fixed
    assert m.opt.timestep == sim.SimConfig().timestep
    assert np.all(sm.kp > 0) and np.all(sm.kv > 0) and np.all(m.dof_armature[sm.dof_adr] > 0)
    assert np.array_equal(sm.force_limit[:4], [60, 60, 40, 40])  # the URDF efforts [N m]
    assert not m.jnt_limited[[m.dof_jntid[d] for d in sm.dof_adr]].any()


def test_clean_ball_catch(clean_run):
    m = clean_run.metrics()
    assert m["steps"] == round(DURATION / 1e-3)
    assert m["max_limit_excess_deg"] <= 0.05
    assert m["max_tracking_error_m"] < 2e-3
    assert m["max_band_excess_deg"] <= 0.05  # MGDDF keeps inside the GDDF band, simulated too
    assert m["relaxed_steps"] == 0 and m["budget_hits"] == 0
    assert m["max_velocity_excess_rad_s"] <= 1e-3
    assert 0 < m["lag_ms"] < 10
    assert m["max_force_ratio"] < 1
    traj = clean_run.traj
    assert traj.q.shape == (traj.steps + 1, 14) and traj.meta["source"] == "mujoco"
    # the record is the simulated motion: not the Euler integral of the commands
    euler = traj.q[0] + np.cumsum(traj.qd, axis=0) * 1e-3
    assert 0 < np.abs(euler - traj.q[1:]).max() < 0.05


def test_contacts_between_shapes_apart_at_the_start():
    sm = sim.build_model(load_humanoid(), sim.SimConfig(contacts=True))
    assert sm.model.nexclude > 0  # the shapes touching at the start posture (shoulders)
    run = sim.simulate(short_task(), sim=sim.SimConfig(contacts=True), check_reach=False)
    assert run.metrics()["max_tracking_error_m"] < 2e-3


def test_saved_record_replays(clean_run, tmp_path):
    path = clean_run.traj.save(tmp_path / "sim.npz")
    back = Trajectory.load(path)
    assert back.meta["sim"]["substeps"] == 2
    assert back.metrics().max_tracking_error_m == clean_run.traj.metrics().max_tracking_error_m


def test_faults_through_the_cli(capsys):
    rc = main(["sim", "--duration", str(DURATION), "--noise", "2e-4", "--delay", "2",
               "--drop", "0.01", "--push", "1.5:L_elbow:10", "--seed", "3", "--json"])
    cap = capsys.readouterr()
    s = json.loads(cap.out)
    # exit 1 (one line) exactly when the simulated joints crossed a limit (sim's tolerances)
    crossed = (s["max_limit_excess_deg"] > np.degrees(sim.POSITION_TOL)
               or s["max_velocity_excess_rad_s"] > sim.VELOCITY_TOL)
    assert rc == (1 if crossed else 0), cap.err
    assert cap.err.count("limit crossed") == int(crossed)
    assert s["steps"] == round(DURATION / 1e-3)  # the run ends
    assert s["max_limit_excess_deg"] <= 0.2
    assert s["dropped_commands"] > 0
    assert s["sim"]["delay"] == 2 and s["sim"]["pushes"][0]["joint"] == "L_elbow"
    assert 2 < s["lag_ms"] < 12  # the delay shows in the lag


def test_weak_actuators_saturate():
    run = sim.simulate(short_task(), faults=sim.Faults(force_scale=0.02), check_reach=False)
    m = run.metrics()
    assert m["saturated_steps"] > 0 and m["max_force_ratio"] == pytest.approx(1.0)
    assert m["steps"] == round(DURATION / 1e-3)


def test_command_lag_of_a_pure_delay():
    rng = np.random.default_rng(0)
    qd = rng.normal(size=(2000, 3))
    qvel = np.zeros((2001, 3))
    qvel[3:] = qd[:-2]  # qvel[k] = qd[k - 3]
    assert sim.command_lag(qd, qvel, 1e-3) == pytest.approx(3e-3, abs=1e-6)


def run_cli(argv: list[str]) -> int:
    """``mgddf ARGV``'s exit code: argparse's usage errors exit, the command's return."""
    try:
        return main(argv)
    except SystemExit as exc:
        return int(exc.code)


@pytest.mark.parametrize("argv, words", [
    (["--drop", "2"], "drop"),
    (["--push", "garbage"], "T:JOINT:TORQUE"),
    (["--push", "1:L_elbow:abc"], "numbers"),
    (["--push", "1:L_elbow:5:0"], "duration"),
    (["--delay", "-1"], "delay"),
    (["--delay", "1.5"], "whole number"),
    (["--noise", "nan"], "noise"),
    (["--force-scale", "0"], "force_scale"),
    (["--timestep", "3e-4"], "multiple"),
    (["--bandwidth", "1000"], "bandwidth"),
    (["--push", "1:L_elbo:5"], "L_elbow"),
])
def test_bad_flags_exit_2_with_one_line(argv, words, capsys):
    assert run_cli(["sim", "--duration", "0.2", *argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and words in err, err


def test_missing_mujoco_names_the_extra(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "mujoco", None)  # import mujoco raises ImportError
    assert main(["sim", "--duration", "0.2"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "mgddf_pin[sim]" in err


def test_an_example_robot_data_preset():
    from mgddf_pin.model import presets as erd

    if erd.prefix() is None:
        pytest.skip("example-robot-data is not installed")
    from mgddf_pin.io.taskfile import RobotSpec, Task, TrajectorySpec

    task = Task(robot=RobotSpec(name="baxter"), trajectory=TrajectorySpec(duration=DURATION),
                source="test")
    run = sim.simulate(task, check_reach=False)
    m = run.metrics()
    assert m["max_limit_excess_deg"] <= 0.05 and m["max_tracking_error_m"] < 2e-3
