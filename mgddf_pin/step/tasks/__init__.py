"""Tasks of the control step: objects that each contribute equality rows (see ``base``).

The names are loaded on first use (PEP 562), so that a module that needs one task's helpers
(``orientation.rotation_angle_deg`` for a record's metrics) does not load the compiled kernels
of the others."""

from typing import TYPE_CHECKING

from ...maths.lazy_names import lazy_names

_LAZY = {"EqualityTask": ".base", "HandPositionTask": ".hand_position",
         "HandOrientationTask": ".orientation", "OrientationPath": ".orientation",
         "RelativePoseTask": ".relative"}


__getattr__, __dir__ = lazy_names(__name__, _LAZY)


if TYPE_CHECKING:
    from .base import EqualityTask
    from .hand_position import HandPositionTask
    from .orientation import HandOrientationTask, OrientationPath
    from .relative import RelativePoseTask

__all__ = ["EqualityTask", "HandOrientationTask", "HandPositionTask", "OrientationPath",
           "RelativePoseTask"]
