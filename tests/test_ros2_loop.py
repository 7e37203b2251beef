"""``mgddf serve`` and ``mgddf sim --ros`` over real DDS (Cyclone), every packet on this
machine: CYCLONEDDS_URI is robots/cyclonedds-loopback.xml (the loopback interface only,
multicast off, 127.0.0.1 the only peer) and each test has a domain id of its own.

Nothing here is timed: the closed loop runs in lock-step on simulated time, the fault test
waits for each answer (generous limits only to detect a hang) and counts."""

from __future__ import annotations

import itertools
import json
import math
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("cyclonedds")
pytest.importorskip("mujoco")

ROOT = Path(__file__).resolve().parents[1]
LOOPBACK = ROOT / "robots" / "cyclonedds-loopback.xml"
os.environ["CYCLONEDDS_URI"] = LOOPBACK.as_uri()  # before any participant of this process

from cyclonedds.core import (  # noqa: E402
    InstanceState,
    ReadCondition,
    SampleState,
    ViewState,
    WaitSet,
)

from mgddf_pin.io.record import Trajectory  # noqa: E402
from mgddf_pin.io.ros2 import dds  # noqa: E402
from mgddf_pin.io.ros2 import messages as m  # noqa: E402
from mgddf_pin.io.taskfile import DEFAULT_TASK, load_task  # noqa: E402
from mgddf_pin.loops import sim  # noqa: E402

pytestmark = pytest.mark.xdist_group("dds")  # one worker: DDS traffic on lo, one test at a time

DURATION = 3.0  # [s] the ball catch of tests/test_sim.py: the whole gesture and path
HANG = 300  # [s] limits that only catch a hang
WAIT = 120  # [s] `mgddf sim --ros --ros-wait`: below HANG, so that a stalled loop ends in the
# simulation's own error (which state went unanswered), not in this test's timeout
_DOMAINS = itertools.count()


def _domain() -> int:
    """A domain id for this test in this run (pid-based, so that runs side by side differ), in
    [1, 101]: a domain's UDP ports are 7400 + 250 d + ..., and above d = 101 they fall in
    Linux's ephemeral range (32768-60999), where any other process's socket can hold them
    (ROS 2's own advice: domain ids 0-101 on Linux)."""
    return 1 + (os.getpid() * 7 + next(_DOMAINS)) % 101


def _env() -> dict:
    env = dict(os.environ, CYCLONEDDS_URI=LOOPBACK.as_uri())
    env.pop("ROS_DOMAIN_ID", None)
    return env


def _mgddf(*args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "mgddf_pin.commands.cli", *args], env=_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def _stop(proc: subprocess.Popen) -> tuple[str, str]:
    """SIGINT to a `mgddf serve` this test started; its output."""
    proc.send_signal(signal.SIGINT)
    try:
        return proc.communicate(timeout=HANG)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise


def test_loopback_configuration_keeps_dds_on_this_machine():
    text = LOOPBACK.read_text()
    assert '<NetworkInterface name="lo"/>' in text
    assert "<AllowMulticast>false</AllowMulticast>" in text
    assert text.count("<Peer ") == 1 and '<Peer address="127.0.0.1"/>' in text


def test_ball_catch_over_dds_is_the_in_process_sim(tmp_path):
    """`mgddf sim --ros` against `mgddf serve --play` (the command in reversed joint order on
    both sides): 0 URDF excess, tracking within 2x of the in-process sim at the same rate --
    in fact the same run: lock-step on simulated time gives the in-process trajectory to the
    last bits of t (the stamps are whole nanoseconds)."""
    d = str(_domain())
    task = load_task(DEFAULT_TASK)
    order = ",".join(reversed(task.build_robot().joint_names))
    common = ["--duration", str(DURATION), "--domain-id", d, "--command-joints", order]
    serve = _mgddf("serve", "--play", "--timeout", "600", "--json", *common)
    out = tmp_path / "dds.npz"
    robot = _mgddf("sim", "--ros", "--ros-wait", str(WAIT), "--out", str(out), "--json",
                   *common)
    try:
        task.trajectory.duration = DURATION
        ref = sim.simulate(task)  # meanwhile, in this process
        sim_out, sim_err = robot.communicate(timeout=HANG)
    finally:
        if robot.poll() is None:
            robot.kill()
        served, banner = _stop(serve)
    assert robot.returncode == 0, f"{sim_err}\nmgddf serve: {served}\n{banner[-2000:]}"
    ref_m = ref.metrics()
    got = json.loads(sim_out)
    assert got["steps"] == ref_m["steps"] == 3000
    assert got["max_limit_excess_deg"] == 0 == ref_m["max_limit_excess_deg"]
    assert got["max_tracking_error_m"] <= 2 * ref_m["max_tracking_error_m"]
    traj = Trajectory.load(out)
    assert np.abs(traj.q - ref.traj.q).max() < 1e-9  # [rad] the same run
    assert traj.meta["ros2"]["unmatched"] == 0
    counters = json.loads(served)
    assert counters["steps"] == 3000 and counters["states"] == 3000 + counters["repeated"]
    assert counters["brakes"] == 0 and counters["shutdown"] >= 1
    assert counters["relaxed_steps"] == counters["limit_conflicts"] == 0
    assert order.replace(",", ", ") in banner  # the order, printed at the start


class Robot:
    """The test as a robot on DDS: writes joint states, reads commands and status."""

    def __init__(self, domain: int):
        self.dp = dds.participant(domain)
        self.js = dds.writer(self.dp, "/joint_states", m.JointState)
        self.pose = dds.writer(self.dp, "/mgddf/left_target", m.PoseStamped)
        self.cmd = dds.reader(self.dp, "/velocity_controller/commands", m.Float64MultiArray)
        self.status = dds.reader(self.dp, "/mgddf/status", m.DiagnosticArray)
        self.ws = WaitSet(self.dp)
        self.ws.attach(ReadCondition(self.cmd, SampleState.Any | ViewState.Any
                                     | InstanceState.Any))
        self.received: list = []  # (source timestamp, data)
        end = time.monotonic() + HANG
        while not (self.js.get_matched_subscriptions() and self.cmd.get_matched_publications()
                   and self.pose.get_matched_subscriptions()):
            assert time.monotonic() < end, "mgddf serve never appeared"
            time.sleep(0.01)
        time.sleep(0.5)

    def _take(self) -> int:
        new = [(s.sample_info.source_timestamp, np.asarray(s.data)) for s in
               self.cmd.take(N=100) if s.sample_info.valid_data]
        self.received += new
        return len(new)

    def send(self, stamp_ns, names, position, answered=True):
        """Write a joint state; wait for its command (``answered``: the one with its stamp,
        written again until it comes) or for any new command."""
        msg = m.JointState(m.Header(dds.time_msg(stamp_ns)), names, position)
        self.js.write(msg)
        end, again = time.monotonic() + HANG, time.monotonic() + 2
        start = len(self.received)
        while True:
            self._take()
            fresh = self.received[start:]
            if answered and any(ts == stamp_ns for ts, _ in fresh):
                return
            if not answered and fresh:
                return
            assert time.monotonic() < end, f"no command for the state stamped {stamp_ns}"
            if answered and time.monotonic() > again:
                self.js.write(msg)
                again = time.monotonic() + 2
            self.ws.wait(100_000_000)


def test_a_state_sent_again_gets_the_last_command_again():
    """The robot's copy of a command can be lost (best-effort readers): the robot writes the
    state again, and `mgddf serve` answers it with the last command it sent, stamped as that
    state, without a second step: the step's command when it comes at once, the safe stop's
    after the stale brakes of a pause (before, nothing came, and a robot waiting for that
    state's answer -- `mgddf sim --ros` -- waited until --ros-wait)."""
    d = _domain()
    serve = _mgddf("serve", "--domain-id", str(d), "--json")  # the 50 ms stale timeout
    try:
        bot = Robot(d)
        from mgddf_pin.model.robot import load_humanoid

        names = list(load_humanoid().joint_names)
        pos = load_task(DEFAULT_TASK).setup().q0
        s0 = 2_000 * 10**9
        for k in range(3):
            bot.send(s0 + k * 10**6, names, pos + 1e-3 * k)
        last = s0 + 2 * 10**6
        for pause in (0.0, 0.3):  # 0.3 s: stale brakes, one per period, before the resend
            time.sleep(pause)
            start = len(bot.received)
            bot.send(last, names, pos + 2e-3)  # the last state again: waits for its answer
            got = bot.received
            i = next(j for j in range(len(got) - 1, start - 1, -1) if got[j][0] == last)
            assert i > 0 and np.array_equal(got[i][1], got[i - 1][1])  # the last one sent
    finally:
        out, _ = _stop(serve)
    c = json.loads(out)
    assert c["steps"] == 3 and c["repeated"] >= 2 and c["stale"] >= 1


def test_the_simulation_writes_an_unanswered_state_again(tmp_path):
    """`mgddf sim --ros` against this test as the controller, which ignores the first copy of
    one state and answers another twice: the simulation writes the ignored state again and
    goes on, counts the second answer in ``repeats``, applies neither twice."""
    d = _domain()
    from mgddf_pin.model.robot import load_humanoid

    n = load_humanoid().n
    dp = dds.participant(d)
    js = dds.reader(dp, "/joint_states", m.JointState)
    cmd = dds.writer(dp, "/velocity_controller/commands", m.Float64MultiArray)
    ws = WaitSet(dp)
    ws.attach(ReadCondition(js, SampleState.Any | ViewState.Any | InstanceState.Any))
    out = tmp_path / "sim.npz"
    robot = _mgddf("sim", "--ros", "--ros-wait", str(HANG), "--duration", "0.02", "--out",
                   str(out), "--json", "--domain-id", str(d))
    zero = m.Float64MultiArray(data=np.zeros(n))
    stamps: list[int] = []  # the states, in order (a state written again: a copy)
    copies: Counter[int] = Counter()
    answers = 0
    try:
        end = time.monotonic() + HANG
        while robot.poll() is None:
            assert time.monotonic() < end, "the simulation hangs"
            for s in js.take(N=100):
                if not s.sample_info.valid_data:
                    continue
                stamp = dds.stamp_ns(s.header)
                copies[stamp] += 1
                if copies[stamp] == 1:
                    stamps.append(stamp)
                    if len(stamps) == 6:
                        continue  # the 6th state's first copy: "lost"
                cmd.write(zero, timestamp=stamp)
                answers += 1
                if len(stamps) == 9 and copies[stamp] == 1:
                    cmd.write(zero, timestamp=stamp)  # answered twice
                    answers += 1
            ws.wait(100_000_000)
        sim_out, sim_err = robot.communicate(timeout=HANG)
    finally:
        if robot.poll() is None:
            robot.kill()
    assert robot.returncode == 0, sim_err
    assert json.loads(sim_out)["steps"] == 20 == len(stamps)
    assert copies[stamps[5]] >= 2  # the 6th written again
    ros2 = Trajectory.load(out).meta["ros2"]
    # an answer beyond one a state (the 9th's second; any to a copy written again while this
    # loop was slow) is a repeat, not applied (fewer repeats only if a sample was lost)
    assert ros2["resent"] >= 1 and 1 <= ros2["repeats"] <= answers - 20
    assert ros2["unmatched"] == 0


def test_faults_over_dds_brake_are_counted_and_stepping_resumes():
    """A robot on DDS sends good joint states, then a NaN one, one missing a joint, one out of
    order, falls silent, sends good ones again with targets: every case answered, counted,
    reported once on stderr and in /mgddf/status; the node never stops."""
    d = _domain()
    serve = _mgddf("serve", "--domain-id", str(d), "--json")
    try:
        bot = Robot(d)
        from mgddf_pin.model.robot import load_humanoid

        robot = load_humanoid()
        names = ["head_yaw"] + list(reversed(robot.joint_names))  # another order, an extra joint
        q0 = load_task(DEFAULT_TASK).setup().q0
        pos = np.concatenate([[0.3], q0[::-1]])
        s0 = 1_000 * 10**9
        for k in range(5):
            bot.send(s0 + k * 10**6, names, pos)
        bad = pos.copy()
        bad[3] = math.nan
        bot.send(s0 + 5 * 10**6, names, bad, answered=False)
        bot.send(s0 + 6 * 10**6, names[:-1], pos[:-1], answered=False)
        bot.send(s0 + 2 * 10**6, names, pos + 1e-3, answered=False)
        time.sleep(0.5)  # silence: stale brakes, one per period
        n_before = len(bot.received)
        bot._take()
        assert len(bot.received) > n_before  # the stale brakes came
        p = robot.hand_positions(q0)[0]
        bot.pose.write(m.PoseStamped(m.Header(frame_id="map"), m.Pose(m.Point(*p))))
        bot.pose.write(m.PoseStamped(m.Header(), m.Pose(m.Point(p[0], p[1], p[2] + 0.01))))
        for k in range(7, 10):
            bot.send(s0 + k * 10**6 + 600 * 10**6, names, pos)
        time.sleep(1.2)  # a status comes once a second
        status = [s for s in bot.status.take(N=100) if s.sample_info.valid_data]
        assert status, "no /mgddf/status"
        values = {kv.key: kv.value for kv in status[-1].status[0].values}
        for key in ("relaxed_steps", "limit_conflicts", "rejected", "brakes", "step_us_median",
                    "stale", "nan", "incomplete", "out_of_order", "states_per_s"):
            assert key in values
        assert status[-1].status[0].name == "mgddf: controller"
        assert all(np.isfinite(data).all() and data.shape == (14,) for _, data in bot.received)
    finally:
        out, err = _stop(serve)
    c = json.loads(out)
    assert (c["nan"], c["incomplete"], c["out_of_order"], c["rejected"]) == (1, 1, 1, 0)
    assert c["stale"] >= 1 and c["steps"] == 8 and c["states"] == 11 + c["repeated"]
    assert c["brakes"] >= 3 + c["stale"]
    assert (c["targets"], c["targets_rejected"]) == (2, 1)
    for words in ("non-finite positions", "misses the controlled joints ['L_shoulder_roll']",
                  "not after the last good one", "stale", "frame 'map'"):
        assert sum(words in line for line in err.splitlines()) == 1, (words, err)


@pytest.mark.parametrize("args, words", [
    (["serve", "--domain-id", "233"], "domain id"),
    (["serve", "--joint-states", "joint_states"], "topic"),
    (["serve", "--namespace", "/a//b"], "topic"),
    (["serve", "--timeout", "0"], "--timeout"),
    (["serve", "--timeout", "nan"], "--timeout"),
    (["serve", "--command-joints", "a,b"], "command joint order"),
    (["sim", "--ros", "--duration", "0.2", "--ros-wait", "0.5"], "no controller on DDS"),
])
def test_bad_use_is_one_line_and_exit_2(capsys, args, words):
    from mgddf_pin.commands.cli import main

    if "--domain-id" not in args:
        args = [*args, "--domain-id", str(_domain())]
    assert main(args) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and words in lines[0], lines
