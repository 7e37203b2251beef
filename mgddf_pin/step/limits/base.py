"""What a limit hands the control step: a velocity box, in priority order.

A *box limit* writes its own box ``out`` (2, n) [rad/s] (row 0 lower, row 1 upper) for the
step at time ``t`` [s] and measured posture ``q`` [rad]. The controller intersects the boxes in
the order of its limit list, highest priority first: the first box is taken as it is, every
later one is *projected* onto the box so far (``clip(box_i, lo, hi)``). Where two boxes
overlap that is their intersection; where they do not, the lower-priority box collapses onto the
nearest end of the higher-priority one, so the result is always ordered and the higher
priority always holds. (Eq. (34) of the paper is exactly the moving-limit box projected onto
the velocity limits.)

A limit that keeps state between steps (the acceleration limit keeps the previous command)
gets ``reset(q0, qd0)`` at the start of a run and ``commit(qd)`` with the command of every step
that was accepted; a rejected step never reaches ``commit``.

A *row limit* (:class:`RowLimit`) writes general inequality rows ``C qd >= l`` instead of a box:
a fixed number ``rows`` of them (its maximum, e.g. one per candidate collision pair), into the
views ``C_rows`` (rows, n) and ``l_rows`` (rows,) it is handed each step; a row that does not
apply this step is a zero row with ``l = -1e30``. The rows stay hard when the step relaxes its
equality tasks (the collision dampers of :mod:`mgddf_pin.step.limits.collision`).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np


class BoxLimit(Protocol):
    """A limit contributing a velocity box (2, n) [rad/s]."""

    name: str

    def reset(self, q0: np.ndarray, qd0: np.ndarray) -> None:
        """Start of a run: posture ``q0`` [rad], velocity ``qd0`` [rad/s]."""
        ...

    def box(self, t: float, q: np.ndarray, out: np.ndarray) -> None:
        """Write this limit's raw box for time ``t`` [s] and posture ``q`` into ``out`` (2, n)."""
        ...

    def commit(self, qd: np.ndarray) -> None:
        """The command ``qd`` (n,) [rad/s] the step returned."""
        ...


class RowLimit(Protocol):
    """A limit contributing ``rows`` inequality rows ``C qd >= l`` [m/s for the dampers]."""

    name: str
    rows: int

    def reset(self, q0: np.ndarray, qd0: np.ndarray) -> None:
        """Start of a run: posture ``q0`` [rad], velocity ``qd0`` [rad/s]."""
        ...

    def write(self, t: float, q: np.ndarray, C_rows: np.ndarray, l_rows: np.ndarray) -> None:
        """Write the rows for time ``t`` [s] and posture ``q`` into ``C_rows``, ``l_rows``
        (after the tasks' rows of the same step: the robot's kinematics are at ``q``)."""
        ...

    def commit(self, qd: np.ndarray) -> None:
        """The command ``qd`` (n,) [rad/s] the step returned."""
        ...
