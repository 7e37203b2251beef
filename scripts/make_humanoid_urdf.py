"""Generate ``robots/humanoid_upper_body.urdf``, the embedded 14-DOF humanoid upper body.

The left arm is written out joint by joint; the right arm is its mirror image through the
sagittal (x-z) plane, ``S = diag(1, -1, 1)``. A mirrored joint either keeps the sign of the
left joint's angle (axis ``-S a``) or flips it (axis ``S a``); two right joints also carry an
angle offset (elbow +90 deg, wrist roll -180 deg) so that the goal bands of the paper's
section V.A, which are written in the paper's own joint conventions, are mirror images of each
other on this robot.  Run it again after editing; the URDF is committed.

Collision geometry (``<collision>``, for the self-collision avoidance of
``mgddf_pin.step.limits.collision``; the kinematics, inertias and visuals do not depend on it): each
arm is a chain of capsules written as cylinders capped by spheres at the joints (shoulder sphere,
upper arm, elbow sphere, elbow and forearm cylinders, wrist sphere) and two spheres for the hand (a
box's flat faces make the distance non-smooth when two hands face each other: the velocity damper's
witness points then miss the corner that approaches); the torso is a box 6 cm narrower than its
visual (the shoulders sit on its edge: with the full width the upper arms would touch it in every
posture), the head a sphere, the pelvis a box.

    python scripts/make_humanoid_urdf.py            # writes robots/humanoid_upper_body.urdf
    python scripts/make_humanoid_urdf.py --check    # exit 1 if the committed file is stale
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

S = np.diag([1.0, -1.0, 1.0])
DEG = math.pi / 180.0


def rot(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation matrix about a unit ``axis`` by ``angle`` [rad] (Rodrigues)."""
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


def rpy_of(r: np.ndarray) -> tuple[float, float, float]:
    """URDF roll-pitch-yaw of a rotation matrix (R = Rz(y) Ry(p) Rx(r))."""
    pitch = math.atan2(-r[2, 0], math.hypot(r[0, 0], r[1, 0]))
    if abs(math.cos(pitch)) < 1e-9:
        return (math.atan2(-r[1, 2], r[1, 1]), pitch, 0.0)
    return (math.atan2(r[2, 1], r[2, 2]), pitch, math.atan2(r[1, 0], r[0, 0]))


def inertia_box(m: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    return (m * (y * y + z * z) / 12, m * (x * x + z * z) / 12, m * (x * x + y * y) / 12)


def inertia_cylinder(m: float, r: float, h: float) -> tuple[float, float, float]:
    side = m * (3 * r * r + h * h) / 12
    return (side, side, m * r * r / 2)


def inertia_sphere(m: float, r: float) -> tuple[float, float, float]:
    i = 2 * m * r * r / 5
    return (i, i, i)


def fmt(v) -> str:
    return " ".join(f"{float(x):.9g}" for x in v)


# --- left arm, in the torso frame: x forward, y left, z up; zero posture = arm hanging down ---
# (name, parent-origin xyz, axis, limits deg, velocity rad/s, effort Nm, offset deg,
#  right arm: keeps the angle's sign?, right extra offset deg, child link spec)
# Offsets: the joint angle q maps to the physical angle q - offset (none on the left arm; the
# goal gesture of the paper bends the wrists, q6 = 60, q7 = 55 deg).
LEFT = [
    ("shoulder_roll", (0.0, 0.20, 0.45), (1, 0, 0), (-20, 100), 2.5, 60, 0, False, 0,
     ("sphere", 0.5, 0.055, (0, 0, 0))),
    ("shoulder_pitch", (0.0, 0.0, 0.0), (0, 1, 0), (-170, 60), 2.5, 60, 0, False, 0,
     ("sphere", 0.5, 0.05, (0, 0, 0))),
    ("shoulder_yaw", (0.0, 0.0, 0.0), (0, 0, -1), (-90, 90), 2.5, 40, 0, False, 0,
     ("cylinder", 2.0, (0.045, 0.28), (0, 0, -0.14))),
    ("elbow", (0.0, 0.0, -0.28), (0, -1, 0), (-5, 145), 3.0, 40, 0, True, 90,
     ("cylinder", 0.7, (0.04, 0.10), (0, 0, -0.05))),
    ("wrist_yaw", (0.0, 0.0, -0.10), (0, 0, 1), (-150, 90), 3.5, 15, 0, True, 0,
     ("cylinder", 0.6, (0.035, 0.15), (0, 0, -0.075))),
    ("wrist_pitch", (0.0, 0.0, -0.15), (0, 1, 0), (10, 110), 3.5, 10, 0, True, 0,
     ("sphere", 0.15, 0.03, (0, 0, 0))),
    ("wrist_roll", (0.0, 0.0, 0.0), (1, 0, 0), (10, 100), 3.5, 10, 0, True, -180,
     ("box", 0.4, (0.03, 0.08, 0.10), (0, 0, -0.06))),
]
HAND_OFFSET = (0.0, 0.0, -0.09)  # palm centre in the last wrist link [m]

# collision geometry per left-arm link: (kind, dims, origin xyz) in the link frame, mirrored for
# the right arm; capsules are cylinders capped by spheres at the joints; [] = none (a link
# covered by its neighbour's sphere)
COLLISION = {
    "shoulder_roll": [("sphere", 0.055, (0, 0, 0))],
    "shoulder_pitch": [],
    "shoulder_yaw": [("cylinder", (0.045, 0.28), (0, 0, -0.14)),
                     ("sphere", 0.045, (0, 0, -0.28))],
    "elbow": [("cylinder", (0.04, 0.10), (0, 0, -0.05))],
    "wrist_yaw": [("cylinder", (0.035, 0.15), (0, 0, -0.075)),
                  ("sphere", 0.035, (0, 0, -0.15))],
    "wrist_pitch": [],
    "wrist_roll": [("sphere", 0.04, (0, 0, -0.03)), ("sphere", 0.04, (0, 0, -0.07))],
    "torso": [("box", (0.20, 0.26, 0.48), (0, 0, 0.25))],
}


def geometry_xml(kind: str, dims) -> str:
    if kind == "sphere":
        return f'<sphere radius="{dims}"/>'
    if kind == "cylinder":
        return f'<cylinder radius="{dims[0]}" length="{dims[1]}"/>'
    return f'<box size="{fmt(dims)}"/>'


def collision_xml(collision) -> str:
    return "".join(f"""    <collision>
      <origin xyz="{fmt(xyz)}" rpy="0 0 0"/>
      <geometry>{geometry_xml(kind, dims)}</geometry>
    </collision>
""" for kind, dims, xyz in collision)


def link_xml(name: str, spec, colour: str, collision=None) -> str:
    """A link; ``collision``: its (kind, dims, xyz) collision elements (default: the visual)."""
    kind, mass, dims, com = spec
    if kind == "sphere":
        geom, inertia = f'<sphere radius="{dims}"/>', inertia_sphere(mass, dims)
    elif kind == "cylinder":
        geom, inertia = (f'<cylinder radius="{dims[0]}" length="{dims[1]}"/>',
                         inertia_cylinder(mass, *dims))
    else:
        geom, inertia = f'<box size="{fmt(dims)}"/>', inertia_box(mass, *dims)
    collision = [(kind, dims, com)] if collision is None else collision
    return f"""  <link name="{name}">
    <inertial>
      <origin xyz="{fmt(com)}" rpy="0 0 0"/>
      <mass value="{mass}"/>
      <inertia ixx="{inertia[0]:.6g}" ixy="0" ixz="0" iyy="{inertia[1]:.6g}" iyz="0"
               izz="{inertia[2]:.6g}"/>
    </inertial>
    <visual>
      <origin xyz="{fmt(com)}" rpy="0 0 0"/>
      <geometry>{geom}</geometry>
      <material name="{colour}"/>
    </visual>
{collision_xml(collision)}  </link>
"""


def joint_xml(name, parent, child, xyz, rotation, axis, limits_rad, vel, effort) -> str:
    lo, hi = limits_rad
    return f"""  <joint name="{name}" type="revolute">
    <parent link="{parent}"/>
    <child link="{child}"/>
    <origin xyz="{fmt(xyz)}" rpy="{fmt(rpy_of(rotation))}"/>
    <axis xyz="{fmt(axis)}"/>
    <limit lower="{lo:.9g}" upper="{hi:.9g}" velocity="{vel}" effort="{effort}"/>
  </joint>
"""


def arm_xml(side: str) -> str:
    out, parent = [], "torso"
    for name, xyz, axis, lim, vel, eff, off, same, extra, spec in LEFT:
        axis = np.asarray(axis, float)
        # left: origin rotation R(a, -offset) so that physical angle = q - offset
        r0 = rot(axis, -off * DEG)
        lo, hi = lim[0] * DEG, lim[1] * DEG
        xyz = np.asarray(xyz, float)
        if side == "R":
            r0 = S @ r0 @ S
            xyz = S @ xyz
            if same:
                axis = -S @ axis
                r0 = r0 @ rot(axis, -extra * DEG)
                lo, hi = lo + extra * DEG, hi + extra * DEG
            else:
                axis = S @ axis
                lo, hi = -hi, -lo
        jname, child = f"{side}_{name}", f"{side}_{name}_link"
        out.append(joint_xml(jname, parent, child, xyz, r0, axis, (lo, hi), vel, eff))
        colour = "arm_left" if side == "L" else "arm_right"
        com = spec[3] if side == "L" else tuple(S @ np.asarray(spec[3], float))
        coll = [(k, d, xyz if side == "L" else tuple(S @ np.asarray(xyz, float)))
                for k, d, xyz in COLLISION[name]]
        out.append(link_xml(child, (spec[0], spec[1], spec[2], com), colour, coll))
        parent = child
    hand = np.asarray(HAND_OFFSET) if side == "L" else S @ np.asarray(HAND_OFFSET)
    out.append(f"""  <joint name="{side}_hand_joint" type="fixed">
    <parent link="{parent}"/>
    <child link="{side}_hand"/>
    <origin xyz="{fmt(hand)}" rpy="0 0 0"/>
  </joint>
  <link name="{side}_hand"/>
""")
    return "".join(out)


def urdf() -> str:
    head = f"""<?xml version="1.0"?>
<!-- Generated by scripts/make_humanoid_urdf.py: a human-sized humanoid upper body with two
     7-DOF arms (shoulder roll/pitch/yaw, elbow, wrist yaw/pitch/roll), joints 1-7 left and
     8-14 right as in the MGDDF paper. Do not edit by hand. -->
<robot name="mgddf_humanoid">
  <material name="body"><color rgba="0.75 0.75 0.78 1"/></material>
  <material name="arm_left"><color rgba="0.20 0.45 0.80 1"/></material>
  <material name="arm_right"><color rgba="0.85 0.35 0.20 1"/></material>
  <material name="head"><color rgba="0.95 0.85 0.70 1"/></material>
{link_xml("pelvis", ("box", 10.0, (0.22, 0.34, 0.15), (0, 0, -0.075)), "body")}
  <joint name="torso_yaw" type="revolute">
    <parent link="pelvis"/>
    <child link="torso"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="{-45 * DEG:.9g}" upper="{45 * DEG:.9g}" velocity="1.0" effort="150"/>
  </joint>
{link_xml("torso", ("box", 20.0, (0.20, 0.32, 0.48), (0, 0, 0.25)), "body", COLLISION["torso"])}
  <joint name="head_yaw" type="revolute">
    <parent link="torso"/>
    <child link="head"/>
    <origin xyz="0 0 0.52" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="{-80 * DEG:.9g}" upper="{80 * DEG:.9g}" velocity="2.0" effort="10"/>
  </joint>
{link_xml("head", ("sphere", 4.0, 0.10, (0, 0, 0.13)), "head")}
"""
    return head + arm_xml("L") + arm_xml("R") + "</robot>\n"


def main(argv: list[str] | None = None) -> int:
    import argparse

    default = Path(__file__).resolve().parents[1] / "robots" / "humanoid_upper_body.urdf"
    p = argparse.ArgumentParser(prog="make_humanoid_urdf.py",
                                description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=default,
                   help=f"the URDF to write (default {default.relative_to(default.parents[1])})")
    p.add_argument("--check", action="store_true",
                   help="write nothing; exit 1 if the file differs from what this script makes")
    args = p.parse_args(argv)
    text = urdf()
    if args.check:
        same = args.out.is_file() and args.out.read_text() == text
        print(f"{args.out} is {'up to date' if same else 'out of date'}")
        return 0 if same else 1
    args.out.write_text(text)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
