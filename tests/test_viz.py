"""Tests of ``mgddf_pin.commands.replay``: the replay page (rendered in headless Chromium), its
size for the
embedded humanoid and for Talos (meshes), the live viewer and ``mgddf replay``.

Screenshots: the page takes ``?t=SEC`` (pause at SEC s), ``gui=0`` (no controls) and
``hide=robot,ball,paths,limits,closest``; a page with everything hidden is the empty scene. The
Chromium tests are skipped when ``chromium`` is not on PATH (CI installs it).
"""

from __future__ import annotations

import dataclasses
import os
import re
from pathlib import Path

import numpy as np
import pytest
from browser import changed, needs_chromium, screenshot

from mgddf_pin.commands import replay as viz
from mgddf_pin.commands.cli import main
from mgddf_pin.exceptions import RecordError
from mgddf_pin.io.record import Trajectory
from mgddf_pin.loops.planner import Planner, PlannerConfig, run_embedded
from mgddf_pin.maths.hand_paths import ball_catch
from mgddf_pin.model.robot import DualArm

MAX_PAGE_BYTES = 10_000_000
ALL_PARTS = "robot,ball,paths,limits,closest"


# the costly module fixtures, each built on one xdist worker (conftest.py)
ONE_WORKER_FIXTURES = ("short_run", "talos_run", "crossing_run")


@pytest.fixture(scope="module")
def short_run() -> tuple[DualArm, Trajectory]:
    return run_embedded(PlannerConfig(), duration=2.0)


@pytest.fixture(scope="module")
def short_page(short_run, tmp_path_factory) -> Path:
    robot, traj = short_run
    return viz.write_html(robot, traj, tmp_path_factory.mktemp("page") / "replay.html")


def red(a: np.ndarray) -> int:
    return int(np.count_nonzero((a[..., 0] > 180) & (a[..., 1] < 60) & (a[..., 2] < 60)))


# --------------------------------------------------------------------------- the page
def test_page_is_self_contained(short_page):
    html = short_page.read_text(encoding="utf-8")
    urls = set(re.findall(r"https?://[^\s\"'<>)]+", html))
    assert urls <= {"http://www.w3.org/1999/xhtml"}     # no network resource
    assert "<script src" not in html and "fetch(" not in html.split("var commands")[1]
    assert short_page.stat().st_size < MAX_PAGE_BYTES


@needs_chromium
def test_page_draws_robot_ball_paths_and_moves(short_page, tmp_path):
    t0, t1 = 0.1, 1.9
    empty = screenshot(short_page, tmp_path / "empty.png", f"t={t0}&gui=0&hide={ALL_PARTS}")
    robot0 = screenshot(short_page, tmp_path / "r0.png", f"t={t0}&gui=0&hide=ball,paths")
    robot1 = screenshot(short_page, tmp_path / "r1.png", f"t={t1}&gui=0&hide=ball,paths")
    full1 = screenshot(short_page, tmp_path / "f1.png", f"t={t1}&gui=0")
    no_ball1 = screenshot(short_page, tmp_path / "nb1.png", f"t={t1}&gui=0&hide=ball")
    no_path1 = screenshot(short_page, tmp_path / "np1.png", f"t={t1}&gui=0&hide=ball,paths")
    # the robot is drawn: thousands of pixels differ from the empty scene
    assert changed(robot0, empty) > 5000
    assert changed(robot1, empty) > 5000
    # it moved between the two times (the arms and hands carry the ball up, left, down, back)
    assert changed(robot0, robot1) > 1000
    # the ball and the paths are drawn
    assert changed(full1, no_ball1) > 2000
    assert changed(no_ball1, no_path1) > 200
    # the wrists are at their (closing) moving limits at the end: red links
    assert red(robot1) > 50 and red(empty) == 0


@needs_chromium
def test_page_plays_on_load(short_page, tmp_path):
    """Without ``?t`` the animation runs: two virtual-time budgets give different poses."""
    early = screenshot(short_page, tmp_path / "a.png", "gui=0&hide=ball,paths", 300)
    late = screenshot(short_page, tmp_path / "b.png", "gui=0&hide=ball,paths", 1500)
    assert changed(early, late) > 200


def test_full_embedded_page_under_10mb(tmp_path):
    robot, traj = run_embedded(PlannerConfig())
    assert traj.t[-1] == pytest.approx(18.0)
    out = viz.write_html(robot, traj, tmp_path / "full.html")
    assert out.stat().st_size < MAX_PAGE_BYTES


# --------------------------------------------------------------------------- Talos (meshes)
@pytest.fixture(scope="module")
def talos_run() -> tuple[DualArm, Trajectory]:
    dirs = viz.default_package_dirs()
    if not dirs:
        pytest.skip("example-robot-data is not installed")
    urdf = Path(dirs[0]) / "example-robot-data/robots/talos_data/robots/talos_reduced.urdf"
    robot = DualArm(urdf, "gripper_left_base_link", "gripper_right_base_link",
                    package_dirs=dirs)
    q0 = 0.5 * (0.5 * (robot.q_min + robot.q_max)) + 0.5 * robot.neutral()
    traj = Planner(robot, robot.q_min, robot.q_max, PlannerConfig()).run(
        ball_catch(robot.hand_positions(q0), 0.05, 2.0), q0)
    return robot, traj


def stretched(traj: Trajectory, factor: float) -> Trajectory:
    """The same samples on a time axis ``factor`` times longer (page size as for a long run)."""
    return dataclasses.replace(traj, t=traj.t * factor)


def test_talos_meshes_18s_page_under_10mb(talos_run, tmp_path):
    robot, traj = talos_run
    model, geom = viz.visual_model(robot)
    suffixes = {Path(g.meshPath).suffix.lower() for g in geom.geometryObjects}
    assert ".stl" in suffixes
    out = viz.write_html(robot, stretched(traj, 9.0), tmp_path / "talos.html")
    assert out.stat().st_size < MAX_PAGE_BYTES


@needs_chromium
def test_talos_page_draws_meshes(talos_run, tmp_path):
    robot, traj = talos_run
    page = viz.write_html(robot, traj, tmp_path / "talos.html", fps=10)
    empty = screenshot(page, tmp_path / "e.png", f"t=0.5&gui=0&hide={ALL_PARTS}")
    shot = screenshot(page, tmp_path / "r.png", "t=0.5&gui=0&hide=ball,paths")
    assert changed(shot, empty) > 5000


def test_dae_robot_page_converts_meshes_to_fit(tmp_path):
    """Romeo's .dae meshes (8 MB of files) are converted so that an 18 s page stays small."""
    from mgddf_pin.model import presets as erd

    try:
        r = erd.resolve("romeo")
    except Exception as exc:  # example-robot-data missing or without romeo
        pytest.skip(f"romeo is not available ({exc})")
    robot = DualArm(r.urdf, r.left_frame, r.right_frame, posture=r.posture,
                    package_dirs=r.package_dirs)
    lo, hi = robot.q_min, robot.q_max
    q0 = np.clip([r.posture.get(n, 0.0) for n in robot.joint_names],
                 lo + 0.1 * (hi - lo), hi - 0.1 * (hi - lo))
    traj = Planner(robot, lo, hi, PlannerConfig()).run(
        ball_catch(robot.hand_positions(q0), 0.05, 0.5), q0)
    out = viz.write_html(robot, stretched(traj, 36.0), tmp_path / "romeo.html")
    assert out.stat().st_size < MAX_PAGE_BYTES


# --------------------------------------------------------------------------- pieces
def test_cluster_merges_close_vertices():
    verts = np.array([[0, 0, 0], [1e-4, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
    faces = np.array([[0, 1, 2], [0, 2, 3], [1, 2, 3]], np.uint32)
    v, f = viz._cluster(verts, faces, 0.01)
    assert len(v) == 3 and len(f) == 2    # the degenerate face is gone
    assert np.allclose(np.sort(v[:, 0]), [0.0, 0.0, 1.0], atol=1e-3)



def test_nearness_grows_toward_the_moving_limit(short_run):
    _robot, traj = short_run
    tr = dataclasses.replace(traj)
    n = len(traj.joint_names)
    span = traj.q_max - traj.q_min
    tr.q = np.zeros((3, n))
    tr.limit_lower = np.tile(-span / 2, (3, 1))
    tr.limit_upper = np.vstack([span / 2, np.full(n, 0.05 * span.min()), np.zeros(n)])
    s = viz.nearness(tr, 0.1)
    assert np.all(s[0] == 0)
    assert np.all((s[1] > 0) & (s[1] < 1))
    assert np.all(s[2] == 1)


def test_thinning_keeps_interpolation_within_tolerance():
    frames = np.arange(200, dtype=float)
    values = np.stack([np.sin(frames / 20), np.where(frames > 100, 1.0, 0.0)], axis=1)
    keep = viz._thin(frames, values, 1e-2)
    assert len(keep) < 60
    rebuilt = np.stack([np.interp(frames, frames[keep], values[keep, i]) for i in range(2)], 1)
    big = np.abs(rebuilt - values).max(axis=1) > 1e-2
    assert big.sum() <= 1   # only the step itself, between two kept keyframes


def test_frame_times_and_ball(short_run):
    _robot, traj = short_run
    times = viz.frame_times(traj, 25)
    assert times[0] == traj.t[0] and times[-1] == pytest.approx(traj.t[-1])
    assert np.allclose(np.diff(times), 0.04)
    centre, dia = viz.ball(traj.p_act[0])
    gap = np.linalg.norm(traj.p_act[0, 1] - traj.p_act[0, 0])
    assert np.allclose(centre, traj.p_act[0].mean(axis=0))
    assert dia == pytest.approx(gap - viz.BALL_MARGIN)


def test_robot_from_trajectory(short_run):
    robot, traj = short_run
    again = viz.robot_from_trajectory(traj)
    assert again.joint_names == robot.joint_names
    bad = dataclasses.replace(traj, meta={k: v for k, v in traj.meta.items() if k != "urdf"})
    with pytest.raises(RecordError, match="urdf"):
        viz.robot_from_trajectory(bad)
    other = dataclasses.replace(traj, joint_names=list(reversed(traj.joint_names)))
    with pytest.raises(RecordError, match="same URDF"):
        viz.robot_from_trajectory(other)


# --------------------------------------------------------------------------- command line
def test_replay_html_command(short_run, tmp_path, capsys):
    _robot, traj = short_run
    npz = traj.save(tmp_path / "run.npz")
    out = tmp_path / "cli.html"
    assert main(["replay", str(npz), "--html", str(out), "--fps", "10", "--speed", "2"]) == 0
    assert out.is_file() and "10 frames/s" in capsys.readouterr().out
    assert "viewer.animator.mixer.timeScale = 2.0;" in out.read_text(encoding="utf-8")


def test_replay_errors_are_one_line(tmp_path, capsys):
    assert main(["replay", str(tmp_path / "missing.npz")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("mgddf: error:") and "\n" not in err


def _meshcat_servers() -> set[int]:
    """Pids of meshcat zmq servers that are children of this process."""
    me, pids = os.getpid(), set()
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ")
            ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        if ppid == me and b"meshcat.servers.zmqserver" in cmd:
            pids.add(int(d.name))
    return pids


def test_live_viewer_plays_and_stops_its_server():
    robot, traj = run_embedded(PlannerConfig(), duration=0.2)
    before = _meshcat_servers()
    try:
        viz.play_live(robot, traj, speed=10.0)
    except viz.VizError as exc:  # no zmq server in this sandbox
        pytest.skip(f"the Meshcat server cannot start here ({exc})")
    assert _meshcat_servers() - before == set()


# --------------------------------------------------------------------------- the closest pair
@pytest.fixture(scope="module")
def crossing_run(tmp_path_factory) -> tuple[DualArm, Trajectory, Path]:
    """``robots/hands_cross.toml --collision`` (5.5 s) and its page."""
    from mgddf_pin.model.robot import ROBOTS_DIR

    out = tmp_path_factory.mktemp("cross") / "cross.npz"
    assert main(["run", str(ROBOTS_DIR / "hands_cross.toml"), "--collision",
                 "--out", str(out)]) == 0
    traj = Trajectory.load(out)
    robot = viz.robot_from_trajectory(traj)
    return robot, traj, viz.write_html(robot, traj, out.with_suffix(".html"))


def test_closest_pair_is_the_nearest_pair_and_its_witness_points(crossing_run):
    robot, traj, _ = crossing_run
    cm = viz.collision_model(robot, traj)
    assert cm is not None and len(cm.index) > 50
    idx = np.linspace(0, len(traj.t) - 1, 12).astype(int)
    d, P = viz.closest_pairs(cm, robot, traj, idx)
    for f, k in enumerate(idx):
        assert d[f] == pytest.approx(cm.distances(traj.q[k]).min(), abs=1e-9)
        assert np.linalg.norm(P[f, 1] - P[f, 0]) == pytest.approx(abs(d[f]), abs=1e-9)
    assert d.min() >= traj.meta["min_collision_distance_m"] - 1e-9  # the run's minimum


def test_segment_joins_the_two_points():
    rng = np.random.default_rng(1)
    for _ in range(20):
        pa, pb = rng.normal(size=3), rng.normal(size=3)
        T, length = viz._segment(pa, pb)
        assert length == pytest.approx(np.linalg.norm(pb - pa))
        ends = [T[:3, 3] + s * 0.5 * length * T[:3, 1] for s in (-1.0, 1.0)]
        np.testing.assert_allclose(ends, [pa, pb], atol=1e-12)
        np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)
    T, _ = viz._segment(np.zeros(3), np.array([0.0, -2.0, 0.0]))  # pointing down y
    np.testing.assert_allclose(T[:3, 1], [0.0, -1.0, 0.0], atol=1e-12)


def magenta(a: np.ndarray) -> int:
    return int(np.count_nonzero((a[..., 0] > 150) & (a[..., 1] < 80) & (a[..., 2] > 150)))


@needs_chromium
def test_page_shows_the_closest_pair(crossing_run, tmp_path):
    _, _, page = crossing_run
    others = "robot,ball,paths,limits,axes"
    shown = screenshot(page, tmp_path / "c.png", f"t=1.0&gui=0&hide={others}")
    hidden = screenshot(page, tmp_path / "h.png", f"t=1.0&gui=0&hide={others},closest")
    assert magenta(shown) > 20 and magenta(hidden) == 0
    with_robot = screenshot(page, tmp_path / "r.png", "t=1.0&gui=0&hide=ball,paths")
    assert magenta(with_robot) > 10  # drawn over the links
    # a waypoint task has no ball between the hands: hiding it changes nothing
    assert crossing_run[1].meta["path_kind"] == "waypoints"
    full = screenshot(page, tmp_path / "f.png", "t=1.0&gui=0")
    no_ball = screenshot(page, tmp_path / "nb.png", "t=1.0&gui=0&hide=ball")
    assert changed(full, no_ball) == 0 and changed(full, with_robot) > 100
