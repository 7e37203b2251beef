"""``mgddf sim --ros``: the MuJoCo robot of :mod:`mgddf_pin.loops.sim` as its own process,
publishing
its joint states and applying the commands of ``mgddf serve`` over DDS.

The simulation is :func:`mgddf_pin.loops.sim.simulate` itself (the same model, servo, faults and
record) with :class:`DdsCommands` as its command source. Each control period ``k``:

1. the simulated joint state is written on the joint-state topic: every arm joint and every
   locked joint (at its fixed value), sorted by name (not the controller's order), positions
   [rad or m] with the measurement noise, MuJoCo's velocities [rad/s] and actuator forces
   [N m], stamped ``stamp_0 + k dt`` (``stamp_0``: the wall clock at the start, whole ms);
2. the period waits for *its* command: the first one on the command topic whose DDS source
   timestamp is that stamp (:mod:`~mgddf_pin.loops.ros2.node` writes each step's command so).
   The state is written again every ``RESEND_S`` until its command comes (both sides read best
   effort: a sample lost on the way would otherwise hold the lock-step until ``wait``), and
   ``mgddf serve`` answers a state it gets twice with its last command; such a second answer
   (to this state or the one before) is counted in ``repeats``, any other command (a safe stop) in
   ``unmatched``, and neither is applied;
3. the command (in ``command_joints`` order) goes to the actuators as in the in-process loop
   (delay and drops included), and the physics runs to ``(k + 1) dt``.

So the loop runs in lock-step on simulated time: its result does not depend on how fast
either process runs, only that each command comes within ``wait`` seconds (else
:class:`~mgddf_pin.io.ros2.Ros2Error`: the controller is gone). Before the first period it waits
for both endpoints to match ``mgddf serve``'s (then ``SETTLE_S`` more, for the other side
to match ours); the resends of 2. also cover the first state, which a best-effort reader
may drop before it has matched the writer.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from cyclonedds.core import InstanceState, ReadCondition, SampleState, ViewState, WaitSet

from ...io.ros2 import Ros2Error, dds
from ...io.ros2.messages import Float64MultiArray, Header, JointState
from ...model.robot import DualArm

SETTLE_S = 0.5  # [s] after both endpoints matched, before the first state
RESEND_S = 2.0  # [s] a state is written again after this long without its command
_ANY = SampleState.Any | ViewState.Any | InstanceState.Any


class DdsCommands:
    """The command source of :func:`mgddf_pin.loops.sim.simulate` over DDS (module doc).

    topics: the joint-state and command topics; domain: the DDS domain id; wait: seconds to
    wait for the controller to appear and for each command; command_joints: the command's
    joint order (default: the robot's arm joints in the controller's order)."""

    def __init__(self, topics: dds.Topics, domain: int | None, wait: float = 30.0,
                 command_joints: list[str] | None = None) -> None:
        if not (isinstance(wait, int | float) and 0 < wait < float("inf")):
            raise Ros2Error(f"--ros-wait = {wait!r} s must be a finite number > 0")
        self.topics, self.domain = topics, dds.domain_id(domain)
        self.wait, self.command_joints = float(wait), command_joints
        self.unmatched = 0  # commands that answered no state of ours (safe stops)
        self.repeats = 0  # second answers to a state (to a resend of it)
        self.resent = 0  # states written again
        self.dp = None

    def bind(self, robot: DualArm, sm: Any) -> None:
        """Set up the messages for ``robot`` and its MuJoCo model ``sm`` (a
        :class:`~mgddf_pin.loops.sim.SimModel`), the DDS endpoints, and wait for the controller."""
        arm = list(robot.joint_names)
        order = arm if self.command_joints is None else list(self.command_joints)
        if sorted(order) != sorted(arm) or len(set(order)) != len(order):
            raise Ros2Error(f"--command-joints {order} is not a permutation of the arm joints "
                            f"{arm}")
        self._perm = np.array([order.index(j) for j in arm])  # command -> arm order
        names = sorted(arm + list(sm.locked))
        self._arm_at = np.array([names.index(j) for j in arm])
        self._pos = np.zeros(len(names))
        for j, value in sm.locked.items():
            self._pos[names.index(j)] = value
        self._vel, self._eff = np.zeros(len(names)), np.zeros(len(names))
        self._sm, self._n = sm, robot.n
        self._msg = JointState(Header(), names, self._pos, self._vel, self._eff)
        self.dp = dp = dds.participant(self.domain)
        self._writer = dds.writer(dp, self.topics.joint_states, JointState)
        self._reader = dds.reader(dp, self.topics.commands, Float64MultiArray)
        self._ws = WaitSet(dp)
        self._ws.attach(ReadCondition(self._reader, _ANY))
        end = time.monotonic() + self.wait
        while not (self._writer.get_matched_subscriptions()
                   and self._reader.get_matched_publications()):
            if time.monotonic() > end:
                raise Ros2Error(f"no controller on DDS domain {self.domain} within "
                                f"{self.wait:g} s (reading {self.topics.joint_states}, writing "
                                f"{self.topics.commands}); start `mgddf serve` with the same "
                                f"--domain-id, topics and CYCLONEDDS_URI")
            time.sleep(0.01)
        time.sleep(SETTLE_S)
        self._stamp0 = (time.time_ns() // 1_000_000) * 1_000_000
        self._answered = None  # the stamp of the last state answered

    def __call__(self, t: float, q_meas: np.ndarray, out: np.ndarray) -> None:
        """Write the joint state of time ``t`` [s] (posture ``q_meas`` [rad]) and its command
        (n,) [rad/s, arm order] into ``out`` when it comes (module doc)."""
        sm = self._sm
        stamp = self._stamp0 + int(round(t * 1e9))
        self._pos[self._arm_at] = q_meas
        self._vel[self._arm_at] = sm.data.qvel[sm.dof_adr]
        self._eff[self._arm_at] = sm.data.qfrc_actuator[sm.dof_adr]
        self._msg.header.stamp = dds.time_msg(stamp)
        self._writer.write(self._msg)
        data = self._answer(stamp)
        if data.shape != (self._n,):
            raise Ros2Error(f"a command on {self.topics.commands} has {data.size} values for "
                            f"{self._n} joints; give the controller and the simulation the "
                            f"same robot and --command-joints")
        out[...] = data[self._perm]

    def _answer(self, stamp: int) -> np.ndarray:
        now = time.monotonic()
        end = now + self.wait
        resend = now + RESEND_S
        while True:
            answer = None
            for s in self._reader.take(N=dds.DEPTH):  # every sample taken is counted
                info = s.sample_info
                if not info.valid_data:
                    continue
                if info.source_timestamp == stamp and answer is None:
                    answer = np.asarray(s.data, dtype=float)
                elif info.source_timestamp in (stamp, self._answered):
                    self.repeats += 1
                else:
                    self.unmatched += 1
            if answer is not None:
                self._answered = stamp
                return answer
            now = time.monotonic()
            if now > end:
                raise Ros2Error(f"no command for the joint state stamped {stamp} ns within "
                                f"{self.wait:g} s on {self.topics.commands}: the controller "
                                f"stopped or cannot keep up (--ros-wait)")
            if now > resend:
                self.resent += 1
                self._writer.write(self._msg)
                resend = now + RESEND_S
            self._ws.wait(int(min(end, resend, now + 0.1) * 1e9 - now * 1e9))
