"""The embedded humanoid's ball-catch set-up, read from ``robots/ball_catch.toml``.

The task file holds the start posture, the paper's goal bands (section V.A, in the paper's
joint conventions, which the embedded URDF follows: see ``scripts/make_humanoid_urdf.py``), the
amplitude and the duration; this module exposes them under their historical names. Joint
numbering as in the paper: 1-7 left arm (``L_shoulder_roll`` ... ``L_wrist_roll``), 8-14 right.
"""

from __future__ import annotations

import numpy as np

from .taskfile import DEFAULT_TASK, load_task

JOINTS = ["shoulder_roll", "shoulder_pitch", "shoulder_yaw", "elbow",
          "wrist_yaw", "wrist_pitch", "wrist_roll"]
JOINT_NAMES = [f"L_{j}" for j in JOINTS] + [f"R_{j}" for j in JOINTS]

TASK = load_task(DEFAULT_TASK)
LEFT_FRAME: str = TASK.robot.left_frame or "L_hand"
RIGHT_FRAME: str = TASK.robot.right_frame or "R_hand"
# degrees: (lower, upper) per joint 1..14 / start value per joint
GOAL_BANDS_DEG: dict[str, tuple[float, float]] = dict(TASK.gesture)
START_POSTURE_DEG: dict[str, float] = dict(TASK.robot.posture_deg)
BALL_CATCH_AMPLITUDE: float = TASK.trajectory.amplitude  # [m], each leg of the path
BALL_CATCH_DURATION: float = float(TASK.trajectory.duration or 18.0)  # [s]


def by_name(values_deg: dict[str, float | tuple[float, float]], names: list[str]) -> np.ndarray:
    """Array in ``names`` order of a name -> degrees mapping, converted to rad."""
    return np.radians(np.array([values_deg[n] for n in names], float))


def goal_band() -> tuple[np.ndarray, np.ndarray]:
    """The paper's goal band ``(Theta_g-, Theta_g+)`` [rad], joints 1..14."""
    band = by_name(GOAL_BANDS_DEG, JOINT_NAMES)
    return band[:, 0], band[:, 1]


def start_posture() -> np.ndarray:
    """The ball-catch start posture [rad], joints 1..14."""
    return by_name(START_POSTURE_DEG, JOINT_NAMES)
