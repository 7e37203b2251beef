"""Forward kinematics of a tree of revolute joints, compiled: every joint's world placement.

A pure function on arrays (numba, explicit signature, cached on disk), for the compiled
kernels that need the joints' placements at a posture Pinocchio has not been called on: the
collision limit's check of a candidate command at ``q + dt qd``
(:mod:`mgddf_pin.step.compiled.collision_pairs`). Units: rad, m.

**The tree** (``JOINT_WIDTH`` numbers per joint;
:func:`mgddf_pin.model.kinematic_tree.joint_table` builds it from a ``pin.Model``): joint ``j``
hangs from joint ``parent[j] < j`` (joint 0 is the world), at the fixed placement
``(R_j, t_j)`` in its parent's frame (Pinocchio's ``model.jointPlacements[j]``), and turns by
``q[iq[j]]`` about the unit axis ``a_j`` of its own frame: ``kind`` ``REVOLUTE_X``,
``REVOLUTE_Y``, ``REVOLUTE_Z`` (``a`` a unit vector of the frame: Pinocchio's
``JointModelRX/RY/RZ``) or ``REVOLUTE_AXIS`` (any unit ``a``: ``JointModelRevoluteUnaligned``).
Then (Pinocchio's ``forwardKinematics``, its ``oMi``)::

    oR_j = oR_parent R_j Rot(a_j, q_j),      ot_j = oR_parent t_j + ot_parent,
    Rot(a, q) = cos q I + sin q [a]_x + (1 - cos q) a a^T     (Rodrigues)

written into ``out[j]`` as ``[oR_j column-major (9) | ot_j (3)]``, the memory layout of a
``pin.SE3`` (so a kernel reads either the same way); ``out[0]`` is the identity. For a
coordinate axis ``Rot`` is the plane rotation of the other two columns (no ``1 - cos q``
term): the same matrix as Pinocchio's joint, to rounding. ``tests/test_joint_placements.py``
compares every joint's placement with Pinocchio's on random postures of every shipped robot
(to 1e-12 m and 1e-12 in the rotation).
"""

from __future__ import annotations

import math

from numba import float64, njit, types, void

REVOLUTE_X, REVOLUTE_Y, REVOLUTE_Z, REVOLUTE_AXIS = 0, 1, 2, 3
# a joint's row of the tree table (float64): kind, parent, index of its coordinate in q,
# its placement in the parent (R column-major, t), its axis
J_KIND, J_PARENT, J_IQ, J_R, J_T, J_AXIS, JOINT_WIDTH = 0, 1, 2, 3, 12, 15, 18

_RV = types.Array(float64, 1, "A", readonly=True)
_RM = types.Array(float64, 2, "A", readonly=True)


@njit(void(_RV, _RM, float64[:, ::1]), cache=True)
def joint_placements(q, tree, out):
    """Every joint's world placement at posture ``q`` [rad] (module doc): ``out`` (nj, 12)
    rows ``[R column-major | t]`` [-, m] for the ``nj`` rows of ``tree`` (nj, JOINT_WIDTH);
    row 0 (the world) the identity."""
    for i in range(12):
        out[0, i] = 0.0
    out[0, 0] = out[0, 4] = out[0, 8] = 1.0
    for j in range(1, tree.shape[0]):
        row = tree[j]
        p = out[int(row[J_PARENT])]
        o = out[j]
        # o = [oR_parent R_j | oR_parent t_j + ot_parent] (column-major: R[3c + r])
        for c in range(3):
            x, y, z = row[J_R + 3 * c], row[J_R + 3 * c + 1], row[J_R + 3 * c + 2]
            for r in range(3):
                o[3 * c + r] = p[r] * x + p[3 + r] * y + p[6 + r] * z
        tx, ty, tz = row[J_T], row[J_T + 1], row[J_T + 2]
        for r in range(3):
            o[9 + r] = p[r] * tx + p[3 + r] * ty + p[6 + r] * tz + p[9 + r]
        th = q[int(row[J_IQ])]
        cq, sq = math.cos(th), math.sin(th)
        kind = int(row[J_KIND])
        if kind == REVOLUTE_AXIS:  # o's rotation times Rot(a, q) (Rodrigues), row by row
            ux, uy, uz = row[J_AXIS], row[J_AXIS + 1], row[J_AXIS + 2]
            k = 1.0 - cq
            m00, m10, m20 = cq + k * ux * ux, k * ux * uy + sq * uz, k * ux * uz - sq * uy
            m01, m11, m21 = k * ux * uy - sq * uz, cq + k * uy * uy, k * uy * uz + sq * ux
            m02, m12, m22 = k * ux * uz + sq * uy, k * uy * uz - sq * ux, cq + k * uz * uz
            for r in range(3):
                a0, a1, a2 = o[r], o[3 + r], o[6 + r]
                o[r] = a0 * m00 + a1 * m10 + a2 * m20
                o[3 + r] = a0 * m01 + a1 * m11 + a2 * m21
                o[6 + r] = a0 * m02 + a1 * m12 + a2 * m22
            continue
        # a coordinate axis e: its column kept, the two others (f, g) turned in their plane
        f, g = (kind + 1) % 3, (kind + 2) % 3
        for r in range(3):
            af, ag = o[3 * f + r], o[3 * g + r]
            o[3 * f + r] = cq * af + sq * ag
            o[3 * g + r] = cq * ag - sq * af


@njit(void(_RM, _RM, float64[::1]), cache=True)
def joint_jacobians(placements, tree, J):
    """The joints' Jacobians from their placements (:func:`joint_placements`' ``out``), as
    Pinocchio's ``computeJointJacobians`` leaves ``data.J``: column ``iq[j]`` of the (6, nv)
    matrix, column-major in ``J`` (6 nv,) (``data.J``'s memory), is joint ``j``'s unit twist
    at the world origin ``[ot_j x w_j | w_j]`` [m/rad, -] with ``w_j = oR_j a_j`` (``oMi.act``
    of the revolute joint's motion subspace ``[0 | a_j]``). One column per joint of
    ``tree``, its coordinate's (``iq`` is the velocity index too: every joint one revolute
    coordinate); ``tests/test_joint_placements.py`` compares them with Pinocchio's."""
    for j in range(1, tree.shape[0]):
        row = tree[j]
        o = placements[j]
        kind = int(row[J_KIND])
        if kind == REVOLUTE_AXIS:
            ux, uy, uz = row[J_AXIS], row[J_AXIS + 1], row[J_AXIS + 2]
            wx = o[0] * ux + o[3] * uy + o[6] * uz
            wy = o[1] * ux + o[4] * uy + o[7] * uz
            wz = o[2] * ux + o[5] * uy + o[8] * uz
        else:  # the rotation's column of the axis
            wx, wy, wz = o[3 * kind], o[3 * kind + 1], o[3 * kind + 2]
        tx, ty, tz = o[9], o[10], o[11]
        c = 6 * int(row[J_IQ])
        J[c] = ty * wz - tz * wy
        J[c + 1] = tz * wx - tx * wz
        J[c + 2] = tx * wy - ty * wx
        J[c + 3], J[c + 4], J[c + 5] = wx, wy, wz


__all__ = ["REVOLUTE_X", "REVOLUTE_Y", "REVOLUTE_Z", "REVOLUTE_AXIS", "JOINT_WIDTH",
           "joint_placements", "joint_jacobians"]
