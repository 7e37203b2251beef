"""What a task hands the control step: equality rows ``A qd = b``, with a priority.

An *equality task* owns ``rows`` consecutive rows of the step's equality ``A qd = b``; each
step it writes them into the views it was bound to (``bind(A_rows, b_rows)``). When the rows of
all tasks cannot be met inside the box, the step relaxes them in order of ``priority``: the
task with the largest number first (its rows become the penalty ``w/2 ||A_i qd - b_i||^2``),
then the next, until the QP is solvable. The hands' positions are priority 0, relaxed last.

A *soft* task (``soft = True``) owns rows of the cost instead: each step adds
``weight / 2 ||A_i qd - b_i||^2`` (``weight`` read once, at the controller's construction) to
the scheme's ``1/2 qd^T M qd + c^T qd``; soft rows are never relaxed, they are costs already.

Tasks read the robot's kinematics from ``robot.data`` after the controller's kinematics call
of the step (joint Jacobians and frame placements at the measured ``q``).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from ...exceptions import TaskError


def is_soft(mode: str, task: str) -> bool:
    """``mode`` of a task that can be hard rows or a soft cost: True for ``"soft"``, False for
    ``"hard"``; anything else is a :class:`.TaskError` naming ``task``."""
    if mode not in ("soft", "hard"):
        raise TaskError(f"{task} task mode = {mode!r}; choose soft or hard")
    return mode == "soft"


class EqualityTask(Protocol):
    """A task contributing ``rows`` equality rows."""

    name: str
    rows: int
    priority: int

    def bind(self, A: np.ndarray, b: np.ndarray) -> None:
        """Take the views ``A`` (rows, n) and ``b`` (rows,) this task writes each step."""
        ...

    def reset(self, q0: np.ndarray) -> None:
        ...

    def write(self, t: float, q: np.ndarray) -> None:
        """Write the rows for time ``t`` [s] and posture ``q`` [rad]."""
        ...
