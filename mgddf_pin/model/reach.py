"""Pre-flight reach check: can the hands follow the path inside the limits and the gesture band?

Before a run, :func:`check_reach` samples the hand path at its waypoints (the corners of a
ball catch) and ``per_segment - 1`` points between each pair, plus the end of the horizon when
the path holds its last waypoint while the band closes, and at each sample time ``t`` solves a
damped least-squares inverse kinematics problem per arm, from the previous sample's solution::

    minimise over dq   |J_a(q) dq - e_a|^2 + lambda^2 |dq|^2        e_a = p*_a(t) - p_a(q)  [m]
    subject to         lo(t) <= q + dq <= hi(t)

``lo, hi`` are the URDF limits, the GDDF band ``Theta_set(t)`` and the method's moving limits
``L(t)`` (:func:`mgddf_pin.model.start_posture.limits_at`); with the torso controlled, one
problem for both hands over every joint (``J`` the (6, n) Jacobian: the torso is shared);
``lambda`` [m] is adapted
Levenberg-Marquardt
style (raised when a step does not shorten the error). The distance a hand is left short of
its target after the iterations is its *missing distance*. This is a geometric check (no
velocity limits, no tracking dynamics): a path that passes may still relax steps, a path that
fails will.

When some sample misses by more than ``tolerance`` (default 2 mm), :func:`preflight` emits one
:class:`ReachWarning` whose text is a single line naming the hand, the worst time and the
distance missing, and suggesting a fix. It is issued with no source line, so on the command
line it is one line on stderr, e.g. (Baxter, a waypoint 5 m in front of the left hand)::

    mgddf:0: ReachWarning: the left hand (left_gripper) cannot reach its path inside the joint
    limits and the gesture band: 4.3 m short at t = 1 s (out of reach from t = 0.5 s); the run
    goes ahead (limits hold, tracking will miss): try a smaller amplitude or nearer waypoints,
    another start (--start auto or --posture JOINT=VALUE) or a later gesture (larger N or rho)

(wrapped here). Silence it with ``warnings.simplefilter("ignore", ReachWarning)`` or
``python -W ignore::UserWarning``.

The run then goes ahead as usual (every limit still holds; the tracking error shows the miss).
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass

import numpy as np

from ..maths.bounds import BoundParams
from ..maths.hand_paths import HandPath
from .robot import DualArm
from .start_posture import BoxLeastSquares, limits_at

REACH_TOLERANCE = 2e-3  # [m] a hand farther than this from its target counts as out of reach
HANDS = ("left", "right")


class ReachWarning(UserWarning):
    """A part of the hand path is out of reach inside the joint limits and the gesture band."""


@dataclass(frozen=True)
class ReachReport:
    """Result of :func:`check_reach`.

    times: (S,) sample times [s]. missing: (S, 2) distance [m] by which the left / right hand
    stays short of its target at each sample. frames: the hand frame names. tolerance [m].
    seconds: wall time of the check [s].
    """

    times: np.ndarray
    missing: np.ndarray
    frames: tuple[str, str]
    tolerance: float
    seconds: float

    @property
    def ok(self) -> bool:
        """True when every sample is within ``tolerance`` for both hands."""
        return bool(self.missing.size == 0 or self.missing.max() <= self.tolerance)

    def message(self, hint: str | None = None) -> str | None:
        """The one-line warning text, or None when the path is within reach."""
        if self.ok:
            return None
        worst = np.unravel_index(int(np.argmax(self.missing)), self.missing.shape)
        k, h = int(worst[0]), int(worst[1])
        bad = np.flatnonzero(self.missing[:, h] > self.tolerance)
        first = float(self.times[bad[0]])
        text = (f"the {HANDS[h]} hand ({self.frames[h]}) cannot reach its path inside the joint "
                f"limits and the gesture band: {_length(self.missing[k, h])} short at "
                f"t = {self.times[k]:.3g} s (out of reach from t = {first:.3g} s)")
        other = 1 - h
        if self.missing[:, other].max() > self.tolerance:
            text += (f", the {HANDS[other]} hand up to "
                     f"{_length(float(self.missing[:, other].max()))}")
        fix = hint or ("a smaller amplitude or nearer waypoints, another start (--start auto, "
                       "--posture JOINT=VALUE) or a later gesture (larger N or rho)")
        return f"{text}; the run goes ahead (limits hold, tracking will miss): try {fix}"


def _length(d: float) -> str:
    return f"{d:.3g} m" if d >= 0.1 else f"{d * 1e3:.3g} mm"


def sample_times(path: HandPath, duration: float | None = None, per_segment: int = 4
                 ) -> np.ndarray:
    """Check times [s]: each waypoint after the first and ``per_segment - 1`` evenly spaced
    points before it in its segment, and ``duration`` if it is past the path's end."""
    tk = np.asarray(path.times, float)
    frac = np.arange(1, per_segment + 1) / per_segment
    times = (tk[:-1, None] + np.diff(tk)[:, None] * frac[None]).reshape(-1)
    if duration is not None and duration > path.duration + 1e-9:
        times = np.append(times, float(duration))
    return times


def check_reach(robot: DualArm, path: HandPath, q0: np.ndarray, goal_lower: np.ndarray,
                goal_upper: np.ndarray, bound_params: BoundParams, duration: float | None = None,
                dt: float = 1e-3, *, tolerance: float = REACH_TOLERANCE, per_segment: int = 4,
                max_iter: int = 30, damping: float = 1e-2) -> ReachReport:
    """The quick feasibility pass of the module doc.

    q0: (n,) start posture [rad or m]; goal band (n,) [rad or m]; bound_params, duration [s]
    (default: the path's), dt [s]: the planner's. tolerance [m]; per_segment: samples per path
    segment; max_iter: IK iterations per sample and arm; damping: initial lambda [m].
    """
    t0 = time.perf_counter()
    horizon = float(duration if duration is not None else path.duration)
    times = sample_times(path, horizon, per_segment)
    with np.errstate(over="ignore", invalid="ignore"):
        targets = path.sample(times)[0]  # (S, 2, 3)
    lo_t, hi_t = limits_at(robot, goal_lower, goal_upper, bound_params, horizon, dt, times)
    lo_t, hi_t = np.atleast_2d(lo_t), np.atleast_2d(hi_t)
    q = np.asarray(q0, float).copy()
    # per arm (the arms share no joint), or both hands at once over every joint when the
    # robot controls its torso (a joint both hands' errors depend on)
    arms = (((0,), robot.left_idx), ((1,), robot.right_idx)) if robot.n_torso == 0 else \
        (((0, 1), np.arange(robot.n)),)
    box = BoxLeastSquares()
    missing = np.zeros((times.size, 2))
    with np.errstate(over="ignore", invalid="ignore"):  # 1e300 m targets: inf distances
        return _reach_pass(robot, times, targets, lo_t, hi_t, q, arms, box, missing, tolerance,
                           max_iter, damping, t0)


def _reach_pass(robot, times, targets, lo_t, hi_t, q, arms, box, missing, tolerance, max_iter,
                damping, t0) -> ReachReport:
    for k in range(times.size):
        lo = np.where(np.isfinite(lo_t[k]), lo_t[k], q - math.pi)
        hi = np.where(np.isfinite(hi_t[k]), hi_t[k], q + math.pi)
        lo, hi = np.minimum(lo, hi), np.maximum(lo, hi)
        q = np.clip(q, lo, hi)
        for hands, idx in arms:
            q, missing[k, list(hands)] = _ik_hands(robot, q, hands, idx, targets[k, list(hands)],
                                                   lo, hi, box, tolerance, max_iter, damping)
    return ReachReport(times, missing, (robot.left_frame, robot.right_frame), float(tolerance),
                       time.perf_counter() - t0)


FAR = 1e3  # [m] a target farther than this from the hand is out of reach without a look
MAX_STEP = 0.5  # [m] the IK aims at most this far along the error in one iteration


def _ik_hands(robot: DualArm, q: np.ndarray, hands: tuple[int, ...], idx: np.ndarray,
              target: np.ndarray, lo: np.ndarray, hi: np.ndarray, box: BoxLeastSquares,
              tolerance: float, max_iter: int, damping: float) -> tuple[np.ndarray, np.ndarray]:
    """Damped least squares (module doc) of the ``hands`` (0 left, 1 right) over the joints
    ``idx``; returns the posture and each hand's missing distance [m]."""
    rows = np.concatenate([np.arange(3 * a, 3 * a + 3) for a in hands])
    target = np.asarray(target, float).reshape(-1)
    p, J = robot.kinematics(q)
    e = target - p[rows]
    err = float(np.linalg.norm(e))

    def each(e: np.ndarray) -> np.ndarray:
        return np.linalg.norm(e.reshape(len(hands), 3), axis=1)

    if not err < FAR:  # absurdly far (or not finite): out of reach, no IK needed
        return q, each(e)
    lam2 = damping * damping
    Ja = J[np.ix_(rows, idx)]
    for _ in range(max_iter):
        if err <= 0.05 * tolerance:
            break
        H = Ja.T @ Ja + lam2 * np.eye(idx.size)
        e_step = e * min(1.0, MAX_STEP / err)  # the direction, at most MAX_STEP: a scaled QP
        step = box.solve(H, -(Ja.T @ e_step), lo[idx] - q[idx], hi[idx] - q[idx])
        if float(np.abs(step).max(initial=0.0)) < 1e-10:
            break
        q_new = q.copy()
        q_new[idx] = np.clip(q[idx] + step, lo[idx], hi[idx])
        p, J = robot.kinematics(q_new)
        e_new = target - p[rows]
        err_new = float(np.linalg.norm(e_new))
        if err_new < err:
            q, e, err = q_new, e_new, err_new
            Ja = J[np.ix_(rows, idx)]
            lam2 = max(lam2 / 4.0, 1e-8)
        else:
            lam2 *= 10.0
            if lam2 > 1e4:
                break
    return q, each(e)


def preflight(robot: DualArm, path: HandPath, q0: np.ndarray, goal_lower: np.ndarray,
              goal_upper: np.ndarray, bound_params: BoundParams, duration: float | None = None,
              dt: float = 1e-3, hint: str | None = None, **options: object) -> ReachReport:
    """:func:`check_reach`, then one :class:`ReachWarning` (one line) if part of the path is
    out of reach. ``hint`` replaces the suggested fix; ``options`` go to :func:`check_reach`."""
    report = check_reach(robot, path, q0, goal_lower, goal_upper, bound_params, duration, dt,
                         **options)  # type: ignore[arg-type]
    text = report.message(hint)
    if text is not None:
        # warn_explicit with no source line: Python prints the warning as one line
        warnings.warn_explicit(text, ReachWarning, "mgddf", 0, module="mgddf_pin.model.reach")
    return report
