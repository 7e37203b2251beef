"""Shared fixtures: the embedded humanoid is loaded once per session."""

from __future__ import annotations

import pytest

from mgddf_pin.io import humanoid
from mgddf_pin.maths.hand_paths import ball_catch
from mgddf_pin.model.robot import DualArm, embedded_urdf


@pytest.fixture(scope="session")
def humanoid_robot() -> DualArm:
    return DualArm(embedded_urdf(), humanoid.LEFT_FRAME, humanoid.RIGHT_FRAME)


@pytest.fixture(scope="session")
def setup(humanoid_robot):
    """The paper's ball catch: ``(robot, q0, path, goal_lower, goal_upper)``."""
    q0 = humanoid.start_posture()
    path = ball_catch(humanoid_robot.hand_positions(q0), humanoid.BALL_CATCH_AMPLITUDE,
                      humanoid.BALL_CATCH_DURATION)
    gl, gu = humanoid.goal_band()
    return humanoid_robot, q0, path, gl, gu
