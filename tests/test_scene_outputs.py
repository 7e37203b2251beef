"""The scene downstream (issue 30 item 4): MuJoCo's robot-scene contacts (0 with the rows, many
without), the /obstacles MarkerArray of `mgddf export`, the obstacles on the replay page
(headless Chromium: the obstacle's pixels move with its motion)."""

from __future__ import annotations

import json
from dataclasses import replace
from functools import cache
from pathlib import Path

import pytest
from browser import changed, needs_chromium, screenshot

from mgddf_pin.commands.cli import main
from mgddf_pin.io.taskfile import load_task, override_trajectory
from mgddf_pin.loops.planner import plan_task
from mgddf_pin.model.robot import ROBOTS_DIR

pytest.importorskip("mujoco")


def _task(name: str, duration: float):
    task = load_task(ROBOTS_DIR / f"{name}.toml")
    override_trajectory(task, duration, None)
    return task


@pytest.mark.parametrize("rows", [True, False])
def test_sim_robot_scene_contacts(rows):
    """With the rows MuJoCo reports no robot-scene contact on table_reach; without them the
    left hand runs into the box (contacts counted, the penetration depth reported)."""
    from mgddf_pin.loops.sim import simulate

    task = _task("table_reach", 6.0)
    cfg = replace(task.planner_config(), obstacle_avoidance=rows)
    run = simulate(task, cfg, check_reach=False)
    meta = run.traj.meta
    if rows:
        assert meta["robot_scene_contacts"] == 0
        assert meta["min_obstacle_distance_m"] > 0.009  # d_s, less the servo's lag
        assert run.traj.metrics().max_limit_excess_deg == 0.0
    else:
        assert meta["robot_scene_contacts"] > 100 and meta["robot_scene_depth_m"] > 1e-3


def test_sim_json_reports_contacts(capsys):
    assert main(["sim", str(ROBOTS_DIR / "moving_obstacle.toml"), "--duration", "0.2",
                 "--json"]) in (0, 1)
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["robot_scene_contacts"] == 0
    assert "min_obstacle_distance_m" in out and "obstacle_active_steps" in out


@cache
def _moving_record(tmp: str) -> Path:
    task = _task("moving_obstacle", 18.0)
    _robot, traj = plan_task(task, check_reach=False)
    path = Path(tmp) / "moving.npz"
    traj.save(path)
    return path


def test_export_writes_obstacle_markers(tmp_path):
    pytest.importorskip("rosbags")
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    rec = _moving_record(str(tmp_path))
    out = tmp_path / "moving.mcap"
    assert main(["export", str(rec), "--out", str(out), "--rate", "10"]) == 0
    ts = get_typestore(Stores.ROS2_HUMBLE)
    with AnyReader([out], default_typestore=ts) as r:
        conns = [c for c in r.connections if c.topic == "/obstacles"]
        assert conns and conns[0].msgtype == "visualization_msgs/msg/MarkerArray"
        z = {}
        for c, t, raw in r.messages(connections=conns):
            m = r.deserialize(raw, c.msgtype).markers[0]
            z[round(t / 1e9, 3)] = m.pose.position.z
            assert m.type == 2 and abs(m.scale.x - 0.16) < 1e-12 and m.text == "ball"
    # 1.1 m at 7 s, falling at 0.5 m/s, -0.4 m from 10 s on
    assert abs(z[0.0] - 1.1) < 1e-9 and abs(z[8.0] - 0.6) < 1e-9 and abs(z[12.0] + 0.4) < 1e-9


@needs_chromium
def test_replay_page_draws_the_moving_obstacle(tmp_path):
    """The obstacle's node is on the page and moves: with everything but the obstacles hidden,
    the frames at 7.9 s and 8.6 s differ, and hiding the obstacles leaves an empty scene."""
    rec = _moving_record(str(tmp_path))
    page = tmp_path / "moving.html"
    assert main(["replay", str(rec), "--html", str(page)]) == 0
    others = "robot,ball,paths,limits,closest,axes"
    a = screenshot(page, tmp_path / "a.png", f"t=7.9&gui=0&hide={others}")
    b = screenshot(page, tmp_path / "b.png", f"t=8.6&gui=0&hide={others}")
    empty = screenshot(page, tmp_path / "e.png", f"t=7.9&gui=0&hide={others},obstacles")
    assert changed(a, empty) > 2000  # the sphere is drawn
    assert changed(a, b) > 2000      # and it moved
