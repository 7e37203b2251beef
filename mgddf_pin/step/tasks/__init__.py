"""Tasks of the control step: objects that each contribute equality rows (see ``base``).

The names are loaded on first use (PEP 562), so that a module that needs one task's helpers
(``orientation.rotation_angle_deg`` for a record's metrics) does not load the compiled kernels
of the others."""

from importlib import import_module as _import_module
from typing import TYPE_CHECKING

_LAZY = {"EqualityTask": ".base", "HandPositionTask": ".hand_position",
         "HandOrientationTask": ".orientation", "OrientationPath": ".orientation",
         "RelativePoseTask": ".relative"}


def __getattr__(name: str) -> object:
    where = _LAZY.get(name)
    if where is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(_import_module(where, __name__), name)
    globals()[name] = value
    return value


if TYPE_CHECKING:
    from .base import EqualityTask
    from .hand_position import HandPositionTask
    from .orientation import HandOrientationTask, OrientationPath
    from .relative import RelativePoseTask

__all__ = ["EqualityTask", "HandOrientationTask", "HandPositionTask", "OrientationPath",
           "RelativePoseTask"]
