"""Scene files: the static geometry of a robot's surroundings from a URDF or MJCF file.

``[scene] file = "room.urdf"`` (or ``.xml`` / ``.mjcf``, MuJoCo's format) in a task file adds
every collision geometry of the file as a fixed :class:`~mgddf_pin.step.limits.obstacles.Obstacle`
at its pose in the file's world frame, taken as the robot's root frame (the file's joints at
their neutral values). Boxes, spheres, capsules and cylinders keep their shapes; meshes are
loaded by coal from their files (``package://`` paths resolved against the file's folder).
Anything else is a :class:`~mgddf_pin.exceptions.TaskError` naming the geometry.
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
    try:
        if suffix == ".urdf":
            model = pin.buildModelFromUrdf(str(path))
            geom = pin.buildGeomFromUrdf(model, str(path), pin.GeometryType.COLLISION,
                                         package_dirs=[str(path.parent)])
        else:
            model = pin.buildModelFromMJCF(str(path))
            geom = pin.buildGeomFromMJCF(model, str(path), pin.GeometryType.COLLISION)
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
