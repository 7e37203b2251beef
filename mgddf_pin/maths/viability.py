"""Acceleration limits with joint-position bounds that stay viable in discrete time (issue 14).

Pure maths, vectorised over joints (last axis); the step's box and ``G`` are compiled (numba)
loops over the joints, one implementation each (:func:`viable_box_into`, ``_stoppable``).
Angles in rad (metres for prismatic joints), velocities in rad/s, accelerations in rad/s^2,
times in s.

Model (per joint, control period ``dt``): the command ``qd_k`` is held over one period::

    q_{k+1} = q_k + dt qd_k,        |qd_k - qd_{k-1}| <= a_max dt,        |qd_k| <= qd_max,

and the URDF limits ``q_min <= q <= q_max`` must never be crossed. The *state* at step k is the
pair ``(q_k, qd_{k-1})``: the posture reached and the velocity that took the joint there (the
previous command); the next command can differ from it by at most ``delta = a_max dt`` [rad/s].
This is the setting of A. Del Prete, "Joint position and velocity bounds in discrete-time
acceleration/torque control of robot manipulators", IEEE RA-L 3(1), 2018: position bounds are
turned into velocity bounds that account for the distance the joint needs to brake.

Braking in discrete time. Let ``v >= 0`` be the previous command. The fastest admissible stop
commands ``max(v - delta, 0), max(v - 2 delta, 0), ...`` and covers the *braking distance*

    D(v) = dt sum_{j >= 1} max(v - j delta, 0) = dt m (v - delta (m + 1) / 2),   m = floor(v/delta)

[rad] (:func:`braking_distance`); every other admissible sequence covers at least the same before
its velocity is <= 0 (its j-th command is >= v - j delta). ``D(v) <= v^2 / (2 a_max)``, and
``D(v) = v^2 / (2 a_max) - v dt / 2 + O(a_max dt^2)``. A state ``(q, v)`` is *viable* (can stop
before both limits) iff

    q_min <= q <= q_max,   q + D(max(v, 0)) <= q_max,   q - D(max(-v, 0)) >= q_min

(:func:`is_viable`; necessary and sufficient: the fastest stop never needs more velocity).

Choosing the command ``v`` at posture q puts the joint in the state ``(q + dt v, v)``, which is
viable w.r.t. ``q_max`` iff ``F(v) <= q_max - q`` with the *stopping distance* of a command

    F(v) = dt v + D(v) = dt (m + 1)(v - m delta / 2),  m = floor(v / delta)   (v >= 0),
    F(v) = dt v                                                                  (v < 0).

F is continuous, strictly increasing, convex and piecewise linear; it is the upper envelope of
its pieces' lines ``F_j(v) = dt (j + 1)(v - j delta / 2)``, j = 0, 1, ..., so the largest
command whose stopping distance fits in ``d`` [rad] has the closed form

    G(d) = max {v : F(v) <= d} = min_{j >= 0} [ d / (dt (j + 1)) + j delta / 2 ]

(:func:`stoppable_velocity`); the bracket is convex in j, so the minimum is at
``j = floor(x)`` or ``floor(x) + 1`` with ``x = sqrt(2 d / (dt delta)) - 1`` (j = 0 for
``d <= 0``: ``G(d) = d / dt``, back to the limit in one step). ``F(G(d)) = d`` exactly, and
``D(v) = F(v - delta)`` for ``v >= delta``, so the largest previous command from which a joint
``d`` away from its limit can still stop is ``G(d) + delta`` (:func:`max_viable_speed`).
Continuous-time check: ``G(d) ~ sqrt(2 a_max d)`` for ``d >> a_max dt^2``.

The box (:class:`ViableBox`, :func:`viable_velocity_box`) is built from

* (A) *acceleration and velocity limits*: ``[qd_{k-1} - delta, qd_{k-1} + delta]`` and
  ``[-qd_max, qd_max]``; the velocity box is projected onto the acceleration box;
* (V) *URDF viability*: ``[-G(q - q_min), G(q_max - q)]``, projected onto (A): together the
  *hard box* H (``hard_lo, hard_hi``);
* (Z) the moving-limit box of eq. (34), :func:`mgddf_pin.maths.bounds.velocity_bounds`;
* (B) *band braking*: ``[-G(max(q - L-, 0)), G(max(L+ - q, 0))]``: a command from which the
  joint can still stop before the moving limit as it is now; (Z) is projected onto (B) (inside
  the band they overlap); together the *soft box* S (``soft_lo, soft_hi``).

The returned box is S projected onto H: ``S ∩ H`` when they overlap, otherwise the single point
of H nearest to S (the allowed command pointing furthest towards the band), and then
``band_conceded`` is True for that joint. Every projection is ``clip(x, lo, hi)`` of an ordered
pair onto an ordered interval, which is monotone, hence keeps the pair ordered; that is the
priority order: acceleration, then velocity limit, then URDF viability, then the moving limit.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numba import boolean, float64, njit, types, void

from ..exceptions import ParameterError

FloatArray = np.ndarray | float

_BIG = 1e30
"""Distances beyond this [rad] (unbounded / continuous joints) are clamped to it; G stays finite."""

_F64 = np.dtype(np.float64)

CONCEDE_TOL = 1e-12
"""A gap [rad/s] between the soft and the hard box below which the band is not reported conceded
(round-off, e.g. a joint gliding exactly along eq. (34))."""


def braking_distance(v: FloatArray, a_max: FloatArray, dt: float) -> np.ndarray:
    """Least distance [rad] a joint whose previous command was ``v`` [rad/s] covers before its
    velocity is <= 0, when each command may differ from the last by at most ``a_max dt``.

    ``D(|v|) = dt m (|v| - delta (m + 1) / 2)`` with ``delta = a_max dt`` [rad/s] and
    ``m = floor(|v| / delta)``: the sum of the held commands ``|v| - j delta > 0`` times ``dt``.
    It is measured from the posture that command ``v`` has already reached, in the direction
    of ``v``. ``a_max`` [rad/s^2] > 0, ``dt`` [s] > 0.
    """
    v = np.abs(np.asarray(v, float))
    delta = np.asarray(a_max, float) * dt
    m = np.floor(v / delta)
    return dt * m * (v - 0.5 * delta * (m + 1.0))


def stopping_distance(v: FloatArray, a_max: FloatArray, dt: float) -> np.ndarray:
    """``F(v) = dt v + D(max(v, 0))`` [rad]: how far beyond the current posture a joint gets
    that is commanded ``v`` [rad/s] now and then brakes as hard as ``a_max`` [rad/s^2] allows.
    Signed: negative for ``v < 0`` (``F(v) = dt v``). Increasing in ``v``."""
    v = np.asarray(v, float)
    return dt * v + braking_distance(np.maximum(v, 0.0), a_max, dt)


@njit(float64(float64, float64, float64), cache=True, inline="always")
def _stoppable(d, delta, dt):
    """``G(d)`` for one joint: ``delta = a_max dt`` [rad/s], ``dt`` [s] (module docstring).

    ``G(d) = min(g_j, g_{j+1})``, ``g_j = d / (dt (j + 1)) + j delta / 2``,
    ``j = max(floor(sqrt(2 d / (dt delta)) - 1), 0)``; ``d`` is clamped to ``_BIG`` first.
    """
    d = min(d, _BIG)
    j = max(np.floor(math.sqrt(max(d * (2.0 / dt) / delta, 0.0)) - 1.0), 0.0)
    g_j = d / ((j + 1.0) * dt) + j * delta * 0.5
    g_next = j * delta * 0.5 + delta * 0.5 + d / ((j + 2.0) * dt)
    return min(g_j, g_next)


@njit(void(types.Array(float64, 1, "A", readonly=True), types.Array(float64, 1, "A", readonly=True),
           float64, float64[:]), cache=True)
def _stoppable_into(d, delta, dt, out):
    """``out[i] = G(d[i])`` with ``delta[i]`` (flat arrays)."""
    for i in range(d.shape[0]):
        out[i] = _stoppable(d[i], delta[i], dt)


def stoppable_velocity(distance: FloatArray, a_max: FloatArray, dt: float) -> np.ndarray:
    """``G(d)``: the largest command [rad/s] after which a joint ``distance`` [rad] short of its
    limit can still stop before it: ``max {v : dt v + D(v) <= d}``, see the module docstring.

    ``G(d) = min_{j >= 0} [d / (dt (j + 1)) + j a_max dt / 2]``; ``G(d) = d / dt`` for
    ``d <= 0``; ``G(d) ~ sqrt(2 a_max d)`` for large d. Infinite distances give a huge finite
    value. ``a_max`` [rad/s^2] > 0, ``dt`` [s] > 0.
    """
    d, delta = np.broadcast_arrays(np.asarray(distance, float), np.asarray(a_max, float) * dt)
    shape = d.shape
    d = np.ascontiguousarray(d, dtype=float).reshape(-1)
    delta = np.ascontiguousarray(delta, dtype=float).reshape(-1)
    out = np.empty_like(d)
    _stoppable_into(d, delta, float(dt), out)
    return out.reshape(shape)


def max_viable_speed(distance: FloatArray, a_max: FloatArray, dt: float) -> np.ndarray:
    """Largest previous command [rad/s] towards a limit ``distance`` [rad] away (>= 0) from
    which the joint can still stop before it: ``G(d) + a_max dt``; inverse of
    :func:`braking_distance` (``D(G(d) + delta) = d``)."""
    return stoppable_velocity(distance, a_max, dt) + np.asarray(a_max, float) * dt


def required_a_max(speed: float, distance: float, dt: float) -> float:
    """Smallest acceleration limit [rad/s^2] (to ~1e-10 relative, rounded up) with which a joint
    moving at ``speed`` [rad/s] towards a limit ``distance`` [rad] >= 0 away can stop before it.

    ``D`` decreases with ``a_max``; ``a = speed / dt`` stops in one step (D = 0) and
    ``a = speed^2 / (2 distance)`` suffices since ``D(v) <= v^2 / (2 a)``; bisection below.
    """
    v, d = abs(float(speed)), float(distance)
    if v == 0.0:
        return 0.0
    if d < 0:
        return math.inf
    hi = v / dt if d == 0 else min(v / dt, v * v / (2.0 * d))
    lo = 0.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid <= lo or mid >= hi or hi - lo <= 1e-10 * hi:
            break
        if float(braking_distance(v, mid, dt)) <= d:
            hi = mid
        else:
            lo = mid
    return hi


def is_viable(
    q: FloatArray,
    qd: FloatArray,
    q_min: FloatArray,
    q_max: FloatArray,
    a_max: FloatArray,
    dt: float,
    tol: float = 1e-12,
) -> np.ndarray:
    """Per joint: can the state (posture ``q`` [rad], previous command ``qd`` [rad/s]) stop
    before its URDF limits with ``a_max`` [rad/s^2] and period ``dt`` [s]? (bool array)

    True iff ``q_min <= q <= q_max``, ``q + D(qd) <= q_max`` for ``qd > 0`` and
    ``q - D(-qd) >= q_min`` for ``qd < 0`` (:func:`braking_distance`), each up to ``tol``
    [rad]. Exact for the model of the module docstring (not only sufficient). This is
    condition (H1) of :class:`ViableBox`.
    """
    q, qd = np.asarray(q, float), np.asarray(qd, float)
    q_min, q_max = np.asarray(q_min, float), np.asarray(q_max, float)
    reach = braking_distance(qd, a_max, dt)
    with np.errstate(invalid="ignore"):
        up = np.where(qd > 0, q + reach, q)
        down = np.where(qd < 0, q - reach, q)
        return (q >= q_min - tol) & (q <= q_max + tol) & (up <= q_max + tol) & (
            down >= q_min - tol)


def check_viable(
    q: FloatArray,
    qd: FloatArray,
    q_min: FloatArray,
    q_max: FloatArray,
    a_max: FloatArray,
    dt: float,
    names: Sequence[str] | None = None,
    tol: float = 1e-12,
) -> None:
    """Raise :class:`.ParameterError` for the first joint whose start state is not viable
    (:func:`is_viable`): one line naming the joint, how far it needs to stop and how far it has,
    and what to do (the largest start speed that can stop, or the smallest a_max that can)."""
    q, qd = np.atleast_1d(np.asarray(q, float)), np.atleast_1d(np.asarray(qd, float))
    shape = np.broadcast_shapes(q.shape, qd.shape)
    q, qd = np.broadcast_to(q, shape), np.broadcast_to(qd, shape)
    q_min, q_max = np.broadcast_to(q_min, shape), np.broadcast_to(q_max, shape)
    a_max = np.broadcast_to(np.asarray(a_max, float), shape)
    ok = is_viable(q, qd, q_min, q_max, a_max, dt, tol)
    names = list(names) if names is not None else [f"joint {i + 1}" for i in range(q.size)]
    for i in np.flatnonzero(~ok):
        name, qi, vi, ai = names[i], q[i], qd[i], a_max[i]
        lo, hi = q_min[i], q_max[i]
        if not lo - tol <= qi <= hi + tol:
            raise ParameterError(
                f"{name} starts at {math.degrees(qi):.6g} deg, outside its URDF limits "
                f"[{math.degrees(lo):.6g}, {math.degrees(hi):.6g}] deg; start it inside")
        side, lim = ("upper", hi) if vi > 0 else ("lower", lo)
        left = abs(lim - qi)
        need = float(braking_distance(vi, ai, dt))
        vmax = float(max_viable_speed(left, ai, dt))
        a_need = required_a_max(vi, left, dt)
        raise ParameterError(
            f"{name} cannot stop before its {side} limit {math.degrees(lim):.6g} deg: moving at "
            f"{vi:.4g} rad/s from {math.degrees(qi):.6g} deg it needs {math.degrees(need):.4g} "
            f"deg to stop with a_max = {ai:.4g} rad/s^2 (dt = {dt:g} s) but has "
            f"{math.degrees(left):.4g} deg left; lower its speed to <= {vmax:.4g} rad/s or raise "
            f"a_max to >= {a_need:.4g} rad/s^2")


def validate_viability_params(
    q_min: FloatArray,
    q_max: FloatArray,
    qd_max: FloatArray,
    a_max: FloatArray,
    dt: float,
    nu: float | None = None,
    names: Sequence[str] | None = None,
) -> None:
    """Check condition (H0) of :class:`ViableBox` (and ``nu dt <= 1`` of eq. 34 when ``nu`` is
    given); raise :class:`.ParameterError` naming the first bad joint or parameter."""
    if not (isinstance(dt, int | float) and math.isfinite(dt) and dt > 0):
        raise ParameterError(f"dt = {dt!r} must be a finite control period > 0 s")
    if nu is not None and not (math.isfinite(nu) and nu > 0 and nu * dt <= 1.0 + 1e-12):
        raise ParameterError(f"nu = {nu!r} must be > 0 1/s with nu * dt <= 1 (dt = {dt:g} s)")
    shape = np.broadcast_shapes(*(np.shape(x) for x in (q_min, q_max, qd_max, a_max)))
    n = int(np.prod(shape)) if shape else 1
    names = list(names) if names is not None else [f"joint {i + 1}" for i in range(n)]
    lo, hi, vm, am = (np.broadcast_to(np.asarray(x, float), shape).ravel()
                      for x in (q_min, q_max, qd_max, a_max))
    for i in range(n):
        if not (np.isfinite(am[i]) and am[i] > 0):
            raise ParameterError(
                f"acceleration limit of {names[i]} is {am[i]:g} rad/s^2; it must be finite > 0")
        if not vm[i] >= 0:
            raise ParameterError(
                f"velocity limit of {names[i]} is {vm[i]:g} rad/s; it must be >= 0")
        if not lo[i] <= hi[i]:
            raise ParameterError(
                f"URDF limits of {names[i]} [{lo[i]:g}, {hi[i]:g}] rad are not ordered; swap them")


@njit(float64(float64, float64, float64), cache=True, inline="always")
def _clip(x, lo, hi):
    """numpy's ``clip``: ``min(max(x, lo), hi)`` (the projection onto ``[lo, hi]`` when
    ``lo <= hi``)."""
    return min(max(x, lo), hi)


_A, _R = float64[:], types.Array(float64, 1, "A", readonly=True)  # outputs, inputs


@njit(void(_R, _R, _R, _R, _R, _R, _R, _R, float64, float64, _A, _A, _A, _A, _A, _A,
           boolean[:]), cache=True)
def viable_box_into(q, qd_prev, limit_lower, limit_upper, q_min, q_max, qd_max, a_max, dt, nu,
                    lo, hi, hard_lo, hard_hi, soft_lo, soft_hi, conceded):
    """The box of :class:`ViableBox` (its docstring: the steps, the guarantee, the proof), one
    joint at a time: inputs (n,) as there, outputs ``lo, hi`` (n,) [rad/s] (written last for
    each joint, so they may alias that joint's inputs), the hard and soft boxes and the
    concession flags."""
    for i in range(q.shape[0]):
        qi, v, qmax, qmin, vmax = q[i], qd_prev[i], q_max[i], q_min[i], qd_max[i]
        delta = a_max[i] * dt
        neg = -vmax
        # (A) velocity box projected onto the acceleration box
        acc_lo, acc_hi = v - delta, v + delta
        a_lo, a_hi = _clip(neg, acc_lo, acc_hi), _clip(vmax, acc_lo, acc_hi)
        # (V) URDF viability, (B) band braking: G of the four distances
        v_hi = _stoppable(qmax - qi, delta, dt)
        v_lo = -_stoppable(qi - qmin, delta, dt)
        b_hi = _stoppable(max(limit_upper[i] - qi, 0.0), delta, dt)
        b_lo = -_stoppable(max(qi - limit_lower[i], 0.0), delta, dt)
        # outside the URDF limits V may cross: keep its bound for the far limit
        if qi > qmax and v_lo > v_hi:
            v_hi = v_lo
        if v_lo > v_hi:
            v_lo = v_hi
        # H = clip(V, A)
        h_lo, h_hi = _clip(v_lo, a_lo, a_hi), _clip(v_hi, a_lo, a_hi)
        # S = clip(Z, B), Z = eq. (34) (bounds.velocity_bounds)
        z_lo = _clip((limit_lower[i] - qi) * nu, neg, vmax)
        z_hi = _clip((limit_upper[i] - qi) * nu, neg, vmax)
        s_lo, s_hi = _clip(z_lo, b_lo, b_hi), _clip(z_hi, b_lo, b_hi)
        if s_lo > s_hi:  # crossed band L- > L+: the midpoint
            s_lo = s_hi = (s_lo + s_hi) * 0.5
        hard_lo[i], hard_hi[i], soft_lo[i], soft_hi[i] = h_lo, h_hi, s_lo, s_hi
        # conceded where S and H do not meet; box = clip(S, H)
        conceded[i] = s_hi < h_lo - CONCEDE_TOL or s_lo > h_hi + CONCEDE_TOL
        lo[i], hi[i] = _clip(s_lo, h_lo, h_hi), _clip(s_hi, h_lo, h_hi)


class ViableBox:
    """Velocity box [rad/s] of one control step under acceleration limits, with preallocated
    scratch for ``n`` joints: calling it with ``out`` allocates nothing.

    After a call, per joint: ``band_conceded`` (bool) -- the moving-limit box could not be met
    and was dropped for the hard box's point nearest to it; ``hard_lo, hard_hi`` -- the hard box
    H (acceleration, velocity limit, URDF viability); ``soft_lo, soft_hi`` -- the soft box S
    (eq. 34 with band braking). All are views into scratch, overwritten by the next call.

    **Guarantee.** Let every step compute the box from ``(q_k, qd_{k-1})`` and any moving
    limits ``L-_k, L+_k`` (anything: moving, jumping, crossed, outside the URDF limits), let
    ``qd_k`` be *any* value in it and ``q_{k+1} = q_k + dt qd_k``. Conditions, per joint:

    * (H0) ``dt > 0``, ``0 < a_max < inf``, ``qd_max >= 0``, ``q_min <= q_max`` (infinite URDF
      limits allowed) -- :func:`validate_viability_params`;
    * (H1) the start state ``(q_0, qd_{-1})`` is viable (:func:`is_viable`): it can stop before
      the URDF limits with ``a_max``;
    * (H2) ``|qd_{-1}| <= qd_max``.

    Then (i) ``lo_k <= hi_k`` for every k, and (ii) ``|qd_k - qd_{k-1}| <= a_max dt``, both
    under (H0) alone, whatever the state; and (iii) under (H0)-(H2), for every k,
    ``|qd_k| <= qd_max``, ``q_min <= q_{k+1} <= q_max`` and ``(q_{k+1}, qd_k)`` is viable: the
    URDF limits are never crossed. The moving limits, ``nu`` and ``nu dt <= 1`` play no part.

    *Proof.* Write ``v = qd_{k-1}``, ``delta = a_max dt``, ``A = [A-, A+]`` the acceleration
    box with the velocity box projected on it, ``V = [V-, V+] = [-G(q_k - q_min),
    G(q_max - q_k)]``, ``H = clip(V, A)``, ``S`` the soft box, box ``= clip(S, H)``.

    (i) ``A`` is the ordered pair ``-qd_max <= qd_max`` clipped onto the ordered interval
    ``[v - delta, v + delta]``, so ordered. G is increasing with ``G(0) = 0``, so inside the
    URDF limits ``V- <= 0 <= V+``; outside, where ``V`` may cross, it is replaced by its bound
    for the far limit (the fastest return that can still stop before it). The pair (Z) of eq.
    (34) is ordered when ``L- <= L+``; (B) contains 0, so S = clip(Z, B) is ordered; a crossed
    band (``L- > L+``) is replaced by the midpoint. Clipping an ordered pair onto an ordered
    interval keeps it ordered, so ``H`` and the box are ordered.

    (ii) box ⊆ H ⊆ A ⊆ ``[v - delta, v + delta]``.

    (iii) Induction on P_k: "``(q_k, qd_{k-1})`` is viable and ``|qd_{k-1}| <= qd_max``";
    P_0 is (H1)-(H2). Assume P_k and take the braking command ``v* = sign(v) max(|v| - delta,
    0)``. It lies in ``[v - delta, v + delta] ∩ [-qd_max, qd_max]``, which is non-empty (it
    contains v), hence equal to A. For ``v >= delta``, ``F(v*) = F(v - delta) = D(v) <=
    q_max - q_k`` by P_k; for ``0 <= v < delta``, ``F(v*) = F(0) = 0 <= q_max - q_k``; so
    ``v* <= G(q_max - q_k) = V+`` (definition of G as the largest v with ``F(v) <= d``), and
    ``v* >= 0 >= V-`` since ``q_k >= q_min``. The case ``v < 0`` is the mirror image. So
    ``v* ∈ V ∩ A`` and ``H = V ∩ A`` (clip onto an interval that meets it is the
    intersection). Now let ``qd_k`` be any value in the box ⊆ H. Then ``|qd_k| <= qd_max``, and
    ``qd_k <= V+`` gives ``F(qd_k) <= q_max - q_k``: for ``qd_k >= 0`` that is ``q_{k+1} +
    D(qd_k) <= q_max`` and ``q_{k+1} >= q_k >= q_min``; for ``qd_k < 0`` it is ``q_{k+1} <
    q_k <= q_max``, and the mirror argument with ``qd_k >= V-`` gives ``q_{k+1} - D(-qd_k) >=
    q_min``. So ``(q_{k+1}, qd_k)`` is viable, i.e. P_{k+1}.  QED

    **The moving limit.** (a) If the band does not close -- ``L-_k <= L+_k``, ``L+`` is
    non-decreasing and ``L-`` non-increasing in k (e.g. constant) -- and the start state is
    viable w.r.t. ``[L-_0, L+_0]`` as well, then ``L-_k <= q_k <= L+_k`` for every k, conceded
    or not. *Proof:* with ``b = L+_k - q_k >= 0``, the box's upper end is ``max(min(S+, H+),
    H-) <= max(S+, H-)``; ``S+ <= G(b)`` (S is clipped onto B), and ``H- <= max(V-, A-)`` with
    ``V- <= 0 <= G(b)`` and ``A- = max(-qd_max, v - delta) <= max(v - delta, 0) <= G(b)`` by
    band viability, as in (iii). So ``F(qd_k) <= L+_k - q_k``: ``(q_{k+1}, qd_k)`` is viable
    w.r.t. ``L+_k <= L+_{k+1}``. Mirror for L-.  (b) If moreover the band is constant,
    ``nu qd_max <= a_max`` and ``nu (L- - q_0) - delta <= qd_{-1} <= nu (L+ - q_0) + delta``,
    the band is never conceded: eq. (34)'s bound ``nu (L+ - q)`` then falls by ``nu dt qd <=
    a_max dt`` per step at most, so ``qd_{k-1} - delta <= S+_k`` (and mirror) holds by
    induction. Otherwise, approaching a band at ``|qd| > a_max / nu`` needs a harder
    deceleration than eq. (34)'s exponential approach (``nu |qd|``) and a band that closes
    faster than the joint can brake can be unreachable: then ``band_conceded`` is raised and
    the box is the point of H nearest to S (e.g. the hardest admissible braking), the URDF
    guarantee (iii) still holding.

    All statements hold in exact arithmetic; in floating point the limits can be overshot by
    round-off (~1e-15 rad).
    """

    def __init__(self, n: int) -> None:
        self.n = int(n)
        self._rows = np.empty((6, self.n))
        self.hard_lo, self.hard_hi, self.soft_lo, self.soft_hi, self._lo, self._hi = self._rows
        self.band_conceded = np.zeros(self.n, bool)

    def _row(self, x: FloatArray) -> np.ndarray:
        """``x`` as a float64 (n,) array (a scalar or another dtype broadcast or converted)."""
        if type(x) is np.ndarray and x.shape == (self.n,) and x.dtype is _F64:
            return x
        return np.broadcast_to(np.asarray(x, float), (self.n,))

    def __call__(
        self,
        q: np.ndarray,
        qd_prev: np.ndarray,
        limit_lower: np.ndarray,
        limit_upper: np.ndarray,
        q_min: FloatArray,
        q_max: FloatArray,
        qd_max: FloatArray,
        a_max: FloatArray,
        dt: float,
        nu: float,
        out: tuple[np.ndarray, np.ndarray] | np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The box ``(lo, hi)`` [rad/s] for posture ``q`` [rad] and previous command ``qd_prev``
        [rad/s], moving limits ``limit_lower, limit_upper`` (L-, L+) [rad], URDF limits
        ``q_min, q_max`` [rad], velocity limit ``qd_max`` [rad/s], acceleration limit ``a_max``
        [rad/s^2], period ``dt`` [s] and gain ``nu`` [1/s] of eq. (34). Arrays (n,); the limits
        may be scalars. ``out``: ``(lo, hi)`` or a (2, n) array, written in place (so it may
        alias an input); without it the result is a pair of views into scratch, overwritten
        by the next call. ``band_conceded`` etc. are updated. Nothing is validated here (see
        :func:`validate_viability_params`, :func:`check_viable`). The box is computed by
        :func:`viable_box_into`."""
        lo, hi = (self._lo, self._hi) if out is None else (out[0], out[1])
        row = self._row
        viable_box_into(row(q), row(qd_prev), row(limit_lower), row(limit_upper), row(q_min),
                        row(q_max), row(qd_max), row(a_max), float(dt), float(nu), lo, hi,
                        self.hard_lo, self.hard_hi, self.soft_lo, self.soft_hi,
                        self.band_conceded)
        return lo, hi


def viable_velocity_box(
    q: np.ndarray,
    qd_prev: np.ndarray,
    limit_lower: np.ndarray,
    limit_upper: np.ndarray,
    q_min: FloatArray,
    q_max: FloatArray,
    qd_max: FloatArray,
    a_max: FloatArray,
    dt: float,
    nu: float,
    out: tuple[np.ndarray, np.ndarray] | np.ndarray | None = None,
    box: ViableBox | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Velocity box ``(lo, hi)`` [rad/s] under acceleration limits with URDF viability; see
    :class:`ViableBox` (units, priorities, guarantee and proof). ``box``: a :class:`ViableBox`
    whose scratch is used (then, with ``out``, nothing is allocated) and whose
    ``band_conceded`` holds the per-joint flags afterwards; without it one is made per call.
    Without ``out`` the result is a fresh pair of arrays."""
    q = np.asarray(q, float)
    if box is None:
        box = ViableBox(q.size)
    lo, hi = box(q, qd_prev, limit_lower, limit_upper, q_min, q_max, qd_max, a_max, dt, nu,
                 out=out)
    if out is None:
        return lo.copy(), hi.copy()
    return lo, hi
