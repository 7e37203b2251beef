"""The record of a planner run, its ``.npz`` file format and its metrics.

Arrays (K steps, n joints; ``t`` has K + 1 samples, the last one after the final step):

==================  ===========  ========================================================
name                shape        meaning
==================  ===========  ========================================================
``t``               (K+1,)       time [s]
``q``               (K+1, n)     joint positions [rad]
``qd``              (K, n)       joint velocities commanded at step k [rad/s]
``qd_lower/upper``  (K, n)       velocity box zeta-, zeta+ handed to the QP [rad/s]
``limit_lower/..``  (K+1, n)     moving limits L-(t), L+(t) of the method [rad]
``band_lower/..``   (K+1, n)     GDDF gesture band Theta_set(t) of eq. (18) [rad]
``p_des``           (K+1, 2, 3)  desired hand positions (left, right) [m]
``p_act``           (K+1, 2, 3)  actual hand positions [m]
``relaxed``         (K,)         True where the tracking equality was relaxed
``budget_hit``      (K,)         True where the step returned its safe stop (optional)
``step_us``         (K,)         wall time of each step [us]
``R_des``           (K+1,2,3,3)  the hands' target rotations, world frame (optional)
``R_act``           (K+1,2,3,3)  the hands' actual rotations, world frame (optional)
``relaxed_tasks``   (K,)         bits of the relaxed tasks (``RELAXED_TASK_BITS``; optional)
``q_min/q_max``     (n,)         URDF position limits [rad]
``qd_max``          (n,)         URDF velocity limits [rad/s]
``joint_names``     (n,)         joint names, left arm first
``meta``            ()           JSON string: robot, urdf, frames, method, scheme, params
==================  ===========  ========================================================
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from ..checks.counts import MAX_RECORD_BYTES, available_memory
from ..checks.outputs import check_npz_output, writing
from ..exceptions import RecordError
from ..model.robot import DualArm
from ..step.tasks.orientation import rotation_angle_deg
from ..step.tasks.relative import relative_pose

# arrays that records written before they existed do not have
OPTIONAL = ("budget_hit", "R_des", "R_act", "relaxed_tasks")
# bit of each task in ``relaxed_tasks`` (a task of another name: bit 3)
RELAXED_TASK_BITS = {"position": 1, "relative": 2, "orientation": 4}
RELAXED_OTHER_BIT = 8


@dataclass
class Trajectory:
    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qd_lower: np.ndarray
    qd_upper: np.ndarray
    limit_lower: np.ndarray
    limit_upper: np.ndarray
    band_lower: np.ndarray
    band_upper: np.ndarray
    p_des: np.ndarray
    p_act: np.ndarray
    relaxed: np.ndarray
    step_us: np.ndarray
    q_min: np.ndarray
    q_max: np.ndarray
    qd_max: np.ndarray
    joint_names: list[str]
    meta: dict = field(default_factory=dict)
    budget_hit: np.ndarray | None = None
    R_des: np.ndarray | None = None
    R_act: np.ndarray | None = None
    relaxed_tasks: np.ndarray | None = None

    @property
    def steps(self) -> int:
        return int(self.qd.shape[0])

    def save(self, path: str | Path, flag: str = "--out") -> Path:
        """Write the record to ``path`` (``.npz``, uncompressed arrays named as above; ``.npz``
        is appended to a name without it). The path is checked first
        (:func:`~mgddf_pin.checks.outputs.check_output`); returns the path written."""
        path = check_npz_output(path, flag)
        arrays = {f.name: getattr(self, f.name) for f in fields(self)
                  if f.name not in ("joint_names", "meta") and getattr(self, f.name) is not None}
        with writing(path, flag):
            np.savez(path, joint_names=np.array(self.joint_names),
                     meta=json.dumps(self.meta, default=_json_scalar), **arrays)
        return path

    @classmethod
    def load(cls, path: str | Path) -> Trajectory:
        """Read a record written by :meth:`save`, checked by :func:`read_record` (every
        array's declared shape, dtype and size before it is read, then its values); a file
        that is not a well-formed record raises :class:`~mgddf_pin.exceptions.RecordError`."""
        arrays, joint_names, meta = read_record(path)
        return cls(joint_names=joint_names, meta=meta, **arrays)

    def metrics(self) -> Metrics:
        return compute_metrics(self)


@dataclass
class Metrics:
    """Run metrics. Angles in degrees, positions in metres, velocities in rad/s.

    * ``max_limit_excess_deg``: max over time and joints of how far ``q`` went outside the URDF
      limits.
    * ``max_band_excess_deg``: the same against the GDDF band ``Theta_set(t)`` of eq. (18), which is
      the reference for every method so that methods compare on one scale.
    * ``band_excess_deg_by_joint``: joint name -> its band excess.
    * ``max_margin_excess_deg``: the same against the method's own moving limits ``L(t)`` (for MGDDF
      the margined band): how far the joints trail the limit they are steered towards.
    * ``max_tracking_error_m``, ``rms_tracking_error_m``: over time and both hands.
    * ``relaxed_steps``: steps whose tracking equality was relaxed to keep the bounds.
    * ``budget_hits``: steps that returned the safe stop because no QP was solved within the
      work caps (iterations; never a clock unless the optional watchdog is on).
    * ``relaxed_position_steps``, ``relaxed_relative_steps``, ``relaxed_orientation_steps``: steps
      in which that task's equality was relaxed (None for a record without ``relaxed_tasks``).
    * ``max_orientation_error_deg``: max over time and both hands of the angle of ``R_des R_act^T``,
      the hand's rotation away from its target (start orientation or waypoints) [deg];
      measured whether the orientation task is on or off (off: the drift).
    * ``max_relative_error_m``, ``max_relative_error_deg``: max over time of how far the left hand's
      pose in the right hand's frame (``p_rel = R_r^T (p_l - p_r)``, ``R_rel = R_r^T R_l``)
      moved from its start value: ``|p_rel - p_rel(0)|`` [m] and the angle of
      ``R_rel R_rel(0)^T`` [deg]. The three are None for a record without ``R_act``.
    * ``max_accel``: max over steps and joints of the executed command's change
      ``|qd_k - qd_{k-1}| / dt`` [rad/s^2] (``qd_{-1} = 0``: the run starts at rest); None for a
      record that keeps every k-th sample only.
    * ``max_accel_excess``: how far that went past the run's acceleration limit [rad/s^2] (0 when
      it has none).
    * ``median_step_us``, ``p99_step_us``, ``max_step_us``: median, 99th percentile and largest
      wall time
      of a controller step [us] (machine-dependent: measured, never asserted).
    * ``limit_conflicts``: steps in which hard limits could not all be met and some gave way
      (the controller's ``counters.limit_conflicts``; 0 for a record without it).
    """

    steps: int
    max_limit_excess_deg: float
    max_band_excess_deg: float
    band_excess_deg_by_joint: dict[str, float]
    max_margin_excess_deg: float
    max_tracking_error_m: float
    rms_tracking_error_m: float
    relaxed_steps: int
    budget_hits: int
    relaxed_position_steps: int | None
    relaxed_relative_steps: int | None
    relaxed_orientation_steps: int | None
    max_orientation_error_deg: float | None
    max_relative_error_m: float | None
    max_relative_error_deg: float | None
    max_accel: float | None
    max_accel_excess: float | None
    median_step_us: float
    p99_step_us: float = 0.0
    max_step_us: float = 0.0
    limit_conflicts: int = 0

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


def excess(q: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Per-sample, per-joint distance outside ``[lower, upper]`` (0 inside), same units as q."""
    with np.errstate(invalid="ignore"):
        out = np.maximum(np.maximum(lower - q, q - upper), 0.0)
    return np.nan_to_num(out, nan=0.0)


def peer_scores(robot: DualArm, q_arm: np.ndarray, P: np.ndarray, p_des: np.ndarray,
                R: np.ndarray | None = None) -> dict[str, float]:
    """A peer's run scored the way every row is: URDF-limit excess of the arm joints ``q_arm``
    (K+1, n) [deg], the hands' tracking error ``max |P - p_des|`` over (K+1, 2, 3) [m] and,
    with the hands' rotations ``R`` (K+1, 2, 3, 3), their largest rotation from the start
    [deg]."""
    out = {"limit_excess_deg": float(np.degrees(
               excess(q_arm, robot.q_min, robot.q_max).max(initial=0.0))),
           "tracking_error_m": float(np.linalg.norm(P - p_des, axis=-1).max(initial=0.0))}
    if R is not None:
        out["orientation_error_deg"] = float(
            rotation_angle_deg(R[:1] @ np.swapaxes(R, -1, -2)).max(initial=0.0))
    return out


def accelerations(traj: Trajectory) -> np.ndarray | None:
    """The executed commands' accelerations ``(qd_k - qd_{k-1}) / dt`` (K, n) [rad/s^2], the run
    starting at rest; None when the record keeps every k-th sample only (or has no dt)."""
    dt = traj.meta.get("dt")
    if not dt or int(traj.meta.get("record_every", 1)) != 1 or not traj.qd.size:
        return None
    return np.diff(traj.qd, axis=0, prepend=np.zeros((1, traj.qd.shape[1]))) / float(dt)


def accel_limits(traj: Trajectory) -> np.ndarray:
    """The run's acceleration limit per joint (n,) [rad/s^2], inf where it has none."""
    a = traj.meta.get("accel_max")
    n = len(traj.joint_names)
    if a is None:
        return np.full(n, np.inf)
    if isinstance(a, dict):
        return np.array([float(a.get(j, np.inf)) for j in traj.joint_names])
    return np.full(n, float(a))


def _accelerations(traj: Trajectory) -> tuple[float | None, float | None]:
    acc = accelerations(traj)
    if acc is None:
        return None, None
    over = np.maximum(np.abs(acc) - accel_limits(traj), 0.0)
    return float(np.abs(acc).max(initial=0.0)), float(over.max(initial=0.0))


def _relaxed_by_task(traj: Trajectory) -> dict[str, int | None]:
    """``relaxed_<task>_steps`` of :class:`Metrics` from the ``relaxed_tasks`` bits."""
    bits = traj.relaxed_tasks
    return {f"relaxed_{name}_steps": None if bits is None
            else int(np.count_nonzero(np.bitwise_and(bits, bit)))
            for name, bit in RELAXED_TASK_BITS.items()}


def _pose_errors(traj: Trajectory) -> dict[str, float | None]:
    """The orientation and relative-pose errors of :class:`Metrics` (None without R_act)."""
    keys = ("max_orientation_error_deg", "max_relative_error_m", "max_relative_error_deg")
    R = traj.R_act
    if R is None or not len(R):
        return dict.fromkeys(keys)
    R_des = traj.R_des if traj.R_des is not None else np.broadcast_to(R[:1], R.shape)
    orient = rotation_angle_deg(R_des @ np.swapaxes(R, -1, -2))
    p_rel, R_rel = relative_pose(traj.p_act, R)
    rel_m = np.linalg.norm(p_rel - p_rel[0], axis=-1)
    rel_deg = rotation_angle_deg(R_rel @ R_rel[0].T)
    return dict(zip(keys, (float(orient.max(initial=0.0)), float(rel_m.max(initial=0.0)),
                           float(rel_deg.max(initial=0.0))), strict=True))


def relaxed_task_bits(names: tuple[str, ...]) -> int:
    """The ``relaxed_tasks`` bits of the task names a step relaxed (``StepInfo``)."""
    out = 0
    for name in names:
        out |= RELAXED_TASK_BITS.get(name, RELAXED_OTHER_BIT)
    return out


def _rms(err: np.ndarray) -> float:
    with np.errstate(over="ignore", invalid="ignore"):
        return float(np.sqrt(np.mean(err ** 2))) if err.size else 0.0


def compute_metrics(traj: Trajectory) -> Metrics:
    """Metrics of a run (see :class:`Metrics`)."""
    lim = excess(traj.q, traj.q_min, traj.q_max)
    band = excess(traj.q, traj.band_lower, traj.band_upper)
    band_by_joint = np.degrees(band.max(axis=0)) if band.size else np.zeros(len(traj.joint_names))
    margin = excess(traj.q, traj.limit_lower, traj.limit_upper)
    accel, accel_excess = _accelerations(traj)
    with np.errstate(over="ignore", invalid="ignore"):  # absurd targets: inf, not a warning
        err = np.linalg.norm(traj.p_des - traj.p_act, axis=-1)
    meta = traj.meta  # a record that keeps every k-th sample counts its steps in meta
    return Metrics(
        steps=int(meta.get("steps", traj.steps)),
        max_limit_excess_deg=float(np.degrees(lim.max(initial=0.0))),
        max_band_excess_deg=float(band_by_joint.max(initial=0.0)),
        band_excess_deg_by_joint=dict(zip(traj.joint_names, band_by_joint.tolist(), strict=True)),
        max_margin_excess_deg=float(np.degrees(margin.max(initial=0.0))),
        max_tracking_error_m=float(err.max(initial=0.0)),
        rms_tracking_error_m=_rms(err),
        relaxed_steps=int(meta.get("relaxed_steps", np.count_nonzero(traj.relaxed))),
        budget_hits=int(meta.get("budget_hits", np.count_nonzero(traj.budget_hit)
                                 if traj.budget_hit is not None else 0)),
        **_relaxed_by_task(traj),
        **_pose_errors(traj),
        max_accel=accel,
        max_accel_excess=accel_excess,
        median_step_us=float(np.median(traj.step_us)) if traj.step_us.size else 0.0,
        p99_step_us=float(np.percentile(traj.step_us, 99)) if traj.step_us.size else 0.0,
        max_step_us=float(traj.step_us.max()) if traj.step_us.size else 0.0,
        limit_conflicts=int(meta.get("limit_conflicts", 0) or 0),
    )


def summary(traj: Trajectory) -> dict:
    """The JSON object of ``mgddf run --json``: the run's set-up and its metrics, and
    ``min_collision_margin_m``: the smallest collision distance minus the security distance
    ``d_s`` [m] (negative: inside ``d_s``; None without collision geometry)."""
    meta = traj.meta
    out = {k: meta.get(k) for k in ("robot", "urdf", "left_frame", "right_frame", "method",
                                    "scheme", "solver", "rho", "N", "kappa", "nu", "dt",
                                    "duration", "orientation", "relative")}
    out.update(traj.metrics().to_dict())
    out.update({k: meta.get(k) for k in ("min_collision_distance_m", "collision_pairs",
                                         "collision_active_steps")})
    if meta.get("obstacle_pairs"):  # a scene (limits.obstacles)
        out.update({k: meta.get(k) for k in ("min_obstacle_distance_m", "min_obstacle_pair",
                                             "obstacle_pairs", "obstacle_active_steps",
                                             "obstacle_verify_rejections",
                                             "obstacle_avoidance")})
        for k in ("robot_scene_contacts", "robot_scene_contact_steps", "robot_scene_depth_m"):
            if k in meta:  # mgddf sim: MuJoCo's robot-scene contacts (goal 0)
                out[k] = meta[k]
        gave = meta.get("limits_gave_way") or {}
        out["obstacle_conflicts"] = int(gave.get("obstacles", 0))
    d, d_s = meta.get("min_collision_distance_m"), meta.get("security_distance")
    out["min_collision_margin_m"] = (None if d is None or d_s is None
                                     else float(d) - float(d_s))
    return out


# --------------------------------------------------------------------------- the record file
# Every array of a record: its shape in symbols (S samples, S-1 steps, n joints, M any
# length, ints: fixed) and the dtype kinds it may have (f float, i/u integer, b bool, U text).
# Numbers are read as float64, flags as bool, so a record of ints loads as one of floats.
_NUM, _FLAG, _TEXT = "fiu", "biu", "U"
RECORD_LAYOUT: dict[str, tuple[tuple[str | int, ...], str]] = {
    "t": (("S",), _NUM), "q": (("S", "n"), _NUM),
    "qd": (("S-1", "n"), _NUM), "qd_lower": (("S-1", "n"), _NUM),
    "qd_upper": (("S-1", "n"), _NUM),
    "limit_lower": (("S", "n"), _NUM), "limit_upper": (("S", "n"), _NUM),
    "band_lower": (("S", "n"), _NUM), "band_upper": (("S", "n"), _NUM),
    "p_des": (("S", 2, 3), _NUM), "p_act": (("S", 2, 3), _NUM),
    "relaxed": (("S-1",), _FLAG), "budget_hit": (("S-1",), _FLAG),
    "step_us": (("M",), _NUM),
    "R_des": (("S", 2, 3, 3), _NUM), "R_act": (("S", 2, 3, 3), _NUM),
    "relaxed_tasks": (("S-1",), "iu"),
    "q_min": (("n",), _NUM), "q_max": (("n",), _NUM), "qd_max": (("n",), _NUM),
    "joint_names": (("n",), _TEXT), "meta": ((), _TEXT),
}
# arrays whose values must all be finite (the state, the time, the commands); the others may
# hold +-inf (unbounded limits, absurd targets) but never NaN
_FINITE = ("t", "q", "qd", "p_act", "step_us")
MAX_META_CHARS = 1 << 20
_FIX = "write it again with `mgddf run --out FILE.npz`"


def _headers(z: zipfile.ZipFile, source: str) -> dict[str, tuple[tuple[int, ...], np.dtype,
                                                                    zipfile.ZipInfo]]:
    """Shape, dtype and zip entry of every ``.npy`` member, read from the headers alone."""
    from numpy.lib import format as npy

    out = {}
    for info in z.infolist():
        name = info.filename.removesuffix(".npy")
        if name not in RECORD_LAYOUT:
            continue  # an array of another tool: ignored
        with z.open(info) as f:
            try:
                version = npy.read_magic(f)
                if version == (1, 0):
                    shape, fortran, dtype = npy.read_array_header_1_0(f)
                elif version in ((2, 0), (3, 0)):
                    shape, fortran, dtype = npy.read_array_header_2_0(f)
                else:
                    raise ValueError(f"npy version {version}")
                header = f.tell()
            except (ValueError, OSError, EOFError, SyntaxError, zipfile.BadZipFile) as exc:
                raise RecordError(f"{source}: array {name!r} has a malformed .npy header "
                                  f"({_first(exc)}); {_FIX}") from exc
        if any(d < 0 for d in shape):
            raise RecordError(f"{source}: array {name!r} claims shape {shape}; {_FIX}")
        nbytes = int(np.prod(shape, dtype=object)) * dtype.itemsize
        if info.file_size != header + nbytes:
            raise RecordError(f"{source}: array {name!r} claims shape {shape} of {dtype} "
                              f"({nbytes} bytes) but its zip entry holds {info.file_size - header}"
                              f" bytes (truncated or forged); {_FIX}")
        out[name] = (tuple(int(d) for d in shape), dtype, info)
    return out


def _check_layout(heads: dict, source: str) -> None:
    """Every needed array present, of its layout's rank, sizes and dtype kind."""
    for name in RECORD_LAYOUT:
        if name not in heads and name not in OPTIONAL and name != "step_us":
            raise RecordError(f"{source}: no array {name!r}; not an mgddf record? {_FIX}")
    S = heads["t"][0][0] if len(heads["t"][0]) == 1 else -1
    n = heads["joint_names"][0][0] if len(heads["joint_names"][0]) == 1 else -1
    sizes = {"S": S, "S-1": S - 1, "n": n}
    if S < 2:
        raise RecordError(f"{source}: array 't' has shape {heads['t'][0]}; a record has at least "
                          f"two samples (one step) along one axis; {_FIX}")
    if n < 1:
        raise RecordError(f"{source}: array 'joint_names' has shape {heads['joint_names'][0]}; "
                          f"a record names at least one joint; {_FIX}")
    total = 0
    for name, (shape, dtype, _info) in heads.items():
        dims, kinds = RECORD_LAYOUT[name]
        want = tuple(sizes.get(d, d) if isinstance(d, str) else d for d in dims)
        ok = len(shape) == len(dims) and all(
            d == "M" or s == w for d, s, w in zip(dims, shape, want, strict=True))
        if not ok:
            shown = tuple("any" if d == "M" else w for d, w in zip(dims, want, strict=True))
            raise RecordError(f"{source}: array {name!r} has shape {shape}, expected {shown} "
                              f"({S} samples, {n} joints); {_FIX}")
        if dtype.kind not in kinds or dtype.hasobject:
            want = {_NUM: "numbers", _TEXT: "text"}.get(kinds, "flags or integers")
            raise RecordError(f"{source}: array {name!r} has dtype {dtype} ({dtype.kind!r}); "
                              f"expected {want}; {_FIX}")
        total += int(np.prod(shape, dtype=object)) * dtype.itemsize
    limit = min(MAX_RECORD_BYTES, available_memory() // 2)
    if total > limit:
        raise RecordError(f"{source}: the record's arrays hold {total / 2**30:.3g} GiB, more "
                          f"than the {limit / 2**30:.3g} GiB a record may take here (at most "
                          f"4 GiB and half the memory available); plan with --record-every K")


def _check_values(a: dict[str, np.ndarray], source: str) -> None:
    """The values: finite state and time, time strictly increasing, no NaN anywhere."""
    for name, arr in a.items():
        if arr.dtype.kind != "f":
            continue
        bad = ~np.isfinite(arr) if name in _FINITE else np.isnan(arr)
        if bad.any():
            at = np.unravel_index(int(np.flatnonzero(bad.ravel())[0]), arr.shape)
            what = "not finite" if name in _FINITE else "NaN"
            raise RecordError(f"{source}: array {name!r} is {what} at index {tuple(map(int, at))}"
                              f" ({arr[at]}); {_FIX}")
    dt = np.diff(a["t"])
    if not (dt > 0).all():
        k = int(np.flatnonzero(~(dt > 0))[0])
        raise RecordError(f"{source}: time t does not increase at sample {k + 1} "
                          f"({a['t'][k]:g} -> {a['t'][k + 1]:g} s); {_FIX}")
    if not (a["q_min"] <= a["q_max"]).all() or not (a["qd_max"] > 0).all():
        raise RecordError(f"{source}: the record's joint limits are malformed (q_min > q_max or "
                          f"qd_max <= 0); {_FIX}")


def read_record(path: str | Path) -> tuple[dict[str, np.ndarray], list[str], dict]:
    """Read and check a record file: ``(arrays, joint_names, meta)``.

    One reader for every command (``replay``, ``export``, ``Trajectory.load``), in two passes:

    1. the ``.npy`` headers of the zip's members, before any array is read: each array present
       that the format needs, of its declared rank and sizes (``RECORD_LAYOUT``: S samples
       from ``t``, n joints from ``joint_names``), of a numeric (text, flag) dtype, the zip
       entry's size equal to the header's (a truncated or forged member), and the total at
       most ``MAX_RECORD_BYTES`` and half the memory available (a zip bomb or a header that
       claims 1e12 rows is refused here, having read a few hundred bytes);
    2. the arrays, as float64 (flags as bool): time and state finite, time strictly
       increasing, no NaN, ``meta`` a JSON object, joint names distinct.

    Raises :class:`~mgddf_pin.exceptions.RecordError` naming the file, the array and the fix.
    """
    from numpy.lib import format as npy

    path = Path(path)
    source = repr(str(path))
    if not path.is_file():
        what = "is a folder" if path.is_dir() else "does not exist"
        raise RecordError(f"trajectory file {source} {what}; give a .npz file written by "
                          f"`mgddf run --out`")
    try:
        with zipfile.ZipFile(path) as z:
            heads = _headers(z, source)
            _check_layout(heads, source)
            arrays = {}
            for name, (_shape, _dtype, info) in heads.items():
                with z.open(info) as f:
                    arrays[name] = npy.read_array(f, allow_pickle=False)
    except RecordError:
        raise
    except (zipfile.BadZipFile, zipfile.LargeZipFile, OSError, EOFError, ValueError,
            NotImplementedError, KeyError, RuntimeError) as exc:
        raise RecordError(f"{source} is not a readable mgddf trajectory file ({_first(exc)}); "
                          f"{_FIX}") from exc
    meta_text = str(arrays.pop("meta")[()])
    names = [str(s) for s in arrays.pop("joint_names")]
    if len(meta_text) > MAX_META_CHARS:
        raise RecordError(f"{source}: its meta is {len(meta_text)} characters long; {_FIX}")
    try:
        meta = json.loads(meta_text)
    except (ValueError, RecursionError) as exc:
        raise RecordError(f"{source}: its meta is not JSON ({_first(exc)}); {_FIX}") from exc
    if not isinstance(meta, dict):
        raise RecordError(f"{source}: its meta is a JSON {type(meta).__name__}, not an object; "
                          f"{_FIX}")
    if len(set(names)) != len(names) or not all(names):
        raise RecordError(f"{source}: its joint names are empty or repeated; {_FIX}")
    for name, arr in arrays.items():
        kinds = RECORD_LAYOUT[name][1]
        arrays[name] = arr.astype(bool) if kinds in (_FLAG,) else (
            arr.astype(np.uint8) if name == "relaxed_tasks" else arr.astype(np.float64))
    arrays.setdefault("step_us", np.zeros(0))
    _check_values(arrays, source)
    return arrays, names, meta


def _first(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0][:200] if text else type(exc).__name__


def _json_scalar(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o).__name__)


# --------------------------------------------------------------------------- hard limits
# Tolerances of :func:`limit_crossing` for a kinematic run (q_{k+1} = q_k + dt qd_k): a few
# hundred ulps of the figures, far below any physical meaning; the command's own box holds to
# the QP's tolerance (ProxSuite 1e-9 on the constraints).
POSITION_TOL = 1e-9  # [rad or m]
VELOCITY_TOL = 1e-6  # [rad/s]: (q_{k+1} - q_k) / dt carries eps |q| / dt ~ 1e-12 of rounding
DISTANCE_TOL = 1e-6  # [m]: the damper is linear in the step; the distance is not (~1e-8 m)


def limit_crossing(traj: Trajectory, *, velocity: tuple[float, int, float] | None = None,
                   position_tol: float = POSITION_TOL, velocity_tol: float = VELOCITY_TOL,
                   distance_tol: float = DISTANCE_TOL) -> str | None:
    """The first hard limit the run crossed, measured on its state, as one sentence; None if
    none. Checked in this order:

    * URDF position limits: ``q`` (the posture, planned or simulated) outside
      ``[q_min - tol, q_max + tol]``;
    * URDF velocity limits: the executed velocity past ``qd_max + tol``: for a kinematic run
      ``(q_{k+1} - q_k) / (t_{k+1} - t_k)``; for a simulation ``velocity = (excess [rad/s],
      joint index, time [s])`` measured by the caller on the simulated joint velocities;
    * the collision security distance ``d_s`` when collision avoidance was on: the smallest
      distance (``meta['min_collision_distance_m']``) below ``min(d_s, d(0)) - tol`` (a pair
      that starts inside ``d_s`` is held from getting closer, not pushed out).

    The acceleration limit is reported (``max_accel_excess``) but not failed on: it is no
    URDF limit, the commands keep it by construction (the controller's box), and a simulated
    servo's own transient passes it in a clean run (5.46 rad/s^2 executed under a 5 rad/s^2
    limit, ``mgddf sim --accel-max 5``).
    """
    names = traj.joint_names
    lim = excess(traj.q, traj.q_min, traj.q_max)
    if lim.size and lim.max() > position_tol:
        k, j = np.unravel_index(int(np.argmax(lim)), lim.shape)
        side = "upper" if traj.q[k, j] > traj.q_max[j] else "lower"
        return (f"joint {names[j]} passed its {side} URDF position limit by "
                f"{lim[k, j]:.3g} rad ({np.degrees(lim[k, j]):.3g} deg) at t = {traj.t[k]:.4g} s "
                f"(tolerance {position_tol:g} rad)")
    if velocity is None and len(traj.t) > 1:
        with np.errstate(over="ignore", invalid="ignore"):
            v = np.abs(np.diff(traj.q, axis=0)) / np.diff(traj.t)[:, None]
        over = np.nan_to_num(v - traj.qd_max, nan=0.0)
        k, j = np.unravel_index(int(np.argmax(over)), over.shape)
        velocity = (float(over[k, j]), int(j), float(traj.t[k]))
    if velocity is not None and velocity[0] > velocity_tol:
        ex, j, t = velocity
        return (f"joint {names[j]} passed its URDF velocity limit {traj.qd_max[j]:.4g} rad/s by "
                f"{ex:.3g} rad/s at t = {t:.4g} s (tolerance {velocity_tol:g} rad/s)")
    meta = traj.meta
    d, d_s = meta.get("min_collision_distance_m"), meta.get("security_distance")
    if meta.get("collision") and d is not None and d_s is not None:
        floor = min(float(d_s), float(meta.get("start_collision_distance_m") or d_s))
        if d < floor - distance_tol:
            where = meta.get("min_collision_pair") or "a pair"
            when = meta.get("min_collision_time_s")
            at = f" at t = {when:.4g} s" if when is not None else ""
            return (f"collision pair {where} came to {d * 1e3:.4g} mm{at}, "
                    f"{(floor - d) * 1e3:.3g} mm inside the security distance d_s = "
                    f"{float(d_s) * 1e3:g} mm (tolerance {distance_tol * 1e3:g} mm)")
    return None


def robot_from_trajectory(traj: Trajectory, package_dirs: Sequence[str | Path] = (),
                          base: str | Path | None = None) -> DualArm:
    """Rebuild the :class:`.DualArm` of a recorded run from its meta (urdf, frames, posture,
    torso joints).

    Locked joints take ``meta["posture"]`` (joint name -> value) when the record has one, else
    their neutral value. A relative URDF path that does not exist is also tried relative to
    ``base`` (the trajectory file's folder).
    """
    meta = traj.meta
    missing = [k for k in ("urdf", "left_frame", "right_frame") if not meta.get(k)]
    if missing:
        raise RecordError(f"the trajectory's meta lacks {', '.join(missing)}; it was not "
                          f"written by `mgddf run --out` (or is from an older version)")
    dirs = [str(p) for p in package_dirs] + [str(p) for p in meta.get("package_dirs", [])]
    urdf = Path(meta["urdf"])
    if not urdf.is_file() and not urdf.is_absolute() and base is not None:
        urdf = Path(base) / urdf
    torso = meta.get("torso") or "off"  # the torso joints the run controlled (none: off)
    if not (isinstance(torso, list) and all(isinstance(j, str) for j in torso)):
        torso = "off"
    robot = DualArm(urdf, meta["left_frame"], meta["right_frame"],
                    posture=meta.get("posture") or None, package_dirs=dirs, torso=torso)
    if list(robot.joint_names) != list(traj.joint_names):
        raise RecordError(f"the robot rebuilt from {meta['urdf']!r} has joints "
                          f"{robot.joint_names}, the trajectory {traj.joint_names}; replay it "
                          f"with the same URDF")
    return robot
