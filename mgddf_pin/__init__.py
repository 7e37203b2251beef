"""mgddf_pin: joint-limit-safe motion generation for dual-arm robots (GDDF / MGDDF).

The method of Zhang et al., "Modification of Gesture-Determined-Dynamic Function with
Consideration of Margins for Motion Planning of Humanoid Robots", on Pinocchio and ProxSuite.

The public names below are loaded on first use (PEP 562): ``import mgddf_pin`` itself loads
only the exceptions, so a command that refuses its input does so before numba, Pinocchio and
the compiled kernels are loaded (~2 s). The kernels still load (or compile) when the modules
that hold them are imported -- ``mgddf_pin.Controller``, ``mgddf_pin.Planner`` -- never at a
step.
"""

from pathlib import Path as _Path
from typing import TYPE_CHECKING

from .exceptions import (
    ControllerUseError,
    FrameError,
    GestureError,
    JointError,
    MGDDFError,
    ParameterError,
    RobotModelError,
    SolverError,
    StepInputError,
    TaskError,
)
from .maths.jit_cache import KERNEL_PARTS as _KERNEL_PARTS
from .maths.jit_cache import clear_stale as _clear_stale
from .maths.lazy_names import lazy_names as _lazy_names

# before any kernel is loaded from numba's cache
_clear_stale(_Path(__file__).parent, _KERNEL_PARTS)

__version__ = "0.1.0"

# public name -> the module that holds it (loaded by __getattr__ on first use)
_LAZY = {
    "humanoid": ".io.humanoid",
    "Metrics": ".io.record", "Trajectory": ".io.record",
    "Planner": ".loops.planner",
    "BoundParams": ".maths.bounds", "gesture_band": ".maths.bounds",
    "margined_band": ".maths.bounds", "moving_limits": ".maths.bounds",
    "velocity_bounds": ".maths.bounds",
    "HandPath": ".maths.hand_paths", "ball_catch": ".maths.hand_paths",
    "DualArm": ".model.robot", "embedded_urdf": ".model.robot", "load_humanoid": ".model.robot",
    "PlannerConfig": ".step.config",
    "Controller": ".step.controller", "StepInfo": ".step.controller",
}


__getattr__, __dir__ = _lazy_names(__name__, _LAZY, modules=frozenset({"humanoid"}))


if TYPE_CHECKING:  # (for type checkers and IDEs: the same names, eagerly)
    from .io import humanoid
    from .io.record import Metrics, Trajectory
    from .loops.planner import Planner
    from .maths.bounds import (
        BoundParams,
        gesture_band,
        margined_band,
        moving_limits,
        velocity_bounds,
    )
    from .maths.hand_paths import HandPath, ball_catch
    from .model.robot import DualArm, embedded_urdf, load_humanoid
    from .step.config import PlannerConfig
    from .step.controller import Controller, StepInfo

__all__ = [
    "BoundParams", "Controller", "ControllerUseError", "DualArm", "FrameError", "GestureError",
    "HandPath", "JointError",
    "MGDDFError", "Metrics", "ParameterError", "Planner", "PlannerConfig", "RobotModelError",
    "SolverError", "StepInfo", "StepInputError", "TaskError", "Trajectory", "ball_catch",
    "embedded_urdf", "gesture_band", "humanoid",
    "load_humanoid", "margined_band", "moving_limits", "velocity_bounds",
]
