"""The embedded humanoid's ball-catch set-up: start posture and the paper's goal bands.

Joint numbering as in the paper: 1-7 left arm (``L_shoulder_roll`` ... ``L_wrist_roll``),
8-14 right arm. The goal bands are those of section V.A, in the paper's joint conventions,
which the embedded URDF follows (see ``scripts/make_humanoid_urdf.py``).
"""

from __future__ import annotations

import numpy as np

JOINTS = ["shoulder_roll", "shoulder_pitch", "shoulder_yaw", "elbow",
          "wrist_yaw", "wrist_pitch", "wrist_roll"]
JOINT_NAMES = [f"L_{j}" for j in JOINTS] + [f"R_{j}" for j in JOINTS]
LEFT_FRAME, RIGHT_FRAME = "L_hand", "R_hand"

# Section V.A, degrees: (lower, upper) per joint 1..14.
GOAL_BANDS_DEG = {
    "L_shoulder_roll": (0.0, 9.0), "L_shoulder_pitch": (-54.0, 18.0),
    "L_shoulder_yaw": (-10.5, 22.5), "L_elbow": (0.0, 90.0), "L_wrist_yaw": (-131.0, 0.0),
    "L_wrist_pitch": (60.0, 60.0), "L_wrist_roll": (55.0, 55.0),
    "R_shoulder_roll": (-9.0, 0.0), "R_shoulder_pitch": (-18.0, 54.0),
    "R_shoulder_yaw": (-22.5, 10.5), "R_elbow": (90.0, 180.0), "R_wrist_yaw": (-131.0, 0.0),
    "R_wrist_pitch": (60.0, 60.0), "R_wrist_roll": (-125.0, -125.0),
}

# Start posture, degrees: the hands hold a ball (0.38 m apart) in front of the chest; joints
# 1-5 inside their goal bands, the wrists (6, 7, 13, 14) away from their goals so that the
# closing band has to move them.
START_POSTURE_DEG = {
    "L_shoulder_roll": 5.0, "L_shoulder_pitch": -38.6, "L_shoulder_yaw": 10.6, "L_elbow": 56.9,
    "L_wrist_yaw": -100.3, "L_wrist_pitch": 30.0, "L_wrist_roll": 30.0,
    "R_shoulder_roll": -5.0, "R_shoulder_pitch": 38.6, "R_shoulder_yaw": -10.6,
    "R_elbow": 146.9, "R_wrist_yaw": -100.3, "R_wrist_pitch": 30.0, "R_wrist_roll": -150.0,
}

BALL_CATCH_AMPLITUDE = 0.06  # [m], each leg of the path
BALL_CATCH_DURATION = 18.0  # [s]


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
