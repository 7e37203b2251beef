"""Exceptions of ``mgddf_pin``: one base class, one subclass per kind of bad input.

Every message names the offending item and says what to do about it. The CLI turns any
:class:`MGDDFError` into one line on stderr and exit code 2.
"""

from __future__ import annotations


class MGDDFError(Exception):
    """Base class of every error raised by ``mgddf_pin`` on purpose."""


class ParameterError(MGDDFError, ValueError):
    """A planner parameter is out of its valid range (rho, N, kappa, nu, dt, ...)."""


class GestureError(MGDDFError, ValueError):
    """A goal band (gesture) is malformed or lies outside the URDF limits."""


class RobotModelError(MGDDFError):
    """The URDF cannot be loaded or does not describe a usable dual-arm robot."""


class FrameError(RobotModelError, KeyError):
    """A frame name is not in the model."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class JointError(RobotModelError, KeyError):
    """A joint name is not in the model, or a joint value is out of its limits."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


class TaskError(MGDDFError, ValueError):
    """A task (trajectory, task file) is malformed."""


class SolverError(MGDDFError):
    """A QP solver could not be selected or failed in a way the planner cannot recover."""


class ExportError(MGDDFError):
    """A trajectory cannot be exported (format, output path, a missing optional package)."""


class StepInputError(MGDDFError, ValueError):
    """A control step's input (time, measured posture, hand targets) is malformed.

    The controller that raised it is unchanged: the next valid call works as if the bad one
    never happened.
    """


class RecordError(MGDDFError, ValueError):
    """A run record (``.npz``) is malformed: a missing array, a wrong shape or dtype, a
    truncated or forged member, values that are not finite, time that does not increase."""


class OutputError(MGDDFError):
    """An output path cannot be written (missing folder, a folder where a file is wanted,
    /proc, no permission, the disk full)."""


class ControllerUseError(MGDDFError, RuntimeError):
    """A :class:`~mgddf_pin.step.controller.Controller` is used in a way it does not support:
    stepped from two threads at once (or two controllers on one ``DualArm`` at once), copied
    or pickled. Build one controller (and one ``DualArm``) per thread instead."""


class PlacoError(MGDDFError):
    """PlaCo's environment (the bench's PlaCo row) is missing or broken, or its worker failed."""
