"""The two-hand relative task: the left hand's pose in the right hand's frame, held (6 rows).

With world placements ``(R_l, p_l)``, ``(R_r, p_r)`` of the hand frames, the relative pose is::

    p_rel = R_r^T (p_l - p_r)      [m]     the left hand seen from the right hand
    R_rel = R_r^T R_l                      the left hand's rotation in the right hand's axes

(for a ball held between the palms: its width and the palms' facing). The task keeps it at its
value at :meth:`RelativePoseTask.reset` (the start), ``(p_rel0, R_rel0)``::

    J_rel(q) qd = K [ p_rel0 - p_rel ;  log3(R_rel0 R_rel^T) ]          (m/s; rad/s)

Jacobian (rows in the right hand's axes), from the hands' LOCAL_WORLD_ALIGNED Jacobians
``J_h = [Jv_h; Jw_h]`` and ``d = p_l - p_r``::

    d/dt p_rel = R_r^T (v_l - v_r - omega_r x d)   ->  J_p = R_r^T (Jv_l - Jv_r + [d]x Jw_r)
    omega_rel  = R_r^T (omega_l - omega_r)          ->  J_w = R_r^T (Jw_l - Jw_r)

(``omega_rel`` is the left-multiplied rate, ``R_rel_dot = [omega_rel] R_rel``, so as for
:mod:`~mgddf_pin.step.tasks.orientation` an exactly met row gives ``e_dot = -K e``). The same
Jacobian follows from the LOCAL Jacobians and the adjoint of ``T_rel = T_r^-1 T_l``: the body
twist of ``T_rel`` is ``J_l^L qd - Ad(T_rel^-1) J_r^L qd`` and ``J_rel = diag(R_rel, R_rel)``
times it; ``tests/test_orientation.py`` checks both forms and finite differences.

Modes (``PlannerConfig.relative``): ``"hard"``: equality rows, priority 1 (relaxed after the
orientation rows, before the positions). ``"soft"``: the cost ``weight / 2 ||A qd - b||^2``
(``PlannerConfig.relative_weight``). Hard relative and hard orientation together over-determine
the hands' rotations (the relative rotation follows from the two orientations); use one of
them hard, the other soft or off.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from ...model.robot import DualArm
from .base import is_soft


def relative_pose(p: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(p_rel (..., 3) [m], R_rel (..., 3, 3))`` of hand positions ``p`` (..., 2, 3) and
    rotations ``R`` (..., 2, 3, 3), left hand first (module doc)."""
    RrT = np.swapaxes(R[..., 1, :, :], -1, -2)
    p_rel = np.einsum("...ij,...j->...i", RrT, p[..., 0, :] - p[..., 1, :])
    return p_rel, RrT @ R[..., 0, :, :]


class RelativePoseTask:
    """The left hand's pose in the right hand's frame held at its start value (6 rows:
    relative position xyz [m/s], relative rotation xyz [rad/s], right-hand axes).

    robot; gain: K [1/s]; mode: ``"hard"`` (priority 1) or ``"soft"`` (cost, ``weight``).
    """

    name = "relative"
    rows = 6
    priority = 1

    def __init__(self, robot: DualArm, gain: float, mode: str = "hard", weight: float = 1.0
                 ) -> None:
        self.robot = robot
        self.gain = float(gain)
        self.soft = is_soft(mode, "relative")
        self.weight = float(weight)
        self.p_rel0 = np.zeros(3)       # [m]
        self.R_rel0 = np.eye(3)
        self._A: np.ndarray | None = None
        self._b: np.ndarray | None = None
        self._cols = None if robot._identity else robot._idx_v
        m, d, lwa = robot.model, robot.data, pin.LOCAL_WORLD_ALIGNED
        self._args = ((m, d, robot.left_frame_id, lwa), (m, d, robot.right_frame_id, lwa))
        self._dx = np.zeros((3, 3))     # [d]x
        self._tmp = np.zeros((3, robot.n))

    def bind(self, A: np.ndarray, b: np.ndarray) -> None:
        self._A, self._b = A, b

    def reset(self, q0: np.ndarray) -> None:
        """Store the relative pose at ``q0`` [rad] as the held target."""
        robot = self.robot
        pin.framesForwardKinematics(robot.model, robot.data, robot.configuration(q0))
        d = robot.data
        Tl, Tr = d.oMf[robot.left_frame_id], d.oMf[robot.right_frame_id]
        self.p_rel0[...] = Tr.rotation.T @ (Tl.translation - Tr.translation)
        self.R_rel0[...] = Tr.rotation.T @ Tl.rotation

    def current(self) -> tuple[np.ndarray, np.ndarray]:
        """``(p_rel, R_rel)`` at the kinematics in ``robot.data`` (new arrays)."""
        d, robot = self.robot.data, self.robot
        Tl, Tr = d.oMf[robot.left_frame_id], d.oMf[robot.right_frame_id]
        return Tr.rotation.T @ (Tl.translation - Tr.translation), Tr.rotation.T @ Tl.rotation

    def write(self, t: float, q: np.ndarray) -> None:
        """Rows ``J_rel qd = K [p_rel0 - p_rel; log3(R_rel0 R_rel^T)]`` (module doc) from the
        kinematics already in ``robot.data``."""
        robot, A, b, K = self.robot, self._A, self._b, self.gain
        d = robot.data
        Tl, Tr = d.oMf[robot.left_frame_id], d.oMf[robot.right_frame_id]
        RrT = Tr.rotation.T
        dv = Tl.translation - Tr.translation
        Jl = pin.getFrameJacobian(*self._args[0])
        Jr = pin.getFrameJacobian(*self._args[1])
        if self._cols is not None:
            Jl, Jr = Jl[:, self._cols], Jr[:, self._cols]
        dx = self._dx
        dx[0, 1], dx[0, 2], dx[1, 2] = -dv[2], dv[1], -dv[0]
        dx[1, 0], dx[2, 0], dx[2, 1] = dv[2], -dv[1], dv[0]
        tmp = self._tmp
        np.matmul(dx, Jr[3:], out=tmp)
        tmp += Jl[:3]
        tmp -= Jr[:3]
        np.matmul(RrT, tmp, out=A[:3])
        np.subtract(Jl[3:], Jr[3:], out=tmp)
        np.matmul(RrT, tmp, out=A[3:])
        b[:3] = K * (self.p_rel0 - RrT @ dv)
        b[3:] = K * pin.log3(self.R_rel0 @ (Tr.rotation.T @ Tl.rotation).T)
