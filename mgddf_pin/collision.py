"""Self-collision avoidance between the arms and the body, as inequality rows of the step QP.

**Geometry.** The URDF's ``<collision>`` elements are loaded with Pinocchio
(``pin.buildGeomFromUrdf(full_model, urdf, COLLISION)``) on the full model and reduced with the
geometry-aware ``pin.buildReducedModel(full_model, [geom], locked, q_ref)``, so a geometry on a
locked link (torso, head, a gripper finger) is fixed to the body it is locked to. Distances,
witness points and normals come from coal through ``pin.computeDistance`` (signed: negative
when two objects penetrate).

**Pairs.** Every pair of geometries on different arms, and every arm geometry against every
body geometry (a geometry that no arm joint moves: torso, head, pelvis, ...). Left out: pairs of
*adjacent* bodies (the same joint of the full model, or a joint and its parent: a link and the
link it hangs from, through fixed joints too), the pairs a task file lists
(``[collision] ignore = [["a", "b"], ...]``, link or geometry names) and the pairs that
penetrate at the start posture (structural: reported in one warning line).

**The velocity damper** (Faverjon & Tournassoud 1987; Kanoun 2011). For a pair ``(a, b)`` at
distance ``d`` [m] with witness points ``p_a``, ``p_b`` and unit normal ``n`` (from ``a`` to
``b``), ``d_dot = n^T (J_b(p_b) - J_a(p_a)) qd``, where ``J_x(p)`` [m/rad] is the translation
Jacobian of the point ``p`` fixed to body ``x`` (the joint's LOCAL_WORLD_ALIGNED Jacobian
shifted to ``p``: ``J_v + [r]_x^T J_w``, ``r = p - p_joint``). A pair closer than the influence
distance ``d_i`` gets the row::

    n^T (J_b - J_a) qd >= -xi (d - d_s) / (d_i - d_s)          d < d_i
    n^T (J_b - J_a) qd >= 0                                     a pair that started closer
                                                                than d_s, until it is out

``d_s`` the security distance [m], ``xi`` the convergence gain [m/s]: the approach speed
allowed goes from ``xi`` at ``d = d_i`` to 0 at ``d = d_s``; a pair that the linearisation let
slip a little under ``d_s`` is pushed back at ``xi (d_s - d) / (d_i - d_s)`` (tiny: 8 mm/s for
0.3 mm at the defaults). A pair closer than ``d_s`` at the start posture is only asked not to
get closer (right-hand side 0), so ``qd = 0`` always meets every row and the step stays
solvable.

**Choice of xi (discrete time).** With the Euler step ``d_(k+1) ~ d_k + dt d_dot_k`` the row gives
``d_(k+1) - d_s >= (d_k - d_s)(1 - dt xi / (d_i - d_s))``, which stays >= 0 when
``xi <= (d_i - d_s) / dt``. The linearisation is only first order (the witness points move, the
normal turns); we keep a safety factor of 2 and require ``xi dt <= (d_i - d_s) / 2``: each step
may close at most half of what is left above ``d_s``, so the first-order prediction keeps half of
the gap as room for the second-order error. The defaults ``d_s = 0.01 m``, ``d_i = 0.05 m``,
``xi = 1 m/s`` at ``dt = 1 ms`` give ``xi dt = 1 mm <= 20 mm``; the condition is checked by
:class:`CollisionLimit` (one-line :class:`~mgddf_pin.exceptions.ParameterError`).

Pairs farther than ``d_i`` write a trivially satisfied row (zero row, lower bound ``-1e30``).
A broad phase skips them without a distance call: a point of geometry ``g`` moves at most
``R_g |q_k - q_(k-1)|`` between two steps (``R_g`` (n,): its reach from each joint, an upper
bound over all postures, :meth:`CollisionModel.reach`), so ``d - d_i`` of a pair is bounded
below by its last computed value minus the motions of both geometries since; coal is called
only when that bound goes negative (every step for the pairs inside ``d_i``, every few steps
to every few hundred steps for the others). The bound uses the measured postures, so it holds
however the robot moved between steps.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterable, Sequence

import numpy as np
import pinocchio as pin

from .exceptions import ParameterError
from .robot import DualArm

INACTIVE = -1e30  # lower bound of a row that constrains nothing
DEFAULT_SECURITY = 0.01  # [m]
DEFAULT_INFLUENCE = 0.05  # [m]
DEFAULT_GAIN = 1.0  # [m/s]
SAFETY_FACTOR = 2.0  # xi dt <= (d_i - d_s) / SAFETY_FACTOR
GJK_TOLERANCE = 1e-9  # [m] coal's GJK tolerance (its default 1e-6 is a 1e-6 m noise)
MAX_ROWS = 24  # rows of the collision limit (CollisionLimit)


class CollisionWarning(UserWarning):
    """A one-line notice about the collision model (no geometry, structural pairs)."""


def _warn(text: str) -> None:
    # warn_explicit with no source line: Python prints the warning as one line
    warnings.warn_explicit(text, CollisionWarning, "mgddf", 0, module="mgddf_pin.collision")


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
        left = {m.getJointId(n) for n in robot.joint_names[:robot.n_left]}
        right = {m.getJointId(n) for n in robot.joint_names[robot.n_left:]}
        side = []
        for o in objs:
            j = o.parentJoint
            side.append("left" if self._on(m, j, left) else "right" if self._on(m, j, right)
                        else "body" if j == 0 else "other")
        ignored = set()
        for pair in ignore:
            a, b = (str(x) for x in pair)
            ignored.add(frozenset((a, b)))
        parents = list(fm.parents)

        def adjacent(i: int, k: int) -> bool:
            ja, jb = full_joint[i], full_joint[k]
            return ja == jb or parents[ja] == jb or parents[jb] == ja

        pairs = []
        for i in range(G):
            for k in range(i + 1, G):
                si, sk = side[i], side[k]
                if not ({si, sk} == {"left", "right"} or (
                        "body" in (si, sk) and {si, sk} & {"left", "right"})):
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
        self.geom_data = pin.GeometryData(gm)
        for req in self.geom_data.distanceRequests:  # coal's 1e-6 default: 1e-6 m of noise
            req.gjk_tolerance = GJK_TOLERANCE  # (EPA keeps its 1e-6: tighter, it fails)
        self.radius = np.array([_bounding_radius(o.geometry) for o in objs])
        self.empty = G == 0 or not pairs
        self.structural: list[str] = []
        self.set_active(np.ones(len(pairs), bool))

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
        """``(pair index, coal result)`` of the kept pair nearest at ``q`` (all active pairs
        in one C++ call); ``(-1, None)`` when coal's EPA failed on every pair."""
        robot, gm, gd = self.robot, self.geom_model, self.geom_data
        k = int(pin.computeDistances(robot.model, data, gm, gd, robot.configuration(q)))
        res = gd.distanceResults[k]
        if not res.min_distance > -1.0:  # coal's EPA failed on it: the nearest sane pair
            best = None
            for p in self.index.tolist():
                r = pin.computeDistance(gm, gd, p)
                if r.min_distance > -1.0 and (best is None or r.min_distance < best[1]):
                    best = (p, r.min_distance)
            if best is None:
                return -1, None
            k = best[0]
            res = pin.computeDistance(gm, gd, k)
        return k, res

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


class CollisionLimit:
    """Inequality rows ``C qd >= l``: one velocity damper per pair inside ``d_i`` (module doc).

    model: the :class:`CollisionModel`; security, influence: ``d_s < d_i`` [m]; gain: ``xi``
    [m/s]; dt: control period [s] (checks ``xi dt <= (d_i - d_s) / 2``); max_rows: the fixed
    number of rows, at most one per candidate pair (default :data:`MAX_ROWS`).

    **Rows.** ``rows`` is fixed. A pair that comes inside ``d_i`` takes a free row (nearest
    pairs first) and keeps it while it stays inside, so the solver's warm start sees the same
    constraint in the same row from step to step; a free row is a zero row with ``l = -1e30``.
    Each ProxQP iteration costs more with every row (89 candidate rows on the embedded humanoid
    took 4 iterations of ~25 us where 16 rows take 2.4 of ~12 us), hence the cap. When more
    pairs than rows are inside ``d_i``, the nearest ``rows`` pairs get them and the farther
    ones are not constrained that step (counted in ``dropped_steps``: 0 on
    ``robots/hands_cross.toml``, at most 18 pairs at once; Baxter's crossing had up to 34).

    Reads the joint Jacobians and placements of ``robot.data`` that the hands' kinematics
    computed in the same step. Records per run: ``active_steps`` (steps with at least one pair
    inside ``d_i``), ``max_active`` (most pairs at once) and ``min_distance`` [m] (over the
    pairs the broad phase passed to coal).
    """

    name = "collision"

    def __init__(self, model: CollisionModel, security: float = DEFAULT_SECURITY,
                 influence: float = DEFAULT_INFLUENCE, gain: float = DEFAULT_GAIN,
                 dt: float = 1e-3, max_rows: int | None = None) -> None:
        validate_collision_params(security, influence, gain, dt)
        self.model = model
        self.robot = model.robot
        self.d_s, self.d_i, self.xi = float(security), float(influence), float(gain)
        self.rows = min(len(model.all_pairs), MAX_ROWS if max_rows is None else int(max_rows))
        self.active_steps = self.dropped_steps = self.max_active = 0
        self.min_distance = math.inf
        self._steps_active = False
        self._prepare()

    def _prepare(self) -> None:
        cm = self.model
        pa, pb = cm.pairs[:, 0], cm.pairs[:, 1]
        # the pairs' motion bound: |d(q) - d(q_prev)| <= (R_a + R_b) |q - q_prev| (reach)
        R = self.model.reach()
        self._Rp = np.ascontiguousarray(R[pa] + R[pb])  # (P, n)
        self._slack = np.full(len(pa), -1.0)  # lower bound of d - d_i; < 0: compute d
        self._due = np.zeros(len(pa), bool)
        self._q_prev = np.zeros(self.robot.n)
        self._dq = np.zeros(self.robot.n)
        self._move = np.zeros(len(pa))
        self._fresh = True
        self._idx_v = None if self.robot._identity else self.robot._idx_v
        self._row_of = cm.index.copy()  # kept pair -> its index in the geometry model
        # per kept pair, its bodies that move: (parent joint, sign, 0 for a / 1 for b); the
        # world (joint 0) contributes nothing to a row
        self._movers = [tuple((int(j), sign, side) for j, sign, side in
                              ((a, -1.0, 0), (b, 1.0, 1)) if int(j) != 0)
                        for a, b in cm.joints]
        self._slot: dict[int, int] = {}  # kept pair -> its row
        self._free = list(range(self.rows))[::-1]
        self._w = np.zeros(6)             # [n | r x n] of one body, signed
        self._wJ = np.zeros(self.robot.model.nv)  # its product with the body's Jacobian
        self._row = np.zeros(self.robot.model.nv)  # the pair's row, all joints of the model
        self._started_inside: set[int] = set()  # kept pairs closer than d_s at the start
        data = self.robot.data
        self._jt = [data.oMi[j].translation for j in range(self.robot.model.njoints)]  # views

    def reset(self, q0: np.ndarray, qd0: np.ndarray) -> None:
        d0 = self.model.start_check(q0)  # the kept pairs' distances at q0
        self._prepare()
        if len(self.model.index):
            self._started_inside = set(np.flatnonzero(d0 < self.d_s).tolist())
        self.active_steps = self.dropped_steps = self.max_active = 0
        self.min_distance = math.inf

    def write(self, t: float, q: np.ndarray, C: np.ndarray, l: np.ndarray) -> None:
        """Rows ``C`` (rows, n) [m/rad] and lower bounds ``l`` (rows,) [m/s] at posture ``q``."""
        cm, robot = self.model, self.robot
        m, data = robot.model, robot.data
        gm, gd = cm.geom_model, cm.geom_data
        pin.updateGeometryPlacements(m, data, gm, gd)
        # broad phase: a pair's d - d_i bound, lowered by how far q moved since the last step
        slack, dq = self._slack, self._dq
        if self._fresh:
            slack[...] = -1.0
            self._fresh = False
        else:
            np.subtract(q, self._q_prev, out=dq)
            np.abs(dq, out=dq)
            self._Rp.dot(dq, out=self._move)
            slack -= self._move
        self._q_prev[...] = q
        np.less(slack, 0.0, out=self._due)
        due = self._due.nonzero()[0]
        slot, free = self._slot, self._free
        d_i = self.d_i
        inside = []
        d_min = math.inf
        if due.size:
            dist = pin.computeDistance
            row_of = self._row_of
            for k in due.tolist():
                res = dist(gm, gd, int(row_of[k]))
                d = res.min_distance
                if -1.0 < d < d_i:  # (coal reports -1.8e308 when its EPA fails: no row)
                    inside.append((d, k, res))
                    slack[k] = -1.0
                    if d < d_min:
                        d_min = d
                else:
                    slack[k] = d - d_i if d > -1.0 else -1.0
        # the nearest `rows` pairs get rows: free the rows of the others (pairs that left, or
        # farther than the nearest `rows`), then seat the new ones
        count = len(inside)
        if count > self.max_active:
            self.max_active = count
        dropped = count > self.rows
        if dropped:
            inside.sort(key=lambda e: e[0])
            del inside[self.rows:]
        keep = {e[1] for e in inside}
        if slot and keep != slot.keys():  # some pairs left (most steps: the same pairs stay)
            for k in [k for k in slot if k not in keep]:
                r = slot.pop(k)
                C[r] = 0.0
                l[r] = INACTIVE
                free.append(r)
        if not inside:
            self._steps_active = False
            return
        if d_min < self.min_distance:
            self.min_distance = d_min
        jac, lwa, jt = pin.getJointJacobian, pin.LOCAL_WORLD_ALIGNED, self._jt
        d_s, w, wJ, idx_v, movers = self.d_s, self._w, self._wJ, self._idx_v, self._movers
        scale = self.xi / (d_i - d_s)
        for d, k, res in inside:
            r = slot.get(k)
            if r is None:
                r = slot[k] = free.pop()
            # witness points; the normal (from body a to b) is (p_b - p_a) / d away from contact
            points = (res.getNearestPoint1().tolist(), res.getNearestPoint2().tolist())
            (ax, ay, az), (bx, by, bz) = points
            if d > 1e-6 or d < -1e-6:
                n0, n1, n2 = (bx - ax) / d, (by - ay) / d, (bz - az) / d
            else:
                n0, n1, n2 = res.normal.tolist()
            # row = n^T (J_b(p_b) - J_a(p_a)), each J(p) = J_v + [r]_x^T J_w at the joint's
            # Jacobian: n^T J(p) = [n | r x n]^T [J_v; J_w], one (6,) @ (6, nv) product per
            # body that moves
            row = C[r] if idx_v is None else self._row
            first = True
            for j, sign, side in movers[k]:
                p0, p1, p2 = points[side]
                o0, o1, o2 = jt[j].tolist()
                r0, r1, r2 = p0 - o0, p1 - o1, p2 - o2
                w[:] = (sign * n0, sign * n1, sign * n2, sign * (r1 * n2 - r2 * n1),
                        sign * (r2 * n0 - r0 * n2), sign * (r0 * n1 - r1 * n0))
                if first:
                    w.dot(jac(m, data, j, lwa), out=row)
                    first = False
                else:
                    w.dot(jac(m, data, j, lwa), out=wJ)
                    row += wJ
            if first:  # both bodies fixed (kept pairs move, but do not rely on it)
                row[...] = 0.0
            if idx_v is not None:
                C[r] = row[idx_v]
            if d < d_s and k in self._started_inside:
                l[r] = 0.0
            else:
                l[r] = -scale * (d - d_s)
                if d >= d_s and self._started_inside:
                    self._started_inside.discard(k)
        self._steps_active = True
        self.dropped_steps += dropped

    def commit(self, qd: np.ndarray) -> None:
        self.active_steps += self._steps_active


def validate_collision_params(security: float, influence: float, gain: float,
                              dt: float) -> None:
    """Raise :class:`ParameterError` unless ``0 <= d_s < d_i``, ``xi > 0`` and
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
