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
