"""Acceleration limits with position bounds that stay viable in discrete time (issue 14).

The box of the step is :class:`mgddf_pin.maths.viability.ViableBox`: the acceleration box
``qd_prev +- a_max dt``, the velocity limits, the URDF viability bound (the joint can still
brake to a stop before its URDF limit, Del Prete 2018) -- the *hard* part, whose guarantee is
proved there -- and then eq. (34)'s moving-limit box with its own braking bound, projected onto
the hard part. Where the moving band closes faster than the joint can brake the band is
*conceded* for that step (counted in ``AccelerationLimit.conceded_steps``): the command is
the hard box's point nearest the band, and the URDF limits still hold.

With this limit the controller's box is this one object: it replaces the velocity limit and
the moving-limit box of the default stack (it contains both), reading ``L(t)`` from the
controller's :class:`~mgddf_pin.step.limits.gesture.GestureLimit`.
"""

from __future__ import annotations

import numpy as np

from ...maths.viability import ViableBox, check_viable, validate_viability_params, viable_box_into
from .gesture import GestureLimit


class AccelerationLimit:
    """Box limit under ``|qd_k - qd_{k-1}| <= a_max dt``, viable w.r.t. the URDF limits.

    gesture: the moving limits ``L(t)``; q_min, q_max (n,) [rad]; qd_max (n,) [rad/s]; a_max
    (n,) [rad/s^2]; dt [s]; nu [1/s] (eq. 34); names: joint names (error messages).
    """

    name = "acceleration"

    def __init__(self, gesture: GestureLimit, q_min: np.ndarray, q_max: np.ndarray,
                 qd_max: np.ndarray, a_max: np.ndarray, dt: float, nu: float,
                 names: list[str] | None = None) -> None:
        n = np.asarray(q_min).shape[0]
        self.gesture = gesture
        self.q_min, self.q_max = np.asarray(q_min, float), np.asarray(q_max, float)
        self.qd_max = np.asarray(qd_max, float)
        self.a_max = np.broadcast_to(np.asarray(a_max, float), (n,)).copy()
        self.dt, self.nu, self.names = float(dt), float(nu), names
        validate_viability_params(self.q_min, self.q_max, self.qd_max, self.a_max, self.dt,
                                  self.nu, names)
        self._box = ViableBox(n)
        self._L = np.empty((2, n))
        b = self._box  # the compiled box's arguments after (q, qd_prev), bound once
        self._args = (self._L[0], self._L[1], self.q_min, self.q_max, self.qd_max, self.a_max,
                      self.dt, self.nu)
        self._scratch = (b.hard_lo, b.hard_hi, b.soft_lo, b.soft_hi, b.band_conceded)
        self._out: np.ndarray | None = None  # the last box buffer and its rows
        self._out_rows: tuple = ()
        self._qd_prev = np.zeros(n)
        self.conceded_steps = 0
        self.conceded_joints = np.zeros(n, bool)

    def reset(self, q0: np.ndarray, qd0: np.ndarray) -> None:
        """Start state ``(q0, qd0)``; raises a one-line ParameterError if it cannot stop
        before a URDF limit with ``a_max`` (it would cross it whatever the controller does)."""
        check_viable(q0, qd0, self.q_min, self.q_max, self.a_max, self.dt, self.names)
        self._qd_prev[...] = qd0
        self.conceded_steps = 0
        self.conceded_joints[...] = False

    def box(self, t: float, q: np.ndarray, out: np.ndarray) -> None:
        """:class:`~mgddf_pin.maths.viability.ViableBox`'s box (its compiled
        :func:`~mgddf_pin.maths.viability.viable_box_into`) at ``q`` [rad] into ``out`` (2, n)."""
        self.gesture.limits_into(t, self._L)
        if out is not self._out:  # its rows, made once per buffer
            self._out, self._out_rows = out, (out[0], out[1])
        viable_box_into(q, self._qd_prev, *self._args, *self._out_rows, *self._scratch)

    def commit(self, qd: np.ndarray) -> None:
        self._qd_prev[...] = qd
        conceded = self._box.band_conceded
        if conceded.any():
            self.conceded_steps += 1
            self.conceded_joints |= conceded
