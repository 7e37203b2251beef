"""A ``pin.Model``'s joints as the table of :mod:`mgddf_pin.maths.joint_placements` (the
compiled forward kinematics), when every joint is one that it computes."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from ..maths.joint_placements import (
    J_AXIS,
    J_IQ,
    J_KIND,
    J_PARENT,
    J_R,
    J_T,
    JOINT_WIDTH,
    REVOLUTE_AXIS,
    REVOLUTE_X,
    REVOLUTE_Y,
    REVOLUTE_Z,
)

_KINDS = {"JointModelRX": REVOLUTE_X, "JointModelRY": REVOLUTE_Y, "JointModelRZ": REVOLUTE_Z,
          "JointModelRevoluteUnaligned": REVOLUTE_AXIS}
KNOWN = frozenset(_KINDS)  # the Pinocchio joint models the table describes


def joint_table(model: pin.Model) -> np.ndarray | None:
    """The tree table (njoints, ``JOINT_WIDTH``) of ``model`` (each joint's kind, parent,
    coordinate index, placement in its parent and axis), or None when a joint is not a
    one-coordinate revolute joint (prismatic, continuous, spherical, free-flyer, mimic, ...):
    the caller then uses Pinocchio's ``forwardKinematics``."""
    out = np.zeros((model.njoints, JOINT_WIDTH))
    for j in range(1, model.njoints):
        joint = model.joints[j]
        kind = _KINDS.get(joint.shortname())
        if kind is None or joint.nq != 1 or joint.nv != 1:
            return None
        row = out[j]
        row[J_KIND], row[J_PARENT], row[J_IQ] = kind, model.parents[j], joint.idx_q
        M = model.jointPlacements[j]
        row[J_R:J_R + 9] = M.rotation.reshape(-1, order="F")
        row[J_T:J_T + 3] = M.translation
        if kind == REVOLUTE_AXIS:
            axis = np.asarray(joint.extract().axis, float).reshape(3)
            row[J_AXIS:J_AXIS + 3] = axis / np.linalg.norm(axis)
    return out
