"""Scene files: the static geometry of a robot's surroundings from a URDF or MJCF file.

``[scene] file = "room.urdf"`` (or ``.xml`` / ``.mjcf``, MuJoCo's format) in a task file adds
every collision geometry of the file as a fixed :class:`~mgddf_pin.step.limits.obstacles.Obstacle`
at its pose in the file's world frame, taken as the robot's root frame (the file's joints at
their neutral values). Boxes, spheres, capsules and cylinders keep their shapes; a URDF's
meshes are loaded by coal from their files (``package://`` paths resolved against the file's
folder). A URDF is read by Pinocchio; an MJCF file by MuJoCo (the ``[sim]`` extra: Pinocchio
4.1's MJCF reader drops the position of a body without a joint), at ``qpos0``; its planes (an
infinite floor) are left out, its meshes are refused (give them as ``[[obstacle]]`` with
``shape = "mesh"``). Anything else is a :class:`~mgddf_pin.exceptions.TaskError` naming the
geometry.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin

from ..exceptions import MGDDFError, TaskError
from ..step.limits.obstacles import Obstacle

SCENE_SUFFIXES = (".urdf", ".xml", ".mjcf")


def load_scene(path: str | Path, source: str = "<task>") -> list[Obstacle]:
    """The obstacles of the scene file ``path`` (URDF or MJCF, module doc)."""
    path = Path(path)
    if not path.is_file():
        raise TaskError(f"{source}: scene.file {str(path)!r} does not exist; give a URDF or "
                        f"MJCF file of the scene (relative to the task file)")
    suffix = path.suffix.lower()
    if suffix not in SCENE_SUFFIXES:
        raise TaskError(f"{source}: scene.file {str(path)!r} is neither URDF nor MJCF; give a "
                        f"{', '.join(SCENE_SUFFIXES)} file")
    if suffix != ".urdf":
        return _load_mjcf(path, source)
    try:
        model = pin.buildModelFromUrdf(str(path))
        geom = pin.buildGeomFromUrdf(model, str(path), pin.GeometryType.COLLISION,
                                     package_dirs=[str(path.parent)])
    except (RuntimeError, ValueError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise TaskError(f"{source}: scene.file {str(path)!r} cannot be read ({first}); check "
                        f"the file") from None
    data = model.createData()
    gdata = pin.GeometryData(geom)
    pin.forwardKinematics(model, data, pin.neutral(model))
    pin.updateGeometryPlacements(model, data, geom, gdata)
    out = []
    for i, o in enumerate(geom.geometryObjects):
        M = gdata.oMg[i]
        rpy = pin.rpy.matrixToRpy(M.rotation)
        kind = type(o.geometry).__name__
        g = o.geometry
        try:
            if kind == "Box":
                ob = Obstacle(o.name, "box", 2 * np.asarray(g.halfSide), M.translation, rpy)
            elif kind == "Sphere":
                ob = Obstacle(o.name, "sphere", [g.radius], M.translation, rpy)
            elif kind in ("Capsule", "Cylinder"):
                ob = Obstacle(o.name, kind.lower(), [g.radius, 2 * g.halfLength],
                              M.translation, rpy)
            elif o.meshPath:
                ob = Obstacle(o.name, "mesh", np.asarray(o.meshScale), M.translation, rpy,
                              file=o.meshPath)
            else:
                raise TaskError(f"{source}: scene geometry {o.name!r} of {str(path)!r} is a "
                                f"{kind}; give boxes, spheres, capsules, cylinders or meshes")
        except MGDDFError as exc:
            if isinstance(exc, TaskError):
                raise
            raise TaskError(f"{source}: scene.file {str(path)!r}: {exc}") from None
        out.append(ob)
    return out


def _load_mjcf(path: Path, source: str) -> list[Obstacle]:
    """The geoms of the MJCF file ``path`` as obstacles, read by MuJoCo (module doc)."""
    try:
        import mujoco
    except ImportError:
        raise TaskError(f"{source}: scene.file {str(path)!r} is MJCF, which needs MuJoCo; "
                        f"install it with: pip install 'mgddf_pin[sim]' (or give a URDF)"
                        ) from None
    try:
        model = mujoco.MjModel.from_xml_path(str(path))
    except ValueError as exc:
        first = " ".join(str(exc).split())[:200]
        raise TaskError(f"{source}: scene.file {str(path)!r} cannot be read ({first}); check "
                        f"the file") from None
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    kinds = mujoco.mjtGeom
    out = []
    for g in range(model.ngeom):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom_{g}"
        kind, size = int(model.geom_type[g]), np.asarray(model.geom_size[g], float)
        p, R = np.array(data.geom_xpos[g]), np.array(data.geom_xmat[g]).reshape(3, 3)
        rpy = pin.rpy.matrixToRpy(R)
        if kind == kinds.mjGEOM_PLANE:
            continue
        try:
            if kind == kinds.mjGEOM_BOX:
                out.append(Obstacle(name, "box", 2 * size, p, rpy))
            elif kind == kinds.mjGEOM_SPHERE:
                out.append(Obstacle(name, "sphere", [size[0]], p, rpy))
            elif kind in (kinds.mjGEOM_CAPSULE, kinds.mjGEOM_CYLINDER):
                shape = "capsule" if kind == kinds.mjGEOM_CAPSULE else "cylinder"
                out.append(Obstacle(name, shape, [size[0], 2 * size[1]], p, rpy))
            else:
                raise TaskError(f"{source}: scene geometry {name!r} of {str(path)!r} is a "
                                f"{mujoco.mjtGeom(kind).name}; give boxes, spheres, capsules "
                                f"or cylinders (a mesh as an [[obstacle]] with shape = "
                                f"\"mesh\")")
        except MGDDFError as exc:
            if isinstance(exc, TaskError):
                raise
            raise TaskError(f"{source}: scene.file {str(path)!r}: {exc}") from None
    return out
