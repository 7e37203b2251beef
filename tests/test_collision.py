"""Self-collision avoidance (mgddf_pin.step.limits.collision): the damper rows, the xi bound,
the runs."""

from __future__ import annotations

import contextlib
import io
import json
import re
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from mgddf_pin.commands.cli import main
from mgddf_pin.exceptions import ParameterError, SolverError, TaskError
from mgddf_pin.io.taskfile import load_task, parse_task
from mgddf_pin.model.robot import ROBOTS_DIR, DualArm
from mgddf_pin.step.config import PlannerConfig
from mgddf_pin.step.controller import Controller
from mgddf_pin.step.limits.collision import (
    ROW_MARGIN,
    CollisionLimit,
    CollisionModel,
    CollisionWarning,
)
from mgddf_pin.step.solvers import StepProblem, make_solver

HANDS_CROSS = str(ROBOTS_DIR / "hands_cross.toml")
D_S = 0.01


def _run(capsys, argv: list[str]) -> dict:
    """``mgddf run ARGV --json``: exit 0, or exit 1 with its one line exactly when the run
    came closer than d_s (by more than the check's 1 um tolerance) with collision on."""
    code = main(["run", *argv, "--json"])
    cap = capsys.readouterr()
    out = json.loads(cap.out)
    crossed = "--collision" in argv and (out["min_collision_margin_m"] or 0.0) < -1e-6
    assert code == (1 if crossed else 0), cap.err
    if crossed:
        assert cap.err.count("limit crossed: collision pair") == 1
    return out


# the costly module fixtures, each built on one xdist worker (conftest.py)
ONE_WORKER_FIXTURES = ("hands_cross_runs",)


@pytest.fixture(scope="module")
def hands_cross_runs():
    """``mgddf run robots/hands_cross.toml --json`` without and with ``--collision``."""
    out = {}
    for key, extra in (("off", []), ("on", ["--collision"])):
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            assert main(["run", HANDS_CROSS, "--json", *extra]) == 0
        out[key] = json.loads(buf.getvalue())
    return out


def test_hands_cross_penetrates_without_collision(hands_cross_runs):
    off = hands_cross_runs["off"]
    assert off["min_collision_distance_m"] < 0  # the hands pass through each other
    assert off["collision_pairs"] > 50 and off["collision_active_steps"] == 0
    assert off["max_limit_excess_deg"] == 0.0


def test_hands_cross_gives_way_with_collision(hands_cross_runs):
    off, on = hands_cross_runs["off"], hands_cross_runs["on"]
    assert on["min_collision_distance_m"] >= D_S - 1e-4
    assert on["max_limit_excess_deg"] == 0.0 and on["steps"] == off["steps"]
    assert on["collision_active_steps"] > 0
    assert on["max_tracking_error_m"] > 10 * off["max_tracking_error_m"]  # they gave way
    assert on["relaxed_steps"] > 0


@pytest.mark.parametrize("name, cross", [("baxter", 0.55), ("talos", 0.45)])
def test_preset_crossing(tmp_path, capsys, name, cross):
    """example-robot-data presets (Baxter: primitives; Talos: meshes, as convex hulls)."""
    task = tmp_path / f"{name}_cross.toml"
    task.write_text(f"""
[robot]
name = "{name}"
[trajectory]
kind = "waypoints"
times = [2.5]
left = [[0.1, -{cross}, 0.03]]
right = [[0.1, {cross}, -0.03]]
duration = 3.0
""")
    off = _run(capsys, [str(task)])
    on = _run(capsys, [str(task), "--collision"])
    assert off["min_collision_distance_m"] < 0
    assert on["min_collision_distance_m"] >= D_S - 1e-4
    assert on["max_limit_excess_deg"] == 0.0 and on["steps"] == off["steps"] == 3000
    assert on["max_tracking_error_m"] > 100 * off["max_tracking_error_m"]


def _limit(robot: DualArm, q0: np.ndarray, **kw) -> CollisionLimit:
    lim = CollisionLimit(CollisionModel(robot), **kw)
    lim.reset(q0, np.zeros(robot.n))
    return lim


def test_damper_row_is_the_distance_gradient(humanoid_robot):
    robot = humanoid_robot
    task = load_task(HANDS_CROSS)
    q0 = task.setup().q0
    rng = np.random.default_rng(3)
    lim = _limit(robot, q0, influence=0.3, gain=1.0)
    cm = lim.model
    checked = 0
    for _ in range(3):
        q = q0 + rng.normal(0.0, 0.1, robot.n)
        robot.kinematics(q)  # the step's kinematics call, which the limit reads
        C, l = np.zeros((lim.rows, robot.n)), np.full(lim.rows, -1e30)
        lim.write(0.0, q, C, l)
        for k, row in lim._slot.items():
            pair = int(lim._row_of[k])
            d = cm.distances(q, pairs=[pair])[0]
            if d < 0.005:  # near contact the distance is not smooth enough for FD
                continue
            eps = 1e-5
            g = np.array([(cm.distances(q + eps * e, pairs=[pair])[0]
                           - cm.distances(q - eps * e, pairs=[pair])[0]) / (2 * eps)
                          for e in np.eye(robot.n)])
            assert np.abs(C[row] - g).max() <= 1e-3 * max(1.0, np.abs(g).max()), cm.names[k]
            checked += 1
            # the damper aims ROW_MARGIN above d_s (room for the distance's curvature)
            assert l[row] == pytest.approx(-1.0 * (d - D_S - ROW_MARGIN) / (0.3 - D_S), abs=1e-7)
    assert checked >= 10


def test_xi_bound_one_step_cannot_cross_security_distance(humanoid_robot, capsys):
    """Hands driven at each other at the velocity limit, with xi at its bound
    (d_i - d_s) / (2 dt): from any distance in [d_s, d_i] one step stays above d_s."""
    robot = humanoid_robot
    setup = load_task(HANDS_CROSS).setup()
    # the postures of the run without avoidance, where the hands approach each other
    from mgddf_pin.loops.planner import Planner

    traj = Planner(robot, setup.goal_lower, setup.goal_upper, setup.config).run(
        setup.path, setup.q0, duration=setup.duration)
    cm = CollisionModel(robot)
    cm.start_check(setup.q0)
    dt, d_i = setup.config.dt, 0.05
    xi = (d_i - D_S) / (2 * dt)  # 20 m/s: the largest gain the check allows
    cfg = replace(setup.config, collision=True, collision_gain=xi)
    with pytest.raises(ParameterError, match="collision_gain"):
        replace(cfg, collision_gain=1.01 * xi).validate(1.0)
    ctrl = Controller(robot, setup.goal_lower, setup.goal_upper, cfg, duration=setup.duration)
    tested = 0
    for q in traj.q[::25]:
        d = cm.distances(q).min()
        if not D_S <= d <= d_i:
            continue
        p = robot.hand_positions(q)
        towards = p[::-1] - p  # each hand at the other, as fast as the box lets it
        v = 5.0 * towards / np.linalg.norm(towards, axis=1, keepdims=True)
        ctrl.reset(q)
        qd = ctrl.step(0.0, q, p[::-1].copy(), v)
        assert np.all(np.abs(qd) <= robot.qd_max + 1e-12)
        d_next = cm.distances(q + dt * qd).min()
        assert d_next >= D_S - 1e-5, (d, d_next)
        tested += 1
    assert tested >= 5


def test_structural_pairs_warned_and_left_out(humanoid_robot):
    robot = humanoid_robot
    q0 = load_task(HANDS_CROSS).setup().q0
    cm = CollisionModel(robot)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        cm.start_check(q0)
    assert not w and not cm.structural  # the embedded humanoid starts collision-free
    # the hands put into each other at the start: reported in one line and left out
    i, j = robot.joint_names.index("L_shoulder_yaw"), robot.joint_names.index("R_shoulder_yaw")
    pairs = len(cm.all_pairs)
    for q_try in np.linspace(0.0, 1.5, 16):
        q = q0.copy()
        q[i], q[j] = q0[i] + q_try, q0[j] - q_try
        robot.check_posture(q)
        if (cm.distances(q, pairs=np.arange(pairs)) < 0).any():
            break
    with pytest.warns(CollisionWarning, match="penetrate at the start posture") as rec:
        cm.start_check(q)
    assert len(rec) == 1 and "\n" not in str(rec[0].message)
    assert cm.structural and len(cm.index) == pairs - len(cm.structural)
    ignored = CollisionModel(robot, ignore=[("L_wrist_roll_link", "R_wrist_roll_link")])
    assert len(ignored.all_pairs) == pairs - 4  # two spheres per hand


def test_no_collision_geometry_warns_and_runs(tmp_path):
    text = (ROBOTS_DIR / "humanoid_upper_body.urdf").read_text()
    bare = re.sub(r"<collision>.*?</collision>\s*", "", text, flags=re.S)
    urdf = tmp_path / "bare.urdf"
    urdf.write_text(bare)
    robot = DualArm(urdf, "L_hand", "R_hand")
    task = load_task(HANDS_CROSS)
    s = task.setup()
    cfg = replace(s.config, collision=True)
    with pytest.warns(CollisionWarning, match="no collision geometry"):
        ctrl = Controller(robot, s.goal_lower, s.goal_upper, cfg, duration=s.duration)
    assert ctrl.collision is None and ctrl.C.shape == (0, robot.n)


def test_reference_solvers_refuse_rows(humanoid_robot):
    s = load_task(HANDS_CROSS).setup()
    cfg = replace(s.config, collision=True, solver="lvi")
    with pytest.raises(SolverError, match="inequality rows"):
        Controller(humanoid_robot, s.goal_lower, s.goal_upper, cfg, duration=s.duration)


def test_proxsuite_and_daqp_agree_with_rows():
    rng = np.random.default_rng(0)
    n, m, n_in = 8, 3, 5
    for _ in range(5):
        M = np.eye(n)
        c = rng.normal(size=n)
        x0 = rng.uniform(-0.5, 0.5, n)  # a feasible point
        A = rng.normal(size=(m, n))
        b = A @ x0
        C = rng.normal(size=(n_in, n))
        l, u = C @ x0 - rng.uniform(0.0, 0.1, n_in), np.full(n_in, 1e30)
        l[0], C[1], l[1] = -1e30, 0.0, -1.0  # an unbounded row, a zero row
        p = StepProblem(M, c, A, b, -np.ones(n), np.ones(n), C, l, u)
        xs = [make_solver(name).solve(p) for name in ("proxsuite", "daqp")]
        assert all(r.converged for r in xs)
        assert np.abs(xs[0].x - xs[1].x).max() < 1e-6
        assert (C @ xs[0].x >= l - 1e-8).all()


def test_task_file_collision_table(tmp_path):
    base = {"robot": {"urdf": str(ROBOTS_DIR / "humanoid_upper_body.urdf"),
                      "left_frame": "L_hand", "right_frame": "R_hand"}}
    t = parse_task({**base, "collision": {"enabled": True, "security_distance": 0.02,
                                          "influence_distance": 0.06, "gain": 0.5,
                                          "ignore": [["L_wrist_roll_link", "torso"]]}},
                   Path("."))
    cfg = t.planner_config()
    assert cfg.collision and cfg.security_distance == 0.02 and cfg.collision_gain == 0.5
    assert cfg.collision_ignore == (("L_wrist_roll_link", "torso"),)
    with pytest.raises(TaskError, match="unknown key 'distance'"):
        parse_task({**base, "collision": {"distance": 0.1}}, Path("."))
    with pytest.raises(TaskError, match="pairs of link names"):
        parse_task({**base, "collision": {"ignore": ["torso"]}}, Path("."))


def test_cli_flags(capsys):
    from mgddf_pin.commands.cli import build_parser
    from mgddf_pin.commands.cliargs import config_from_args

    args = build_parser().parse_args(["run", "--collision", "--security-distance", "0.02",
                                      "--influence-distance", "0.08", "--collision-gain", "2"])
    cfg = config_from_args(args)
    assert cfg.collision and (cfg.security_distance, cfg.influence_distance,
                              cfg.collision_gain) == (0.02, 0.08, 2.0)
    assert not config_from_args(build_parser().parse_args(["run"])).collision
    assert main(["run", HANDS_CROSS, "--collision", "--security-distance", "0.1"]) == 2
    err = capsys.readouterr().err
    assert "influence_distance" in err and len(err.strip().splitlines()) == 1


def test_default_config_has_no_rows(humanoid_robot, setup):
    robot, q0, path, gl, gu = setup
    ctrl = Controller(robot, gl, gu, PlannerConfig(), duration=path.duration)
    assert ctrl.collision is None and ctrl._problem.C is None and ctrl._row_writes == ()


def test_collision_bench_smoke():
    from mgddf_pin.commands.bench import format_collision_table, run_collision_bench

    res = run_collision_bench(rounds=1, warmup=200, pink=False)
    rows = res["rows"]
    assert set(rows) == {"ours, no collision", "ours + dampers, proxsuite",
                         "ours + dampers, daqp"}
    assert rows["ours, no collision"]["min_distance_m"] < 0
    assert rows["ours + dampers, daqp"]["min_distance_m"] >= D_S - 1e-4
    assert "median" in format_collision_table(res)


def test_collision_targets_split_each_crossing_by_relaxation():
    """``mgddf bench --collision``'s targets (one round, a 1 s ball catch): each crossing's
    median with its relaxed and other steps apart. Both kinds occur on both crossings, and
    the median of all steps lies between the two kinds' medians."""
    from mgddf_pin.commands.bench import format_collision_targets, run_collision_targets

    t = run_collision_targets(rounds=1, warmup=200, duration=1.0)
    for name in ("baxter", "talos"):
        c = t["crossing_paths"][name]
        assert 0.05 < c["relaxed_share"] < 0.95
        lo, hi = sorted((c["relaxed_us"], c["unrelaxed_us"]))
        assert lo <= t[f"{name}_cross_us"] <= hi
    text = format_collision_targets({"targets": t})
    assert "talos crossing: " in text and "their own core floor" in text
    assert t["talos_cross_over_core_floor"] == pytest.approx(
        t["talos_cross_us"] / t["ball_catch_core_floor_us"])


@pytest.mark.parametrize("path", [HANDS_CROSS, str(ROBOTS_DIR / "ball_catch.toml")])
def test_min_distance_metric_equals_every_sample(path):
    """The run's ``min_collision_distance_m`` search (coarse samples, then around the lowest)
    against the distance at every sample: a sharp dip (the hands crossing) and a long flat
    minimum (the ball catch's shoulder beside the torso)."""
    from mgddf_pin.loops.planner import Planner

    task = load_task(path)
    cfg = task.planner_config()
    s = task.setup(cfg)
    q = Planner(s.robot, s.goal_lower, s.goal_upper, cfg).run(s.path, s.q0, s.duration).q
    cm = CollisionModel(s.robot, cfg.collision_ignore)
    cm.start_check(s.q0, warn=False)
    every = min(cm.min_distance(q[i:i + 1]) for i in range(len(q)))
    assert len(q) > 1000 and cm.min_distance(q) == pytest.approx(every, abs=1e-9)


def test_crossing_core_floor_solves_the_steps_qps(name="baxter"):
    """The crossings' core floor (``mgddf bench --collision``: ``cross_over_own_floor``)
    replays each step's QP as the step left it, damper and corrective rows included: DAQP
    solves it where the step was not relaxed and finds it infeasible where it was. A floor
    that dropped the rows would solve every one of them. (Baxter: both kinds of steps, and
    corrective rows; Talos's floor runs the same code.)"""
    from dataclasses import replace

    from mgddf_pin.commands.bench import crossing_setup, recorded_run, run_core_floor

    cs = crossing_setup(name)
    cfg = replace(cs.config, collision=True, solver="daqp")
    traj, log = recorded_run(cs, cfg)
    assert log[0].n_in > 0 and all(p.n_in == log[0].n_in for p in log)
    flags = np.zeros(len(log) - 1, np.int64)
    run_core_floor(cs, cfg.scheme, traj.q, log, exitflags=flags)
    relaxed = np.asarray(traj.relaxed, bool)[1:len(log)]
    assert 0.05 < relaxed.mean() < 0.95
    assert np.all(flags[~relaxed] > 0)
    assert np.mean(flags[relaxed] <= 0) > 0.99
