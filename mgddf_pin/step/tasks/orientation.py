"""Both hands' orientations as three rows per hand (six rows), hard or soft.

For each hand ``h`` (left first) with world rotation ``R_h(q)`` and target ``R_d,h(t)``::

    J_w,h(q) qd = omega_d,h(t) + K log3(R_d,h(t) R_h(q)^T)                       (rad/s)

``J_w,h`` (3, n) [1/s per rad/s, i.e. dimensionless]: the angular rows of the hand frame's
LOCAL_WORLD_ALIGNED Jacobian, so ``J_w qd`` is the hand's angular velocity in the world frame;
``omega_d`` [rad/s] the target's angular velocity in the world frame; ``K`` [1/s] the feedback
gain (``PlannerConfig.gain``, as for the positions); ``log3`` the SO(3) logarithm
(``pin.log3``: the rotation vector [rad], axis times angle, angle in [0, pi]). The error
``e = log3(R_d R^T)`` is the rotation, in world axes, that takes the hand to its target; with
``R_dot = [omega] R`` its rate is ``e_dot = omega_d - omega`` near ``e = 0``, so an exactly met
row gives ``e_dot = -K e``, as for the positions (``tests/test_orientation.py`` checks the sign
and the frame by finite differences).

Modes (``PlannerConfig.orientation``): ``"hard"`` puts the six rows into the step's equality
``A qd = b`` with priority 2 (relaxed first: the controller turns them into a penalty when the
equalities cannot all be met inside the box); with the hands' positions it is each hand's full
6-D pose equality. ``"soft"`` (``soft = True``) adds ``weight / 2 ||A qd - b||^2`` to the
step's cost instead (``PlannerConfig.orientation_weight``, relative to the scheme's
``1/2 qd^T M qd``); it never makes a step fail. ``"off"``: no task (the default).

Targets: by default each hand holds its start orientation (stored at ``reset``). A target
function ``f(t) -> (R_d (2, 3, 3), omega_d (2, 3) [rad/s])`` (:meth:`.set_target`; e.g.
:meth:`OrientationPath.sample`) gives moving targets. :class:`OrientationPath` interpolates
waypoint orientations with slerp, timed by the minimum-jerk blend of the position path
(:class:`~mgddf_pin.maths.hand_paths.HandPath`), so both move together and stop at every waypoint.

The task reads the hand frames' placements and the joint Jacobians from ``robot.data`` after
the controller's position task has computed them at the step's ``q`` (it is written after it).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import pinocchio as pin

from ...exceptions import TaskError
from ...model.robot import DualArm
from .base import is_soft

ORIENTATION_MODES = ("off", "soft", "hard")  # PlannerConfig.orientation / .relative values

Target = Callable[[float], tuple[np.ndarray, np.ndarray]]  # t -> (R_d (2,3,3), omega_d (2,3))


# ---------------------------------------------------------------------- rotations
def rotation_from_rpy_deg(rpy: Sequence[float]) -> np.ndarray:
    """Rotation matrix (3, 3) of roll, pitch, yaw [deg] about the fixed x, y, z axes:
    ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (URDF's ``rpy`` convention, ``pin.rpy.rpyToMatrix``)."""
    r, p, y = np.radians(np.asarray(rpy, float))
    return np.array(pin.rpy.rpyToMatrix(float(r), float(p), float(y)))


def rotation_from_quat(wxyz: Sequence[float]) -> np.ndarray:
    """Rotation matrix (3, 3) of the quaternion ``[w, x, y, z]`` (normalised here; any
    non-zero length)."""
    w, x, y, z = np.asarray(wxyz, float)
    norm = float(np.sqrt(w * w + x * x + y * y + z * z))
    if not np.isfinite(norm) or norm < 1e-12:
        raise TaskError(f"quaternion {list(wxyz)!r} has length {norm:g}; give [w, x, y, z] "
                        f"with a non-zero length")
    return np.array(pin.Quaternion(w / norm, x / norm, y / norm, z / norm).toRotationMatrix())


def rotation_angle_deg(R_err: np.ndarray) -> np.ndarray:
    """Angle [deg] of rotation matrices ``R_err`` (..., 3, 3): ``|log3(R_err)|``, in [0, 180]
    (computed from the trace, clipped, so rounding never gives NaN)."""
    tr = np.trace(R_err, axis1=-2, axis2=-1)
    return np.degrees(np.arccos(np.clip(0.5 * (tr - 1.0), -1.0, 1.0)))


def hand_rotations(robot: DualArm, q: np.ndarray) -> np.ndarray:
    """World rotations (2, 3, 3) of the left and right hand frames at posture ``q`` (n,)."""
    pin.framesForwardKinematics(robot.model, robot.data, robot.configuration(q))
    d = robot.data
    return np.stack([d.oMf[robot.left_frame_id].rotation, d.oMf[robot.right_frame_id].rotation])


# ---------------------------------------------------------------------- targets
class OrientationPath:
    """Both hands' target orientations through waypoints, slerp-interpolated.

    times: (K,) strictly increasing [s], ``times[0] = 0`` (the position path's waypoint
    times); rotations: (K, 2, 3, 3) world rotations at the waypoints, left hand then right.
    Between waypoints ``k`` and ``k + 1``, with ``s = (t - t_k) / (t_{k+1} - t_k)`` and the
    minimum-jerk blend ``h(s) = 10 s^3 - 15 s^4 + 6 s^5`` of the positions::

        R_d(t)     = R_k exp(h(s) w_k),      w_k = log3(R_k^T R_{k+1})   (slerp, body axes)
        omega_d(t) = h'(t) R_k w_k           [rad/s], world axes

    (``R_k w_k`` is the rotation axis in world axes, fixed along the segment). Past the last
    time the last rotation is held with ``omega_d = 0``.
    """

    def __init__(self, times: Sequence[float], rotations: np.ndarray) -> None:
        times = np.asarray(times, float)
        R = np.asarray(rotations, float)
        if times.ndim != 1 or times.size < 2 or times[0] != 0 or np.any(np.diff(times) <= 0):
            raise TaskError("orientation waypoint times must start at 0 s and increase")
        if R.shape != (times.size, 2, 3, 3) or not np.isfinite(R).all():
            raise TaskError(f"orientation waypoints have shape {R.shape}; expected "
                            f"({times.size}, 2, 3, 3) finite rotation matrices")
        self.times, self.rotations = times, R
        # w_k per segment and hand (body axes) and R_k w_k (world axes)
        self._w = np.array([[pin.log3(R[k, h].T @ R[k + 1, h]) for h in range(2)]
                            for k in range(times.size - 1)])
        self._w_world = np.einsum("khij,khj->khi", R[:-1], self._w)
        self._R = np.empty((2, 3, 3))
        self._omega = np.zeros((2, 3))

    @property
    def duration(self) -> float:
        return float(self.times[-1])

    def _segment(self, t: float) -> tuple[int, float, float]:
        times = self.times
        k = int(np.clip(np.searchsorted(times, t, side="right") - 1, 0, times.size - 2))
        T = times[k + 1] - times[k]
        s = min(max((t - times[k]) / T, 0.0), 1.0)
        h = s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)
        dh = 30.0 * s * s * (1.0 - s) * (1.0 - s) / T if 0.0 <= t <= times[-1] else 0.0
        return k, h, dh

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """``(R_d (2, 3, 3), omega_d (2, 3) [rad/s])`` at time ``t`` [s] (buffers reused: copy
        what you keep). The target function of :meth:`HandOrientationTask.set_target`."""
        k, h, dh = self._segment(float(t))
        for hand in range(2):
            self._R[hand] = self.rotations[k, hand] @ pin.exp3(h * self._w[k, hand])
        np.multiply(self._w_world[k], dh, out=self._omega)
        return self._R, self._omega

    def sample_many(self, t: np.ndarray) -> np.ndarray:
        """Target rotations (T, 2, 3, 3) at times ``t`` (T,) [s] (new array)."""
        out = np.empty((len(t), 2, 3, 3))
        for i, ti in enumerate(np.asarray(t, float)):
            out[i] = self.sample(float(ti))[0]
        return out


# ---------------------------------------------------------------------- the task
class HandOrientationTask:
    """Both hands' orientation rows (6: left angular xyz, right angular xyz), hard or soft.

    robot; gain: K [1/s]; mode: ``"hard"`` (equality rows, priority 2) or ``"soft"`` (cost
    rows, ``weight``); target: optional target function (see the module doc); without it each
    hand holds its orientation at ``reset``.
    """

    name = "orientation"
    rows = 6
    priority = 2

    def __init__(self, robot: DualArm, gain: float, mode: str = "hard", weight: float = 1.0,
                 target: Target | None = None) -> None:
        self.robot = robot
        self.gain = float(gain)
        self.soft = is_soft(mode, "orientation")
        self.weight = float(weight)
        self.R_des = np.tile(np.eye(3), (2, 1, 1))  # the held target [rotation matrices]
        self._zero = np.zeros((2, 3))
        self._target = target
        self._A: np.ndarray | None = None
        self._b: np.ndarray | None = None
        m, d = robot.model, robot.data
        fids = (robot.left_frame_id, robot.right_frame_id)
        self._cols = None if robot._identity else robot._idx_v
        self._args = [(m, d, fid, pin.LOCAL_WORLD_ALIGNED) for fid in fids]
        # R^T of each hand: transposed views of Pinocchio's placements, refreshed by every
        # updateFramePlacements of robot.data
        self._RT = [d.oMf[fid].rotation.T for fid in fids]
        self._E = np.zeros((2, 3, 3))  # R_d R^T per hand

    def set_target(self, target: Target | None) -> None:
        """Follow ``target(t) -> (R_d (2, 3, 3), omega_d (2, 3) [rad/s])``; None: hold the
        start orientation."""
        self._target = target

    def bind(self, A: np.ndarray, b: np.ndarray) -> None:
        self._A, self._b = A, b
        self._rows = [(A[3 * h:3 * h + 3], b[3 * h:3 * h + 3]) for h in (0, 1)]

    def reset(self, q0: np.ndarray) -> None:
        """Store the hands' orientations at ``q0`` [rad] as the held target."""
        self.R_des[...] = hand_rotations(self.robot, q0)

    def target(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """The target ``(R_d (2, 3, 3), omega_d (2, 3) [rad/s])`` at time ``t`` [s]."""
        if self._target is None:
            return self.R_des, self._zero
        return self._target(t)

    def write(self, t: float, q: np.ndarray) -> None:
        """Rows ``J_w qd = omega_d + K log3(R_d R^T)`` (module doc) at ``t`` [s], ``q`` [rad],
        from the kinematics already in ``robot.data``."""
        held = self._target is None
        R_des, omega = (self.R_des, None) if held else self._target(t)
        K, E, cols = self.gain, self._E, self._cols
        gfj, log3, matmul, multiply = pin.getFrameJacobian, pin.log3, np.matmul, np.multiply
        for h in (0, 1):
            A_h, b_h = self._rows[h]
            matmul(R_des[h], self._RT[h], out=E[h])
            multiply(log3(E[h]), K, out=b_h)
            if not held:
                b_h += omega[h]
            J = gfj(*self._args[h])
            A_h[...] = J[3:] if cols is None else J[3:, cols]
