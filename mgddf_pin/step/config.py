"""Parameters of a run: the gesture bounds, the scheme, the control period, the solver."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from ..checks.counts import MAX_STEPS, check_count
from ..exceptions import ParameterError
from ..maths.bounds import BoundParams, is_finite_number
from .schemes import SCHEMES

TASK_MODES = ("off", "soft", "hard")  # orientation / relative task modes
NO_ACCEL_LIMIT = 1e12  # [rad/s^2] a joint without an acceleration limit (finite for the maths)


@dataclass(frozen=True)
class PlannerConfig:
    """Planner parameters.

    * ``bounds``: the gesture-bound parameters (method, rho, N, kappa, nu).
    * ``scheme``: ``mvn``, ``rmp`` or ``mke``.
    * ``dt``: control period [s]. gain: position feedback gain K [1/s].
    * ``rmp_lambda``: RMP's lambda [1/s]. solver: solver name (see ``mgddf_pin.step.solvers``).
    * ``relax_weight``: weight w of the relaxed equality penalty [dimensionless, relative to M].
    * ``watchdog``: an optional wall-clock limit of one control step [s] (default None: off). The
      step's budget is counted in solver work, never in time: every solve is capped in
      iterations (``SOLVER_OPTIONS``, ``REFERENCE_MAX_ITER``, the controller's DAQP
      caps), so the command depends on the state, the inputs and the configuration alone.
      With a watchdog, a step whose solves have used it up skips the relaxation and returns
      its safe stop (which still obeys every hard limit, ``Controller._safe_stop``): the
      commands then depend on how fast the machine is. Off in every shipped run.
    * ``accel_max``: acceleration limits [rad/s^2]: one number for every arm joint, a mapping joint
      name -> limit (joints left out: none), or None (default: no acceleration limit). See
      :class:`~.AccelerationLimit`.
    * ``orientation``: the hands' orientation task, ``off`` | ``soft`` | ``hard``
      (:mod:`mgddf_pin.step.tasks.orientation`); orientation_weight: its cost weight when
      ``soft`` [dimensionless, relative to the scheme's M; rows in rad/s].
    * ``relative``: the two-hand relative-pose task, ``off`` | ``soft`` | ``hard``
      (:mod:`mgddf_pin.step.tasks.relative`); relative_weight: its cost weight when ``soft``.
    * ``collision``: self-collision avoidance between the arms and the body, as velocity-damper
      inequality rows of the step QP (:mod:`mgddf_pin.step.limits.collision`); security_distance
      ``d_s`` [m], influence_distance ``d_i`` [m], collision_gain ``xi`` [m/s] (needs
      ``xi dt <= (d_i - d_s) / 2``); collision_ignore: pairs of link names left out.
    * ``torso_weight``: ``w_t >= 0``, the cost ``w_t/2 |qd_torso|^2`` on the torso joints'
      velocities (:mod:`mgddf_pin.step.schemes`; dimensionless, relative to M), so the arms do
      more of the work; 0 (default) adds nothing, and it is moot without torso joints.
    * ``obstacle_avoidance``: the damper rows against the scene's obstacles
      (:mod:`mgddf_pin.step.limits.obstacles`, the collision parameters ``d_s``, ``d_i``,
      ``xi``) when the controller is given obstacles; False (``--obstacles off``) keeps the
      scene for the figures and adds no row.
    * ``compiled``: run the fused step (:mod:`mgddf_pin.step.compiled.fused`: the step after
      Pinocchio
      in one compiled call) where the step's objects are the default ones; False: always the
      interpreted step (the same commands, for comparison).
    """

    bounds: BoundParams = field(default_factory=BoundParams)
    scheme: str = "mvn"
    dt: float = 1e-3
    gain: float = 20.0
    rmp_lambda: float = 1.0
    solver: str = "proxsuite"
    relax_weight: float = 1e6
    watchdog: float | None = None
    accel_max: float | dict[str, float] | None = None
    orientation: str = "off"
    orientation_weight: float = 1.0
    relative: str = "off"
    relative_weight: float = 1.0
    collision: bool = False
    security_distance: float = 0.01
    influence_distance: float = 0.05
    collision_gain: float = 1.0
    collision_ignore: tuple[tuple[str, str], ...] = ()
    torso_weight: float = 0.0
    obstacle_avoidance: bool = True
    compiled: bool = True

    def validate(self, duration: float | None = None) -> None:
        """Raise :class:`.ParameterError` naming the first bad parameter; with a task time
        ``duration`` [s], also a run shorter than one step or longer than ``MAX_STEPS``."""
        self.bounds.validate(self.dt, duration)
        if duration is not None and duration < self.dt:
            raise ParameterError(f"duration = {duration} s is shorter than one step "
                                 f"(dt = {self.dt} s); give a longer task time")
        if duration is not None:
            check_count(f"the run's number of steps (duration {duration:g} s / dt {self.dt:g} "
                        f"s)", duration / self.dt, MAX_STEPS, "shorten the run or raise dt")
        if self.scheme not in SCHEMES:
            raise ParameterError(
                f"unknown scheme {self.scheme!r}; choose one of: {', '.join(SCHEMES)}")
        for name, value, low in (("gain", self.gain, ">= 0"),
                                 ("rmp_lambda", self.rmp_lambda, ">= 0"),
                                 ("torso_weight", self.torso_weight, ">= 0"),
                                 ("relax_weight", self.relax_weight, "> 0")):
            if (not is_finite_number(value)
                    or (value <= 0 if low == "> 0" else value < 0)):
                raise ParameterError(f"{name} = {value!r} must be a finite number {low}")
        w = self.watchdog
        if w is not None and (not is_finite_number(w) or w <= 0):
            raise ParameterError(f"watchdog = {w!r} must be a finite number of seconds > 0 "
                                 f"(or None: no wall-clock limit, the default)")
        for name, mode in (("orientation", self.orientation), ("relative", self.relative)):
            if mode not in TASK_MODES:
                raise ParameterError(f"{name} = {mode!r} is unknown; choose one of: "
                                     f"{', '.join(TASK_MODES)}")
        for name, value in (("orientation_weight", self.orientation_weight),
                            ("relative_weight", self.relative_weight)):
            if not is_finite_number(value) or value <= 0:
                raise ParameterError(f"{name} = {value!r} must be a finite number > 0")
        if not isinstance(self.obstacle_avoidance, bool):
            raise ParameterError(f"obstacle_avoidance = {self.obstacle_avoidance!r} must be "
                                 f"True or False (--obstacles on|off)")
        if self.collision:
            from .limits.collision import validate_collision_params

            validate_collision_params(self.security_distance, self.influence_distance,
                                      self.collision_gain, self.dt)
        a = self.accel_max
        if a is not None:
            items = a.items() if isinstance(a, dict) else [("accel_max", a)]
            for name, value in items:
                if not is_finite_number(value) or value <= 0:
                    raise ParameterError(
                        f"acceleration limit {name} = {value!r} must be a finite number > 0 "
                        f"rad/s^2 (leave it out for no limit)")
        if self.gain * self.dt > 1:
            raise ParameterError(
                f"gain * dt = {self.gain:g} * {self.dt:g} = {self.gain * self.dt:g} > 1: the "
                f"tracking feedback K (p_d - f(q)) would overshoot the target in one step (the "
                f"error follows e_(k+1) = (1 - K dt) e_k: it oscillates for K dt in (1, 2) and "
                f"diverges beyond); lower the gain to <= {1 / self.dt:g} 1/s or dt")

    def accel_limits(self, joint_names: list[str]) -> np.ndarray | None:
        """``accel_max`` per joint (n,) [rad/s^2] in ``joint_names`` order, or None.

        A joint a mapping leaves out gets ``NO_ACCEL_LIMIT``; an unknown name is an error.
        """
        a = self.accel_max
        if a is None:
            return None
        if not isinstance(a, dict):
            return np.full(len(joint_names), float(a))
        unknown = sorted(set(a) - set(joint_names))
        if unknown:
            raise ParameterError(f"acceleration limit for unknown joint {unknown[0]!r}; arm "
                                 f"joints: {', '.join(joint_names)}")
        return np.array([float(a.get(j, NO_ACCEL_LIMIT)) for j in joint_names])

    def to_dict(self) -> dict:
        d = asdict(self)
        d.update(d.pop("bounds"))
        d["collision_ignore"] = [list(p) for p in self.collision_ignore]
        return d


# Solver options the planner adds per (solver, scheme), all ProxQP settings that leave the
# problem as it is (see ProxSuiteSolver). BCL off: MVN's well-conditioned QPs (M = I) take 1.1
# ProxQP iterations per step on the ball-catch task instead of 3.4, for the same solution to
# ProxQP's tolerance (the 18 s trajectory moves by 2.3e-10 rad). MKE keeps the BCL rule: its
# inertia Hessian is so badly conditioned that the switch moves its trajectory by 0.4 rad (its
# QP solutions are only determined to ~1e-2 rad/s); RMP's iterations do not change with it.
# Diagonal Hessian (M = I for MVN and RMP): the same iterates, ~5 % less time per solve.
#
# Iteration caps (the step's work budget; never wall time): ProxQP's outer iterations
# (``max_iter``) and inner iterations per outer one (``max_iter_in``), so a step's ProxQP solve
# runs at most 20 x 21 = 420 inner iterations. The ball catch's QPs converge in at most 9 inner
# iterations in all (mean 1.1-4.1, every scheme and method); with the collision dampers the
# solved ones take at most 24 (MVN), 44 (RMP), 97 (MKE) on robots/hands_cross.toml, while an
# unsolvable one ran up to 926 (outer cap 20, inner cap 100) and one with rho = 5e-324 8105
# (ProxQP's default inner cap, 1500): 126 ms. A step QP that has not converged within the caps
# is taken as unsolvable and relaxed (the relaxed QPs are DAQP's, Controller).
PROXQP_MAX_ITER, PROXQP_MAX_ITER_IN = 20, 20
_CAPS = {"max_iter": PROXQP_MAX_ITER, "max_iter_in": PROXQP_MAX_ITER_IN}
SOLVER_OPTIONS: dict[tuple[str, str], dict[str, Any]] = {
    ("proxsuite", "mvn"): {"bcl_update": False, "diagonal_hessian": True, **_CAPS},
    ("proxsuite", "rmp"): {"diagonal_hessian": True, **_CAPS},
    ("proxsuite", "mke"): dict(_CAPS),
}

# The paper's projection solvers (compiled loops, ~0.3 us an iteration at n + m = 20): each
# solve of the controller's is capped at this many iterations (unconverged beyond; the step is
# then relaxed). The ball catch takes at most 1019 (LVI, MVN and RMP), 3851 (RNN), 14079 (LVI,
# MKE) iterations a step; RNN with MKE reaches the cap in most steps (relaxed).
REFERENCE_MAX_ITER = 15_000


def solver_options(config: PlannerConfig) -> dict[str, Any]:
    """Keyword options :meth:`.Planner.run` passes to ``make_solver`` for ``config``."""
    opts = dict(SOLVER_OPTIONS.get((config.solver, config.scheme), {}))
    if config.solver == "proxsuite":
        opts.update(_CAPS)  # every scheme's solve is capped (the table has the known ones)
    if config.solver in ("lvi", "rnn"):
        opts["max_iter"] = REFERENCE_MAX_ITER
    if "soft" in (config.orientation, config.relative):
        # soft rows make the Hessian dense and new every step (M + A^T W A): as for MKE, keep
        # ProxQP's BCL rule; without it a feasible ball-catch step took up to 33 iterations
        # (over the cap of 20: relaxed), with it at most 13
        opts.pop("bcl_update", None)
    return opts
