"""Tasks of the control step: objects that each contribute equality rows (see ``base``)."""

from .base import EqualityTask
from .hand_position import HandPositionTask

__all__ = ["EqualityTask", "HandPositionTask"]
