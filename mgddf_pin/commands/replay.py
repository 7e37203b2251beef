"""Replay a trajectory in Meshcat: live viewer (``mgddf replay``) or a self-contained HTML page.

The scene: the robot's visual geometry (Pinocchio's ``MeshcatVisualizer``; URDF primitives and
``.dae``/``.stl``/``.obj`` meshes), the ball between the hands (a sphere at the midpoint of the
two hands, diameter = hand distance minus ``BALL_MARGIN``; ball-catch runs only: a record
whose ``path_kind`` is ``waypoints`` has none), the desired hand paths
``p_des`` as green dots and the actual paths ``p_act`` as larger blue dots that appear as the
hands draw them (dots, because WebGL draws lines 1 pixel wide).

Joints near their moving limits: for each arm joint ``i`` at time ``t`` the nearness is
``s = clip(1 - d / (NEAR_FRACTION * (q_max - q_min)), 0, 1)`` with ``d`` the distance of
``q_i(t)`` to the nearer moving limit ``limit_lower/limit_upper`` at ``t`` (0 at or past it).
Every link attached to that joint is coloured ``(1 - s) * normal + s * red``; in the HTML page
this is a keyframed ``material.color`` track of the link's mesh. A ``.dae`` mesh kept as such
(a COLLADA scene with its own materials) cannot be recoloured by an animation track, so a joint
whose links are all such meshes gets a red marker sphere at the joint instead, keyframed in
scale (absent when ``s = 0``, full size at ``s = 1``). The live viewer recolours every link.

Meshes: ``.stl``/``.obj`` visuals are re-sent as indexed float32 triangle meshes (about a third
of an STL file's size); ``.dae`` visuals too, coloured with the file's first diffuse colour,
when the page's meshes would exceed ``MESH_BUDGET``, and simplified by vertex clustering if
still too big, so that pages stay under ~10 MB (e.g. Baxter's 30 MB of COLLADA files).

The HTML page is built without a Meshcat server: the commands are recorded in memory and
packed into meshcat's own viewer page (:func:`write_html`). The page plays when it loads and has
meshcat's animation controls (play, pause, time scrubber, speed); the URL parameter ``?t=SEC``
pauses it at ``SEC`` seconds, ``&gui=0`` hides the controls and ``&hide=ball,paths`` hides
scene parts (``robot``, ``ball``, ``paths``, ``limits``, ``axes``, ``closest``,
``obstacles``); the tests take screenshots this way.

The scene: a record with obstacles (``meta["obstacles"]``, the task's ``[[obstacle]]`` and
``[scene]``) draws each one (translucent brown; a capsule as a cylinder with two spheres, a
mesh from its file) at its pose at each frame's time, its motion replayed
(:func:`~mgddf_pin.step.limits.obstacles.poses_at`).

The nearest collision pair: when the robot has collision geometry (the pairs
:class:`~mgddf_pin.step.limits.collision.CollisionModel` checks, the ones
``min_collision_distance_m``
is measured on), each frame shows the witness points of the pair nearest at that posture as
two magenta spheres joined by a magenta segment of length ``|d|`` (its distance; the points
coincide at contact and cross over when the bodies penetrate), under ``closest``, drawn over
the robot (no depth test) so that links in front do not hide it.

Hand frames: each hand's frame axes (x, y, z as red, green, blue bars from the frame's origin,
``AXIS_FRACTION`` of the hands' start distance long, at least ``AXIS_LENGTH``) move
with the animation, at the recorded hand
placements (``p_act`` and ``R_act``; a record without ``R_act`` gets them from ``q`` by forward
kinematics), so the hands' orientation, and its drift when no orientation task holds it, is
visible.
"""

from __future__ import annotations

import argparse
import base64
import contextlib
import math
import signal
import sys
import threading
import time
import webbrowser
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from ..checks.counts import MAX_FRAMES, check_count
from ..checks.outputs import check_output, writing
from ..exceptions import MGDDFError, ParameterError, RobotModelError
from ..io.record import Trajectory, robot_from_trajectory
from ..model.robot import DualArm
from .cliargs import number, positive

NEAR_FRACTION = 0.10       # nearness starts at this fraction of the joint range from a limit
BALL_MARGIN = 0.03         # [m] ball diameter = hand distance - this
BALL_COLOR = 0xF28C28
OBSTACLE_COLOR = 0x4F6D7A  # the scene's obstacles
DESIRED_COLOR = 0x10A010
ACTUAL_COLOR = 0x1040FF
RED = np.array([1.0, 0.0, 0.0])
PATH_DOT = 0.005           # [m] size of the dots that draw the hand paths
MESH_BUDGET = 6_000_000    # [bytes] of meshes in an HTML page before .dae files are converted
MESH_SUFFIXES = (".stl", ".obj", ".dae")
PATH_SEGMENT_S = 0.2       # [s] the actual path appears in pieces of this duration (HTML)
PATH_REDRAW = 20           # live viewer: redraw the actual paths every this many samples
ROOT = "robot"             # meshcat node of the robot
AXIS_LENGTH = 0.08         # [m] least length of the bars that draw each hand's frame axes
AXIS_FRACTION = 0.3        # ... else this fraction of the hands' start distance
AXIS_COLORS = (0xE04848, 0x2EA043, 0x3A5BD9)   # x, y, z (unlit; the x bar is not the
#                            limits' pure red, which the page's tests count)
HANDS = ("left", "right")
CLOSEST_COLOR = 0xD020D0   # the nearest collision pair: its witness points and the segment
CLOSEST_DOT = 0.014        # [m] diameter of the witness-point spheres
CLOSEST_LINE = 0.005       # [m] diameter of the segment between them


class VizError(MGDDFError):
    """The trajectory cannot be replayed (robot, meshes, viewer)."""


# --------------------------------------------------------------------------- robot and geometry
def default_package_dirs() -> list[str]:
    """Folders under which ``package://`` mesh paths of example-robot-data resolve."""
    try:
        from ..model import presets as erd
        return [str(p) for p in erd.package_dirs()]
    except (ImportError, AttributeError, MGDDFError):
        pass
    for base in map(Path, sys.path):
        share = base / "cmeel.prefix" / "share"
        if (share / "example-robot-data").is_dir():
            return [str(share)]
    return []


def visual_model(robot: DualArm, package_dirs: Sequence[str | Path] = ()
                 ) -> tuple[pin.Model, pin.GeometryModel]:
    """The reduced model and its visual GeometryModel, meshes resolved with ``package_dirs``
    (given folders first, then the robot's, the URDF's folder and example-robot-data's)."""
    dirs = [str(p) for p in package_dirs] + list(robot.package_dirs)
    urdf = robot.urdf_path.resolve()
    dirs += [str(urdf.parent), str(urdf.parent.parent)] + default_package_dirs()
    try:
        geom = pin.buildGeomFromUrdf(robot.full_model, str(urdf), pin.GeometryType.VISUAL,
                                     package_dirs=dirs)
    except (RuntimeError, ValueError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise RobotModelError(
            f"cannot load the visual meshes of {str(urdf)!r} ({first}); give the folder that "
            f"holds the mesh packages with --package-dir") from exc
    if not robot.locked_joint_ids:
        return robot.model, geom
    model, geoms = pin.buildReducedModel(robot.full_model, [geom], robot.locked_joint_ids,
                                         robot.reference_configuration)
    return model, geoms[0]


def nearness(traj: Trajectory, fraction: float = NEAR_FRACTION) -> np.ndarray:
    """Per-sample, per-joint nearness to the moving limits in [0, 1] (see module doc)."""
    q = traj.q
    with np.errstate(invalid="ignore"):
        d = np.minimum(q - traj.limit_lower, traj.limit_upper - q)
        d = np.maximum(np.nan_to_num(d, nan=np.inf), 0.0)
        span = fraction * (traj.q_max - traj.q_min)
        s = 1.0 - d / span
    s = np.where(np.isfinite(span) & (span > 0), s, 0.0)
    return np.clip(np.nan_to_num(s, nan=0.0, neginf=0.0), 0.0, 1.0)


def collision_model(robot: DualArm, traj: Trajectory):
    """The :class:`~mgddf_pin.step.limits.collision.CollisionModel` whose pairs the run's
    ``min_collision_distance_m`` was measured on (the record's ``collision_ignore`` and the
    start posture's structural pairs left out), or None when the robot has no collision
    geometry between its arms and body
    (:func:`~mgddf_pin.step.limits.collision.checked_pairs_model`)."""
    from ..step.limits.collision import checked_pairs_model

    ignore = [tuple(p) for p in traj.meta.get("collision_ignore") or ()]
    return checked_pairs_model(robot, ignore, traj.q[0])


def closest_pairs(cm, robot: DualArm, traj: Trajectory, idx: np.ndarray,
                  data: pin.Data | None = None) -> tuple[np.ndarray, np.ndarray]:
    """For the samples ``idx``: the nearest pair's signed distance (F,) [m] and witness points
    (F, 2, 3) [m] (:meth:`~mgddf_pin.step.limits.collision.CollisionModel.closest` of ``cm``;
    ``data``:
    the Pinocchio data to compute in, a new one by default)."""
    data = data or robot.model.createData()
    d = np.empty(len(idx))
    P = np.empty((len(idx), 2, 3))
    for f, k in enumerate(np.asarray(idx).tolist()):
        d[f], P[f, 0], P[f, 1], _ = cm.closest(traj.q[k], data)
    return d, P


def _segment(pa: np.ndarray, pb: np.ndarray) -> tuple[np.ndarray, float]:
    """The placement (4, 4) of a unit-height y-axis cylinder centred between ``pa`` and ``pb``
    and pointing from one to the other, and its length [m] (the y scale to give it)."""
    u = pb - pa
    length = float(np.linalg.norm(u))
    T = _translation(0.5 * (pa + pb))
    if length > 1e-12:
        v = u / length
        axis = np.cross([0.0, 1.0, 0.0], v)
        s, c = float(np.linalg.norm(axis)), float(v[1])
        if s > 1e-12:
            T[:3, :3] = pin.AngleAxis(math.atan2(s, c), axis / s).matrix()
        elif c < 0:
            T[:3, :3] = np.diag([1.0, -1.0, -1.0])
    return T, max(length, 1e-6)


def hand_frames(robot: DualArm, traj: Trajectory) -> np.ndarray:
    """The hands' world placements (S, 2, 4, 4) at the record's samples (left hand first):
    rotation ``R_act`` and position ``p_act`` [m]; ``R_act`` from ``q`` by forward kinematics
    when the record has none (an older file)."""
    S = len(traj.t)
    T = np.zeros((S, 2, 4, 4))
    T[..., 3, 3] = 1.0
    T[..., :3, 3] = traj.p_act
    if traj.R_act is not None:
        T[..., :3, :3] = traj.R_act
        return T
    m, d = robot.model, robot.data
    for k in range(S):
        pin.framesForwardKinematics(m, d, robot.configuration(traj.q[k]))
        T[k, 0, :3, :3] = d.oMf[robot.left_frame_id].rotation
        T[k, 1, :3, :3] = d.oMf[robot.right_frame_id].rotation
    return T


def ball(p: np.ndarray) -> tuple[np.ndarray, float]:
    """Ball centre (3,) and diameter [m] for hand positions ``p`` (2, 3)."""
    centre = 0.5 * (p[0] + p[1])
    return centre, max(float(np.linalg.norm(p[1] - p[0])) - BALL_MARGIN, 0.01)


# --------------------------------------------------------------------------- offline recording
class _RecordingWindow:
    """A stand-in for meshcat's ViewerWindow that keeps the commands instead of sending them."""

    def __init__(self) -> None:
        self.commands: dict[tuple, bytes] = {}   # the last command of each kind per path
        self.web_url = ""

    def send(self, command) -> None:
        import umsgpack
        data = command.lower()
        key = (data["type"], data.get("path"), data.get("property"))
        if data["type"] == "set_object":    # a new object drops the old one's properties
            for k in [k for k in self.commands if k[0] == "set_property" and k[1] == key[1]]:
                del self.commands[k]
        self.commands.pop(key, None)
        self.commands[key] = umsgpack.packb(data)

    def html(self, extra_js: str = "") -> str:
        import meshcat
        js = (Path(meshcat.__file__).parent / "viewer" / "dist" / "main.min.js").read_text(
            encoding="utf-8")
        blobs = ",\n".join(f'"{base64.b64encode(c).decode("ascii")}"'
                            for c in self.commands.values())
        return _PAGE.format(mainjs=js, blobs=blobs, extra=extra_js)


_PAGE = """<!DOCTYPE html>
<html> <head><meta charset="utf-8"><title>mgddf replay</title> <style>body {{ margin: 0; }}
#meshcat-pane {{ width: 100vw; height: 100vh; overflow: hidden; }} </style></head> <body> <div
id="meshcat-pane"></div> <script> {mainjs} </script> <script> var viewer = new
MeshCat.Viewer(document.getElementById("meshcat-pane")); var commands = [ {blobs} ]; for (const c of
commands) {{
  const s = atob(c);
  const b = new Uint8Array(s.length);
  for (let i = 0; i < s.length; i++) b[i] = s.charCodeAt(i);
  viewer.handle_command_bytearray(b);
}}
{extra}
</script>
</body>
</html>
"""

_SEEK_JS = """
(function () {
  const params = new URLSearchParams(window.location.search);
  if (params.get("gui") === "0") {
    viewer.gui.domElement.style.display = "none";
  }
  for (const name of (params.get("hide") || "").split(",").filter((n) => n)) {
    viewer.scene_tree.find(["meshcat", name]).set_property("visible", false);
  }
  if (params.has("t")) {
    viewer.animator.pause();
    viewer.animator.seek(parseFloat(params.get("t")));
    viewer.animator.display_progress(parseFloat(params.get("t")));
  }
})();
"""


# --------------------------------------------------------------------------- the scene
class _Scene:
    """The robot, ball, paths and camera loaded into a meshcat Visualizer."""

    def __init__(self, vis, robot: DualArm, traj: Trajectory,
                 package_dirs: Sequence[str | Path] = (), mesh_budget: float = MESH_BUDGET
                 ) -> None:
        import meshcat.geometry as mg
        from pinocchio.visualize import MeshcatVisualizer

        self.vis, self.robot, self.traj = vis, robot, traj
        model, geom = visual_model(robot, package_dirs)
        if model.nq != robot.model.nq:
            raise VizError("the visual model does not match the robot model")
        self.viz = MeshcatVisualizer(model, None, geom)
        self.viz.initViewer(viewer=vis)
        self.viz.loadViewerModel(rootNodeName=ROOT)
        self.model, self.data, self.geom = model, self.viz.data, geom
        self.gdata = self.viz.visual_data
        # which arm joint each visual hangs from, and whether its colour can be animated
        index = {model.getJointId(n): i for i, n in enumerate(robot.joint_names)}
        self.links: list[tuple[str, int, np.ndarray, bool]] = []   # node, joint, rgb, recolour
        self.nodes: list[tuple[str, int, np.ndarray]] = []         # node, geom id, scale
        converted = self._convert_meshes(mesh_budget)
        for gid, g in enumerate(geom.geometryObjects):
            node = self.viz.getViewerNodeName(g, pin.GeometryType.VISUAL)
            scale = np.ones(3) if gid in converted else np.asarray(g.meshScale, float)
            self.nodes.append((node, gid, scale))
            j = g.parentJoint
            while j > 0 and j not in index:
                j = model.parents[j]
            if j in index:
                rgb = converted.get(gid, np.asarray(g.meshColor, float))[:3]
                dae = str(g.meshPath).lower().endswith(".dae") and gid not in converted
                self.links.append((node, index[j], np.asarray(rgb, float), not dae))
        self.moving = [n for n in self.nodes if geom.geometryObjects[n[1]].parentJoint > 0]
        self.place(traj.q[0], self.nodes)
        colourable = {i for _n, i, _c, ok in self.links if ok}
        self.markers = [i for i in range(robot.n) if i not in colourable]
        self.marker_size = 0.05
        for i in self.markers:
            vis[f"limits/{robot.joint_names[i]}"].set_object(
                mg.Sphere(self.marker_size / 2), mg.MeshLambertMaterial(color=0xFF0000))
        # the ball of the ball catch (a record without a task kind is one: run_embedded's)
        self.ball = traj.meta.get("path_kind", "ball_catch") == "ball_catch"
        if self.ball:
            vis["ball"].set_object(mg.Sphere(0.5), mg.MeshLambertMaterial(
                color=BALL_COLOR, transparent=True, opacity=0.4))
        self.obstacles = list(traj.meta.get("obstacles") or [])
        self._add_obstacles(mg)
        pdes = traj.p_des[:: max(1, len(traj.t) // 600)]
        for h, name in enumerate(("left", "right")):
            pts = np.vstack([pdes[:, h], traj.p_des[-1:, h]]).T.astype(np.float32)
            vis[f"paths/desired_{name}"].set_object(_path_object(pts, DESIRED_COLOR))
        self.near = nearness(traj)
        self.hand_T = hand_frames(robot, traj)
        length = max(AXIS_LENGTH, AXIS_FRACTION * float(np.linalg.norm(
            traj.p_act[0, 0] - traj.p_act[0, 1])))
        for h, name in enumerate(HANDS):
            for a in range(3):
                dims = [length / 12] * 3
                dims[a] = length
                offset = np.zeros(3)
                offset[a] = length / 2
                node = vis[f"axes/{name}/{'xyz'[a]}"]
                node.set_object(mg.Box(dims), mg.MeshBasicMaterial(color=AXIS_COLORS[a]))
                node.set_transform(_translation(offset))
            vis[f"axes/{name}"].set_transform(self.hand_T[0, h])
        self.collision = collision_model(robot, traj)
        self.collision_data = robot.model.createData()  # the live viewer's, for every frame
        if self.collision is not None:
            # drawn over the robot (no depth test; transparent objects are drawn last): the
            # witness points lie on the bodies' surfaces, often inside another link's view
            material = mg.MeshBasicMaterial(color=CLOSEST_COLOR, transparent=True,
                                            opacity=0.95, depthTest=False)
            for side in ("a", "b"):
                vis[f"closest/{side}"].set_object(mg.Sphere(CLOSEST_DOT / 2), material)
            vis["closest/segment"].set_object(mg.Cylinder(1.0, CLOSEST_LINE / 2), material)
        self._set_camera()

    def _add_obstacles(self, mg) -> None:
        """The scene's obstacles as meshcat nodes ``obstacles/<name>`` (module doc)."""
        material = mg.MeshLambertMaterial(color=OBSTACLE_COLOR, transparent=True, opacity=0.5)
        up = np.eye(4)  # meshcat's cylinders stand along y, coal's along z
        up[:3, :3] = pin.rpy.rpyToMatrix(np.pi / 2, 0.0, 0.0)
        for d in self.obstacles:
            node = self.vis[f"obstacles/{d['name']}"]
            size = [float(v) for v in d["size"]]
            shape = d["shape"]
            if shape == "box":
                node["shape"].set_object(mg.Box(size), material)
            elif shape == "sphere":
                node["shape"].set_object(mg.Sphere(size[0]), material)
            elif shape in ("cylinder", "capsule"):
                node["shape"].set_object(mg.Cylinder(size[1], size[0]), material)
                node["shape"].set_transform(up)
                if shape == "capsule":
                    for end, z in (("cap_a", size[1] / 2), ("cap_b", -size[1] / 2)):
                        node[end].set_object(mg.Sphere(size[0]), material)
                        node[end].set_transform(_translation(np.array([0.0, 0.0, z])))
            else:
                path = str(d.get("file", ""))
                kind = {".stl": mg.StlMeshGeometry, ".obj": mg.ObjMeshGeometry,
                        ".dae": mg.DaeMeshGeometry}.get(Path(path).suffix.lower())
                if kind is None or not Path(path).is_file():
                    continue  # (a mesh file gone since the run: not drawn)
                node["shape"].set_object(kind.from_file(path), material)
                T = np.eye(4)
                T[:3, :3] = np.diag(size)
                node["shape"].set_transform(T)
        if self.obstacles:
            self.obstacle_R = [pin.rpy.rpyToMatrix(*(float(v) for v in d.get("rpy", [0, 0, 0])))
                               for d in self.obstacles]
            self.show_obstacles(self.vis, float(self.traj.t[0]))

    def obstacle_poses(self, t: float) -> list[tuple[str, np.ndarray]]:
        """``(node, T (4, 4))`` of every obstacle at time ``t`` [s]."""
        from ..step.limits.obstacles import poses_at

        P = poses_at(self.obstacles, np.array([t]))[0]
        out = []
        for d, R, p in zip(self.obstacles, self.obstacle_R, P, strict=True):
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = R, p
            out.append((f"obstacles/{d['name']}", T))
        return out

    def show_obstacles(self, vis, t: float, moving_only: bool = False) -> None:
        """Place the obstacles at time ``t`` [s] in ``vis`` (a viewer or an animation
        frame)."""
        for d, (node, T) in zip(self.obstacles, self.obstacle_poses(t), strict=True):
            if not moving_only or "velocity" in d or "times" in d:
                vis[node].set_transform(T)

    def _convert_meshes(self, budget: float) -> dict[int, np.ndarray]:
        """Replace mesh-file visuals by indexed float32 triangle meshes (geometry id -> rgba).

        ``.stl``/``.obj`` always (a third of an STL file's size); ``.dae`` files (which carry
        their own materials, kept when possible) only when the page's meshes would exceed
        ``budget`` bytes, taking the file's first diffuse colour; if still too big, the meshes
        are simplified by vertex clustering on a grid coarse enough to fit.
        """
        import os

        meshes: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        raw = 0
        for gid, g in enumerate(self.geom.geometryObjects):
            arrays = _mesh_arrays(g)
            if arrays is None:
                continue
            meshes[gid] = arrays
            if str(g.meshPath).lower().endswith(".dae"):
                raw += os.path.getsize(g.meshPath) * 4 // 3
            else:
                raw += _page_bytes(*arrays)
        convert = {gid for gid in meshes
                   if not str(self.geom.geometryObjects[gid].meshPath).lower().endswith(".dae")}
        if raw > budget:
            convert = set(meshes)
            cell = 0.001
            while sum(_page_bytes(*meshes[g]) for g in convert) > budget and cell < 0.1:
                meshes = {gid: _cluster(v, f, cell) for gid, (v, f) in meshes.items()}
                cell *= 2
        colours: dict[int, np.ndarray] = {}
        for gid in convert:
            g = self.geom.geometryObjects[gid]
            rgba = np.asarray(g.meshColor, float)
            if str(g.meshPath).lower().endswith(".dae") and not g.overrideMaterial:
                rgb = _dae_colour(g.meshPath)
                rgba = np.append(rgb, 1.0) if rgb is not None else rgba
            node = self.viz.getViewerNodeName(g, pin.GeometryType.VISUAL)
            _set_mesh(self.vis[node], *meshes[gid], rgba)
            colours[gid] = rgba
        return colours

    def _set_camera(self) -> None:
        """Look at the hands from the front-left, far enough to see the arms."""
        p = self.traj.p_act.reshape(-1, 3)
        pin.forwardKinematics(self.model, self.data, self.robot.configuration(self.traj.q[0]))
        joints = np.array([self.data.oMi[j].translation for j in range(1, self.model.njoints)])
        pts = np.vstack([p, joints])
        target = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
        radius = float(np.max(np.linalg.norm(pts - target, axis=1)))
        dist = max(2.5 * radius, 0.6)
        target[2] += 0.6 * radius      # the camera looks down: keep the robot mid-picture
        direction = np.array([1.0, 0.45, 0.75])
        eye = dist * direction / np.linalg.norm(direction)          # relative to the target
        self.vis["/Cameras/default"].set_transform(_translation(target))
        # the camera lives in a Y-up frame: world (x, y, z) -> (x, z, -y)
        self.vis["/Cameras/default/rotated/<object>"].set_property(
            "position", [float(eye[0]), float(eye[2]), float(-eye[1])])
        self.vis["/Axes"].set_property("visible", False)
        self.vis["/Grid"].set_property("visible", False)   # z = 0 is no floor for most robots

    # ---- per-sample state
    def placements(self, q: np.ndarray, nodes: list[tuple[str, int, np.ndarray]]
                   ) -> list[np.ndarray]:
        """Transform of each of ``nodes`` at joint coordinates q, scale included."""
        pin.forwardKinematics(self.model, self.data, self.robot.configuration(q))
        pin.updateGeometryPlacements(self.model, self.data, self.geom, self.gdata)
        return [_scaled(self.gdata.oMg[gid].homogeneous, sc) for _n, gid, sc in nodes]

    def place(self, q: np.ndarray, nodes: list[tuple[str, int, np.ndarray]]) -> None:
        """Send the transforms of ``nodes`` at q to the viewer."""
        for (node, _gid, _sc), T in zip(nodes, self.placements(q, nodes), strict=True):
            self.vis[node].set_transform(T)

    def joint_positions(self) -> np.ndarray:
        """World position of each arm joint (after :meth:`placements`)."""
        return np.array([self.data.oMi[self.model.getJointId(n)].translation
                         for n in self.robot.joint_names])

    def link_colour(self, rgb: np.ndarray, s: float) -> np.ndarray:
        return (1.0 - s) * rgb + s * RED


def _path_object(pts: np.ndarray, colour: int, size: float = PATH_DOT):
    """A path (3, N) [m] drawn as dots of :data:`PATH_DOT` m (WebGL lines are 1 px thin)."""
    import meshcat.geometry as mg
    rgb = np.array([(colour >> 16) & 255, (colour >> 8) & 255, colour & 255], np.float32) / 255
    cols = np.repeat(rgb[:, None], pts.shape[1], axis=1)
    return mg.Points(mg.PointsGeometry(pts, cols), mg.PointsMaterial(size=size))


def _three_rotation(T: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """``T`` (rotation times ``diag(scale)``) with the rotation three.js's decompose finds
    (a mirror scale puts its sign on x), so that position + quaternion tracks keep the node's
    static scale right."""
    if np.allclose(scale, 1.0):
        return T
    s3 = np.abs(scale)
    s3[0] *= np.sign(np.prod(scale)) or 1.0
    R = T.copy()
    R[:3, :3] = T[:3, :3] / s3[None, :]
    return R


def _mesh_arrays(g: pin.GeometryObject) -> tuple[np.ndarray, np.ndarray] | None:
    """Vertices (V, 3) float32 [m, already scaled by Pinocchio's loader] and faces (F, 3) of a
    mesh-file visual, or None for primitives and empty meshes."""
    import coal

    bvh = g.geometry
    if not str(g.meshPath).lower().endswith(MESH_SUFFIXES):
        return None
    if not isinstance(bvh, coal.BVHModelBase) or bvh.num_tris == 0 or bvh.num_vertices == 0:
        return None
    faces = np.array([[t[0], t[1], t[2]] for t in map(bvh.tri_indices, range(bvh.num_tris))],
                     np.uint32)
    if np.prod(np.asarray(g.meshScale, float)) < 0:
        faces = faces[:, ::-1]                      # a mirror scale flips the winding
    return np.asarray(bvh.vertices(), np.float32), faces


def _cluster(verts: np.ndarray, faces: np.ndarray, cell: float
             ) -> tuple[np.ndarray, np.ndarray]:
    """Simplify a mesh by merging the vertices in each cube of side ``cell`` [m]."""
    keys = np.floor(verts / cell).astype(np.int64)
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    sums = np.zeros((len(first), 3))
    np.add.at(sums, inverse, verts)
    new_verts = (sums / np.bincount(inverse)[:, None]).astype(np.float32)
    f = inverse[faces]
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
    return new_verts, f.astype(np.uint32)


def _page_bytes(verts: np.ndarray, faces: np.ndarray) -> int:
    return (verts.size * 4 + faces.size * 4) * 4 // 3      # float32 / uint32, base64


def _dae_colour(path: str) -> np.ndarray | None:
    """The first diffuse colour (rgb) of a COLLADA file, if any."""
    import re
    try:
        text = Path(path).read_text(encoding="utf-8", errors="replace")
    except OSError:
        return None
    m = re.search(r"<diffuse>\s*<color[^>]*>\s*([-\d.eE+]+)\s+([-\d.eE+]+)\s+([-\d.eE+]+)",
                  text)
    return np.clip([float(x) for x in m.groups()], 0.0, 1.0) if m else None


def _set_mesh(node, verts: np.ndarray, faces: np.ndarray, rgba: np.ndarray) -> None:
    """Put an indexed triangle mesh with a Phong material of colour ``rgba`` at ``node``."""
    import meshcat.geometry as mg

    c = np.clip(np.asarray(rgba, float), 0.0, 1.0)
    material = mg.MeshPhongMaterial(color=int(c[0] * 255) * 65536 + int(c[1] * 255) * 256
                                    + int(c[2] * 255))
    if c[3] < 1.0:
        material.transparent, material.opacity = True, float(c[3])
    node.set_object(mg.TriangularMeshGeometry(verts, faces), material)


def _translation(p: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = p
    return T


def _scaled(T: np.ndarray, scale: np.ndarray) -> np.ndarray:
    T = T.copy()
    T[:3, :3] = T[:3, :3] * scale[None, :]
    return T


def _resample(traj: Trajectory, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Indices of the samples at ``times`` (the last sample at or before each)."""
    idx = np.clip(np.searchsorted(traj.t, times + 1e-9, side="right") - 1, 0, len(traj.t) - 1)
    return idx, traj.q[idx], traj.p_act[idx]


def frame_times(traj: Trajectory, fps: float) -> np.ndarray:
    """Animation frame times [s]: every ``1 / fps`` from the start, plus the last sample."""
    if not math.isfinite(fps) or fps <= 0:
        raise ParameterError(f"fps = {fps} must be a finite frame rate > 0")
    t0, t1 = float(traj.t[0]), float(traj.t[-1])
    check_count(f"the animation's frame count ({t1 - t0:g} s x {fps:g} frames/s)",
                (t1 - t0) * fps + 1, MAX_FRAMES,
                f"lower --fps (at most {MAX_FRAMES / max(t1 - t0, 1e-9):.3g} for this record)")
    n = int(math.floor((t1 - t0) * fps + 1e-9)) + 1
    times = t0 + np.arange(n) / fps
    if t1 - times[-1] > 1e-9:
        times = np.append(times, t1)
    return times


# --------------------------------------------------------------------------- HTML page
def write_html(robot: DualArm, traj: Trajectory, path: str | Path, fps: float = 25, *,
               loop: bool = True, speed: float = 1.0,
               package_dirs: Sequence[str | Path] = ()) -> Path:
    """Write a self-contained HTML page that plays ``traj`` on ``robot`` (no server needed).

    The motion is sub-sampled to ``fps`` frames per second and plays at ``speed`` times real
    time when the page loads (repeating if ``loop``); meshcat's controls pause, scrub and change
    the speed, and ``page.html?t=SEC`` opens it paused at SEC seconds. Returns the path written.
    """
    import meshcat
    from meshcat.animation import Animation

    if not math.isfinite(speed) or speed <= 0:
        raise ParameterError(f"speed = {speed} must be a finite playback rate > 0")
    path = check_output(path, "--html")
    times = frame_times(traj, fps)  # the frame count checked before the scene is built
    vis = meshcat.Visualizer(window=_RecordingWindow())
    scene = _Scene(vis, robot, traj, package_dirs)
    idx, q, p_act = _resample(traj, times)
    rel = times - times[0]
    n_frames = len(times)
    frames = rel * fps                      # keyframe "frame numbers" (clip fps = fps)
    last = float(frames[-1])

    # actual paths: pieces that become visible when the hand has drawn them
    seg = max(1, int(round(PATH_SEGMENT_S * fps)))
    starts = list(range(0, n_frames - 1, seg))
    for h, name in enumerate(("left", "right")):
        for k, a in enumerate(starts):
            b = min(a + seg, n_frames - 1)
            lo, hi = idx[a], idx[b]
            step = max(1, (hi - lo) // 20)
            pts = np.vstack([traj.p_act[lo:hi:step, h], traj.p_act[hi:hi + 1, h]])
            vis[f"paths/actual_{name}/{k}"].set_object(
                _path_object(pts.T.astype(np.float32), ACTUAL_COLOR, 1.6 * PATH_DOT))

    anim = Animation(default_framerate=fps)
    near = scene.near[idx]
    closest = (closest_pairs(scene.collision, robot, traj, idx) if scene.collision is not None
               else None)
    for f in range(n_frames):
        fr = float(frames[f])
        with anim.at_frame(vis, 0) as frame:
            frame.current_frame = fr
            Ts = scene.placements(q[f], scene.moving)
            for (node, _gid, scale), T in zip(scene.moving, Ts, strict=True):
                frame[node].set_transform(_three_rotation(T, scale))
            for node, i, rgb, ok in scene.links:
                if ok:
                    c = scene.link_colour(rgb, float(near[f, i]))
                    frame[node]["<object>"].set_property(
                        "material.color", "color", [round(float(x), 3) for x in c])
            if scene.markers:
                jp = scene.joint_positions()
                for i in scene.markers:
                    s = float(near[f, i])
                    frame[f"limits/{robot.joint_names[i]}"].set_transform(_translation(jp[i]))
                    frame[f"limits/{robot.joint_names[i]}"].set_property(
                        "scale", "vector3", [max(s, 1e-3)] * 3)
            if scene.obstacles:
                scene.show_obstacles(frame, float(traj.t[idx[f]]), moving_only=True)
            if scene.ball:
                c, dia = ball(p_act[f])
                frame["ball"].set_transform(_translation(c))
                frame["ball"].set_property("scale", "vector3", [dia] * 3)
            for h, name in enumerate(HANDS):
                frame[f"axes/{name}"].set_transform(scene.hand_T[idx[f], h])
            if closest is not None and np.isfinite(closest[0][f]):
                pa, pb = closest[1][f]
                frame["closest/a"].set_transform(_translation(pa))
                frame["closest/b"].set_transform(_translation(pb))
                T, length = _segment(pa, pb)
                frame["closest/segment"].set_transform(T)
                frame["closest/segment"].set_property("scale", "vector3", [1.0, length, 1.0])
    for name in ("left", "right"):
        for k, a in enumerate(starts):
            b = min(a + seg, n_frames - 1)
            node = f"paths/actual_{name}/{k}"
            with anim.at_frame(vis, 0) as frame:
                frame.current_frame = 0.0             # boolean tracks hold a value until
                frame[node].set_property("visible", "boolean", False)   # the next keyframe
                frame.current_frame = float(frames[b])
                frame[node].set_property("visible", "boolean", True)
                frame.current_frame = last
                frame[node].set_property("visible", "boolean", True)
    _compress_animation(anim)
    reps = 1_000_000 if loop else 1
    vis.set_animation(anim, play=True, repetitions=reps)
    speed_js = f"viewer.animator.mixer.timeScale = {float(speed)!r};\n"
    with writing(path, "--html"):
        path.write_text(vis.window.html(speed_js + _SEEK_JS), encoding="utf-8")
    return path


TOLERANCE = {"vector3": 3e-4, "quaternion": 5e-4, "color": 0.01}   # keyframe thinning


def _thin(frames: np.ndarray, values: np.ndarray, tol: float) -> np.ndarray:
    """Indices of the keyframes to keep so that linear interpolation between them stays within
    ``tol`` of every dropped value (Douglas-Peucker on each track)."""
    keep = np.zeros(len(frames), bool)
    keep[[0, -1]] = True
    stack = [(0, len(frames) - 1)]
    while stack:
        i, j = stack.pop()
        if j - i < 2:
            continue
        w = ((frames[i + 1:j] - frames[i]) / (frames[j] - frames[i]))[:, None]
        err = np.abs(values[i + 1:j] - ((1 - w) * values[i] + w * values[j])).max(axis=1)
        k = int(np.argmax(err))
        if err[k] > tol:
            keep[i + 1 + k] = True
            stack += [(i, i + 1 + k), (i + 1 + k, j)]
    return np.flatnonzero(keep)


def _compress_animation(anim) -> None:
    """Drop keyframes that linear interpolation restores within :data:`TOLERANCE` and round
    the rest (0.1 mm, 1e-4), so that the page stays small."""
    for clip in anim.clips.values():
        for track in clip.tracks.values():
            frames = np.asarray(track.frames, float)
            if track.jstype in TOLERANCE and len(frames) > 2:
                values = np.asarray(track.values, float)
                if track.jstype == "quaternion":    # q and -q are one rotation: keep continuity
                    for k in range(1, len(values)):
                        if values[k] @ values[k - 1] < 0:
                            values[k] = -values[k]
                idx = _thin(frames, values, TOLERANCE[track.jstype])
                track.frames = [round(float(frames[k]), 4) for k in idx]
                track.values = [[round(float(x), 4) for x in values[k]] for k in idx]
            else:
                track.frames = [round(float(f), 4) for f in frames]


# --------------------------------------------------------------------------- live viewer
def play_live(robot: DualArm, traj: Trajectory, speed: float = 1.0, loop: bool = False, *,
              package_dirs: Sequence[str | Path] = (), vis: Any = None, fps: float = 30.0,
              open_browser: bool = False, wait: bool = False,
              connect_timeout: float | None = None) -> None:
    """Play ``traj`` in a live Meshcat viewer (a local zmq server unless ``vis`` is given) at
    ``speed`` times real time, updating it ``fps`` times a second; repeat until interrupted if
    ``loop``. ``open_browser`` opens the viewer's page (:class:`VizError` when no browser can
    be started here: no display and no console browser); ``wait`` (or ``open_browser``) waits
    for a browser to connect before playing, at most ``connect_timeout`` [s] (None: no limit)."""
    import meshcat

    if not math.isfinite(speed) or speed <= 0:
        raise ParameterError(f"speed = {speed} must be a finite playback rate > 0")
    own = vis is None
    if own:
        try:
            vis = meshcat.Visualizer()
        except Exception as exc:  # zmq / tornado failures have many types
            raise VizError(f"cannot start the Meshcat server ({exc}); use --html OUT.html "
                           f"to write a page instead") from exc
    try:
        url = getattr(getattr(vis, "window", None), "web_url", None)
        if own and open_browser and not webbrowser.open(url or ""):
            raise VizError(f"no browser can be started here (no display, no console browser); "
                           f"open {url} yourself (replay --wait), or write a page with --html")
        if wait or open_browser:
            print(f"waiting for a browser to open the viewer's page {url or ''} ...",
                  flush=True)
            _wait_for_browser(vis, connect_timeout)
        _play(vis, robot, traj, speed, loop, package_dirs, fps)
    finally:
        if own:
            _stop_server(vis)


def _wait_for_browser(vis: Any, timeout: float | None) -> None:
    """``vis.wait()`` (until a browser connects), at most ``timeout`` [s]."""
    if timeout is None:
        vis.wait()
        return
    done = threading.Event()

    def wait() -> None:
        with contextlib.suppress(Exception):  # the server stopped under it: the thread ends
            vis.wait()
        done.set()

    threading.Thread(target=wait, daemon=True).start()
    if not done.wait(timeout):
        raise VizError(f"no browser connected to the viewer within {timeout:g} s; open its "
                       f"page yourself (replay --wait), or write a page with --html")


def _stop_server(vis: Any) -> None:
    """Stop the zmq server process a :class:`meshcat.Visualizer` started."""
    proc = getattr(getattr(vis, "window", None), "server_proc", None)
    if proc is not None and proc.poll() is None:
        proc.kill()
        proc.wait()


def _play(vis: Any, robot: DualArm, traj: Trajectory, speed: float, loop: bool,
          package_dirs: Sequence[str | Path], fps: float) -> None:
    scene = _Scene(vis, robot, traj, package_dirs, mesh_budget=math.inf)
    t = traj.t
    duration = float(t[-1] - t[0])
    shown_colour: dict[str, tuple] = {}
    while True:
        start = time.perf_counter()
        drawn = -PATH_REDRAW
        while True:
            sim = (time.perf_counter() - start) * speed
            k = int(np.clip(np.searchsorted(t - t[0], sim, side="right") - 1, 0, len(t) - 1))
            _show(scene, k, shown_colour)
            if k - drawn >= PATH_REDRAW or k == len(t) - 1:
                for h, name in enumerate(("left", "right")):
                    step = max(1, k // 400)
                    pts = np.vstack([traj.p_act[:k + 1:step, h], traj.p_act[k:k + 1, h]])
                    vis[f"paths/actual_{name}"].set_object(
                        _path_object(pts.T.astype(np.float32), ACTUAL_COLOR, 1.6 * PATH_DOT))
                drawn = k
            if sim >= duration:
                break
            time.sleep(1.0 / fps)
        if not loop:
            return


def _show(scene: _Scene, k: int, shown: dict[str, tuple]) -> None:
    traj, vis = scene.traj, scene.vis
    scene.place(traj.q[k], scene.moving)
    for node, i, rgb, _ok in scene.links:
        c = tuple(round(float(x), 2) for x in scene.link_colour(rgb, float(scene.near[k, i])))
        if shown.get(node) != c:
            vis[node].set_property("color", [*c, 1.0])
            shown[node] = c
    if scene.markers:
        jp = scene.joint_positions()
        for i in scene.markers:
            s = max(float(scene.near[k, i]), 1e-3)
            T = _translation(jp[i])
            T[:3, :3] *= s
            vis[f"limits/{scene.robot.joint_names[i]}"].set_transform(T)
    if scene.obstacles:
        scene.show_obstacles(vis, float(traj.t[k]), moving_only=True)
    if scene.ball:
        c, dia = ball(traj.p_act[k])
        T = _translation(c)
        T[:3, :3] *= dia
        vis["ball"].set_transform(T)
    for h, name in enumerate(HANDS):
        vis[f"axes/{name}"].set_transform(scene.hand_T[k, h])
    if scene.collision is not None:
        d, P = closest_pairs(scene.collision, scene.robot, traj, np.array([k]),
                             scene.collision_data)
        if np.isfinite(d[0]):
            vis["closest/a"].set_transform(_translation(P[0, 0]))
            vis["closest/b"].set_transform(_translation(P[0, 1]))
            T, length = _segment(P[0, 0], P[0, 1])
            T[:3, 1] *= length
            vis["closest/segment"].set_transform(T)


# --------------------------------------------------------------------------- command line
def replay(args: argparse.Namespace, robot: DualArm | None = None,
           traj: Trajectory | None = None) -> int:
    """Run ``mgddf replay`` with parsed ``args`` (see :func:`add_replay_args`); ``robot`` and
    ``traj`` default to those of ``args.trajectory``. Returns the exit code."""
    if args.html is not None:  # before the record is read and the robot built ("" refused)
        check_output(args.html, "--html")
    if traj is None:
        traj = Trajectory.load(args.trajectory)
    if robot is None:
        base = Path(args.trajectory).parent if getattr(args, "trajectory", None) else None
        robot = robot_from_trajectory(traj, args.package_dir, base)
    if args.html:
        out = write_html(robot, traj, args.html, fps=args.fps, loop=args.loop,
                         speed=args.speed, package_dirs=args.package_dir)
        size = out.stat().st_size / 1e6
        print(f"wrote {out} ({size:.1f} MB, {args.fps:g} frames/s)")
        return 0
    if threading.current_thread() is threading.main_thread():
        # SIGTERM exits through SystemExit, so that play_live's cleanup stops the server
        signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    try:
        play_live(robot, traj, speed=args.speed, loop=args.loop, package_dirs=args.package_dir,
                  open_browser=args.open, wait=args.wait,
                  connect_timeout=_connect_timeout(args) or None)
    except KeyboardInterrupt:
        pass
    return 0


def _cmd_replay(args: argparse.Namespace) -> int:
    return replay(args)


def _connect_timeout(args: argparse.Namespace) -> float:
    """The wait for a browser [s] (0: no limit): --connect-timeout, or 60 s with --open."""
    t = getattr(args, "connect_timeout", None)
    if t is None:
        return 60.0 if getattr(args, "open", False) else 0.0
    if not math.isfinite(t) or t <= 0:
        raise ParameterError(f"--connect-timeout = {t} must be a finite time > 0 s")
    return float(t)


def add_replay_args(p: argparse.ArgumentParser) -> None:
    """Options of ``mgddf replay`` (shared with ``scripts/replay_ball_catch.py``)."""
    p.add_argument("--package-dir", action="append", default=[], metavar="DIR",
                   help="folder to resolve package:// mesh paths (repeatable)")
    p.add_argument("--speed", type=positive, default=1.0, help="playback rate (default 1)")
    p.add_argument("--loop", action="store_true", help="repeat the motion until interrupted "
                   "(in --html pages: repeat instead of stopping at the end)")
    p.add_argument("--html", default=None, metavar="OUT.html",
                   help="write a self-contained page instead of opening the live viewer")
    p.add_argument("--fps", type=positive, default=25.0,
                   help="frame rate of the --html animation (default 25)")
    p.add_argument("--open", action="store_true",
                   help="open the live viewer in a browser (implies --wait)")
    p.add_argument("--wait", action="store_true",
                   help="start playing when a browser has connected to the live viewer")
    p.add_argument("--connect-timeout", dest="connect_timeout", type=number, default=None,
                   metavar="SEC", help="with --open or --wait: give up (exit 2) when no browser "
                   "has connected after SEC s (default: 60 with --open, none with --wait)")


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``mgddf replay TRAJ.npz``."""
    p = subparsers.add_parser("replay", help="replay a trajectory in Meshcat (or --html page)")
    p.add_argument("trajectory", help="a .npz file written by `mgddf run --out`")
    add_replay_args(p)
    p.set_defaults(func=_cmd_replay)
