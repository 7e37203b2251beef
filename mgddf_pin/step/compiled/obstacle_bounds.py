"""The obstacles' broad phase, compiled: a lower bound of every (robot geometry, obstacle) pair's
distance from bounding spheres, without a distance call (:mod:`mgddf_pin.step.limits.obstacles`).

**The bound.** A robot geometry ``A`` lies in the ball of radius ``r_A`` [m] about its origin
``c_A`` (its bounding radius, ``collision._bounding_radius``). The
distance to a set ``B``, ``x -> d(x, B)``, is 1-Lipschitz, so for every point ``x`` of ``A``
``d(x, B) >= d(c_A, B) - |x - c_A| >= d(c_A, B) - r_A``, hence::

    d(A, B) >= d(c_A, B) - r_A                                          (1)

and the kernel writes a lower bound of ``d(c_A, B)`` per obstacle kind (``B`` at position ``p``
[m], rotation ``R``, in the root frame):

* 0, sphere of radius ``s0``: ``d(c, B) = max(|c - p| - s0, 0)``, exact;
* 1, box of half extents ``(s0, s1, s2)``: with ``u = R^T (c - p)``,
  ``d(c, B) = |max(|u| - s, 0)|`` (componentwise), exact;
* 2, capsule of radius ``s0`` and half length ``s1`` along its z axis: ``d(c, B) =
  max(|u - clip(u_z, -s1, s1) e_z| - s0, 0)``, exact;
* 3, anything else (cylinder, mesh): ``B`` lies in its ball of radius ``s0`` about ``p``, so
  ``d(c, B) >= |c - p| - s0`` (the same argument as (1)).

Each is exact or a lower bound, so by (1) every entry is ``<= d(A, B)`` (the unsigned
distance; for a penetrating pair, whose signed distance is negative, the entry is ``<= 0``:
a point ``x`` of ``A`` in ``B`` has ``d(c_A, B) <= |c_A - x| <= r_A``): a pair the broad
phase skips (its bound at or
above the influence distance) is at least that far, and no pair it skips needs a row.
``tests/test_obstacles.py`` checks (1) against coal on random poses (hypothesis).
"""

from __future__ import annotations

import math

from numba import float64, int64, njit, types, void

from .ffi import f64_view, f64_view2, f64_view3, i64_view

_RM = types.Array(float64, 2, "A", readonly=True)
_R3 = types.Array(float64, 3, "A", readonly=True)
_RI = types.Array(int64, 1, "A", readonly=True)
_RV = types.Array(float64, 1, "A", readonly=True)
_M = types.Array(float64, 2, "C")


@njit(cache=True, inline="always")
def _bounds(centers, radii, kinds, positions, rotations, sizes, out):
    """The bounds of :func:`sphere_bounds` (its docstring) into ``out``; returns their
    minimum [m] (inf without pairs)."""
    G, O = centers.shape[0], positions.shape[0]
    low = math.inf
    for o in range(O):
        k = kinds[o]
        px, py, pz = positions[o, 0], positions[o, 1], positions[o, 2]
        s0, s1, s2 = sizes[o, 0], sizes[o, 1], sizes[o, 2]
        for g in range(G):
            dx, dy, dz = centers[g, 0] - px, centers[g, 1] - py, centers[g, 2] - pz
            if k == 0 or k == 3:
                d = (dx * dx + dy * dy + dz * dz) ** 0.5 - s0
            else:
                ux = rotations[o, 0, 0] * dx + rotations[o, 1, 0] * dy + rotations[o, 2, 0] * dz
                uy = rotations[o, 0, 1] * dx + rotations[o, 1, 1] * dy + rotations[o, 2, 1] * dz
                uz = rotations[o, 0, 2] * dx + rotations[o, 1, 2] * dy + rotations[o, 2, 2] * dz
                if k == 1:
                    ex = max(abs(ux) - s0, 0.0)
                    ey = max(abs(uy) - s1, 0.0)
                    ez = max(abs(uz) - s2, 0.0)
                    d = (ex * ex + ey * ey + ez * ez) ** 0.5
                else:
                    z = min(max(uz, -s1), s1)
                    ez = uz - z
                    d = (ux * ux + uy * uy + ez * ez) ** 0.5 - s0
            if d < 0.0 and k != 3:
                d = 0.0
            b = d - radii[g]
            out[g, o] = b
            if b < low:
                low = b
    return low


@njit(void(_RM, _RV, _RI, _RM, _R3, _RM, _M), cache=True)  # compiled at import
def sphere_bounds(centers, radii, kinds, positions, rotations, sizes, out):
    """``out[g, o]`` [m]: a lower bound of the distance between robot geometry ``g`` (origin
    ``centers[g]`` (G, 3) [m], bounding radius ``radii[g]`` [m]) and obstacle ``o`` (``kinds``
    (O,), ``positions`` (O, 3) [m], ``rotations`` (O, 3, 3), ``sizes`` (O, 3) [m]: module
    doc)."""
    _bounds(centers, radii, kinds, positions, rotations, sizes, out)


# the obstacle limit's table (ip, int64; kept alive by ObstacleLimit): sizes, then addresses
(OI_G, OI_O, OI_NJ, OI_JOINT, OI_GJ, OI_GT, OI_CENTERS, OI_RADII, OI_KINDS, OI_POS, OI_ROT,
 OI_SIZES, OI_BOUNDS, OI_STATE, OI_QDPREV, OI_SIZE) = range(16)
# its state (int64): 1 while Python must write the rows (rows held, or no fused rows: the
# acceleration limits), 1 after a step the fused kernel found idle, that kernel's accepted
# checks (ObstacleLimit.verify_checks counts them)
OS_GATE, OS_IDLE, OS_CHECKS, OS_SIZE = range(4)
# its scalars (float64): d_i, d_s [m], max_g sum_i R_gi [m/rad], the obstacles' top speed
# [m/s], dt [s], the last bounds' minimum [m]
OF_DI, OF_DS, OF_REACH, OF_VMAX, OF_DT, OF_LMIN, OF_SIZE = range(7)


@njit(float64(int64[::1], float64[::1]), cache=True)
def robot_bounds(ip, fp):
    """The broad phase of one step from the robot's joint placements: each robot geometry's
    origin ``c_g = R_j t_g + p_j`` [m] (its parent joint's ``oMi``, read in place through the
    joint table at ``ip[OI_JOINT]``: rotation column-major, then translation; ``t_g`` its
    placement on the joint) into the centers, then :func:`sphere_bounds` at the obstacles'
    poses now into the bounds (G, O). Returns their minimum [m], also into ``fp[OF_LMIN]``."""
    G, O, NJ = ip[OI_G], ip[OI_O], ip[OI_NJ]
    joints = i64_view(ip[OI_JOINT], NJ)
    gj = i64_view(ip[OI_GJ], G)
    gt = f64_view2(ip[OI_GT], G, 3)
    centers = f64_view2(ip[OI_CENTERS], G, 3)
    for g in range(G):
        M = f64_view(joints[gj[g]], 12)  # [R col-major | t]
        x, y, z = gt[g, 0], gt[g, 1], gt[g, 2]
        for r in range(3):
            centers[g, r] = M[r] * x + M[3 + r] * y + M[6 + r] * z + M[9 + r]
    low = _bounds(centers, f64_view(ip[OI_RADII], G), i64_view(ip[OI_KINDS], O),
                  f64_view2(ip[OI_POS], O, 3), f64_view3(ip[OI_ROT], O, 3, 3),
                  f64_view2(ip[OI_SIZES], O, 3), f64_view2(ip[OI_BOUNDS], G, O))
    fp[OF_LMIN] = low
    return low


@njit(int64(int64[::1], float64[::1]), cache=True)
def obstacles_idle(ip, fp):
    """The fused step's obstacle rows (:mod:`mgddf_pin.step.compiled.fused`): 1 when the step
    needs none and Python nothing -- the gate is open (no row held from the last step, no
    acceleration limits) and every pair's bound is at or above ``d_i`` (no pair is due:
    ``ObstacleLimit.write`` would compute no distance and write no row) -- else 0 (Python
    writes the rows). Marks the step idle in the state."""
    state = i64_view(ip[OI_STATE], OS_SIZE)
    state[OS_IDLE] = 0
    if state[OS_GATE] != 0:
        return 0
    if robot_bounds(ip, fp) < fp[OF_DI]:
        return 0
    state[OS_IDLE] = 1
    return 1


@njit(int64(_RV, int64[::1], float64[::1]), cache=True)
def obstacles_accept(qd, ip, fp):
    """``ObstacleLimit.verify``'s first test on an idle step (its proof there): 1 when every
    pair is far enough that the command ``qd`` (n,) [rad/s] cannot bring one below ``d_s``,
    ``lmin - R dt max|qd_i| - v_max dt >= d_s``, else 0 (Python's verify decides)."""
    top = 0.0
    for i in range(qd.shape[0]):
        a = abs(qd[i])
        if a > top:
            top = a
    dt = fp[OF_DT]
    if fp[OF_LMIN] - fp[OF_REACH] * dt * top - fp[OF_VMAX] * dt >= fp[OF_DS]:
        return 1
    return 0


@njit(void(float64, _RI, _RM, _RM, _M), cache=True)
def linear_motion(t, idx, p0, v, positions):
    """The obstacles of constant velocity at time ``t`` [s]: ``positions[idx[j]] = p0[j] + t
    v[j]`` [m] (``p0``, ``v`` (J, 3) [m], [m/s])."""
    for j in range(idx.shape[0]):
        i = idx[j]
        for c in range(3):
            positions[i, c] = p0[j, c] + t * v[j, c]
