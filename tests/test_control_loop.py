"""``scripts/control_loop.py``: the controller at a fixed rate against a lagging, noisy,
delayed simulated robot; its metrics are taken on the simulated joints."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parent.parent / "scripts" / "control_loop.py"


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True,
                          timeout=120)


def test_lag_noise_delay_hold_the_limits_and_track():
    res = run("--noise", "1e-4", "--lag", "0.005", "--delay", "1", "--stop", "0.5",
              "--json")
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    for key in ("steps", "deadline_misses", "max_limit_excess_deg", "max_tracking_error_m",
                "median_step_us"):
        assert key in out
    assert out["steps"] == 500
    assert out["max_limit_excess_deg"] <= 0.05
    assert out["max_tracking_error_m"] < 5e-3
    assert out["budget_hits"] == 0


def test_a_slow_actuator_shows_in_the_executed_velocity_and_tracking():
    """A 0.2 s lag with 5 periods of delay: tracking degrades (the metric can fail)."""
    fast = json.loads(run("--stop", "0.5", "--json").stdout)
    slow = json.loads(run("--lag", "0.2", "--delay", "5", "--stop", "0.5",
                          "--json").stdout)
    assert slow["max_tracking_error_m"] > 5 * fast["max_tracking_error_m"]


def test_bad_flag_is_one_line_exit_2():
    res = run("--lag", "-1", "--duration", "0.1")
    assert res.returncode == 2
    assert len(res.stderr.strip().splitlines()) == 1 and "lag" in res.stderr
    res = run("--delay", "1.5", "--duration", "0.1")  # argparse's own type error: one line too
    assert res.returncode == 2 and res.stdout == ""
    assert len(res.stderr.strip().splitlines()) == 1 and "--delay" in res.stderr
