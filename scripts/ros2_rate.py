"""What rate one ``mgddf serve`` process holds over DDS on this machine (loopback only).

    python scripts/ros2_rate.py --rates 500,1000,2000,4000 --seconds 5 --json

Starts ``mgddf serve`` (the embedded humanoid's ball catch, targets held) on a domain of its
own with ``robots/cyclonedds-loopback.xml`` as ``CYCLONEDDS_URI`` (every packet on ``lo``), then
acts as the robot: for each rate it writes joint states (the start posture, stamped at the
nominal tick) at that rate for ``--seconds`` (waiting on the commands until 0.3 ms before each
tick, then spinning), and reads the commands
back, matching each to its state by the DDS source timestamp (``mgddf_pin.loops.ros2.node``). Per
rate: states written, commands answered (a step's), safe stops (none expected), and the
latency from writing a state to reading its command (median, 99th percentile, max) [us]. A
rate is *held* when every state is answered and the latency stays below one period at the
99th percentile. The second measure is the lock-step loop of ``mgddf sim --ros`` (the
round-trip time per period over a whole ball catch): ``--lockstep S`` runs it for an ``S``
second catch and reports its periods per second. Nothing here is a test: the figures are this
machine's, under whatever load it has (the load average is printed).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
LOOPBACK = ROOT / "robots" / "cyclonedds-loopback.xml"
os.environ["CYCLONEDDS_URI"] = LOOPBACK.as_uri()

from cyclonedds.core import (  # noqa: E402
    InstanceState,
    ReadCondition,
    SampleState,
    ViewState,
    WaitSet,
)

from mgddf_pin.io.ros2 import dds
from mgddf_pin.io.ros2 import messages as m
from mgddf_pin.io.taskfile import DEFAULT_TASK, load_task


def _mgddf(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "mgddf_pin.commands.cli", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def stream(rates: list[float], seconds: float, domain: int) -> list[dict]:
    """The robot's side of the streaming measure (module doc)."""
    task = load_task(DEFAULT_TASK)
    setup = task.setup()
    names = list(setup.robot.joint_names)
    serve = _mgddf("serve", "--domain-id", str(domain), "--json", "--timeout", "1")
    try:
        dp = dds.participant(domain)
        wr = dds.writer(dp, "/joint_states", m.JointState)
        rd = dds.reader(dp, "/velocity_controller/commands", m.Float64MultiArray, depth=1000)
        ws = WaitSet(dp)
        ws.attach(ReadCondition(rd, SampleState.Any | ViewState.Any | InstanceState.Any))
        end = time.monotonic() + 120
        while not (wr.get_matched_subscriptions() and rd.get_matched_publications()):
            if time.monotonic() > end:
                raise SystemExit("mgddf serve did not appear")
            time.sleep(0.01)
        time.sleep(1.0)
        msg = m.JointState(m.Header(), names, setup.q0)
        stamp0 = time.time_ns() // 1_000_000 * 1_000_000
        rows, begin = [], time.perf_counter()
        for rate in rates:
            period = 1.0 / rate
            n = int(round(seconds * rate))
            sent: dict[int, int] = {}
            got: dict[int, int] = {}
            other = 0
            t0 = time.perf_counter()
            for i in range(n):
                tick = t0 + i * period
                while True:
                    for s in rd.take(N=1000):
                        if s.sample_info.valid_data:
                            ts = s.sample_info.source_timestamp
                            if ts in sent:
                                got[ts] = time.perf_counter_ns()
                            else:
                                other += 1
                    left = tick - time.perf_counter()
                    if left <= 0:
                        break
                    if left > 6e-4:  # sleep on the commands' wait set, spin the last 0.3 ms
                        ws.wait(int((left - 3e-4) * 1e9))
                stamp = stamp0 + int(round((tick - begin) * 1e9))  # the nominal tick
                msg.header.stamp = dds.time_msg(stamp)
                sent[stamp] = time.perf_counter_ns()
                wr.write(msg)
            drain = time.monotonic() + 2
            while time.monotonic() < drain and len(got) < len(sent):
                ws.wait(10_000_000)
                for s in rd.take(N=1000):
                    if s.sample_info.valid_data and s.sample_info.source_timestamp in sent:
                        got[s.sample_info.source_timestamp] = time.perf_counter_ns()
            lat = np.array([got[s] - sent[s] for s in got]) / 1e3
            rows.append({
                "rate_hz": rate, "states": n, "answered": len(got), "safe_stops": other,
                "latency_us_median": float(np.median(lat)) if lat.size else None,
                "latency_us_p99": float(np.percentile(lat, 99)) if lat.size else None,
                "latency_us_max": float(lat.max()) if lat.size else None,
                "held": len(got) == n and lat.size > 0
                and float(np.percentile(lat, 99)) < 1e6 * period})
            time.sleep(1.5)  # the node goes stale between rates: brakes, not answers
    finally:
        serve.send_signal(signal.SIGINT)
        out, _ = serve.communicate(timeout=60)
    rows.append({"serve": json.loads(out)})
    return rows


def lockstep(duration: float, domain: int) -> dict:
    """Periods per second of the lock-step loop ``mgddf sim --ros`` / ``mgddf serve --play``."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "dds.npz"
        common = ["--duration", str(duration), "--domain-id", str(domain)]
        serve = _mgddf("serve", "--play", "--timeout", "600", "--json", *common)
        try:
            simp = subprocess.run([sys.executable, "-m", "mgddf_pin.commands.cli", "sim", "--ros",
                                   "--out", str(out), "--json", *common],
                                  capture_output=True, text=True, timeout=3600)
        finally:
            serve.send_signal(signal.SIGINT)
            served, _ = serve.communicate(timeout=60)
        s = json.loads(simp.stdout)
        from mgddf_pin.io.record import Trajectory

        us = Trajectory.load(out).step_us
    return {"duration_s": duration, "periods": int(us.size),
            "round_trip_us_median": float(np.median(us)),
            "round_trip_us_p99": float(np.percentile(us, 99)),
            "periods_per_s": float(1e6 / np.mean(us)),
            "max_limit_excess_deg": s["max_limit_excess_deg"],
            "max_tracking_error_m": s["max_tracking_error_m"],
            "serve_step_us_median": json.loads(served)["step_us_median"],
            "serve_cpu_us_per_state": json.loads(served)["cpu_us_per_state"]}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rates", default="500,1000,2000,4000",
                   help="joint-state rates to stream [Hz] (default %(default)s)")
    p.add_argument("--seconds", type=float, default=5.0, help="seconds per rate")
    p.add_argument("--lockstep", type=float, default=18.0, metavar="S",
                   help="the lock-step ball catch's duration [s] (0: skip)")
    p.add_argument("--domain-id", type=int, default=100 + os.getpid() % 100)
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    result = {"load_average": os.getloadavg(),
              "stream": stream([float(r) for r in args.rates.split(",")], args.seconds,
                               args.domain_id)}
    if args.lockstep > 0:
        result["lockstep"] = lockstep(args.lockstep, args.domain_id + 1)
    result["load_average_after"] = os.getloadavg()
    if args.json:
        print(json.dumps(result))
        return
    print(f"load average {result['load_average'][0]:.2f} before, "
          f"{result['load_average_after'][0]:.2f} after")
    for r in result["stream"][:-1]:
        print(f"  {r['rate_hz']:6.0f} Hz: {r['answered']}/{r['states']} answered, latency "
              f"median {r['latency_us_median']:.0f} us, p99 {r['latency_us_p99']:.0f} us, max "
              f"{r['latency_us_max']:.0f} us{'' if r['held'] else '  (not held)'}")
    if "lockstep" in result:
        ls = result["lockstep"]
        print(f"  lock-step ball catch {ls['duration_s']:g} s: {ls['periods_per_s']:.0f} "
              f"periods/s, round trip median {ls['round_trip_us_median']:.0f} us, p99 "
              f"{ls['round_trip_us_p99']:.0f} us, URDF excess {ls['max_limit_excess_deg']:g} "
              f"deg, tracking {ls['max_tracking_error_m'] * 1e3:.3g} mm; serve: step median "
              f"{ls['serve_step_us_median']:.0f} us, CPU {ls['serve_cpu_us_per_state']:.0f} us "
              f"per state")
    srv = result["stream"][-1]["serve"]
    print(f"  serve (streaming): CPU {srv['cpu_us_per_state']:.0f} us per joint state, step "
          f"median {srv['step_us_median']:.0f} us, {srv['brakes']} safe stops (stale between "
          f"rates)")


if __name__ == "__main__":
    main()
