"""Self-collision avoidance between the arms and the body, as inequality rows of the step QP.

**Geometry.** The URDF's ``<collision>`` elements are loaded with Pinocchio
(``pin.buildGeomFromUrdf(full_model, urdf, COLLISION)``) on the full model and reduced with the
geometry-aware ``pin.buildReducedModel(full_model, [geom], locked, q_ref)``, so a geometry on a
locked link (torso, head, a gripper finger) is fixed to the body it is locked to. Meshes are
replaced by their convex hulls. Distances and witness points are computed by the compiled
kernels of :mod:`mgddf_pin.maths.distances` (closed forms for a sphere against a sphere,
capsule, cylinder or box, and for two capsules; GJK to 1e-11 m on the shapes' support
functions for the other pairs of spheres, capsules, cylinders, boxes and convex hulls, warm
started from the pair's last direction, support vertices and simplex: one iteration where the
nearest features did not change; where rounding stops it first, its lower bound when known
to 1e-10 m), and by coal through
``pin.computeDistance`` for what those hand back: contact and penetration (closer than
``maths.distances.NEAR`` = 1 um; signed: negative when two objects penetrate, coal's normal),
parallel capsules, a GJK that did not converge, other geometry. Both agree to 1e-9 m
(``tests/test_collision_speed.py``, random postures of every robot a test uses; coal's own GJK
at this module's 1e-9 m tolerance is that far from the exact distance; where the nearest
points are not unique -- parallel faces, a cylinder's side -- the witness points, and so the
rows' rotational part, may be another valid choice than coal's).

**Pairs.** Every pair of geometries on different arms, and every arm geometry against every
body geometry (a geometry that no arm joint moves: torso, head, pelvis, ...). Left out: pairs of
*adjacent* bodies (the same joint of the full model, or a joint and its parent: a link and the
link it hangs from, through fixed joints too), the pairs a task file lists
(``[collision] ignore = [["a", "b"], ...]``, link or geometry names) and the pairs that
penetrate at the start posture (structural: reported in one warning line).

**Torso.** When the robot controls its torso (``DualArm(torso=...)``) the geometries its joints
move (torso, head) are moving bodies: paired with both arms and with the fixed body (legs),
their rows carry the torso's columns; the body the torso is mounted on (the pelvis) counts as
adjacent to them.

**The guarantee** (:meth:`CollisionLimit.verify`). Write ``d_k`` for a pair's distance at the
posture ``q_k`` of step k, ``qd_k`` the command and ``q_(k+1) = q_k + dt qd_k`` (the planner
integrates exactly this). The controller accepts a command only when every row limit's
``verify`` accepts it (``Controller._accept``), else it re-solves with the corrective rows
``verify`` wrote, then stops safely, also verified, or names the conflict
(``info.limit_conflicts``). ``verify`` computes the exact distance (as ``write``) at
``q + dt qd`` of every pair whose lower bound ``d_low - R_p |dt qd| < d_s`` (``d_low``: the
distance computed this step, or the broad phase's bound; ``R_p`` the pair's reach, below:
``|d(q') - d(q)| <= R_p |q' - q|`` for any two postures), and accepts iff each is ``>= min(d_s,
d_k) - 1e-9 m``. The joints' placements at ``q + dt qd`` come from the compiled forward
kinematics (:mod:`mgddf_pin.maths.joint_placements`: Pinocchio's ``oMi`` to 1e-12, for models
of revolute joints; Pinocchio's ``forwardKinematics`` for the others), so the fused step checks
a command itself and leaves to Python only a verify that fails or a pair for coal
(:func:`~mgddf_pin.step.compiled.collision_pairs.verify_check`).
*Claim:* in a run without a collision conflict, a kept pair with ``d_0 >= d_s`` has ``d_k >=
d_s - 1e-9 m`` at every step, on any geometry coal computes (capsules, boxes, convex hulls), and
a pair that started closer than ``d_s`` never gets closer. *Proof:* induction on k; the pairs
not checked have ``d_(k+1) >= d_low - R_p |dt qd_k| >= d_s`` by the reach bound, the others
were checked at exactly ``q_(k+1)``. (1e-9 m: coal's GJK tolerance.) The rows below make the
first solve pass ``verify`` almost always; they carry no proof of their own beyond first order.

**The velocity damper** (Faverjon & Tournassoud 1987; Kanoun 2011). For a pair ``(a, b)`` at
distance ``d`` [m] with witness points ``p_a``, ``p_b`` and unit normal ``n`` (from ``a`` to
``b``), ``d_dot = g qd`` with the gradient ``g = n^T (J_b(p_b) - J_a(p_a))`` [m/rad], where
``J_x(p)`` is the translation Jacobian of the point ``p`` fixed to body ``x`` (the joint's
LOCAL_WORLD_ALIGNED Jacobian shifted to ``p``: ``J_v + [r]_x^T J_w``, ``r = p - p_joint``). A
pair closer than the influence distance ``d_i`` gets the row::

    g qd >= -xi (d - d_s - m) / (d_i - d_s)          d < d_i
    g qd >= 0                                         a pair that started closer than d_s,
                                                      until it is out

``d_s`` the security distance [m], ``xi`` the convergence gain [m/s], ``m`` the aim above
``d_s`` (``ROW_MARGIN``, 1 um: room for the distance's curvature; with acceleration limits
``BRAKING_RESERVE``). Without acceleration limits ``qd = 0`` meets every row of a pair
above the aim. Each pair's *slip* ``sigma`` [m/s] is measured: how much faster its distance
fell over the last step than its row predicted (``(d_k + dt g_k qd_k - d_(k+1)) / dt``, the
larger of the last one and 0.9 times the previous slip); the braking rows use it (below). Asking
it back in the damper row (tried) made the Talos swap stop safely 1484 times instead of 87 (with
28 rows; the 24 rows kept now, fewer pairs have rows there: 1234 safe stops of 4000 steps).

**Choice of xi (discrete time).** With ``d_(k+1) ~ d_k + dt d_dot_k`` the row gives ``d_(k+1) -
d_s >= (d_k - d_s)(1 - dt xi / (d_i - d_s))``, which stays >= 0 when ``xi <= (d_i - d_s) /
dt``; we keep a factor 2 (``xi dt <= (d_i - d_s) / 2``, checked, a one-line
:class:`~mgddf_pin.exceptions.ParameterError`). Defaults ``d_s = 0.01 m``, ``d_i = 0.05 m``,
``xi = 1 m/s``.

**Why the meshes slipped** (issue 33; ``robots`` Talos, the hands swapped at 3 s, DAQP, before
``verify``: 9.153 mm). Measured per step for each pair with a row, the distance at ``q_(k+1)``
against the row's first-order prediction ``d_k + dt g_k qd_k``: median error 5e-10 m, 1st
percentile -27 um, worst -76 um; 6172 pair-steps ended under ``d_s`` in 1817 steps, on
``arm_left_5|arm_right_5`` (1723), ``torso_2|arm_right_2`` (1550), ``torso_2|arm_left_2``
(1489), ``gripper_left_base|arm_right_4`` (1264). Of the 60 worst, 38 had both witness points
on hull *edges*, the rest a vertex against a face; halving the step halved the error (order 1.0
to 1.8 in ``h``, not 2): the convex hulls (37 to 953 vertices, triangulated) make the distance
a minimum of smooth pieces, whose gradient jumps when the nearest features change, and the
witness gradient over-predicts ``d`` by a first-order amount. A damper that pushes back at
``xi (d_s - d) / (d_i - d_s)`` balances a slip ``e`` per step at ``d_s - d = e (d_i - d_s) /
(xi dt)``: 0.8 mm for the median slip there. The embedded humanoid (cylinders capped by
spheres, spheres, a box torso) slips by second-order amounts only (under 0.1 um). Since then:
``verify`` makes every step exact and its corrective row cuts the candidate back (below).

**Corrective rows** (``verify``). For a pair at ``d0 = d_low`` (>= the target ``t``) whose
candidate lands at ``d1 < t``: across the hulls' kinks the distance along the segment from
``q`` to ``q + dt qd`` is concave, so it stays above the secant ``d0 + s (d1 - d0)``, which
meets ``t + m`` at ``s* = (d0 - t - m) / (d0 - d1)``. The row ``g+ qd' >= s* g+ qd`` (``g+``
the gradient at ``q + dt qd``, used when ``g+ qd < 0``; else the candidate's own direction,
``-qd / |qd|``) cuts the candidate back to ``s*`` along the pair's gradient and contains
``qd' = 0``, so without acceleration limits the re-solve stays feasible. With them it asks at
most half of what the acceleration box can push the pair apart (``c qd_(k-1) + |c| delta / 2``):
relaxed to the braking command instead, a pair sliding along ``d_s`` (curvature) was refused
three times and stopped in 108 steps of ``hands_cross --accel-max 5`` (9.9968 mm); so, none
(10.000 mm). ``VERIFY_ROWS`` rows are kept free for them (then free damper rows; then the
pair's own damper row, or the farthest pair's, each taken at most once a step). A damper row
taken so is masked until the next write, which rewrites it (``due_pairs`` first clears the
corrective rows, on the fused step's path as on Python's): the pair it belonged
to gets no next-distance prediction from it (its slip is not measured against another
pair's row).

**Braking rows (acceleration limits, issue 26).** With ``|qd_k - qd_(k-1)| <= delta = a_max
dt`` per joint, a pair that approaches fast cannot stop at once: as the joints' viable box does
(:mod:`mgddf_pin.maths.viability`: the discrete braking distance ``D``, the stopping distance
``F(u) = dt u + D(max(u, 0))`` of a command ``u``), the row accounts for the distance the pair
needs to brake. Let ``v = qd_(k-1)``, ``s_i = sign(g_i)`` and ``u_i = -s_i qd_i`` joint i's
*approach component* (>0: it closes the pair). The *braking command* ``v*_i = sign(v_i)
max(|v_i| - delta_i, 0)`` (every joint towards rest as fast as allowed) lies in the viable box's
hard part (acceleration, velocity, URDF viability; ``ViableBox`` proof (iii)). Continued, it
moves joint i monotonically by at most its stopping distance, so to first order (``g``
constant) the pair's distance along the whole stop stays above ``d_(k+1) - sum_i |g_i|
D_i(max(u_i, 0))``. Call the state *viable* when ``sum_i |g_i| D_i(max(u_i(v), 0)) <= d_k -
d_s``. The row asks::

    sum_i |g_i| F_i(u_i(qd)) <= d - d_s - r          (braking row; r: the reserve, below)

*Claim (first order):* (a) a command meeting it leaves a viable state; (b) from a viable state
``v*`` meets it; so a run started viable (e.g. at rest) never needs more deceleration than the
box has and never comes under ``d_s``. *Proof:* (a) ``sum |g_i| F_i(u_i) = -dt g qd + sum
|g_i| D_i(u_i^+)`` and ``d_(k+1) = d_k + dt g qd``. (b) ``F(u - delta) = D(u)`` for ``u >=
delta`` and ``F(u*) <= 0 = D(u)`` otherwise (viability's module doc), term by term. QED. ``F``
is convex, so the row is written with its chord over each joint's interval ``[u_i(v) -
delta_i, u_i(v) + delta_i]`` (the acceleration box), which lies above ``F`` there (so (a)
holds for the linear row) and equals it at ``u_i(v*)``, an end of the interval (so (b) holds),
except for a joint within ``delta`` of rest, whose line ``dt u`` misses ``F`` by at most ``dt
(u - delta)`` for ``u > delta``. Every damper and braking row is finally relaxed to ``v*``
(``l <- min(l, c v* - eps)``, ``eps <= 1e-7 m/s`` and never past ``d_s``): a no-op from a viable
state, and otherwise the rows still admit the braking command, so they never leave the QP
without a solution where ``v*`` is in the step's box.

The first-order model is the proof's limit: the gradient changes over a stop of ``T_b = max_i
(|v_i| + delta_i) / a_i`` seconds. Measured on ``hands_cross --accel-max 2``, the states it left
non-viable missed by up to 53 um (median 0.8 um), so the braking rows keep a reserve ``r =``
``BRAKING_RESERVE`` ``+ sigma T_b^2 / dt`` (``sigma``: the pair's measured slip, the
curvature's share of a step, grown over the plan). Pairs within braking reach are *due* in the
broad phase: ``d_low - d_s < R_p F(|v| + delta)`` (``|g_i| <= R_p,i``).

Pairs farther than ``d_i`` (and out of braking reach) write a trivially satisfied row (zero
row, lower bound ``-1e30``). A broad phase skips them without a distance call: a point of
geometry ``g`` moves at most ``m_g = R_g |q_k - q_(k-1)|`` between two steps (``R_g`` (n,): its
reach from each joint, an upper bound over all postures, :meth:`CollisionModel.reach`), so
``d - d_i`` of a pair is bounded below by its last computed value minus ``m_a + m_b`` summed
since (temporal coherence); when that bound goes negative, the bounding spheres about the two
geometries' origins (radius ``CollisionModel.radius``, placed from the moving joints' ``oMi``)
give another lower bound, ``|c_a - c_b| - r_a - r_b``, and the larger is kept; the distance is
computed only when both are below. *Claim:* a skipped pair is not inside ``d_i`` (nor within
braking reach). *Proof:* both bounds are lower bounds of ``d`` at the current posture (the
reach bound by induction, the spheres' by the triangle inequality), so the larger is; a pair
skipped has it ``>= d_i`` (:mod:`mgddf_pin.step.compiled.collision_pairs`; the property test
``test_broad_phase_never_skips_a_pair_inside_the_influence_distance`` tries to break it).
With more pairs inside than rows, a due pair whose lower bound is above the upper bounds of
as many pairs as there are rows (their last witness points, at the current poses) cannot get
a row, and its distance is not computed either (``due_pairs``' proof; the same rows). The
bound uses the measured postures, so it holds however the robot moved between steps. The
per-step work is one compiled call (:func:`~mgddf_pin.step.compiled.collision_pairs.due_pairs`:
the bounds, the distances, and without acceleration limits the rows) whose cost is ``O(G n +
P)`` for ``G`` geometries and ``P`` pairs at about a nanosecond a far pair, plus the due pairs'
distances; the rows' gradients come from the joint Jacobians ``data.J`` the step's kinematics
computed (``n^T (v + w x p)`` per joint column), with no Pinocchio call.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterable, Sequence

import numpy as np
import pinocchio as pin
from numba import float64, njit, types

from ...exceptions import ParameterError
from ...maths import distances as shapes
from ...maths.viability import stopping_distance
from ...model.kinematic_tree import joint_table
from ...model.robot import DualArm
from ..compiled import collision_pairs as kernels
from ..compiled.collision_pairs import (
    F_ACCEL,
    F_AIM,
    F_DECAY,
    F_DI,
    F_DS,
    F_DT,
    F_FRESH,
    F_MIN_D,
    F_SIZE,
    F_VMIN,
    F_VTOL,
    F_XI,
    G_I0,
    G_I1,
    G_JOINT,
    G_KIND,
    G_P0,
    G_R,
    G_RADIUS,
    G_S,
    G_T,
    G_V0,
    G_V1,
    GEOM_WIDTH,
    NEEDS_KINEMATICS,
    ROW_MARGIN,
    S_ACTIVE,
    S_CHECKS,
    S_DROPPED_STEPS,
    S_DUE,
    S_GATE,
    S_M_IN,
    S_MAX_ACTIVE,
    S_REJECTS,
    S_SLOTTED,
    S_VCOUNT,
    S_VVERDICT,
    W_D,
    W_N,
    W_PA,
    W_PB,
    W_WIDTH,
    classify,
    commit_rows,
    corrective_rows,
    due_pairs,
    record_rows,
    release,
    verify_check,
    verify_scan,
    write_damper,
    write_dampers,
)

INACTIVE = -1e30  # lower bound of a row that constrains nothing
DEFAULT_SECURITY = 0.01  # [m]
DEFAULT_INFLUENCE = 0.05  # [m]
DEFAULT_GAIN = 1.0  # [m/s]
SAFETY_FACTOR = 2.0  # xi dt <= (d_i - d_s) / SAFETY_FACTOR
GJK_TOLERANCE = 1e-9  # [m] coal's GJK tolerance (its default 1e-6 is a 1e-6 m noise)
NEAREST_SLACK = 1e-5  # [m] CollisionModel._nearest: pairs whose sphere bound is this far above
# the best distance found are not computed (far above coal's own tolerances)
NEAREST_SCAN_SHARE = 0.25  # CollisionModel._nearest: above this share of candidate pairs, one scan
MAX_ROWS = 24  # rows of the collision limit: dampers, braking rows and VERIFY_ROWS
VERIFY_ROWS = 4  # rows kept free for CollisionLimit.verify's corrective rows
VERIFY_TOL = 1e-9  # [m] a predicted distance this far under d_s is coal's noise (accepted)
BRAKING_RESERVE = 3e-5  # [m] the braking rows stop the pair this far above d_s
BRAKING_SLACK = 1e-7  # [m/s] a row relaxed to the braking command leaves it this much room
SLIP_DECAY = 0.9  # per step, of a pair's slip (how much faster d fell than its row predicted)


class CollisionWarning(UserWarning):
    """A one-line notice about the collision model (no geometry, structural pairs)."""


def _warn(text: str) -> None:
    # warn_explicit with no source line: Python prints the warning as one line
    warnings.warn_explicit(text, CollisionWarning, "mgddf", 0,
                           module="mgddf_pin.step.limits.collision")


_RV = types.Array(float64, 1, "A", readonly=True)  # any strides, read-only accepted


@njit(float64(_RV, _RV), cache=True)  # compiled at import: never inside a control step
def _dot(a, b):
    """``sum_i a_i b_i`` in index order: the same rounding wherever the arrays lie in memory
    (BLAS's ``ddot`` peels to an aligned address first, so two controllers rounded apart)."""
    s = 0.0
    for i in range(a.shape[0]):
        s += a[i] * b[i]
    return s


def _bounding_radius(geometry) -> float:
    """Radius [m] of a sphere about the geometry's origin that holds it."""
    kind = type(geometry).__name__
    if kind == "Sphere":
        return float(geometry.radius)
    if kind in ("Cylinder", "Capsule", "Cone"):
        return math.hypot(float(geometry.radius), float(geometry.halfLength)) + (
            float(geometry.radius) if kind == "Capsule" else 0.0)
    if kind == "Box":
        return float(np.linalg.norm(np.asarray(geometry.halfSide)))
    try:  # meshes, convex hulls: the AABB of the geometry in its own frame
        geometry.computeLocalAABB()
        box = geometry.aabb_local
        corners = np.abs(np.stack([np.asarray(box.min_), np.asarray(box.max_)]))
        return float(np.linalg.norm(corners.max(axis=0)))
    except Exception:  # pragma: no cover - an exotic coal geometry
        return math.inf


def _shape_table(objs, radius: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                     np.ndarray]:
    """(G, GEOM_WIDTH): per geometry its kind (:mod:`mgddf_pin.maths.distances`: sphere,
    capsule, cylinder, box, convex hull, else OTHER: coal's), parent joint, sizes [m], bounding
    radius [m], placement in its joint's frame (rotation row-major, translation [m]) and its
    rows in the hulls' packed vertices (V, 3) [m, in their frames], the second result; the
    hulls' edge graphs (coal's neighbours: offsets, then neighbour indices), the last two."""
    table = np.zeros((len(objs), GEOM_WIDTH))
    verts = [np.zeros((0, 3))]
    ptrs, idxs = [np.zeros(0, np.int64)], [np.zeros(0, np.int64)]
    count = nptr = nidx = 0
    for g, o in enumerate(objs):
        geo, kind = o.geometry, type(o.geometry).__name__
        row = table[g]
        row[G_KIND], row[G_P0] = shapes.OTHER, -1  # (-1: no edge graph)
        if kind == "Sphere":
            row[G_KIND], row[G_S] = shapes.SPHERE, float(geo.radius)
        elif kind in ("Capsule", "Cylinder"):
            row[G_KIND] = shapes.CAPSULE if kind == "Capsule" else shapes.CYLINDER
            row[G_S], row[G_S + 1] = float(geo.radius), float(geo.halfLength)
        elif kind == "Box":
            row[G_KIND] = shapes.BOX
            row[G_S:G_S + 3] = np.asarray(geo.halfSide, float)
        elif kind.startswith("Convex") and _swept(geo) == 0.0:
            v = np.array(geo.points(), float).reshape(-1, 3)
            if len(v):
                row[G_KIND] = shapes.HULL
                row[G_V0], row[G_V1] = count, count + len(v)
                verts.append(v)
                count += len(v)
                try:
                    nbrs = [list(geo.neighbors(i)) for i in range(len(v))]
                except Exception:  # pragma: no cover - a coal without neighbours: every vertex
                    nbrs = None
                if nbrs is not None:
                    ptr = np.cumsum([0] + [len(x) for x in nbrs]).astype(np.int64)
                    idx = np.array([i for x in nbrs for i in x], np.int64)
                    row[G_P0], row[G_I0], row[G_I1] = nptr, nidx, nidx + len(idx)
                    ptrs.append(ptr)
                    idxs.append(idx)
                    nptr += len(ptr)
                    nidx += len(idx)
        if kind in ("Sphere", "Capsule", "Cylinder", "Box") and _swept(geo) != 0.0:
            row[G_KIND] = shapes.OTHER  # an inflated shape: coal's
        row[G_JOINT] = o.parentJoint
        row[G_RADIUS] = radius[g]
        row[G_R:G_R + 9] = np.asarray(o.placement.rotation, float).reshape(9)
        row[G_T:G_T + 3] = np.asarray(o.placement.translation, float)
    return (table, np.ascontiguousarray(np.concatenate(verts)), np.concatenate(ptrs),
            np.concatenate(idxs))


def _swept(geometry) -> float:
    """The swept-sphere radius coal inflates the shape by [m] (0: none)."""
    try:
        return float(geometry.getSweptSphereRadius())
    except Exception:  # pragma: no cover - a coal without it
        return 0.0


class CollisionModel:
    """The collision geometries of ``robot``'s URDF on its reduced model, and the pairs.

    ignore: pairs of link (or geometry) names to leave out. Attributes: ``geom_model``,
    ``geom_data`` (Pinocchio), ``pairs`` (K, 2) geometry indices, ``names`` the K pairs as
    ``"a|b"`` strings, ``joints`` (K, 2) parent joints in the reduced model, ``radius`` (G,)
    bounding radii [m]. ``empty``: no collision geometry (or no pair).
    """

    def __init__(self, robot: DualArm, ignore: Iterable[Sequence[str]] = ()) -> None:
        self.robot = robot
        fm = robot.full_model
        try:
            geom_full = pin.buildGeomFromUrdf(fm, str(robot.urdf_path), pin.GeometryType.COLLISION,
                                              package_dirs=list(robot.package_dirs) or None)
        except (RuntimeError, ValueError, TypeError):
            try:
                geom_full = pin.buildGeomFromUrdf(fm, str(robot.urdf_path),
                                                  pin.GeometryType.COLLISION)
            except (RuntimeError, ValueError):
                geom_full = pin.GeometryModel()
        full_joint = [o.parentJoint for o in geom_full.geometryObjects]
        if robot.locked_joint_ids:
            _, (gm,) = pin.buildReducedModel(fm, [geom_full], robot.locked_joint_ids,
                                             robot.reference_configuration)
        else:
            gm = geom_full.copy()
        self.geom_model = gm
        for o in gm.geometryObjects:  # meshes: their convex hulls (GJK, conservative)
            if type(o.geometry).__name__.startswith("BVHModel"):
                try:
                    o.geometry.buildConvexHull(True, "Qt")
                    o.geometry = o.geometry.convex
                except Exception:  # pragma: no cover - a mesh coal cannot hull: kept
                    pass
        objs = list(gm.geometryObjects)
        G = len(objs)
        m = robot.model
        links = [m.frames[o.parentFrame].name if o.parentFrame < m.nframes else o.name
                 for o in objs]
        self.geometry_names = [o.name for o in objs]
        self.link_names = links
        left, right, torso = ({m.getJointId(robot.joint_names[i]) for i in idx} for idx in
                              (robot.left_idx, robot.right_idx, robot.torso_idx))
        side = []
        for o in objs:
            j = o.parentJoint
            side.append("left" if self._on(m, j, left) else "right" if self._on(m, j, right)
                        else "torso" if self._on(m, j, torso) else "body" if j == 0
                        else "other")
        ignored = set()
        for pair in ignore:
            a, b = (str(x) for x in pair)
            ignored.add(frozenset((a, b)))
        parents = list(fm.parents)

        # the body the torso is mounted on (the pelvis): its links touch the torso's by design
        mount = parents[fm.getJointId(robot.torso_names[0])] if robot.n_torso else -1

        def adjacent(i: int, k: int) -> bool:
            ja, jb = full_joint[i], full_joint[k]
            if {side[i], side[k]} == {"torso", "body"} and mount in (ja, jb):
                return True
            return ja == jb or parents[ja] == jb or parents[jb] == ja

        pairs = []
        for i in range(G):
            for k in range(i + 1, G):
                si, sk = side[i], side[k]
                # a torso link (moved by a controlled torso joint) is a moving body: against
                # the arms and against the fixed body (legs, pelvis)
                if not ({si, sk} == {"left", "right"} or (
                        {si, sk} & {"body", "torso"} and {si, sk} & {"left", "right"})
                        or {si, sk} == {"torso", "body"}):
                    continue
                if adjacent(i, k):
                    continue
                names = ((links[i], links[k]), (self.geometry_names[i], self.geometry_names[k]),
                         (links[i], self.geometry_names[k]), (self.geometry_names[i], links[k]))
                if any(frozenset(p) in ignored for p in names):
                    continue
                pairs.append((i, k))
        self.all_pairs = np.array(pairs, int).reshape(-1, 2)
        for i, k in pairs:
            gm.addCollisionPair(pin.CollisionPair(int(i), int(k)))
        self.geom_data = self.new_geometry_data()
        self.radius = np.array([_bounding_radius(o.geometry) for o in objs])
        self._reach_radius = self.radius + np.array([_swept(o.geometry) for o in objs])
        self.shapes, self.hull_vertices, self.hull_offsets, self.hull_neighbours = (
            _shape_table(objs, self.radius))
        # meshes (coal's own distance, or a hull's GJK): dear enough per pair for _nearest to
        # leave pairs out; closed forms of primitives cost less than the bounds
        self._prune = bool(np.isin(self.shapes[:, G_KIND], (shapes.HULL, shapes.OTHER)).any())
        self.empty = G == 0 or not pairs
        self.structural: list[str] = []
        self.set_active(np.ones(len(pairs), bool))

    def new_geometry_data(self) -> pin.GeometryData:
        """A fresh ``pin.GeometryData`` of the pairs, GJK's tolerance ``GJK_TOLERANCE`` (coal's
        1e-6 default would be 1e-6 m of noise; EPA keeps its 1e-6: tighter, it fails). Fresh:
        coal keeps warm starts in it, which would make a run depend on the runs before."""
        gd = pin.GeometryData(self.geom_model)
        for req in gd.distanceRequests:
            req.gjk_tolerance = GJK_TOLERANCE
        return gd

    def reach(self) -> np.ndarray:
        """``R`` (G, n) [m/rad, or 1 for a prismatic joint]: an upper bound, over all
        postures, of how far a point of geometry ``g`` moves per unit of arm joint ``i``
        (its distance from the joint: the chain's link lengths plus the geometry's origin
        offset and bounding radius), so that every point of ``g`` moves at most
        ``R[g] @ |q - q_prev|`` between two postures."""
        robot, m = self.robot, self.robot.model
        col = {m.getJointId(name): i for i, name in enumerate(robot.joint_names)}
        objs = self.geom_model.geometryObjects
        R = np.zeros((len(objs), robot.n))
        for g, o in enumerate(objs):
            length = float(np.linalg.norm(o.placement.translation)) + self.radius[g]
            j = o.parentJoint
            while j > 0:
                i = col.get(j)
                if i is not None:
                    prismatic = m.joints[j].shortname().startswith("JointModelP")
                    R[g, i] = 1.0 if prismatic else length
                length += float(np.linalg.norm(m.jointPlacements[j].translation))
                j = m.parents[j]
        return R

    @staticmethod
    def _on(m: pin.Model, j: int, arm: set[int]) -> bool:
        while j > 0:
            if j in arm:
                return True
            j = m.parents[j]
        return False

    def set_active(self, mask: np.ndarray) -> None:
        """Keep the pairs of ``all_pairs`` where ``mask`` is True (``pairs``, ``index``)."""
        self.index = np.flatnonzero(mask)  # pair indices in the geometry model
        self.pairs = self.all_pairs[self.index]
        objs = self.geom_model.geometryObjects
        self.joints = np.array([[objs[int(i)].parentJoint, objs[int(k)].parentJoint]
                                for i, k in self.pairs], int).reshape(-1, 2)
        self.names = [f"{self.link_names[i]}|{self.link_names[k]}" for i, k in self.pairs]

    # ---------------------------------------------------------------- distances
    def placements(self, data: pin.Data) -> None:
        """Geometry placements from ``data.oMi`` (forward kinematics done)."""
        pin.updateGeometryPlacements(self.robot.model, data, self.geom_model, self.geom_data)

    def distances(self, q: np.ndarray, data: pin.Data | None = None,
                  pairs: np.ndarray | None = None) -> np.ndarray:
        """Signed distances [m] of the pairs ``pairs`` (indices into ``all_pairs``; default the
        kept ones) at posture ``q`` (n,) [rad]; negative: penetration depth."""
        robot = self.robot
        data = data or robot.model.createData()
        pin.forwardKinematics(robot.model, data, robot.configuration(np.asarray(q, float)))
        self.placements(data)
        idx = self.index if pairs is None else pairs
        gm, gd, dist = self.geom_model, self.geom_data, pin.computeDistance
        return np.array([dist(gm, gd, int(p)).min_distance for p in idx])

    def start_check(self, q0: np.ndarray, warn: bool = True) -> np.ndarray:
        """Leave out the pairs that penetrate at ``q0`` (structural), with one warning line
        (when ``warn``). Returns the kept pairs' signed distances at ``q0`` [m]."""
        self.set_active(np.ones(len(self.all_pairs), bool))
        if self.empty:
            return np.zeros(0)
        self.geom_data = self.new_geometry_data()  # (no warm start from an earlier run)
        d = self.distances(q0)
        bad = d < 0
        self.structural = [self.names[i] for i in np.flatnonzero(bad)]
        gd = self.geom_data
        for k in range(len(self.all_pairs)):
            if bad[k]:
                gd.deactivateCollisionPair(k)
            else:
                gd.activateCollisionPair(k)
        if bad.any() and warn:
            _warn(f"collision: {int(bad.sum())} pair(s) already penetrate at the start posture "
                  f"and are left out as structural: {', '.join(self.structural[:6])}"
                  f"{', ...' if bad.sum() > 6 else ''} (list them in [collision] ignore to "
                  f"silence this)")
        self.set_active(~bad)
        return d[~bad]

    def closest(self, q: np.ndarray, data: pin.Data | None = None
                ) -> tuple[float, np.ndarray, np.ndarray, str]:
        """The kept pair nearest at posture ``q`` (n,) [rad]: its signed distance [m]
        (negative: penetration), the witness points on its two bodies (3,), (3,) [m, world
        frame] and its name ``"link_a|link_b"``; ``(inf, nan, nan, "")`` without pairs."""
        nan = np.full(3, np.nan)
        if self.empty or not len(self.index):
            return math.inf, nan, nan, ""
        k, res = self._nearest(q, data or self.robot.model.createData())
        if res is None:
            return math.inf, nan, nan, ""
        name = self.names[int(np.searchsorted(self.index, k))]
        return (float(res.min_distance), np.array(res.getNearestPoint1()),
                np.array(res.getNearestPoint2()), name)

    def _nearest(self, q: np.ndarray, data: pin.Data):
        """``(pair index, coal result)`` of the kept pair nearest at ``q``; ``(-1, None)`` when
        coal's EPA failed on every pair (a result of ``min_distance <= -1`` m is a failure).

        What a scan of coal on every kept pair gives (the first of the smallest distances),
        from coal on the pairs that can hold it: a pair's bounding-sphere bound ``b_p = |c_a -
        c_b| - (r_a + s_a) - (r_b + s_b)`` (centres ``c`` at the geometries' origins, radii
        ``CollisionModel.radius``, swept-sphere radii ``s``) is below its distance ``d_p``
        (triangle inequality). Coal runs on the pair of the lowest bound, then on the others
        in increasing ``b_p`` until ``b_p > best + NEAREST_SLACK``. *Claim:* a pair left out
        has ``d_p > best``, so the minimum and its pair (the lowest index among equal
        distances, as the scan's strict ``<``) are the scan's. *Proof:* it has ``d_p >= b_p >
        best + NEAREST_SLACK``, and coal's result is within its tolerances (GJK 1e-9 m, EPA
        1e-6 m) of ``d_p``, far below ``NEAREST_SLACK``. The scan itself runs, in one C++ call,
        on a model of primitives only (their closed forms cost less than the bounds) and when
        more than ``NEAREST_SCAN_SHARE`` of the pairs have ``b_p`` within that of the first
        distance: calling coal pair by pair from Python would cost more. Coal warm-starts each
        pair's GJK from its last call (``enable_cached_gjk_guess``), so a distance agrees with
        a scan's to those tolerances, not bit for bit (``test_nearest_pair_is_the_full_scans``:
        random postures of every shipped robot)."""
        robot, gm, gd = self.robot, self.geom_model, self.geom_data
        if not self._prune:
            return self._scan(int(pin.computeDistances(robot.model, data, gm, gd,
                                                       robot.configuration(q))))
        pin.forwardKinematics(robot.model, data, robot.configuration(q))
        pin.updateGeometryPlacements(robot.model, data, gm, gd)
        c = np.array([m.translation for m in gd.oMg])
        a, b = self.pairs[:, 0], self.pairs[:, 1]
        bound = (np.linalg.norm(c[a] - c[b], axis=1) - self._reach_radius[a]
                 - self._reach_radius[b])
        order = np.argsort(bound, kind="stable")
        k0 = int(self.index[order[0]])
        r0 = pin.computeDistance(gm, gd, k0)
        d0 = r0.min_distance
        if d0 > -1.0 and (np.count_nonzero(bound <= d0 + NEAREST_SLACK)
                          <= NEAREST_SCAN_SHARE * len(bound)):
            best_d, best_k, best = d0, k0, r0
            for i in order[1:].tolist():
                if bound[i] > best_d + NEAREST_SLACK:
                    break
                k = int(self.index[i])
                r = pin.computeDistance(gm, gd, k)
                d = r.min_distance
                if d > -1.0 and (d < best_d or (d == best_d and k < best_k)):
                    best_d, best_k, best = d, k, r
            return best_k, best
        return self._scan(int(pin.computeDistances(gm, gd)))  # (placements done above)

    def _scan(self, k: int):
        """:meth:`_nearest` after coal's scan of every kept pair gave ``k``."""
        gm, gd = self.geom_model, self.geom_data
        if k < len(gd.distanceResults) and gd.distanceResults[k].min_distance > -1.0:
            return k, gd.distanceResults[k]
        best = None  # coal's EPA failed on the nearest: the nearest sane pair
        for p in self.index.tolist():
            r = pin.computeDistance(gm, gd, p)
            if r.min_distance > -1.0 and (best is None or r.min_distance < best[1]):
                best = (p, r.min_distance)
        if best is None:
            return -1, None
        return best[0], pin.computeDistance(gm, gd, best[0])

    def min_distance(self, Q: np.ndarray, coarse: int = 1000,
                     window: float = 0.02, refine: int = 20) -> float:
        """Minimum signed distance [m] over the samples ``Q`` (S, n) and the kept pairs.

        At most ``coarse`` samples are checked first (evenly spaced); then every sample next to
        a coarse one whose distance is within ``window`` [m] of the coarse minimum (a hand moves
        well under ``window`` between two coarse samples at the usual speeds), around at most
        the ``refine`` lowest coarse samples (a distance that stays near its minimum for long,
        like the ball catch's shoulder against the torso, does not refine everywhere)."""
        if self.empty or not len(self.index) or not len(Q):
            return math.inf
        S, refine_max = len(Q), refine
        stride = max(1, math.ceil(S / coarse))
        data = self.robot.model.createData()

        def nearest(q: np.ndarray) -> float:  # the distance alone (no witness points, name)
            res = self._nearest(q, data)[1]
            return math.inf if res is None else res.min_distance

        at = np.arange(0, S, stride)
        d = np.array([nearest(Q[s]) for s in at])
        best = float(d.min())
        if stride > 1:
            around = at[d <= best + window]
            if around.size > refine_max:  # near everywhere: around the lowest coarse samples
                around = at[np.argsort(d, kind="stable")[:refine_max]]
            for s in around:
                for r in range(max(0, s - stride + 1), min(S, s + stride)):
                    if r != s:
                        best = min(best, nearest(Q[r]))
        return best


def checked_pairs_model(robot: DualArm, ignore: Iterable[Sequence[str]], q0: np.ndarray
                        ) -> CollisionModel | None:
    """The :class:`CollisionModel` of ``robot`` whose pairs a run's collision figures are
    measured on: ``ignore`` left out, then the pairs penetrating at the start posture ``q0``
    [rad] (structural, no warning); None when the geometry cannot be loaded or no pair is
    left. For the planner's ``min_collision_distance_m`` and the replay's nearest pair."""
    try:
        cm = CollisionModel(robot, ignore)
    except Exception:  # noqa: BLE001 - geometry that coal cannot load: no figure
        return None
    if cm.empty:
        return None
    cm.start_check(q0, warn=False)
    return cm if len(cm.index) else None


def init_damper(limit, robot: DualArm, pairs: int, security: float, influence: float,
                gain: float, dt: float, max_rows: int, verify_rows: int,
                a_max: np.ndarray | None) -> None:
    """The set-up a damper row limit (:class:`CollisionLimit`, the obstacles' limit) shares:
    its parameters checked (:func:`validate_collision_params`; ``a_max`` (n,) [rad/s^2]
    finite and > 0, else ParameterError) and kept on ``limit`` (``robot``, ``d_s``, ``d_i``
    [m], ``xi``, ``dt`` [s], ``a_max``), its row count for ``pairs`` pairs (``main_rows``:
    one damper row a pair, two with braking rows, at most ``max_rows - verify_rows``;
    ``rows`` with the ``verify_rows`` kept for verify), where its dampers settle (``_aim``
    [m] above ``d_s``) and the last command ``_qd_prev`` (zeros)."""
    validate_collision_params(security, influence, gain, dt)
    limit.robot = robot
    n = robot.n
    limit.d_s, limit.d_i, limit.xi = float(security), float(influence), float(gain)
    limit.dt = float(dt)
    if a_max is not None:
        a_max = np.broadcast_to(np.asarray(a_max, float), (n,)).copy()
        if not (np.isfinite(a_max).all() and (a_max > 0).all()):
            raise ParameterError(f"collision: acceleration limits {a_max} must be finite "
                                 f"and > 0 rad/s^2 (one per arm joint)")
    limit.a_max = a_max
    # rows in all: at most max_rows (the self-collision limit's 24 is the QP's size as before
    # verify: ProxQP's results depended on memory layout with 28 or 32 rows, not with 24)
    limit.main_rows = max(1, min(pairs * (1 if a_max is None else 2), max_rows - verify_rows))
    limit.rows = limit.main_rows + verify_rows
    # where the dampers settle above d_s [m]: with braking rows, where those stop the pair
    limit._aim = ROW_MARGIN if a_max is None else BRAKING_RESERVE
    limit._qd_prev = np.zeros(n)


class CollisionLimit:
    """Inequality rows ``C qd >= l``: the dampers, the braking rows and the verified next step
    (module doc: the rows, the guarantees and their proofs).

    model: the :class:`CollisionModel`; security, influence: ``d_s < d_i`` [m]; gain: ``xi``
    [m/s]; dt: control period [s] (checks ``xi dt <= (d_i - d_s) / 2``); max_rows: the number
    of rows in all (default ``MAX_ROWS``), ``VERIFY_ROWS`` of them kept for
    :meth:`verify`, the others at most one damper and one braking row per pair; a_max: the
    joints' acceleration limits (n,) [rad/s^2], or None (no acceleration limit: no braking
    rows).

    **Rows.** ``rows`` is fixed: ``max_rows - VERIFY_ROWS`` rows for the dampers and braking
    rows, then ``VERIFY_ROWS`` rows kept free for :meth:`verify`'s corrective rows. A pair
    that needs a row takes a free one (nearest pairs first) and keeps it while it needs it, so the
    solver's warm start sees the same constraint in the same row from step to step; a free row
    is a zero row with ``l = -1e30``. Each ProxQP iteration costs more with every row (89
    candidate rows on the embedded humanoid took 4 iterations of ~25 us where 16 rows take 2.4
    of ~12 us), hence the cap. When more rows are needed than there are, the nearest pairs get
    them and the farther ones are not constrained that step (counted in ``dropped_steps``: 0
    on ``robots/hands_cross.toml``, at most 18 pairs at once; Baxter's crossing had up to 34).

    Reads the joint Jacobians and placements of ``robot.data`` that the hands' kinematics
    computed in the same step; :meth:`verify` works on its own ``pin.Data`` and
    ``pin.GeometryData``. Records per run: ``active_steps`` (steps with at least one row),
    ``max_active`` (most pairs needing a row at once, of the pairs computed: with more due
    pairs than rows, a pair that cannot get a row is not computed, ``due_pairs``),
    ``min_distance`` [m] (over the pairs inside), ``braking_steps`` (steps with a braking row),
    ``verify_checks`` (candidate commands checked), ``verify_rejections`` (rejected ones: a
    pair would have gone below ``d_s``) and ``verify_min`` [m] (the smallest predicted
    distance of an accepted command).
    """

    name = "collision"

    def __init__(self, model: CollisionModel, security: float = DEFAULT_SECURITY,
                 influence: float = DEFAULT_INFLUENCE, gain: float = DEFAULT_GAIN,
                 dt: float = 1e-3, max_rows: int | None = None,
                 a_max: np.ndarray | None = None) -> None:
        self.model = model
        init_damper(self, model.robot, len(model.all_pairs), security, influence, gain, dt,
                    MAX_ROWS if max_rows is None else int(max_rows), VERIFY_ROWS, a_max)
        self._prepare()
        self._clear_counts()

    def _clear_counts(self) -> None:
        self.braking_steps = self._verify_checks = self._verify_rejections = 0
        for i in (S_CHECKS, S_REJECTS, S_ACTIVE, S_MAX_ACTIVE, S_DROPPED_STEPS):
            self._state[i] = 0
        self._fp[F_MIN_D] = self._fp[F_VMIN] = math.inf

    # the records the compiled kernels keep (collision_pairs: the fused step writes them too)
    @property
    def active_steps(self) -> int:
        """Steps with at least one row."""
        return int(self._state[S_ACTIVE])

    @property
    def max_active(self) -> int:
        """The most pairs needing a row at once."""
        return int(self._state[S_MAX_ACTIVE])

    @property
    def dropped_steps(self) -> int:
        """Steps that left pairs inside ``d_i`` without a row (more than the rows), or may have
        (as many as the rows, and a pair not computed whose lower bound is under ``d_i``)."""
        return int(self._state[S_DROPPED_STEPS])

    @property
    def min_distance(self) -> float:
        """The smallest distance [m] of a pair inside ``d_i`` over the run."""
        return float(self._fp[F_MIN_D])

    @property
    def verify_min(self) -> float:
        """The smallest predicted distance [m] of a candidate command :meth:`verify` (or the
        fused step's kernel) accepted after computing it (``inf``: none computed)."""
        return float(self._fp[F_VMIN])

    @property
    def _due_count(self) -> int:  # the last write's due pairs (self._due_list[:count])
        return int(self._state[S_DUE])

    @property
    def _m_in(self) -> int:  # the inside pairs: self._inside[:m_in], nearest first
        return int(self._state[S_M_IN])

    @property
    def verify_checks(self) -> int:
        """The candidate commands checked, by :meth:`verify` and by the fused step's kernel
        (:mod:`mgddf_pin.step.compiled.fused`), which accepts without a call here the
        commands no pair's motion bound lets below ``d_s``, and refuses and corrects (as
        :meth:`verify` does) its relaxed commands."""
        return self._verify_checks + int(self._state[S_CHECKS])

    @property
    def verify_rejections(self) -> int:
        """The candidate commands refused (corrective rows written), by :meth:`verify` and by
        the fused step's kernel."""
        return self._verify_rejections + int(self._state[S_REJECTS])

    def _prepare(self) -> None:
        cm, robot = self.model, self.robot
        P, n = len(cm.pairs), robot.n
        m = robot.model
        G = len(cm.geometry_names)
        # the geometries' reach: every point of g moves at most R[g] |q - q_prev| (reach);
        # a pair's distance changes by at most the sum of its two geometries' motions
        self._R = np.ascontiguousarray(cm.reach())  # (G, n)
        self._row_of = cm.index.copy()  # kept pair -> its index in the geometry model
        self._bslot: dict[int, int] = {}  # kept pair -> its braking row
        self._C: np.ndarray | None = None  # the rows written (their addresses bound once)
        # verify's own kinematics and geometry data (robot.data holds this step's kinematics)
        self._vdata = m.createData()
        self._vgd = cm.new_geometry_data()
        active = np.zeros(len(cm.all_pairs), bool)
        active[cm.index] = True
        for p in range(len(cm.all_pairs)):
            if not active[p]:
                self._vgd.deactivateCollisionPair(p)
        self._qplus = np.zeros(n)
        self._vidx = np.zeros(max(P, 1), np.int64)  # verify_scan's rows (coal's, or failed)
        self._vlowest = np.zeros(1)  # verify_scan's smallest distance of the passed [m]
        if self.a_max is not None:
            self._delta = self.a_max * self.dt  # [rad/s] the most a command changes a step
            self._vstar = np.zeros(n)           # the braking command of this step
            self._reach = np.zeros(n)           # per joint: |qd_prev| + delta [rad/s]
        self._bind(P, G, n)

    def _bind(self, P: int, G: int, n: int) -> None:
        """The compiled kernels' buffers (:mod:`mgddf_pin.step.compiled.collision_pairs`) and
        their address table; the joints' placements and Jacobians of ``robot.data`` (this
        step's kinematics) and of verify's data, read in place."""
        cm, robot = self.model, self.robot
        m = robot.model
        K = kernels
        self._qprev = np.zeros(n)
        self._slack = np.full(P, -1.0)  # lower bound of d - d_i; < 0: compute d
        self._lower = np.full(P, -math.inf)  # lower bound of d at this step's q [m]
        self._move = np.zeros(G)             # per geometry: how far it can have moved [m]
        self._extra = np.zeros(G)  # per geometry: its braking reach R_g F(|v| + delta) [m]
        self._pairs = np.ascontiguousarray(cm.pairs, np.int64).reshape(-1, 2)
        self._due_list = np.zeros(max(P, 1), np.int64)
        self._W = np.zeros((max(P, 1), W_WIDTH))   # per due pair: d, p_a, p_b, coal's normal
        self._VW = np.zeros((max(P, 1), W_WIDTH))  # verify's, at q + dt qd
        self._vdue = np.zeros(max(P, 1), np.int64)
        self._pred_d = np.full(max(P, 1), np.nan)  # per pair: its predicted d at this step's q
        self._slip = np.zeros(max(P, 1))  # per pair: how fast d fell below its row's prediction
        self._inside = np.zeros(max(P, 1), np.int64)
        self._grad = np.zeros((max(P, 1) + 1, n))  # inside pairs' gradients; the last: verify's
        self._world = np.zeros((max(G, 1), 12))
        self._vworld = np.zeros((max(G, 1), 12))
        self._stamp = np.zeros(G + 1, np.int64)
        # due_pairs' _tight_move: the stamp of each geometry's lowered motion, its last pose
        self._tstamp = np.zeros(max(G, 1), np.int64)
        self._prevw = np.zeros((max(G, 1), 12))
        self._tmove = np.zeros(max(G, 1))
        self._vstamp = np.zeros(G + 1, np.int64)
        self._step_q = np.zeros(n)
        # the rows' bookkeeping: per pair its damper row (-1: none), the pairs holding one
        # (in the order they took it), the free rows' stack, which pairs started inside d_s,
        # this step's predictions (pair, d, row), the rows verify wrote (for commit)
        rows = self.main_rows
        self._state = np.zeros(kernels.S_SIZE, np.int64)
        self._state[S_GATE] = 1  # the rows not bound yet: Python's first write
        self._coal_list = np.zeros(max(P, 1), np.int64)
        self._slot_arr = np.full(max(P, 1), -1, np.int64)
        self._slotted = np.zeros(max(P, 1), np.int64)
        self._free_arr = np.arange(rows, dtype=np.int64)[::-1].copy()
        self._state[kernels.S_FREE] = rows
        self._started = np.zeros(max(P, 1))
        self._predk = np.zeros(rows, np.int64)
        self._predd = np.zeros(rows)
        self._predr = np.zeros(rows, np.int64)
        self._vmask = np.zeros(self.rows, np.int64)
        # verify's stacks (kernels.S_NVFREE, S_NVUSED, S_NVTAKEN): its reserved rows still
        # free (the lowest on top), the rows its corrective rows took this step and the
        # damper rows among them (due_pairs clears both before the next step's rows)
        self._vfree_arr = np.zeros(self.rows, np.int64)
        self._vused_arr = np.zeros(self.rows, np.int64)
        self._vtaken_arr = np.zeros(self.rows, np.int64)
        reserved = np.arange(rows, self.rows, dtype=np.int64)[::-1]
        self._vfree_arr[:len(reserved)] = reserved
        self._state[kernels.S_NVFREE] = len(reserved)
        self._keepstamp = np.zeros(max(P, 1), np.int64)
        self._geom = np.ascontiguousarray(cm.shapes).reshape(-1, GEOM_WIDTH)
        # per joint of the model, 1 where controlled joint i moves it; the joints' columns
        support = np.zeros((m.njoints, n))
        idx_v = np.arange(n) if robot._identity else np.asarray(robot._idx_v)
        self._idx_v = np.ascontiguousarray(idx_v, np.int64)
        col_joint = {}
        for j in range(1, m.njoints):
            for c in range(m.idx_vs[j], m.idx_vs[j] + m.nvs[j]):
                col_joint[c] = j
        for j in range(m.njoints):
            sup = set(m.supports[j])
            for i, c in enumerate(self._idx_v.tolist()):
                support[j, i] = 1.0 if col_joint.get(c) in sup else 0.0
        self._support = support
        self._joints = self._joint_table(robot.data)
        self._vjoints = self._joint_table(self._vdata)
        J, vJ = robot.data.J, self._vdata.J
        for a in (J, vJ):
            if a.shape != (6, m.nv) or not a.flags.f_contiguous:
                raise RuntimeError(f"collision: pin.Data.J is {a.shape}, not a (6, nv) "
                                   f"column-major matrix")
        self._keep = [J, vJ]
        # verify's kinematics at q + dt qd, compiled (maths.joint_placements) when every joint
        # is a revolute joint it knows and q is Pinocchio's configuration; else Pinocchio's
        tree = joint_table(m) if robot._identity else None
        self._tree = np.zeros((1, 1)) if tree is None else tree
        self._vfk = np.zeros((m.njoints, 12))
        self._vmq, self._vmqd = np.zeros(n), np.zeros(n)  # verify_check's kept (q, qd)
        # per pair its last witness points in its geometries' frames (NaN: none yet), and
        # due_pairs' scratch: the upper bounds, the smallest ones, the pairs not computed
        self._wloc = np.full((max(P, 1), 6), np.nan)
        self._ub, self._skip = np.zeros(max(P, 1)), np.zeros(max(P, 1), np.int64)
        self._top = np.zeros(max(rows, 1))
        ip = np.zeros(K.I_SIZE, np.int64)
        ip[K.I_N], ip[K.I_G], ip[K.I_P], ip[K.I_NJ], ip[K.I_NV] = n, G, P, m.njoints, m.nv
        ip[K.I_ROWS], ip[K.I_MAIN] = self.rows, rows
        for i, a in ((K.I_QPREV, self._qprev), (K.I_GEOM, self._geom),
                     (K.I_WORLD, self._world), (K.I_STAMP, self._stamp),
                     (K.I_JOINT, self._joints), (K.I_VJOINT, self._vjoints),
                     (K.I_REACH, self._R), (K.I_MOVE, self._move), (K.I_PAIRS, self._pairs),
                     (K.I_SLACK, self._slack), (K.I_LOWER, self._lower),
                     (K.I_DUE, self._due_list), (K.I_W, self._W), (K.I_EXTRA, self._extra),
                     (K.I_PRED, self._pred_d), (K.I_SLIP, self._slip),
                     (K.I_INSIDE, self._inside), (K.I_GRAD, self._grad),
                     (K.I_SUPPORT, self._support), (K.I_IDXV, self._idx_v),
                     (K.I_VWORLD, self._vworld), (K.I_VSTAMP, self._vstamp),
                     (K.I_VDUE, self._vdue), (K.I_VW, self._VW), (K.I_STEP, self._step_q),
                     (K.I_STATE, self._state), (K.I_SLOT, self._slot_arr),
                     (K.I_SLOTTED, self._slotted), (K.I_FREE, self._free_arr),
                     (K.I_STARTED, self._started), (K.I_PREDK, self._predk),
                     (K.I_PREDD, self._predd), (K.I_PREDR, self._predr),
                     (K.I_VMASK, self._vmask), (K.I_KEEP, self._keepstamp),
                     (K.I_COAL, self._coal_list), (K.I_QPLUS, self._qplus),
                     (K.I_QDPREV, self._qd_prev), (K.I_TREE, self._tree),
                     (K.I_VFK, self._vfk), (K.I_VIDX, self._vidx),
                     (K.I_VLOWEST, self._vlowest), (K.I_VMQ, self._vmq),
                     (K.I_VMQD, self._vmqd), (K.I_WLOC, self._wloc), (K.I_UB, self._ub),
                     (K.I_TOP, self._top), (K.I_SKIP, self._skip),
                     (K.I_TSTAMP, self._tstamp), (K.I_PREVW, self._prevw),
                     (K.I_TMOVE, self._tmove), (K.I_VFREE, self._vfree_arr),
                     (K.I_VUSED, self._vused_arr), (K.I_VTAKEN, self._vtaken_arr)):
            if not a.flags.c_contiguous:  # pragma: no cover - every buffer is made so above
                raise RuntimeError("collision: a kernel buffer is not contiguous")
            ip[i] = a.ctypes.data
        ip[K.I_J], ip[K.I_VJ] = J.ctypes.data, vJ.ctypes.data
        ip[K.I_NTREE] = 0 if tree is None else m.njoints
        self._verts = np.ascontiguousarray(cm.hull_vertices)
        self._guess = np.zeros((max(P, 1), shapes.GUESS_WIDTH))  # per pair: GJK's warm start
        ip[K.I_GUESS] = self._guess.ctypes.data
        self._nptr = np.ascontiguousarray(cm.hull_offsets, np.int64)
        self._nidx = np.ascontiguousarray(cm.hull_neighbours, np.int64)
        ip[K.I_NPTR], ip[K.I_NNPTR] = self._nptr.ctypes.data, len(self._nptr)
        ip[K.I_NIDX], ip[K.I_NNIDX] = self._nidx.ctypes.data, len(self._nidx)
        ip[K.I_VERTS], ip[K.I_NVERT] = self._verts.ctypes.data, len(self._verts)
        fp = np.zeros(F_SIZE)
        fp[F_DI], fp[F_DS], fp[F_FRESH] = self.d_i, self.d_s, 1.0
        fp[F_MIN_D] = math.inf
        fp[F_ACCEL], fp[F_DT], fp[F_DECAY] = float(self.a_max is not None), self.dt, SLIP_DECAY
        fp[F_XI], fp[F_AIM] = self.xi, self._aim
        fp[F_VMIN], fp[F_VTOL] = math.inf, VERIFY_TOL
        self._ip, self._fp = ip, fp

    @staticmethod
    def _joint_table(data: pin.Data) -> np.ndarray:
        """The address of each joint's ``data.oMi`` (its rotation, column-major, then its
        translation: Pinocchio's SE3 layout, checked)."""
        out = np.zeros(len(data.oMi), np.int64)
        for j in range(len(data.oMi)):
            M = data.oMi[j]
            R, t = M.rotation, M.translation
            if not R.flags.f_contiguous or t.ctypes.data != R.ctypes.data + 72:
                raise RuntimeError("collision: pin.SE3 is not [rotation | translation] in "
                                   "memory (a Pinocchio this kernel does not know)")
            out[j] = R.ctypes.data
        return out

    def reset(self, q0: np.ndarray, qd0: np.ndarray) -> None:
        d0 = self.model.start_check(q0)  # the kept pairs' distances at q0
        self._prepare()
        self._qd_prev[...] = qd0
        if len(self.model.index):
            self._started[:len(d0)] = d0 < self.d_s
        self._clear_counts()

    # ------------------------------------------------------------------ the rows
    def _coal(self, gm, gd, W: np.ndarray, j: int, k: int) -> None:
        """Coal's distance, witness points and normal of kept pair ``k`` into ``W[j]``."""
        res = pin.computeDistance(gm, gd, int(self._row_of[k]))
        d = res.min_distance
        w = W[j]
        w[W_D] = d
        w[W_PA:W_PA + 3] = res.getNearestPoint1()
        w[W_PB:W_PB + 3] = res.getNearestPoint2()
        if -1e-6 <= d <= 1e-6:
            w[W_N:W_N + 3] = res.normal

    def _braking_row(self, g: np.ndarray, gap: float) -> tuple[np.ndarray, float] | None:
        """The braking row ``(c, l)`` of a pair with gradient ``g`` (n,) [m/rad] and
        ``gap = d - d_s`` [m] (module doc, *braking rows*): ``c qd >= l`` [m/s] implies that
        the pair, braking with every joint after this step, stays at ``d >= d_s`` (first order);
        None when no command of the acceleration box can break it."""
        dt, delta = self.dt, self._delta
        a_max = self.a_max
        s = np.sign(g)
        u0 = -s * self._qd_prev  # each joint's approach component of the last command
        lo, hi = u0 - delta, u0 + delta
        F_lo = stopping_distance(lo, a_max, dt)
        F_hi = stopping_distance(hi, a_max, dt)
        ag = np.abs(g)
        if _dot(ag, F_hi) <= gap:  # the fastest approach of the box still stops in time
            return None
        # the chord of F over [lo, hi] (>= F there, = F at the braking command lo); a joint
        # near rest (|u0| < delta) brakes to 0, inside: the line dt u through F(0) = 0
        slope = (F_hi - F_lo) / (hi - lo)
        near = np.abs(u0) < delta
        slope[near] = dt
        cut = F_lo - slope * lo
        cut[near] = 0.0
        # sum |g_i| (slope_i u_i + cut_i) <= gap with u_i = -s_i qd_i, divided by dt
        c = g * slope * (1.0 / dt)
        return c, (_dot(ag, cut) - gap) / dt

    def write(self, t: float, q: np.ndarray, C: np.ndarray, l: np.ndarray) -> None:
        """Rows ``C`` (rows, n) [m/rad] and lower bounds ``l`` (rows,) [m/s] at posture ``q``."""
        if C is not self._C:  # the controller's views: the same arrays every step
            self._bind_rows(C, l)
        self._state[kernels.S_PRED] = 0  # (a step that wrote its rows twice: the last ones)
        # (the last step's corrective rows: cleared by due_pairs, here or in the fused step)
        if self.a_max is not None:  # the pairs within braking reach of d_s are due too
            v = self._qd_prev
            np.abs(v, out=self._reach)
            self._reach += self._delta
            # per geometry R_g F(|v| + delta) (einsum, not BLAS: OpenBLAS's threaded gemv
            # rounded differently beside busy processes)
            np.einsum("ij,j->i", self._R, stopping_distance(self._reach, self.a_max, self.dt),
                      out=self._extra)
            vs = self._vstar  # the braking command: each joint towards rest
            np.abs(v, out=vs)
            vs -= self._delta
            np.maximum(vs, 0.0, out=vs)
            vs *= np.sign(v)
        # the broad phase and the primitive pairs' distances (compiled); coal for the rest;
        # when coal has nothing to do and there are no braking rows, the rows too
        due_pairs(q, self._ip, self._fp)
        self.finish_write()

    def finish_write(self) -> None:
        """:meth:`write` after its broad phase (``due_pairs``, here or inside the fused step:
        :mod:`mgddf_pin.step.compiled.fused`): coal's pairs, then the rows and the step's
        records (unless ``due_pairs`` wrote them: no pair for coal, no braking rows)."""
        state = self._state
        if state[kernels.S_INSIDE] >= 0:  # due_pairs wrote the rows and the records (no
            state[S_GATE] = 0  # pair for coal, no acceleration limit: no braking rows)
            return
        if state[kernels.S_COAL]:
            cm = self.model
            gm, gd = cm.geom_model, cm.geom_data
            pin.updateGeometryPlacements(self.robot.model, self.robot.data, gm, gd)
            due, W = self._due_list, self._W
            for j in self._coal_list[:state[kernels.S_COAL]].tolist():
                self._coal(gm, gd, W, j, int(due[j]))
        count = int(state[S_DUE])
        if count:
            m_in = classify(count, self._ip, self._fp)
        else:
            m_in = 0
            self._pred_d.fill(np.nan)
        self._write_rows(m_in, self._C, self._l)
        # the fused step may write the next step's rows (no corrective rows to clear then)
        state[S_GATE] = int(self.a_max is not None)

    def _bind_rows(self, C: np.ndarray, l: np.ndarray) -> None:
        """The kernels write the rows ``C`` (rows, n), ``l`` (rows,) in place."""
        if (C.shape != (self.rows, self.robot.n) or l.shape != (self.rows,)
                or not C.flags.c_contiguous or not l.flags.c_contiguous
                or C.dtype != np.float64 or l.dtype != np.float64):
            raise ValueError(f"collision: rows {C.shape} {l.shape} must be C-contiguous "
                             f"float64 arrays of shape ({self.rows}, {self.robot.n}), "
                             f"({self.rows},)")
        self._C, self._l = C, l
        self._ip[kernels.I_C], self._ip[kernels.I_L] = C.ctypes.data, l.ctypes.data

    def _write_rows(self, m_in: int, C: np.ndarray, l: np.ndarray) -> None:
        """The damper (and braking) rows of the ``m_in`` inside pairs (nearest first): the rows
        of the pairs that no longer need them freed first, then the nearest pairs' rows
        written, at most ``main_rows``. Without acceleration limits all of it is compiled
        (:func:`~mgddf_pin.step.compiled.collision_pairs.write_dampers`; ``dropped``: it
        left pairs without a row); with them, :meth:`_write_braking`. Then the step's records
        (``record_rows``). (:meth:`finish_write`'s, when ``due_pairs`` did not write them.)"""
        braking = False
        if self.a_max is None:  # (after coal)
            dropped = bool(write_dampers(m_in, self._ip, self._fp))
        else:
            W, due = self._W, self._due_list
            js = self._inside[:m_in].tolist()
            inside = [(float(W[j, W_D]), int(due[j]), i) for i, j in enumerate(js)]
            dropped, braking = self._write_braking(inside, C, l)
        record_rows(m_in, int(dropped), self._ip, self._fp)
        if m_in:
            self.braking_steps += braking

    def _write_braking(self, inside: list, C: np.ndarray, l: np.ndarray) -> tuple[bool, bool]:
        """With acceleration limits: the damper inside d_i, and a braking row where one can
        bind (module doc), nearest pairs first; returns (dropped, braking)."""
        bslot = self._bslot
        d_i, d_s, rows = self.d_i, self.d_s, self.main_rows
        grad, started = self._grad, self._started
        dropped = braking = False
        wanted = []
        # a pair whose distance fell faster than its row predicted (the distance's
        # curvature, measured) falls faster still over a braking plan of T_b seconds made
        # with a constant gradient: its braking rows keep slip T_b^2 / dt more room
        v = self._reach  # |qd_prev| + delta (write)
        t_b = float((v / self.a_max).max())
        curve, slip = t_b * t_b / self.dt, self._slip
        for d, k, i in inside:
            if len(wanted) >= rows:
                dropped = True
                break
            g = grad[i]
            if d < d_i:
                wanted.append((0, k, d, i))
            if d >= d_s or not started[k]:
                b = self._braking_row(g, d - d_s - BRAKING_RESERVE - curve * slip[k])
                if b is not None:
                    if len(wanted) < rows:
                        wanted.append((1, k, d, (*b, _dot(g, self._vstar))))
                        braking = True
                    else:
                        dropped = True
        keep = {e[1] for e in wanted if e[0] == 0}
        bkeep = {e[1] for e in wanted if e[0] == 1}
        for k in [k for k in self._slot if k not in keep]:
            release(k, self._ip)
        if bslot and bkeep != bslot.keys():  # most steps: the same pairs stay
            for k in [k for k in bslot if k not in bkeep]:
                r = bslot.pop(k)
                C[r] = 0.0
                l[r] = INACTIVE
                self._push_free(r)
        vstar = self._vstar
        for kind, k, d, x in wanted:
            if kind == 0:  # never more braking than the braking command gives
                rate = _dot(grad[x], vstar)
                write_damper(k, d, x, rate - self._room(d, rate), self._ip, self._fp)
                continue
            c, lb, rate = x
            r = bslot.get(k)
            if r is None:
                r = bslot[k] = self._pop_free()
            C[r] = c
            l[r] = min(lb, _dot(c, vstar) - self._room(d, rate))  # (a no-op when viable)
        return dropped, braking

    @property
    def pairs_with_rows(self) -> int:
        """How many pairs have a damper row (the last :meth:`write`)."""
        return int(self._state[S_SLOTTED])

    @property
    def _slot(self) -> dict[int, int]:
        """Kept pair -> its damper row (in the order the rows were taken)."""
        ks = self._slotted[:self._state[S_SLOTTED]].tolist()
        return {k: int(self._slot_arr[k]) for k in ks}

    def _pop_free(self) -> int:
        self._state[kernels.S_FREE] -= 1
        return int(self._free_arr[self._state[kernels.S_FREE]])

    def _push_free(self, r: int) -> None:
        self._free_arr[self._state[kernels.S_FREE]] = r
        self._state[kernels.S_FREE] += 1

    def _room(self, d: float, rate: float) -> float:
        """How far [m/s] a row relaxed to the braking command lets the pair (at ``d`` [m],
        whose distance changes at ``rate`` [m/s] under that command) approach beyond it:
        :data:`BRAKING_SLACK` (a solver's room around a single point), at most half of what
        the braking command leaves above ``d_s`` after the step."""
        return min(BRAKING_SLACK, max(d - self.d_s + self.dt * rate, 0.0) * (0.5 / self.dt))

    # ------------------------------------------------------------------ the check
    def verify(self, q: np.ndarray, qd: np.ndarray, C_rows: np.ndarray,
               l_rows: np.ndarray) -> bool:
        """Accept the candidate command ``qd`` (n,) [rad/s] at posture ``q`` (n,) [rad] iff
        no pair comes below ``d_s`` at ``q + dt qd`` (the exact distance there; the pairs the
        motion bound cannot exclude). Otherwise write, for each pair that would, a corrective
        row (its distance linearised at ``q + dt qd``: module doc) into free rows of
        ``C_rows``, ``l_rows`` (the views :meth:`write` got this step) and return False."""
        self._verify_checks += 1
        ip, fp = self._ip, self._fp
        failed = verify_check(q, qd, 0, ip, fp)  # (compiled: candidates, kinematics, distances)
        if not failed:  # every candidate at or above its target (or none)
            return True
        robot, cm = self.robot, self.model
        m, vdata, gm, vgd = robot.model, self._vdata, cm.geom_model, self._vgd
        config = robot.configuration(self._qplus)  # q + dt qd (verify_check's)
        if failed == NEEDS_KINEMATICS:  # a joint the compiled kinematics does not know
            pin.forwardKinematics(m, vdata, config)
            failed = verify_check(q, qd, 1, ip, fp)
        W, vdue, lower, idx = self._VW, self._vdue, self._lower, self._vidx
        if failed < 0:  # the distances the kernels left to coal (verify's oMi: q + dt qd)
            pin.updateGeometryPlacements(m, vdata, gm, vgd)
            for j in idx[:-failed].tolist():
                self._coal(gm, vgd, W, j, int(vdue[j]))
            failed = verify_scan(int(self._state[S_VCOUNT]), self.d_s, VERIFY_TOL, W, vdue,
                                 lower, idx, self._vlowest)
            self._state[S_VVERDICT] = failed  # (kept with its (q, qd): the W rows now coal's)
            if not failed:
                fp[F_VMIN] = min(fp[F_VMIN], float(self._vlowest[0]))
        if not failed:
            return True
        self._verify_rejections += 1
        jacobians = 1  # (the compiled placements at q + dt qd: their Jacobians compiled too)
        if int(self._ip[kernels.I_NTREE]) == 0:  # Pinocchio's placements: its Jacobians
            pin.computeJointJacobians(m, vdata, config)
            jacobians = 0
        accel = self.a_max is not None
        corrective_rows(qd, failed, jacobians, self._qd_prev if accel else self._qplus,  # (unread)
                        self._delta if accel else self._qplus, self._ip, self._fp)
        return False

    @property
    def _vtaken(self) -> list[int]:
        """The damper rows verify wrote over this step."""
        return self._vtaken_arr[:self._state[kernels.S_NVTAKEN]].tolist()

    def commit(self, qd: np.ndarray) -> None:
        """The step's command ``qd`` [rad/s] kept, the rows' predictions of the next
        distances, the step's record (``collision_pairs.commit_rows``)."""
        commit_rows(qd, 1 if self._bslot else 0, self._ip, self._fp)


def validate_collision_params(security: float, influence: float, gain: float,
                              dt: float) -> None:
    """Raise :class:`.ParameterError` unless ``0 <= d_s < d_i``, ``xi > 0`` and
    ``xi dt <= (d_i - d_s) / 2`` (the module doc's one-step condition)."""
    for name, v in (("security_distance", security), ("influence_distance", influence),
                    ("collision_gain", gain)):
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ParameterError(f"{name} = {v!r} must be a finite number")
    if security < 0:
        raise ParameterError(f"security_distance = {security:g} m must be >= 0")
    if not influence > security:
        raise ParameterError(f"influence_distance = {influence:g} m must be larger than "
                             f"security_distance = {security:g} m")
    if gain <= 0:
        raise ParameterError(f"collision_gain = {gain:g} m/s must be > 0")
    bound = (influence - security) / (SAFETY_FACTOR * dt)
    if gain > bound:
        raise ParameterError(
            f"collision_gain = {gain:g} m/s is too large for dt = {dt:g} s: one Euler step "
            f"could cross the security distance (need xi dt <= (d_i - d_s) / 2); lower it to "
            f"<= {bound:g} m/s or widen influence_distance - security_distance")
