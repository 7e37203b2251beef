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

from numba import float64, int64, njit, types, void

_RM = types.Array(float64, 2, "A", readonly=True)
_R3 = types.Array(float64, 3, "A", readonly=True)
_RI = types.Array(int64, 1, "A", readonly=True)
_RV = types.Array(float64, 1, "A", readonly=True)
_M = types.Array(float64, 2, "C")


@njit(void(_RM, _RV, _RI, _RM, _R3, _RM, _M), cache=True)  # compiled at import
def sphere_bounds(centers, radii, kinds, positions, rotations, sizes, out):
    """``out[g, o]`` [m]: a lower bound of the distance between robot geometry ``g`` (origin
    ``centers[g]`` (G, 3) [m], bounding radius ``radii[g]`` [m]) and obstacle ``o`` (``kinds``
    (O,), ``positions`` (O, 3) [m], ``rotations`` (O, 3, 3), ``sizes`` (O, 3) [m]: module
    doc)."""
    G, O = centers.shape[0], positions.shape[0]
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
            out[g, o] = d - radii[g]
