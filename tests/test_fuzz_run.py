"""Fuzz test of `mgddf run` (issue 19, "Bounded cost"): no input makes a step slow or a run run
out of memory, and no input gives a traceback.

Random task files and flag values are thrown at ``mgddf_pin.commands.cli.main`` in-process. Every
case must end

* with exit code 0, one JSON object on stdout, the URDF limits held
  (``max_limit_excess_deg == 0``) and a ``budget_hits`` metric, or
* with exit code 2 and exactly one line on stderr, ``mgddf: error: ...`` (or argparse's
  ``mgddf run: error: ...``), and nothing on stdout,

never with another exception, and within ``BASE_S + PER_STEP_S`` per planned step of CPU time,
no single control step taking more than ``STEP_MAX_S`` of its thread's CPU time
(``time.thread_time``: what the step costs, not how busy the machine is).

Design:

* The cases are generated at collection time from ``random.Random(seed)``, one seed per case,
  and parametrized, so every failing case is reported on its own (not only the first, as a
  hypothesis test would) and is reproducible from its id alone; a small hypothesis test
  (``derandomize=True``) adds IEEE-754 floats of every magnitude on the bound parameters.
* The generator keeps every run that can be accepted short: the effective task time is
  <= 0.05 s and dt >= 1e-4 (<= 500 steps), or the pair is one that must be refused whatever the
  machine's memory (duration >= 1e9 s, dt <= 1e-12 s, NaN, inf, <= 0, not a number).
* Warnings are shown as the command line would show them (default filters; ResourceWarning
  and DeprecationWarning hidden) and count as stderr lines.
* A case runs under a SIGALRM watchdog at ``HANG_FACTOR`` times its CPU bound plus
  ``HANG_S`` of wall time (only to stop a runaway case; a loaded machine does not trip it),
  under an address-space limit (so a giant allocation is a MemoryError here, not the
  machine's OOM killer), and with ``Controller.step`` wrapped in a CPU timer that aborts the
  run at the first step costlier than ``STEP_MAX_S``; such a case, or one over its CPU
  bound, is run again, up to ``RUNS`` times (the same steps: a neighbour on a shared host
  slows a thread's own CPU time too), and fails when no run is free of such a step or within
  its bound (``run_measured``).
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import json
import math
import random
import re
import resource
import signal
import time
import tomllib
import traceback
import warnings
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from mgddf_pin.commands.cli import main
from mgddf_pin.io.taskfile import DEFAULT_TASK
from mgddf_pin.model.robot import embedded_urdf
from mgddf_pin.step import controller as controller_module

BASE_S = 1.0  # fixed cost of a case: argument and file checks, URDF, start search, reach check
PER_STEP_S = 0.02  # CPU time allowed per planned step, on average
STEP_MAX_S = 0.02  # no single control step may cost more CPU time (issue 26: bounded work)
# a case with a step over STEP_MAX_S or over its CPU bound is run again, up to RUNS times, and
# passes if one run is within both: a shared host slows a thread's own work too (cores and
# caches shared with its neighbours: a step at LVI's iteration cap measured 13-22 ms within an
# hour on one VM; a 10-step case's 1.0 s bound measured 1.28 s beside two busy processes)
RUNS = 3
HANG_FACTOR, HANG_S = 10.0, 60.0  # the wall-clock watchdog: a hang, not a slow machine
AS_HEADROOM = 3 << 30  # address space a case may add (bytes)
N_RANDOM = 200  # seeded random cases

URDF = str(embedded_urdf())
JOINTS = ["L_shoulder_roll", "L_shoulder_pitch", "L_shoulder_yaw", "L_elbow", "L_wrist_yaw",
          "L_wrist_pitch", "L_wrist_roll", "R_shoulder_roll", "R_shoulder_pitch",
          "R_shoulder_yaw", "R_elbow", "R_wrist_yaw", "R_wrist_pitch", "R_wrist_roll"]
LOCKED = ["torso_yaw", "head_yaw"]
ERROR_LINE = re.compile(r"^mgddf( run)?: error: \S")
WARNING_LINE = re.compile(r"^mgddf:\d+: \w*Warning: \S")  # the package's one-line warnings
SIZE_UNIT = re.compile(r"\d\s*([KMGTPE]i?B|bytes)\b")

SHORT_DURATIONS = ["0.001", "0.002", "0.005", "0.01", "0.02", "0.03", "0.05"]
REFUSED_DURATIONS = ["0", "-0.0", "-1", "-1e300", "nan", "inf", "-inf", "1e9", "1e12", "1e300",
                     "1e400", "1e-300", "1e-5", "abc", ""]
GOOD_DTS = ["1e-4", "2e-4", "5e-4", "0.001", "0.002", "0.005", "0.01"]
REFUSED_DTS = ["0", "-0.001", "nan", "inf", "-inf", "1e-12", "1e-20", "1e-300", "5e-324", "1",
               "1e300", "1e400", "x", ""]
GARBAGE_NUMBERS = ["abc", "", " ", "1,5", "0x10", "1e", "--", "nan(1)", "1..2", "one",
                   "1_000", " 2 ", "١٢", "Infinity", "-Infinity", "NaN", "+inf", "1e400",
                   "-1e400", "1e-400", "-0"]
GOOD = {
    "rho": ["0.5", "1", "2", "3", "4"],
    "N": ["1", "1.5", "2", "3", "4"],
    "kappa": ["0.1", "0.5", "0.85", "0.99"],
    "nu": ["0.5", "1", "2", "5", "10"],
    "gain": ["0", "1", "20", "100"],
    "amplitude": ["0", "0.01", "0.06", "0.1", "0.3"],
}
METHODS = (["gddf", "mgddf", "mgddf-safe"], ["MGDDF", "", "mgddf ", "gdd", "safe"])
SCHEMES = (["mvn", "rmp", "mke"], ["MVN", "", "qp", "mvn,rmp"])
SOLVERS = (["proxsuite", "proxsuite", "proxsuite", "lvi", "rnn"],
           ["PROXSUITE", "", "osqp", "proxsuite\n"])  # (valid, garbage)


# ---------------------------------------------------------------------- the harness
class Overtime(BaseException):
    """The case ran past its wall-time bound (raised by the SIGALRM watchdog)."""


class SlowStep(BaseException):
    """One control step took longer than STEP_MAX_S."""


@dataclass
class Case:
    """One fuzz case: the argv of ``main`` (``{task}`` stands for the task file) and the task
    file's content (text, bytes, or None for no file)."""

    argv: list[str]
    task: str | bytes | None = None
    note: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    def describe(self, task_path: Path | None = None) -> str:
        text = "mgddf " + " ".join(_quote(a) for a in self.argv)
        if task_path is not None:
            text = text.replace("{task}", str(task_path))
        if self.task is not None:
            body = self.task if isinstance(self.task, str) else repr(self.task)
            text += f"\n--- task file ---\n{body}\n-----------------"
        return text + (f"\n({self.note})" if self.note else "")


def _quote(a: str) -> str:
    return a if a and re.fullmatch(r"[\w.,=+:/{}@%-]+", a) else repr(a)


@dataclass
class Outcome:
    code: int | None
    out: str
    err: str  # stderr as the command line shows it: captured text plus the warnings
    seconds: float
    error: BaseException | None = None
    tb: str = ""
    slowest_step: float = 0.0


def _vm_size() -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmSize:"):
                return int(line.split()[1]) * 1024
    return 0


@contextlib.contextmanager
def _address_space_limit(headroom: int):
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    want = _vm_size() + headroom
    if hard != resource.RLIM_INFINITY:
        want = min(want, hard)
    resource.setrlimit(resource.RLIMIT_AS, (want, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


@contextlib.contextmanager
def _watchdog(seconds: float):
    def fire(signum, frame):
        raise Overtime(f"still running after {seconds:.2f} s")

    old = signal.signal(signal.SIGALRM, fire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def run_cli(argv: list[str], capsys, monkeypatch, bound_s: float) -> Outcome:
    """``main(argv)`` in-process: exit code, stdout, stderr (with warnings), wall time."""
    slowest = [0.0]
    original = controller_module.Controller.step
    clock = time.thread_time  # CPU time of this thread: the step's own cost

    def timed_step(self, *args, **kwargs):
        t0 = clock()
        result = original(self, *args, **kwargs)
        dt = clock() - t0
        if dt > slowest[0]:
            slowest[0] = dt
            if dt > STEP_MAX_S:
                raise SlowStep(f"a control step took {dt * 1e3:.1f} ms (t = {args[0]!r})")
        return result

    monkeypatch.setattr(controller_module.Controller, "step", timed_step)
    capsys.readouterr()
    code: int | None = None
    error: BaseException | None = None
    tb = ""
    with warnings.catch_warnings(record=True) as caught:
        warnings.resetwarnings()
        warnings.simplefilter("default")
        for category in (ResourceWarning, DeprecationWarning, PendingDeprecationWarning,
                         ImportWarning):
            warnings.simplefilter("ignore", category)
        t0 = time.process_time()
        try:
            with _address_space_limit(AS_HEADROOM), _watchdog(HANG_FACTOR * bound_s + HANG_S):
                try:
                    code = main(argv)
                except SystemExit as exc:  # argparse
                    code = exc.code if isinstance(exc.code, int) else 1
        except BaseException as exc:  # noqa: BLE001 - every escape is a finding
            error = exc
            tb = traceback.format_exc()
        seconds = time.process_time() - t0
    captured = capsys.readouterr()
    shown = "".join(warnings.formatwarning(w.message, w.category, w.filename, w.lineno, w.line)
                    for w in caught)
    return Outcome(code, captured.out, shown + captured.err, seconds, error, tb, slowest[0])


OUTCOMES: Counter[str] = Counter()  # of the cases that passed: how many ran, how many refused


def cpu_limit(o: Outcome) -> float | None:
    """The CPU time [s] outcome ``o`` may take: ``BASE_S + PER_STEP_S`` per step run (exit 0
    with its JSON summary's ``steps``), ``BASE_S`` (exit 2); None for any other outcome (the
    checks fail it on its own count)."""
    if o.error is not None:
        return None
    if o.code == 2:
        return BASE_S
    if o.code == 0:
        steps = _steps(o)
        return BASE_S + PER_STEP_S * steps if isinstance(steps, int) else None
    return None


def run_measured(argv: list[str], capsys, monkeypatch, bound_s: float) -> Outcome:
    """:func:`run_cli`, run again (up to ``RUNS`` times) while a step is over ``STEP_MAX_S``
    or the run is over its :func:`cpu_limit`: a neighbour on a shared host slows a thread's
    own CPU time too, and the same case runs the same steps (the repeats' exit code and step
    count are asserted equal). The outcome of the fastest run without a slow step, else the
    last."""
    best = o = None
    for _ in range(RUNS):
        o = run_cli(argv, capsys, monkeypatch, bound_s)
        if isinstance(o.error, SlowStep):
            continue
        if best is not None:
            assert (o.code, _steps(o)) == (best.code, _steps(best)), (
                f"mgddf {' '.join(argv)}: a second run gave another result")
        if best is None or o.seconds < best.seconds:
            best = o
        limit = cpu_limit(best)
        if limit is None or best.seconds <= limit:
            break
    return best if best is not None else o


def _steps(o: Outcome) -> int | None:
    """The ``steps`` of an exit-0 outcome's JSON summary (None otherwise)."""
    try:
        return json.loads(o.out.strip().splitlines()[0]).get("steps")
    except (ValueError, IndexError, AttributeError):
        return None


def check(case: Case, capsys, monkeypatch, tmp_path: Path) -> dict | None:
    """Run ``case`` and assert the contract of the module doc; the JSON summary if exit 0."""
    task_path = tmp_path / "task.toml"
    if isinstance(case.task, bytes):
        task_path.write_bytes(case.task)
    elif case.task is not None:
        task_path.write_text(case.task)
    argv = [a.replace("{task}", str(task_path)) for a in case.argv]
    planned = case.extra.get("max_steps", 500 if case.task is not None else
                             planned_steps(_flag(argv, "--duration"), _flag(argv, "--dt", "1e-3")))
    o = run_measured(argv, capsys, monkeypatch, BASE_S + PER_STEP_S * planned + 0.05)
    what = case.describe(task_path)
    if o.error is not None:
        first = "\n".join(o.tb.strip().splitlines()[-6:])
        pytest.fail(f"{type(o.error).__name__} after {o.seconds:.2f} s (slowest step "
                    f"{o.slowest_step * 1e3:.1f} ms):\n{what}\n{first}", pytrace=False)
    err_lines = o.err.splitlines()
    if o.code == 0:
        out_lines = o.out.strip().splitlines()
        assert len(out_lines) == 1, f"exit 0 but stdout is not one JSON line:\n{what}\n{o.out}"
        s = json.loads(out_lines[0])
        steps = s.get("steps")
        assert isinstance(steps, int) and steps >= 1, f"{what}\nsteps = {steps!r}"
        limit = BASE_S + PER_STEP_S * steps
        assert o.seconds <= limit, (f"{steps} steps took {o.seconds:.2f} s > {limit:.2f} s "
                                    f"(slowest step {o.slowest_step * 1e3:.1f} ms):\n{what}")
        assert s.get("max_limit_excess_deg") == 0, (
            f"URDF limits left by {s.get('max_limit_excess_deg')!r} deg:\n{what}")
        assert "budget_hits" in s, f"no budget_hits metric:\n{what}"
        noise = [line for line in err_lines if not WARNING_LINE.match(line)]
        assert not noise, (f"exit 0, but stderr has lines other than the package's one-line "
                           f"warnings:\n{what}\nstderr:\n{o.err}")
        OUTCOMES["exit 0"] += 1
        return s
    assert o.code == 2, f"exit code {o.code!r}:\n{what}\nstderr: {o.err}"
    assert len(err_lines) == 1 and ERROR_LINE.match(err_lines[0]), (
        f"exit 2 needs exactly one 'mgddf: error:' line on stderr, got {len(err_lines)}:\n"
        f"{what}\nstderr:\n{o.err}")
    assert o.out == "", f"exit 2 but stdout is not empty:\n{what}\n{o.out}"
    assert o.seconds <= BASE_S, f"refusal took {o.seconds:.2f} s > {BASE_S} s:\n{what}"
    OUTCOMES["exit 2"] += 1
    return None


# ---------------------------------------------------------------------- values
def _sci(rng: random.Random, lo: int, hi: int) -> float:
    return rng.choice([1, -1]) * rng.uniform(1, 10) * 10.0 ** rng.randint(lo, hi - 1)


def fuzz_number(rng: random.Random, key: str) -> str:
    """A value for flag ``key`` (a string, as on the command line): good, extreme or garbage.

    dt and duration stay in ranges where an accepted run is short and a refused one is refused
    whatever the machine (see the module doc)."""
    r = rng.random()
    if key == "dt":
        return rng.choice(GOOD_DTS) if r < 0.7 else rng.choice(REFUSED_DTS + GARBAGE_NUMBERS[:6])
    if key == "duration":
        if r < 0.75:
            return rng.choice(SHORT_DURATIONS)
        return rng.choice(REFUSED_DURATIONS + [repr(abs(_sci(rng, 9, 300)))])
    if r < 0.65:
        return rng.choice(GOOD[key])
    if r < 0.8:
        return repr(_sci(rng, -300, 300))
    if r < 0.88:
        return rng.choice(["0", "-0.0", "-1", "1e-300", "5e-324", "1.7976931348623157e308",
                           "nan", "inf", "-inf", "1e300", "-1e300"])
    return rng.choice(GARBAGE_NUMBERS)


def posture_flag(rng: random.Random) -> str:
    items = []
    for _ in range(rng.randint(1, 3)):
        name = rng.choice(JOINTS + LOCKED + ["L_elbw", "", "L_hand", "universe", "l_elbow"])
        value = rng.choice(["0", "0.5", "1.0", "-0.3", "3.5", "1e300", "-1e-300", "nan", "inf",
                            "abc", ""])
        items.append(rng.choice([f"{name}={value}", f"{name}={value}", name, f"={value}"]))
    return ",".join(items)


def flag_args(rng: random.Random, p: float, duration_needed: bool) -> tuple[list[str], dict]:
    """Random flags, each given with probability ``p``; a --duration when ``duration_needed``
    (the task's own time would be too long to plan). Returns (argv, facts)."""
    argv: list[str] = []
    facts: dict[str, Any] = {}

    def add(flag: str, value: str) -> None:
        if rng.random() < (0.9 if value.startswith("-") else 0.5):
            argv.append(f"{flag}={value}")
        else:
            argv.extend([flag, value])

    for key in ("rho", "N", "kappa", "nu", "gain", "amplitude"):
        if rng.random() < p:
            add(f"--{key}", fuzz_number(rng, key))
    if rng.random() < p:
        dt = fuzz_number(rng, "dt")
        facts["dt"] = dt
        add("--dt", dt)
    for flag, values in (("--method", METHODS), ("--scheme", SCHEMES), ("--solver", SOLVERS)):
        if rng.random() < p:
            v = rng.choice(values[0] if rng.random() < 0.7 else values[1])
            facts[flag] = v
            add(flag, v)
    if rng.random() < p / 2:
        add("--posture", posture_flag(rng))
    if rng.random() < p / 4:
        add("--start", rng.choice(["auto", "neutral", "AUTO", "", "best"]))
    if rng.random() < p / 4:
        add(rng.choice(["--left-frame", "--right-frame"]),
            rng.choice(["L_hand", "R_hand", "L_hnad", "universe", "L_elbow", "torso", ""]))
    if duration_needed or rng.random() < p:
        duration = fuzz_number(rng, "duration")
        if facts.get("--solver") in ("lvi", "rnn"):  # keep runs of the slow solvers short
            duration = rng.choice(SHORT_DURATIONS[:3] + REFUSED_DURATIONS[:4])
        facts["duration"] = duration
        add("--duration", duration)
    return argv, facts


# ---------------------------------------------------------------------- task files
def base_task() -> dict[str, Any]:
    with open(DEFAULT_TASK, "rb") as f:
        data = tomllib.load(f)
    data["robot"]["urdf"] = URDF
    data["trajectory"]["duration"] = 0.02
    return data


WRONG_TYPES: list[Any] = ["2.0", "", "abc", [1.0], [], True, False, {"x": 1.0}, {},
                          _dt.datetime(1979, 5, 27, 7, 32, tzinfo=_dt.UTC), _dt.date(2024, 1, 1),
                          _dt.time(7, 32), 10**30, -(10**30)]
EXTREME: list[float] = [0.0, -0.0, -1.0, 1e-300, -1e-300, 5e-324, 1e300, -1e300,
                        1.7976931348623157e308, math.nan, math.inf, -math.inf]


def _leaves(d: dict, path: tuple = ()) -> list[tuple]:
    out = []
    for k, v in d.items():
        if isinstance(v, dict):
            out.append(path + (k,))
            out.extend(_leaves(v, path + (k,)))
        else:
            out.append(path + (k,))
    return out


def _get_parent(d: dict, path: tuple) -> dict:
    for k in path[:-1]:
        d = d[k]
    return d


def _number_for(rng: random.Random, key: str) -> float:
    if key == "dt":
        return rng.choice([1e-4, 1e-3, 0.002, 0.01, 1e-12, 1e-300, 0.0, -1e-3, math.nan,
                           math.inf, 1e300])
    if key == "duration":
        return rng.choice([0.001, 0.01, 0.02, 0.05, 1e9, 1e300, 1e-300, 0.0, -1.0, math.nan,
                           math.inf, -math.inf])
    r = rng.random()
    if r < 0.5:
        return rng.choice(EXTREME)
    return _sci(rng, -300, 300)


def mutate_task(rng: random.Random, data: dict[str, Any]) -> list[str]:
    """Apply 1-3 random mutations to the task mapping in place; their names."""
    notes = []
    for _ in range(rng.randint(1, 3)):
        kind = rng.choice(["drop_table", "drop_key", "unknown_key", "rename_table", "wrong_type",
                           "number", "number", "frame", "urdf", "gesture", "waypoints",
                           "posture", "start", "root_joint", "planner_value"])
        notes.append(kind)
        leaves = _leaves(data)
        if kind == "drop_table" and data:
            data.pop(rng.choice(list(data)))
        elif kind == "drop_key" and leaves:
            path = rng.choice(leaves)
            _get_parent(data, path).pop(path[-1], None)
        elif kind == "unknown_key":
            tables = [()] + [p for p in leaves if isinstance(_get(data, p), dict)]
            t = rng.choice(tables)
            target = _get(data, t) if t else data
            target[rng.choice(["foo", "Kappa", "durration", "left-frame", "urdf_path", "dt_",
                               "lower_", "kind2"])] = rng.choice([1.0, "x", True])
        elif kind == "rename_table" and data:
            old = rng.choice(list(data))
            new = {"robot": "robots", "gesture": "gestures", "trajectory": "trajectroy",
                   "planner": "planer", "description": "descripton"}.get(old, old + "_")
            data[new] = data.pop(old)
            if rng.random() < 0.3 and isinstance(data.get("robots"), dict):
                rob = data["robots"]
                if "posture_deg" in rob:
                    rob["postur_deg"] = rob.pop("posture_deg")
        elif kind == "wrong_type" and leaves:
            path = rng.choice(leaves)
            _get_parent(data, path)[path[-1]] = rng.choice(WRONG_TYPES)
        elif kind == "number" and leaves:
            numeric = [p for p in leaves if isinstance(_get(data, p), int | float)
                       and not isinstance(_get(data, p), bool)]
            if numeric:
                path = rng.choice(numeric)
                _get_parent(data, path)[path[-1]] = _number_for(rng, path[-1])
        elif kind == "frame" and isinstance(data.get("robot"), dict):
            side = rng.choice(["left_frame", "right_frame"])
            data["robot"][side] = rng.choice(["L_hnad", "", "R_hand", "L_hand", "universe",
                                              "L_elbow", "torso", "head", "R_hand_joint",
                                              "L_HAND"])
        elif kind == "urdf" and isinstance(data.get("robot"), dict):
            choice = rng.choice(["missing", "dir", "self", "relative", "name", "both"])
            rob = data["robot"]
            if choice == "missing":
                rob["urdf"] = "/nonexistent/robot.urdf"
            elif choice == "dir":
                rob["urdf"] = str(Path(URDF).parent)
            elif choice == "self":
                rob["urdf"] = "task.toml"
            elif choice == "relative":
                rob["urdf"] = "humanoid_upper_body.urdf"
            elif choice == "name":
                rob.pop("urdf", None)
                rob["name"] = rng.choice(["no_such_robot_xyz", "", "../etc/passwd"])
            else:
                rob["name"] = "talos"
        elif kind == "gesture":
            g = data.setdefault("gesture", {})
            if not isinstance(g, dict):
                continue
            joint = rng.choice(JOINTS + LOCKED + ["L_elbw"])
            g[joint] = rng.choice([
                {"lower": 50.0, "upper": 10.0}, {"goal": _number_for(rng, "goal")},
                {"lower": _number_for(rng, "lower"), "upper": _number_for(rng, "upper")},
                [0.0], [0.0, 1.0, 2.0], [10.0, 20.0], "x", 30.0, {"goal": 1.0, "lower": 0.0},
                {"lower": 0.0}, {}, {"goal": math.nan}])
        elif kind == "waypoints":
            times = rng.choice([[0.01, 0.02], [0.02], [0.02, 0.01], [], [0.0], [math.nan],
                                [0.01, 1e300], "0.01", [0.01, "0.02"]])
            pts = rng.choice([[[0, 0, 0.01]], [[0, 0, 0.01], [0, 0, 0]], [[0, 0]],
                              [[1e300, 0, 0], [0, 0, 0]], [[0.5, 0.3, 1.2], [0.5, -0.3, 1.2]],
                              [[math.inf, 0, 0]], "x"])
            traj: dict[str, Any] = {"kind": "waypoints", "times": times, "left": pts,
                                    "right": pts}
            if rng.random() < 0.5:
                traj["relative"] = rng.choice([True, False, "yes", 1])
            if rng.random() < 0.3:
                traj["duration"] = rng.choice([0.05, 0.001, 1e9, math.nan])
            if rng.random() < 0.2:
                traj["amplitude"] = 0.06
            data["trajectory"] = traj
        elif kind == "posture" and isinstance(data.get("robot"), dict):
            table = rng.choice(["posture", "posture_deg"])
            t = data["robot"].setdefault(table, {})
            if isinstance(t, dict):
                t[rng.choice(JOINTS + LOCKED + ["L_elbw"])] = rng.choice(
                    EXTREME + [0.5, 30.0, 400.0, "x", [1.0]])
        elif kind == "start" and isinstance(data.get("robot"), dict):
            data["robot"]["start"] = rng.choice(["auto", "neutral", "", "x", 1.0])
        elif kind == "root_joint" and isinstance(data.get("robot"), dict):
            data["robot"]["root_joint"] = rng.choice(["free_flyer", "fixed", "floating", ""])
        elif kind == "planner_value":
            p = data.setdefault("planner", {})
            if isinstance(p, dict):
                key = rng.choice(["method", "scheme", "solver", "rho", "N", "kappa", "nu", "dt",
                                  "gain", "rmp_lambda", "relax_weight"])
                if key in ("method", "scheme", "solver"):
                    valid, garbage = {"method": METHODS, "scheme": SCHEMES,
                                      "solver": SOLVERS}[key]
                    p[key] = rng.choice(valid + garbage + [1.0])
                else:
                    p[key] = _number_for(rng, key)
    return notes


def _get(d: dict, path: tuple) -> Any:
    for k in path:
        d = d[k]
    return d


def toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, _dt.date | _dt.time):
        return v.isoformat()
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{toml_key(k)} = {toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(type(v))


def toml_key(k: str) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else json.dumps(k)


def to_toml(data: dict[str, Any]) -> str:
    lines: list[str] = []

    def table(path: list[str], d: dict) -> None:
        if path:
            lines.append("[" + ".".join(toml_key(k) for k in path) + "]")
        inline = path == ["gesture"] or len(path) >= 2  # gesture bands: { lower, upper }
        for k, v in d.items():
            if not isinstance(v, dict) or not v or inline:
                lines.append(f"{toml_key(k)} = {toml_value(v)}")
        for k, v in d.items():
            if isinstance(v, dict) and v and not inline:
                table(path + [k], v)

    table([], data)
    return "\n".join(lines) + "\n"


RAW_FILES: list[str | bytes] = [
    "", "[[[", "robot = 1\n", "[robot]\n[robot]\n", b"\xff\xfe\x00[robot]", "\x00\x00",
    "[robot]\nurdf = 'a'\nurdf = 'b'\n", "[robot]\nurdf = \"" + URDF + "\"\n",
    "description = 1\n", "[robot]\nurdf = \"" + URDF + "\"\nleft_frame = \"L_hand\"\n"
    "right_frame = \"R_hand\"\n[trajectory]\nduration = 0.01\n",
]


def task_case(rng: random.Random) -> Case:
    """A task file from the shipped ball catch, mutated, and a few flags."""
    if rng.random() < 0.08:
        task: str | bytes = rng.choice(RAW_FILES)
        notes = ["raw"]
    else:
        data = base_task()
        notes = mutate_task(rng, data)
        task = to_toml(data)
    argv, facts = flag_args(rng, 0.12, duration_needed=False)
    if "duration" not in facts and _file_duration_unsafe(task):
        argv += ["--duration", rng.choice(SHORT_DURATIONS)]
    path = rng.choice(["{task}"] * 9 + ["/nonexistent/task.toml"])
    return Case(["run", path, "--json", *argv], task, note="task file: " + ", ".join(notes))


def _file_duration_unsafe(task: str | bytes) -> bool:
    """True when the file itself could plan more than 500 steps (then --duration is given)."""
    if isinstance(task, bytes):
        return False
    try:
        data = tomllib.loads(task)
    except tomllib.TOMLDecodeError:
        return False
    tr = data.get("trajectory", {})
    p = data.get("planner", {})
    dur = tr.get("duration", 18.0) if isinstance(tr, dict) else 18.0
    if isinstance(tr, dict) and tr.get("kind") == "waypoints" and "duration" not in tr:
        times = tr.get("times")
        dur = max([t for t in times if isinstance(t, int | float)] or [0.0]) \
            if isinstance(times, list) else 0.0
    dt = p.get("dt", 1e-3) if isinstance(p, dict) else 1e-3
    try:
        dur, dt = float(dur), float(dt)
    except (TypeError, ValueError):
        return False
    if not (math.isfinite(dur) and math.isfinite(dt)) or dur <= 0 or dt <= 0:
        return False
    if dur >= 1e9 or dt <= 1e-12 or dur < dt:
        return False  # refused whatever the machine
    return dur > 0.05 or dt < 1e-4


def flags_case(rng: random.Random) -> Case:
    """The default task (18 s ball catch) with random flags; always a --duration (unless dt
    is one that must be refused), so that an accepted run is short."""
    argv, facts = flag_args(rng, 0.25, duration_needed=True)
    return Case(["run", "--json", *argv], note="flags on the default task")


def _flag(argv: list[str], flag: str, default: str | None = None) -> str | None:
    """The last value of ``flag`` in ``argv`` (``--flag V`` or ``--flag=V``)."""
    value = default
    for i, a in enumerate(argv):
        if a == flag and i + 1 < len(argv):
            value = argv[i + 1]
        elif a.startswith(flag + "="):
            value = a[len(flag) + 1:]
    return value


def planned_steps(duration: Any, dt: Any) -> int:
    """Steps a run of ``duration`` at ``dt`` plans when it is accepted, 0 when it must be
    refused (not a number, <= 0, shorter than a step, or more than the generator's 500)."""
    try:
        d, h = float(duration), float(dt)
    except (TypeError, ValueError):
        return 0
    if not (math.isfinite(d) and math.isfinite(h)) or d <= 0 or h <= 0 or d / h > 500:
        return 0
    return round(d / h)


def random_cases() -> list[Case]:
    cases = []
    for seed in range(N_RANDOM):
        rng = random.Random(f"mgddf-fuzz-{seed}")
        cases.append(task_case(rng) if rng.random() < 0.4 else flags_case(rng))
    return cases


RANDOM_CASES = random_cases()


# the random cases and the test that counts their outcomes on one xdist worker (OUTCOMES is
# per process: split across two workers, the count was under its floor and the test skipped)
@pytest.mark.xdist_group("fuzz_random")
@pytest.mark.parametrize("case", RANDOM_CASES, ids=[f"fuzz{i:03d}" for i in range(N_RANDOM)])
def test_random_case(case, capsys, monkeypatch, tmp_path):
    check(case, capsys, monkeypatch, tmp_path)


# ---------------------------------------------------------------------- explicit cases
ISSUE_CASES = {
    "amplitude_1e9_duration_1": Case(["run", "--json", "--amplitude", "1e9", "--duration", "1"],
                                     extra={"max_steps": 1000}),
    "gain_1e20": Case(["run", "--json", "--gain", "1e20", "--duration", "0.02"]),
    "mke_gain_1e4": Case(["run", "--json", "--scheme", "mke", "--gain", "1e4",
                          "--duration", "0.05"]),
    "mke_gain_1e4_dt_1e-4": Case(["run", "--json", "--scheme", "mke", "--gain", "1e4",
                                  "--dt", "1e-4", "--duration", "0.05"]),
    "gain_1e6": Case(["run", "--json", "--gain", "1e6", "--duration", "0.05"]),
    "gain_1e6_dt_1e-6": Case(["run", "--json", "--gain", "1e6", "--dt", "1e-6",
                              "--duration", "0.0002"], extra={"max_steps": 200}),
    "solver_lvi": Case(["run", "--json", "--solver", "lvi", "--duration", "0.005"]),
    "solver_rnn": Case(["run", "--json", "--solver", "rnn", "--duration", "0.005"]),
    "amplitude_1e9_short": Case(["run", "--json", "--amplitude", "1e9", "--duration", "0.05"]),
    "amplitude_1e300": Case(["run", "--json", "--amplitude", "1e300", "--duration", "0.01"]),
    "duration_1e9_dt_1e-300": Case(["run", "--json", "--duration", "1e9", "--dt", "1e-300"]),
    "duration_1e300_dt_1e-4": Case(["run", "--json", "--duration", "1e300", "--dt", "1e-4"]),
    "rho_1e-300": Case(["run", "--json", "--rho", "1e-300", "--duration", "0.02"]),
    "rho_5e-324": Case(["run", "--json", "--rho", "5e-324", "--duration", "0.02"]),
    "rho_1e-310_duration_0.05": Case(["run", "--json", "--rho", "1e-310", "--duration",
                                      "0.05"]),
    "rho_1e-300_duration_1e9": Case(["run", "--json", "--rho", "1e-300", "--duration", "1e9"]),
    "amplitude_1e20": Case(["run", "--json", "--amplitude", "1e20", "--duration", "0.001"]),
    "bad_solver_out_of_reach": Case(["run", "--json", "--solver", "xyz", "--amplitude", "1",
                                     "--duration", "0.01"]),
    "waypoint_1e300": Case(["run", "{task}", "--json"], task=(
        f'[robot]\nurdf = "{URDF}"\nleft_frame = "L_hand"\nright_frame = "R_hand"\n'
        '[trajectory]\nkind = "waypoints"\ntimes = [0.01]\nleft = [[1e300, 0, 0]]\n'
        'right = [[0, 0, 0]]\n'), extra={"max_steps": 10}),
    "duration_double_dash": Case(["run", "--json", "--duration=--"]),  # argparse gives []
    "duration_1e9_amplitude_1e20": Case(["run", "--json", "--duration", "1e9", "--amplitude",
                                         "1e20"]),
    "N_1e300": Case(["run", "--json", "--N", "1e300", "--duration", "0.02"]),
    "nu_1e-300": Case(["run", "--json", "--nu", "1e-300", "--duration", "0.02"]),
    "kappa_tiny": Case(["run", "--json", "--kappa", "5e-324", "--duration", "0.02"]),
    "posture_huge": Case(["run", "--json", "--posture", "L_elbow=1e300", "--duration", "0.02"]),
    "posture_locked_nan": Case(["run", "--json", "--posture", "torso_yaw=nan",
                                "--duration", "0.02"]),
}

MEMORY_CASES = {  # must be refused with one line naming the record's size
    "dt_1e-6": ["run", "--dt", "1e-6"],
    "duration_1e9": ["run", "--duration", "1e9"],
    "dt_1e-12": ["run", "--dt", "1e-12", "--duration", "0.05"],
    "dt_1e-300": ["run", "--dt", "1e-300"],  # a readable line, not a 300-digit step count
}


@pytest.mark.parametrize("name", list(ISSUE_CASES))
def test_issue_case(name, capsys, monkeypatch, tmp_path):
    check(ISSUE_CASES[name], capsys, monkeypatch, tmp_path)


@pytest.mark.parametrize("name", list(MEMORY_CASES))
def test_record_too_big_is_refused(name, capsys, monkeypatch, tmp_path):
    argv = MEMORY_CASES[name]
    o = run_measured(argv, capsys, monkeypatch, BASE_S)
    what = "mgddf " + " ".join(argv)
    assert o.error is None, f"{type(o.error).__name__}:\n{what}\n{o.tb}"
    lines = o.err.splitlines()
    assert o.code == 2 and len(lines) == 1 and ERROR_LINE.match(lines[0]), (
        f"{what}: exit {o.code}, stderr:\n{o.err}")
    assert ("record" in lines[0] and SIZE_UNIT.search(lines[0])) or "steps" in lines[0], (
        f"{what}: the error should name the record's size: {lines[0]}")
    assert len(lines[0]) <= 400, f"{what}: the error line is {len(lines[0])} characters long"
    assert o.seconds <= BASE_S


# ---------------------------------------------------------------------- hypothesis
FLOATS = st.floats(allow_nan=True, allow_infinity=True)
BOUND_FLAGS = ("--rho", "--N", "--kappa", "--nu", "--gain", "--amplitude")


@settings(max_examples=60, deadline=None, derandomize=True, database=None,
          phases=(Phase.explicit, Phase.generate),  # no shrinking: a slow case stays short
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(flag=st.sampled_from(BOUND_FLAGS), value=FLOATS,
       others=st.lists(st.tuples(st.sampled_from(BOUND_FLAGS), FLOATS), max_size=2),
       dt=st.none() | st.floats(1e-4, 1e-2) | FLOATS.filter(lambda x: not 1e-12 < x < 1e-4),
       duration=st.floats(1e-4, 0.05) | FLOATS.filter(lambda x: not 0.05 < x < 1e9),
       scheme=st.sampled_from(["mvn", "rmp", "mke"]),
       method=st.sampled_from(["gddf", "mgddf", "mgddf-safe"]))
def test_any_float(flag, value, others, dt, duration, scheme, method, capsys, monkeypatch,
                   tmp_path):
    """Any IEEE-754 double (subnormals, the largest finite, NaN, inf, -0.0) on one bound
    parameter, optionally on two more, with a short task time."""
    argv = ["run", "--json", f"--duration={duration!r}", "--scheme", scheme, "--method", method]
    if dt is not None:
        argv.append(f"--dt={dt!r}")
    for f, v in [(flag, value), *others]:
        argv.append(f"{f}={v!r}")
    with monkeypatch.context() as m:
        check(Case(argv, note="hypothesis"), capsys, m, tmp_path)


@pytest.mark.xdist_group("fuzz_random")
def test_the_fuzz_also_runs_plans():
    """Most fuzz cases are refused; enough of them must plan for the step bound to mean
    something (checked when the random cases ran in this session and passed)."""
    total = sum(OUTCOMES.values())
    if total < N_RANDOM // 2:
        pytest.skip("the random cases did not run (or failed) in this session")
    assert OUTCOMES["exit 0"] >= 0.15 * total, dict(OUTCOMES)
