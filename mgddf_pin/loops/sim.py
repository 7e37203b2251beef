"""``mgddf sim``: the controller in closed loop with a MuJoCo simulation, faults injected.

Every figure of ``mgddf run`` comes from integrating the controller's own commands
(``q <- q + dt qd``). Here the command drives a simulated robot instead, and the controller
reads the *simulated* joint positions back each control period::

    q_meas(t_k)  = q_sim(t_k) + noise                         measurement [rad]
    qd_k         = Controller.step(t_k, q_meas, p_d(t_k), pd_dot(t_k))    command [rad/s]
    the command reaches the actuators ``delay`` periods later (or is lost with probability
    ``drop``: the actuators keep the last command they received), and the physics runs
    ``dt / timestep`` steps of MuJoCo until t_(k+1); pushes act on the physics steps

The robot (:func:`build_model`): the task's URDF loaded with ``mujoco.MjSpec``; mesh geometry
is dropped first (the inertias come from the URDF's ``<inertial>`` tags; contacts are off by
default, the planner does not model collisions, so the meshes play no part; with
``contacts=True`` the primitive shapes collide, except body pairs that already touch at the
start posture). The joints the :class:`~mgddf_pin.model.robot.DualArm` locks are made fixed at their
locked values (the body frames are moved by the joint's motion, so the chain is exact), and
MuJoCo's body origins are checked against Pinocchio's frames at the start (1 um). Physics:
``implicitfast`` integrator, step ``timestep`` (0.5 ms: two steps per 1 ms control period).
Every arm joint gets

* a joint servo (one ``general`` actuator) that integrates the command into a position
  reference and tracks it with velocity feed-forward::

      q_ref <- q_ref + h qd_cmd         (each physics step h)
      tau    = kp (q_ref - q) + kv (qd_cmd - qdot)  clipped to +-effort * force_scale  [N m]

  with ``kp = I w^2``, ``kv = 2 zeta I w``, ``w = 2 pi bandwidth`` and ``I`` the joint's
  diagonal of the joint-space inertia at the start posture (armature included);
* armature ``armature * effort`` [kg m^2] (reflected rotor inertia) and viscous damping
  ``damping * effort`` [N m s/rad], ``effort`` the URDF effort limit [N m] (10 N m if none);
* gravity on; gravity compensation by the actuators (MuJoCo ``gravcomp`` with
  ``actuatorgravcomp``: it counts against the same force limit) unless ``gravcomp=False``;
* no joint stops unless ``joint_stops=True``: the URDF excess measured is the controller's
  doing, not MuJoCo's limit constraint.

Faults (:class:`~mgddf_pin.loops.sim_settings.Faults`): Gaussian noise on the measured
positions, a delay in control periods, dropped commands, torque pulses (``data.qfrc_applied``)
and weaker actuators.

The run is recorded as a :class:`~mgddf_pin.io.record.Trajectory` of the *simulated* joint
positions (``q``), the controller's commands (``qd``), boxes, moving limits, GDDF band and the
hands at the simulated posture, so that :meth:`~.metrics`, ``mgddf replay`` and
``mgddf export`` apply to it as to a planner run. :class:`SimRun` adds the executed joint
velocities and the figures only a simulation has (velocity excess, command-to-motion lag).

MuJoCo is an optional dependency: ``pip install 'mgddf_pin[sim]'``.
"""

from __future__ import annotations

import math
import time
import warnings
import xml.etree.ElementTree as ET
from collections import deque
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from ..checks.counts import MAX_PHYSICS_STEPS, check_count
from ..exceptions import JointError, RobotModelError
from ..io.record import Trajectory, accel_limits
from ..io.taskfile import Task
from ..maths.bounds import gesture_band
from ..model.robot import DualArm, _close
from ..step.config import PlannerConfig
from ..step.controller import Controller
from ..step.limits.obstacles import Obstacle
from .planner import BIG_LIMIT, Planner, collision_metrics, obstacle_metrics
from .sim_settings import (  # noqa: F401 (POSITION_TOL, VELOCITY_TOL: this module's names too)
    POSITION_TOL,
    VELOCITY_TOL,
    Faults,
    Push,
    SimConfig,
    SimError,
    require_mujoco,
)

DEFAULT_EFFORT = 10.0  # [N m or N] for a joint whose URDF gives no effort limit
KINEMATIC_CHECK_TOL = 1e-6  # [m] MuJoCo and Pinocchio body origins must agree at the start


# ---------------------------------------------------------------------- the model
@dataclass
class SimModel:
    """A compiled MuJoCo model of a :class:`.DualArm` with servos on its arm joints.

    model, data: MuJoCo's. qpos_adr, dof_adr: (n,) addresses of the arm joints (order of
    ``robot.joint_names``) in ``qpos`` / ``qvel``. actuators: (n,) actuator ids. kp [N m/rad],
    kv [N m s/rad]: (n,) servo gains. force_limit: (n,) actuator force limits [N m].
    armature [kg m^2], damping [N m s/rad]: (n,) the values set. locked: locked joint -> value
    it was fixed at [rad or m]. scene_mocap, scene_geoms: the obstacles' mocap ids and geom ids
    (empty without a scene).
    """

    model: Any
    data: Any
    qpos_adr: np.ndarray
    dof_adr: np.ndarray
    actuators: np.ndarray
    kp: np.ndarray
    kv: np.ndarray
    force_limit: np.ndarray
    armature: np.ndarray
    damping: np.ndarray
    locked: dict[str, float] = field(default_factory=dict)
    scene_mocap: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    scene_geoms: frozenset = frozenset()

    def set_state(self, q: np.ndarray, qd: np.ndarray | None = None) -> None:
        """Arm posture ``q`` [rad] and velocity ``qd`` [rad/s] (default 0); forward kinematics."""
        mujoco = require_mujoco()
        self.data.qpos[self.qpos_adr] = q
        self.data.qvel[:] = 0.0
        if qd is not None:
            self.data.qvel[self.dof_adr] = qd
        mujoco.mj_forward(self.model, self.data)


def _strip_meshes(urdf: Path) -> str:
    """The URDF's text without ``<visual>`` / ``<collision>`` elements that use a mesh."""
    try:
        root = ET.parse(urdf).getroot()
    except (ET.ParseError, OSError) as exc:
        raise RobotModelError(f"URDF {str(urdf)!r} cannot be read ({exc})") from exc
    for link in root.iter("link"):
        for tag in ("visual", "collision"):
            for el in list(link.findall(tag)):
                if el.find("geometry/mesh") is not None:
                    link.remove(el)
    return ET.tostring(root, encoding="unicode")


def _urdf_joints(urdf: Path) -> dict[str, dict[str, Any]]:
    """joint name -> {effort [N m] or None, mimic: (joint, multiplier, offset) or None}."""
    out = {}
    for el in ET.parse(urdf).getroot().findall("joint"):  # not <transmission>s' joints
        lim, mim = el.find("limit"), el.find("mimic")
        effort = float(lim.get("effort", 0.0)) if lim is not None else 0.0
        mimic = None
        if mim is not None:
            mimic = (mim.get("joint"), float(mim.get("multiplier", 1.0)),
                     float(mim.get("offset", 0.0)))
        out[el.get("name")] = {"effort": effort if effort > 0 else None, "mimic": mimic}
    return out


def _locked_values(robot: DualArm, urdf_joints: dict[str, dict[str, Any]]) -> dict[str, float]:
    """Value [rad or m] of every joint of the full model that is not an arm joint."""
    fm, ref = robot.full_model, robot.reference_configuration
    values, arm = {}, set(robot.joint_names)
    for j in range(1, fm.njoints):
        name, jm = fm.names[j], fm.joints[j]
        if name in arm:
            continue
        if jm.nq == 1:
            values[name] = float(ref[jm.idx_q])
        elif jm.nq == 2 and jm.nv == 1:
            values[name] = math.atan2(ref[jm.idx_q + 1], ref[jm.idx_q])
    for name, info in urdf_joints.items():  # mimic joints follow their primary
        if info["mimic"] is not None and name not in arm:
            prim, s, o = info["mimic"]
            if prim in values:
                values[name] = s * values[prim] + o
    return values


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def _rotate(quat: np.ndarray, v: np.ndarray) -> np.ndarray:
    qv = np.concatenate([[0.0], v])
    conj = quat * np.array([1.0, -1.0, -1.0, -1.0])
    return _quat_mul(_quat_mul(quat, qv), conj)[1:]


def _fix_joint(mujoco: Any, spec: Any, joint: Any, value: float) -> None:
    """Replace a hinge or slide ``joint`` by its motion at ``value``, baked into its body."""
    body = joint.parent
    pos, quat = np.array(body.pos, float), np.array(body.quat, float)
    quat /= np.linalg.norm(quat)
    axis = np.array(joint.axis, float)
    axis /= np.linalg.norm(axis)
    jpos = np.array(joint.pos, float)
    x = value - float(joint.ref)
    if joint.type == mujoco.mjtJoint.mjJNT_HINGE:
        r = np.concatenate([[math.cos(x / 2)], math.sin(x / 2) * axis])
        t = jpos - _rotate(r, jpos)  # rotation about the axis through the joint's position
    elif joint.type == mujoco.mjtJoint.mjJNT_SLIDE:
        r, t = np.array([1.0, 0.0, 0.0, 0.0]), x * axis
    else:
        raise RobotModelError(f"locked joint {joint.name!r} is neither a hinge nor a slide in "
                              f"MuJoCo; it cannot be fixed")
    body.pos = pos + _rotate(quat, t)
    body.quat = _quat_mul(quat, r)
    spec.delete(joint)


def build_model(robot: DualArm, sim: SimConfig | None = None, force_scale: float = 1.0,
                q0: np.ndarray | None = None, obstacles: Sequence[Obstacle] = ()) -> SimModel:
    """The MuJoCo model of ``robot`` (see the module doc) at posture ``q0`` [rad].

    ``obstacles``: the scene (:class:`~mgddf_pin.step.limits.obstacles.Obstacle`), each a mocap
    body in the world with its shape (a mesh as its convex hull's vertices), at its pose at
    t = 0, colliding with the robot's geometry (contact bits: the robot's geoms ``contype``
    2, the scene's ``conaffinity`` 2; robot-robot contacts stay as ``sim.contacts`` says);
    ``SimModel.scene_geoms`` their geom ids, ``scene_mocap`` their mocap ids.

    ``q0`` (default: ``robot.start_posture()``) is where the servo gains are computed from
    the joint-space inertia and where MuJoCo's and Pinocchio's kinematics are compared
    (:class:`.RobotModelError` if a body origin differs by more than 1 um).
    """
    mujoco = require_mujoco()
    sim = sim or SimConfig()
    q0 = robot.start_posture() if q0 is None else np.asarray(q0, float)
    urdf_joints = _urdf_joints(robot.urdf_path)
    try:
        spec = mujoco.MjSpec.from_string(_strip_meshes(robot.urdf_path))
    except Exception as exc:  # mujoco raises ValueError with a multi-line text
        raise SimError(f"MuJoCo cannot load {str(robot.urdf_path)!r}: "
                       f"{' '.join(str(exc).split())}") from exc
    spec.compiler.balanceinertia = True
    spec.compiler.boundmass = 1e-4
    spec.compiler.boundinertia = 1e-8
    spec.compiler.fusestatic = False  # keep the bodies of the fixed joints, named as links
    spec.option.timestep = sim.timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.gravity = [0.0, 0.0, -9.81]
    if not sim.contacts and not obstacles:
        spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    if obstacles:  # robot-scene contacts on; robot-robot ones only with sim.contacts
        for g in spec.geoms:
            g.contype, g.conaffinity = (3, 1) if sim.contacts else (2, 0)
        _add_obstacles(mujoco, spec, obstacles)
    joints = {j.name: j for j in spec.joints}
    missing = [n for n in robot.joint_names if n not in joints]
    if missing:
        raise SimError(f"arm joints {missing} are not in MuJoCo's model of "
                       f"{robot.urdf_path.name} ({_close(missing[0], list(joints), 'joints')})")
    arm = set(robot.joint_names)
    follows_arm = {n for n, info in urdf_joints.items()
                   if info["mimic"] is not None and info["mimic"][0] in arm}
    values = _locked_values(robot, urdf_joints)
    locked = {}
    for name, joint in list(joints.items()):
        if name in arm or name in follows_arm:
            continue
        if joint.type == mujoco.mjtJoint.mjJNT_FREE:
            spec.delete(joint)
            continue
        value = values.get(name, 0.0)
        locked[name] = value
        _fix_joint(mujoco, spec, joint, value)
    for eq in list(spec.equalities):  # mimic constraints of joints made fixed
        if eq.type == mujoco.mjtEq.mjEQ_JOINT and (eq.name1 in locked or eq.name2 in locked):
            spec.delete(eq)
    effort = np.array([urdf_joints.get(n, {}).get("effort") or DEFAULT_EFFORT
                       for n in robot.joint_names])
    limit = effort * force_scale
    armature, damping = sim.armature * effort, sim.damping * effort
    moved = set()
    for i, name in enumerate(robot.joint_names):
        j = joints[name]
        j.armature = float(armature[i])
        j.damping = [float(damping[i]), 0.0, 0.0]  # MuJoCo 4: polynomial, linear first
        if not sim.joint_stops:
            j.limited = mujoco.mjtLimited.mjLIMITED_FALSE
        j.actfrclimited = mujoco.mjtLimited.mjLIMITED_TRUE
        j.actfrcrange = [-limit[i], limit[i]]
        j.actgravcomp = bool(sim.gravcomp)
        moved.add(j.parent.name)
        a = spec.add_actuator()
        a.name = f"servo_{name}"
        a.target = name
        a.trntype = mujoco.mjtTrn.mjTRN_JOINT
        a.gaintype = mujoco.mjtGain.mjGAIN_FIXED
        a.biastype = mujoco.mjtBias.mjBIAS_AFFINE
        a.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        a.forcerange = [-limit[i], limit[i]]
        a.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
    if sim.gravcomp:
        for body in spec.bodies:  # every body an arm joint moves
            b = body
            while b is not None and b.name != "world":
                if b.name in moved:
                    body.gravcomp = 1.0
                    break
                b = b.parent
    model = _compile(spec, robot)
    jid = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n) for n in robot.joint_names]
    qadr = np.array([model.jnt_qposadr[j] for j in jid])
    scene_bodies = {f"obstacle:{o.name}" for o in obstacles}
    if sim.contacts:  # body pairs that already touch at q0 are excluded (overlapping shapes)
        data = mujoco.MjData(model)
        data.qpos[qadr] = q0
        mujoco.mj_forward(model, data)
        pairs = {tuple(sorted((model.body(model.geom_bodyid[c.geom1]).name,
                               model.body(model.geom_bodyid[c.geom2]).name)))
                 for c in data.contact[:data.ncon]}
        pairs = {p for p in pairs if not set(p) & scene_bodies}  # (the scene's: counted)
        for a, b in sorted(pairs):
            spec.add_exclude(bodyname1=a, bodyname2=b)
        if pairs:
            model = _compile(spec, robot)
    data = mujoco.MjData(model)
    dadr = np.array([model.jnt_dofadr[j] for j in jid])
    act = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, f"servo_{n}")
                    for n in robot.joint_names])
    sm = SimModel(model, data, qadr, dadr, act, np.zeros(robot.n), np.zeros(robot.n), limit,
                  armature, damping, locked)
    bodies = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b)
              for b in (f"obstacle:{o.name}" for o in obstacles)]
    sm.scene_mocap = np.array([model.body_mocapid[b] for b in bodies], int)
    sm.scene_geoms = frozenset(int(g) for g in range(model.ngeom)
                               if int(model.geom_bodyid[g]) in set(bodies))
    sm.set_state(q0)
    M = _full_inertia(mujoco, model, data)
    inertia = M[dadr, dadr]
    w = 2 * math.pi * sim.bandwidth
    sm.kp, sm.kv = inertia * w * w, 2 * sim.damping_ratio * inertia * w
    model.actuator_gainprm[act, 0] = sm.kp
    model.actuator_biasprm[act, 0] = 0.0
    model.actuator_biasprm[act, 1] = -sm.kp
    model.actuator_biasprm[act, 2] = -sm.kv
    _check_kinematics(mujoco, robot, sm, q0)
    return sm


def _add_obstacles(mujoco: Any, spec: Any, obstacles: Sequence[Obstacle]) -> None:
    """Each obstacle as a mocap body with its geometry (build_model's doc)."""
    types = mujoco.mjtGeom
    for o in obstacles:
        body = spec.worldbody.add_body()
        body.name = f"obstacle:{o.name}"
        body.mocap = True
        body.pos = o.position.tolist()
        body.quat = pin.Quaternion(o.rotation).coeffs()[[3, 0, 1, 2]].tolist()
        g = body.add_geom()
        g.name = f"obstacle:{o.name}"
        s = o.size
        if o.shape == "box":
            g.type, g.size = types.mjGEOM_BOX, (s / 2).tolist()
        elif o.shape == "sphere":
            g.type, g.size = types.mjGEOM_SPHERE, [s[0], 0.0, 0.0]
        elif o.shape in ("capsule", "cylinder"):
            g.type = types.mjGEOM_CAPSULE if o.shape == "capsule" else types.mjGEOM_CYLINDER
            g.size = [s[0], s[1] / 2, 0.0]
        else:  # a mesh: the vertices of coal's convex hull (MuJoCo hulls them again)
            mesh = spec.add_mesh()
            mesh.name = f"obstacle:{o.name}"
            mesh.uservert = np.asarray(o.geometry.points()).ravel().tolist()
            g.type, g.meshname = types.mjGEOM_MESH, mesh.name
        g.contype, g.conaffinity = 0, 2
        g.rgba = [0.6, 0.5, 0.4, 0.6]


def _compile(spec: Any, robot: DualArm) -> Any:
    try:
        return spec.compile()
    except Exception as exc:
        raise SimError(f"MuJoCo cannot compile {str(robot.urdf_path)!r}: "
                       f"{' '.join(str(exc).split())}") from exc


def _full_inertia(mujoco: Any, model: Any, data: Any) -> np.ndarray:
    """The dense joint-space inertia (nv, nv) [kg m^2] (MuJoCo 3 and 4 signatures)."""
    M = np.zeros((model.nv, model.nv))
    if hasattr(data, "qM"):  # MuJoCo 3: mj_fullM(m, dst, qM)
        mujoco.mj_fullM(model, M, data.qM)
    else:  # MuJoCo 4: mj_fullM(m, d, dst)
        mujoco.mj_fullM(model, data, M)
    return M


def _check_kinematics(mujoco: Any, robot: DualArm, sm: SimModel, q0: np.ndarray) -> None:
    """MuJoCo's body origins against Pinocchio's frames of the same links at ``q0``."""
    import pinocchio as pin

    m, model = robot.model, sm.model
    pin.framesForwardKinematics(m, robot.data, robot.configuration(q0))
    worst, where = 0.0, ""
    for b in range(1, model.nbody):
        name = model.body(b).name
        if not m.existFrame(name):
            continue
        d = float(np.linalg.norm(sm.data.xpos[b] - robot.data.oMf[m.getFrameId(name)].translation))
        if d > worst:
            worst, where = d, name
    if worst > KINEMATIC_CHECK_TOL:
        raise SimError(f"MuJoCo's model of {robot.urdf_path.name} does not match Pinocchio's: "
                       f"body {where!r} is {worst * 1e3:.3g} mm away at the start posture")


# ---------------------------------------------------------------------- the loop
@dataclass
class SimRun:
    """A simulated run.

    robot: the :class:`.DualArm`; traj: the record (simulated ``q``, see the module doc);
    qvel: (K+1, n) simulated joint velocities at the samples [rad/s]; applied: (K, n) the
    command the actuators used during each period [rad/s]; max_velocity_excess: max over the
    physics steps of ``|qdot| - qd_max`` [rad/s] (0 inside); max_force_ratio: max over the
    physics steps of ``|actuator force| / force limit`` (1 = saturated); dropped: commands
    lost; sim, faults: the settings; wall_s: the loop's wall time [s]; velocity_at: the joint
    index and the time [s] of the largest executed velocity excess.
    """

    robot: DualArm
    traj: Trajectory
    qvel: np.ndarray
    applied: np.ndarray
    max_velocity_excess: float
    max_force_ratio: float
    saturated_steps: int
    dropped: int
    sim: SimConfig
    faults: Faults
    wall_s: float
    velocity_at: tuple[int, float] = (0, 0.0)

    def lag(self, window: float = 0.06, settle: float = 0.25) -> float:
        """Command-to-motion lag [s]: the mean delay of the response of the executed joint
        velocities to the commands (:func:`command_lag`, impulse response ``window`` [s]
        long). The pushes, and ``settle`` [s] after each, are left out (there the motion is
        not the command's)."""
        dt = float(self.traj.meta["dt"])
        t = self.traj.t[:-1]
        keep = np.ones(t.size, bool)
        for p in self.faults.pushes:
            keep &= ~((t >= p.t) & (t < p.t + p.duration + settle + window))
        return command_lag(self.traj.qd, self.qvel, dt, window, keep)

    def executed_accelerations(self) -> np.ndarray:
        """The simulated robot's accelerations at the control rate, ``(qdot_{k+1} - qdot_k) /
        dt`` (K, n) [rad/s^2], from MuJoCo's joint velocities at the samples (the executed
        motion, not the commands)."""
        return np.diff(self.qvel, axis=0) / float(self.traj.meta["dt"])

    def velocity_crossing(self) -> tuple[float, int, float]:
        """``(excess [rad/s], joint index, time [s])`` of the largest executed velocity past
        the URDF limit over the physics steps (excess <= 0: none), for
        :func:`~mgddf_pin.io.record.limit_crossing`."""
        return (self.max_velocity_excess, *self.velocity_at)

    def metrics(self) -> dict[str, Any]:
        """:meth:`~.metrics` of the simulated record plus the simulation's figures:
        ``max_velocity_excess_rad_s``, ``lag_ms``, ``max_force_ratio``, ``saturated_steps``
        (physics steps with an actuator at its force limit), ``dropped_commands``.

        ``max_accel`` and ``max_accel_excess`` [rad/s^2] are the *executed* accelerations
        (:meth:`executed_accelerations`) and their excess over the acceleration limit;
        ``max_command_accel`` and ``max_command_accel_excess`` are the same figures of the
        commands (:func:`~mgddf_pin.io.record.accelerations`)."""
        out = self.traj.metrics().to_dict()
        out["max_command_accel"] = out.pop("max_accel")
        out["max_command_accel_excess"] = out.pop("max_accel_excess")
        acc = np.abs(self.executed_accelerations())
        over = np.maximum(acc - accel_limits(self.traj), 0.0)
        out.update(max_accel=float(acc.max(initial=0.0)),
                   max_accel_excess=float(over.max(initial=0.0)),
                   max_velocity_excess_rad_s=self.max_velocity_excess,
                   lag_ms=self.lag() * 1e3, max_force_ratio=self.max_force_ratio,
                   saturated_steps=self.saturated_steps, dropped_commands=self.dropped,
                   sim_wall_s=self.wall_s)
        return out


def command_lag(qd: np.ndarray, qvel: np.ndarray, dt: float, window: float = 0.06,
                keep: np.ndarray | None = None) -> float:
    """Lag [s] of the executed velocities ``qvel`` (K+1, n) [rad/s] behind the commands ``qd``
    (K, n) [rad/s], both sampled every ``dt`` [s].

    The impulse response ``h`` (``S = window / dt`` taps, the same for every joint) of
    ``qvel[k] = sum_s h[s] qd[k - s]`` is identified by least squares over the samples ``k``
    with ``keep[k]`` (default all; a tiny ridge term keeps it defined for smooth commands);
    the lag is its centroid ``dt sum_s s h[s] / sum_s h[s]``: the mean delay, which is the
    delay of a slow command. A pure delay of d periods gives d dt; MuJoCo's servo adds about
    one period (the command acts during the period, the velocity is read at its end).
    """
    K, n = qd.shape
    S = int(max(1, min(round(window / dt), K // 2)))
    if K <= S:
        return 0.0
    keep = np.ones(K, bool) if keep is None else np.asarray(keep, bool)
    rows = np.flatnonzero(keep[S:K]) + S  # k with S <= k < K
    if rows.size < S:
        return 0.0
    lags = np.arange(S)
    A, b = np.zeros((S, S)), np.zeros(S)
    for j in range(n):
        X = qd[rows[:, None] - lags[None, :], j]  # (rows, S): qd[k - s]
        A += X.T @ X
        b += X.T @ qvel[rows, j]
    A[np.diag_indices(S)] += 1e-9 * max(np.trace(A) / S, 1e-300)
    try:
        h = np.linalg.solve(A, b)
    except np.linalg.LinAlgError:
        return float("nan")
    total = h.sum()
    return float(dt * (lags @ h) / total) if abs(total) > 1e-12 else float("nan")


def simulate(task: Task, config: PlannerConfig | None = None, sim: SimConfig | None = None,
             faults: Faults | None = None, check_reach: bool = True,
             command: Any = None) -> SimRun:
    """Run ``task`` in closed loop with MuJoCo (see the module doc).

    The robot, goal band, start posture, hand path and task time are built as
    ``Task.plan`` builds them; ``config`` default: the task's ``[planner]``. With
    ``check_reach`` the path's reach is checked first, as by ``mgddf run``. ``command``: where
    the commands come from; None: the controller in this process; else an object that is
    bound once (``command.bind(robot, sim_model)``) and writes each period's command into
    ``out`` (``command(t, q_meas, out)``), e.g. ``mgddf serve`` over DDS
    (:class:`mgddf_pin.loops.ros2.sim_bridge.DdsCommands`); the record's boxes and relaxed flags are
    then those of the idle local controller (empty), its step times the round trips.
    """
    sim, faults = sim or SimConfig(), faults or Faults()
    cfg = config or task.planner_config()
    faults.validate()
    sim.validate(cfg.dt)
    mujoco = require_mujoco()
    # ---- the task, as Task.plan builds and checks it
    setup = task.setup(cfg)
    robot, q0, gl, gu, path, T_d = (setup.robot, setup.q0, setup.goal_lower, setup.goal_upper,
                                    setup.path, setup.duration)
    Planner(robot, gl, gu, cfg).check(path, q0, T_d)  # every check of a planned run
    check_count(f"the run's physics steps ({T_d:g} s / timestep {sim.timestep:g} s)",
                T_d / sim.timestep, MAX_PHYSICS_STEPS, "shorten the run or raise --timestep")
    for p in faults.pushes:
        if p.joint not in robot.joint_names:
            raise JointError(f"push joint {p.joint!r} is not an arm joint; "
                             f"{_close(p.joint, robot.joint_names, 'arm joints')}")
    if check_reach:  # as Task.plan: one ReachWarning line if part of the path is out of reach
        task.check_reach(setup)
    ctrl = Controller(robot, gl, gu, cfg, duration=T_d, obstacles=setup.obstacles)
    scene = ctrl.scene.obstacles if ctrl.scene is not None else []
    sm = build_model(robot, sim, faults.force_scale, q0, scene)
    scene_geoms, mocap = sm.scene_geoms, sm.scene_mocap
    moving = [(int(mocap[i]), o) for i, o in enumerate(scene) if o.moving]
    scene_contacts = scene_contact_steps = 0
    deepest = 0.0  # [m] the deepest robot-scene penetration MuJoCo reported
    _warn_pushes(faults, robot, sm)
    # ---- the loop
    n, dt, h = robot.n, cfg.dt, sim.timestep
    sub = sim.substeps(dt)
    K = int(round(T_d / dt))
    model, data = sm.model, sm.data
    qadr, dadr, act = sm.qpos_adr, sm.dof_adr, sm.actuators
    ratio = sm.kv / sm.kp
    qd_max, flim = robot.qd_max, sm.force_limit
    push_dof = [(p.t, p.t + p.duration, int(dadr[robot.joint_names.index(p.joint)]), p.torque)
                for p in faults.pushes]
    rng_noise, rng_drop = (np.random.default_rng(s)
                           for s in np.random.SeedSequence(int(faults.seed)).spawn(2))
    Q, QV = np.empty((K + 1, n)), np.empty((K + 1, n))
    QD, APPLIED = np.empty((K, n)), np.empty((K, n))
    BOX = np.empty((K, 2, n))
    PDES, PACT = np.empty((K + 1, 2, 3)), np.empty((K + 1, 2, 3))
    relaxed, budget = np.zeros(K, bool), np.zeros(K, bool)
    step_ns = np.empty(K, np.int64)
    if command is not None:  # the commands come from elsewhere (bound to this model)
        command.bind(robot, sm)
    ctrl.reset(q0)
    orientation = getattr(setup, "orientation", None)
    if orientation is not None and ctrl.orientation is not None:  # waypoint orientations
        ctrl.orientation.set_target(orientation.sample)
    info, step = ctrl.info, ctrl.step
    q_ref, v_cmd = q0.copy(), np.zeros(n)
    pending: deque[np.ndarray] = deque()
    qd, noise = np.empty(n), np.zeros(n)
    vmax, fmax = -math.inf, 0.0
    v_at = (0, 0.0)  # joint and time [s] of the largest executed velocity excess
    saturated = dropped = 0
    clock, mj_step = time.perf_counter_ns, mujoco.mj_step
    wall0 = time.perf_counter()
    P = V = None
    for k in range(K):
        c = k % 4096
        if c == 0:
            P, V = path.sample(np.arange(k, min(k + 4096, K)) * dt)
        t = k * dt
        q = data.qpos[qadr]
        Q[k], QV[k] = q, data.qvel[dadr]
        if faults.noise > 0:
            noise = rng_noise.normal(0.0, faults.noise, n)
        q_meas = q + noise
        t0 = clock()
        if command is None:
            step(t, q_meas, P[c], V[c], out=qd)
        else:
            command(t, q_meas, qd)
        step_ns[k] = clock() - t0
        QD[k], PDES[k] = qd, P[c]
        PACT[k] = robot.hand_positions(Q[k])
        BOX[k] = info.box
        relaxed[k], budget[k] = info.relaxed, info.budget_hit
        # ---- the command on its way to the actuators
        pending.append(qd.copy())
        if len(pending) > faults.delay:
            arriving = pending.popleft()
            if faults.drop > 0 and rng_drop.random() < faults.drop:
                dropped += 1
            else:
                v_cmd = arriving
        APPLIED[k] = v_cmd
        # ---- the physics until t + dt
        for s in range(sub):
            ts = t + s * h
            if push_dof:  # the pulses on at ts, summed per joint [N m]
                data.qfrc_applied[dadr] = 0.0
                for t_on, t_off, dof, torque in push_dof:
                    if t_on <= ts + 1e-12 < t_off:
                        data.qfrc_applied[dof] += torque
            data.ctrl[act] = q_ref + ratio * v_cmd
            for m_id, o in moving:  # the obstacles' own motions (the controller's copies)
                data.mocap_pos[m_id] = o.motion(ts)[0]
            mj_step(model, data)
            if scene_geoms and data.ncon:  # robot-scene contacts of this physics step
                hit = 0
                for c in data.contact[:data.ncon]:
                    if c.geom1 in scene_geoms or c.geom2 in scene_geoms:
                        hit += 1
                        deepest = min(deepest, float(c.dist))
                scene_contacts += hit
                scene_contact_steps += hit > 0
            q_ref += h * v_cmd
            over = np.abs(data.qvel[dadr]) - qd_max
            ve = float(over.max())
            if ve > vmax:
                vmax, v_at = ve, (int(over.argmax()), ts + h)
            fr = float(np.max(np.abs(data.qfrc_actuator[dadr]) / flim))
            if fr > fmax:
                fmax = fr
            if fr >= 1 - 1e-9:
                saturated += 1
        if not np.isfinite(data.qpos[qadr]).all():
            raise SimError(f"the simulation diverged at t = {t:.4g} s (non-finite joint "
                           f"positions); lower --bandwidth or --timestep")
    wall = time.perf_counter() - wall0
    # the final sample, after the last period
    Q[K], QV[K] = data.qpos[qadr], data.qvel[dadr]
    PDES[K] = path.sample(K * dt)[0]
    PACT[K] = robot.hand_positions(Q[K])
    t_all = np.arange(K + 1) * dt
    LIM = ctrl.gesture.limits_over(t_all)  # L(t) of every period, at once (as the planner)
    big = np.abs(LIM) >= BIG_LIMIT
    LIM[big] = np.copysign(np.inf, LIM[big])
    band = gesture_band(t_all, robot.q_min, robot.q_max, gl, gu, cfg.bounds.tau(T_d),
                        cfg.bounds.rho)
    collision = collision_metrics(robot, cfg, ctrl, Q, q0, t_all)
    collision.update(obstacle_metrics(ctrl, Q, t_all))
    if ctrl.scene is not None:
        collision.update(robot_scene_contacts=scene_contacts,
                         robot_scene_contact_steps=scene_contact_steps,
                         robot_scene_depth_m=max(-deepest, 0.0))
    sim_meta = {**asdict(sim), **asdict(faults), "substeps": sub,
                "kp": sm.kp.tolist(), "kv": sm.kv.tolist(), "force_limit": flim.tolist(),
                "mujoco": mujoco.__version__}
    traj = Trajectory(
        t=t_all, q=Q, qd=QD, qd_lower=BOX[:, 0], qd_upper=BOX[:, 1],
        limit_lower=LIM[:, 0], limit_upper=LIM[:, 1], band_lower=band[0], band_upper=band[1],
        p_des=PDES, p_act=PACT, relaxed=relaxed, step_us=step_ns / 1e3,
        q_min=robot.q_min.copy(), q_max=robot.q_max.copy(), qd_max=robot.qd_max.copy(),
        joint_names=list(robot.joint_names),
        meta={"robot": robot.model.name, "urdf": str(robot.urdf_path),
              "left_frame": robot.left_frame, "right_frame": robot.right_frame,
              "posture": {k: float(v) for k, v in robot.posture.items()},
              "torso": list(robot.torso_names),
              "package_dirs": list(robot.package_dirs), "duration": T_d, "record_every": 1,
              "steps": K, "relaxed_steps": ctrl.counters.relaxed_steps,
              "budget_hits": ctrl.counters.budget_hits,
              "limit_conflicts": ctrl.counters.limit_conflicts,
              **cfg.to_dict(), **collision, "task": task.source, "start": setup.start_mode,
              "source": "mujoco", "sim": sim_meta},
        budget_hit=budget)
    return SimRun(robot, traj, QV, APPLIED, max(vmax, 0.0), fmax, saturated, dropped, sim,
                  faults, wall, v_at)


class EffortWarning(UserWarning):
    """A push's torque is beyond the joint's effort limit (a fault the user asked for)."""


def _warn_pushes(faults: Faults, robot: DualArm, sm: SimModel) -> None:
    """One warning line per push whose torque is beyond its joint's actuator force limit (the
    URDF effort times ``force_scale``): the servo cannot resist it; the run goes on."""
    for p in faults.pushes:
        j = robot.joint_names.index(p.joint)
        limit = float(sm.force_limit[j])
        if abs(p.torque) > limit:
            warnings.warn_explicit(
                f"push of {p.torque:g} N m on {p.joint} is {abs(p.torque) / limit:.3g} times its "
                f"actuator limit {limit:.3g} N m (URDF effort x force scale): the servo cannot "
                f"hold the joint while it lasts; the run goes on", EffortWarning, "mgddf", 0,
                module="mgddf_pin.loops.sim")


# ---------------------------------------------------------------------- command line
