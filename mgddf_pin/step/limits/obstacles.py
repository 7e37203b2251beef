"""The robot in a scene: obstacles, fixed or moving, kept at a distance by rows of the step QP.

**Obstacles** (:class:`Obstacle`). A box, sphere, capsule, cylinder or mesh (STL/OBJ/DAE, loaded
by coal, replaced by its convex hull) with a pose in the robot's root frame (the world frame of
the robot's model) and a motion: none (fixed), a constant velocity ``v`` [m/s] (``p(t) = p0 + t
v``), or waypoints ``times`` [s], ``positions`` [m] (piecewise linear, held before the first
and after the last; the velocity is the segment's slope). A control loop that gets them from
perception moves them each step with ``ctrl.obstacles[i].set_pose(T, velocity)``: the pose is
then held, and its velocity used, until the next call (the motion is dropped).

**Pairs.** Every robot collision geometry that an arm joint moves (its reach row is not zero:
:meth:`~mgddf_pin.step.limits.collision.CollisionModel.reach`) against every obstacle. The
geometries are those of :class:`~mgddf_pin.step.limits.collision.CollisionModel` (the URDF's
``<collision>`` on the reduced model, meshes as convex hulls); distances, witness points and
normals come from coal (``pin.computeDistance``), signed.

**The damper row** (the self-collision damper of :mod:`mgddf_pin.step.limits.collision` with the
obstacle's own velocity). For a pair (robot body ``a``, obstacle ``o``) at distance ``d`` [m]
with witness points ``p_a``, ``p_o`` and the unit normal ``n = (p_a - p_o) / d`` (from the
obstacle to the robot), ``d_dot = n^T (J_a(p_a) qd - v_o)`` (``v_o`` the obstacle's velocity
[m/s]; it translates). A pair closer than ``d_i`` gets the hard row::

    n^T (J_a qd - v_o) >= -xi (d - d_s - m) / (d_i - d_s)      d < d_i
    n^T (J_a qd - v_o) >= 0                                    a pair that started inside d_s

written as ``g qd >= l`` with ``g = n^T J_a`` [m/rad] and ``l = n^T v_o - xi (...)`` [m/s]: an
obstacle coming closer raises ``l``, so the arm gives way before it arrives. The choice of
``xi`` is the self-collision one (``xi dt <= (d_i - d_s) / 2``, the same parameters
``security_distance``, ``influence_distance``, ``collision_gain``).

**Braking rows** (acceleration limits): the self-collision braking row
(``CollisionLimit._braking_row``, reused, as its ``_room``) with the room shortened by the
distance the obstacle closes over the braking time ``T_b``: ``gap = d - d_s - r - T_b
max(n^T v_o, 0)``.
For a fixed obstacle that is the self-collision row and its first-order proof; a moving one
has no such proof (an obstacle faster than the arms can retreat cannot be escaped), and what
the rows cannot keep is caught by :meth:`ObstacleLimit.verify` and counted as a conflict.
An obstacle coming closer (``n^T v_o > 0``) needs the arm to *retreat*, which takes time under
acceleration limits: the pair's distance can change its rate by at most ``a_d = sum_i |g_i|
a_i`` [m/s^2], so the arm needs ``(n^T v_o)^2 / (2 a_d)`` [m] of the gap to reach the
obstacle's speed; its damper row is written with ``d - (n^T v_o)^2 / (2 a_d)`` in place of
``d`` (the obstacle is met earlier), its pairs are computed ``ANTICIPATION`` (0.25 s) of the
obstacle's speed beyond ``d_i``, and its lower bound is capped at half of what the
acceleration box can push the pair apart (``g qd_(k-1) + |g| delta / 2``) instead of the
braking command's rate (braking does not retreat). Measured on
``robots/moving_obstacle.toml`` with DAQP: ``--accel-max 20`` keeps 12.8 mm, ``--accel-max
5`` 16.2 mm, no conflict (without this: 293 conflict steps, -26 mm).

**The guarantee** (:meth:`ObstacleLimit.verify`), as for the self-collision pairs. Write
``O(t)`` for the obstacles' poses at time ``t`` (their motions, or the pose and velocity of the
last ``set_pose``: ``p + (t' - t) v``, the rotation held). ``verify`` computes with coal the
distance at ``(q + dt qd, O(t + dt))`` of every pair whose lower bound ``b - R_a |dt qd| -
M_o < d_s`` (``b``: the pair's distance computed this step, or its broad-phase bound; ``R_a``
the robot geometry's reach; ``M_o = |p_o(t + dt) - p_o(t)| + r_o ||R_o(t + dt) - R_o(t)||_F``,
how far a point of the obstacle moves over the step) and accepts iff each is ``>= min(d_s, b)
- 1e-9 m``. *Claim:* in a run without an ``"obstacles"`` conflict (``info.limit_conflicts``),
a pair with ``d_0 >= d_s`` has ``d_k >= d_s - 1e-9 m`` at every step, where the obstacles
moved as predicted (a motion of the task file exactly; ``set_pose`` to first order), and a
pair that started closer than ``d_s`` never gets closer. *Proof:* induction on ``k``; a point
of ``a`` moves at most ``R_a |dt qd|``, a point of ``o`` at most ``M_o`` (``|R' u - R u| <=
||R' - R||_2 |u| <= ||R' - R||_F r_o``), so a pair not checked has ``d_(k+1) >= b - R_a |dt
qd| - M_o >= d_s``; the others were checked at exactly ``(q_(k+1), O(t_(k+1)))``. When no
command of the step passes (the obstacle is faster than the arm can retreat), the controller's
safe stop names the conflict (``"obstacles"``), and the run counts it.

**Corrective rows.** For a pair that ``verify`` finds at ``d1 < target`` after a candidate
``qd``: the row ``g+ qd' >= g+ qd + (target + m - d1) / dt`` (``g+`` the gradient at ``(q + dt
qd, O(t + dt))``: the distance linearised there), capped with acceleration limits at half of
what the acceleration box can push the pair apart, as the self-collision corrective rows.

**Broad phase** (:mod:`mgddf_pin.step.compiled.obstacle_bounds`, proved there). Each step, one
compiled call bounds every pair's distance from below by bounding spheres (the robot geometry's
ball about its origin against the obstacle's exact shape for spheres, boxes and capsules, its
ball otherwise). Only the pairs whose bound is below ``d_i`` (plus the braking reach under
acceleration limits) are passed to coal; the bound is conservative, so a pair it skips needs
no row. Most pairs of a scene of far obstacles cost one bound each.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pinocchio as pin

from ...exceptions import ParameterError
from ...maths.viability import stopping_distance
from ..compiled import obstacle_bounds as kernels
from ..compiled.obstacle_bounds import (
    OS_CHECKS,
    OS_GATE,
    OS_IDLE,
    linear_motion,
    robot_bounds,
    sphere_bounds,
)
from .collision import (
    BRAKING_RESERVE,
    DEFAULT_GAIN,
    DEFAULT_INFLUENCE,
    DEFAULT_SECURITY,
    GJK_TOLERANCE,
    INACTIVE,
    ROW_MARGIN,
    VERIFY_TOL,
    CollisionLimit,
    CollisionModel,
    _bounding_radius,
    _dot,
    init_damper,
)

SHAPES = ("box", "sphere", "capsule", "cylinder", "mesh")
SIZES = {"box": "[x, y, z] full extents", "sphere": "[radius]",
         "capsule": "[radius, length]", "cylinder": "[radius, length]",
         "mesh": "[scale] or [sx, sy, sz] (optional, default 1)"}
MAX_ROWS = 16  # rows of the obstacle limit: dampers, braking rows and VERIFY_ROWS
VERIFY_ROWS = 4  # rows kept free for ObstacleLimit.verify's corrective rows
ANTICIPATION = 0.25  # [s] with acceleration limits a moving obstacle's pairs are computed
#                      this long before it can reach d_i at its speed
_KIND = {"sphere": 0, "box": 1, "capsule": 2}  # the broad phase's exact kinds (else 3: ball)


def _vec3(value, field: str, name: str) -> np.ndarray:
    a = np.asarray(value, float) if value is not None else None
    if a is None or a.shape != (3,) or not np.isfinite(a).all():
        raise ParameterError(f"obstacle {name!r}: {field} = {value!r} must be three finite "
                             f"numbers [x, y, z]")
    return a


def _rotation(rpy: np.ndarray) -> np.ndarray:
    """``R = Rz(yaw) Ry(pitch) Rx(roll)`` of roll, pitch, yaw [rad] (URDF's convention)."""
    return pin.rpy.rpyToMatrix(float(rpy[0]), float(rpy[1]), float(rpy[2]))


class Obstacle:
    """One obstacle of the scene (module doc): ``shape`` one of ``SHAPES``, ``size`` [m]
    (box: full extents ``[x, y, z]``; sphere: ``[radius]``; capsule, cylinder: ``[radius,
    length]``; mesh: an optional scale), ``position`` [m] and ``rpy`` [rad] in the robot's root
    frame; a motion: ``velocity`` [m/s], or ``times`` [s] (strictly increasing, >= 0) with
    ``positions`` [m] (one per time); ``file``: the mesh file (STL, OBJ, DAE).

    Bad values raise :class:`~mgddf_pin.exceptions.ParameterError` naming the field and the fix.
    """

    pose_sets = 0  # set_pose calls so far, of any obstacle (ObstacleScene.move checks it)

    def __init__(self, name: str, shape: str, size: Sequence[float] = (),
                 position: Sequence[float] = (0.0, 0.0, 0.0),
                 rpy: Sequence[float] = (0.0, 0.0, 0.0),
                 velocity: Sequence[float] | None = None,
                 times: Sequence[float] | None = None,
                 positions: Sequence[Sequence[float]] | None = None,
                 file: str | Path | None = None) -> None:
        if not isinstance(name, str) or not name:
            raise ParameterError(f"obstacle name = {name!r} must be a non-empty string")
        self.name = name
        if shape not in SHAPES:
            raise ParameterError(f"obstacle {name!r}: shape = {shape!r} is unknown; choose one "
                                 f"of: {', '.join(SHAPES)}")
        self.shape = shape
        self.file = None if file is None else Path(file)
        self.size = self._size(shape, size)
        self.geometry = self._geometry()
        self.radius = float(_bounding_radius(self.geometry))  # [m] about its origin
        self.position0 = _vec3(position, "position", name)
        self.rpy = _vec3(rpy, "rpy", name)
        self.rotation = _rotation(self.rpy)
        if velocity is not None and (times is not None or positions is not None):
            raise ParameterError(f"obstacle {name!r}: give `velocity` or `times` with "
                                 f"`positions`, not both")
        self.velocity0 = None if velocity is None else _vec3(velocity, "velocity", name)
        self.times = self.positions = None
        if times is not None or positions is not None:
            self._waypoints(times, positions)
        self.position = self.position0.copy()  # the pose now [m], its velocity [m/s]
        self.velocity = np.zeros(3) if self.velocity0 is None else self.velocity0.copy()
        self.external = False  # set_pose was called: the pose is held, the motion dropped
        self.at(0.0)

    # ---------------------------------------------------------------- checks
    def _size(self, shape: str, size) -> np.ndarray:
        name = self.name
        try:
            s = np.asarray(size if size is not None else (), float).ravel()
        except (TypeError, ValueError):
            s = np.array([np.nan])
        want = {"box": 3, "sphere": 1, "capsule": 2, "cylinder": 2}.get(shape)
        if shape == "mesh":
            if s.size == 0:
                s = np.ones(3)
            elif s.size == 1:
                s = np.full(3, s[0])
            ok = s.size == 3
        else:
            ok = s.size == want
        if not ok or not np.isfinite(s).all() or not (s > 0).all():
            raise ParameterError(f"obstacle {name!r}: size = {size!r} does not fit a {shape}; "
                                 f"give {SIZES[shape]}, each a finite number > 0 [m]")
        if shape == "mesh" and self.file is None:
            raise ParameterError(f"obstacle {name!r}: a mesh needs `file` (an STL, OBJ or DAE "
                                 f"path, relative to the task file)")
        return s

    def _geometry(self):
        import coal

        s = self.size
        if self.shape == "box":
            return coal.Box(*s)
        if self.shape == "sphere":
            return coal.Sphere(s[0])
        if self.shape == "capsule":
            return coal.Capsule(s[0], s[1])
        if self.shape == "cylinder":
            return coal.Cylinder(s[0], s[1])
        if not self.file.is_file():
            raise ParameterError(f"obstacle {self.name!r}: mesh file {str(self.file)!r} does "
                                 f"not exist; check `file` (relative to the task file)")
        try:
            mesh = coal.MeshLoader().load(str(self.file), np.asarray(s, float))
            mesh.buildConvexHull(True, "Qt")
            return mesh.convex
        except Exception as exc:  # noqa: BLE001 - coal's loader errors are RuntimeErrors
            raise ParameterError(f"obstacle {self.name!r}: coal cannot load the mesh "
                                 f"{str(self.file)!r} ({exc}); give an STL, OBJ or DAE file"
                                 ) from None

    def _waypoints(self, times, positions) -> None:
        name = self.name
        if times is None or positions is None:
            raise ParameterError(f"obstacle {name!r}: waypoints need both `times` [s] and "
                                 f"`positions` [m], one position per time")
        try:
            T = np.asarray(times, float).ravel()
            P = np.asarray(positions, float)
        except (TypeError, ValueError):
            T, P = np.array([np.nan]), np.zeros((0, 3))
        if T.size < 1 or not np.isfinite(T).all() or T[0] < 0 or (np.diff(T) <= 0).any():
            raise ParameterError(f"obstacle {name!r}: times = {times!r} must be finite, >= 0 "
                                 f"and strictly increasing [s]")
        if P.shape != (T.size, 3) or not np.isfinite(P).all():
            raise ParameterError(f"obstacle {name!r}: positions must be {T.size} finite "
                                 f"[x, y, z] [m], one per time (got {positions!r})")
        self.times, self.positions = T, P

    # ---------------------------------------------------------------- the motion
    @property
    def moving(self) -> bool:
        """True when the obstacle has a motion or was moved with :meth:`set_pose`."""
        return self.external or self.velocity0 is not None or self.times is not None

    def motion(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """The position [m] and velocity [m/s] of the obstacle's own motion at time ``t`` [s]
        (from the last :meth:`set_pose` after one: ``p + (t - t_set) v``)."""
        if self.external:
            if self._t_set is None:
                self._t_set = t
            return self._p_set + (t - self._t_set) * self._v_set, self._v_set.copy()
        if self.velocity0 is not None:
            return self.position0 + t * self.velocity0, self.velocity0.copy()
        if self.times is None:
            return self.position0.copy(), np.zeros(3)
        T, P = self.times, self.positions
        if t <= T[0]:
            return P[0].copy(), np.zeros(3)
        if t >= T[-1]:
            return P[-1].copy(), np.zeros(3)
        k = int(np.searchsorted(T, t, side="right")) - 1
        v = (P[k + 1] - P[k]) / (T[k + 1] - T[k])
        return P[k] + (t - T[k]) * v, v

    def max_speed(self) -> float:
        """The obstacle's largest speed [m/s] over its motion (after set_pose: its
        velocity's)."""
        if self.external:
            return float(np.linalg.norm(self._v_set))
        if self.velocity0 is not None:
            return float(np.linalg.norm(self.velocity0))
        if self.times is None or self.times.size < 2:
            return 0.0
        steps = np.linalg.norm(np.diff(self.positions, axis=0), axis=1)
        return float((steps / np.diff(self.times)).max())

    def at(self, t: float) -> None:
        """Move the obstacle to its pose at time ``t`` [s] (``position``, ``velocity``)."""
        self._t = t
        if self.velocity0 is not None and not self.external:  # (the common moving case)
            np.multiply(self.velocity0, t, out=self.position)
            self.position += self.position0
            return
        p, v = self.motion(t)
        self.position[...] = p
        self.velocity[...] = v

    def set_pose(self, T, velocity: Sequence[float] | None = None, t: float | None = None
                 ) -> None:
        """Move the obstacle (perception): ``T`` a ``pin.SE3`` or a (4, 4) homogeneous matrix
        in the robot's root frame [m], ``velocity`` (3,) [m/s] (default 0), ``t`` [s] the time
        the pose holds (default: the next step's). From then on the obstacle moves at
        ``velocity`` (``p + (t' - t) v``, the rotation held) until the next call: the rows use
        ``velocity``, ``verify`` predicts ``p + dt v``."""
        if isinstance(T, pin.SE3):
            R, p = np.array(T.rotation), np.array(T.translation)
        else:
            M = np.asarray(T, float)
            if M.shape != (4, 4) or not np.isfinite(M).all():
                raise ParameterError(f"obstacle {self.name!r}: set_pose takes a pin.SE3 or a "
                                     f"finite (4, 4) homogeneous matrix")
            R, p = M[:3, :3].copy(), M[:3, 3].copy()
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise ParameterError(f"obstacle {self.name!r}: set_pose's rotation is not a "
                                 f"rotation matrix (R^T R = I, det R = 1)")
        v = np.zeros(3) if velocity is None else _vec3(velocity, "velocity", self.name)
        Obstacle.pose_sets += 1  # (the scenes re-sort their obstacles: ObstacleScene.move)
        self.external = True
        self._p_set, self._v_set = p, v
        self._t_set = None if t is None else float(t)  # None: the next step's time
        self.rotation[...] = R  # (in place: a scene's obstacle is a view of its arrays)
        self.position[...] = p
        self.velocity[...] = v

    def pose(self) -> pin.SE3:
        """The pose now (root frame)."""
        return pin.SE3(self.rotation, self.position.copy())

    def describe(self) -> dict:
        """The obstacle as plain data (the record's ``meta['obstacles']``: replay, export)."""
        d = {"name": self.name, "shape": self.shape, "size": self.size.tolist(),
             "position": self.position0.tolist(), "rpy": self.rpy.tolist()}
        if self.velocity0 is not None:
            d["velocity"] = self.velocity0.tolist()
        if self.times is not None:
            d["times"], d["positions"] = self.times.tolist(), self.positions.tolist()
        if self.file is not None:
            d["file"] = str(self.file)
        return d

    def copy(self) -> Obstacle:
        """An independent copy (its own pose; the coal geometry shared, it is not changed)."""
        new = copy.copy(self)
        new.position, new.velocity = self.position.copy(), self.velocity.copy()
        new.rotation = self.rotation.copy()
        return new

    def __deepcopy__(self, memo: dict) -> Obstacle:
        return self.copy()

    def __repr__(self) -> str:
        return (f"Obstacle({self.name!r}, {self.shape!r}, size={self.size.tolist()}, "
                f"position={self.position.tolist()})")


def poses_at(description: Sequence[dict], t: np.ndarray) -> np.ndarray:
    """The positions (S, O, 3) [m] at the times ``t`` (S,) [s] of obstacles given as
    :meth:`Obstacle.describe` dicts (the replay and the export draw them)."""
    t = np.asarray(t, float)
    out = np.empty((t.size, len(description), 3))
    for o, d in enumerate(description):
        p0 = np.asarray(d["position"], float)
        if "velocity" in d:
            out[:, o] = p0 + t[:, None] * np.asarray(d["velocity"], float)
        elif "times" in d:
            T, P = np.asarray(d["times"], float), np.asarray(d["positions"], float)
            for i in range(3):
                out[:, o, i] = np.interp(t, T, P[:, i])
        else:
            out[:, o] = p0
    return out


class ObstacleScene:
    """The robot's moving collision geometries against ``obstacles``: the pairs, the coal
    model, the broad phase (module doc). ``robot_geometry``: a
    :class:`~mgddf_pin.step.limits.collision.CollisionModel` of the robot (default: built).

    Attributes: ``obstacles`` (the controller's own), ``geom_model``, ``geom_data``, ``pairs``
    (P, 2) (robot geometry, obstacle), ``names`` ``"link|obstacle"``, ``reach`` (P, n)
    [m/rad], ``empty`` (no pair)."""

    def __init__(self, robot, obstacles: Sequence[Obstacle],
                 robot_geometry: CollisionModel | None = None) -> None:
        self.robot = robot
        names = [o.name for o in obstacles]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ParameterError(f"obstacle name {dup[0]!r} is used twice; give every obstacle "
                                 f"its own name")
        self.obstacles = [o.copy() for o in obstacles]
        cm = robot_geometry if robot_geometry is not None else CollisionModel(robot)
        R = cm.reach()
        robot_objs = list(cm.geom_model.geometryObjects)
        movable = [g for g in range(len(robot_objs)) if R[g].any()]
        gm = pin.GeometryModel()
        for g in movable:
            gm.addGeometryObject(pin.GeometryObject(robot_objs[g]))
        self.robot_geoms = len(movable)
        for o in self.obstacles:
            gm.addGeometryObject(pin.GeometryObject(f"obstacle:{o.name}", 0, 0,
                                                    pin.SE3.Identity(), o.geometry))
        G, O = len(movable), len(self.obstacles)
        self.pairs = np.array([(g, o) for g in range(G) for o in range(O)], int).reshape(-1, 2)
        for g, o in self.pairs:
            gm.addCollisionPair(pin.CollisionPair(int(g), int(G + o)))
        self.geom_model = gm
        self._views = {}
        self.geom_data = self._data()
        links = [cm.link_names[g] for g in movable]
        self.link_names = links
        self.names = [f"{links[g]}|{self.obstacles[o].name}" for g, o in self.pairs]
        self.g_reach = np.ascontiguousarray(R[movable])  # (G, n)
        self.reach_max = float(self.g_reach.sum(axis=1).max()) if movable else 0.0
        self.g_radius = np.array([cm.radius[g] for g in movable], float)
        self.joints = np.array([robot_objs[g].parentJoint for g in movable], int)
        self.empty = not len(self.pairs)
        # the broad phase's obstacle arrays (module doc of compiled.obstacle_bounds)
        self.kinds = np.array([_KIND.get(o.shape, 3) for o in self.obstacles], np.int64)
        self.sizes = np.zeros((O, 3))
        for i, o in enumerate(self.obstacles):
            if o.shape == "box":
                self.sizes[i] = o.size / 2
            elif o.shape == "sphere":
                self.sizes[i, 0] = o.size[0]
            elif o.shape == "capsule":
                self.sizes[i, :2] = o.size[0], o.size[1] / 2
            else:
                self.sizes[i, 0] = o.radius
        self.o_radius = np.array([o.radius for o in self.obstacles], float)
        self.positions = np.array([o.position for o in self.obstacles], float).reshape(O, 3)
        self.rotations = np.array([o.rotation for o in self.obstacles], float).reshape(O, 3, 3)
        for i, o in enumerate(self.obstacles):  # their poses: views of the scene's arrays
            o.position, o.rotation = self.positions[i], self.rotations[i]
        self._sort()
        for i, o in enumerate(self.obstacles):  # a fixed obstacle's pose: its placement
            gm.geometryObjects[G + i].placement = pin.SE3(o.rotation, o.position.copy())
        self.centers = np.zeros((G, 3))
        self.bounds = np.zeros((G, O))

    _views: dict

    def _data(self) -> pin.GeometryData:
        gd = pin.GeometryData(self.geom_model)
        for req in gd.distanceRequests:
            req.gjk_tolerance = GJK_TOLERANCE
        return gd

    def _sort(self) -> None:
        """Which obstacles move, and how: ``_linear`` (indices, start positions, velocities:
        a task file's constant velocity, moved at once by numpy), ``_other`` (waypoints, or
        moved by set_pose: one by one); ``_movers`` all of them; ``speeds`` (O,) [m/s]."""
        obs = self.obstacles
        lin = [i for i, o in enumerate(obs) if o.velocity0 is not None and not o.external]
        self._linear = (np.array(lin, int), np.array([obs[i].position0 for i in lin],
                                                     float).reshape(-1, 3),
                        np.array([obs[i].velocity0 for i in lin], float).reshape(-1, 3))
        self._other = [i for i, o in enumerate(obs) if o.moving and i not in set(lin)]
        self._movers = sorted(set(lin) | set(self._other))
        self._sorted_at = Obstacle.pose_sets
        self.speeds = np.array([math.sqrt(_dot(o.velocity, o.velocity)) for o in obs], float)
        self.v_max = max([0.0] + [o.max_speed() for o in obs])  # [m/s] of any obstacle

    def move(self, t: float) -> None:
        """Every moving obstacle to its pose at ``t`` [s] (their motions, or ``p + (t -
        t_set) v`` after set_pose); a fixed one's pose is its model placement."""
        if self._sorted_at != Obstacle.pose_sets:  # a set_pose somewhere: sort again
            self._sort()
        idx, P0, V = self._linear
        if idx.size:  # (the obstacles' positions are views of the scene's: moved with it)
            linear_motion(t, idx, P0, V, self.positions)
        obs = self.obstacles
        for i in self._other:
            o = obs[i]
            o.at(t)  # (into its position and rotation: views of the scene's)
            self.speeds[i] = math.sqrt(_dot(o.velocity, o.velocity))

    def predict(self, dt: float, out: np.ndarray) -> None:
        """The obstacles' positions (O, 3) [m] ``dt`` [s] after the last :meth:`move` into
        ``out``: exact for their motions, ``p + dt v`` after set_pose."""
        out[...] = self.positions
        idx, _P0, V = self._linear
        if idx.size:
            out[idx] += dt * V
        for i in self._other:
            o = self.obstacles[i]
            out[i] = o.motion(o._t + dt)[0]

    def place(self, data: pin.Data, gd: pin.GeometryData | None = None,
              positions: np.ndarray | None = None) -> None:
        """The geometry placements: the robot's from ``data.oMi`` (kinematics done), the
        obstacles' from ``positions`` (O, 3) [m] (default: now) and their rotations; the robot
        geometries' origins into ``centers``."""
        gd = gd or self.geom_data
        pin.updateGeometryPlacements(self.robot.model, data, self.geom_model, gd)
        views = self._place_views(gd)
        self.centers[...] = views[1]
        self.place_obstacles(gd, positions)

    def _place_views(self, gd: pin.GeometryData) -> tuple:
        views = self._views.get(id(gd))
        if views is None or views[0] is not gd:  # views of gd's placements, made once
            G, oMg = self.robot_geoms, gd.oMg
            views = self._views[id(gd)] = (
                gd, [oMg[g].translation for g in range(G)],
                [(oMg[G + i].translation, oMg[G + i].rotation)
                 for i in range(len(self.obstacles))])
        return views

    def place_obstacles(self, gd: pin.GeometryData | None = None,
                        positions: np.ndarray | None = None) -> None:
        """The moving obstacles' placements in ``gd`` (after ``updateGeometryPlacements``,
        which sets the fixed ones from the model) at ``positions`` (default: now)."""
        gd = gd or self.geom_data
        obstacles = self._place_views(gd)[2]
        P = self.positions if positions is None else positions
        R = self.rotations
        for i in self._movers:  # the fixed ones: their placements in the model
            tv, rv = obstacles[i]
            tv[...] = P[i]
            rv[...] = R[i]

    def broad_phase(self, positions: np.ndarray | None = None) -> np.ndarray:
        """Lower bounds (G, O) [m] of every pair's distance (after :meth:`place`)."""
        sphere_bounds(self.centers, self.g_radius, self.kinds,
                      self.positions if positions is None else positions, self.rotations,
                      self.sizes, self.bounds)
        return self.bounds

    def min_distance(self, q: np.ndarray, t: float, data: pin.Data | None = None
                     ) -> tuple[float, str]:
        """The nearest pair at posture ``q`` [rad] and time ``t`` [s]: its signed distance [m]
        and name; coal is called only on pairs whose bound is below the best so far."""
        if self.empty:
            return math.inf, ""
        robot = self.robot
        data = data or robot.model.createData()
        pin.forwardKinematics(robot.model, data, robot.configuration(np.asarray(q, float)))
        self.move(t)
        self.place(data)
        b = self.broad_phase().ravel()
        best, name = math.inf, ""
        for k in np.argsort(b, kind="stable").tolist():
            if b[k] >= best:
                break
            d = pin.computeDistance(self.geom_model, self.geom_data, k).min_distance
            if -1.0 < d < best:
                best, name = d, self.names[k]
        return best, name


class ObstacleLimit:
    """Inequality rows ``C qd >= l`` keeping the robot off the obstacles (module doc: the rows,
    the guarantee and its proof), beside the self-collision rows in the same QP.

    scene: the :class:`ObstacleScene`; security, influence, gain, dt, a_max: as
    :class:`~mgddf_pin.step.limits.collision.CollisionLimit`; max_rows: rows in all (default
    ``MAX_ROWS`` (16), ``VERIFY_ROWS`` (4) of them kept for :meth:`verify`).

    Records per run: ``active_steps`` (steps with a row), ``max_active`` (most pairs needing a
    row at once), ``min_distance`` [m] (over the pairs computed), ``braking_steps``,
    ``verify_checks``, ``verify_rejections``, ``verify_min`` [m], ``pairs_computed`` (coal
    calls of the rows' phase, the broad phase's share).
    """

    name = "obstacles"
    _braking_row = CollisionLimit._braking_row  # the self-collision braking row (reused)
    _room = CollisionLimit._room

    def __init__(self, scene: ObstacleScene, security: float = DEFAULT_SECURITY,
                 influence: float = DEFAULT_INFLUENCE, gain: float = DEFAULT_GAIN,
                 dt: float = 1e-3, max_rows: int | None = None,
                 a_max: np.ndarray | None = None) -> None:
        self.scene = scene
        self.obstacles = scene.obstacles
        init_damper(self, scene.robot, len(scene.pairs), security, influence, gain, dt,
                    MAX_ROWS if max_rows is None else int(max_rows), VERIFY_ROWS, a_max)
        robot, n, a_max = self.robot, self.robot.n, self.a_max
        self._idx_v = None if robot._identity else robot._idx_v
        self._movers = [((int(scene.joints[g]), -1.0, 0),) for g, _o in scene.pairs]
        self._w, self._wJ = np.zeros(6), np.zeros(robot.model.nv)
        self._row, self._g = np.zeros(robot.model.nv), np.zeros(n)
        data = robot.data
        self._jt = [data.oMi[j].translation for j in range(robot.model.njoints)]
        self._vdata = robot.model.createData()
        self._vjt = [self._vdata.oMi[j].translation for j in range(robot.model.njoints)]
        self._vgd = scene._data()
        O = len(scene.obstacles)
        self._o_now = np.zeros((O, 3))
        self._o_next = np.zeros((O, 3))
        self._o_move = np.zeros(O)
        self._o_dp = np.zeros((O, 3))
        self._qplus, self._step_q = np.zeros(n), np.zeros(n)
        if a_max is not None:
            self._delta = a_max * self.dt
            self._vstar = np.zeros(n)
            self._reach = np.zeros(n)
        self._bind()
        self._prepare()
        self._clear_counts()

    def _bind(self) -> None:
        """The compiled broad phase's table (:func:`~.obstacle_bounds.robot_bounds`): the
        robot's joint placements (``robot.data.oMi``, read in place), each robot geometry's
        parent joint and placement on it, the scene's arrays (moved in place by
        ``ObstacleScene.move``)."""
        K, scene = kernels, self.scene
        G, O = scene.robot_geoms, len(scene.obstacles)
        objs = scene.geom_model.geometryObjects
        self._joints = CollisionLimit._joint_table(self.robot.data)
        self._gj = np.ascontiguousarray(scene.joints, np.int64).reshape(G)
        self._gt = np.array([objs[g].placement.translation for g in range(G)],
                            float).reshape(G, 3)
        self._kstate = np.zeros(K.OS_SIZE, np.int64)
        ip = np.zeros(K.OI_SIZE, np.int64)
        ip[K.OI_G], ip[K.OI_O], ip[K.OI_NJ] = G, O, len(self._joints)
        for i, a in ((K.OI_JOINT, self._joints), (K.OI_GJ, self._gj), (K.OI_GT, self._gt),
                     (K.OI_CENTERS, scene.centers), (K.OI_RADII, scene.g_radius),
                     (K.OI_KINDS, scene.kinds), (K.OI_POS, scene.positions),
                     (K.OI_ROT, scene.rotations), (K.OI_SIZES, scene.sizes),
                     (K.OI_BOUNDS, scene.bounds), (K.OI_STATE, self._kstate),
                     (K.OI_QDPREV, self._qd_prev)):
            want = np.int64 if i in (K.OI_JOINT, K.OI_GJ, K.OI_KINDS, K.OI_STATE) else float
            if not a.flags.c_contiguous or a.dtype != want:  # pragma: no cover - made so
                raise RuntimeError("obstacles: a kernel buffer is not a contiguous array")
            ip[i] = a.ctypes.data
        fp = np.zeros(K.OF_SIZE)
        fp[K.OF_DI], fp[K.OF_DS], fp[K.OF_DT] = self.d_i, self.d_s, self.dt
        fp[K.OF_REACH], fp[K.OF_VMAX] = scene.reach_max, scene.v_max
        self._ip, self._fp = ip, fp

    def move(self, t: float) -> None:
        """The scene's obstacles to their poses at ``t`` [s] (``ObstacleScene.move``), and
        their top speed into the kernels' scalars (a ``set_pose`` may change it)."""
        scene = self.scene
        scene.move(t)
        self._fp[kernels.OF_VMAX] = scene.v_max

    def _clear_counts(self) -> None:
        self.active_steps = self.max_active = self.braking_steps = 0
        self._verify_checks = self.verify_rejections = self.pairs_computed = 0
        self.min_distance = self.verify_min = math.inf
        self._kstate[OS_CHECKS] = 0

    @property
    def verify_checks(self) -> int:
        """The candidate commands checked, by :meth:`verify` and by the fused step's kernel on
        the steps it found idle (``obstacle_bounds.obstacles_accept``: verify's first test)."""
        return self._verify_checks + int(self._kstate[OS_CHECKS])

    def _prepare(self) -> None:
        P = len(self.scene.pairs)
        self._lower = np.full(P, -math.inf)  # lower bound of each pair's d at this step [m]
        self._slot: dict[int, int] = {}
        self._bslot: dict[int, int] = {}
        self._free = list(range(self.main_rows))[::-1]
        self._vfree = list(range(self.main_rows, self.rows))[::-1]
        self._vused: list[int] = []
        self._started_inside: set[int] = set()
        self._steps_active = False
        self._t = 0.0
        self._lower_min = -math.inf  # the smallest pair bound of this step [m]
        # the fused step may skip the write while no row is held (none with acceleration
        # limits: their braking reach is Python's)
        self._kstate[OS_GATE] = int(self.a_max is not None)
        self._kstate[OS_IDLE] = 0

    def reset(self, q0: np.ndarray, qd0: np.ndarray) -> None:
        self._prepare()
        self._qd_prev[...] = qd0
        scene, robot = self.scene, self.robot
        scene.geom_data = scene._data()  # coal's warm starts: none from an earlier run
        data = robot.model.createData()
        pin.forwardKinematics(robot.model, data, robot.configuration(np.asarray(q0, float)))
        scene.move(0.0)
        scene.place(data, self._vgd)
        gm = scene.geom_model
        d0 = np.array([pin.computeDistance(gm, self._vgd, k).min_distance
                       for k in range(len(scene.pairs))])
        self._started_inside = set(np.flatnonzero(d0 < self.d_s).tolist())
        self._clear_counts()

    # ------------------------------------------------------------------ the rows
    def write(self, t: float, q: np.ndarray, C: np.ndarray, l: np.ndarray) -> None:
        """Rows ``C`` (rows, n) [m/rad] and lower bounds ``l`` (rows,) [m/s] at posture ``q``
        [rad] and time ``t`` [s] (the robot's kinematics at ``q`` done by the tasks)."""
        scene, robot = self.scene, self.robot
        self._t = t
        self._kstate[OS_IDLE] = 0
        for r in self._vused:  # the corrective rows of the last verify
            C[r] = 0.0
            l[r] = INACTIVE
            (self._vfree if r >= self.main_rows else self._free).append(r)
        self._vused.clear()
        self.move(t)
        robot_bounds(self._ip, self._fp)  # the geometries' origins and the bounds (compiled)
        self._o_now[...] = scene.positions
        bounds = scene.bounds
        d_i, d_s = self.d_i, self.d_s
        accel = self.a_max is not None
        lower = self._lower
        lower[...] = bounds.ravel()
        if accel:  # within braking reach: the geometry's reach over a stop, the obstacle's
            v = self._qd_prev
            np.abs(v, out=self._reach)
            self._reach += self._delta
            t_b = float((self._reach / self.a_max).max())
            g_reach = np.einsum("ij,j->i", scene.g_reach,
                                stopping_distance(self._reach, self.a_max, self.dt))
            o_speed = scene.speeds
            extra = (g_reach[:, None] + (t_b + ANTICIPATION) * o_speed[None, :]).ravel()
            vs = self._vstar
            np.abs(v, out=vs)
            vs -= self._delta
            np.maximum(vs, 0.0, out=vs)
            vs *= np.sign(v)
            due = np.flatnonzero(lower < d_i + extra)
        else:
            t_b = 0.0
            due = np.flatnonzero(lower < d_i)
        inside = []
        gm, gd, dist = scene.geom_model, scene.geom_data, pin.computeDistance
        self.pairs_computed += due.size
        if due.size:  # the placements for coal: the robot's at q, the obstacles' now
            scene.place(robot.data)
        for k in due.tolist():
            res = dist(gm, gd, k)
            d = res.min_distance
            if d <= -1.0:  # coal's EPA failed: no figure, no row (the bound stays)
                continue
            lower[k] = d
            if d < d_i or (accel and d - d_s < extra[k]):
                inside.append((d, k, res))
        self._lower_min = float(lower.min()) if lower.size else math.inf
        self._write_rows(inside, C, l, t_b)

    def _gradient(self, data: pin.Data, jt: list, res, k: int, d: float) -> np.ndarray:
        """Pair ``k``'s distance gradient ``g = n^T J_a(p_a)`` (n,) [m/rad] into ``self._g``:
        ``n = (p_a - p_o) / d`` (coal's witness points ``res``; its normal at contact), ``J_a(p)
        = J_v + [r]_x^T J_w`` the translation Jacobian of the robot point ``p_a`` on its joint
        (``r = p_a - p_joint``, the joint's LOCAL_WORLD_ALIGNED Jacobian of ``data``, ``jt``
        its joints' origins), so ``n^T J_a = [n | r x n]^T [J_v; J_w]``."""
        ax, ay, az = res.getNearestPoint1().tolist()  # (floats: np.cross costs ~10 us)
        if d > 1e-6 or d < -1e-6:
            bx, by, bz = res.getNearestPoint2().tolist()
            n0, n1, n2 = (ax - bx) / d, (ay - by) / d, (az - bz) / d
        else:
            n0, n1, n2 = (-x for x in res.normal.tolist())
        j = self._movers[k][0][0]
        o0, o1, o2 = jt[j].tolist()
        r0, r1, r2 = ax - o0, ay - o1, az - o2
        w = self._w
        w[:] = (n0, n1, n2, r1 * n2 - r2 * n1, r2 * n0 - r0 * n2, r0 * n1 - r1 * n0)
        idx_v, g = self._idx_v, self._g
        row = g if idx_v is None else self._row
        w.dot(pin.getJointJacobian(self.robot.model, data, j, pin.LOCAL_WORLD_ALIGNED), out=row)
        if idx_v is not None:
            g[...] = row[idx_v]
        return g

    def _normal_velocity(self, k: int, res) -> float:
        """``n^T v_o`` [m/s] of pair ``k``: the obstacle's velocity along the normal from the
        obstacle to the robot (coal's witness points; its normal at contact); > 0: the
        obstacle comes closer."""
        d = res.min_distance
        o = self.obstacles[int(self.scene.pairs[k, 1])]
        v = o.velocity
        if not (v[0] or v[1] or v[2]):
            return 0.0
        pa, pb = res.getNearestPoint1(), res.getNearestPoint2()
        nvec = (pa - pb) / d if abs(d) > 1e-6 else -np.asarray(res.normal)
        return float(_dot(np.asarray(nvec, float), v))

    def _write_rows(self, inside: list, C: np.ndarray, l: np.ndarray, t_b: float) -> None:
        slot, bslot, free = self._slot, self._bslot, self._free
        d_i, d_s, rows = self.d_i, self.d_s, self.main_rows
        inside.sort(key=lambda e: e[0])
        count = len(inside)
        if count > self.max_active:
            self.max_active = count
        data, jt = self.robot.data, self._jt
        wanted = []
        for d, k, res in inside:
            if len(wanted) >= rows:
                break
            g = self._gradient(data, jt, res, k, d)
            nv = self._normal_velocity(k, res)
            d_eff = d
            if nv > 0.0 and self.a_max is not None:  # an obstacle coming: the distance it
                # closes while the arm speeds up to retreat at nv (module doc); a_d = 0: the
                # arm cannot move the pair (a zero gradient), nothing to anticipate
                a_d = _dot(np.abs(g), self.a_max)
                if a_d > 1e-12:
                    d_eff = d - nv * nv / (2.0 * a_d)
            if d_eff < d_i:
                wanted.append((0, k, d_eff, g.copy(), nv))
            if self.a_max is not None and (d >= d_s or k not in self._started_inside):
                gap = d - d_s - BRAKING_RESERVE - t_b * max(nv, 0.0)
                b = self._braking_row(g, gap)
                if b is not None and len(wanted) < rows:
                    wanted.append((1, k, d, (*b, _dot(g, self._vstar) - nv), nv))
        keep = {e[1] for e in wanted if e[0] == 0}
        bkeep = {e[1] for e in wanted if e[0] == 1}
        for table, kept in ((slot, keep), (bslot, bkeep)):
            for k in [k for k in table if k not in kept]:
                r = table.pop(k)
                C[r] = 0.0
                l[r] = INACTIVE
                free.append(r)
        braking = False
        for kind, k, d, x, nv in wanted:
            if kind == 0:
                r = slot.get(k)
                if r is None:
                    r = slot[k] = free.pop()
                C[r] = x
                if d < d_s and k in self._started_inside:
                    lb = nv
                else:
                    lb = nv - self.xi / (d_i - d_s) * (d - d_s - self._aim)
                    if d >= d_s:
                        self._started_inside.discard(k)
                if self.a_max is not None and nv > 0.0:  # retreat: at most half of what
                    # the acceleration box can push the pair apart
                    lb = min(lb, _dot(x, self._qd_prev) + 0.5 * _dot(np.abs(x), self._delta))
                elif self.a_max is not None:  # never more than the braking command gives
                    rate = _dot(x, self._vstar) - nv
                    lb = min(lb, _dot(x, self._vstar) - self._room(d, rate))
                l[r] = lb
            else:
                c, lb, rate = x
                r = bslot.get(k)
                if r is None:
                    r = bslot[k] = free.pop()
                C[r] = c
                l[r] = min(lb, _dot(c, self._vstar) - self._room(d, rate))
                braking = True
        self._steps_active = bool(slot or bslot)
        # rows held: the next write is Python's (it frees them); none: the fused step may
        # find the next step idle
        self._kstate[OS_GATE] = int(self._steps_active or self.a_max is not None)
        if count and inside[0][0] < self.min_distance:
            self.min_distance = inside[0][0]
        self.braking_steps += braking

    # ------------------------------------------------------------------ the check
    def verify(self, q: np.ndarray, qd: np.ndarray, C_rows: np.ndarray,
               l_rows: np.ndarray) -> bool:
        """Accept the candidate ``qd`` (n,) [rad/s] at ``q`` (n,) [rad] iff no pair comes
        below ``d_s`` at ``(q + dt qd, O(t + dt))`` (module doc); else write corrective rows
        into free rows of ``C_rows``, ``l_rows`` and return False."""
        self._verify_checks += 1
        scene, dt, d_s = self.scene, self.dt, self.d_s
        if self._kstate[OS_IDLE]:  # the fused step skipped write: its records, as write's
            self._kstate[OS_IDLE] = 0
            self._lower[...] = scene.bounds.ravel()
            self._o_now[...] = scene.positions
            self._lower_min = float(self._fp[kernels.OF_LMIN])
        # every pair far: R_g |dt qd| <= (max_g sum_i R_gi) dt max|qd_i|, an obstacle moves
        # at most v_max dt over the step (scene.v_max); nothing to compute
        if (self._lower_min - scene.reach_max * dt * float(np.abs(qd).max())
                - scene.v_max * dt >= d_s):
            return True
        nxt, move = self._o_next, self._o_move
        scene.predict(dt, nxt)
        np.subtract(nxt, self._o_now, out=self._o_dp)
        np.sqrt(np.einsum("ij,ij->i", self._o_dp, self._o_dp), out=move)
        step = self._step_q
        np.multiply(qd, dt, out=step)
        qplus = self._qplus
        np.add(q, step, out=qplus)
        np.abs(step, out=step)
        g_move = np.einsum("ij,j->i", scene.g_reach, step)  # (not BLAS: its threads round)
        if self._lower.min() - g_move.max() - move.max() >= d_s:  # every pair far: done
            return True
        pg, po = scene.pairs[:, 0], scene.pairs[:, 1]
        bound = self._lower - g_move[pg] - move[po]
        cand = np.flatnonzero(bound < d_s)
        if not cand.size:
            return True
        robot = self.robot
        m, vdata, gm, vgd = robot.model, self._vdata, scene.geom_model, self._vgd
        config = robot.configuration(qplus)
        pin.forwardKinematics(m, vdata, config)
        scene.place(vdata, vgd, nxt)  # the obstacles at t + dt (the rotation held)
        failed = []
        lowest = math.inf
        for k in cand.tolist():
            res = pin.computeDistance(gm, vgd, k)
            d = res.min_distance
            if d <= -1.0:
                continue
            target = min(d_s, self._lower[k])
            if d < target - VERIFY_TOL:
                failed.append((d, k, res, target))
            elif d < lowest:
                lowest = d
        if not failed:
            if lowest < self.verify_min:
                self.verify_min = lowest
            return True
        self.verify_rejections += 1
        pin.computeJointJacobians(m, vdata, config)
        failed.sort(key=lambda e: e[0])
        overwritten: set[int] = set()
        for d, k, res, target in failed:
            r = self._corrective_row()
            if r is None:  # no row left: the farthest pair's damper row gives way (the
                rest = [(self._lower[j], row) for j, row in self._slot.items()  # next write
                        if row not in overwritten]  # rewrites it)
                if not rest:
                    break
                r = max(rest)[1]
                overwritten.add(r)
            g = self._gradient(vdata, self._vjt, res, k, d)
            C_rows[r] = g
            lb = _dot(g, qd) + (target + ROW_MARGIN - d) / dt
            if self.a_max is not None:
                rate = _dot(g, self._qd_prev) + 0.5 * _dot(np.abs(g), self._delta)
                lb = min(lb, rate)
            l_rows[r] = lb
        return False

    def _corrective_row(self) -> int | None:
        pool = self._vfree or self._free
        if not pool:
            return None
        r = pool.pop()
        self._vused.append(r)
        self._kstate[OS_GATE] = 1  # the next write clears it: Python's
        return r

    def commit(self, qd: np.ndarray) -> None:
        self._qd_prev[...] = qd
        self.active_steps += self._steps_active
