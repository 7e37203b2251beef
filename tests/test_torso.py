"""Torso joints the step controls (issue 29): Talos's torso_1/torso_2 shared by both hands.

Real runs on example-robot-data's Talos: ``robots/talos_reach.toml`` tracks with the torso and
misses without it; under random targets and torso bands no joint leaves its URDF limits and,
with MGDDF-safe, no torso joint leaves its GDDF band; bad torso names are the package's errors
(close names suggested) and one line with exit code 2 on the command line.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from mgddf_pin.commands.cli import main
from mgddf_pin.exceptions import JointError, MGDDFError, TaskError
from mgddf_pin.io.record import robot_from_trajectory
from mgddf_pin.io.taskfile import load_task, parse_task
from mgddf_pin.loops.planner import plan_task
from mgddf_pin.maths.bounds import BoundParams, gesture_band
from mgddf_pin.maths.hand_paths import HandPath
from mgddf_pin.model import presets
from mgddf_pin.model.reach import ReachWarning, check_reach
from mgddf_pin.model.robot import ROBOTS_DIR
from mgddf_pin.step.config import PlannerConfig
from mgddf_pin.step.controller import Controller
from mgddf_pin.step.limits.collision import CollisionModel
from mgddf_pin.step.schemes import make_scheme, objective

REACH = ROBOTS_DIR / "talos_reach.toml"
TORSO = ["torso_1_joint", "torso_2_joint"]


# the costly module fixtures, each built on one xdist worker (conftest.py)
ONE_WORKER_FIXTURES = ("reach_runs",)


@pytest.fixture(scope="module")
def talos():
    return presets.load("talos", torso="auto")


def _exit_code(argv: list[str]) -> int:
    try:
        return main(argv)
    except SystemExit as exc:
        return int(exc.code)


# --------------------------------------------------------------------- the model
def test_torso_joints_come_first_and_both_hands_carry_them(talos):
    off = presets.load("talos")
    assert off.n == 14 and off.n_torso == 0 and off.torso_names == []
    assert talos.torso_names == TORSO and talos.n == 16
    assert talos.joint_names[:2] == TORSO and talos.joint_names[2:] == off.joint_names
    assert list(talos.torso_idx) == [0, 1] and talos.left_idx[0] == 2
    assert talos.plain_jacobian  # Pinocchio's own order: the fused step applies
    q = talos.start_posture()
    _, J = talos.kinematics(q)
    # both hands move with the torso pitch; the left arm does not move the right hand
    assert np.linalg.norm(J[:3, 1]) > 0.1 and np.linalg.norm(J[3:, 1]) > 0.1
    assert np.allclose(J[3:, talos.left_idx], 0.0) and np.allclose(J[:3, talos.right_idx], 0.0)
    # limits from the URDF: torso_2_joint [-15, 45] deg, 5.4 rad/s
    i = talos.joint_names.index("torso_2_joint")
    assert math.degrees(talos.q_min[i]) == pytest.approx(-15.0)
    assert math.degrees(talos.q_max[i]) == pytest.approx(45.0)
    assert talos.qd_max[i] == pytest.approx(5.4)
    # one name: only that joint; the order is the tree's, not the list's
    one = presets.load("talos", torso=["torso_2_joint"])
    assert one.torso_names == ["torso_2_joint"] and one.n == 15
    both = presets.load("talos", torso="torso_2_joint,torso_1_joint")
    assert both.torso_names == TORSO


def test_embedded_humanoid_has_torso_off_by_default():
    from mgddf_pin.model.robot import load_humanoid

    robot = load_humanoid()
    assert robot.n_torso == 0 and robot.n == 14  # the paper's study is unchanged


@pytest.mark.parametrize("name, words", [
    ("torso_3_joint", ["unknown torso joint", "close joints: torso_2_joint"]),
    ("torso2_joint", ["close joints: torso_2_joint"]),
    ("head_1_joint", ["moves neither hand", "torso_1_joint, torso_2_joint"]),
    ("arm_left_1_joint", ["one arm's path only", "torso_1_joint"]),
])
def test_bad_torso_names_are_joint_errors_with_close_names(name, words):
    with pytest.raises(JointError) as exc:
        presets.load("talos", torso=[name])
    assert isinstance(exc.value, MGDDFError)
    for w in words:
        assert w in str(exc.value)


def test_torso_given_twice_or_not_names_is_refused():
    with pytest.raises(JointError, match="given twice"):
        presets.load("talos", torso=["torso_1_joint", "torso_1_joint"])
    with pytest.raises(JointError, match="list of joint names"):
        presets.load("talos", torso=3)  # type: ignore[arg-type]
    assert presets.load("talos", torso=[]).n_torso == 0  # empty: off


@pytest.mark.parametrize("argv, word", [
    (["--torso", "torso_3_joint"], "torso_2_joint"),
    (["--torso", "head_1_joint"], "moves neither hand"),
    (["--torso", ","], "--torso"),
    (["--torso-weight", "-1"], "torso_weight"),
])
def test_cli_bad_torso_exits_2_with_one_line(capsys, argv, word):
    code = _exit_code(["run", "--robot", "talos", "--duration", "0.05", *argv])
    err = capsys.readouterr().err
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert word in lines[0] and "Traceback" not in err


def test_task_file_torso_and_its_band():
    data = {"robot": {"name": "talos", "torso": ["torso_2_joint"]},
            "gesture": {"torso_lower": -5.0, "torso_upper": 30.0,
                        "arm_left_4_joint": {"lower": -100.0, "upper": -60.0}},
            "trajectory": {"kind": "ball_catch", "amplitude": 0.02, "duration": 1.0}}
    task = parse_task(data, source="t")
    robot = task.build_robot()
    gl, gu = task.goal_band(robot)
    i = robot.joint_names.index("torso_2_joint")
    assert (math.degrees(gl[i]), math.degrees(gu[i])) == pytest.approx((-5.0, 30.0))
    # without a torso band: the URDF range
    data["gesture"] = {}
    gl, gu = parse_task(data, source="t").goal_band(robot)
    assert gl[i] == robot.q_min[i] and gu[i] == robot.q_max[i]
    # one value per torso joint, or one for all
    data["robot"]["torso"] = "auto"
    data["gesture"] = {"torso_upper": [1.0, 2.0, 3.0]}
    task = parse_task(data, source="t")
    with pytest.raises(TaskError, match="one per torso joint"):
        task.goal_band(task.build_robot())
    with pytest.raises(TaskError, match="robot.torso"):
        parse_task({**data, "robot": {"name": "talos", "torso": 3}}, source="t")


# --------------------------------------------------------------------- the shipped reach task
@pytest.fixture(scope="module")
def reach_runs():
    out = {}
    for torso in ("auto", "off"):
        task = load_task(REACH)
        task.robot.torso = torso
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            robot, traj = plan_task(task)
        out[torso] = (robot, traj, traj.metrics(),
                      [w for w in caught if issubclass(w.category, ReachWarning)])
    return out


def test_talos_reach_tracks_with_the_torso(reach_runs):
    robot, traj, m, warned = reach_runs["auto"]
    assert robot.torso_names == TORSO
    assert m.max_tracking_error_m < 1e-3
    assert m.max_limit_excess_deg == 0.0 and m.max_band_excess_deg == 0.0
    assert m.relaxed_steps == 0 and not warned
    pitch = traj.q[:, robot.joint_names.index("torso_2_joint")]
    assert math.degrees(pitch.max()) > 20.0  # the torso did bend forward
    assert math.degrees(pitch.max()) <= 40.0 + 1e-9  # inside its goal band (torso_upper)
    # the record rebuilds the same robot (replay, export)
    assert robot_from_trajectory(traj).joint_names == robot.joint_names


def test_talos_reach_misses_without_the_torso(reach_runs):
    robot, traj, m, warned = reach_runs["off"]
    assert robot.n_torso == 0
    assert m.max_tracking_error_m > 0.1  # relaxed: the hands stop well short
    assert m.relaxed_steps > 1000 and m.max_limit_excess_deg == 0.0
    assert len(warned) == 1  # the reach check said so before the run


def test_targets_are_15_to_20_cm_beyond_the_arms_alone():
    """The arms alone reach the target 0.46 m ahead minus what is missing; the shortfall the
    reach check measures (torso locked) is 15-20 cm, and 0 with the torso."""
    for torso, lo, hi in (("off", 0.15, 0.20), ("auto", 0.0, 2e-3)):
        task = load_task(REACH)
        task.robot.torso = torso
        s = task.setup()
        r = check_reach(s.robot, s.path, s.q0, s.goal_lower, s.goal_upper, s.config.bounds,
                        s.duration, s.config.dt)
        assert lo <= r.missing.max() <= hi, (torso, r.missing.max())


# --------------------------------------------------------------------- limits: property tests
@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                 HealthCheck.function_scoped_fixture])
@given(offset=st.lists(st.floats(-0.6, 0.6), min_size=6, max_size=6),
       band=st.lists(st.floats(0.0, 1.0), min_size=4, max_size=4),
       method=st.sampled_from(["mgddf", "mgddf-safe"]),
       solver=st.sampled_from(["daqp", "proxsuite"]),
       weight=st.sampled_from([0.0, 3.0]))
def test_torso_stays_in_urdf_limits_and_its_band(talos, offset, band, method, solver, weight):
    """Random hand targets (up to 0.6 m away per axis: many out of reach) and random torso goal
    bands: after every integrated step every joint is inside its URDF limits and the command
    inside the velocity limits; with MGDDF-safe every torso joint stays inside its GDDF band
    ``Theta_set(t)`` (the proved claim, maths.bounds.safe_band)."""
    robot = talos
    q0 = robot.start_posture()
    gl, gu = robot.q_min.copy(), robot.q_max.copy()
    for k, i in enumerate(robot.torso_idx):  # a band containing the start, inside the URDF's
        lo, hi = robot.q_min[i], robot.q_max[i]
        gl[i] = q0[i] - band[2 * k] * (q0[i] - lo) * 0.9
        gu[i] = q0[i] + band[2 * k + 1] * (hi - q0[i]) * 0.9
    T, dt = 1.5, 4e-3
    bounds = BoundParams(method=method, rho=0.2, N=2.0, kappa=0.85, nu=2.0)
    cfg = PlannerConfig(bounds=bounds, dt=dt, solver=solver, torso_weight=weight)
    try:
        ctrl = Controller(robot, gl, gu, cfg, duration=T)
    except MGDDFError:  # MGDDF-safe's conditions refused for this band: not a case
        assume(False)
    ctrl.reset(q0)
    start = robot.hand_positions(q0)
    goal = start + np.asarray(offset).reshape(2, 3)
    path = HandPath(np.array([0.0, 1.0]), np.stack([start, goal]))
    q = q0.copy()
    worst_urdf = worst_band = 0.0
    for k in range(int(T / dt)):
        t = k * dt
        p, v = path.sample(t)
        qd = ctrl.step(t, q, p, v)
        assert np.all(np.abs(qd) <= robot.qd_max + 1e-12)
        assert not ctrl.info.limit_conflicts
        q = q + dt * qd
        worst_urdf = max(worst_urdf, float(np.max(q - robot.q_max)),
                         float(np.max(robot.q_min - q)))
        if method == "mgddf-safe":
            blo, bhi = gesture_band(t + dt, robot.q_min, robot.q_max, gl, gu,
                                    bounds.tau(T), bounds.rho)
            ti = robot.torso_idx
            worst_band = max(worst_band, float(np.max(q[ti] - bhi[ti])),
                             float(np.max(blo[ti] - q[ti])))
    assert worst_urdf <= 1e-12
    assert worst_band <= 1e-9


# --------------------------------------------------------------------- costs, dampers, fused
def test_torso_weight_adds_to_every_scheme(talos):
    q0 = talos.start_posture()
    for name in ("mvn", "rmp", "mke"):
        M0, _ = objective(make_scheme(name, talos, q0), q0, talos.n)
        M1, _ = objective(make_scheme(name, talos, q0, torso_weight=5.0), q0, talos.n)
        d = np.diag(M1 - M0)
        assert np.allclose(d[talos.torso_idx], 5.0) and np.allclose(d[2:], 0.0)
        assert np.allclose(M1 - M0 - np.diag(d), 0.0)
    # MKE's inertia covers the torso: torso_2 carries both arms (its inertia is the largest)
    M, _ = objective(make_scheme("mke", talos, q0), q0, talos.n)
    assert M[1, 1] > M[2:, 2:].diagonal().max()


def test_torso_weight_shifts_the_work_to_the_arms(talos):
    q0 = talos.start_posture()
    start = talos.hand_positions(q0)
    p, v = start + np.array([0.001, 0.0, 0.0]), np.array([[0.05, 0, 0], [0.05, 0, 0]])
    share = []
    for w in (0.0, 100.0):
        ctrl = Controller(talos, talos.q_min, talos.q_max, PlannerConfig(torso_weight=w),
                          duration=1.0)
        ctrl.reset(q0)
        qd = ctrl.step(0.0, q0, p, v)
        assert not ctrl.info.relaxed
        share.append(float(np.linalg.norm(qd[talos.torso_idx])))
    assert share[0] > 0.03 and share[1] < 0.1 * share[0]  # measured: 0.053, 0.002 rad/s


@pytest.mark.parametrize("scheme", ["mvn", "rmp", "mke"])
@pytest.mark.parametrize("solver", ["daqp", "proxsuite"])
def test_fused_step_covers_the_torso(talos, scheme, solver):
    """The fused step runs on the torso model and gives the interpreted step's commands."""
    q0 = talos.start_posture()
    start = talos.hand_positions(q0)
    path = HandPath(np.array([0.0, 0.5]), np.stack([start, start + [0.1, 0.0, -0.05]]))
    runs = []
    for compiled in (True, False):
        cfg = PlannerConfig(scheme=scheme, solver=solver, compiled=compiled, torso_weight=2.0)
        ctrl = Controller(talos, talos.q_min, talos.q_max, cfg, duration=0.5)
        ctrl.reset(q0)
        q, out = q0.copy(), []
        for k in range(200):
            p, v = path.sample(k * 1e-3)
            qd = ctrl.step(k * 1e-3, q, p, v)
            out.append(qd.copy())
            q = q + 1e-3 * qd
        assert (ctrl._fused_step is not None) == compiled
        runs.append(np.array(out))
    tol = 1e-12 if solver == "daqp" else 1e-7
    assert np.max(np.abs(runs[0] - runs[1])) <= tol * max(1.0, np.abs(runs[1]).max())


def test_torso_links_are_moving_bodies_for_the_dampers(talos):
    off = CollisionModel(presets.load("talos"))
    on = CollisionModel(talos)
    link_names = {name for pair in on.names for name in pair.split("|")}
    assert "torso_2_link" in link_names
    # a pair of an arm with the torso gets a damper row with torso columns
    m = talos.model
    torso_joint = m.getJointId("torso_2_joint")
    objs = on.geom_model.geometryObjects
    torso_pairs = [k for k, (i, j) in enumerate(on.all_pairs)
                   if torso_joint in (objs[int(i)].parentJoint, objs[int(j)].parentJoint)]
    assert torso_pairs
    # every pair the locked model has is kept (arm-torso pairs become moving-moving ones),
    # and torso-leg pairs are added; the torso's mount (base_link) is not paired with it
    assert len(on.all_pairs) > len(off.all_pairs)
    assert not any({"base_link", "torso_2_link"} == set(n.split("|")) for n in on.names)
    # the reach bound of verify's proof covers the torso: every geometry the torso moves
    R = on.reach()
    moved = [g for g, o in enumerate(objs) if o.parentJoint >= torso_joint]
    assert np.all(R[moved][:, talos.torso_idx[-1]] > 0)
    # bending the torso moves the arms against the pelvis: those distances change
    q = talos.start_posture()
    bent = q.copy()
    bent[1] = 0.6  # torso_2_joint [rad]
    d0, d1 = on.distances(q), on.distances(bent)
    changed = {on.names[k] for k in np.flatnonzero(np.abs(d1 - d0) > 1e-3)}
    assert "base_link|arm_left_4_link" in changed


def test_reach_with_dampers_and_acceleration_limit_on_the_torso():
    """The reach with the torso under the collision dampers and a 5 rad/s^2 acceleration
    limit on every joint, torso included (measured: 0.76 mm, 108 relaxed steps, min distance
    13.8 mm): no URDF, acceleration or collision limit crossed."""
    task = load_task(REACH)
    cfg = replace(task.planner_config(), collision=True, accel_max=5.0, solver="daqp")
    robot, traj = plan_task(task, cfg)
    m = traj.metrics()
    assert robot.n_torso == 2
    assert m.max_limit_excess_deg == 0.0 and m.max_accel_excess <= 1e-9
    assert traj.meta["min_collision_distance_m"] >= cfg.security_distance - 1e-9
    assert traj.meta["limit_conflicts"] == 0 and m.max_tracking_error_m < 2e-3


# --------------------------------------------------------------------- sim, export, replay
def test_sim_actuates_the_torso():
    sim = pytest.importorskip("mgddf_pin.loops.sim")
    pytest.importorskip("mujoco")
    task = load_task(ROBOTS_DIR / "talos_task.toml")
    task.robot.torso = "auto"
    task.trajectory.duration = 1.5
    robot = task.build_robot()
    sm = sim.build_model(robot)  # MuJoCo's kinematics checked against Pinocchio's (1 um)
    assert sm.model.nu == robot.n == 16
    assert not set(TORSO) & set(sm.locked)  # the torso joints move, with servos of their own
    run = sim.simulate(task)
    m = run.metrics()
    assert m["max_tracking_error_m"] < 1e-3 and m["max_limit_excess_deg"] == 0.0
    assert run.traj.joint_names[:2] == TORSO and run.traj.meta["torso"] == TORSO


def test_export_writes_the_torso_joints(reach_runs, tmp_path):
    from mgddf_pin.io.export import export_trajectory

    robot, traj, _, _ = reach_runs["auto"]
    path = tmp_path / "reach.csv"
    export_trajectory(traj, path)
    header = path.read_text().splitlines()[0].split(",")
    assert header[1:3] == TORSO and "torso_2_joint_vel" in header
    rows = np.loadtxt(path, delimiter=",", skiprows=1)
    assert math.degrees(rows[:, 2].max()) > 20.0  # torso_2_joint's column: it bends


def test_replay_model_moves_the_torso(reach_runs):
    import pinocchio as pin

    from mgddf_pin.commands.replay import visual_model

    robot, traj, _, _ = reach_runs["auto"]
    model, _geom = visual_model(robot)
    assert model.nq == robot.model.nq  # the replay's check: the torso is a joint of the page
    data = model.createData()
    fid = model.getFrameId("head_1_link")
    where = []
    for q in (traj.q[0], traj.q[-1]):
        pin.framesForwardKinematics(model, data, robot.configuration(q))
        where.append(data.oMf[fid].translation.copy())
    assert np.linalg.norm(where[1] - where[0]) > 0.1  # the head moves with the torso's bend


def test_auto_start_holds_the_torso_and_reach_check_uses_it(talos):
    data = {"robot": {"name": "talos", "torso": "auto", "start": "auto"},
            "trajectory": {"kind": "ball_catch", "amplitude": 0.05, "duration": 2.0}}
    task = parse_task(data, source="t")
    s = task.setup()
    assert s.start_mode == "auto" and s.robot.n == 16
    assert np.all(s.q0[s.robot.torso_idx] == 0.0)  # upright, as given by the preset
    s.robot.check_posture(s.q0)
    r = check_reach(s.robot, s.path, s.q0, s.goal_lower, s.goal_upper, s.config.bounds,
                    s.duration, s.config.dt)
    assert r.ok


def test_bench_torso_rows():
    """``mgddf bench --torso``: the rows, the fused column, the ratio (no timing asserted)."""
    from mgddf_pin.commands.bench import format_torso_table, run_torso_bench

    res = run_torso_bench(rounds=1, warmup=10)
    rows = res["rows"]
    assert len(rows) == 8 and set(res["torso_over_arms"]) == {"proxsuite", "daqp"}
    for r in rows.values():
        assert r["fused"] and r["limit_excess_deg"] == 0.0 and r["median_us"] > 0
        assert r["dof"] == (16 if r["torso"] else 14)
        if r["torso"] or r["task"] == "talos_task.toml":
            assert r["tracking_error_m"] < 1e-3 and r["relaxed"] == 0
        else:  # the reach without the torso misses
            assert r["tracking_error_m"] > 0.1 and r["relaxed"] > 0
    table = format_torso_table(res)
    assert "talos_reach, torso on, daqp" in table and "torso on / arms only" in table
