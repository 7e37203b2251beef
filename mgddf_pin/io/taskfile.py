"""Task files: a robot, its start posture, a gesture, a hand trajectory and planner parameters
in one TOML file, run with ``mgddf run TASK.toml``.

Format (every table and key is optional except the robot's source and frames)::

    [robot]
    urdf = "humanoid_upper_body.urdf"   # path relative to this file, or ...
    # name = "talos"                    # ... an example-robot-data robot (preset or URDF stem)
    left_frame = "L_hand"               # hand frames (presets have their own)
    right_frame = "R_hand"
    package_dirs = ["meshes"]           # for package:// meshes, relative to this file
    root_joint = "fixed"                # or "free_flyer" (locked either way)
    start = "auto"                      # arm start posture: "auto" (searched) or "neutral"
    torso = "off"                       # shared torso / waist joints the step controls too:
                                        # "off" (default: locked), "auto" (every actuated joint
                                        # on both hands' paths) or ["torso_1_joint", ...]

    [robot.posture]                     # rad (m for prismatic joints)
    torso_joint = 0.0                   # locked joints: their value; arm joints: start value
    [robot.posture_deg]                 # the same in degrees (revolute/continuous joints)
    L_elbow = 56.9

    [gesture]                           # goal band per arm joint: degrees (m if prismatic)
    L_elbow = { lower = 0.0, upper = 90.0 }
    L_wrist_pitch = { goal = 60.0 }     # a zero-width band; a joint left out keeps its limits
    torso_lower = -5.0                  # the torso joints' goal band: one number for all of
    torso_upper = [10.0, 20.0]          # them or one per torso joint (default: URDF range);
                                        # a torso joint named on its own line takes that;
                                        # without torso joints (torso = "off") they are unused

    [trajectory]
    kind = "ball_catch"                 # up, left, down, back: each leg `amplitude` m
    amplitude = 0.06                    # [m]
    duration = 18.0                     # [s]
    # kind = "waypoints"
    # times = [1.0, 2.0]                # [s] after the start, strictly increasing, > 0
    # left = [[0, 0, 0.05], [0, 0, 0]]  # [m] per waypoint, left hand
    # right = [[0, 0, 0.05], [0, 0, 0]] # right hand
    # relative = true                   # offsets from the hands' start positions (default)
    #                                   # false: absolute world positions
    # duration = 3.0                    # optional planning horizon >= last time (hold after)
    # left_rpy_deg = [[0, 0, 30], [0, 0, 0]]   # optional hand orientations per waypoint:
    # right_quat = [[1, 0, 0, 0], [1, 0, 0, 0]] # roll-pitch-yaw [deg] or quaternion [w,x,y,z]

    [planner]                           # method, scheme, rho, N, kappa, nu, dt, gain, solver,
    method = "mgddf"                    # rmp_lambda, relax_weight, torso_weight (PlannerConfig)

    [limits]
    acceleration = 10.0                 # [rad/s^2] every arm joint; or a table per joint:
    # [limits.acceleration]             # L_elbow = 5.0 (joints left out: no limit)

    [task]                              # tasks beside the hands' positions (PlannerConfig)
    orientation = "soft"                # the hands' orientations: "off" | "soft" | "hard"
    orientation_weight = 1.0            # cost weight when soft
    relative = "off"                    # left hand's pose in the right hand's frame, held
    relative_weight = 1.0               # cost weight when soft

    [collision]                         # self-collision avoidance (mgddf_pin.step.limits.collision)
    enabled = true                      # default false
    security_distance = 0.01            # d_s [m]
    influence_distance = 0.05           # d_i [m]
    gain = 1.0                          # xi [m/s]; xi dt <= (d_i - d_s) / 2
    ignore = [["L_wrist_roll_link", "torso"]]   # link (or geometry) pairs left out

    [[obstacle]]                        # the scene (mgddf_pin.step.limits.obstacles), any number
    name = "table"
    shape = "box"                       # box | sphere | capsule | cylinder | mesh
    size = [0.8, 1.2, 0.04]             # box: full extents; sphere: [radius]; capsule,
                                        # cylinder: [radius, length]; mesh: [scale] [m]
    position = [0.45, 0.0, -0.25]       # [m], in the robot's root frame
    rpy = [0.0, 0.0, 0.0]               # [rad], optional
    velocity = [0.0, 0.0, 0.0]          # [m/s], optional; or times = [...] [s] with
                                        # positions = [[x, y, z], ...] [m]
    # file = "shelf.stl"                # mesh: STL/OBJ/DAE, relative to this file

    [scene]
    file = "room.urdf"                  # static geometry, URDF or MJCF (mgddf_pin.io.scene)
    avoid = true                        # the obstacle rows (false: the scene for the figures)

Orientation waypoints (``waypoints`` only; per hand ``<hand>_rpy_deg`` or ``<hand>_quat``, one
entry per time): roll, pitch, yaw [deg] about the fixed x, y, z axes (``R = Rz Ry Rx``) or a
quaternion ``[w, x, y, z]``. With ``relative = true`` each is a rotation of the hand's start
orientation about the world axes (``R_k = R_given R_start``; ``[0, 0, 0]`` keeps the start),
with ``false`` the hand's world orientation. The targets are slerped between the waypoint
times with the positions' minimum-jerk timing (:class:`~.OrientationPath`);
a hand without them holds its start orientation, the target whenever none is given.
The hand path of ``waypoints`` starts at the hands' start positions at t = 0 and moves through
the waypoints with minimum-jerk segments.

Start posture (``start``): arm joints given in the posture keep their values. ``"neutral"``:
every other arm joint starts at its neutral value clipped into the middle 80% of its range
(:meth:`.DualArm.start_posture`). ``"auto"``: the others are searched so that the hands are in
front of the chest (at the first waypoint of an absolute ``waypoints`` path), away from
singularity and inside the limits and the gesture band at t = 0
(:func:`mgddf_pin.model.start_posture.auto_start`). Without ``start`` the mode is ``"auto"`` when
no arm
joint has a start value (and no preset gives one) and ``"neutral"`` otherwise, so a hand-made
start posture (the shipped ball catch, the presets) is used as it is. Before the run a reach
check (:mod:`mgddf_pin.model.reach`) warns, in one line, when part of the path is out of reach.
Unknown keys, non-numbers, NaN and inf are :class:`.TaskError`; bad joints, frames and bands
raise the errors of :mod:`mgddf_pin.model.robot` and :mod:`mgddf_pin.maths.bounds`.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from ..exceptions import JointError, ParameterError, RobotModelError, TaskError
from ..maths.bounds import BoundParams, validate_goal_band, validate_safe_margin
from ..maths.hand_paths import HandPath, ball_catch
from ..model import presets as erd
from ..model.reach import preflight
from ..model.robot import ROBOTS_DIR, DualArm, _close
from ..model.start_posture import auto_start_posture, check_start_mode, given_mask
from ..step.config import TASK_MODES, PlannerConfig
from ..step.tasks.orientation import (
    OrientationPath,
    hand_rotations,
    rotation_from_quat,
    rotation_from_rpy_deg,
)

DEFAULT_TASK = ROBOTS_DIR / "ball_catch.toml"

TOP_KEYS = ("description", "robot", "gesture", "trajectory", "planner", "limits", "task",
            "collision", "obstacle", "scene")
OBSTACLE_KEYS = ("name", "shape", "size", "position", "rpy", "velocity", "times", "positions",
                 "file")
SCENE_KEYS = ("file", "avoid")
COLLISION_KEYS = ("enabled", "security_distance", "influence_distance", "gain", "ignore")
TASK_KEYS = ("orientation", "orientation_weight", "relative", "relative_weight")
ORIENTATION_KEYS = ("left_rpy_deg", "right_rpy_deg", "left_quat", "right_quat")
LIMITS_KEYS = ("acceleration",)
ROBOT_KEYS = ("urdf", "name", "left_frame", "right_frame", "package_dirs", "root_joint",
              "posture", "posture_deg", "start", "torso")
TORSO_BAND_KEYS = ("torso_lower", "torso_upper")  # [gesture]: the torso joints' goal band
TRAJECTORY_KEYS = ("kind", "amplitude", "duration", "times", "left", "right", "relative",
                   *ORIENTATION_KEYS)
PLANNER_KEYS = ("method", "scheme", "rho", "N", "kappa", "nu", "dt", "gain", "solver",
                "rmp_lambda", "relax_weight", "torso_weight")
PLANNER_STRINGS = ("method", "scheme", "solver")
BAND_KEYS = ("lower", "upper", "goal")
ROOT_JOINTS = ("fixed", "free_flyer")
KINDS = ("ball_catch", "waypoints")


@dataclass
class RobotSpec:
    """Where the robot comes from and how it is set up (see the module doc)."""

    urdf: Path | None = None
    name: str | None = None
    left_frame: str | None = None
    right_frame: str | None = None
    posture: dict[str, float] = field(default_factory=dict)  # rad / m
    posture_deg: dict[str, float] = field(default_factory=dict)
    package_dirs: list[Path] = field(default_factory=list)
    root_joint: str = "fixed"
    start: str | None = None  # "auto" | "neutral"; None: auto unless arm start values given
    torso: str | list[str] = "off"  # "off" | "auto" | torso joint names (DualArm's torso)


@dataclass
class TrajectorySpec:
    """The hand trajectory: ``ball_catch`` (amplitude, duration) or ``waypoints``."""

    kind: str = "ball_catch"
    amplitude: float = 0.06
    duration: float | None = 18.0
    times: list[float] = field(default_factory=list)
    left: list[list[float]] = field(default_factory=list)
    right: list[list[float]] = field(default_factory=list)
    relative: bool = True
    # per hand: (K, 3, 3) rotations at the waypoints (as given: relative or absolute), or None
    rotations: dict[str, np.ndarray] = field(default_factory=dict)


@dataclass
class TaskSetup:
    """A task made ready to run: what :meth:`Task.setup` returns.

    robot; q0 (n,) start posture [rad]; goal_lower, goal_upper (n,) goal band [rad]; path: the
    hands' desired path; duration: task time T_d [s]; config: the planner parameters;
    start_mode: ``"auto"`` or ``"neutral"``; orientation: the hands' target orientations
    (None: the start orientations held).
    """

    robot: DualArm
    q0: np.ndarray
    goal_lower: np.ndarray
    goal_upper: np.ndarray
    path: HandPath
    duration: float
    config: PlannerConfig
    start_mode: str
    orientation: OrientationPath | None = None
    obstacles: list = field(default_factory=list)


@dataclass
class Task:
    """A parsed task file. ``gesture``: joint -> (lower, upper) in degrees (m if prismatic),
    and ``torso_lower`` / ``torso_upper`` -> their values (one, or one per torso joint)."""

    robot: RobotSpec
    gesture: dict[str, tuple[float, ...]] = field(default_factory=dict)
    trajectory: TrajectorySpec = field(default_factory=TrajectorySpec)
    planner: dict[str, Any] = field(default_factory=dict)
    source: str = "<task>"
    description: str = ""
    obstacles: list = field(default_factory=list)  # Obstacle objects ([[obstacle]], [scene])

    # ------------------------------------------------------------------ building
    def build_robot(self) -> DualArm:
        """The :class:`.DualArm` of the task (example-robot-data presets resolved)."""
        r = self.robot
        posture: dict[str, float] = {}
        left, right, dirs = r.left_frame, r.right_frame, list(r.package_dirs)
        if r.urdf is not None:
            urdf = r.urdf
        elif r.name is not None:
            res = erd.resolve(r.name)
            urdf, posture = res.urdf, dict(res.posture)
            left = left or res.left_frame
            right = right or res.right_frame
            dirs = dirs + list(res.package_dirs)
        else:
            raise TaskError(f"{self.source}: [robot] needs `urdf` (a path) or `name` (an "
                            f"example-robot-data robot: {', '.join(erd.PRESETS)}, ...)")
        if not Path(urdf).is_file():  # the file first, before what is missing beside it
            why = "is a folder" if Path(urdf).is_dir() else "does not exist"
            raise RobotModelError(f"URDF file {str(urdf)!r} {why}; check the path")
        for side, frame in (("left_frame", left), ("right_frame", right)):
            if not frame:
                raise TaskError(f"{self.source}: [robot] has no `{side}`; name the hand frame "
                                f"(--{side.replace('_', '-')} NAME on the command line)")
        posture.update(r.posture)
        posture.update({k: float(np.radians(v)) for k, v in r.posture_deg.items()})
        root = pin.JointModelFreeFlyer() if r.root_joint == "free_flyer" else None
        robot = DualArm(urdf, left, right, posture=posture, package_dirs=dirs, root_joint=root,
                        torso=r.torso)
        fm = robot.full_model
        for name in r.posture_deg:
            if fm.joints[fm.getJointId(name)].shortname().startswith("JointModelP"):
                raise TaskError(f"{self.source}: prismatic joint {name!r} is in "
                                f"[robot.posture_deg]; give its value in metres in "
                                f"[robot.posture]")
        return robot

    def goal_band(self, robot: DualArm) -> tuple[np.ndarray, np.ndarray]:
        """Goal band (n,) [rad or m]: the gesture's joints, URDF limits for the others; the
        torso joints take ``torso_lower`` / ``torso_upper`` (default: their URDF range)."""
        gl, gu = robot.q_min.copy(), robot.q_max.copy()
        prismatic = _prismatic(robot)
        all_names = list(robot.full_model.names)
        bands = {k: v for k, v in self.gesture.items() if k not in TORSO_BAND_KEYS}
        for key, out in (("torso_lower", gl), ("torso_upper", gu)):
            if key not in self.gesture:
                continue
            values = np.asarray(self.gesture[key], float)
            if robot.n_torso == 0:  # the torso locked (--torso off): no band to set
                continue
            if values.size not in (1, robot.n_torso):
                raise TaskError(f"{self.source}: gesture.{key} has {values.size} values; give "
                                f"one, or one per torso joint ({', '.join(robot.torso_names)})")
            tp = prismatic[robot.torso_idx]
            out[robot.torso_idx] = np.where(tp, values, np.radians(values))
        for name, (lo, hi) in bands.items():
            if name not in robot.joint_names:
                torso = "" if robot.n_torso else (
                    "; a torso joint: set [robot] torso = \"auto\" (--torso auto)")
                where = ("is not a controlled joint (it is locked); give bands for: "
                         + ", ".join(robot.joint_names) + torso) if name in all_names else \
                    f"is not a joint of the robot; {_close(name, robot.joint_names, 'arm joints')}"
                raise JointError(f"{self.source}: gesture joint {name!r} {where}")
            i = robot.joint_names.index(name)
            gl[i], gu[i] = (lo, hi) if prismatic[i] else (np.radians(lo), np.radians(hi))
        return gl, gu

    def hand_path(self, robot: DualArm, q0: np.ndarray) -> HandPath:
        """The desired hand path from the start posture ``q0``."""
        tr = self.trajectory
        start = robot.hand_positions(q0)
        if tr.kind == "ball_catch":
            if tr.duration is None:
                raise TaskError(f"{self.source}: [trajectory] ball_catch needs a `duration` [s]")
            return ball_catch(start, tr.amplitude, tr.duration)
        times = [0.0] + list(tr.times)
        rel = np.asarray([tr.left, tr.right], float).transpose(1, 0, 2)  # (K, 2, 3)
        pts = start[None] + rel if tr.relative else rel
        return HandPath(np.asarray(times), np.concatenate([start[None], pts]))

    def orientation_path(self, robot: DualArm, q0: np.ndarray) -> OrientationPath | None:
        """The hands' target orientations of the waypoints' ``<hand>_rpy_deg`` /
        ``<hand>_quat`` from the start posture ``q0`` (module doc); None when none is given."""
        tr = self.trajectory
        if tr.kind != "waypoints" or not tr.rotations:
            return None
        start = hand_rotations(robot, q0)
        K = len(tr.times)
        R = np.empty((K + 1, 2, 3, 3))
        R[0] = start
        for h, hand in enumerate(("left", "right")):
            given = tr.rotations.get(hand)
            if given is None:
                R[1:, h] = start[h]
            else:
                R[1:, h] = given @ start[h] if tr.relative else given
        return OrientationPath([0.0] + list(tr.times), R)

    def planner_config(self, base: PlannerConfig | None = None) -> PlannerConfig:
        """The :class:`.PlannerConfig` of ``[planner]`` over ``base`` (default: defaults)."""
        base = base or PlannerConfig()
        p, b = self.planner, base.bounds
        bounds = BoundParams(p.get("method", b.method), p.get("rho", b.rho), p.get("N", b.N),
                             p.get("kappa", b.kappa), p.get("nu", b.nu))
        kw = {k: p[k] for k in ("scheme", "dt", "gain", "solver", "rmp_lambda", "relax_weight",
                                "torso_weight",
                                "accel_max", *TASK_KEYS, "collision", "security_distance",
                                "influence_distance", "collision_gain", "collision_ignore",
                                "obstacle_avoidance")
              if k in p}
        return replace(base, bounds=bounds, **kw)

    def start_mode(self, robot: DualArm) -> str:
        """``"auto"`` or ``"neutral"``: ``[robot] start`` if given, else ``"auto"`` when no arm
        joint has a start value in the posture (task file, preset or ``--posture``)."""
        if self.robot.start is not None:
            return check_start_mode(self.robot.start, f"{self.source}: robot.start")
        return "neutral" if given_mask(robot).any() else "auto"

    def start_posture(self, robot: DualArm, goal_lower: np.ndarray, goal_upper: np.ndarray,
                      config: PlannerConfig) -> np.ndarray:
        """The start posture (n,) [rad or m] of :meth:`start_mode` (module doc)."""
        q0 = robot.start_posture()  # checks the given values; the neutral start
        if self.start_mode(robot) == "neutral":
            return q0
        tr, targets = self.trajectory, None
        if tr.kind == "waypoints" and not tr.relative:
            targets = np.array([tr.left[0], tr.right[0]], float)
        horizon = max([tr.duration or 0.0] + list(tr.times))
        if horizon <= 0:  # a ball catch without a duration: hand_path names the problem
            return q0
        # the planner's own checks, before they are used here
        validate_goal_band(robot.q_min, robot.q_max, goal_lower, goal_upper, robot.joint_names)
        config.validate(horizon)
        return auto_start_posture(robot, goal_lower, goal_upper, config.bounds, horizon,
                                  config.dt, targets)

    def setup(self, config: PlannerConfig | None = None) -> TaskSetup:
        """Everything a loop needs to run the task (robot, start, band, path, horizon, config).

        The one set-up of a task: ``plan``, ``mgddf sim`` and ``scripts/control_loop.py``
        all use it. ``config`` default: :meth:`planner_config`.
        """
        robot = self.build_robot()
        mode = self.start_mode(robot)
        robot.start_posture()  # the given start values are checked first, as before
        gl, gu = self.goal_band(robot)
        cfg = config or self.planner_config()
        q0 = self.start_posture(robot, gl, gu, cfg)
        path = self.hand_path(robot, q0)
        return TaskSetup(robot, q0, gl, gu, path, self.duration(path), cfg, mode,
                         self.orientation_path(robot, q0), list(self.obstacles))

    def check_reach(self, s: TaskSetup) -> None:
        """The pre-flight reach check of ``s`` (:func:`mgddf_pin.model.reach.preflight`): a part
        of the path out of reach gives one :class:`~mgddf_pin.model.reach.ReachWarning`."""
        cfg, robot = s.config, s.robot
        # the planner's own checks first: bad input is one error line and no warning
        cfg.validate(s.duration)
        if cfg.bounds.method == "mgddf-safe":
            validate_safe_margin(cfg.bounds, robot.q_min, robot.q_max, s.goal_lower,
                                 s.goal_upper, robot.qd_max, cfg.dt, names=robot.joint_names,
                                 q0=s.q0, duration=s.duration)
        other = "--posture JOINT=VALUE" if s.start_mode == "auto" else \
            "--start auto or --posture JOINT=VALUE"
        hint = (f"a smaller amplitude or nearer waypoints, another start ({other}) or a "
                f"later gesture (larger N or rho)")
        preflight(robot, s.path, s.q0, s.goal_lower, s.goal_upper, cfg.bounds, s.duration,
                  cfg.dt, hint=hint)

    def duration(self, path: HandPath) -> float:
        """Planning horizon T_d [s]: the trajectory's ``duration`` or the path's end."""
        d = self.trajectory.duration
        if d is None:
            return path.duration
        if d < path.duration:
            raise TaskError(f"{self.source}: [trajectory] duration = {d} s is shorter than the "
                            f"last waypoint time {path.duration} s; lengthen it or leave it out")
        return float(d)


# ---------------------------------------------------------------------- parsing
def load_task(path: str | Path) -> Task:
    """Read and check a task file (see the module doc)."""
    path = Path(path)
    data = read_toml(path, "task file")
    return parse_task(data, path.resolve().parent, str(path))


def load_gesture(path: str | Path) -> dict[str, tuple[float, float]]:
    """Read a gesture file: a ``[gesture]`` table or top-level joint = band entries."""
    path = Path(path)
    data = read_toml(path, "gesture file")
    table = data["gesture"] if set(data) == {"gesture"} else data
    return parse_gesture(_table(table, f"{path}: gesture"), f"{path}")


MAX_TOML_BYTES = 1 << 20  # a task file, gesture file or sweep spec larger than 1 MiB is refused


def read_toml(path: str | Path, what: str) -> dict:
    """The one TOML reader of task files, gesture files and sweep specs: the file exists, is at
    most ``MAX_TOML_BYTES``, is UTF-8 TOML and nests no deeper than Python's parser can go
    (``tomllib`` is recursive: a file of 5000 nested arrays is a :class:`.TaskError` here, not a
    RecursionError)."""
    path = Path(path)
    if not path.is_file():
        why = "is a folder" if path.is_dir() else "does not exist"
        raise TaskError(f"{what} {str(path)!r} {why}; check the path")
    try:
        size = path.stat().st_size
        if size > MAX_TOML_BYTES:
            raise TaskError(f"{what} {str(path)!r} is {size / 2**20:.3g} MiB, more than the "
                            f"{MAX_TOML_BYTES >> 20} MiB a {what} may have; is it the right file?")
        with path.open("rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        raise TaskError(f"{what} {str(path)!r} is not valid TOML ({exc}); fix the file") from exc
    except RecursionError:
        raise TaskError(f"{what} {str(path)!r} nests arrays or tables too deeply to be read; "
                        f"a {what} needs a few levels at most") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise TaskError(f"{what} {str(path)!r} cannot be read ({exc})") from exc


def parse_task(data: Mapping[str, Any], base_dir: Path = Path("."),
               source: str = "<task>") -> Task:
    """A :class:`Task` from a TOML mapping; relative paths are resolved against ``base_dir``."""
    _keys(data, TOP_KEYS, source, "the top level")
    if "robot" not in data:
        raise TaskError(f"{source}: no [robot] table; give [robot] with urdf (or name), "
                        f"left_frame and right_frame")
    rob = _table(data["robot"], f"{source}: [robot]")
    _keys(rob, ROBOT_KEYS, source, "[robot]")
    spec = RobotSpec()
    if "urdf" in rob and "name" in rob:
        raise TaskError(f"{source}: [robot] has both `urdf` and `name`; give one of them")
    if "urdf" in rob:
        spec.urdf = _resolve_path(_string(rob["urdf"], source, "robot.urdf"), base_dir)
    if "name" in rob:
        spec.name = _string(rob["name"], source, "robot.name")
    for key in ("left_frame", "right_frame"):
        if key in rob:
            setattr(spec, key, _string(rob[key], source, f"robot.{key}"))
    if "package_dirs" in rob:
        dirs = rob["package_dirs"]
        dirs = [dirs] if isinstance(dirs, str) else dirs
        if not isinstance(dirs, list):
            raise TaskError(f"{source}: robot.package_dirs must be a list of folder paths")
        spec.package_dirs = [_resolve_path(_string(d, source, "robot.package_dirs"), base_dir)
                             for d in dirs]
    if "root_joint" in rob:
        spec.root_joint = _string(rob["root_joint"], source, "robot.root_joint")
        if spec.root_joint not in ROOT_JOINTS:
            raise TaskError(f"{source}: robot.root_joint = {spec.root_joint!r}; choose one of: "
                            f"{', '.join(ROOT_JOINTS)}")
    for key in ("posture", "posture_deg"):
        if key in rob:
            table = _table(rob[key], f"{source}: [robot.{key}]")
            setattr(spec, key, {str(k): _number(v, source, f"robot.{key}.{k}")
                                for k, v in table.items()})
    both = sorted(set(spec.posture) & set(spec.posture_deg))
    if both:
        raise TaskError(f"{source}: joint {both[0]!r} is in both [robot.posture] and "
                        f"[robot.posture_deg]; give each joint once (rad or m in posture, "
                        f"degrees in posture_deg)")
    if "start" in rob:
        spec.start = check_start_mode(_string(rob["start"], source, "robot.start"),
                                      f"{source}: robot.start")
    if "torso" in rob:
        spec.torso = parse_torso(rob["torso"], f"{source}: robot.torso")

    task = Task(robot=spec, source=source)
    if "description" in data:
        task.description = _string(data["description"], source, "description")
    if "gesture" in data:
        task.gesture = parse_gesture(_table(data["gesture"], f"{source}: [gesture]"), source)
    if "trajectory" in data:
        task.trajectory = parse_trajectory(
            _table(data["trajectory"], f"{source}: [trajectory]"), source)
    if "planner" in data:
        task.planner = parse_planner(_table(data["planner"], f"{source}: [planner]"), source)
    if "limits" in data:
        task.planner.update(parse_limits(_table(data["limits"], f"{source}: [limits]"), source))
    if "task" in data:
        task.planner.update(parse_task_table(_table(data["task"], f"{source}: [task]"), source))
    if "collision" in data:
        task.planner.update(parse_collision(
            _table(data["collision"], f"{source}: [collision]"), source))
    if "obstacle" in data:
        task.obstacles = parse_obstacles(data["obstacle"], base_dir, source)
    if "scene" in data:
        task.obstacles += parse_scene(_table(data["scene"], f"{source}: [scene]"), base_dir,
                                      source, task.planner)
    names = [o.name for o in task.obstacles]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise TaskError(f"{source}: obstacle name {dup[0]!r} is used twice; give every "
                        f"[[obstacle]] (and scene geometry) its own name")
    return task


def parse_obstacles(entries: Any, base_dir: Path = Path("."), source: str = "<task>") -> list:
    """``[[obstacle]]`` entries: a list of :class:`~mgddf_pin.step.limits.obstacles.Obstacle`
    (the module doc's keys); a bad entry is a :class:`.TaskError` naming it, the field and the
    fix."""
    from ..step.limits.obstacles import SHAPES, Obstacle

    if not isinstance(entries, list):
        raise TaskError(f"{source}: obstacle must be an array of tables ([[obstacle]] "
                        f"entries), got {entries!r}")
    out = []
    for i, entry in enumerate(entries):
        where = f"[[obstacle]] #{i + 1}"
        table = _table(entry, f"{source}: {where}")
        _keys(table, OBSTACLE_KEYS, source, where)
        for key in ("name", "shape"):
            if key not in table:
                hint = f"one of {', '.join(SHAPES)}" if key == "shape" else "a unique name"
                raise TaskError(f"{source}: {where} has no `{key}`; give {key} = ... ({hint})")
        name = _string(table["name"], source, f"{where}.name")
        shape = _string(table["shape"], source, f"obstacle {name!r}.shape")
        if shape != "mesh" and "size" not in table:
            raise TaskError(f"{source}: obstacle {name!r} has no `size`; give size = [...] [m] "
                            f"(box: full extents [x, y, z]; sphere: [radius]; capsule, "
                            f"cylinder: [radius, length])")
        kw: dict[str, Any] = {}
        for key in ("size", "position", "rpy", "velocity", "times"):
            if key in table:
                kw[key] = _numbers(table[key], source, f"obstacle {name!r}.{key}")
        if "positions" in table:
            rows = table["positions"]
            if not isinstance(rows, list):
                raise TaskError(f"{source}: obstacle {name!r}.positions must be a list of "
                                f"[x, y, z] [m], one per time")
            kw["positions"] = [_numbers(r, source, f"obstacle {name!r}.positions") for r in rows]
        if "file" in table:
            kw["file"] = _resolve_path(_string(table["file"], source,
                                               f"obstacle {name!r}.file"), base_dir)
        if "position" not in table and "positions" not in table:
            raise TaskError(f"{source}: obstacle {name!r} has no `position`; give position = "
                            f"[x, y, z] [m] in the robot's root frame")
        try:
            out.append(Obstacle(name, shape, **kw))
        except ParameterError as exc:
            raise TaskError(f"{source}: {exc}") from None
    return out


def parse_scene(table: Mapping[str, Any], base_dir: Path, source: str,
                planner: dict[str, Any]) -> list:
    """``[scene]``: ``file`` (URDF or MJCF of static geometry, :mod:`mgddf_pin.io.scene`)
    and ``avoid`` (bool, into ``planner['obstacle_avoidance']``)."""
    from .scene import load_scene

    _keys(table, SCENE_KEYS, source, "[scene]")
    if "avoid" in table:
        if not isinstance(table["avoid"], bool):
            raise TaskError(f"{source}: scene.avoid must be true or false")
        planner["obstacle_avoidance"] = table["avoid"]
    if "file" not in table:
        return []
    return load_scene(_resolve_path(_string(table["file"], source, "scene.file"), base_dir),
                      source)


def _numbers(value: Any, source: str, key: str) -> list[float]:
    if not isinstance(value, list):
        raise TaskError(f"{source}: {key} = {value!r} must be a list of numbers")
    return [_number(v, source, key) for v in value]


def parse_collision(table: Mapping[str, Any], source: str = "<task>") -> dict[str, Any]:
    """``[collision]``: ``enabled`` (bool), ``security_distance`` / ``influence_distance``
    [m], ``gain`` [m/s], ``ignore`` (pairs of link names), as the planner's parameters
    ``collision``, ``security_distance``, ``influence_distance``, ``collision_gain``,
    ``collision_ignore``."""
    _keys(table, COLLISION_KEYS, source, "[collision]")
    out: dict[str, Any] = {}
    if "enabled" in table:
        if not isinstance(table["enabled"], bool):
            raise TaskError(f"{source}: collision.enabled must be true or false")
        out["collision"] = table["enabled"]
    for key, name in (("security_distance", "security_distance"),
                      ("influence_distance", "influence_distance"), ("gain", "collision_gain")):
        if key in table:
            out[name] = _number(table[key], source, f"collision.{key}")
    if "ignore" in table:
        pairs = table["ignore"]
        if not isinstance(pairs, list) or not all(
                isinstance(p, list) and len(p) == 2 and all(isinstance(x, str) for x in p)
                for p in pairs):
            raise TaskError(f"{source}: collision.ignore must be a list of pairs of link names, "
                            f"e.g. [[\"L_wrist_roll_link\", \"torso\"]]")
        out["collision_ignore"] = tuple((a, b) for a, b in pairs)
    return out


def parse_task_table(table: Mapping[str, Any], source: str = "<task>") -> dict[str, Any]:
    """``[task]``: ``orientation`` / ``relative`` (``off`` | ``soft`` | ``hard``) and their
    ``*_weight`` (> 0), returned as the planner's parameters of the same names."""
    _keys(table, TASK_KEYS, source, "[task]")
    out: dict[str, Any] = {}
    for key, value in table.items():
        if key.endswith("_weight"):
            out[key] = _number(value, source, f"task.{key}")
            if out[key] <= 0:
                raise TaskError(f"{source}: task.{key} = {out[key]:g} must be > 0")
        else:
            out[key] = _string(value, source, f"task.{key}")
            if out[key] not in TASK_MODES:
                raise TaskError(f"{source}: task.{key} = {out[key]!r}; choose one of: "
                                f"{', '.join(TASK_MODES)}")
    return out


def parse_limits(table: Mapping[str, Any], source: str = "<task>") -> dict[str, Any]:
    """``[limits]``: ``acceleration = A`` [rad/s^2] for every arm joint, or a table
    ``[limits.acceleration]`` of joint name -> A; returned as the planner's ``accel_max``."""
    _keys(table, LIMITS_KEYS, source, "[limits]")
    out: dict[str, Any] = {}
    if "acceleration" in table:
        a = table["acceleration"]
        if isinstance(a, Mapping):
            out["accel_max"] = {str(k): _number(v, source, f"limits.acceleration.{k}")
                                for k, v in a.items()}
        else:
            out["accel_max"] = _number(a, source, "limits.acceleration")
    return out


def parse_torso(value: Any, where: str = "--torso") -> str | list[str]:
    """``[robot] torso`` / ``--torso``: ``"off"``, ``"auto"``, a list of joint names or a
    comma-separated string of them (checked against the robot by :class:`.DualArm`)."""
    if isinstance(value, str):
        text = value.strip()
        if text.lower() in ("off", "auto"):
            return text.lower()
        names = [t.strip() for t in text.split(",") if t.strip()]
    elif isinstance(value, list) and all(isinstance(v, str) for v in value):
        names = [v.strip() for v in value]
    else:
        names = []
    if not names or not all(names):
        raise TaskError(f"{where} = {value!r}; give \"off\", \"auto\" or torso joint names "
                        f"(a list, or J1,J2 on the command line)")
    return names


def parse_gesture(table: Mapping[str, Any], source: str = "<gesture>"
                  ) -> dict[str, tuple[float, ...]]:
    """joint -> (lower, upper) from ``{lower, upper}``, ``{goal}``, ``[lower, upper]`` or a
    number (the goal), in degrees (metres for prismatic joints). Checks numbers and order.
    ``torso_lower`` / ``torso_upper``: a number or a list (one per torso joint), kept as a
    tuple of their values (``Task.goal_band`` applies them)."""
    out: dict[str, tuple[float, ...]] = {}
    for joint, band in table.items():
        where = f"gesture.{joint}"
        if joint in TORSO_BAND_KEYS:
            values = band if isinstance(band, list) else [band]
            if not values:
                raise TaskError(f"{source}: {where} is empty; give a number or one per torso "
                                f"joint, in degrees")
            out[joint] = tuple(_number(v, source, where) for v in values)
            continue
        if isinstance(band, Mapping):
            _keys(band, BAND_KEYS, source, f"[gesture] {joint}")
            if "goal" in band:
                if "lower" in band or "upper" in band:
                    raise TaskError(f"{source}: {where} has `goal` and `lower`/`upper`; give "
                                    f"either goal = G or lower = A, upper = B")
                lo = hi = _number(band["goal"], source, f"{where}.goal")
            else:
                missing = [k for k in ("lower", "upper") if k not in band]
                if missing:
                    raise TaskError(f"{source}: {where} has no `{missing[0]}`; give "
                                    f"{{ lower = A, upper = B }} or {{ goal = G }} in degrees")
                lo = _number(band["lower"], source, f"{where}.lower")
                hi = _number(band["upper"], source, f"{where}.upper")
        elif isinstance(band, list):
            if len(band) != 2:
                raise TaskError(f"{source}: {where} = {band!r}; give [lower, upper] in degrees")
            lo = _number(band[0], source, f"{where}[0]")
            hi = _number(band[1], source, f"{where}[1]")
        else:
            lo = hi = _number(band, source, where)
        if lo > hi:
            raise TaskError(f"{source}: {where} has lower {lo:g} > upper {hi:g} (degrees); "
                            f"swap them")
        out[str(joint)] = (lo, hi)
    return out


def parse_trajectory(table: Mapping[str, Any], source: str = "<task>") -> TrajectorySpec:
    """A :class:`TrajectorySpec` from the ``[trajectory]`` table."""
    _keys(table, TRAJECTORY_KEYS, source, "[trajectory]")
    spec = TrajectorySpec()
    spec.kind = _string(table.get("kind", "ball_catch"), source, "trajectory.kind")
    if spec.kind not in KINDS:
        raise TaskError(f"{source}: trajectory.kind = {spec.kind!r}; choose one of: "
                        f"{', '.join(KINDS)}")
    allowed = {"ball_catch": ("kind", "amplitude", "duration"),
               "waypoints": ("kind", "times", "left", "right", "relative", "duration",
                             *ORIENTATION_KEYS)}[spec.kind]
    for key in table:
        if key not in allowed:
            raise TaskError(f"{source}: trajectory.{key} does not apply to kind = "
                            f"{spec.kind!r}; valid keys: {', '.join(allowed)}")
    if "amplitude" in table:
        spec.amplitude = _number(table["amplitude"], source, "trajectory.amplitude")
        if spec.amplitude < 0:
            raise TaskError(f"{source}: trajectory.amplitude = {spec.amplitude} m must be >= 0")
    spec.duration = None if spec.kind == "waypoints" else spec.duration
    if "duration" in table:
        spec.duration = _number(table["duration"], source, "trajectory.duration")
        if spec.duration <= 0:
            raise TaskError(f"{source}: trajectory.duration = {spec.duration} s must be > 0")
    if spec.kind == "waypoints":
        for key in ("times", "left", "right"):
            if key not in table:
                raise TaskError(f"{source}: a waypoints trajectory needs `{key}` (times [s], "
                                f"left and right [[x, y, z], ...] [m])")
        if not isinstance(table["times"], list) or not table["times"]:
            raise TaskError(f"{source}: trajectory.times must be a non-empty list of times [s]")
        spec.times = [_number(t, source, f"trajectory.times[{i}]")
                      for i, t in enumerate(table["times"])]
        prev = 0.0
        for i, t in enumerate(spec.times):
            if t <= prev:
                raise TaskError(
                    f"{source}: trajectory.times[{i}] = {t:g} s does not come after "
                    f"{'the start (0 s)' if i == 0 else f'times[{i - 1}] = {prev:g} s'}; "
                    f"waypoint times must increase (and be > 0)")
            prev = t
        for hand in ("left", "right"):
            pts = table[hand]
            if not isinstance(pts, list) or len(pts) != len(spec.times):
                raise TaskError(f"{source}: trajectory.{hand} must list {len(spec.times)} "
                                f"points [x, y, z] [m], one per time")
            rows = []
            for i, p in enumerate(pts):
                if not isinstance(p, list) or len(p) != 3:
                    raise TaskError(f"{source}: trajectory.{hand}[{i}] = {p!r}; give [x, y, z]")
                rows.append([_number(v, source, f"trajectory.{hand}[{i}][{k}]")
                             for k, v in enumerate(p)])
            setattr(spec, hand, rows)
        for hand in ("left", "right"):
            rotations = _rotations(table, hand, len(spec.times), source)
            if rotations is not None:
                spec.rotations[hand] = rotations
        if "relative" in table:
            if not isinstance(table["relative"], bool):
                raise TaskError(f"{source}: trajectory.relative must be true or false")
            spec.relative = table["relative"]
    return spec


def parse_planner(table: Mapping[str, Any], source: str = "<task>") -> dict[str, Any]:
    """Planner parameters of ``[planner]``: strings for method/scheme/solver, numbers else."""
    _keys(table, PLANNER_KEYS, source, "[planner]")
    return {k: (_string(v, source, f"planner.{k}") if k in PLANNER_STRINGS
                else _number(v, source, f"planner.{k}")) for k, v in table.items()}


# ---------------------------------------------------------------------- helpers
def _rotations(table: Mapping[str, Any], hand: str, count: int, source: str
               ) -> np.ndarray | None:
    """(count, 3, 3) rotations of ``<hand>_rpy_deg`` or ``<hand>_quat``, or None."""
    keys = [k for k in (f"{hand}_rpy_deg", f"{hand}_quat") if k in table]
    if not keys:
        return None
    if len(keys) == 2:
        raise TaskError(f"{source}: trajectory has both {keys[0]} and {keys[1]}; give one "
                        f"orientation per hand")
    key = keys[0]
    size, what = (3, "[roll, pitch, yaw] [deg]") if key.endswith("rpy_deg") else (
        4, "[w, x, y, z]")
    entries = table[key]
    if not isinstance(entries, list) or len(entries) != count:
        raise TaskError(f"{source}: trajectory.{key} must list {count} orientations {what}, "
                        f"one per time")
    out = np.empty((count, 3, 3))
    for i, e in enumerate(entries):
        if not isinstance(e, list) or len(e) != size:
            raise TaskError(f"{source}: trajectory.{key}[{i}] = {e!r}; give {what}")
        v = [_number(x, source, f"trajectory.{key}[{i}][{k}]") for k, x in enumerate(e)]
        if size == 3:
            out[i] = rotation_from_rpy_deg(v)
        else:
            try:
                out[i] = rotation_from_quat(v)
            except TaskError as exc:
                raise TaskError(f"{source}: trajectory.{key}[{i}]: {exc}") from None
    return out


def _keys(table: Mapping[str, Any], valid: tuple[str, ...], source: str, where: str) -> None:
    for key in table:
        if key not in valid:
            raise TaskError(f"{source}: unknown key {key!r} in {where}; valid keys: "
                            f"{', '.join(valid)}")


def _table(value: Any, where: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise TaskError(f"{where} must be a table (key = value entries), got {value!r}")
    return value


def _number(value: Any, source: str, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise TaskError(f"{source}: {key} = {value!r} is not a number; give a number")
    if not math.isfinite(value):
        raise TaskError(f"{source}: {key} = {value} is not a finite number; give a number")
    return float(value)


def _string(value: Any, source: str, key: str) -> str:
    if not isinstance(value, str) or not value:
        raise TaskError(f"{source}: {key} = {value!r} must be a non-empty string")
    return value


def _resolve_path(text: str, base_dir: Path) -> Path:
    p = Path(text).expanduser()
    return p if p.is_absolute() else base_dir / p


def _prismatic(robot: DualArm) -> np.ndarray:
    m = robot.model
    return np.array([m.joints[m.getJointId(n)].shortname().startswith("JointModelP")
                     for n in robot.joint_names])


def override_trajectory(task: Task, duration: float | None, amplitude: float | None) -> None:
    """Set ``duration`` [s] and ``amplitude`` [m] of ``task``'s trajectory when given."""
    tr = task.trajectory
    if duration is not None:
        if not math.isfinite(duration) or duration <= 0:
            raise ParameterError(f"duration = {duration} must be a finite time > 0 s")
        tr.duration = float(duration)
    if amplitude is not None:
        if not math.isfinite(amplitude) or amplitude < 0:
            raise TaskError(f"amplitude = {amplitude} m must be a finite number >= 0")
        if tr.kind != "ball_catch":
            raise TaskError(f"--amplitude applies to a ball_catch trajectory, but the task's is "
                            f"{tr.kind!r}; edit its waypoints instead")
        tr.amplitude = float(amplitude)
