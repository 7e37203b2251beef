"""The joints' velocity limits as a box limit: ``-qd_max <= qd <= qd_max`` [rad/s]."""

from __future__ import annotations

import numpy as np


class VelocityLimit:
    """Constant box ``[-qd_max, qd_max]`` (n,) [rad/s], from the URDF (``DualArm.qd_max``)."""

    name = "velocity"
    constant = True  # the same box every step (the controller keeps it)
    stateless = True  # no commit needed

    def __init__(self, qd_max: np.ndarray) -> None:
        qd_max = np.asarray(qd_max, float)
        self._box = np.stack([-qd_max, qd_max])

    def reset(self, q0: np.ndarray, qd0: np.ndarray) -> None:
        pass

    def box(self, t: float, q: np.ndarray, out: np.ndarray) -> None:
        out[...] = self._box

    def commit(self, qd: np.ndarray) -> None:
        pass
