"""mgddf_pin: joint-limit-safe motion generation for dual-arm robots (GDDF / MGDDF).

The method of Zhang et al., "Modification of Gesture-Determined-Dynamic Function with
Consideration of Margins for Motion Planning of Humanoid Robots", on Pinocchio and ProxSuite.
"""

from pathlib import Path as _Path

from .maths.jit_cache import KERNEL_PARTS as _KERNEL_PARTS
from .maths.jit_cache import clear_stale as _clear_stale

# before any kernel is loaded from numba's cache
_clear_stale(_Path(__file__).parent, _KERNEL_PARTS)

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
from .io import humanoid
from .io.record import Metrics, Trajectory
from .loops.planner import Planner
from .maths.bounds import BoundParams, gesture_band, margined_band, moving_limits, velocity_bounds
from .maths.hand_paths import HandPath, ball_catch
from .model.robot import DualArm, embedded_urdf, load_humanoid
from .step.config import PlannerConfig
from .step.controller import Controller, StepInfo

__version__ = "0.1.0"

__all__ = [
    "BoundParams", "Controller", "ControllerUseError", "DualArm", "FrameError", "GestureError",
    "HandPath", "JointError",
    "MGDDFError", "Metrics", "ParameterError", "Planner", "PlannerConfig", "RobotModelError",
    "SolverError", "StepInfo", "StepInputError", "TaskError", "Trajectory", "ball_catch",
    "embedded_urdf", "gesture_band", "humanoid",
    "load_humanoid", "margined_band", "moving_limits", "velocity_bounds",
]
