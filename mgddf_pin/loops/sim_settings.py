"""The settings of :mod:`mgddf_pin.loops.sim`: the simulated robot (:class:`SimConfig`), the
faults (:class:`Faults`, :class:`Push`), the exit code's tolerances and MuJoCo's import.

Pure data and checks (numpy only): ``mgddf sim`` parses and checks its flags with them before it
loads MuJoCo, Pinocchio's model or the compiled step, so that a refused flag costs ~0.6 s,
not ~3 s (tests/test_lazy_imports.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..checks.counts import MAX_SUBSTEPS, check_count
from ..exceptions import MGDDFError, ParameterError

# Tolerances of the exit code's limit check on the simulated state (cliargs.limit_exit). Measured
# on the clean runs (robots/ball_catch.toml 18 s, robots/hands_cross.toml): the executed
# velocities stay 2.43 and 1.56 rad/s inside their limits and the positions 0.286 and 0.0236 rad
# inside theirs, while a push past the effort limit crosses by 0.46-25 rad/s: a tolerance far
# below the first and far above MuJoCo's rounding (1e-12) separates them.
POSITION_TOL = 1e-6  # [rad or m]
VELOCITY_TOL = 1e-3  # [rad/s]


class SimError(MGDDFError):
    """The simulation cannot be set up (MuJoCo missing, a model MuJoCo cannot compile)."""


def require_mujoco() -> Any:
    """Import and return ``mujoco``; :class:`SimError` naming the extra when it is missing."""
    try:
        import mujoco
    except ImportError as exc:
        raise SimError("mgddf sim needs MuJoCo, which is not installed; install the extra: "
                       "pip install 'mgddf_pin[sim]'") from exc
    return mujoco


# ---------------------------------------------------------------------- settings
@dataclass(frozen=True)
class Push:
    """An external torque pulse: ``torque`` [N m, N if prismatic] on arm joint ``joint`` from
    time ``t`` [s] for ``duration`` [s] (``data.qfrc_applied``)."""

    t: float
    joint: str
    torque: float
    duration: float = 0.05

    @classmethod
    def parse(cls, text: str) -> Push:
        """``T:JOINT:TORQUE`` or ``T:JOINT:TORQUE:DURATION`` (s, name, N m, s)."""
        parts = text.split(":")
        if len(parts) not in (3, 4) or not parts[1].strip():
            raise ParameterError(f"--push {text!r} is not T:JOINT:TORQUE[:DURATION] (s, joint "
                                 f"name, N m, s), e.g. 5:L_elbow:20")
        try:
            nums = [float(p) for i, p in enumerate(parts) if i != 1]
        except ValueError:
            raise ParameterError(f"--push {text!r}: T, TORQUE and DURATION must be numbers "
                                 f"(T:JOINT:TORQUE[:DURATION], e.g. 5:L_elbow:20)") from None
        push = cls(nums[0], parts[1].strip(), nums[1], *nums[2:])
        push.validate()
        return push

    def validate(self) -> None:
        if not (math.isfinite(self.t) and self.t >= 0):
            raise ParameterError(f"push time {self.t} s must be a finite time >= 0")
        if not math.isfinite(self.torque):
            raise ParameterError(f"push torque {self.torque} N m must be a finite number")
        if not (math.isfinite(self.duration) and self.duration > 0):
            raise ParameterError(f"push duration {self.duration} s must be a finite time > 0")


@dataclass(frozen=True)
class Faults:
    """Faults injected into the loop.

    noise: standard deviation of Gaussian noise on each measured joint position [rad or m].
    delay: control periods between a measurement and the actuation of its command (int >= 0).
    drop: probability that a command is lost on its way [0, 1]; the actuators keep the last
        command they received. pushes: torque pulses (:class:`Push`). force_scale: factor on
        every actuator force limit (> 0; < 1 is a weaker actuator). seed: random seed of the
        noise and the drops.
    """

    noise: float = 0.0
    delay: int = 0
    drop: float = 0.0
    pushes: tuple[Push, ...] = ()
    force_scale: float = 1.0
    seed: int = 0

    def validate(self) -> None:
        """Raise :class:`.ParameterError` naming the first bad value."""
        if not (_finite(self.noise) and self.noise >= 0):
            raise ParameterError(f"noise = {self.noise!r} rad must be a finite number >= 0")
        if isinstance(self.delay, bool) or not isinstance(self.delay, int | np.integer) \
                or self.delay < 0:
            raise ParameterError(f"delay = {self.delay!r} must be a whole number of control "
                                 f"periods >= 0")
        if not (_finite(self.drop) and 0 <= self.drop <= 1):
            raise ParameterError(f"drop = {self.drop!r} is a probability: give a number in "
                                 f"[0, 1]")
        if not (_finite(self.force_scale) and self.force_scale > 0):
            raise ParameterError(f"force_scale = {self.force_scale!r} must be a finite "
                                 f"number > 0")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int | np.integer) \
                or self.seed < 0:
            raise ParameterError(f"seed = {self.seed!r} must be a whole number >= 0")
        for p in self.pushes:
            p.validate()


@dataclass(frozen=True)
class SimConfig:
    """The simulated robot.

    timestep: physics step h [s]; the control period ``dt`` must be a whole multiple of it.
    bandwidth: natural frequency of each joint servo [Hz]; damping_ratio: its zeta [-].
    armature: reflected rotor inertia per N m of effort limit [kg m^2 / (N m)].
    damping: joint viscous damping per N m of effort limit [N m s/rad / (N m)].
    gravcomp: the actuators compensate gravity (within their force limits).
    joint_stops: MuJoCo enforces the URDF position limits (hard stops) on the arm joints.
    contacts: collision geometry (primitive shapes only) is simulated.
    """

    timestep: float = 5e-4
    bandwidth: float = 20.0
    damping_ratio: float = 1.0
    armature: float = 1e-3
    damping: float = 1e-2
    gravcomp: bool = True
    joint_stops: bool = False
    contacts: bool = False

    def substeps(self, dt: float) -> int:
        """Physics steps per control period ``dt`` [s]; :class:`.ParameterError` if not whole."""
        h = self.timestep
        if not (_finite(h) and 0 < h <= dt):
            raise ParameterError(f"timestep = {h!r} s must be a finite time in (0, dt = {dt} s]")
        check_count(f"the physics steps per control period (dt {dt:g} s / timestep {h:g} s)",
                    dt / h, MAX_SUBSTEPS, f"give a --timestep of at least {dt / MAX_SUBSTEPS:g} s")
        s = round(dt / h)
        if abs(s * h - dt) > 1e-9 * dt:
            raise ParameterError(f"the control period dt = {dt} s is not a whole multiple of the "
                                 f"physics timestep {h} s; give e.g. --timestep {dt / max(s, 1):g}")
        return s

    def validate(self, dt: float) -> None:
        """Raise :class:`.ParameterError` naming the first bad value."""
        self.substeps(dt)
        for name, low in (("bandwidth", "> 0"), ("damping_ratio", "> 0"),
                          ("armature", ">= 0"), ("damping", ">= 0")):
            v = getattr(self, name)
            if not _finite(v) or (v <= 0 if low == "> 0" else v < 0):
                raise ParameterError(f"{name} = {v!r} must be a finite number {low}")
        w = 2 * math.pi * self.bandwidth
        if w * self.timestep > 0.5:
            raise ParameterError(
                f"servo bandwidth {self.bandwidth:g} Hz is too high for the physics timestep "
                f"{self.timestep:g} s (2 pi f h = {w * self.timestep:.3g} > 0.5): the explicit "
                f"position gain would be unstable; lower --bandwidth or --timestep")


def _finite(v: Any) -> bool:
    return (not isinstance(v, bool) and isinstance(v, int | float | np.floating)
            and math.isfinite(v))

