"""The record of a planner run, its ``.npz`` file format and its metrics.

Arrays (K steps, n joints; ``t`` has K + 1 samples, the last one after the final step):

=================  ===========  ========================================================
name               shape        meaning
=================  ===========  ========================================================
``t``              (K+1,)       time [s]
``q``              (K+1, n)     joint positions [rad]
``qd``             (K, n)       joint velocities commanded at step k [rad/s]
``qd_lower/upper`` (K, n)       velocity box zeta-, zeta+ handed to the QP [rad/s]
``limit_lower/..`` (K+1, n)     moving limits L-(t), L+(t) of the method [rad]
``band_lower/..``  (K+1, n)     GDDF gesture band Theta_set(t) of eq. (18) [rad]
``p_des``          (K+1, 2, 3)  desired hand positions (left, right) [m]
``p_act``          (K+1, 2, 3)  actual hand positions [m]
``relaxed``        (K,)         True where the tracking equality was relaxed
``budget_hit``     (K,)         True where the step returned its fallback command (optional)
``step_us``        (K,)         wall time of each step [us]
``R_des``          (K+1,2,3,3)  the hands' target rotations, world frame (optional)
``R_act``          (K+1,2,3,3)  the hands' actual rotations, world frame (optional)
``relaxed_tasks``  (K,)         bits of the relaxed tasks (:data:`RELAXED_TASK_BITS`; optional)
``q_min/q_max``    (n,)         URDF position limits [rad]
``qd_max``         (n,)         URDF velocity limits [rad/s]
``joint_names``    (n,)         joint names, left arm first
``meta``           ()           JSON string: robot, urdf, frames, method, scheme, params
=================  ===========  ========================================================
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .exceptions import MGDDFError
from .objectives.orientation import rotation_angle_deg
from .objectives.relative import relative_pose

if TYPE_CHECKING:
    from .robot import DualArm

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

    def save(self, path: str | Path) -> Path:
        """Write the record to ``path`` (``.npz``, uncompressed arrays named as above)."""
        path = Path(path)
        arrays = {f.name: getattr(self, f.name) for f in fields(self)
                  if f.name not in ("joint_names", "meta") and getattr(self, f.name) is not None}
        np.savez(path, joint_names=np.array(self.joint_names), meta=json.dumps(self.meta),
                 **arrays)
        return path if path.suffix == ".npz" else path.with_name(path.name + ".npz")

    @classmethod
    def load(cls, path: str | Path) -> Trajectory:
        """Read a record written by :meth:`save`."""
        path = Path(path)
        if not path.is_file():
            raise MGDDFError(f"trajectory file {str(path)!r} does not exist; check the path")
        try:
            with np.load(path, allow_pickle=False) as z:
                kw = {f.name: z[f.name] for f in fields(cls)
                      if f.name not in ("joint_names", "meta") + OPTIONAL or f.name in z.files}
                kw["joint_names"] = [str(s) for s in z["joint_names"]]
                kw["meta"] = json.loads(str(z["meta"]))
        except (KeyError, ValueError, OSError, TypeError, AttributeError, EOFError,
                zipfile.BadZipFile) as exc:
            raise MGDDFError(f"{str(path)!r} is not an mgddf trajectory file ({exc}); write one "
                             f"with `mgddf run --out FILE.npz`") from exc
        return cls(**kw)

    def metrics(self) -> Metrics:
        return compute_metrics(self)


@dataclass
class Metrics:
    """Run metrics. Angles in degrees, positions in metres, velocities in rad/s.

    max_limit_excess_deg: max over time and joints of how far ``q`` went outside the URDF limits.
    max_band_excess_deg: the same against the GDDF band ``Theta_set(t)`` of eq. (18), which is
        the reference for every method so that methods compare on one scale.
    band_excess_deg_by_joint: joint name -> its band excess.
    max_margin_excess_deg: the same against the method's own moving limits ``L(t)`` (for MGDDF
        the margined band): how far the joints trail the limit they are steered towards.
    max_tracking_error_m, rms_tracking_error_m: over time and both hands.
    relaxed_steps: steps whose tracking equality was relaxed to keep the bounds.
    budget_hits: steps that returned the fallback command (time or iteration budget used up).
    relaxed_position_steps, relaxed_relative_steps, relaxed_orientation_steps: steps in which
        that task's equality was relaxed (None for a record without ``relaxed_tasks``).
    max_orientation_error_deg: max over time and both hands of the angle of ``R_des R_act^T``,
        the hand's rotation away from its target (start orientation or waypoints) [deg];
        measured whether the orientation task is on or off (off: the drift).
    max_relative_error_m, max_relative_error_deg: max over time of how far the left hand's
        pose in the right hand's frame (``p_rel = R_r^T (p_l - p_r)``, ``R_rel = R_r^T R_l``)
        moved from its start value: ``|p_rel - p_rel(0)|`` [m] and the angle of
        ``R_rel R_rel(0)^T`` [deg]. The three are None for a record without ``R_act``.
    max_accel: max over steps and joints of the executed command's change ``|qd_k - qd_{k-1}|
        / dt`` [rad/s^2] (``qd_{-1} = 0``: the run starts at rest); None for a record that
        keeps every k-th sample only.
    max_accel_excess: how far that went past the run's acceleration limit [rad/s^2] (0 when
        it has none).
    median_step_us: median wall time of a planner step [us].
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
    )


def summary(traj: Trajectory) -> dict:
    """The JSON object of ``mgddf run --json``: the run's set-up and its metrics."""
    meta = traj.meta
    out = {k: meta.get(k) for k in ("robot", "urdf", "left_frame", "right_frame", "method",
                                    "scheme", "solver", "rho", "N", "kappa", "nu", "dt",
                                    "duration", "orientation", "relative")}
    out.update(traj.metrics().to_dict())
    out.update({k: meta.get(k) for k in ("min_collision_distance_m", "collision_pairs",
                                         "collision_active_steps")})
    return out
