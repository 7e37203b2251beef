"""Tests of ``mgddf_pin.io.export`` / ``mgddf export``: a real 0.2 s run of the embedded humanoid
exported to a ROS 2 bag (sqlite3), an MCAP file, an MCAP-storage bag and CSV, read back with
rosbags' own reader and numpy; sub-sampling, locked joints, start time, accelerations, and the
one-line errors (exit 2, nothing half-written left behind)."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest

from mgddf_pin.commands.cli import main
from mgddf_pin.exceptions import ExportError, MGDDFError
from mgddf_pin.io import export
from mgddf_pin.io.record import Trajectory
from mgddf_pin.loops.planner import PlannerConfig, run_embedded

rosbag2 = pytest.importorskip("rosbags.rosbag2")
typesys = pytest.importorskip("rosbags.typesys")

DURATION = 0.2
HANDS = {"/left_hand/desired": ("p_des", 0), "/left_hand/actual": ("p_act", 0),
         "/right_hand/desired": ("p_des", 1), "/right_hand/actual": ("p_act", 1)}
TYPES = {"/joint_states": "sensor_msgs/msg/JointState",
         "/joint_trajectory": "trajectory_msgs/msg/JointTrajectory",
         **{topic: "geometry_msgs/msg/PointStamped" for topic in HANDS}}
LOCKED = ["torso_yaw", "head_yaw"]      # the embedded humanoid's joints off the arms


# the costly module fixtures, each built on one xdist worker (conftest.py)
ONE_WORKER_FIXTURES = ("run",)


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> tuple[object, Trajectory, Path]:
    """(robot, trajectory, its .npz) of a real short run."""
    robot, traj = run_embedded(PlannerConfig(), duration=DURATION)
    path = traj.save(tmp_path_factory.mktemp("run") / "t.npz")
    return robot, Trajectory.load(path), path


@pytest.fixture(scope="module")
def typestore():
    return typesys.get_typestore(typesys.Stores.ROS2_HUMBLE)


def read_bag(path: Path, typestore) -> dict[str, list[tuple[int, object]]]:
    """topic -> [(bag timestamp [ns], message)] in time order, with the topics' types checked."""
    out: dict[str, list[tuple[int, object]]] = {}
    with rosbag2.Reader(path) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == TYPES
        for conn, stamp, raw in reader.messages():
            out.setdefault(conn.topic, []).append(
                (stamp, typestore.deserialize_cdr(raw, conn.msgtype)))
    return out


def ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def no_leftovers(folder: Path) -> None:
    assert not [p for p in folder.iterdir() if p.name.endswith(".partial")]


def export_cli(*argv: str) -> int:
    try:
        return main(["export", *argv])
    except SystemExit as exc:   # argparse usage errors
        return int(exc.code)


# --------------------------------------------------------------------------- ROS 2 round trips
@pytest.mark.parametrize("out, extra", [("bag", []), ("t.mcap", []),
                                        ("mcap_bag", ["--format", "mcap"])])
def test_ros_export_reads_back_as_the_record(run, typestore, tmp_path, capsys, out, extra):
    _, traj, npz = run
    path = tmp_path / out
    assert export_cli(str(npz), "--out", str(path), *extra) == 0
    assert path.name in capsys.readouterr().out
    assert path.is_file() == (out == "t.mcap")
    if path.is_dir():
        storage = ".db3" if out == "bag" else ".mcap"
        assert {p.name for p in path.iterdir()} == {"metadata.yaml", f"{out}{storage}"}
    no_leftovers(tmp_path)
    bag = read_bag(path, typestore)
    K = traj.steps
    t_ns = np.rint(traj.t * 1e9).astype(np.int64)

    states = bag["/joint_states"]
    assert len(states) == K + 1
    stamps = np.array([ns(m.header.stamp) for _, m in states])
    assert np.array_equal(stamps, t_ns) and np.array_equal([s for s, _ in states], t_ns)
    assert np.abs(stamps * 1e-9 - traj.t).max() <= 1e-9
    for _, m in states:
        assert list(m.name) == traj.joint_names
        assert len(m.effort) == 0
    q = np.array([m.position for _, m in states])
    qd = np.array([m.velocity for _, m in states])
    assert np.abs(q - traj.q).max() <= 1e-12
    assert np.abs(qd[:-1] - traj.qd).max() <= 1e-12
    assert not qd[-1].any()                   # the final sample's velocity is 0

    (stamp, jt), = bag["/joint_trajectory"]
    assert stamp == t_ns[0] and ns(jt.header.stamp) == t_ns[0]
    assert list(jt.joint_names) == traj.joint_names and len(jt.points) == K + 1
    assert np.array_equal([ns(p.time_from_start) for p in jt.points], t_ns - t_ns[0])
    assert np.abs(np.array([p.positions for p in jt.points]) - traj.q).max() <= 1e-12
    assert np.abs(np.array([p.velocities for p in jt.points])[:-1] - traj.qd).max() <= 1e-12
    assert all(len(p.accelerations) == 0 for p in jt.points)   # the record has no qdd

    for topic, (field, hand) in HANDS.items():
        msgs = bag[topic]
        assert len(msgs) == K + 1
        assert {m.header.frame_id for _, m in msgs} == {"world"}
        assert np.array_equal([ns(m.header.stamp) for _, m in msgs], t_ns)
        p = np.array([[m.point.x, m.point.y, m.point.z] for _, m in msgs])
        assert np.abs(p - getattr(traj, field)[:, hand]).max() <= 1e-12


def test_csv_reads_back_as_the_record(run, tmp_path):
    _, traj, npz = run
    path = tmp_path / "t.csv"
    assert export_cli(str(npz), "--out", str(path)) == 0
    header = path.read_text().splitlines()[0].split(",")
    assert header == ["t", *traj.joint_names, *(f"{n}_vel" for n in traj.joint_names)]
    data = np.loadtxt(path, delimiter=",", skiprows=1)
    n = len(traj.joint_names)
    assert data.shape == (traj.steps + 1, 1 + 2 * n)
    assert np.array_equal(data[:, 0], traj.t)
    assert np.abs(data[:, 1:1 + n] - traj.q).max() <= 1e-12
    assert np.abs(data[:-1, 1 + n:] - traj.qd).max() <= 1e-12
    assert not data[-1, 1 + n:].any()
    no_leftovers(tmp_path)


@pytest.mark.parametrize("rate", [50.0, 30.0])
def test_rate_sub_samples_and_keeps_the_final_sample(run, typestore, tmp_path, rate):
    _, traj, npz = run
    K, dt = traj.steps, float(traj.t[1] - traj.t[0])
    step = round(1 / (rate * dt))
    expect = list(range(0, K + 1, step))
    expect += [] if expect[-1] == K else [K]
    assert export_cli(str(npz), "--out", str(tmp_path / "b"), "--rate", str(rate)) == 0
    assert export_cli(str(npz), "--out", str(tmp_path / "s.csv"), "--rate", str(rate)) == 0
    bag = read_bag(tmp_path / "b", typestore)
    assert len(bag["/joint_states"]) == len(expect) < K + 1
    assert all(len(bag[topic]) == len(expect) for topic in HANDS)
    (_, jt), = bag["/joint_trajectory"]
    assert len(jt.points) == len(expect)
    stamps = [ns(m.header.stamp) for _, m in bag["/joint_states"]]
    assert stamps == np.rint(traj.t[expect] * 1e9).astype(np.int64).tolist()
    q = np.array([m.position for _, m in bag["/joint_states"]])
    assert np.abs(q - traj.q[expect]).max() <= 1e-12
    data = np.loadtxt(tmp_path / "s.csv", delimiter=",", skiprows=1)
    assert np.array_equal(data[:, 0], traj.t[expect])


def test_all_joints_adds_the_locked_joints(run, typestore, tmp_path):
    robot, traj, npz = run
    names = traj.joint_names + LOCKED
    fm, ref = robot.full_model, robot.reference_configuration
    locked_q = [ref[fm.joints[fm.getJointId(name)].idx_q] for name in LOCKED]
    assert export_cli(str(npz), "--out", str(tmp_path / "all.csv"), "--all-joints") == 0
    assert export_cli(str(npz), "--out", str(tmp_path / "all.mcap"), "--all-joints") == 0
    with (tmp_path / "all.csv").open() as f:
        assert f.readline().strip().split(",") == ["t", *names, *(f"{n}_vel" for n in names)]
    data = np.loadtxt(tmp_path / "all.csv", delimiter=",", skiprows=1)
    n, m = len(traj.joint_names), len(names)
    assert np.abs(data[:, 1:1 + n] - traj.q).max() <= 1e-12
    assert np.array_equal(data[:, 1 + n:1 + m], np.tile(locked_q, (traj.steps + 1, 1)))
    assert not data[:, 1 + m + n:].any()               # locked joints: velocity 0
    bag = read_bag(tmp_path / "all.mcap", typestore)
    for _, msg in bag["/joint_states"]:
        assert list(msg.name) == names
        assert np.array_equal(msg.position[n:], locked_q) and not msg.velocity[n:].any()
    (_, jt), = bag["/joint_trajectory"]
    assert list(jt.joint_names) == names


def test_api_in_memory_with_start_time_and_accelerations(run, typestore, tmp_path):
    """The call `mgddf run --export` makes: a Trajectory in memory and its robot."""
    robot, traj, _ = run
    K, n = traj.qd.shape
    rich = dataclasses.replace(traj)
    rich.qdd = np.arange(K * n, dtype=float).reshape(K, n) * 1e-3     # a future optional field
    start = "1700000000.123456789"
    out = export.export_trajectory(rich, tmp_path / "a.mcap", robot=robot, start_time=start)
    assert out == tmp_path / "a.mcap" and out.is_file()
    bag = read_bag(out, typestore)
    t_ns = 1_700_000_000_123_456_789 + np.rint(traj.t * 1e9).astype(np.int64)
    assert [s for s, _ in bag["/joint_states"]] == t_ns.tolist()
    assert [ns(m.header.stamp) for _, m in bag["/left_hand/actual"]] == t_ns.tolist()
    (stamp, jt), = bag["/joint_trajectory"]
    assert stamp == t_ns[0] and ns(jt.header.stamp) == t_ns[0]
    assert [ns(p.time_from_start) for p in jt.points] == (t_ns - t_ns[0]).tolist()
    acc = np.array([p.accelerations for p in jt.points])
    assert np.array_equal(acc[:-1], rich.qdd) and not acc[-1].any()
    # a qdd of the wrong shape is a named error, and nothing is written
    rich.qdd = np.zeros((3, n))
    with pytest.raises(ExportError, match="qdd"):
        export.export_trajectory(rich, tmp_path / "bad.csv")
    assert not (tmp_path / "bad.csv").exists()
    no_leftovers(tmp_path)


def test_format_from_the_suffix():
    assert export.resolve_format("x.csv") == "csv"
    assert export.resolve_format("x.MCAP") == "mcap"
    assert export.resolve_format("some/folder") == "bag"
    assert export.resolve_format("x.mcap", "mcap") == "mcap"
    for path, fmt in (("x.txt", None), ("x.bag", None), ("x.csv", "mcap"), ("x", "zip")):
        with pytest.raises(ExportError):
            export.resolve_format(path, fmt)


# --------------------------------------------------------------------------- errors
def one_line_exit_2(capsys, argv: list[str], word: str) -> str:
    code = export_cli(*argv)
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1, err
    assert word in err and "Traceback" not in err
    return err


def test_truncated_npz(run, tmp_path, capsys):
    _, _, npz = run
    half = tmp_path / "half.npz"
    data = npz.read_bytes()
    half.write_bytes(data[:len(data) // 2])
    for out in ("h.csv", "h.mcap", "h_bag"):
        one_line_exit_2(capsys, [str(half), "--out", str(tmp_path / out)], "half.npz")
        assert not (tmp_path / out).exists()
    empty = tmp_path / "empty.npz"
    empty.write_bytes(b"")
    one_line_exit_2(capsys, [str(empty), "--out", str(tmp_path / "e.csv")], "empty.npz")
    no_leftovers(tmp_path)


def test_unknown_format(run, tmp_path, capsys):
    _, _, npz = run
    one_line_exit_2(capsys, [str(npz), "--out", str(tmp_path / "x.txt")], "--format")
    one_line_exit_2(capsys, [str(npz), "--out", str(tmp_path / "x.bag")], "ROS 1")
    one_line_exit_2(capsys, [str(npz), "--out", str(tmp_path / "x"), "--format", "zip"],
                    "invalid choice")
    one_line_exit_2(capsys, [str(npz), "--out", str(tmp_path / "x.csv"), "--format", "bag"],
                    "suffix")
    assert list(tmp_path.iterdir()) == []


def test_unwritable_path(run, tmp_path, capsys):
    _, _, npz = run
    plain = tmp_path / "plain_file"
    plain.write_text("not a folder")
    for out in ("x.csv", "x.mcap", "bag", "sub/x.csv"):
        one_line_exit_2(capsys, [str(npz), "--out", str(plain / out)], "plain_file")
    one_line_exit_2(capsys, [str(npz), "--out", str(tmp_path / "missing" / "x.csv")],
                    "does not exist")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plain_file"]
    assert plain.read_text() == "not a folder"


def test_existing_output_is_refused_unless_force(run, typestore, tmp_path, capsys):
    _, traj, npz = run
    csv, bag, other = tmp_path / "t.csv", tmp_path / "bag", tmp_path / "notes"
    csv.write_text("keep me")
    one_line_exit_2(capsys, [str(npz), "--out", str(csv)], "--force")
    assert csv.read_text() == "keep me"
    assert export_cli(str(npz), "--out", str(csv), "--force") == 0
    assert np.loadtxt(csv, delimiter=",", skiprows=1).shape[0] == traj.steps + 1

    assert export_cli(str(npz), "--out", str(bag), "--rate", "50") == 0
    one_line_exit_2(capsys, [str(npz), "--out", str(bag)], "exists")
    assert len(read_bag(bag, typestore)["/joint_states"]) == 11        # unchanged
    assert export_cli(str(npz), "--out", str(bag), "--force") == 0
    assert len(read_bag(bag, typestore)["/joint_states"]) == traj.steps + 1

    other.mkdir()
    (other / "a.txt").write_text("mine")
    one_line_exit_2(capsys, [str(npz), "--out", str(other), "--force"], "not a ROS 2 bag")
    one_line_exit_2(capsys, [str(npz), "--out", str(other), "--format", "csv", "--force"],
                    "is a folder")
    assert [p.name for p in other.iterdir()] == ["a.txt"]
    no_leftovers(tmp_path)


def test_bad_rate_and_start_time(run, tmp_path, capsys):
    _, traj, npz = run
    for argv in (["--rate", "0"], ["--rate", "nan"], ["--start-time", "-1"],
                 ["--start-time", "soon"]):
        word = argv[0]
        one_line_exit_2(capsys, [str(npz), "--out", str(tmp_path / "x.csv"), *argv], word)
    with pytest.raises(ExportError, match="start time"):
        export.export_trajectory(traj, tmp_path / "x.csv", start_time=float("inf"))
    assert list(tmp_path.iterdir()) == []


def test_without_rosbags_ros_formats_name_the_extra(run, tmp_path, capsys, monkeypatch):
    _, traj, npz = run
    for name in [m for m in sys.modules if m == "rosbags" or m.startswith("rosbags.")]:
        monkeypatch.setitem(sys.modules, name, None)    # `import rosbags...` now fails
    monkeypatch.setitem(sys.modules, "rosbags", None)
    for out in ("x.mcap", "x_bag"):
        err = one_line_exit_2(capsys, [str(npz), "--out", str(tmp_path / out)], "rosbags")
        assert "pip install 'mgddf_pin[ros]'" in err
    with pytest.raises(MGDDFError, match=r"mgddf_pin\[ros\]"):
        export.export_trajectory(traj, tmp_path / "y.mcap")
    assert list(tmp_path.iterdir()) == []
    assert export_cli(str(npz), "--out", str(tmp_path / "x.csv")) == 0     # csv needs no extra


def test_run_export_writes_what_export_writes(tmp_path):
    """``mgddf run --export PATH`` is ``mgddf export`` of the run (and replaces, as --out)."""
    out = tmp_path / "run.csv"
    for _ in range(2):
        assert main(["run", "--duration", "0.05", "--export", str(out)]) == 0
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    assert data.shape == (51, 1 + 2 * 14)
