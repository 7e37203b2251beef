"""``mgddf serve``'s loop: joint states and targets in over DDS, :mod:`~mgddf_pin.loops.ros2.live`,
commands and status out.

One thread, one DDS participant. Each turn of the loop waits (a Cyclone wait set, at most
until :meth:`.LiveController.deadline`, the next status, or 0.1 s) for a joint state or a
target, takes the targets first (each in turn, the last good one stays; up to 10 per topic
and turn, ROS 2's depth) and then every joint state in arrival order, each one a step or a
safe stop whose command is written at once, then the stale check
(:meth:`.LiveController.tick`), then the status once a second. Each command is written
with the DDS *source timestamp* of the robot time it is for (a step's: its joint state's
stamp), so a subscriber can tell which state a command answers and how old it is
(``mgddf sim --ros`` runs in lock-step on it; a ROS 2 subscriber sees it as
``message_info.source_timestamp``).

``/mgddf/status`` (``diagnostic_msgs/DiagnosticArray``, one ``DiagnosticStatus`` named
``mgddf: controller``): level OK, WARN (a safe stop, a rejected input, a relaxed step or a
limit conflict in the last second, or not started), STALE (no joint state for the timeout);
values: the counters of :class:`~mgddf_pin.loops.ros2.live.LiveCounters` and of the controller, the
joint states per second and the step's median and maximum time [us] over the last second.

At the end (:meth:`Node.shutdown`, on SIGINT or SIGTERM) the node stops the robot
(:meth:`.LiveController.shutdown`: a zero command, or a ramp to zero at the acceleration limit,
at most ``SHUTDOWN_S``), so that a ``JointGroupVelocityController``, which holds its last
command, is left at rest.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
from cyclonedds.core import InstanceState, ReadCondition, SampleState, ViewState, WaitSet
from cyclonedds.util import duration

from ...io.ros2 import dds
from ...io.ros2.messages import (
    DiagnosticArray,
    DiagnosticStatus,
    Float64MultiArray,
    Header,
    JointState,
    KeyValue,
    MultiArrayDimension,
    MultiArrayLayout,
    PoseStamped,
    TwistStamped,
)
from .live import Command, LiveController

SHUTDOWN_S = 2.0  # [s] the longest the final braking lasts before the zero command
MAX_WAIT_NS = 100_000_000  # [ns] the longest wait of a turn (the stop flag's latency)
RING = 100_000  # step times kept for the summary
_ANY = SampleState.Any | ViewState.Any | InstanceState.Any


class Node:
    """The DDS side of ``mgddf serve`` around ``live`` (module doc).

    topics: :class:`~mgddf_pin.io.ros2.dds.Topics`; domain: the DDS domain id (checked);
    status_period [s]; clock: the monotonic clock [ns] the stale check runs on.
    """

    def __init__(self, live: LiveController, topics: dds.Topics, domain: int,
                 status_period: float = 1.0,
                 clock: Callable[[], int] = time.monotonic_ns) -> None:
        self.live, self.topics, self.clock = live, topics, clock
        self.domain = dds.domain_id(domain)
        self.dp = dp = dds.participant(self.domain)
        self.joint_states = dds.reader(dp, topics.joint_states, JointState)
        self.commands = dds.writer(dp, topics.commands, Float64MultiArray)
        self.status_writer = dds.writer(dp, topics.status, DiagnosticArray)
        self.ws = WaitSet(dp)
        self._js_cond = ReadCondition(self.joint_states, _ANY)
        self.ws.attach(self._js_cond)
        self._targets = []  # (condition, reader, handler, hand)
        if live.play is None:
            for hand in (0, 1):
                for name, kind, handle in (
                        (topics.target(hand), PoseStamped, self._pose),
                        (topics.target_velocity(hand), TwistStamped, self._twist)):
                    r = dds.reader(dp, name, kind)
                    cond = ReadCondition(r, _ANY)
                    self.ws.attach(cond)
                    self._targets.append((cond, r, handle, hand))
        n = live.n
        self._msg = Float64MultiArray(
            MultiArrayLayout([MultiArrayDimension("joints", n, n)], 0), np.zeros(n))
        self._period_ns = int(round(status_period * 1e9))
        self._next_status = clock() + self._period_ns
        self._steps_ns = np.zeros(RING, np.int64)  # the last RING step times
        self._n_steps = 0
        self._period_mark = 0  # _n_steps at the last status
        self._states_mark = 0
        self._counts_mark: dict[str, int] = {}
        self._first_state = self._last_state = 0  # arrival [ns] of the first / last state
        self._first_cpu = self._last_cpu = 0.0  # the process's CPU time then [s]
        self.written = 0
        self.problems: list[str] = []  # the notes printed (each once)
        self.on_note: Callable[[str], None] = lambda message: None

    # ------------------------------------------------------------------ the loop
    def spin(self, stop: Callable[[], bool], max_turns: int | None = None) -> None:
        """Run turns (module doc) until ``stop()`` is true (or ``max_turns`` turns)."""
        live, clock, turns = self.live, self.clock, 0
        take, js_cond = self.joint_states.take, self._js_cond
        while not stop() and (max_turns is None or turns < max_turns):
            turns += 1
            now = clock()
            wait = min(live.deadline(now), self._next_status, now + MAX_WAIT_NS) - now
            triggered = self.ws.wait(wait) if wait > 0 else len(self._targets) + 1
            if triggered > 1 or not js_cond.triggered:  # a target (checked only then)
                for cond, reader, handle, hand in self._targets:
                    if cond.triggered:
                        self._take_targets(reader, handle, hand)
            try:
                samples = take(N=dds.DEPTH)
            except Exception as exc:  # bytes that do not decode as a JointState
                samples = ()
                live.undecodable("joint state", exc)
            for s in samples:
                if not s.sample_info.valid_data:  # a writer went away: no data
                    continue
                now = clock()
                try:
                    stamp = dds.stamp_ns(s.header)
                except ValueError:
                    stamp = None
                cmd = live.joint_state(stamp, s.name, s.position, s.velocity, now)
                if not self._first_state:
                    self._first_state, self._first_cpu = now, time.process_time()
                self._last_state, self._last_cpu = now, time.process_time()
                if cmd is not None:
                    if cmd.cause == "step":
                        self._steps_ns[self._n_steps % RING] = live.step_ns
                        self._n_steps += 1
                    self._write(cmd)
            cmd = live.tick(clock())
            if cmd is not None:
                self._write(cmd)
            if clock() >= self._next_status:
                self.publish_status()
            self._report_notes()

    def shutdown(self) -> None:
        """Stop the robot (module doc), publish the last status, wait for the commands to be
        delivered."""
        live, clock = self.live, self.clock
        end = clock() + int(SHUTDOWN_S * 1e9)
        period = int(round(live.ctrl.config.dt * 1e9))
        while live.started:
            cmd = live.shutdown(clock())
            if clock() > end:
                cmd.qd[...] = 0.0
            self._write(cmd)
            if not cmd.qd.any():
                break
            time.sleep(period / 1e9)
        self.publish_status()
        self._report_notes()
        try:
            self.commands.wait_for_acks(duration(milliseconds=500))
        except Exception:  # nobody to acknowledge: nothing to wait for
            pass

    # ------------------------------------------------------------------ reports
    def publish_status(self) -> dict:
        """Write ``/mgddf/status`` (module doc) and return its values."""
        live = self.live
        s = live.status()
        now = self.clock()
        k0, k1 = self._period_mark, self._n_steps
        recent = self._recent(k0, k1)
        states = s["states"] - self._states_mark
        period_s = max(now - (self._next_status - self._period_ns), 1) / 1e9
        values = {**s, "states_per_s": round(states / period_s, 1),
                  "step_us_median": round(float(np.median(recent)) / 1e3, 1) if recent.size
                  else 0.0,
                  "step_us_max": round(float(recent.max()) / 1e3, 1) if recent.size else 0.0}
        changed = [k for k in ("brakes", "rejected", "controller_rejected", "targets_rejected",
                               "relaxed_steps", "limit_conflicts", "budget_hits", "not_started")
                   if s[k] > self._counts_mark.get(k, 0)]
        if live.stale:
            level, message = DiagnosticStatus.STALE, (f"no joint state for {live.timeout:g} s: "
                                                      f"braking")
        elif not live.started:
            level, message = DiagnosticStatus.WARN, (f"waiting for a joint state on "
                                                     f"{self.topics.joint_states}")
        elif changed:
            level, message = DiagnosticStatus.WARN, "in the last period: " + ", ".join(changed)
        else:
            level, message = DiagnosticStatus.OK, f"stepping ({states} joint states)"
        msg = DiagnosticArray(
            Header(dds.time_msg(time.time_ns()), ""),
            [DiagnosticStatus(level, "mgddf: controller", message, live.robot.model.name,
                              [KeyValue(k, f"{v:g}" if isinstance(v, float) else str(v))
                               for k, v in values.items()])])
        self.status_writer.write(msg)
        self._period_mark, self._states_mark = k1, s["states"]
        self._counts_mark = {k: s[k] for k in s}
        self._next_status += self._period_ns
        if self._next_status <= now:  # late by more than a period: the next one a period on
            self._next_status = now + self._period_ns
        return values

    def summary(self) -> dict:
        """The run's figures: the counters, joint states per second between the first and the
        last, the process's CPU time per joint state between them (all its threads, DDS's
        included) [us], the step's median, 99th percentile and maximum [us] (over the last
        ``RING`` steps), commands written."""
        s = self.live.status()
        span = (self._last_state - self._first_state) / 1e9
        recent = self._recent(max(0, self._n_steps - RING), self._n_steps)
        pct = (np.percentile(recent, [50, 99]) / 1e3 if recent.size else (0.0, 0.0))
        per = max(s["states"] - 1, 1)
        return {**s, "states_per_s": (s["states"] - 1) / span if span > 0 else 0.0,
                "cpu_us_per_state": (self._last_cpu - self._first_cpu) / per * 1e6,
                "step_us_median": float(pct[0]), "step_us_p99": float(pct[1]),
                "step_us_max": float(recent.max()) / 1e3 if recent.size else 0.0,
                "commands_written": self.written, "domain_id": self.domain}

    # ------------------------------------------------------------------ inside
    def _recent(self, k0: int, k1: int) -> np.ndarray:
        k0 = max(k0, k1 - RING)
        idx = np.arange(k0, k1) % RING
        return self._steps_ns[idx]

    def _write(self, cmd: Command) -> None:
        self._msg.data = cmd.qd
        if cmd.stamp_ns >= 0:
            self.commands.write(self._msg, timestamp=cmd.stamp_ns)
        else:  # a stamp before 1970: DDS has no such source time
            self.commands.write(self._msg)
        self.written += 1

    def _take_targets(self, reader, handle, hand: int) -> None:
        """Every target waiting on ``reader``, in arrival order (the last good one stays)."""
        try:
            samples = reader.take(N=dds.DEPTH)
        except Exception as exc:
            self.live.undecodable("target", exc)
            return
        for s in samples:
            if s.sample_info.valid_data:
                handle(s, hand)

    def _pose(self, m: PoseStamped, hand: int) -> None:
        p, o = m.pose.position, m.pose.orientation
        self.live.target(hand, m.header.frame_id, (p.x, p.y, p.z), (o.x, o.y, o.z, o.w))

    def _twist(self, m: TwistStamped, hand: int) -> None:
        v, w = m.twist.linear, m.twist.angular
        self.live.target_velocity(hand, m.header.frame_id, (v.x, v.y, v.z), (w.x, w.y, w.z),
                                  self.clock())

    def _report_notes(self) -> None:
        for message in self.live.new_notes():
            self.problems.append(message)
            self.on_note(message)
