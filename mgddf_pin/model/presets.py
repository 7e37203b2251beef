"""example-robot-data helper: find its URDFs, resolve a robot by name, mesh package dirs.

example-robot-data 6 ships no Python loader; its files sit under
``<site-packages>/cmeel.prefix/share/example-robot-data/robots/``. Meshes are referenced as
``package://example-robot-data/robots/...``, so the package dir to hand to Pinocchio is
``.../cmeel.prefix/share``.

Presets (``PRESETS``) give the hand frames and locked-joint values of the dual-arm robots
this package is tested on; any other URDF of example-robot-data resolves by its file stem
(e.g. ``ur5_robot``), with the hand frames to be given by the user.
"""

from __future__ import annotations

import importlib.metadata
import sysconfig
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path

from ..checks.names import close_matches
from ..exceptions import RobotModelError
from .robot import DualArm

_SUBDIR = Path("share") / "example-robot-data" / "robots"


@dataclass(frozen=True)
class RobotPreset:
    """A dual-arm robot of example-robot-data.

    urdf: path of the URDF relative to the ``robots/`` folder. left_frame, right_frame: hand
    frames. posture: joint name -> value [rad or m] (locked joints; arm joints: start values).
    """

    urdf: str
    left_frame: str
    right_frame: str
    posture: dict[str, float] = field(default_factory=dict)
    description: str = ""


PRESETS: dict[str, RobotPreset] = {
    # Locked: every joint not on one arm only (legs, torso, head, grippers), at the values below
    # or neutral. Arm values: a start posture with the elbows bent and the hands in front of the
    # chest (the neutral posture has straight, singular arms); override them with --posture.
    # Talos's torso (torso_1_joint yaw, torso_2_joint pitch) can be controlled too:
    # load("talos", torso="auto") or --torso auto (then its posture values are start values).
    "talos": RobotPreset(
        "talos_data/robots/talos_reduced.urdf", "gripper_left_base_link",
        "gripper_right_base_link",
        {"torso_1_joint": 0.0, "torso_2_joint": 0.0,
         "arm_left_2_joint": 0.3, "arm_left_4_joint": -1.6,
         "arm_right_2_joint": -0.3, "arm_right_4_joint": -1.6},
        "PAL Talos (reduced), 2 x 7 arm joints, torso locked"),
    "baxter": RobotPreset(
        "baxter_description/urdf/baxter.urdf", "left_gripper", "right_gripper",
        {"head_pan": 0.0,
         "left_s0": -0.4, "left_s1": -0.5, "left_e1": 1.8, "left_w1": 0.3,
         "right_s0": 0.4, "right_s1": -0.5, "right_e1": 1.8, "right_w1": 0.3},
        "Rethink Baxter, 2 x 7 arm joints, head locked"),
    "romeo": RobotPreset(
        "romeo_description/urdf/romeo_small.urdf", "l_wrist", "r_wrist",
        {"TrunkYaw": 0.0,
         "LShoulderPitch": 0.3, "LShoulderYaw": 0.2, "LElbowRoll": -0.5, "LElbowYaw": -1.2,
         "RShoulderPitch": 0.3, "RShoulderYaw": -0.2, "RElbowRoll": 0.5, "RElbowYaw": 1.2},
        "Aldebaran Romeo (small), 2 x 7 arm joints, trunk, legs and head locked"),
}


@dataclass(frozen=True)
class ResolvedRobot:
    """A robot name resolved to files: URDF path, frames (None if unknown), locked posture."""

    name: str
    urdf: Path
    left_frame: str | None
    right_frame: str | None
    posture: dict[str, float]
    package_dirs: list[Path]


@cache
def prefix() -> Path | None:
    """The ``cmeel.prefix`` folder holding example-robot-data, or None if it is not installed."""
    candidates = []
    try:
        dist = importlib.metadata.distribution("example-robot-data")
        candidates.append(Path(str(dist.locate_file("cmeel.prefix"))))
    except importlib.metadata.PackageNotFoundError:
        pass
    for key in ("purelib", "platlib"):
        candidates.append(Path(sysconfig.get_paths()[key]) / "cmeel.prefix")
    for c in candidates:
        if (c / _SUBDIR).is_dir():
            return c
    return None


def robots_dir() -> Path:
    """The ``example-robot-data/robots`` folder; :class:`.RobotModelError` if not installed."""
    p = prefix()
    if p is None:
        raise RobotModelError(
            "example-robot-data is not installed (no cmeel.prefix/share/example-robot-data); "
            "install it with `pip install example-robot-data` or give --urdf PATH")
    return p / _SUBDIR


def package_dirs() -> list[Path]:
    """Folders that resolve example-robot-data's ``package://`` mesh paths (empty if absent)."""
    p = prefix()
    return [p / "share"] if p is not None else []


def list_urdfs() -> dict[str, Path]:
    """Every URDF of example-robot-data: file stem -> path, sorted by stem."""
    root = robots_dir()
    return {u.stem: u for u in sorted(root.rglob("*.urdf"), key=lambda u: u.stem)}


def names() -> list[str]:
    """Names :func:`resolve` accepts: the presets, then every URDF stem."""
    return list(PRESETS) + [s for s in list_urdfs() if s not in PRESETS]


def resolve(name: str) -> ResolvedRobot:
    """A preset (``talos``, ``baxter``, ``romeo``) or an example-robot-data URDF stem."""
    key = name.strip()
    root = robots_dir()
    if key.lower() in PRESETS:
        pre = PRESETS[key.lower()]
        urdf = root / pre.urdf
        if not urdf.is_file():
            raise RobotModelError(f"robot {name!r}: {urdf} is missing from example-robot-data; "
                                  f"reinstall example-robot-data or give --urdf PATH")
        return ResolvedRobot(key.lower(), urdf, pre.left_frame, pre.right_frame,
                             dict(pre.posture), package_dirs())
    urdfs = list_urdfs()
    stem = key[:-5] if key.endswith(".urdf") else key
    if stem in urdfs:
        return ResolvedRobot(stem, urdfs[stem], None, None, {}, package_dirs())
    options = list(PRESETS) + list(urdfs)
    close = close_matches(key, options)
    raise RobotModelError(
        f"unknown robot {name!r}; presets: {', '.join(PRESETS)}"
        + (f"; close names: {', '.join(close)}" if close else "")
        + "; or give a URDF path with --urdf")


def load(name: str, torso: str | list[str] | None = "off",
         posture: dict[str, float] | None = None) -> DualArm:
    """The :class:`.DualArm` of robot ``name`` (a preset, or a URDF stem with its frames known
    only to presets): its frames, its posture updated by ``posture`` [rad or m], and ``torso``
    (``"off"`` default, ``"auto"`` or joint names: :class:`.DualArm`'s shared joints)."""
    res = resolve(name)
    if res.left_frame is None or res.right_frame is None:
        raise RobotModelError(f"robot {name!r} is not a preset ({', '.join(PRESETS)}): build it "
                              f"with DualArm(urdf, left_frame, right_frame)")
    return DualArm(res.urdf, res.left_frame, res.right_frame,
                   posture={**res.posture, **(posture or {})}, package_dirs=res.package_dirs,
                   torso=torso)
