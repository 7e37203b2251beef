"""Automatic start posture: the arms bent, the hands in front of the chest, away from
singularity and inside the limits and the gesture band at t = 0 (``--start auto``).

A robot without a hand-made start posture used to start from its neutral posture clipped into
the middle 80 % of each range, which on many robots is a straight, singular arm (iCub, TIAGo
dual, Alex, the simple humanoid): the ball catch then relaxes most of its steps. The
:func:`auto_start` posture is the minimiser of a short box-constrained least-squares problem.

Chest frame (:func:`chest_frame`), worked out from the robot:

* *shoulders*: the origins of the first arm joints, left and right; if they coincide (a
  clavicle joint on the mid-line), the first pair of corresponding arm joints whose origins
  are apart;
* *lateral* axis ``y_c``: right shoulder -> left shoulder, made horizontal (world +z is up, as
  in the ball-catch path); *forward* ``x_c = y_c x z``, the horizontal direction perpendicular
  to the shoulder line on the side a robot faces when its left arm is on its left. This is
  *not* the root frame's +x: iCub's root frame points backwards, and ``y_c x z`` is -x there.
  If the shoulder line is (nearly) vertical (a URDF whose up axis is not +z), *up* is taken as
  the direction from the root to the shoulders, perpendicular to the shoulder line;
* *arm length* ``L``: the summed distances between consecutive arm-joint origins and the hand.

Hand targets (:func:`chest_targets`): each hand ``0.5 L`` in front of its shoulder, ``0.35 L``
below it (about 0.6 L from the shoulder: the elbow bent by about 75 deg, as when holding a
ball), so the hands are one shoulder width apart (but at least ``0.4 L``, at most ``1.2 L``).
For a waypoints task with absolute positions the targets are the first waypoint instead, and
``w_p`` below is multiplied by ``WAYPOINT_WEIGHT = 100`` (the hands should start there).

Cost, per arm ``a`` (the two arms do not share a joint, so the problem splits), over the arm
joints not given explicitly (those keep their values; the torso joints, when the robot controls
them, are held at their given value, or the neutral one clipped into the middle 80 % of their
range -- upright on Talos -- so the torso's share of the reach is left to the run)::

    C_a(q) = w_p |p_a(q) - p*_a|^2 / L_a^2                       hand at its target
           + w_s (s_ref / s_a(q))^2                              away from singularity/limits
           + w_n sum_i ((q_i - q_n,i) / span_i)^2                close to neutral
           + w_g sum_i (dist(q_i, [L-_i(T), L+_i(T)]) / span_i)^2   towards the final band

* ``s_a = sigma_min(J_a(q) R(q)) / L_a``: the smallest singular value of the hand's 3 x n_a
  position Jacobian [m/rad] with its columns scaled by ``R_ii = min(d_i, qd_max_i / nu, pi)``
  [rad], divided by the arm length (dimensionless); ``d_i`` is the distance of joint i to the
  nearer of its limits at t = 0 (a continuous joint has none: ``R_ii`` is the cap). ``nu R_ii``
  is the speed at which the velocity bounds ``nu (L - q)`` let joint i move towards its limit,
  so ``nu L_a s_a`` [m/s] is a hand speed the arm can reach in every direction at the start:
  it is small near a singularity *and* near a limit, and ``1 / s_a`` blows up at either.
  ``s_ref = 0.1``.
* ``q_n``: the neutral posture clipped into the box; ``span_i``: the width of joint i's box
  [rad or m]; ``L(T)``: the moving limits at the end of the horizon T, where the gesture
  band has closed the most (without a gesture they are the URDF limits: the term is 0).
* weights ``(w_p, w_s, w_n, w_g) = (1, 0.2, 1e-3, 1e-2)``.

Constraint: ``q`` in the box of :func:`start_box` (the URDF limits, the GDDF band and the
method's moving limits at t = 0, each shrunk by ``margin`` = 10 % of its width on both sides).
Solver: Levenberg-Marquardt, each step a box-constrained least-squares QP solved by ProxQP;
the Jacobian of ``1 / s_a`` by forward differences. Several starts (the neutral posture and
``starts - 1`` uniform samples of the box drawn with ``seed``: deterministic), the best per
arm kept. About 0.1 s for two 7-joint arms on a 2-core machine.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
import proxsuite

from ..exceptions import MGDDFError, TaskError
from ..maths.bounds import BoundParams, gesture_band, moving_limits
from .robot import DualArm

START_MODES = ("auto", "neutral")
START_MARGIN = 0.1      # share of each joint's box width kept free on both sides at t = 0
FORWARD = 0.5           # hand target: forward of the shoulder [arm lengths]
BELOW = 0.35            # hand target: below the shoulder [arm lengths]
WEIGHTS = (1.0, 0.2, 1e-3, 1e-2)  # (w_p, w_s, w_n, w_g) of the cost
WAYPOINT_WEIGHT = 100.0  # w_p is multiplied by this for explicit targets (a first waypoint)
S_REF = 0.1             # reference of the normalised reach measure s_a
_UP = np.array([0.0, 0.0, 1.0])


def check_start_mode(mode: str, source: str = "start") -> str:
    """``mode`` if it is one of ``START_MODES``, else :class:`.TaskError` (one line)."""
    if mode not in START_MODES:
        raise TaskError(f"{source} = {mode!r} is not a start mode; choose one of: "
                        f"{', '.join(START_MODES)}")
    return mode


def given_mask(robot: DualArm) -> np.ndarray:
    """(n,) bool: the arm joints whose start value is given in ``robot.posture``."""
    return np.array([name in robot.posture for name in robot.joint_names], bool)


def _fixed_mask(robot: DualArm) -> np.ndarray:
    """(n,) bool: the joints :func:`auto_start` does not search: those with a given start
    value and the torso's (held at its given or neutral value, upright by default)."""
    fixed = given_mask(robot)
    fixed[robot.torso_idx] = True
    return fixed


# ---------------------------------------------------------------------- chest frame
@dataclass(frozen=True)
class ChestFrame:
    """Where the robot's chest is and which way it faces (world frame, metres).

    shoulders: (2, 3) left and right shoulder (arm-joint origins). centre: (3,) their midpoint.
    lateral, forward, up: (3,) unit vectors (right -> left, facing direction, up).
    arm_length: (2,) left and right arm length [m]. width: shoulder distance [m].
    """

    shoulders: np.ndarray
    centre: np.ndarray
    lateral: np.ndarray
    forward: np.ndarray
    up: np.ndarray
    arm_length: np.ndarray
    width: float


def _unit(v: np.ndarray) -> np.ndarray | None:
    norm = float(np.linalg.norm(v))
    return v / norm if norm > 1e-9 else None


def chest_frame(robot: DualArm, q: np.ndarray | None = None) -> ChestFrame:
    """The :class:`ChestFrame` of ``robot`` at arm posture ``q`` (default: neutral)."""
    m, d = robot.model, robot.data
    q = robot.neutral() if q is None else np.asarray(q, float)
    pin.forwardKinematics(m, d, robot.configuration(q))
    pin.updateFramePlacements(m, d)
    arms = tuple([robot.joint_names[i] for i in robot.arm_indices(a)] for a in (0, 1))
    frames = (robot.left_frame_id, robot.right_frame_id)
    origins = [np.array([d.oMi[m.getJointId(n)].translation for n in names]) for names in arms]
    lengths = np.empty(2)
    for a in range(2):
        pts = np.vstack([origins[a], d.oMf[frames[a]].translation[None]])
        lengths[a] = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
    scale = max(float(lengths.mean()), 1e-3)
    k = 0
    for k in range(min(robot.n_left, robot.n_right)):
        if np.linalg.norm(origins[0][k] - origins[1][k]) > 0.05 * scale:
            break
    shoulders = np.stack([origins[0][k], origins[1][k]])
    centre = shoulders.mean(axis=0)
    line = shoulders[0] - shoulders[1]
    if _unit(line) is None:  # the arms start at one point: use the hands' neutral positions
        line = d.oMf[frames[0]].translation - d.oMf[frames[1]].translation
    line = _unit(line) if _unit(line) is not None else np.array([0.0, 1.0, 0.0])
    up = _UP
    if abs(float(line @ _UP)) > 0.7:  # shoulder line (nearly) vertical: up = root -> chest
        up = _unit(centre - (line @ centre) * line)
        if up is None:
            raise TaskError(f"{robot.urdf_path.name}: cannot tell up from the shoulders; give "
                            f"the arm start posture (--posture) or --start neutral")
    lateral = _unit(line - (line @ up) * up)
    if lateral is None:  # cannot happen: up is never parallel to the shoulder line
        lateral = np.array([0.0, 1.0, 0.0])
    forward = np.cross(lateral, up)
    width = float(np.linalg.norm((shoulders[0] - shoulders[1]) - ((shoulders[0] - shoulders[1])
                                                                   @ up) * up))
    return ChestFrame(shoulders, centre, lateral, forward, up, lengths, width)


def chest_targets(chest: ChestFrame, forward: float = FORWARD, below: float = BELOW
                  ) -> np.ndarray:
    """Hand targets (2, 3) [m]: in front of the chest, one shoulder width apart (see module)."""
    L = chest.arm_length
    half = 0.5 * float(np.clip(chest.width, 0.4 * L.mean(), 1.2 * L.mean()))
    out = np.empty((2, 3))
    for a, sign in ((0, 1.0), (1, -1.0)):
        out[a] = (chest.centre + sign * half * chest.lateral + forward * L[a] * chest.forward
                  - below * L[a] * chest.up)
    return out


# ---------------------------------------------------------------------- box
def limits_at(robot: DualArm, goal_lower: np.ndarray, goal_upper: np.ndarray,
              bound_params: BoundParams, duration: float, dt: float,
              t: float | np.ndarray = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """The tightest of the URDF limits, the GDDF band ``Theta_set(t)`` and the method's moving
    limits ``L(t)`` [rad or m]: (n,) each for a scalar ``t`` [s], (T, n) for ``t`` of shape
    (T,). Continuous joints stay unbounded (``-inf, inf``)."""
    lo, hi = gesture_band(t, robot.q_min, robot.q_max, goal_lower, goal_upper,
                          bound_params.tau(duration), bound_params.rho)
    lo, hi = np.maximum(lo, robot.q_min), np.minimum(hi, robot.q_max)
    try:
        ll, lu = moving_limits(bound_params, t, robot.q_min, robot.q_max, goal_lower,
                               goal_upper, duration, robot.qd_max, dt)
        ll, lu = np.asarray(ll, float).reshape(lo.shape), np.asarray(lu, float).reshape(hi.shape)
        ok = ll <= lu
        lo = np.where(ok, np.maximum(lo, ll), lo)
        hi = np.where(ok, np.minimum(hi, lu), hi)
    except (MGDDFError, ValueError):  # bad parameters: the planner reports them
        pass
    return lo, hi


def _limits_at_start(robot: DualArm, goal_lower: np.ndarray, goal_upper: np.ndarray,
                     bound_params: BoundParams, duration: float, dt: float
                     ) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = limits_at(robot, goal_lower, goal_upper, bound_params, duration, dt, 0.0)
    return np.where(np.isfinite(lo), lo, -math.pi), np.where(np.isfinite(hi), hi, math.pi)


def start_box(robot: DualArm, goal_lower: np.ndarray, goal_upper: np.ndarray,
              bound_params: BoundParams, duration: float, dt: float,
              margin: float = START_MARGIN) -> tuple[np.ndarray, np.ndarray]:
    """Where a start posture may lie (n,) [rad or m]: inside :func:`limits_at` at t = 0, each
    joint ``margin`` of its width away from both ends; a continuous joint in [-pi, pi]."""
    lo, hi = _limits_at_start(robot, goal_lower, goal_upper, bound_params, duration, dt)
    span = np.maximum(hi - lo, 0.0)
    return lo + margin * span, hi - margin * span


# ---------------------------------------------------------------------- box least squares
class BoxLeastSquares:
    """``argmin_x 1/2 x^T H x + g^T x`` subject to ``lo <= x <= hi``, by ProxQP (dense, box
    constraints), one QP object per size, reused."""

    def __init__(self, eps_abs: float = 1e-10) -> None:
        self.eps_abs = eps_abs
        self._qps: dict[int, proxsuite.proxqp.dense.QP] = {}

    def solve(self, H: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray
              ) -> np.ndarray:
        n = g.size
        qp = self._qps.get(n)
        if qp is None:
            qp = proxsuite.proxqp.dense.QP(n, 0, 0, True)
            qp.settings.eps_abs = self.eps_abs
            qp.settings.eps_rel = 0.0
            qp.settings.verbose = False
            qp.settings.max_iter = 200
            qp.settings.max_iter_in = 100
            qp.init(H, g, None, None, None, None, None, lo, hi)
            self._qps[n] = qp
        else:
            qp.update(H=H, g=g, l_box=lo, u_box=hi, update_preconditioner=True)
        qp.solve()
        return np.clip(np.array(qp.results.x, float), lo, hi)


# ---------------------------------------------------------------------- the optimisation
@dataclass(frozen=True)
class AutoStart:
    """Result of :func:`auto_start`.

    q: (n,) start posture [rad or m]. targets: (2, 3) hand targets [m]; hands: (2, 3) hand
    positions at ``q`` [m]. sigma_min: (2,) smallest singular value of each hand's position
    Jacobian [m/rad]. cost: (2,) final cost per arm. box: the (lo, hi) of :func:`start_box`.
    chest: the :class:`ChestFrame`. seconds: wall time of the search [s].
    """

    q: np.ndarray
    targets: np.ndarray
    hands: np.ndarray
    sigma_min: np.ndarray
    cost: np.ndarray
    box: tuple[np.ndarray, np.ndarray]
    chest: ChestFrame
    seconds: float


class _Arm:
    """Residuals of one arm's cost (module doc) over its free joints ``idx``."""

    def __init__(self, robot: DualArm, side: int, idx: np.ndarray, target: np.ndarray,
                 length: float, q_n: np.ndarray, span: np.ndarray, limits: tuple[np.ndarray,
                 np.ndarray], cap: np.ndarray, final: tuple[np.ndarray, np.ndarray],
                 weights: Sequence[float]) -> None:
        self.robot, self.idx, self.target = robot, idx, target
        self.rows = slice(3 * side, 3 * side + 3)
        self.arm = robot.arm_indices(side)
        self.L = length
        self.lim_lo, self.lim_hi = limits[0][self.arm], limits[1][self.arm]
        self.cap = cap[self.arm]
        self.free = ~robot.continuous[self.arm]
        w_p, w_s, w_n, w_g = (math.sqrt(w) for w in weights)
        self.w_p, self.w_s = w_p / length, w_s * S_REF
        self.q_n, self.w_reg = q_n[idx], w_n / span[idx]
        self.w_goal = w_g / span[idx]
        self.final_lo, self.final_hi = final[0][idx], final[1][idx]

    def room(self, q: np.ndarray) -> np.ndarray:
        """Per arm joint: its distance to the nearer limit, capped [rad or m]."""
        qa = q[self.arm]
        d = np.minimum(qa - self.lim_lo, self.lim_hi - qa)
        return np.where(self.free, np.clip(d, 1e-6, self.cap), self.cap)

    def _eval(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        p, J = self.robot.kinematics(q)
        Ja = J[self.rows][:, self.arm] * self.room(q)
        s = float(np.linalg.svd(Ja, compute_uv=False)[-1]) / self.L
        return p[self.rows].copy(), J[self.rows][:, self.idx].copy(), max(s, 1e-9)

    def residual(self, q: np.ndarray) -> tuple[np.ndarray, float]:
        p, _, s = self._eval(q)
        qi = q[self.idx]
        outside = qi - np.clip(qi, self.final_lo, self.final_hi)
        r = np.concatenate([self.w_p * (p - self.target), [self.w_s / s],
                            self.w_reg * (qi - self.q_n), self.w_goal * outside])
        return r, s

    def jacobian(self, q: np.ndarray, s: float) -> np.ndarray:
        _, Jp, _ = self._eval(q)
        h = 1e-6
        ds = np.empty(self.idx.size)
        qh = q.copy()
        for k, i in enumerate(self.idx):
            qh[i] = q[i] + h
            ds[k] = (self._eval(qh)[2] - s) / h
            qh[i] = q[i]
        qi = q[self.idx]
        outside = (qi < self.final_lo) | (qi > self.final_hi)
        return np.vstack([self.w_p * Jp, (-self.w_s / (s * s)) * ds[None],
                          np.diag(self.w_reg), np.diag(self.w_goal * outside)])


def _levenberg_marquardt(arm: _Arm, q: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                         box: BoxLeastSquares, max_iter: int) -> tuple[np.ndarray, float]:
    idx = arm.idx
    q = q.copy()
    r, s = arm.residual(q)
    cost = float(r @ r)
    mu = 1e-3
    A = arm.jacobian(q, s)
    for _ in range(max_iter):
        H = A.T @ A
        g = A.T @ r
        damp = mu * (np.diag(H) + 1e-12)
        step = box.solve(H + np.diag(damp), g, lo[idx] - q[idx], hi[idx] - q[idx])
        q_new = q.copy()
        q_new[idx] = np.clip(q[idx] + step, lo[idx], hi[idx])
        r_new, s_new = arm.residual(q_new)
        cost_new = float(r_new @ r_new)
        if cost_new < cost:
            done = cost - cost_new < 1e-9 * cost or float(np.abs(step).max()) < 1e-8
            q, r, s, cost = q_new, r_new, s_new, cost_new
            if done:
                break
            mu = max(mu / 3.0, 1e-9)
            A = arm.jacobian(q, s)
        else:
            mu *= 4.0
            if mu > 1e8:
                break
    return q, cost


def auto_start(robot: DualArm, goal_lower: np.ndarray, goal_upper: np.ndarray,
               bound_params: BoundParams, duration: float, dt: float,
               targets: np.ndarray | None = None, *, margin: float = START_MARGIN,
               starts: int = 6, seed: int = 0, max_iter: int = 40,
               weights: Sequence[float] = WEIGHTS) -> AutoStart:
    """Search the start posture of ``robot`` (see the module doc for the cost and the box).

    goal_lower, goal_upper: (n,) goal band [rad or m]; bound_params, duration [s], dt [s]: the
    planner's, for the GDDF band and moving limits at t = 0. targets: (2, 3) hand targets [m]
    (default :func:`chest_targets`; given targets, e.g. an absolute first waypoint, weigh
    ``WAYPOINT_WEIGHT`` times more). Arm joints named in ``robot.posture`` keep their values.
    starts: number of starting points (the neutral posture and ``starts - 1`` seeded samples of
    the box); max_iter: Levenberg-Marquardt iterations per start.
    """
    t0 = time.perf_counter()
    limits = _limits_at_start(robot, goal_lower, goal_upper, bound_params, duration, dt)
    span0 = np.maximum(limits[1] - limits[0], 0.0)
    lo, hi = limits[0] + margin * span0, limits[1] - margin * span0
    cap = np.minimum(robot.qd_max / bound_params.nu, math.pi)
    final = limits_at(robot, goal_lower, goal_upper, bound_params, duration, dt, duration)
    given = _fixed_mask(robot)  # given start values, and the torso (held: module doc)
    q_given = robot.start_posture()  # given values (checked) and neutral for the rest
    lo = np.where(given, q_given, lo)
    hi = np.where(given, q_given, hi)
    q_n = np.clip(np.zeros(robot.n), lo, hi)
    q_n[given] = q_given[given]
    chest = chest_frame(robot, q_n)
    tg = chest_targets(chest) if targets is None else np.asarray(targets, float).reshape(2, 3)
    if targets is not None:
        weights = (weights[0] * WAYPOINT_WEIGHT, *weights[1:])
    span = np.where(hi - lo > 1e-9, hi - lo, 1.0)
    rng = np.random.default_rng(seed)
    seeds = [q_n] + [np.where(given, q_n, rng.uniform(lo, hi)) for _ in range(starts - 1)]
    box = BoxLeastSquares()
    q = q_n.copy()
    cost = np.zeros(2)
    for side in (0, 1):
        arm_idx = robot.arm_indices(side)
        idx = arm_idx[~given[arm_idx]]
        if idx.size == 0:
            continue
        arm = _Arm(robot, side, idx, tg[side], float(chest.arm_length[side]), q_n, span,
                   limits, cap, final, weights)
        best, best_cost = None, math.inf
        for s0 in seeds:
            qs = q_n.copy()
            qs[idx] = s0[idx]
            qa, c = _levenberg_marquardt(arm, qs, lo, hi, box, max_iter)
            if c < best_cost - 1e-12:
                best, best_cost = qa, c
        q[idx] = best[idx]
        cost[side] = best_cost
    robot.check_posture(q)
    p, J = robot.kinematics(q)
    sig = np.array([np.linalg.svd(J[:3, robot.left_idx], compute_uv=False)[-1],
                    np.linalg.svd(J[3:, robot.right_idx], compute_uv=False)[-1]])
    return AutoStart(q, tg, p.reshape(2, 3).copy(), sig, cost, (lo, hi), chest,
                     time.perf_counter() - t0)


def auto_start_posture(robot: DualArm, goal_lower: np.ndarray, goal_upper: np.ndarray,
                       bound_params: BoundParams, duration: float, dt: float,
                       targets: np.ndarray | None = None, **options: object) -> np.ndarray:
    """The start posture (n,) [rad or m] of :func:`auto_start` (same arguments).

    If every arm joint is given in ``robot.posture`` this is exactly
    :meth:`.DualArm.start_posture` (no search).
    """
    if _fixed_mask(robot).all():
        return robot.start_posture()
    return auto_start(robot, goal_lower, goal_upper, bound_params, duration, dt, targets,
                      **options).q  # type: ignore[arg-type]
