"""The scene's obstacles (mgddf_pin.step.limits.obstacles): the shipped tasks keep d_s with the
rows and pass through without them, the broad phase's bound is conservative against coal, a
random obstacle (pose, velocity) is kept at d_s or counted as a conflict, bad entries are one
line naming the field, and the Python API moves an obstacle each step (set_pose)."""

from __future__ import annotations

from dataclasses import replace
from functools import cache

import coal
import numpy as np
import pinocchio as pin
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from mgddf_pin.commands.cli import main
from mgddf_pin.exceptions import ParameterError, TaskError
from mgddf_pin.io.taskfile import load_task, parse_task
from mgddf_pin.loops.planner import Planner, plan_task
from mgddf_pin.model.robot import ROBOTS_DIR
from mgddf_pin.step.controller import Controller
from mgddf_pin.step.limits.obstacles import Obstacle, ObstacleLimit, ObstacleScene

D_S = 0.01
TOL = 1e-6  # [m] coal's precision and the samples' spacing
PHASES = (Phase.explicit, Phase.reuse, Phase.generate)


@cache
def _run(name: str, rows: bool):
    task = load_task(ROBOTS_DIR / f"{name}.toml")
    cfg = replace(task.planner_config(), obstacle_avoidance=rows)
    return plan_task(task, cfg, check_reach=False)[1]


@pytest.mark.parametrize("name", ["table_reach", "moving_obstacle"])
def test_shipped_scene_keeps_security_distance(name):
    """With the rows: every sample at >= d_s from every obstacle, no URDF excess, no conflict,
    the tracking degraded in relaxed steps only; without them the hands pass through."""
    on, off = _run(name, True), _run(name, False)
    assert on.meta["min_obstacle_distance_m"] >= D_S - TOL
    assert on.meta["limit_conflicts"] == 0
    m = on.metrics()
    assert m.max_limit_excess_deg == 0.0
    assert on.meta["obstacle_active_steps"] > 0 and m.relaxed_steps > 0
    # tracking degrades only while the obstacle is in the way: exact where not relaxed
    err = np.linalg.norm(on.p_act - on.p_des, axis=2).max(axis=1)[:-1]
    relaxed = on.relaxed
    assert err[~relaxed].max() < 0.03 and err[relaxed].max() > 1e-3
    # the rows matter: without them a hand goes through an obstacle
    assert off.meta["min_obstacle_distance_m"] < 0
    assert off.meta["obstacle_active_steps"] == 0 and off.metrics().max_tracking_error_m < 1e-5


@pytest.mark.parametrize("accel", [20.0, 5.0])
def test_moving_obstacle_under_acceleration_limits(accel):
    """Under acceleration limits the arm starts retreating early enough (the damper's
    distance less what the obstacle closes while the arm speeds up): d_s kept, no conflict,
    no acceleration or URDF limit crossed."""
    task = load_task(ROBOTS_DIR / "moving_obstacle.toml")
    cfg = replace(task.planner_config(), accel_max=accel, solver="daqp")
    traj = plan_task(task, cfg, check_reach=False)[1]
    m = traj.metrics()
    assert traj.meta["min_obstacle_distance_m"] >= D_S - TOL
    assert traj.meta["limit_conflicts"] == 0
    assert m.max_limit_excess_deg == 0.0 and m.max_accel_excess < 1e-9


def test_obstacle_rows_deterministic():
    """Two controllers in one process, DAQP, the same moving obstacle: bit for bit."""
    s = _setup()
    runs = []
    for _ in range(2):
        ob = Obstacle("ball", "sphere", [0.06], [0.9, -0.15, 0.31], velocity=[-0.6, 0, 0])
        cfg = replace(s.config, solver="daqp", accel_max=30.0)
        traj = Planner(s.robot, s.goal_lower, s.goal_upper, cfg, [ob]).run(
            s.path, s.q0, duration=1.2)
        assert traj.meta["obstacle_active_steps"] > 0
        runs.append(traj.q)
    assert np.array_equal(runs[0], runs[1])


def test_moving_obstacle_tracking_back_after_it_passed():
    """The sphere has passed by t = 10 s: after 11 s the hands track as without it."""
    on = _run("moving_obstacle", True)
    late = on.t >= 11.0
    err = np.linalg.norm(on.p_act - on.p_des, axis=2).max(axis=1)
    assert err[late].max() < 1e-5
    assert not on.relaxed[late[:-1]].any()


def _random_pose(rng_values):
    x, y, z, r, p, yaw = rng_values
    return np.array([x, y, z]), np.array([r, p, yaw])


@settings(max_examples=60, deadline=None, phases=PHASES)
@given(shape=st.sampled_from(["box", "sphere", "capsule", "cylinder"]),
       pose=st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6),
       size=st.lists(st.floats(0.02, 0.4), min_size=3, max_size=3))
def test_broad_phase_bound_is_conservative(shape, pose, size):
    """The compiled bound (compiled.obstacle_bounds) is <= coal's distance for every pair
    (<= 0 for a penetrating one)."""
    robot, q0 = _humanoid()
    n = {"box": 3, "sphere": 1}.get(shape, 2)
    ob = Obstacle("o", shape, size[:n], np.array(pose[:3]) * 0.6 + [0.3, 0, 0.3],
                  np.array(pose[3:]) * 3.0)
    scene = ObstacleScene(robot, [ob])
    data = robot.model.createData()
    pin.forwardKinematics(robot.model, data, robot.configuration(q0))
    scene.move(0.0)
    scene.place(data)
    b = scene.broad_phase().ravel().copy()
    d = np.array([pin.computeDistance(scene.geom_model, scene.geom_data, k).min_distance
                  for k in range(len(scene.pairs))])
    # (coal's signed distance is negative inside: the bound is then <= 0)
    assert (b <= np.maximum(d, 0.0) + 1e-9).all(), (b - np.maximum(d, 0.0)).max()


@cache
def _humanoid():
    s = load_task(ROBOTS_DIR / "ball_catch.toml").setup()
    return s.robot, s.q0


@cache
def _setup():
    return load_task(ROBOTS_DIR / "ball_catch.toml").setup()


@settings(max_examples=12, deadline=None, phases=PHASES,
          suppress_health_check=[HealthCheck.too_slow])
@given(y=st.floats(-0.12, 0.12), z0=st.floats(0.2, 0.45), speed=st.floats(0.1, 1.2),
       radius=st.floats(0.03, 0.1), accel=st.sampled_from([None, 20.0]),
       solver=st.sampled_from(["daqp", "proxsuite"]))
def test_random_obstacle_kept_or_conflict_counted(y, z0, speed, radius, accel, solver):
    """A sphere flying at the hands from the front at a random height, offset and speed:
    every step stays >= d_s from it, or the run counts an 'obstacles' conflict; no URDF
    limit is crossed either way."""
    s = _setup()
    start = np.array([1.0, y, z0])
    vel = np.array([-speed, 0.0, 0.0])
    ob = Obstacle("ball", "sphere", [radius], start, velocity=vel)
    cfg = replace(s.config, solver=solver, accel_max=accel)
    planner = Planner(s.robot, s.goal_lower, s.goal_upper, cfg, [ob])
    T = min(0.9 / speed, 3.0)
    traj = planner.run(s.path, s.q0, duration=T)
    gave = traj.meta.get("limits_gave_way", {})
    assert traj.metrics().max_limit_excess_deg == 0.0
    if "obstacles" not in gave:
        assert traj.meta["min_obstacle_distance_m"] >= D_S - TOL


def test_set_pose_moves_an_obstacle_each_step():
    """The Python API: a loop moves the controller's obstacle each step (perception); the
    hand keeps d_s from it; the obstacle given stays where it was (the controller's copy)."""
    s = _setup()
    ob = Obstacle("hand_of_a_person", "sphere", [0.05], [1.0, -0.19, 0.31])
    ctrl = Controller(s.robot, s.goal_lower, s.goal_upper, s.config, duration=s.duration,
                      obstacles=[ob])
    ctrl.reset(s.q0)
    q = s.q0.copy()
    dt = s.config.dt
    hold = s.robot.hand_positions(s.q0)
    scene = ctrl.scene
    data = s.robot.model.createData()
    d_min = np.inf
    for k in range(1500):
        t = k * dt
        x = max(1.0 - 0.5 * t, 0.45)
        v = -0.5 if x > 0.45 else 0.0
        ctrl.obstacles[0].set_pose(pin.SE3(np.eye(3), np.array([x, -0.19, 0.31])),
                                   [v, 0.0, 0.0])
        qd = ctrl.step(t, q, hold, np.zeros((2, 3)))
        q = q + dt * qd
        d, _ = scene.min_distance(q, t + dt, data)
        d_min = min(d_min, d)
    assert ob.position[0] == 1.0  # the caller's object: not moved
    assert ctrl.counters.limit_conflicts == 0
    assert d_min >= D_S - 1e-3  # (set_pose's prediction is first order: the next pose given)
    assert ctrl.obstacle_limit.active_steps > 0


# ----------------------------------------------------------------- bad entries: one line
BAD = [
    ('[[obstacle]]\nname = "t"\nshape = "cube"\nsize = [1, 1, 1]\nposition = [0, 0, 0]\n',
     "shape = 'cube' is unknown; choose one of: box, sphere"),
    ('[[obstacle]]\nname = "t"\nshape = "box"\nsize = [1, 1]\nposition = [0, 0, 0]\n',
     "size = [1.0, 1.0] does not fit a box; give [x, y, z] full extents"),
    ('[[obstacle]]\nname = "t"\nshape = "sphere"\nsize = [-0.1]\nposition = [0, 0, 0]\n',
     "give [radius], each a finite number > 0"),
    ('[[obstacle]]\nname = "t"\nshape = "sphere"\nsize = [0.1]\n',
     "has no `position`; give position = [x, y, z]"),
    ('[[obstacle]]\nname = "t"\nshape = "sphere"\nsize = [0.1]\nposition = [0, 0]\n',
     "position = [0.0, 0.0] must be three finite numbers"),
    ('[[obstacle]]\nname = "t"\nshape = "mesh"\nposition = [0, 0, 0]\n', "a mesh needs `file`"),
    ('[[obstacle]]\nname = "t"\nshape = "mesh"\nfile = "nope.stl"\nposition = [0, 0, 0]\n',
     "mesh file"),
    ('[[obstacle]]\nname = "t"\nshape = "sphere"\nsize = [0.1]\nposition = [0, 0, 0]\n'
     'times = [1.0, 0.5]\npositions = [[0, 0, 0], [1, 0, 0]]\n', "strictly increasing"),
    ('[[obstacle]]\nname = "t"\nshape = "sphere"\nsize = [0.1]\nposition = [0, 0, 0]\n'
     'velocity = [1, 0, 0]\ntimes = [1.0]\npositions = [[0, 0, 0]]\n', "not both"),
    ('[[obstacle]]\nname = "t"\nshape = "sphere"\nsize = [0.1]\nposition = [0, 0, 0]\n'
     'colour = "red"\n', "unknown key 'colour' in [[obstacle]] #1"),
    ('[[obstacle]]\nname = "t"\nshape = "sphere"\nsize = [0.1]\nposition = [0, 0, 0]\n'
     '[[obstacle]]\nname = "t"\nshape = "sphere"\nsize = [0.1]\nposition = [1, 0, 0]\n',
     "'t' is used twice"),
    ('[scene]\nfile = "nope.urdf"\n', "scene.file"),
]


@pytest.mark.parametrize("body, needle", BAD)
def test_bad_obstacle_entry_one_line_exit_2(tmp_path, capsys, body, needle):
    text = (ROBOTS_DIR / "ball_catch.toml").read_text().replace(
        'urdf = "humanoid_upper_body.urdf"', f'urdf = "{ROBOTS_DIR / "humanoid_upper_body.urdf"}"')
    p = tmp_path / "task.toml"
    p.write_text(text + "\n" + body)
    with pytest.raises(TaskError):
        load_task(p)
    assert main(["run", str(p), "--duration", "0.01"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err, err


def test_obstacle_api_errors_name_the_field():
    with pytest.raises(ParameterError, match="velocity"):
        Obstacle("o", "sphere", [0.1], [0, 0, 0], velocity=[np.nan, 0, 0])
    ob = Obstacle("o", "sphere", [0.1], [0, 0, 0])
    with pytest.raises(ParameterError, match="rotation"):
        ob.set_pose(np.diag([2.0, 1, 1, 1]))


@pytest.mark.parametrize("bad", [0.0, -1.0, np.nan, np.inf])
def test_obstacle_limit_refuses_bad_acceleration_limits(bad):
    """The obstacle limit checks its acceleration limits as the self-collision limit does
    (one set-up for both: collision.init_damper)."""
    robot, _q0 = _humanoid()
    scene = ObstacleScene(robot, [Obstacle("o", "sphere", [0.1], [0.4, 0.0, 0.3])])
    a_max = np.full(robot.n, 5.0)
    a_max[3] = bad
    with pytest.raises(ParameterError, match="acceleration limits"):
        ObstacleLimit(scene, a_max=a_max)
    assert ObstacleLimit(scene, a_max=np.full(robot.n, 5.0)).a_max[3] == 5.0


def test_scene_file_urdf_and_mesh(tmp_path):
    """A URDF scene file (a box and a mesh) gives obstacles at the file's poses."""
    stl = tmp_path / "cube.stl"
    _write_cube_stl(stl)
    (tmp_path / "scene.urdf").write_text(f"""<robot name="scene">
  <link name="world"/>
  <link name="shelf"><collision><origin xyz="1 0 0.5"/><geometry><box size="0.2 0.4 0.6"/>
  </geometry></collision></link>
  <joint name="j" type="fixed"><parent link="world"/><child link="shelf"/>
  <origin xyz="0 1 0"/></joint>
  <link name="thing"><collision><geometry><mesh filename="{stl}"/></geometry></collision>
  </link>
  <joint name="k" type="fixed"><parent link="world"/><child link="thing"/>
  <origin xyz="0 -1 0"/></joint>
</robot>""")
    task = parse_task({"robot": {"urdf": str(ROBOTS_DIR / "humanoid_upper_body.urdf"),
                                 "left_frame": "L_hand", "right_frame": "R_hand"},
                       "scene": {"file": "scene.urdf"}}, tmp_path)
    obs = {o.name: o for o in task.obstacles}
    assert len(obs) == 2
    box = next(o for o in obs.values() if o.shape == "box")
    assert np.allclose(box.position, [1, 1, 0.5]) and np.allclose(box.size, [0.2, 0.4, 0.6])
    mesh = next(o for o in obs.values() if o.shape == "mesh")
    assert np.allclose(mesh.position, [0, -1, 0])
    assert isinstance(mesh.geometry, coal.CollisionGeometry)


def _write_cube_stl(path, h=0.05):
    v = np.array([[x, y, z] for x in (-h, h) for y in (-h, h) for z in (-h, h)])
    faces = [(0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1),
             (2, 3, 7), (2, 7, 6), (0, 2, 6), (0, 6, 4), (1, 5, 7), (1, 7, 3)]
    lines = ["solid cube"]
    for a, b, c in faces:
        lines += ["facet normal 0 0 0", "outer loop",
                  *(f"vertex {v[i][0]} {v[i][1]} {v[i][2]}" for i in (a, b, c)),
                  "endloop", "endfacet"]
    path.write_text("\n".join(lines + ["endsolid cube"]))


def test_scene_file_mjcf(tmp_path):
    """An MJCF scene (MuJoCo reads it): a jointless body's geoms at the body's pose, the floor
    plane left out."""
    pytest.importorskip("mujoco")
    (tmp_path / "room.xml").write_text("""<mujoco model="room"><worldbody>
  <geom name="floor" type="plane" size="5 5 0.1"/>
  <body name="shelf" pos="1 0 0.5" euler="0 0 90">
    <geom name="board" type="box" size="0.1 0.2 0.3"/>
    <geom name="post" type="capsule" size="0.05 0.2" pos="0 0.5 0"/>
  </body></worldbody></mujoco>""")
    task = parse_task({"robot": {"urdf": str(ROBOTS_DIR / "humanoid_upper_body.urdf"),
                                 "left_frame": "L_hand", "right_frame": "R_hand"},
                       "scene": {"file": "room.xml"}}, tmp_path)
    obs = {o.name: o for o in task.obstacles}
    assert set(obs) == {"board", "post"}
    assert np.allclose(obs["board"].position, [1, 0, 0.5])
    assert np.allclose(obs["board"].size, [0.2, 0.4, 0.6])
    assert np.allclose(obs["post"].position, [0.5, 0, 0.5], atol=1e-9)  # rotated 90 deg
    assert np.allclose(obs["post"].size, [0.05, 0.4])
