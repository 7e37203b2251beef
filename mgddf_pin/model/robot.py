"""The dual-arm robot model: a URDF loaded with Pinocchio and reduced to the controlled joints.

The arm joints are those on each hand frame's path to the root that the other path does not
share. The *torso* joints (``torso=``: ``"off"``, the default, ``"auto"`` or a list of names)
are shared ones, on both hands' paths between the root and the arms' branching point (a torso,
waist or trunk), that the step controls too: ``"auto"`` takes every actuated (1-DOF, not mimic)
joint on both paths. Every other joint (head, legs, grippers, a floating base, and the torso when
off) is locked at a reference posture, by default its neutral value clipped into its limits.
The controlled joint vector is ordered torso (root to arms), left arm (root to hand), right arm
-- Pinocchio's own order (parents first) when its model lists the left arm before the right
(Talos, Romeo, Baxter), so the fused step reads its Jacobian as it is -- and
:attr:`DualArm.joint_names` gives that order; ``DualArm.torso_idx``, ``left_idx``,
``right_idx`` index it. A torso joint is in both hands' Jacobian rows; every limit of the step
(URDF position and velocity, the gesture band, the margins, the acceleration limit) covers it as
it covers an arm joint.

Joint coordinates ``q`` of this module are one number per controlled joint [rad, or m for
prismatic joints], so that ``q + dt * qd`` is the Euler step. For a continuous joint
(Pinocchio stores ``cos, sin``) the angle is converted by :meth:`DualArm.configuration`.

Joint kinds: revolute and prismatic (URDF limits), continuous (no position limit: ``q_min/q_max``
are ``-inf/+inf``, the velocity limit holds), mimic joints (loaded with Pinocchio's mimic
support: a mimic joint follows its primary joint and is not a decision variable; it is locked
with its primary, and its URDF limits, mapped through ``multiplier``/``offset``, tighten the
primary's), a fixed root or any Pinocchio root joint (e.g. a free flyer), which is locked.
A URDF velocity limit that is missing or 0 becomes ``DEFAULT_VELOCITY_LIMIT`` with a warning.
"""

from __future__ import annotations

import math
import os
import tempfile
import warnings
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pinocchio as pin

from ..checks.names import close_names
from ..exceptions import ControllerUseError, FrameError, JointError, RobotModelError

DEFAULT_VELOCITY_LIMIT = 2.0  # [rad/s or m/s] for joints whose URDF gives none (or 0)
START_MARGIN = 0.1  # default start posture: neutral clipped into the middle 80% of each range
# robots/ sits beside the package in a checkout and inside it in an installed wheel
_HERE = Path(__file__).resolve().parent.parent  # the package's folder (this is model/robot.py)
ROBOTS_DIR = _HERE / "robots" if (_HERE / "robots").is_dir() else _HERE.parent / "robots"


def _close(name: str, options: Sequence[str], what: str = "names") -> str:
    """``close frames: ...`` or ``none of the N frames is close``
    (:func:`mgddf_pin.checks.names.close_names`)."""
    return close_names(name, options, what)


class StepSlot(list):
    """A robot's one stepping slot (its Pinocchio ``data`` serves one step at a time): a list
    that holds one token while the slot is free.

    ``slot.pop()`` takes the token (``IndexError``: another thread holds it) and
    ``slot.append(True)`` gives it back. Each is one C call on the list, atomic under the GIL
    (and under free-threaded CPython's per-object lock), so two threads cannot both take it:
    a non-blocking mutex at ~0.1 us a step, where a ``threading.Lock``'s ``acquire(False)``
    and ``release`` cost ~0.7 us in the step (measured on the ball catch). ``with slot:``
    takes it for a block, raising :class:`.ControllerUseError` when it is held.
    """

    def __init__(self) -> None:
        super().__init__((True,))

    def __enter__(self) -> StepSlot:
        try:
            self.pop()
        except IndexError:
            raise ControllerUseError(
                "another thread is stepping a controller on this robot (DualArm) right now; "
                "give each thread its own DualArm and Controller") from None
        return self

    def __exit__(self, *exc: object) -> None:
        self.append(True)


class DualArm:
    """A dual-arm robot reduced to its arm joints (and, optionally, its torso joints).

    Parameters
    ----------
    urdf : str or Path
        The URDF file.
    left_frame, right_frame : str
        The two hand frames (any Pinocchio frame: link, joint or fixed-joint frame).
    posture : Mapping[str, float], optional
        Joint name -> value [rad or m], for locked joints (their locked value) and for arm
        joints (nothing: the start posture is given to the planner); unknown names are errors.
    package_dirs : sequence of str or Path
        Folders to resolve ``package://`` mesh paths (visuals only).
    root_joint : pinocchio.JointModel, optional
        A Pinocchio root joint, e.g. ``pin.JointModelFreeFlyer()``; it is locked.
    torso : str or sequence of str
        The shared joints the step controls besides the arms (module doc): ``"off"``
        (default, or None / empty: locked), ``"auto"`` (every actuated joint on both hands'
        paths to the root) or their names (each on both paths; kept in root-to-arms order).

    Attributes
    ----------
    model, data
        The reduced Pinocchio model (the controlled joints only) and its data.
    joint_names : list of str
        The n controlled joint names: torso, then left arm, then right arm.
    n_left, n_right, n_torso : int
        The number of joints of each arm and of the torso (``n = n_torso + n_left + n_right``).
    torso_names : list of str
        The torso joints (empty when off).
    torso_idx, left_idx, right_idx : numpy.ndarray
        Their indices (int) in ``joint_names`` / ``q``.
    q_min, q_max : numpy.ndarray
        Position limits (n,) [rad or m], ``-inf/+inf`` for continuous joints.
    qd_max : numpy.ndarray
        Velocity limits (n,) [rad/s or m/s]; the box is ``[-qd_max, qd_max]``.
    """

    def __init__(
        self,
        urdf: str | Path,
        left_frame: str,
        right_frame: str,
        posture: Mapping[str, float] | None = None,
        package_dirs: Sequence[str | Path] = (),
        root_joint: pin.JointModel | None = None,
        torso: str | Sequence[str] | None = "off",
    ) -> None:
        self.urdf_path = Path(urdf)
        self.left_frame, self.right_frame = left_frame, right_frame
        self.package_dirs = [str(p) for p in package_dirs]
        self.full_model = self._load(self.urdf_path, root_joint)
        fm = self.full_model
        for frame in (left_frame, right_frame):
            if not fm.existFrame(frame):
                names = [f.name for f in fm.frames]
                raise FrameError(
                    f"unknown frame {frame!r} in {self.urdf_path.name}; "
                    f"{_close(frame, names, 'frames')}")
        self._check_chains(fm, left_frame, right_frame)
        # a mimic joint (Pinocchio mimic support) has nv = 0 and follows its primary joint
        primary = self._mimic_primaries(fm)
        path_l = self._path_to_root(fm, left_frame)
        path_r = self._path_to_root(fm, right_frame)
        arm_l = [j for j in path_l if j not in path_r and j not in primary]
        arm_r = [j for j in path_r if j not in path_l and j not in primary]
        if not arm_l and not arm_r:
            raise RobotModelError(
                f"frames {left_frame!r} and {right_frame!r} are on the same chain (or the same "
                f"body): no joint moves one hand and not the other; pick one frame per arm")
        for side, frame, arm in (("left", left_frame, arm_l), ("right", right_frame, arm_r)):
            if not arm:
                raise RobotModelError(
                    f"the {side} arm (frame {frame!r}) has no movable joint of its own; pick a "
                    f"hand frame below the arms' branching point")
            for j in arm:
                if fm.joints[j].nv != 1:
                    raise RobotModelError(
                        f"joint {fm.names[j]!r} on the {side} arm has {fm.joints[j].nv} degrees "
                        f"of freedom; only 1-DOF joints (revolute, continuous, prismatic) are "
                        f"supported in an arm")
        shared = self._torso_joints(fm, torso, path_l, path_r, primary)
        self.posture = {str(k): v for k, v in (posture or {}).items()}
        self.reference_configuration = self._reference(fm, self.posture,
                                                       shared + arm_l + arm_r)
        arm_set = set(shared + arm_l + arm_r)
        # a mimic joint is kept iff its primary is kept (it moves with it)
        locked = [j for j in range(1, fm.njoints)
                  if j not in arm_set and primary.get(j) not in arm_set]
        self.locked_joint_ids = locked
        self.model = (pin.buildReducedModel(fm, locked, self.reference_configuration)
                      if locked else fm.copy())
        self.data = self.model.createData()
        m = self.model
        names_l = [fm.names[j] for j in arm_l]
        names_r = [fm.names[j] for j in arm_r]
        self.torso_names: list[str] = [fm.names[j] for j in shared]
        self.joint_names: list[str] = self.torso_names + names_l + names_r
        self.n_torso, self.n_left, self.n_right = len(shared), len(names_l), len(names_r)
        self.n = len(self.joint_names)
        nt, nl = self.n_torso, self.n_left
        self.torso_idx = np.arange(nt)
        self.left_idx = np.arange(nt, nt + nl)
        self.right_idx = np.arange(nt + nl, self.n)
        jids = [m.getJointId(name) for name in self.joint_names]
        self._idx_v = np.array([m.joints[j].idx_v for j in jids])
        self._idx_q = np.array([m.joints[j].idx_q for j in jids])
        self._nq = np.array([m.joints[j].nq for j in jids])
        self._identity = (m.nq == m.nv == self.n
                          and np.array_equal(self._idx_v, np.arange(self.n)))
        # ... and data.J has one column per arm joint (no mimic joint's extra columns): the
        # hands' Jacobians can be read from it (kinematics_into, compiled.fused)
        self.plain_jacobian = self._identity and self.data.J.shape == (6, self.n)
        self.continuous = self._nq == 2
        self.q_min = np.where(self.continuous, -np.inf, m.lowerPositionLimit[self._idx_q])
        self.q_max = np.where(self.continuous, np.inf, m.upperPositionLimit[self._idx_q])
        vel = np.array(m.velocityLimit[self._idx_v], float)
        bad = ~np.isfinite(vel) | (vel <= 0)
        if bad.any():
            warnings.warn(
                f"joints {[self.joint_names[i] for i in np.flatnonzero(bad)]} have no (or a zero) "
                f"URDF velocity limit; using {DEFAULT_VELOCITY_LIMIT} per second", stacklevel=2)
            vel[bad] = DEFAULT_VELOCITY_LIMIT
        self.qd_max = vel
        self.mimics = self._apply_mimic_limits(fm, primary, arm_set)
        for i, name in enumerate(self.joint_names):
            if not self.continuous[i] and not self.q_min[i] < self.q_max[i]:
                raise RobotModelError(
                    f"joint {name!r} has position limits [{self.q_min[i]}, {self.q_max[i]}]: "
                    f"give it lower < upper in the URDF (or make it continuous)")
        self.left_frame_id = m.getFrameId(left_frame)
        self.right_frame_id = m.getFrameId(right_frame)
        self._q_pin = pin.neutral(m)
        # held by Controller.step while it uses ``data``: a second thread stepping a controller
        # on this robot at the same time is refused (ControllerUseError), not a data race
        self.step_slot = StepSlot()

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        del state["step_slot"]  # the slot is not copied: the copy gets its own
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.step_slot = StepSlot()

    # ---------------------------------------------------------------- loading
    @staticmethod
    def _load(urdf: Path, root_joint: pin.JointModel | None) -> pin.Model:
        if not urdf.is_file():
            raise RobotModelError(f"URDF file {str(urdf)!r} does not exist; check the path")
        try:
            root = ET.parse(urdf).getroot()
        except ET.ParseError as exc:
            raise RobotModelError(
                f"URDF {str(urdf)!r} is not well-formed XML ({exc}); fix the file") from exc
        if root.tag != "robot":
            raise RobotModelError(
                f"URDF {str(urdf)!r} has root element <{root.tag}>, not <robot>; give a URDF file")
        _check_urdf_numbers(root, urdf)
        args: tuple = (str(urdf),) if root_joint is None else (str(urdf), root_joint)
        with _captured_stderr() as err:
            try:
                model = pin.buildModelFromUrdf(*args, mimic=True)
                exc = None
            except (RuntimeError, ValueError) as e:
                model, exc = None, e
        if exc is not None or model is None:
            lines = [ln.strip() for ln in err.text().splitlines()
                     if ln.strip() and not ln.strip().startswith("at line")]
            why = next((ln.removeprefix("Error:").strip() for ln in lines
                        if "not initialized" not in ln), None)
            why = why or (str(exc).strip().splitlines() or [type(exc).__name__])[0]
            raise RobotModelError(
                f"URDF {str(urdf)!r} does not parse ({why}); check that it is valid URDF"
            ) from exc
        return model

    @staticmethod
    def _check_chains(fm: pin.Model, left: str, right: str) -> None:
        """Refuse two hand frames of which one lies on the other's chain to the root."""
        ids = {side: fm.getFrameId(name) for side, name in (("left", left), ("right", right))}

        def ancestors(f: int) -> set[int]:
            out = set()
            while True:
                out.add(f)
                parent = fm.frames[f].parentFrame
                if parent == f or parent >= fm.nframes or fm.frames[f].name == "universe":
                    return out
                f = parent

        for a, b in (("left", "right"), ("right", "left")):
            if ids[a] in ancestors(ids[b]):
                na, nb = (left, right) if a == "left" else (right, left)
                raise RobotModelError(
                    f"frames {left!r} and {right!r} are on the same chain: {na!r} lies between "
                    f"the root and {nb!r}, so no joint moves the {a} hand alone; pick one "
                    f"frame per arm (e.g. each gripper or wrist link)")

    @staticmethod
    def _mimic_primaries(fm: pin.Model) -> dict[int, int]:
        """Mimic joint id -> id of the joint it follows (same ``idx_q``, ``nv = 1``)."""
        out = {}
        for j in range(1, fm.njoints):
            if fm.joints[j].shortname() != "JointModelMimic":
                continue
            for k in range(1, fm.njoints):
                if fm.joints[k].nv > 0 and fm.joints[k].idx_q == fm.joints[j].idx_q:
                    out[j] = k
                    break
        return out

    def _apply_mimic_limits(self, fm: pin.Model, primary: dict[int, int],
                            arm_set: set[int]) -> dict[str, tuple[str, float, float]]:
        """Tighten an arm joint's limits by those of the mimic joints that follow it.

        Returns mimic name -> (primary name, multiplier, offset) for the kept mimic joints.
        """
        kept = {fm.names[j]: fm.names[k] for j, k in primary.items() if k in arm_set}
        if not kept:
            return {}
        out = {}
        root = ET.parse(self.urdf_path).getroot()
        for el in root.iter("joint"):
            name = el.get("name")
            mim, lim = el.find("mimic"), el.find("limit")
            if name not in kept or mim is None:
                continue
            s, o = float(mim.get("multiplier", 1.0)), float(mim.get("offset", 0.0))
            out[name] = (kept[name], s, o)
            i = self.joint_names.index(kept[name])
            if lim is None or s == 0:
                continue
            if el.get("type") in ("revolute", "prismatic"):
                a = (float(lim.get("lower", 0.0)) - o) / s
                b = (float(lim.get("upper", 0.0)) - o) / s
                a, b = min(a, b), max(a, b)
                self.q_min[i], self.q_max[i] = max(self.q_min[i], a), min(self.q_max[i], b)
            v = float(lim.get("velocity", 0.0))
            if v > 0:
                self.qd_max[i] = min(self.qd_max[i], v / abs(s))
        return out

    @staticmethod
    def _torso_joints(fm: pin.Model, torso: str | Sequence[str] | None, path_l: list[int],
                      path_r: list[int], primary: dict[int, int]) -> list[int]:
        """Joint ids of the torso (``torso``: the class doc), root to arms; raises
        :class:`.JointError` for a name that is no joint, or no shared 1-DOF joint."""
        shared = [j for j in path_l if j in path_r]
        actuated = [j for j in shared if j not in primary and fm.joints[j].nv == 1]
        if torso is None:
            return []
        if isinstance(torso, str):
            key = torso.strip()
            if key.lower() in ("off", ""):
                return []
            if key.lower() == "auto":
                return actuated
            names = [t.strip() for t in key.split(",") if t.strip()]
        elif isinstance(torso, Sequence) and all(isinstance(t, str) for t in torso):
            names = [t.strip() for t in torso]
        else:
            raise JointError(f"torso = {torso!r}; give 'off', 'auto' or a list of joint names")
        options = [fm.names[j] for j in actuated]
        all_names = list(fm.names)[1:]
        ids, path = [], set(path_l) | set(path_r)
        for name in names:
            if name not in all_names:
                raise JointError(
                    f"unknown torso joint {name!r}; "
                    f"{_close(name, options + all_names, 'joints')}; torso joints of this "
                    f"robot (on both hands' paths): {', '.join(options) or 'none'}; or give "
                    f"torso = 'auto' or 'off'")
            j = fm.getJointId(name)
            if j not in shared:
                where = ("is on one arm's path only (it is an arm joint already)" if j in path
                         else "moves neither hand (it is not between the root and the arms)")
                raise JointError(
                    f"torso joint {name!r} {where}; torso joints are on both hands' paths to "
                    f"the root: {', '.join(options) or 'none on this robot'}")
            if j not in actuated:
                raise JointError(
                    f"torso joint {name!r} is not an actuated 1-DOF joint (a mimic joint or "
                    f"{fm.joints[j].nv} degrees of freedom); choose among: "
                    f"{', '.join(options) or 'none'}")
            if j in ids:
                raise JointError(f"torso joint {name!r} is given twice; name each joint once")
            ids.append(j)
        return [j for j in shared if j in ids]  # root-to-arms order

    @staticmethod
    def _path_to_root(model: pin.Model, frame: str) -> list[int]:
        j = model.frames[model.getFrameId(frame)].parentJoint
        path = []
        while j > 0:
            path.append(j)
            j = model.parents[j]
        return path[::-1]

    def _reference(self, fm: pin.Model, posture: Mapping[str, float], arm: list[int]) -> np.ndarray:
        q = pin.neutral(fm)
        lo, hi = fm.lowerPositionLimit, fm.upperPositionLimit
        finite = np.isfinite(lo) & np.isfinite(hi)
        q[finite] = np.clip(q[finite], lo[finite], hi[finite])
        names = list(fm.names)
        arm_names = {fm.names[j] for j in arm}
        for name, value in posture.items():
            if name not in names:
                raise JointError(
                    f"unknown joint {name!r} in the posture; {_close(name, names, 'joints')}")
            if isinstance(value, bool) or not isinstance(value, int | float | np.floating):
                raise JointError(f"posture value of joint {name!r} is {value!r}; give a number "
                                 f"[rad or m]")
            if not math.isfinite(value):
                raise JointError(f"posture value of joint {name!r} is {value}; give a number")
            if name in arm_names:
                continue  # arm joints' start values: see start_posture()
            j = fm.joints[fm.getJointId(name)]
            if j.shortname() == "JointModelMimic":
                raise JointError(f"joint {name!r} is a mimic joint (it follows another joint); "
                                 f"set the joint it mimics instead")
            if j.nq == 1:
                if not lo[j.idx_q] - 1e-12 <= value <= hi[j.idx_q] + 1e-12:
                    raise JointError(
                        f"posture value {value} of locked joint {name!r} is outside its limits "
                        f"[{lo[j.idx_q]:.4g}, {hi[j.idx_q]:.4g}]")
                q[j.idx_q] = value
            elif j.nq == 2 and j.nv == 1:
                q[j.idx_q:j.idx_q + 2] = (math.cos(value), math.sin(value))
            else:
                raise JointError(f"joint {name!r} has {j.nq} coordinates; it cannot be set "
                                 f"from one posture value")
        return q

    # ---------------------------------------------------------------- coordinates
    def arm_indices(self, side: int) -> np.ndarray:
        """Indices (int) in ``q`` of the left (``side = 0``) or right (1) arm's own joints."""
        return self.left_idx if side == 0 else self.right_idx

    def hand_joints(self, side: int) -> np.ndarray:
        """Indices (int) in ``q`` of every joint that moves hand ``side`` (0 left, 1 right):
        the torso's, then that arm's."""
        return np.concatenate([self.torso_idx, self.arm_indices(side)])

    def neutral(self) -> np.ndarray:
        """Neutral posture of the controlled joints (Pinocchio neutral = 0), clipped into the
        limits."""
        return np.clip(np.zeros(self.n), self.q_min, self.q_max)

    def start_posture(self, margin: float = START_MARGIN) -> np.ndarray:
        """Start posture of the arm joints (n,) [rad or m].

        An arm joint named in ``posture`` takes that value (checked against its limits by
        :meth:`check_posture`); every other one the neutral value 0 clipped into the middle
        ``1 - 2 margin`` of its range (the middle 80% by default), so no joint starts on a limit.
        This is the ``neutral`` start; the ``auto`` start (:mod:`mgddf_pin.model.start_posture`, the
        default of a task without arm start values) keeps the given values and searches the others.
        """
        span = np.where(np.isfinite(self.q_max - self.q_min), self.q_max - self.q_min, 0.0)
        lo = np.where(np.isfinite(self.q_min), self.q_min + margin * span, -np.inf)
        hi = np.where(np.isfinite(self.q_max), self.q_max - margin * span, np.inf)
        q = np.clip(np.zeros(self.n), lo, hi)
        for i, name in enumerate(self.joint_names):
            if name in self.posture:
                q[i] = float(self.posture[name])
        self.check_posture(q)
        return q

    def configuration(self, q: np.ndarray) -> np.ndarray:
        """Pinocchio configuration (nq,) of the reduced model for joint coordinates ``q`` (n,)."""
        if self._identity:
            return q
        qp = self._q_pin
        one = self._nq == 1
        qp[self._idx_q[one]] = q[one]
        two = ~one
        if two.any():
            qp[self._idx_q[two]] = np.cos(q[two])
            qp[self._idx_q[two] + 1] = np.sin(q[two])
        return qp

    def check_posture(self, q: np.ndarray) -> None:
        """Raise :class:`.JointError` if ``q`` is not finite or outside the position limits."""
        q = np.asarray(q, float)
        if q.shape != (self.n,):
            raise JointError(f"posture has shape {q.shape}; expected ({self.n},) for joints "
                             f"{self.joint_names}")
        for i, name in enumerate(self.joint_names):
            if not math.isfinite(q[i]):
                raise JointError(f"start posture of joint {name!r} is {q[i]}; give a number")
            if not self.q_min[i] <= q[i] <= self.q_max[i]:
                raise JointError(
                    f"start posture of joint {name!r} = {math.degrees(q[i]):.4g} deg is outside "
                    f"its limits [{math.degrees(self.q_min[i]):.4g}, "
                    f"{math.degrees(self.q_max[i]):.4g}] deg; move it inside")

    # ---------------------------------------------------------------- kinematics
    def hand_positions(self, q: np.ndarray) -> np.ndarray:
        """World positions of the left and right hand frames, shape (2, 3) [m]."""
        pin.framesForwardKinematics(self.model, self.data, self.configuration(q))
        return np.stack([self.data.oMf[self.left_frame_id].translation,
                         self.data.oMf[self.right_frame_id].translation])

    def kinematics(self, q: np.ndarray, p_out: np.ndarray | None = None,
                   J_out: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Hand positions ``f(q)`` (6,) [m] and position Jacobian ``J(q)`` (6, n) [m/rad].

        Rows 0-2: left hand, 3-5: right hand; the Jacobian is the translational part of the
        frames' LOCAL_WORLD_ALIGNED Jacobian, so ``J qd`` is the hands' world velocity [m/s].
        Written into ``p_out`` / ``J_out`` when given (no allocation but Pinocchio's own).
        """
        m, d = self.model, self.data
        qp = self.configuration(q)
        pin.computeJointJacobians(m, d, qp)
        pin.updateFramePlacements(m, d)
        p = np.empty(6) if p_out is None else p_out
        J = np.empty((6, self.n)) if J_out is None else J_out
        p[:3] = d.oMf[self.left_frame_id].translation
        p[3:] = d.oMf[self.right_frame_id].translation
        Jl = pin.getFrameJacobian(m, d, self.left_frame_id, pin.LOCAL_WORLD_ALIGNED)
        Jr = pin.getFrameJacobian(m, d, self.right_frame_id, pin.LOCAL_WORLD_ALIGNED)
        if self._identity:
            J[:3] = Jl[:3]
            J[3:] = Jr[:3]
        else:
            J[:3] = Jl[:3, self._idx_v]
            J[3:] = Jr[:3, self._idx_v]
        return p, J

    def hand_support(self) -> np.ndarray:
        """(2, n) float: 1 where arm joint k moves the left (row 0) / right (row 1) hand frame,
        i.e. is one of the frame's supporting joints, else 0 (identity models)."""
        m, support = self.model, np.zeros((2, self.n))
        for h, fid in enumerate((self.left_frame_id, self.right_frame_id)):
            for j in m.supports[m.frames[fid].parentJoint]:
                if j > 0:  # joint 0 is the universe
                    jm = m.joints[j]
                    support[h, jm.idx_v:jm.idx_v + jm.nv] = 1.0
        return support

    def kinematics_into(self, p_out: np.ndarray, J_out: np.ndarray):
        """A function ``f(q)`` that writes :meth:`kinematics` of ``q`` into ``p_out`` (6,) [m]
        and ``J_out`` (6, n) [m/rad], with Pinocchio's calls and the output views bound once.

        For the control step: the same quantities as :meth:`kinematics`, fewer Python calls:
        Pinocchio's joint Jacobians and frame placements, then the hands' point Jacobians
        from them in one compiled call (:func:`~mgddf_pin.maths.kernels.hand_kinematics`).
        After it, ``data`` holds the joint Jacobians and frame placements at ``q`` (other tasks
        read further frames from it).
        """
        if not self.plain_jacobian:
            return lambda q: self.kinematics(q, p_out, J_out)
        from ..maths.kernels import hand_kinematics

        m, d = self.model, self.data
        cjj, ufp = pin.computeJointJacobians, pin.updateFramePlacements
        Jt = d.J.T  # (n, 6) C-contiguous views, refreshed in place by Pinocchio's calls
        tl = d.oMf[self.left_frame_id].translation
        tr = d.oMf[self.right_frame_id].translation
        support = self.hand_support()

        def kinematics(q: np.ndarray) -> None:
            cjj(m, d, q)
            ufp(m, d)
            hand_kinematics(Jt, tl, tr, support, p_out, J_out)

        return kinematics

    def inertia_into(self, H: np.ndarray):
        """A function ``f(q)`` that writes :meth:`inertia` of ``q`` into ``H`` (n, n) [kg m^2]."""
        if not self._identity:
            def inertia(q: np.ndarray) -> None:
                H[...] = self.inertia(q)
            return inertia
        from ..maths.kernels import symmetric_from_upper

        m, d, crba = self.model, self.data, pin.crba
        M = d.M  # a view, refreshed in place by crba

        def inertia(q: np.ndarray) -> None:
            crba(m, d, q)
            symmetric_from_upper(M, H)  # = np.triu(M) + np.triu(M, 1).T

        return inertia

    def inertia(self, q: np.ndarray) -> np.ndarray:
        """Joint-space inertia matrix of the arm joints (n, n) [kg m^2], from CRBA (a new array)."""
        Mfull = pin.crba(self.model, self.data, self.configuration(q))
        M = np.triu(Mfull) + np.triu(Mfull, 1).T
        if not self._identity:
            M = M[np.ix_(self._idx_v, self._idx_v)]
        return M

    @staticmethod
    def integrate(q: np.ndarray, qd: np.ndarray, dt: float) -> np.ndarray:
        """Euler step ``q + dt qd`` [rad]."""
        return q + dt * qd


# the numeric attributes of a URDF that urdfdom reads (it prints errors for some malformed ones
# and runs on with whatever it parsed): every one must be finite numbers, of its count
_URDF_NUMBERS = {"origin": {"xyz": 3, "rpy": 3}, "axis": {"xyz": 3},
                 "limit": {"lower": 1, "upper": 1, "velocity": 1, "effort": 1},
                 "mass": {"value": 1}, "dynamics": {"damping": 1, "friction": 1},
                 "inertia": dict.fromkeys(("ixx", "ixy", "ixz", "iyy", "iyz", "izz"), 1),
                 "mimic": {"multiplier": 1, "offset": 1}}
_MOVING = ("revolute", "continuous", "prismatic")


def _check_urdf_numbers(root: ET.Element, urdf: Path) -> None:
    """Refuse a URDF whose numbers urdfdom would misread: a non-finite or malformed number in
    an ``<origin>``, ``<axis>``, ``<limit>``, ``<mass>``, ``<inertia>``, ``<dynamics>`` or
    ``<mimic>`` of a joint or link, or a moving joint whose axis is zero (no direction of
    motion; MuJoCo refuses it too). Raises :class:`RobotModelError` naming the element."""
    for owner in root:
        if owner.tag not in ("joint", "link"):
            continue
        name = owner.get("name", "?")
        for el in owner.iter():
            for attr, count in _URDF_NUMBERS.get(el.tag, {}).items():
                text = el.get(attr)
                if text is None:
                    continue
                try:
                    values = [float(v) for v in text.split()]
                except ValueError:
                    values = []
                if len(values) != count or not all(math.isfinite(v) for v in values):
                    raise RobotModelError(
                        f"URDF {str(urdf)!r}: {owner.tag} {name!r} has <{el.tag} {attr}="
                        f"\"{text}\">, which is not {count} finite number(s); fix the file")
        if owner.tag == "joint" and owner.get("type") in _MOVING:
            axis = owner.find("axis")
            if axis is not None and axis.get("xyz") is not None:
                if not any(float(v) != 0.0 for v in axis.get("xyz").split()):
                    raise RobotModelError(
                        f"URDF {str(urdf)!r}: joint {name!r} has a zero axis "
                        f"(<axis xyz=\"{axis.get('xyz')}\">): give the direction it moves "
                        f"along, e.g. xyz=\"0 0 1\"")


class _captured_stderr:
    """Redirect file descriptor 2 (where urdfdom prints its parse errors) into a buffer."""

    def __enter__(self) -> _captured_stderr:
        self._buf = tempfile.TemporaryFile(mode="w+b")
        try:
            self._saved = os.dup(2)
            os.dup2(self._buf.fileno(), 2)
        except OSError:
            self._saved = None
        return self

    def __exit__(self, *exc: object) -> None:
        if self._saved is not None:
            os.dup2(self._saved, 2)
            os.close(self._saved)
        self._buf.seek(0)
        self._text = self._buf.read().decode(errors="replace")
        self._buf.close()

    def text(self) -> str:
        return self._text


def embedded_urdf() -> Path:
    """Path of the embedded humanoid upper body URDF (``robots/humanoid_upper_body.urdf``)."""
    return ROBOTS_DIR / "humanoid_upper_body.urdf"


def load_humanoid() -> DualArm:
    """The embedded 14-DOF humanoid upper body (hand frames ``L_hand``, ``R_hand``)."""
    return DualArm(embedded_urdf(), "L_hand", "R_hand")
