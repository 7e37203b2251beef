"""Shared fixtures: the embedded humanoid is loaded once per session."""

from __future__ import annotations

import pytest

from mgddf_pin import humanoid
from mgddf_pin.robot import DualArm, embedded_urdf


@pytest.fixture(scope="session")
def humanoid_robot() -> DualArm:
    return DualArm(embedded_urdf(), humanoid.LEFT_FRAME, humanoid.RIGHT_FRAME)
