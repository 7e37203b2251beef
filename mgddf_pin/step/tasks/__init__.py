"""Tasks of the control step: objects that each contribute equality rows (see ``base``)."""

from .base import EqualityTask
from .hand_position import HandPositionTask
from .orientation import HandOrientationTask, OrientationPath
from .relative import RelativePoseTask

__all__ = ["EqualityTask", "HandOrientationTask", "HandPositionTask", "OrientationPath",
           "RelativePoseTask"]
