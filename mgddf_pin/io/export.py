"""Export a run record (``.npz``, :class:`~mgddf_pin.io.record.Trajectory`) to ROS 2 or CSV.

Formats (``fmt``; taken from the output path's suffix when not given):

========  ======================  ===========================================================
format    output path             what is written
========  ======================  ===========================================================
``csv``   ``NAME.csv``            one header line ``t,<joints>...,<joints>_vel...`` then one
                                  row per sample: t [s], positions [rad or m], velocities
                                  [rad/s or m/s]; numbers with 17 significant digits
``mcap``  ``NAME.mcap``           one MCAP file (rosbag2 MCAP storage, CDR messages, the bag
                                  metadata embedded); with ``fmt="mcap"`` and a path without
                                  the ``.mcap`` suffix: a ROS 2 bag folder in MCAP storage
``bag``   ``NAME`` (no suffix)    a ROS 2 bag folder in sqlite3 storage (``metadata.yaml`` and
                                  ``NAME.db3``)
========  ======================  ===========================================================

Topics of ``mcap`` and ``bag`` (ROS 2 Humble message definitions, rosbag2 metadata version 8):

- ``/joint_states`` (``sensor_msgs/msg/JointState``): one message per exported sample: joint
  names, positions [rad or m], velocities [rad/s or m/s], no efforts; ``header.frame_id`` "".
- ``/joint_trajectory`` (``trajectory_msgs/msg/JointTrajectory``): one message holding every
  exported sample as a point: positions, velocities, accelerations when the record has a
  ``qdd`` field (else empty), ``time_from_start = t_k - t_0``; header stamp = start time + t_0.
- ``/left_hand/desired``, ``/left_hand/actual``, ``/right_hand/desired``,
  ``/right_hand/actual`` (``geometry_msgs/msg/PointStamped``, ``frame_id`` "world"): the hands'
  desired and actual positions ``p_des``, ``p_act`` [m], one message per sample.
- ``/obstacles`` (``visualization_msgs/msg/MarkerArray``, ``frame_id`` "world"; only for a
  record with a scene, ``meta["obstacles"]``): one message per sample, one marker per obstacle
  (``ns`` "obstacles", ``id`` its index, ``text`` its name) at its pose at the sample's time
  (its motion replayed: :func:`~mgddf_pin.step.limits.obstacles.poses_at`): a box as
  ``CUBE`` (scale: full extents [m]), a sphere as ``SPHERE`` (scale: the diameter), a
  cylinder or capsule as ``CYLINDER`` (diameter, diameter, length; a capsule's length with
  its caps), a mesh as ``MESH_RESOURCE`` (``file://`` its path, scale its scale).

Times: the header stamp of the message of sample ``k`` is ``start_time + t_k``, in integer
nanoseconds (``round(t_k * 1e9)`` plus the start time, which is converted exactly from its
decimal text), and each message is written to the bag at that same time. Default start time
0 (stamps from 0 s, as in the record); give a Unix time to place the run on a wall clock.

Velocities: ``qd[k]`` is the command held over ``[t_k, t_k+1)`` (the planner's Euler step), so
it is the velocity of sample ``k``; the final sample ``t_K`` has velocity **0** (the run ends
there, nothing is commanded after it). The same holds for accelerations ``qdd`` when the record
has ``K`` rows of them (``K + 1`` rows are taken as they are).

Sub-sampling: ``rate`` R [Hz] keeps every ``s``-th sample, ``s = max(1, round(1 / (R dt)))``
with ``dt`` the record's mean sample period, and always the final sample; default every sample.

Joints: the record's arm joints (URDF names, left arm first). With ``all_joints`` every other
1-DOF joint of the URDF follows in model order: locked joints at their constant value
(``meta["posture"]`` or neutral, velocity 0), a mimic joint as ``multiplier * q + offset`` of
the joint it follows. Multi-DOF joints (a free-flyer root) are left out.

Output safety: the output is written under a temporary sibling folder ``.NAME.*.partial`` and
renamed into place when complete, so an error leaves nothing half-written. An existing output
is refused unless ``overwrite`` (``--force``); ``--force`` replaces a file by a file and a bag
folder (a folder holding ``metadata.yaml``) by a bag folder, never any other folder.

``mcap`` and ``bag`` need the optional package ``rosbags`` >= 0.11 (``pip install
'mgddf_pin[ros]'``); ``csv`` needs nothing beyond numpy.
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
import zipfile
import zlib
from dataclasses import dataclass, field
from decimal import ROUND_HALF_EVEN, Decimal, InvalidOperation
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..checks.outputs import check_output
from ..exceptions import ExportError, MGDDFError
from .record import Trajectory, robot_from_trajectory

if TYPE_CHECKING:
    from ..model.robot import DualArm

FORMATS = ("csv", "mcap", "bag")
ROS_EXTRA = "pip install 'mgddf_pin[ros]'"
BAG_VERSION = 8                      # rosbag2 metadata version written (8: ROS 2 Iron layout)
WORLD_FRAME = "world"
JOINT_STATES_TOPIC = "/joint_states"
TRAJECTORY_TOPIC = "/joint_trajectory"
OBSTACLES_TOPIC = "/obstacles"
# topic, record field, hand index (0 left, 1 right)
HAND_TOPICS = (("/left_hand/desired", "p_des", 0), ("/left_hand/actual", "p_act", 0),
               ("/right_hand/desired", "p_des", 1), ("/right_hand/actual", "p_act", 1))
_NS = 1_000_000_000
_MAX_STAMP_NS = (2**31 - 1) * _NS    # builtin_interfaces/Time.sec is an int32


@dataclass
class ExportSamples:
    """The samples to export.

    names: joint names (m,), the record's arm joints first. index: indices (S,) of the
    exported samples in the record. t: their record times (S,) [s]. stamp_ns: their stamps
    ``start_time + t`` (S,) [ns, int64]. q, qd: positions and velocities (S, m) [rad or m,
    rad/s or m/s]. qdd: accelerations (S, m) [rad/s^2] or None when the record has none.
    p_des, p_act: desired and actual hand positions (S, 2, 3) [m], left hand first.
    """

    names: list[str]
    index: np.ndarray
    t: np.ndarray
    stamp_ns: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray | None
    p_des: np.ndarray
    p_act: np.ndarray
    robot_name: str = ""
    obstacles: list = field(default_factory=list)  # meta["obstacles"] (describe() dicts)
    obstacle_positions: np.ndarray | None = None  # (S, O, 3) [m] at the samples' times

    @property
    def count(self) -> int:
        """Number of exported samples S."""
        return int(self.index.shape[0])


# --------------------------------------------------------------------------- inputs
def load_trajectory(path: str | Path) -> Trajectory:
    """Read a run record (``.npz`` of ``mgddf run --out``); a truncated or corrupt file raises
    :class:`.ExportError` (one line, naming the file and the fix)."""
    path = Path(path)
    try:
        return Trajectory.load(path)
    except MGDDFError:
        raise
    except (zipfile.BadZipFile, EOFError, zlib.error, OSError, ValueError, KeyError) as exc:
        raise ExportError(
            f"{str(path)!r} is not a readable mgddf trajectory file (truncated or corrupt: "
            f"{_first_line(exc)}); write it again with `mgddf run --out FILE.npz`") from exc


def resolve_format(path: str | Path, fmt: str | None = None) -> str:
    """The export format of ``path``: ``fmt`` when given (checked against the suffix), else from
    the suffix: ``.csv`` -> csv, ``.mcap`` -> mcap, no suffix -> bag (a ROS 2 bag folder)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if fmt is None:
        by_suffix = {".csv": "csv", ".mcap": "mcap", "": "bag"}
        if suffix in by_suffix:
            return by_suffix[suffix]
        ros1 = " (.bag is a ROS 1 bag, which is not written)" if suffix == ".bag" else ""
        raise ExportError(
            f"cannot tell the export format of {str(path)!r} from its suffix {suffix!r}{ros1}; "
            f"name it .csv, .mcap or a folder without suffix (ROS 2 bag), or give "
            f"--format csv|mcap|bag")
    name = str(fmt).lower()
    if name not in FORMATS:
        raise ExportError(f"unknown export format {fmt!r}; use one of {', '.join(FORMATS)}")
    clash = {"csv": (".mcap",), "mcap": (".csv",), "bag": (".csv", ".mcap")}[name]
    if suffix in clash:
        raise ExportError(f"format {name!r} does not fit the suffix of {str(path)!r}; change the "
                          f"suffix or the format")
    return name


def sample_indices(t: np.ndarray, rate: float | None = None) -> np.ndarray:
    """Indices of the samples kept at about ``rate`` [Hz] (every sample when None or when
    ``rate`` is at least the record's rate); the final sample is always kept."""
    count = int(np.shape(t)[0])
    if rate is None:
        return np.arange(count)
    if isinstance(rate, bool) or not isinstance(rate, int | float | np.floating) \
            or not math.isfinite(rate) or rate <= 0:
        raise ExportError(f"rate = {rate!r} must be a finite number of samples per second > 0")
    steps = count - 1
    span = float(t[-1] - t[0]) if steps > 0 else 0.0
    if steps <= 0 or not span > 0:
        return np.arange(count)
    every = steps / (float(rate) * span)  # samples per kept one; inf for a tiny rate
    step = max(1, int(round(every))) if every < steps else steps  # first and last only
    idx = np.arange(0, count, step)
    return idx if idx[-1] == steps else np.append(idx, steps)


def start_time_ns(start_time: float | int | str | Decimal) -> int:
    """A start time [s] as integer nanoseconds, converted exactly from its decimal text
    (``1700000000.123`` -> ``1700000000123000000``); it must be finite and >= 0."""
    try:
        d = start_time if isinstance(start_time, Decimal) else Decimal(str(start_time).strip())
    except (InvalidOperation, ValueError):
        d = None
    if d is None or isinstance(start_time, bool) or not d.is_finite() or d < 0:
        raise ExportError(f"start time {start_time!r} must be a finite number of seconds >= 0 "
                          f"(e.g. 0 or a Unix time)")
    if d >= Decimal(_MAX_STAMP_NS) / _NS:
        raise ExportError(f"start time {start_time} s is beyond what a ROS time stamp holds "
                          f"(< 2^31 s, year 2038); give a start time below {_MAX_STAMP_NS // _NS}")
    return int((d * _NS).to_integral_value(rounding=ROUND_HALF_EVEN))


def export_samples(traj: Trajectory, rate: float | None = None,
                   start_time: float | int | str | Decimal = 0.0, all_joints: bool = False,
                   robot: DualArm | None = None, base: str | Path | None = None
                   ) -> ExportSamples:
    """The samples of ``traj`` to export (see the module doc for the conventions).

    ``robot`` is needed only with ``all_joints`` (the locked joints' values); when None it is
    rebuilt from the record's meta (URDF, frames, posture), a relative URDF path being also
    tried under ``base``.
    """
    t, q, qd, p_des, p_act = _checked_arrays(traj)
    steps, n = qd.shape
    names = list(traj.joint_names)
    qd_full = np.vstack([qd, np.zeros((1, n))])
    qdd_full = _accelerations(traj, steps, n)
    if all_joints:
        extra = _other_joints(_robot_for(traj, robot, base), names)
        if extra:
            names = names + [e[0] for e in extra]
            q = np.hstack([q, np.column_stack(
                [q[:, i] * s + o if i is not None else np.full(steps + 1, o)
                 for _, i, s, o in extra])])
            qd_full = np.hstack([qd_full, np.column_stack(
                [qd_full[:, i] * s if i is not None else np.zeros(steps + 1)
                 for _, i, s, _o in extra])])
            if qdd_full is not None:
                qdd_full = np.hstack([qdd_full, np.column_stack(
                    [qdd_full[:, i] * s if i is not None else np.zeros(steps + 1)
                     for _, i, s, _o in extra])])
    for name in names:
        if any(c in name for c in ',"\n\r'):
            raise ExportError(f"joint name {name!r} holds a comma, quote or line break, which "
                              f"CSV headers and ROS names cannot carry; rename it in the URDF")
    idx = sample_indices(t, rate)
    t0 = start_time_ns(start_time)
    if np.abs(t).max(initial=0.0) * _NS >= _MAX_STAMP_NS:
        raise ExportError(f"the record's times reach {np.abs(t).max():.6g} s, beyond what a ROS "
                          f"time stamp holds; the record is malformed")
    stamp = t0 + np.rint(t[idx] * _NS).astype(np.int64)
    if stamp.min() < 0 or stamp.max() >= _MAX_STAMP_NS:
        raise ExportError(f"start time {start_time} s + the record's times give stamps outside "
                          f"[0, 2^31) s; give a start time that keeps them inside")
    meta = traj.meta if isinstance(traj.meta, dict) else {}
    obstacles = list(meta.get("obstacles") or [])
    positions = None
    if obstacles:
        from ..step.limits.obstacles import poses_at

        try:
            positions = poses_at(obstacles, t[idx])
        except (KeyError, TypeError, ValueError) as exc:
            raise ExportError(f"the record's obstacles cannot be read ({exc}); the record is "
                              f"malformed") from None
    return ExportSamples(
        obstacles=obstacles, obstacle_positions=positions,
        names=names, index=idx, t=t[idx], stamp_ns=stamp, q=np.ascontiguousarray(q[idx]),
        qd=np.ascontiguousarray(qd_full[idx]),
        qdd=None if qdd_full is None else np.ascontiguousarray(qdd_full[idx]),
        p_des=np.ascontiguousarray(p_des[idx]), p_act=np.ascontiguousarray(p_act[idx]),
        robot_name=str(traj.meta.get("robot", "")) if isinstance(traj.meta, dict) else "")


def _checked_arrays(traj: Trajectory) -> tuple[np.ndarray, ...]:
    try:
        t = np.asarray(traj.t, dtype=float)
        q = np.asarray(traj.q, dtype=float)
        qd = np.asarray(traj.qd, dtype=float)
        p_des = np.asarray(traj.p_des, dtype=float)
        p_act = np.asarray(traj.p_act, dtype=float)
        n = len(traj.joint_names)
    except (TypeError, ValueError, AttributeError) as exc:
        raise ExportError(f"the trajectory record is malformed ({_first_line(exc)}); write it "
                          f"again with `mgddf run --out FILE.npz`") from exc
    if t.ndim != 1 or t.shape[0] < 1:
        raise ExportError(f"the record's t has shape {t.shape}, expected (K+1,) with K >= 0; "
                          f"write it again with `mgddf run --out FILE.npz`")
    k1 = t.shape[0]
    for what, a, shape in (("q", q, (k1, n)), ("qd", qd, (k1 - 1, n)),
                           ("p_des", p_des, (k1, 2, 3)), ("p_act", p_act, (k1, 2, 3))):
        if a.shape != shape:
            raise ExportError(f"the record's {what} has shape {a.shape}, expected {shape} for "
                              f"{k1} samples of {n} joints; write it again with `mgddf run --out`")
    if not np.all(np.isfinite(t)):
        raise ExportError("the record's times t are not all finite; write it again with "
                          "`mgddf run --out FILE.npz`")
    return t, q, qd, p_des, p_act


def _accelerations(traj: Trajectory, steps: int, n: int) -> np.ndarray | None:
    qdd = getattr(traj, "qdd", None)
    if qdd is None:
        return None
    qdd = np.asarray(qdd, dtype=float)
    if qdd.shape == (steps, n):
        return np.vstack([qdd, np.zeros((1, n))])
    if qdd.shape == (steps + 1, n):
        return qdd
    raise ExportError(f"the record's qdd has shape {qdd.shape}, expected ({steps}, {n}) or "
                      f"({steps + 1}, {n}); write it again with `mgddf run --out`")


def _robot_for(traj: Trajectory, robot: DualArm | None, base: str | Path | None) -> DualArm:
    if robot is None:
        return robot_from_trajectory(traj, (), base)
    if list(robot.joint_names) != list(traj.joint_names):
        raise ExportError(f"the robot given has joints {robot.joint_names}, the trajectory "
                          f"{list(traj.joint_names)}; pass the robot the run was planned with")
    return robot


def _other_joints(robot: DualArm, arm_names: list[str]
                  ) -> list[tuple[str, int | None, float, float]]:
    """The URDF's other 1-DOF joints as (name, arm index or None, scale, offset): the value is
    ``scale * q[arm index] + offset``, or the constant ``offset`` when the index is None."""
    fm, ref = robot.full_model, robot.reference_configuration
    arm = {name: i for i, name in enumerate(arm_names)}

    def value(jm: Any) -> float | None:
        if jm.nv != 1:
            return None
        if jm.nq == 1:
            return float(ref[jm.idx_q])
        if jm.nq == 2:  # continuous joint stored as (cos, sin)
            return math.atan2(float(ref[jm.idx_q + 1]), float(ref[jm.idx_q]))
        return None

    out: list[tuple[str, int | None, float, float]] = []
    for j in range(1, fm.njoints):
        name, jm = str(fm.names[j]), fm.joints[j]
        if name in arm:
            continue
        if jm.shortname() == "JointModelMimic":
            mimic = jm.extract()
            scale, offset = float(mimic.scaling), float(mimic.offset)
            primary = next((k for k in range(1, fm.njoints) if k != j and fm.joints[k].nv > 0
                            and fm.joints[k].idx_q == jm.idx_q), None)
            if primary is None:
                continue
            pname = str(fm.names[primary])
            if pname in arm:
                out.append((name, arm[pname], scale, offset))
            elif (v := value(fm.joints[primary])) is not None:
                out.append((name, None, 0.0, scale * v + offset))
            continue
        if (v := value(jm)) is not None:
            out.append((name, None, 0.0, v))
    return out


# --------------------------------------------------------------------------- writers
def _write_csv(s: ExportSamples, path: Path, start_ns: int) -> None:
    t = s.t + start_ns / _NS if start_ns else s.t
    header = ",".join(["t", *s.names, *(f"{name}_vel" for name in s.names)])
    with path.open("w", encoding="utf-8", newline="\n") as f:
        np.savetxt(f, np.column_stack([t, s.q, s.qd]), fmt="%.17g", delimiter=",",
                   header=header, comments="")


def _rosbags(fmt: str) -> tuple[Any, Any, Any, Any]:
    """(Writer, StoragePlugin, WriterError, typestore) of rosbags, or a one-line ExportError."""
    try:
        from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
        from rosbags.typesys import Stores, get_typestore
    except ImportError as exc:
        raise ExportError(f"exporting to {fmt} needs the optional package rosbags >= 0.11 "
                          f"(missing or too old); install it with: {ROS_EXTRA}") from exc
    return Writer, StoragePlugin, WriterError, _typestore(get_typestore, Stores.ROS2_HUMBLE)


_TYPESTORES: dict[Any, Any] = {}


def _typestore(get_typestore: Any, store: Any) -> Any:
    if store not in _TYPESTORES:
        _TYPESTORES[store] = get_typestore(store)
    return _TYPESTORES[store]


def _write_ros(s: ExportSamples, bag: Path, storage: str, fmt: str) -> None:
    """Write the bag folder ``bag`` (it must not exist) in ``storage`` "mcap" or "sqlite3"."""
    Writer, StoragePlugin, WriterError, ts = _rosbags(fmt)
    T = ts.types
    Time, Duration = T["builtin_interfaces/msg/Time"], T["builtin_interfaces/msg/Duration"]
    Header = T["std_msgs/msg/Header"]
    JointState = T["sensor_msgs/msg/JointState"]
    JointTrajectory = T["trajectory_msgs/msg/JointTrajectory"]
    Point = T["trajectory_msgs/msg/JointTrajectoryPoint"]
    PointStamped, GPoint = T["geometry_msgs/msg/PointStamped"], T["geometry_msgs/msg/Point"]
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    empty = np.zeros(0)

    def stamp(ns: int) -> Any:
        sec, nsec = divmod(int(ns), _NS)
        return Time(sec=sec, nanosec=nsec)

    try:
        with Writer(bag, version=BAG_VERSION, storage_plugin=plugin) as w:
            w.set_custom_data("mgddf_pin.model.robot", s.robot_name)
            w.set_custom_data("mgddf_pin.final_velocity", "0")
            c_js = w.add_connection(JOINT_STATES_TOPIC, JointState.__msgtype__, typestore=ts)
            c_tr = w.add_connection(TRAJECTORY_TOPIC, JointTrajectory.__msgtype__, typestore=ts)
            c_hands = [(w.add_connection(topic, PointStamped.__msgtype__, typestore=ts),
                        getattr(s, field), hand) for topic, field, hand in HAND_TOPICS]
            ns0 = int(s.stamp_ns[0])
            points = []
            for k in range(s.count):
                sec, nsec = divmod(int(s.stamp_ns[k]) - ns0, _NS)
                points.append(Point(
                    positions=s.q[k], velocities=s.qd[k],
                    accelerations=empty if s.qdd is None else s.qdd[k], effort=empty,
                    time_from_start=Duration(sec=sec, nanosec=nsec)))
            msg = JointTrajectory(header=Header(stamp=stamp(ns0), frame_id=""),
                                  joint_names=list(s.names), points=points)
            w.write(c_tr, ns0, ts.serialize_cdr(msg, JointTrajectory.__msgtype__))
            for k in range(s.count):
                ns = int(s.stamp_ns[k])
                msg = JointState(header=Header(stamp=stamp(ns), frame_id=""),
                                 name=list(s.names), position=s.q[k], velocity=s.qd[k],
                                 effort=empty)
                w.write(c_js, ns, ts.serialize_cdr(msg, JointState.__msgtype__))
                for conn, p, hand in c_hands:
                    x, y, z = (float(v) for v in p[k, hand])
                    msg = PointStamped(header=Header(stamp=stamp(ns), frame_id=WORLD_FRAME),
                                       point=GPoint(x=x, y=y, z=z))
                    w.write(conn, ns, ts.serialize_cdr(msg, PointStamped.__msgtype__))
            if s.obstacles:
                _write_obstacles(w, ts, s, stamp)
    except WriterError as exc:
        raise ExportError(f"rosbags cannot write {str(bag)!r} ({_first_line(exc)}); choose "
                          f"another --out") from exc


def _write_obstacles(w: Any, ts: Any, s: ExportSamples, stamp: Any) -> None:
    """The ``/obstacles`` MarkerArray messages of ``s`` (module doc) into the writer ``w``."""
    T = ts.types
    Marker = T["visualization_msgs/msg/Marker"]
    MarkerArray = T["visualization_msgs/msg/MarkerArray"]
    Header, Pose = T["std_msgs/msg/Header"], T["geometry_msgs/msg/Pose"]
    GPoint, Quat = T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"]
    Vector3, Color = T["geometry_msgs/msg/Vector3"], T["std_msgs/msg/ColorRGBA"]
    Duration = T["builtin_interfaces/msg/Duration"]
    MeshFile = T["visualization_msgs/msg/MeshFile"]
    Image = T["sensor_msgs/msg/CompressedImage"]
    import pinocchio as pin

    fixed = []
    for d in s.obstacles:
        size = [float(v) for v in d["size"]]
        shape = d["shape"]
        if shape == "box":
            kind, scale = Marker.CUBE, size
        elif shape == "sphere":
            kind, scale = Marker.SPHERE, [2 * size[0]] * 3
        elif shape in ("cylinder", "capsule"):
            cap = 2 * size[0] if shape == "capsule" else 0.0
            kind, scale = Marker.CYLINDER, [2 * size[0], 2 * size[0], size[1] + cap]
        else:
            kind, scale = Marker.MESH_RESOURCE, size
        R = pin.rpy.rpyToMatrix(*(float(v) for v in d.get("rpy", [0.0, 0.0, 0.0])))
        x, y, z, w_ = pin.Quaternion(R).coeffs().tolist()
        fixed.append((kind, Vector3(x=scale[0], y=scale[1], z=scale[2]),
                      Quat(x=x, y=y, z=z, w=w_), d["name"],
                      f"file://{d['file']}" if d.get("file") else ""))
    conn = w.add_connection(OBSTACLES_TOPIC, MarkerArray.__msgtype__, typestore=ts)
    color = Color(r=0.6, g=0.5, b=0.4, a=0.6)
    zero = Duration(sec=0, nanosec=0)
    for k in range(s.count):
        ns = int(s.stamp_ns[k])
        head = Header(stamp=stamp(ns), frame_id=WORLD_FRAME)
        markers = []
        for o, (kind, scale, quat, name, mesh) in enumerate(fixed):
            px, py, pz = (float(v) for v in s.obstacle_positions[k, o])
            markers.append(Marker(
                header=head, ns="obstacles", id=o, type=kind, action=Marker.ADD,
                pose=Pose(position=GPoint(x=px, y=py, z=pz), orientation=quat), scale=scale,
                color=color, lifetime=zero, frame_locked=False, points=[], colors=[],
                texture_resource="", texture=Image(header=head, format="",
                                                   data=np.zeros(0, np.uint8)),
                uv_coordinates=[], text=name, mesh_resource=mesh,
                mesh_file=MeshFile(filename="", data=np.zeros(0, np.uint8)),
                mesh_use_embedded_materials=False))
        msg = MarkerArray(markers=markers)
        w.write(conn, ns, ts.serialize_cdr(msg, MarkerArray.__msgtype__))


# --------------------------------------------------------------------------- output files
def _is_bag_folder(path: Path) -> bool:
    return (path.is_dir() and not path.is_symlink() and (path / "metadata.yaml").is_file()
            and all(p.is_file() for p in path.iterdir()))


def _check_target(path: Path, folder: bool, overwrite: bool) -> None:
    if not (path.exists() or path.is_symlink()):
        return
    if not overwrite:
        raise ExportError(f"{str(path)!r} exists already; remove it, choose another --out, or "
                          f"give --force to replace it")
    if folder and not _is_bag_folder(path):
        raise ExportError(f"{str(path)!r} exists and is not a ROS 2 bag folder, so --force does "
                          f"not replace it; remove it yourself or choose another --out")
    if not folder and path.is_dir():
        raise ExportError(f"{str(path)!r} is a folder, so --force does not replace it by a file; "
                          f"remove it yourself or choose another --out")


def _stage(path: Path) -> Path:
    parent = path.parent
    if not parent.exists():
        raise ExportError(f"cannot write {str(path)!r}: folder {str(parent)!r} does not exist; "
                          f"create it or choose another --out")
    if not parent.is_dir():
        raise ExportError(f"cannot write {str(path)!r}: {str(parent)!r} is not a folder; "
                          f"choose another --out")
    try:
        return Path(tempfile.mkdtemp(prefix=f".{path.name[:40]}.", suffix=".partial",
                                     dir=parent))
    except OSError as exc:
        raise ExportError(f"cannot write in folder {str(parent)!r} ({_first_line(exc)}); choose "
                          f"a writable --out") from exc


def _commit(src: Path, dst: Path, stage: Path, overwrite: bool) -> None:
    """Move the finished ``src`` (in ``stage``) to ``dst``, replacing it when ``overwrite``."""
    if dst.exists() or dst.is_symlink():
        if not overwrite:
            raise ExportError(f"{str(dst)!r} appeared while exporting; remove it, choose "
                              f"another --out, or give --force")
        if src.is_dir():
            old = stage / ".replaced"
            os.rename(dst, old)
            try:
                os.rename(src, dst)
            except OSError:
                os.rename(old, dst)
                raise
            return
        os.replace(src, dst)
        return
    os.rename(src, dst)


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


# --------------------------------------------------------------------------- API
def export_record(traj: Trajectory | str | Path, path: str | Path, fmt: str | None,
                  rate: float | None, start_time: float | int | str | Decimal, all_joints: bool,
                  robot: DualArm | None, overwrite: bool) -> tuple[Path, str, ExportSamples]:
    """:func:`export_trajectory`, returning ``(path, format, the samples written)`` (what
    ``mgddf export`` prints)."""
    path = Path(path)
    fmt = resolve_format(path, fmt)
    single_file = fmt == "csv" or (fmt == "mcap" and path.suffix.lower() == ".mcap")
    if not (path.is_dir() and single_file):  # a folder in a file's place: _check_target's
        check_output(path, "--out", folder=not single_file)
    _check_target(path, not single_file, overwrite)
    if fmt != "csv":
        _rosbags(fmt)           # a missing extra fails before any work
    base = None
    if not isinstance(traj, Trajectory):
        base = Path(traj).parent
        traj = load_trajectory(traj)
    samples = export_samples(traj, rate, start_time, all_joints, robot, base)
    stage = _stage(path)
    try:
        if fmt == "csv":
            src = stage / path.name
            _write_csv(samples, src, start_time_ns(start_time))
        elif single_file:
            _write_ros(samples, stage / path.stem, "mcap", fmt)
            src = stage / path.stem / f"{path.stem}.mcap"
        else:
            src = stage / path.name
            _write_ros(samples, src, "mcap" if fmt == "mcap" else "sqlite3", fmt)
        _commit(src, path, stage, overwrite)
    except OSError as exc:
        raise ExportError(f"cannot write {str(path)!r} ({_first_line(exc)}); check the free "
                          f"space and the folder's permissions, or choose another --out") from exc
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    return path, fmt, samples


def export_trajectory(traj: Trajectory | str | Path, path: str | Path, fmt: str | None = None,
                      rate: float | None = None, start_time: float | int | str | Decimal = 0.0,
                      all_joints: bool = False, robot: DualArm | None = None, *,
                      overwrite: bool = False) -> Path:
    """Export a run record to ``path`` and return ``path``.

    traj: a :class:`.Trajectory` in memory or the path of its ``.npz`` file.
    path: output: ``NAME.csv``, ``NAME.mcap`` or a bag folder ``NAME`` (see the module doc).
    fmt: "csv", "mcap" or "bag"; None takes it from the suffix of ``path``.
    rate: sub-sample to about this many samples per second [Hz]; None keeps every sample.
    start_time: stamp of the record's t = 0 [s] (e.g. a Unix time); exact to 1 ns.
    all_joints: also export the URDF's locked joints (constant, velocity 0).
    robot: the :class:`~mgddf_pin.model.robot.DualArm` of the run (only used with ``all_joints``;
        rebuilt from the record's meta when None).
    overwrite: replace an existing output of the same kind instead of raising.

    Raises :class:`~mgddf_pin.exceptions.ExportError` (an ``MGDDFError``) on a bad record,
    format, output path or a missing ``rosbags`` (``pip install 'mgddf_pin[ros]'``).
    """
    return export_record(traj, path, fmt, rate, start_time, all_joints, robot, overwrite)[0]
