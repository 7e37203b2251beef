"""The controller driven by a robot's messages: one step per joint state, the safe stop when
the robot's state is stale or bad. No DDS here: :mod:`~mgddf_pin.loops.ros2.node` feeds it the
decoded messages and its clock, a test feeds it the same with a clock of its own.

**The step.** A joint state (stamp ``s`` [ns], names, positions [rad or m]) whose joints
include every controlled joint (by name, any order, others ignored), all finite, with a stamp
after the last good one, gives one :meth:`.Controller.step` at::

    t = (s - s_0) / 1e9 + offset        [s]   (s_0: the first good state's stamp)

and its command (n,) [rad/s] in the command's joint order. ``offset`` is 0 unless safe stops
ran the controller's clock past the robot's (below): then the robot's times are shifted just
enough that the controller's time never goes back. The first good state starts the run
(:meth:`.Controller.reset` at its posture, clipped into the URDF limits when it is within
``START_TOL`` outside them; further out the run does not start and the state is counted in
``not_started``).

**The safe stop.** A joint state that is *out of order* (stamp not after the last good one;
the last good state itself again, same stamp and positions, is a resend: the last command sent
is written again with that stamp, its step's or a safe stop's sent since),
*incomplete* (a controlled joint missing or named twice, positions not one per name, a stamp
that is not a time, bytes that do not decode) or *NaN* (a controlled joint's position not
finite), a step the controller *rejects* (:class:`.StepInputError`, or any other
:class:`.MGDDFError` of the step), and no joint state at all
for ``timeout`` (*stale*: then once per control period ``dt`` until one comes) each give
:meth:`.Controller.brake` instead: the braking command nearest rest inside every hard limit
(the controller's contract, C3), at the time::

    t_b = max(t_last, t_good + (now - now_good))      [s]

(``t_good``, ``now_good``: the last good state's time and arrival on the node's clock;
``t_last``: the last command's time) and the posture the robot should have reached::

    q_hat = q_good + sum over the commands since of  qd_k (t_(k+1) - t_k)        [rad]

the last good measurement advanced by the commands sent since, each held until the next.
Why not the last good ``q`` itself: braking from a posture that never moves keeps asking for
the same motion. Where the measured joint lies outside its moving limits (MGDDF lets it trail
them, ``margin excess``), the brake's box is ``qd >= nu (L - q) > 0`` and a stale ``q`` would
keep that command forever, through the band and, given time, the URDF limit. From ``q_hat`` it
is what the planner's proof covers: ``q_hat`` moves inward at ``nu (L - q_hat)`` and stops
at ``L``. Without an acceleration limit each command (in eq. 34's box on the URDF limits)
keeps ``q_hat + h qd`` inside them for any hold ``h <= 1 / nu``, the stale timeout's included
(default 50 ms against 1 / nu = 500 ms); with one, the viable box assumes a new command every
``dt``, and a hold beyond it is not covered.
The next good state resumes stepping from the measured posture. Each case is counted
(:class:`LiveCounters`); nothing here raises on a robot's input.

**Targets.** Without any, each hand holds where it was at the first good state (and its start
orientation). A pose (``position`` [m], quaternion ``x y z w``, in the robot's root frame:
``frame_id`` empty or the URDF's root link) replaces the hand's target until the next; its
orientation is used only when the orientation task is on. A velocity (linear [m/s], angular
[rad/s]) is added as feed-forward for ``timeout`` after it arrives, then dropped. ``play``
replaces all of it by a task's trajectory from the first good posture (``mgddf serve
--play``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass

import numpy as np

from ...exceptions import MGDDFError
from ...io.ros2 import Ros2Error
from ...maths.hand_paths import HandPath
from ...step.controller import Controller
from ...step.tasks.orientation import OrientationPath, hand_rotations, rotation_from_quat

START_TOL = 0.01  # [rad or m] how far outside a URDF limit the first posture may be
CAUSES = ("stale", "out_of_order", "incomplete", "nan", "rejected")
_MAX_LAYOUTS = 64  # name lists remembered (a robot sends one)

Play = Callable[[np.ndarray], tuple[HandPath, OrientationPath | None]]


@dataclass
class LiveCounters:
    """Counts since the start: ``states`` received, ``repeated`` (the last good state again,
    same stamp and positions: a resend, answered by the last command again with its stamp;
    not stepped), ``steps`` (commands from a step),
    ``brakes`` (commands from the safe stop), the safe stops' causes (``stale``: episodes of no
    joint state for ``timeout``, each braked once per period; ``out_of_order``, ``incomplete``,
    ``nan``: states; ``rejected``: steps the controller refused), ``shutdown``: the commands
    of the stop at the end (:meth:`LiveController.shutdown`, not among the brakes),
    ``not_started``: states that could not start the
    run, ``targets`` received and ``targets_rejected``."""

    states: int = 0
    repeated: int = 0
    steps: int = 0
    brakes: int = 0
    stale: int = 0
    out_of_order: int = 0
    incomplete: int = 0
    nan: int = 0
    rejected: int = 0
    shutdown: int = 0
    not_started: int = 0
    targets: int = 0
    targets_rejected: int = 0

    def to_dict(self) -> dict[str, int]:
        return asdict(self)


@dataclass
class Command:
    """A command to publish: ``qd`` (n,) [rad/s] in the command's joint order (a buffer reused
    by the next call: send or copy it), ``stamp_ns`` the robot time [ns] it is for (a step's:
    its joint state's stamp), ``cause``: ``"step"``, ``"resend"`` (the last command again, for
    the last good joint state sent again) or the safe stop's cause."""

    qd: np.ndarray
    stamp_ns: int
    cause: str


class LiveController:
    """One :class:`.Controller` fed by a robot's joint states and targets (module doc).

    ctrl: the controller (not yet reset); timeout: seconds without a joint state after which
    the robot is braked; command_joints: the command's joint order (a permutation of
    ``ctrl.robot.joint_names``, the default); play: a function of the start posture giving the
    hands' path and orientations to play instead of the target topics; root_frame: the frame
    the targets are in (default: the URDF's root link).

    Times: ``now_ns`` arguments are the caller's monotonic clock [ns]; stamps are the robot's
    [ns].
    """

    def __init__(self, ctrl: Controller, timeout: float = 0.05,
                 command_joints: Sequence[str] | None = None, play: Play | None = None,
                 root_frame: str | None = None) -> None:
        if not (isinstance(timeout, int | float) and math.isfinite(timeout) and timeout > 0):
            raise Ros2Error(f"--timeout = {timeout!r} s must be a finite number > 0")
        self.ctrl, self.robot = ctrl, ctrl.robot
        names = list(self.robot.joint_names)
        order = names if command_joints is None else list(command_joints)
        if sorted(order) != sorted(names):
            unknown = [j for j in order if j not in names]
            missing = [j for j in names if j not in order]
            raise Ros2Error(f"the command joint order names {len(order)} joints for the "
                            f"{len(names)} controlled ones (unknown: {unknown[:4]}, missing: "
                            f"{missing[:4]}{' ...' if len(missing) > 4 else ''}, or repeated); "
                            f"give each controlled joint once (mgddf serve prints them)")
        self.joint_names, self.command_joints = names, order
        self._perm = np.array([names.index(j) for j in order])
        n = self.n = len(names)
        self.timeout = float(timeout)
        self._timeout_ns = int(round(timeout * 1e9))
        self._dt_ns = int(round(ctrl.config.dt * 1e9))
        self.play = play
        self.root_frame = root_frame if root_frame is not None else _root_link(self.robot)
        self.counters = LiveCounters()
        self._a_max = ctrl.config.accel_limits(names)  # (n,) [rad/s^2] or None
        self._maps: dict[tuple[str, ...], np.ndarray | str] = {}
        self._notes: dict[str, int] = {}  # problem message -> count
        self._reported: set[str] = set()
        # the run's state
        self.started = False
        self._first_ns = self._stamp_good = 0
        self._offset = self._t = self._t_good = 0.0
        self._now_msg = self._now_good = self._next_brake = 0
        self._stale = False
        self._q_hat, self._qd, self._cmd = np.zeros(n), np.zeros(n), np.zeros(n)
        self._q_good = np.full(n, np.nan)  # the last good state's posture
        self.step_ns = 0  # the last Controller.step's duration [ns]
        # the targets (live topics)
        self._path: HandPath | None = None
        self._p, self._v = np.zeros((2, 3)), np.zeros((2, 3))
        self._w, self._R = np.zeros((2, 3)), np.tile(np.eye(3), (2, 1, 1))
        self._v_now, self._w_now = np.zeros((2, 3)), np.zeros((2, 3))
        self._v_at = [None, None]  # when each hand's velocity arrived [ns]

    # ------------------------------------------------------------------ joint states
    def joint_state(self, stamp_ns: int | None, names: Sequence[str], position: Sequence[float],
                    velocity: Sequence[float], now_ns: int) -> Command | None:
        """A joint state received at ``now_ns``: the command to publish (a step's or a safe
        stop's), or None before the run has started. ``stamp_ns`` None: the stamp was not a
        time (counted as incomplete)."""
        c = self.counters
        c.states += 1
        self._now_msg, self._stale = now_ns, False
        idx = self._indices(names, len(position))
        cause, q = None, None
        if stamp_ns is None or idx is None:
            cause = "incomplete"
            if stamp_ns is None:
                self.note("a joint state's stamp is not a ROS 2 time (nanosec >= 1e9)")
        else:
            q = np.asarray(position, dtype=float)[idx]
            if not math.isfinite(q.dot(q)):
                cause = "nan"
                bad = [self.joint_names[i] for i in np.flatnonzero(~np.isfinite(q))]
                self.note(f"a joint state has non-finite positions for {bad}")
            elif self.started and stamp_ns == self._stamp_good and np.array_equal(q, self._q_good):
                c.repeated += 1  # the last good state again (a resend): the last command
                return Command(self._cmd, stamp_ns, "resend")  # again, with its stamp
            elif self.started and stamp_ns <= self._stamp_good:
                cause = "out_of_order"
                self.note("a joint state's stamp is not after the last good one (out of "
                           "order, repeated, or the robot's clock went back)")
        if cause is not None:
            setattr(c, cause, getattr(c, cause) + 1)
            return self._brake(now_ns, cause) if self.started else None
        if not self.started and not self._start(stamp_ns, q, velocity, len(names), idx, now_ns):
            return None
        t = (stamp_ns - self._first_ns) / 1e9 + self._offset
        if t < self._t:  # safe stops ran ahead of the robot's clock: shift the robot's times
            self._offset += self._t - t
            t = self._t
        p_des, v_des = self._targets(t, now_ns)
        t0 = time.perf_counter_ns()
        try:
            self.ctrl.step(t, q, p_des, v_des, out=self._qd)
        except MGDDFError as exc:  # StepInputError; any other error of the step, the same
            c.rejected += 1
            self.note(f"the controller rejected a step: {exc}")
            return self._brake(now_ns, "rejected")
        self.step_ns = time.perf_counter_ns() - t0
        self._t = self._t_good = t
        self._now_good, self._stamp_good = now_ns, stamp_ns
        self._q_hat[...] = q
        self._q_good[...] = q
        c.steps += 1
        return self._command(stamp_ns, "step")

    def tick(self, now_ns: int) -> Command | None:
        """The safe stop of a stale robot (no joint state for ``timeout``), once per control
        period, or None."""
        if not self.started or now_ns - self._now_msg < self._timeout_ns \
                or now_ns < self._next_brake:
            return None
        if not self._stale:
            self._stale = True
            self.counters.stale += 1
            self.note(f"no joint state for {self.timeout:g} s (stale): braking")
        self._next_brake = now_ns + self._dt_ns
        return self._brake(now_ns, "stale")

    def shutdown(self, now_ns: int) -> Command | None:
        """The next command of the stop at the end of the run (counted in ``shutdown``; None
        before the run has started): zero at once without an acceleration limit (zero lies in
        the URDF limits' box, eq. 34, at any posture inside them), else each joint's last
        command brought to zero at its acceleration limit, ``a dt`` per call: the stopping
        manoeuvre the viable box keeps possible. The caller sends one per control period
        until the command is zero."""
        if not self.started:
            return None
        if self._a_max is None:
            self._qd[...] = 0.0
        else:
            step = self._a_max * self.ctrl.config.dt
            np.copysign(np.maximum(np.abs(self._qd) - step, 0.0), self._qd, out=self._qd)
        self.counters.shutdown += 1
        t = max(self._t, self._t_good + (now_ns - self._now_good) / 1e9)
        return self._command(self._first_ns + int(round((t - self._offset) * 1e9)), "shutdown")

    def deadline(self, now_ns: int) -> int:
        """When :meth:`tick` next has something to do [ns, the caller's clock]."""
        if not self.started:
            return now_ns + 1_000_000_000
        stale_at = self._now_msg + self._timeout_ns
        return stale_at if now_ns < stale_at else max(self._next_brake, now_ns)

    @property
    def stale(self) -> bool:
        """The robot is being braked for want of joint states."""
        return self._stale

    @property
    def t(self) -> float:
        """The last command's controller time [s]."""
        return self._t

    # ------------------------------------------------------------------ targets
    def target(self, hand: int, frame_id: str, position: Sequence[float],
               quat_xyzw: Sequence[float]) -> bool:
        """Hand ``hand``'s (0 left, 1 right) target pose: ``position`` [m], orientation as the
        quaternion ``x y z w`` (used when the orientation task is on); True when accepted."""
        self.counters.targets += 1
        problem = self._frame_problem(frame_id)
        p = np.asarray(position, dtype=float)
        if problem is None and not np.isfinite(p).all():
            problem = "a target position is not finite"
        R = None
        if problem is None and self.ctrl.orientation is not None:
            x, y, z, w = (float(v) for v in quat_xyzw)
            try:
                R = rotation_from_quat([w, x, y, z])
            except MGDDFError as exc:
                problem = f"a target orientation is not a rotation: {exc}"
        if problem is not None:
            self.counters.targets_rejected += 1
            self.note(problem)
            return False
        self._p[hand] = p
        if R is not None:
            self._R[hand] = R
        return True

    def target_velocity(self, hand: int, frame_id: str, linear: Sequence[float],
                        angular: Sequence[float], now_ns: int) -> bool:
        """Hand ``hand``'s target velocity (linear [m/s], angular [rad/s]), fed forward for
        ``timeout`` from ``now_ns``; True when accepted."""
        self.counters.targets += 1
        problem = self._frame_problem(frame_id)
        v, w = np.asarray(linear, dtype=float), np.asarray(angular, dtype=float)
        if problem is None and not (np.isfinite(v).all() and np.isfinite(w).all()):
            problem = "a target velocity is not finite"
        if problem is not None:
            self.counters.targets_rejected += 1
            self.note(problem)
            return False
        self._v[hand], self._w[hand] = v, w
        self._v_at[hand] = now_ns
        return True

    def undecodable(self, what: str, exc: Exception) -> None:
        """A message that does not decode: counted as an incomplete joint state (``what`` =
        ``"joint state"``) or a rejected target."""
        c = self.counters
        if what == "joint state":
            c.states += 1
            c.incomplete += 1
        else:
            c.targets += 1
            c.targets_rejected += 1
        self.note(f"a {what} does not decode ({exc})")

    # ------------------------------------------------------------------ reports
    def status(self) -> dict[str, float | int]:
        """The counters, the controller's (relaxed steps, limit conflicts, budget hits,
        rejected calls) and the controller time ``t`` [s]."""
        cc = self.ctrl.counters
        return {**self.counters.to_dict(), "relaxed_steps": cc.relaxed_steps,
                "limit_conflicts": cc.limit_conflicts, "budget_hits": cc.budget_hits,
                "controller_rejected": cc.rejected, "t": self._t}

    def new_notes(self) -> list[str]:
        """The problems seen since the last call that were never reported before (each
        message once)."""
        fresh = [m for m in self._notes if m not in self._reported]
        self._reported.update(fresh)
        return fresh

    # ------------------------------------------------------------------ inside
    def note(self, message: str) -> None:
        """Record a problem (:meth:`new_notes` reports each message once)."""
        if message in self._notes or len(self._notes) < 100:
            self._notes[message] = self._notes.get(message, 0) + 1

    def _indices(self, names: Sequence[str], n_pos: int) -> np.ndarray | None:
        """Where each controlled joint is in ``names`` (None: incomplete, noted)."""
        key = tuple(names)
        hit = self._maps.get(key)
        if hit is None:
            where: dict[str, int] = {}
            repeated = set()
            for i, name in enumerate(key):
                if name in where:
                    repeated.add(name)
                where.setdefault(name, i)
            missing = [j for j in self.joint_names if j not in where]
            twice = [j for j in self.joint_names if j in repeated]
            if missing:
                hit = f"a joint state misses the controlled joints {missing}"
            elif twice:
                hit = f"a joint state names the controlled joints {twice} more than once"
            else:
                hit = np.array([where[j] for j in self.joint_names])
            if len(self._maps) < _MAX_LAYOUTS:
                self._maps[key] = hit
        if isinstance(hit, str):
            self.note(hit)
            return None
        if n_pos != len(key):
            self.note(f"a joint state has {n_pos} positions for {len(key)} names")
            return None
        return hit

    def _start(self, stamp_ns: int, q: np.ndarray, velocity: Sequence[float], n_names: int,
               idx: np.ndarray, now_ns: int) -> bool:
        """Reset the controller at the first good state (module doc) with its velocities as
        the start velocity when they are given and finite; False if it cannot start."""
        robot = self.robot
        over = np.maximum(robot.q_min - q, q - robot.q_max)
        if over.max() > START_TOL:
            j = int(over.argmax())
            self.counters.not_started += 1
            self.note(f"not starting: joint {self.joint_names[j]!r} is at {q[j]:.4g}, "
                       f"{over[j]:.3g} outside its URDF limits [{robot.q_min[j]:.4g}, "
                       f"{robot.q_max[j]:.4g}] (more than {START_TOL:g}); check the URDF, the "
                       f"joint names and the robot's zero positions")
            return False
        q0 = np.clip(q, robot.q_min, robot.q_max)
        qd0 = None
        if len(velocity) == n_names:
            v = np.asarray(velocity, dtype=float)[idx]
            qd0 = v if np.isfinite(v).all() else None
        try:
            self.ctrl.reset(q0, qd0)
            if self.play is not None:
                path, orientation = self.play(q0)
                self._path = path
                if orientation is not None and self.ctrl.orientation is not None:
                    self.ctrl.orientation.set_target(orientation.sample)
            else:
                self._p[...] = robot.hand_positions(q0)
                self._R[...] = hand_rotations(robot, q0)
                if self.ctrl.orientation is not None:
                    self.ctrl.orientation.set_target(self._orientation_target)
        except MGDDFError as exc:
            self.counters.not_started += 1
            self.note(f"not starting: {exc}")
            return False
        self.started = True
        self._first_ns, self._offset, self._t = stamp_ns, 0.0, 0.0
        self._t_good, self._now_good = 0.0, now_ns
        self._q_hat[...] = q0
        return True

    def _targets(self, t: float, now_ns: int) -> tuple[np.ndarray, np.ndarray]:
        """The hands' targets ``(p_des, v_des)`` (2, 3) at controller time ``t``."""
        if self._path is not None:
            return self._path.sample(t)
        for h in (0, 1):
            at = self._v_at[h]
            fresh = at is not None and now_ns - at <= self._timeout_ns
            self._v_now[h] = self._v[h] if fresh else 0.0
            self._w_now[h] = self._w[h] if fresh else 0.0
        return self._p, self._v_now

    def _orientation_target(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        return self._R, self._w_now

    def _frame_problem(self, frame_id: str) -> str | None:
        if frame_id in ("", self.root_frame):
            return None
        return (f"a target is in frame {frame_id!r}; give it in the robot's root frame "
                f"{self.root_frame!r} (or an empty frame_id)")

    def _brake(self, now_ns: int, cause: str) -> Command | None:
        """The safe stop at ``t_b`` from ``q_hat`` (module doc)."""
        t_b = max(self._t, self._t_good + (now_ns - self._now_good) / 1e9)
        self._q_hat += self._qd * (t_b - self._t)  # the last command, held until now
        try:
            self.ctrl.brake(t_b, self._q_hat, out=self._qd)
        except MGDDFError as exc:  # not reachable with a finite q_hat and t_b >= t
            self.counters.rejected += 1
            self.note(f"the controller rejected a safe stop: {exc}")
            return None
        self._t = t_b
        self.counters.brakes += 1
        stamp = self._first_ns + int(round((t_b - self._offset) * 1e9))
        return self._command(stamp, cause)

    def _command(self, stamp_ns: int, cause: str) -> Command:
        np.take(self._qd, self._perm, out=self._cmd)
        return Command(self._cmd, stamp_ns, cause)


def _root_link(robot) -> str:
    """The URDF's root link: the first body frame of the Pinocchio model."""
    import pinocchio as pin

    for frame in robot.full_model.frames:
        if frame.type == pin.FrameType.BODY:
            return frame.name
    return ""
