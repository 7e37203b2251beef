"""The controller in a fixed-rate loop against a simulated robot with lag, noise and latency.

    python scripts/control_loop.py --noise 1e-4 --lag 0.005 --delay 1 --json

Each period (``--rate`` Hz, default 1000) the loop

1. measures the simulated joints: ``q_meas = q + N(0, noise^2)`` [rad];
2. asks :meth:`mgddf_pin.Controller.step` for the command at the nominal tick time ``t_k = k /
   rate`` (the targets are the ball catch's, sampled at ``t_k``);
3. sends the command; the simulated robot applies it ``--delay`` periods later through a
   second-order velocity servo (:class:`Plant`) of natural period ``--lag`` [s] and damping
   ratio ``--damping-ratio`` (``v'' + 2 zeta w v' + w^2 v = w^2 qd_cmd``, ``w = 1 / lag``,
   ``q' = v``; discretised exactly for a command held over the period): below ``zeta = 1`` the
   executed velocity ``v`` overshoots a command step, so a command at the velocity limit can
   take the joint past it;
4. busy-waits for the next tick. The loop sets itself up the way a robot's control loop is set
   up, as far as the OS lets it (``realtime`` in the output says what it got): the garbage
   collector off, pinned to one CPU (the one that has served the fewest device interrupts),
   and SCHED_FIFO priority when the kernel's real-time throttling is off
   (``sysctl kernel.sched_rt_runtime_us=-1``, as on a real-time robot computer; with it on, a
   SCHED_FIFO task that never sleeps is stopped for 50 ms every second, so the loop stays
   SCHED_OTHER). It never sleeps: on this virtual machine a sleeping CPU halts and wakes up
   late (sleeping the period and busy-waiting its last 0.3 ms missed 6-20 deadlines in 18 000
   where busy-waiting it all misses 0-4). A period whose work (measure, step, actuate) ends
   after the next tick is a *deadline miss*; the loop then carries on at the next free tick.
   The clock starts after the first step, which builds the solver's workspace. Each miss is
   also classified: ``deadline_misses_preempted`` counts the misses whose period's work used
   less than one period of the thread's CPU time (``time.thread_time``): the step was fast
   enough and the thread was not running (another task, or the machine, had the CPU).

The metrics are computed on the simulated (true) joints, not on what the controller was told:
URDF-limit excess, band excess (GDDF band), margin excess (the method's own limits), the
executed velocity's excess over the velocity limits (measured on the plant's velocity ``v``,
which overshoots the commands: this one can fail), the hands' tracking error, and the step's
wall time. ``--json`` prints them as one
object. The rate limiter is our own (``time.perf_counter``, busy-waiting: step 4), no extra
package.
"""

from __future__ import annotations

import ctypes
import gc
import importlib.util
import json
import math
import os
import sys
import time
from collections import deque
from dataclasses import replace
from pathlib import Path

import numpy as np

if importlib.util.find_spec("mgddf_pin") is None:  # not installed: this checkout's
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # (else the installed one)

from mgddf_pin import Controller, MGDDFError, ParameterError
from mgddf_pin.commands.cliargs import (
    OneLineParser,
    add_planner_args,
    config_from_args,
    number,
    whole,
)
from mgddf_pin.io.record import excess
from mgddf_pin.io.taskfile import DEFAULT_TASK, load_task, override_trajectory
from mgddf_pin.maths.bounds import gesture_band

RT_RUNTIME = Path("/proc/sys/kernel/sched_rt_runtime_us")


def _quietest_cpu(cpus: set[int]) -> int:
    """The CPU of ``cpus`` that has served the fewest device interrupts so far
    (``/proc/interrupts``, numbered lines: disk, network; not the timer), the last on a tie
    or when the file cannot be read. On this machine the disk's interrupts all go to CPU 1:
    pinned there the loop missed 3-9 deadlines in 18 000, pinned to CPU 0 0-1."""
    counts = dict.fromkeys(cpus, 0)
    try:
        lines = Path("/proc/interrupts").read_text().splitlines()
        names = lines[0].split()  # CPU0 CPU1 ...
        for line in lines[1:]:
            f = line.split()
            if not f or not f[0].rstrip(":").isdigit():
                continue
            for i, name in enumerate(names):
                c = int(name[3:])
                if c in counts and i + 1 < len(f) and f[i + 1].isdigit():
                    counts[c] += int(f[i + 1])
    except (OSError, ValueError, IndexError):
        pass
    return min(sorted(counts, reverse=True), key=lambda c: counts[c])


MCL_CURRENT, MCL_FUTURE = 1, 2  # <sys/mman.h>


def _lock_memory() -> bool:
    """``mlockall(MCL_CURRENT | MCL_FUTURE)``: every page the process has (the record arrays
    included, allocated before) is faulted in and locked, and so is every later one, so that no
    step waits on a page fault. Without it the 18 s loop took ~2000 minor page faults and
    missed 1-5 deadlines a run; with it none in most runs. False when the OS refuses (no
    CAP_IPC_LOCK, a small RLIMIT_MEMLOCK) or there is no libc."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0
    except (OSError, AttributeError):
        return False


def _unlock_memory() -> None:
    try:
        ctypes.CDLL(None).munlockall()
    except (OSError, AttributeError):
        pass


def _realtime_setup() -> tuple[dict, tuple]:
    """Set the loop up as a robot's control loop is, as far as the OS allows: one CPU (the
    quietest), and SCHED_FIFO priority when the kernel's real-time throttling is off
    (``kernel.sched_rt_runtime_us = -1``; with it on, a SCHED_FIFO task that never sleeps is
    stopped for 50 ms every second, so the loop stays SCHED_OTHER). Returns ``(what we got,
    what to restore)``."""
    got = {"sched_fifo": False, "cpu": None, "rt_throttling": True, "memory_locked": False}
    old_policy = old_cpus = None
    got["memory_locked"] = _lock_memory()
    try:
        got["rt_throttling"] = int(RT_RUNTIME.read_text().split()[0]) >= 0
    except (OSError, ValueError, IndexError):
        pass
    if not got["rt_throttling"]:
        try:
            old_policy = (os.sched_getscheduler(0), os.sched_getparam(0))
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))
            got["sched_fifo"] = True
        except (AttributeError, PermissionError, OSError):
            old_policy = None
    try:
        old_cpus = os.sched_getaffinity(0)
        cpu = _quietest_cpu(old_cpus)
        os.sched_setaffinity(0, {cpu})
        got["cpu"] = cpu
    except (AttributeError, PermissionError, OSError, ValueError):
        old_cpus = None
    return got, (old_policy, old_cpus)


def _restore(old: tuple) -> None:
    _unlock_memory()
    policy, cpus = old
    if policy is not None:
        os.sched_setscheduler(0, *policy)
    if cpus is not None:
        os.sched_setaffinity(0, cpus)


class Plant:
    """The simulated joints: a second-order velocity servo per joint, exact for a command
    ``u`` held over each period ``dt`` [s]::

        q' = v,   v' = a,   a' = w^2 (u - v) - 2 zeta w a,   w = 1 / lag [rad/s]

    The state ``x = (q, v, a)`` steps as ``x <- Ad x + Bd u`` with ``[[Ad, Bd], [0, 1]] =
    expm([[A, B], [0, 0]] dt)`` (one 4 x 4 matrix exponential, shared by the joints). The step
    response of ``v`` overshoots by ``exp(-pi zeta / sqrt(1 - zeta^2))`` for ``zeta < 1``
    (16 % at 0.5, 4.6 % at 0.7); ``lag = 0`` is the ideal actuator ``v = u``.
    """

    def __init__(self, q0: np.ndarray, dt: float, lag: float, zeta: float) -> None:
        self.q, self.v, self.a = np.array(q0, float), np.zeros(len(q0)), np.zeros(len(q0))
        self.dt, self.ideal = dt, lag == 0
        if not self.ideal:
            w = 1.0 / lag
            M = np.zeros((4, 4))
            M[0, 1], M[1, 2] = 1.0, 1.0
            M[2, 1], M[2, 2], M[2, 3] = -w * w, -2.0 * zeta * w, w * w
            E = _expm(M * dt)
            self.Ad, self.Bd = E[:3, :3], E[:3, 3]

    def step(self, u: np.ndarray) -> None:
        """Apply the command ``u`` (n,) [rad/s] for one period."""
        if self.ideal:
            self.v = np.array(u, float)
            self.q = self.q + self.dt * self.v
            return
        X = np.vstack([self.q, self.v, self.a])  # (3, n)
        X = self.Ad @ X + np.outer(self.Bd, u)
        self.q, self.v, self.a = X[0].copy(), X[1].copy(), X[2].copy()


def _expm(M: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring with a 20-term Taylor series (small M)."""
    s = max(0, int(math.ceil(math.log2(max(np.abs(M).sum(axis=1).max(), 1e-300)))) + 1)
    A = M / 2.0 ** s
    E, term = np.eye(len(M)), np.eye(len(M))
    for k in range(1, 21):
        term = term @ A / k
        E = E + term
    for _ in range(s):
        E = E @ E
    return E


def run_loop(rate: float = 1000.0, duration: float | None = None, lag: float = 0.0,
             noise: float = 0.0, delay: int = 0, seed: int = 0, args=None,
             realtime: bool = True, stop: float | None = None,
             damping_ratio: float = 0.7) -> dict:
    """Run the loop (see the module doc); return the metrics dictionary.

    duration: the task time T_d [s] (the gesture's tau = T_d / N); stop: end the loop after
    this much task time [s] (default: at T_d).
    """
    for name, value, ok in (("rate", rate, rate > 0), ("lag", lag, lag >= 0),
                            ("noise", noise, noise >= 0), ("delay", delay, delay >= 0),
                            ("damping-ratio", damping_ratio, damping_ratio > 0)):
        if not (math.isfinite(value) and ok):
            raise ParameterError(f"--{name} = {value} is out of range (rate > 0 Hz, lag >= 0 s, "
                                 f"noise >= 0 rad, delay >= 0 periods, damping ratio > 0)")
    task = load_task(DEFAULT_TASK)
    override_trajectory(task, duration, None)
    dt = 1.0 / rate
    base = task.planner_config()
    cfg = replace(config_from_args(args, base) if args is not None else base, dt=dt)
    s = task.setup(cfg)
    robot, q0, gl, gu, path, T = s.robot, s.q0, s.goal_lower, s.goal_upper, s.path, s.duration
    ctrl = Controller(robot, gl, gu, cfg, duration=T)
    ctrl.reset(q0)
    if s.orientation is not None and ctrl.orientation is not None:  # waypoint orientations
        ctrl.orientation.set_target(s.orientation.sample)
    if stop is not None and not (math.isfinite(stop) and 0 < stop):
        raise ParameterError(f"--stop = {stop} must be a time > 0 s")
    K = int(round(min(T, stop if stop is not None else T) / dt))
    n = robot.n
    rng = np.random.default_rng(seed)
    plant = Plant(q0, dt, lag, damping_ratio)
    q = q0.copy()
    pending: deque[np.ndarray] = deque(np.zeros(n) for _ in range(delay))
    Q = np.empty((K + 1, n))
    QD_ACT = np.empty((K, n))
    step_ns = np.empty(K, np.int64)
    P, V = path.sample(np.arange(K + 1) * dt)
    misses = preempted = 0
    clock, cpu_clock = time.perf_counter, time.thread_time
    gc.collect()
    gc.disable()  # no collector pause inside the loop (a real-time loop's habit)
    got, old = _realtime_setup() if realtime else ({}, (None, None))
    start = clock()
    cpu_start = cpu_clock()
    Q[0] = q
    for k in range(K):
        t = k * dt
        q_meas = q + rng.normal(0.0, noise, n) if noise > 0 else q.copy()
        t0 = time.perf_counter_ns()
        cmd = ctrl.step(t, q_meas, P[k], V[k])
        step_ns[k] = time.perf_counter_ns() - t0
        pending.append(cmd)
        applied = pending.popleft()
        plant.step(applied)
        q = plant.q
        Q[k + 1], QD_ACT[k] = q, plant.v
        if k == 0:  # the first step builds the solver's workspace: the loop's clock starts
            start = clock()  # after it, as a robot's loop is armed before it is started
        if realtime:
            next_tick = start + (k + 1) * dt
            now = clock()
            if now > next_tick:
                misses += 1
                preempted += cpu_clock() - cpu_start < dt  # the work fitted; the CPU did not
                start += (math.floor((now - next_tick) / dt) + 1) * dt  # next free tick
            else:  # busy-wait: a sleeping virtual CPU halts and wakes up late (up to ms here)
                while clock() < next_tick:
                    pass
            cpu_start = cpu_clock()
    gc.enable()
    _restore(old)
    t_all = np.arange(K + 1) * dt
    LIM = ctrl.gesture.limits_over(t_all)  # L(t) of every period, after the loop
    band = gesture_band(t_all, robot.q_min, robot.q_max, gl, gu, cfg.bounds.tau(T), cfg.bounds.rho)
    hands = np.array([robot.hand_positions(qk) for qk in Q])
    err = np.linalg.norm(hands - P, axis=-1)
    vel = np.maximum(np.abs(QD_ACT) - robot.qd_max, 0.0)
    return {
        "steps": K, "rate_hz": rate, "lag_s": lag, "damping_ratio": damping_ratio,
        "noise_rad": noise, "delay_steps": delay,
        "deadline_misses": misses, "deadline_misses_preempted": preempted,
        "realtime": got,
        "max_limit_excess_deg": float(np.degrees(excess(Q, robot.q_min, robot.q_max).max())),
        "max_band_excess_deg": float(np.degrees(excess(Q, band[0], band[1]).max())),
        "max_margin_excess_deg": float(np.degrees(excess(Q, LIM[:, 0], LIM[:, 1]).max())),
        "max_velocity_excess": float(vel.max()),
        "max_tracking_error_m": float(err.max()),
        "relaxed_steps": ctrl.counters.relaxed_steps,
        "budget_hits": ctrl.counters.budget_hits,
        "median_step_us": float(np.median(step_ns) / 1e3),
        "p99_step_us": float(np.percentile(step_ns, 99) / 1e3),
        "max_step_us": float(step_ns.max() / 1e3),
    }


def main(argv: list[str] | None = None) -> int:
    p = OneLineParser(prog="control_loop.py", description=__doc__.splitlines()[0])
    add_planner_args(p)
    p.add_argument("--rate", type=number, default=1000.0, help="loop rate [Hz] (default 1000)")
    p.add_argument("--duration", type=number, default=None,
                   help="task time [s] (default: the ball catch's 18 s)")
    p.add_argument("--stop", type=number, default=None,
                   help="end the loop after this much task time [s] (default: the whole task)")
    p.add_argument("--lag", type=number, default=0.0,
                   help="actuator servo's time constant 1 / w [s] (default 0: ideal)")
    p.add_argument("--damping-ratio", dest="damping_ratio", type=number, default=0.7,
                   help="actuator servo's damping ratio zeta (default 0.7: 4.6%% overshoot)")
    p.add_argument("--noise", type=number, default=0.0,
                   help="measurement noise, standard deviation [rad] (default 0)")
    p.add_argument("--delay", type=whole, default=0,
                   help="periods between measurement and actuation (default 0)")
    p.add_argument("--seed", type=whole, default=0, help="noise seed (default 0)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args(argv)
    if args.dt is not None:
        print("control_loop.py: error: the period is 1 / --rate; do not give --dt",
              file=sys.stderr)
        return 2
    try:
        res = run_loop(args.rate, args.duration, args.lag, args.noise, args.delay, args.seed,
                       args, stop=args.stop, damping_ratio=args.damping_ratio)
    except MGDDFError as exc:
        print(f"control_loop.py: error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            print(f"  {k:<24}{v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
