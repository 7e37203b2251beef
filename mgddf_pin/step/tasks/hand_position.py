"""Both hands' positions as six equality rows (paper eq. (32))::

    J(q) qd = pd_dot(t) + K (p_d(t) - f(q))

``f(q)`` (6,) [m]: left then right hand position in the world frame; ``J(q)`` (6, n) [m/rad]:
their LOCAL_WORLD_ALIGNED translation Jacobians; ``p_d``, ``pd_dot`` the target position [m]
and velocity [m/s] set each step (:meth:`~.set_target`); ``K`` the feedback
gain [1/s]. With ``K dt <= 1`` the discrete feedback ``e_{k+1} = (1 - K dt) e_k`` of an exactly
met equality shrinks the error without overshoot (``PlannerConfig.validate``).

Our addition: before a relaxed solve (the equality could not be met) each hand's right-hand side
is shortened to at most ``max_speed`` (default ``MAX_HAND_SPEED``, 10 m/s) along its own
direction (:meth:`HandPositionTask.shorten`). No arm of ours moves a hand that fast, so a
reachable target is unaffected (the ball catch's ``b`` is a few cm/s); an absurd target (1e9 m
away) then gives a relaxed QP with a fast but finite target velocity, well scaled, whose solve
time is bounded (README, "Bounded cost").
"""

from __future__ import annotations

import numpy as np

from ...maths.kernels import hand_rhs, shorten_hands
from ...model.robot import DualArm

MAX_HAND_SPEED = 10.0  # [m/s] cap on each hand's b: faster than any arm; keeps the QP scaled


class HandPositionTask:
    """The two hand-position equalities (6 rows), priority 0 (relaxed last)."""

    name = "position"
    rows = 6
    priority = 0

    def __init__(self, robot: DualArm, gain: float, max_speed: float = MAX_HAND_SPEED) -> None:
        self.robot = robot
        self._gain = float(gain)
        self.max_speed = float(max_speed)
        # [p_d | pd_dot | f(q)] (18,): b = pd_dot + K (p_d - f) from it (compiled.kernels)
        self._y = np.zeros(18)
        self.p_des = self._y[:6]      # target positions [m], left xyz then right xyz
        self.v_des = self._y[6:12]    # target velocities [m/s]
        self.p_act = self._y[12:]     # hand positions at the last step's q [m]
        self._A: np.ndarray | None = None
        self._b: np.ndarray | None = None

    def bind(self, A: np.ndarray, b: np.ndarray) -> None:
        self._A, self._b = A, b
        self._kin = self.robot.kinematics_into(self.p_act, A)

    def reset(self, q0: np.ndarray) -> None:
        pass

    def write(self, t: float, q: np.ndarray) -> None:
        self._kin(q)  # f(q) into p_act, J(q) into A
        hand_rhs(self._y, self._gain, self._b)  # pd_dot + K (p_d - f)

    @property
    def gain(self) -> float:
        """The feedback gain K [1/s], fixed at construction (the fused step reads it once)."""
        return self._gain

    def shorten(self) -> None:
        """Shorten each hand's ``b`` to at most ``max_speed`` [m/s] (before a relaxed solve;
        ``kernels.shorten_hands``, which the fused step's relaxation calls too)."""
        shorten_hands(self._b, self.max_speed)
