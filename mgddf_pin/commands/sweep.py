"""``mgddf sweep``: safety maps, i.e. parameter sweeps of the planner, on a Dask cluster.

A sweep spec (TOML) lists robots, methods, schemes and values of rho, N, kappa, nu, dt, the
task time and the ball-path amplitude, plus a number of seeded random start postures and random
goal bands per robot. Every combination is one run: the ball catch (up, left, down, back, each
leg ``amplitude`` m, ``duration`` s in all) from the start posture, planned with the given
parameters. Runs are Dask tasks: by default on a ``dask.distributed.LocalCluster`` of
``--workers`` processes with one thread each, or on the cluster of ``--scheduler ADDRESS``.
Each worker builds each robot once and keeps it (a per-thread cache, :func:`robot_context`).

Spec format (every key is optional except ``robots``)::

    description = "a safety map"
    seed = 0                      # seed of the random start postures and goal bands
    robots = ["humanoid",         # the embedded humanoid (robots/ball_catch.toml), or "embedded"
              "talos", "baxter",  # example-robot-data presets (or URDF stems, with frames)
              "my_task.toml",     # a task file: its robot, start posture, gesture, [planner]
              { urdf = "arm.urdf", left_frame = "l_hand", right_frame = "r_hand",
                label = "arm" }]  # a [robot] table of a task file (+ an optional label)
    methods = ["gddf", "mgddf", "mgddf-safe"]   # default: all three
    schemes = ["mvn"]             # mvn | rmp | mke (default mvn)
    solver = "proxsuite"          # default: the task's
    starts = 4                    # random start postures per robot (inside the URDF limits)
    goals = 4                     # random goal bands per robot (inside the URDF limits)
    task_start = false            # also the task's own start posture (start = -1);
    task_goal = false             #   default true when starts (goals) = 0
    tolerance_deg = 1e-6          # band excess above this counts as "> 0" [deg]

    [parameters]                  # one value, a list, or a range, per axis
    rho = [1.0, 2.0, 4.0]                            # [s]
    N = 1.0
    kappa = { min = 0.5, max = 0.95, num = 4 }       # linear range, num values, ends included
    nu = { min = 1.0, max = 8.0, num = 4, log = true }   # [1/s] log-spaced
    dt = 0.001                                       # [s]
    duration = 3.0                                   # [s] task time T_d
    amplitude = 0.05                                 # [m] each leg of the ball path

    [random]
    start_margin = 0.05           # share of each joint's range kept free at both ends (starts)
    goal_width = [0.0, 0.5]       # goal band width: uniform share of the joint's range
    goal_share = 1.0              # share of the arm joints that get a goal band

Random draws are seeded by ``(seed, robot label, start/goal, index)``: a start posture is
uniform in the middle ``1 - 2 start_margin`` of each joint's range (continuous joints: in
[-pi, pi]); a goal band has a uniform width in ``goal_width`` times the range and a uniform
position inside the URDF limits (continuous joints get none). Start index ``-1`` / goal index
``-1`` are the task's own start posture and gesture (a preset has no gesture: its goal band is
its URDF limits). The trajectory of a task file is not used; every run is the ball catch above.

MGDDF-safe is guaranteed inside the GDDF band only under its conditions (S0)-(S3)
(:func:`mgddf_pin.maths.bounds.safe_band`). (S0) ``nu dt <= 1`` is checked for every method when the
spec is read (the planner refuses it for all of them); (S1)-(S3) depend on the robot, the goal
band and the start posture: they are evaluated for every run (column ``conditions``: ``ok`` or
the failing ones, e.g. ``S2,S3``), and an MGDDF-safe run whose conditions fail is not planned
(the planner refuses it) but written with status ``conditions_failed`` and counted in the
summary. Other methods are planned either way.

Results (``--out DIR``): one row per run, written as results come back, a Parquet part file
per batch in ``DIR/parts/`` (with pyarrow; else ``DIR/parts/rows.csv``, flushed per batch), so
an interrupted sweep loses at most the batch in flight and ``--resume`` runs only the run ids
not yet written (run ids are a hash of the run's parameters, robot and seed). At the end: the
consolidated ``DIR/results.parquet`` (or ``results.csv``), in spec order, and the summary,
printed and written to ``DIR/summary.md``. Columns: ``PLAN_COLUMNS`` (the run's parameters),
``status`` (``ok`` | ``conditions_failed`` | ``error`` | ``lost``: the task was lost with
its worker, and ``--resume`` runs it again), ``conditions``, ``message``, every
metric of ``mgddf run --json`` (``band_excess_deg_by_joint`` becomes ``worst_joint`` and
``worst_time_s``: the joint and time of the largest band excess), ``seconds`` and
``cpu_seconds`` (the run's wall time and the CPU time its worker thread got [s]; their ratio
shows how much of a core the run had on a shared machine); ``TIMING_COLUMNS`` are the
columns that depend on the machine.

Reproducibility: the control step's budget is counted in solver iterations, never in wall
time (:class:`~mgddf_pin.step.config.PlannerConfig`), so a loaded machine or a slow worker changes
no run: a sweep's figures are the same on any machine that runs the same library versions.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import itertools
import json
import logging
import math
import os
import signal
import sys
import threading
import time
import zlib
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import IO, Any

import numpy as np

from ..checks.counts import MAX_AXIS_VALUES, MAX_RUNS, check_count, max_workers
from ..checks.outputs import check_output
from ..exceptions import MGDDFError, ParameterError, TaskError
from ..io.record import Metrics, excess, summary
from ..maths.bounds import METHODS, BoundParams, safe_margin_failures, validate_safe_margin
from ..step.config import PlannerConfig
from ..step.schemes import SCHEMES

LOST = "lost"  # status of a run whose task Dask lost (a worker killed); --resume runs it again
SPEC_KEYS = ("description", "seed", "robots", "methods", "schemes", "solver", "starts", "goals",
             "task_start", "task_goal", "tolerance_deg", "parameters", "random")
AXES = ("rho", "N", "kappa", "nu", "dt", "duration", "amplitude")
AXIS_DEFAULTS: dict[str, float] = {"rho": 2.0, "N": 1.0, "kappa": 0.85, "nu": 2.0, "dt": 1e-3,
                                   "duration": 3.0, "amplitude": 0.05}
RANGE_KEYS = ("min", "max", "num", "log")
RANDOM_KEYS = ("start_margin", "goal_width", "goal_share")
EMBEDDED_NAMES = ("humanoid", "embedded")
EMBEDDED = "<embedded>"  # task of the embedded humanoid, resolved on each worker
DEFAULT_TOLERANCE_DEG = 1e-6
EXTRA_HINT = "pip install 'mgddf_pin[sweep]' (dask[distributed], pyarrow, tqdm)"

# the run's parameters: what the spec decides (column -> type)
PLAN_COLUMNS: dict[str, str] = {
    "run_id": "str", "robot": "str", "start": "int", "goal": "int", "seed": "int",
    "method": "str", "scheme": "str", "solver": "str",
    **dict.fromkeys(AXES, "float"),
}
TIMING_COLUMNS = ("seconds", "cpu_seconds", "median_step_us", "p99_step_us", "max_step_us")


def _metric_columns() -> dict[str, str]:
    """Flat columns of :class:`~mgddf_pin.io.record.Metrics` (dict fields left out)."""
    out = {}
    for f in fields(Metrics):
        kind = str(f.type)
        if kind.startswith("dict"):
            continue
        out[f.name] = ("int" if kind.startswith("int") else "float" if kind.startswith("float")
                       else "bool" if kind.startswith("bool") else "str")
    return out


RESULT_COLUMNS: dict[str, str] = {
    "status": "str", "conditions": "str", "message": "str",
    "model": "str", "urdf": "str", "left_frame": "str", "right_frame": "str",
    "orientation": "str", "relative": "str",
    **_metric_columns(),
    # keys of `mgddf run --json` beside the Metrics (the self-collision check's)
    "min_collision_distance_m": "float", "collision_pairs": "int", "collision_active_steps": "int",
    "min_collision_margin_m": "float",
    "worst_joint": "str", "worst_time_s": "float", "seconds": "float", "cpu_seconds": "float",
}
COLUMNS: dict[str, str] = {**PLAN_COLUMNS, **RESULT_COLUMNS}


# ---------------------------------------------------------------------------------------------
# the spec

@dataclass(frozen=True)
class RobotEntry:
    """A robot of the sweep. label: its name in the ``robot`` column. task: a task-file path
    (absolute) or ``EMBEDDED``; robot: else a ``[robot]`` table of a task file (paths
    absolute), JSON-able. Paths must be valid on the workers too."""

    label: str
    task: str | None = None
    robot: dict[str, Any] | None = None

    @property
    def key(self) -> str:
        """The entry as canonical JSON, the per-worker cache key and part of the run id."""
        return json.dumps(asdict(self), sort_keys=True)


@dataclass(frozen=True)
class RandomSpec:
    """How random starts and goals are drawn (module doc). Shares of each joint's range."""

    start_margin: float = 0.05
    goal_width: tuple[float, float] = (0.0, 0.5)
    goal_share: float = 1.0


@dataclass(frozen=True)
class RunPlan:
    """One run: plain, picklable parameters (what a Dask task receives).

    start, goal: index of the random start posture / goal band, -1 for the task's own.
    rho [s], N, kappa, nu [1/s], dt [s], duration [s], amplitude [m].
    """

    run_id: str
    robot: RobotEntry
    start: int
    goal: int
    seed: int
    method: str
    scheme: str
    solver: str | None
    rho: float
    N: float
    kappa: float
    nu: float
    dt: float
    duration: float
    amplitude: float
    random: RandomSpec = field(default_factory=RandomSpec)

    def row(self) -> dict[str, Any]:
        """The ``PLAN_COLUMNS`` of this run."""
        out = {k: getattr(self, k) for k in PLAN_COLUMNS if k != "robot"}
        out["robot"] = self.robot.label
        return out


@dataclass
class SweepSpec:
    """A parsed sweep spec (module doc)."""

    robots: list[RobotEntry]
    methods: list[str] = field(default_factory=lambda: list(METHODS))
    schemes: list[str] = field(default_factory=lambda: ["mvn"])
    solver: str | None = None
    seed: int = 0
    starts: int = 0
    goals: int = 0
    task_start: bool = True
    task_goal: bool = True
    tolerance_deg: float = DEFAULT_TOLERANCE_DEG
    axes: dict[str, list[float]] = field(
        default_factory=lambda: {k: [v] for k, v in AXIS_DEFAULTS.items()})
    random: RandomSpec = field(default_factory=RandomSpec)
    description: str = ""
    source: str = "<sweep>"

    def start_count(self) -> int:
        return int(bool(self.task_start)) + int(self.starts)

    def goal_count(self) -> int:
        return int(bool(self.task_goal)) + int(self.goals)

    def start_indices(self) -> list[int]:
        return ([-1] if self.task_start else []) + list(range(self.starts))

    def goal_indices(self) -> list[int]:
        return ([-1] if self.task_goal else []) + list(range(self.goals))

    def count(self) -> int:
        """Number of runs."""
        n = (len(self.robots) * self.start_count() * self.goal_count()
             * len(self.methods) * len(self.schemes))  # no list of the starts is built
        for v in self.axes.values():
            n *= len(v)
        return n

    def plans(self) -> Iterator[RunPlan]:
        """Every run, in spec order: robot, goal, start, method, scheme, then the axes."""
        for entry, goal, start in itertools.product(self.robots, self.goal_indices(),
                                                    self.start_indices()):
            for method, scheme, *values in itertools.product(
                    self.methods, self.schemes, *(self.axes[a] for a in AXES)):
                params = dict(zip(AXES, values, strict=True))
                ident = {"robot": entry.key, "start": start, "goal": goal, "seed": self.seed,
                         "method": method, "scheme": scheme, "solver": self.solver,
                         "random": asdict(self.random),
                         **{k: float(v).hex() for k, v in params.items()}}
                run_id = hashlib.sha1(json.dumps(ident, sort_keys=True).encode()).hexdigest()
                yield RunPlan(run_id[:16], entry, start, goal, self.seed, method, scheme,
                              self.solver, random=self.random, **params)


def load_spec(path: str | Path) -> SweepSpec:
    """Read and check a sweep spec (module doc); :class:`.TaskError` or
    :class:`.ParameterError` (one line, naming the key) when it is bad."""
    from ..io.taskfile import read_toml

    path = Path(path)
    data = read_toml(path, "sweep spec")
    return parse_spec(data, path.resolve().parent, str(path))


def parse_spec(data: Mapping[str, Any], base_dir: Path = Path("."),
               source: str = "<sweep>") -> SweepSpec:
    """A :class:`SweepSpec` from a TOML mapping; relative paths against ``base_dir``."""
    from ..io.taskfile import _keys, _string

    _keys(data, SPEC_KEYS, source, "the top level of the sweep spec")
    if "robots" not in data:
        raise TaskError(f"{source}: no `robots`; give e.g. robots = [\"humanoid\", \"talos\"]")
    robots = _as_list(data["robots"], source, "robots")
    if not robots:
        raise TaskError(f"{source}: robots is empty; give at least one robot")
    spec = SweepSpec(robots=[_robot_entry(r, i, base_dir, source) for i, r in enumerate(robots)],
                     source=source)
    labels = [r.label for r in spec.robots]
    for lab in labels:
        if labels.count(lab) > 1:
            raise TaskError(f"{source}: robot label {lab!r} is used twice; give the entries "
                            f"distinct `label`s")
    if "description" in data:
        spec.description = _string(data["description"], source, "description")
    spec.methods = _choices(data, "methods", METHODS, list(METHODS), source)
    spec.schemes = _choices(data, "schemes", SCHEMES, ["mvn"], source)
    if "solver" in data:
        from ..step.solvers import make_solver

        spec.solver = _string(data["solver"], source, "solver")
        try:
            make_solver(spec.solver)
        except MGDDFError as exc:
            raise TaskError(f"{source}: solver: {exc}") from None
    for key in ("seed", "starts", "goals"):
        if key in data:
            setattr(spec, key, _integer(data[key], source, key))
    for key in ("task_start", "task_goal"):
        default = (spec.starts if key == "task_start" else spec.goals) == 0
        value = data.get(key, default)
        if not isinstance(value, bool):
            raise TaskError(f"{source}: {key} = {value!r} must be true or false")
        setattr(spec, key, value)
    if not spec.start_count():
        raise TaskError(f"{source}: no start posture: give starts >= 1 or task_start = true")
    if not spec.goal_count():
        raise TaskError(f"{source}: no goal band: give goals >= 1 or task_goal = true")
    if "tolerance_deg" in data:
        spec.tolerance_deg = _number(data["tolerance_deg"], source, "tolerance_deg")
        if spec.tolerance_deg < 0:
            raise ParameterError(f"{source}: tolerance_deg = {spec.tolerance_deg:g} must be "
                                 f">= 0 deg")
    if "parameters" in data:
        params = _mapping(data["parameters"], source, "[parameters]")
        _keys(params, AXES, source, "[parameters]")
        for axis, value in params.items():
            spec.axes[axis] = parse_axis(value, source, f"parameters.{axis}")
    for axis, values in spec.axes.items():
        for v in values:
            _check_axis_value(axis, v, source)
    if "random" in data:
        spec.random = _parse_random(_mapping(data["random"], source, "[random]"), source)
    check_count(f"{source}: the sweep's run count", spec.count(), MAX_RUNS,
                "use fewer values, starts or goals (or split the sweep)")
    _check_combinations(spec)  # loops over axis combinations: after the count's limit
    return spec


def parse_axis(value: Any, source: str, key: str) -> list[float]:
    """Values of one axis: a number, a list of numbers, or ``{min, max, num[, log]}``
    (``num`` values from min to max, ends included; ``log = true``: geometric spacing)."""
    if isinstance(value, Mapping):
        from ..io.taskfile import _keys

        _keys(value, RANGE_KEYS, source, key)
        for k in ("min", "max", "num"):
            if k not in value:
                raise TaskError(f"{source}: {key} has no `{k}`; give {{ min = A, max = B, "
                                f"num = K }} (log = true for geometric spacing)")
        lo, hi = _number(value["min"], source, f"{key}.min"), _number(value["max"], source,
                                                                      f"{key}.max")
        num = _integer(value["num"], source, f"{key}.num")
        log = value.get("log", False)
        if not isinstance(log, bool):
            raise TaskError(f"{source}: {key}.log = {log!r} must be true or false")
        if num < 1:
            raise ParameterError(f"{source}: {key}.num = {num} must be >= 1")
        check_count(f"{source}: {key}.num", num, MAX_AXIS_VALUES, "give fewer values")
        if lo > hi:
            raise ParameterError(f"{source}: {key} has min {lo:g} > max {hi:g}; swap them")
        if num > 1 and lo == hi:
            raise ParameterError(f"{source}: {key} has min = max = {lo:g} and num = {num}; "
                                 f"give max > min or num = 1")
        if log and lo <= 0:
            raise ParameterError(f"{source}: {key} has log = true and min = {lo:g}; a log range "
                                 f"needs min > 0")
        values = (np.geomspace(lo, hi, num) if log else np.linspace(lo, hi, num)).tolist()
        values[0], values[-1] = lo, hi if num > 1 else lo  # exact ends
        return [float(v) for v in values]
    items = value if isinstance(value, list) else [value]
    if not items:
        raise TaskError(f"{source}: {key} is an empty list; give at least one value")
    out = [_number(v, source, f"{key}[{i}]" if isinstance(value, list) else key)
           for i, v in enumerate(items)]
    for v in out:
        if out.count(v) > 1:
            raise ParameterError(f"{source}: {key} lists {v:g} twice; give each value once")
    return out


def _check_axis_value(axis: str, v: float, source: str) -> None:
    checks: dict[str, tuple[Callable[[float], bool], str]] = {
        "rho": (lambda x: x > 0, "must be > 0 s (the sigmoid's time constant)"),
        "N": (lambda x: x >= 1, "must be >= 1 (tau = T_d / N)"),
        "kappa": (lambda x: 0 < x < 1, "must lie in the open interval (0, 1)"),
        "nu": (lambda x: x > 0, "must be > 0 1/s"),
        "dt": (lambda x: x > 0, "must be > 0 s (e.g. 0.001)"),
        "duration": (lambda x: x > 0, "must be > 0 s"),
        "amplitude": (lambda x: x >= 0, "must be >= 0 m"),
    }
    ok, hint = checks[axis]
    if not ok(v):
        raise ParameterError(f"{source}: parameters.{axis} = {v:g} is out of range: {axis} "
                             f"{hint}")


def _check_combinations(spec: SweepSpec) -> None:
    """Every (scheme, nu, dt, duration) must pass the planner's checks common to all methods
    ((S0) nu dt <= 1 among them; rho, N, kappa are checked one by one); MGDDF-safe's own
    conditions (S1)-(S3) are counted instead."""
    ax = spec.axes
    for scheme, nu, dt, duration in itertools.product(spec.schemes, ax["nu"], ax["dt"],
                                                      ax["duration"]):
        cfg = PlannerConfig(BoundParams("gddf", ax["rho"][0], ax["N"][0], ax["kappa"][0], nu),
                            scheme=scheme, dt=dt)
        try:
            cfg.validate(duration)
        except ParameterError as exc:
            raise ParameterError(f"{spec.source}: the combination nu = {nu:g}, dt = {dt:g}, "
                                 f"duration = {duration:g} is refused: {exc}") from None


def _parse_random(table: Mapping[str, Any], source: str) -> RandomSpec:
    from ..io.taskfile import _keys

    _keys(table, RANDOM_KEYS, source, "[random]")
    r = RandomSpec()
    if "start_margin" in table:
        m = _number(table["start_margin"], source, "random.start_margin")
        if not 0 <= m < 0.5:
            raise ParameterError(f"{source}: random.start_margin = {m:g} must lie in [0, 0.5) "
                                 f"(a share of each joint's range)")
        r = replace(r, start_margin=m)
    if "goal_width" in table:
        w = table["goal_width"]
        if not isinstance(w, list) or len(w) != 2:
            raise TaskError(f"{source}: random.goal_width = {w!r}; give [min, max] shares of "
                            f"the joint's range")
        lo, hi = (_number(x, source, f"random.goal_width[{i}]") for i, x in enumerate(w))
        if not 0 <= lo <= hi <= 1:
            raise ParameterError(f"{source}: random.goal_width = [{lo:g}, {hi:g}] must satisfy "
                                 f"0 <= min <= max <= 1")
        r = replace(r, goal_width=(lo, hi))
    if "goal_share" in table:
        s = _number(table["goal_share"], source, "random.goal_share")
        if not 0 < s <= 1:
            raise ParameterError(f"{source}: random.goal_share = {s:g} must lie in (0, 1]")
        r = replace(r, goal_share=s)
    return r


def _robot_entry(item: Any, i: int, base_dir: Path, source: str) -> RobotEntry:
    """A :class:`RobotEntry` from a ``robots`` item, checked by building the robot once."""
    from ..io.taskfile import ROBOT_KEYS, _keys, _resolve_path, _string, parse_task

    where = f"{source}: robots[{i}]"
    if isinstance(item, str):
        text = item.strip()
        if text.lower() in EMBEDDED_NAMES:
            entry = RobotEntry(text.lower(), task=EMBEDDED)
        elif text.endswith(".toml"):
            p = _resolve_path(text, base_dir).resolve()
            entry = RobotEntry(p.stem, task=str(p))
        elif text.endswith(".urdf"):
            raise TaskError(f"{where} = {item!r}: a URDF needs its hand frames; give "
                            f"{{ urdf = {item!r}, left_frame = \"...\", right_frame = \"...\" }}")
        else:
            entry = RobotEntry(text, robot={"name": text})
    elif isinstance(item, Mapping):
        _keys(item, ("label", "task", *ROBOT_KEYS), source, f"robots[{i}]")
        table = {k: v for k, v in item.items() if k not in ("label", "task")}
        if "task" in item:
            if table:
                raise TaskError(f"{where} has `task` and [robot] keys ({', '.join(table)}); "
                                f"put those in the task file")
            p = _resolve_path(_string(item["task"], source, f"robots[{i}].task"),
                              base_dir).resolve()
            entry = RobotEntry(p.stem, task=str(p))
        else:
            try:
                parsed = parse_task({"robot": table}, base_dir, where).robot
            except MGDDFError as exc:
                raise TaskError(str(exc)) from None
            if parsed.urdf is not None:
                table["urdf"] = str(parsed.urdf.resolve())
            if parsed.package_dirs:
                table["package_dirs"] = [str(d.resolve()) for d in parsed.package_dirs]
            label = (Path(table["urdf"]).stem if "urdf" in table
                     else str(table.get("name", f"robot{i}")))
            entry = RobotEntry(label, robot=table)
        if "label" in item:
            entry = replace(entry, label=_string(item["label"], source, f"robots[{i}].label"))
    else:
        raise TaskError(f"{where} = {item!r}; give a name (\"humanoid\", \"talos\", ...), a task "
                        f"file (\"x.toml\") or a table {{ urdf = ..., left_frame = ..., "
                        f"right_frame = ... }}")
    if entry.task not in (None, EMBEDDED) and not Path(entry.task).is_file():
        raise TaskError(f"{where}: task file {entry.task!r} does not exist; check the path")
    try:
        task = _entry_task(entry)
        robot = task.build_robot()
        task.goal_band(robot)
    except MGDDFError as exc:
        raise TaskError(f"{where} ({entry.label}): {exc}") from None
    return entry


def _as_list(value: Any, source: str, key: str) -> list[Any]:
    if isinstance(value, list):
        return value
    if isinstance(value, str | Mapping):
        return [value]
    raise TaskError(f"{source}: {key} = {value!r} must be a list")


def _choices(data: Mapping[str, Any], key: str, valid: Sequence[str], default: list[str],
             source: str) -> list[str]:
    if key not in data:
        return default
    items = _as_list(data[key], source, key)
    if not items:
        raise TaskError(f"{source}: {key} is empty; give some of: {', '.join(valid)}")
    for v in items:
        if v not in valid:
            raise TaskError(f"{source}: {key} has {v!r}; choose from: {', '.join(valid)}")
        if items.count(v) > 1:
            raise TaskError(f"{source}: {key} lists {v!r} twice")
    return list(items)


def _mapping(value: Any, source: str, where: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise TaskError(f"{source}: {where} must be a table (key = value entries)")
    return value


def _number(value: Any, source: str, key: str) -> float:
    from ..io.taskfile import _number as number

    return number(value, source, key)


def _integer(value: Any, source: str, key: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise TaskError(f"{source}: {key} = {value!r} must be an integer")
    if value < 0:
        raise ParameterError(f"{source}: {key} = {value} must be >= 0")
    return int(value)


# ---------------------------------------------------------------------------------------------
# on the workers

@dataclass
class RobotContext:
    """A robot built on a worker, with what every run on it shares.

    task: its task; robot: the :class:`.DualArm`; q0 (n,) the task's own start posture [rad];
    goal_lower, goal_upper (n,) the task's own goal band [rad]; config: the task's planner
    parameters (the base of every run).
    """

    task: Any
    robot: Any
    q0: np.ndarray
    goal_lower: np.ndarray
    goal_upper: np.ndarray
    config: PlannerConfig


_LOCAL = threading.local()
BUILDS = {"count": 0}  # robots built in this process (all threads), for the tests


def _entry_task(entry: RobotEntry) -> Any:
    from ..io.taskfile import DEFAULT_TASK, load_task, parse_task

    if entry.task == EMBEDDED:
        return load_task(DEFAULT_TASK)
    if entry.task is not None:
        return load_task(entry.task)
    return parse_task({"robot": dict(entry.robot or {})}, Path("/"), entry.label)


def robot_context(entry: RobotEntry) -> RobotContext:
    """The :class:`RobotContext` of ``entry``, built once per worker thread and kept (a
    :class:`.DualArm` holds Pinocchio data that one thread at a time may use)."""
    cache: dict[str, RobotContext] | None = getattr(_LOCAL, "robots", None)
    if cache is None:
        cache = _LOCAL.robots = {}
    key = entry.key
    if key not in cache:
        task = _entry_task(entry)
        robot = task.build_robot()
        gl, gu = task.goal_band(robot)
        config = task.planner_config()
        q0 = task.start_posture(robot, gl, gu, config)
        cache[key] = RobotContext(task, robot, q0, gl, gu, config)
        BUILDS["count"] += 1
    return cache[key]


def _rng(seed: int, label: str, kind: int, index: int) -> np.random.Generator:
    return np.random.default_rng([seed, zlib.crc32(label.encode()), kind, index])


def random_start(q_min: np.ndarray, q_max: np.ndarray, rng: np.random.Generator,
                 margin: float = 0.05) -> np.ndarray:
    """A start posture (n,) [rad or m]: uniform in the middle ``1 - 2 margin`` of each joint's
    range; a continuous (unbounded) joint uniform in [-pi, pi]."""
    u = rng.random(q_min.shape)
    finite = np.isfinite(q_min) & np.isfinite(q_max)
    lo = np.where(finite, q_min, -math.pi)
    hi = np.where(finite, q_max, math.pi)
    span = hi - lo
    m = np.where(finite, margin, 0.0)
    return lo + span * (m + (1 - 2 * m) * u)


def random_goal(q_min: np.ndarray, q_max: np.ndarray, rng: np.random.Generator,
                width: tuple[float, float] = (0.0, 0.5), share: float = 1.0
                ) -> tuple[np.ndarray, np.ndarray]:
    """A goal band (n,), (n,) [rad or m] inside the URDF limits: for a share ``share`` of the
    joints (drawn) a band of uniform width in ``width`` times the range at a uniform position;
    the other joints and the continuous ones keep their limits."""
    u = rng.random((3,) + q_min.shape)
    finite = np.isfinite(q_min) & np.isfinite(q_max)
    span = np.where(finite, q_max - q_min, 0.0)
    w = span * (width[0] + (width[1] - width[0]) * u[0])
    lo = np.where(finite, q_min, 0.0) + (span - w) * u[1]
    chosen = finite & (u[2] < share)
    gl = np.where(chosen, np.minimum(lo, q_max), q_min)
    gu = np.where(chosen, np.minimum(lo + w, q_max), q_max)
    return gl, np.maximum(gu, gl)


def safe_conditions(params: BoundParams, q_min: np.ndarray, q_max: np.ndarray,
                    goal_lower: np.ndarray, goal_upper: np.ndarray, qd_max: np.ndarray,
                    q0: np.ndarray, dt: float, duration: float) -> list[str]:
    """The conditions (S0)-(S3) of MGDDF-safe (:func:`mgddf_pin.maths.bounds.safe_band`) that fail,
    e.g. ``["S2", "S3"]`` (:func:`~mgddf_pin.maths.bounds.safe_margin_failures`).

    Units: angles [rad], qd_max [rad/s], dt and duration [s].
    """
    return [name for name, _ in safe_margin_failures(params, q_min, q_max, goal_lower,
                                                     goal_upper, qd_max, dt, q0=q0,
                                                     duration=duration)]


@dataclass
class PreparedRun:
    """A run made ready on a worker: robot, start q0 (n,) [rad], goal band (n,) [rad], config,
    the failing MGDDF-safe conditions."""

    robot: Any
    q0: np.ndarray
    goal_lower: np.ndarray
    goal_upper: np.ndarray
    config: PlannerConfig
    conditions: list[str]


def prepare(plan: RunPlan) -> PreparedRun:
    """Robot (cached), start posture, goal band and config of ``plan``."""
    ctx = robot_context(plan.robot)
    robot, r = ctx.robot, plan.random
    q0 = ctx.q0.copy() if plan.start < 0 else random_start(
        robot.q_min, robot.q_max, _rng(plan.seed, plan.robot.label, 0, plan.start),
        r.start_margin)
    if plan.goal < 0:
        gl, gu = ctx.goal_lower.copy(), ctx.goal_upper.copy()
    else:
        gl, gu = random_goal(robot.q_min, robot.q_max,
                             _rng(plan.seed, plan.robot.label, 1, plan.goal), r.goal_width,
                             r.goal_share)
    bounds = BoundParams(plan.method, plan.rho, plan.N, plan.kappa, plan.nu)
    cfg = replace(ctx.config, bounds=bounds, scheme=plan.scheme, dt=plan.dt,
                  solver=plan.solver or ctx.config.solver)
    cond = safe_conditions(bounds, robot.q_min, robot.q_max, gl, gu, robot.qd_max, q0, plan.dt,
                           plan.duration)
    return PreparedRun(robot, q0, gl, gu, cfg, cond)


def plan_run(plan: RunPlan) -> tuple[Any, Any]:
    """Plan one run of the sweep and return ``(robot, trajectory)`` (e.g. to look at the worst
    run of a sweep: ``plan_run(find_plan(load_spec(SPEC), run_id))``)."""
    from ..loops.planner import Planner
    from ..maths.hand_paths import ball_catch

    p = prepare(plan)
    path = ball_catch(p.robot.hand_positions(p.q0), plan.amplitude, plan.duration)
    traj = Planner(p.robot, p.goal_lower, p.goal_upper, p.config).run(
        path, p.q0, duration=plan.duration)
    return p.robot, traj


def find_plan(spec: SweepSpec, run_id: str) -> RunPlan:
    """The run of ``spec`` whose id is ``run_id``."""
    for plan in spec.plans():
        if plan.run_id == run_id:
            return plan
    raise TaskError(f"{spec.source}: no run has id {run_id!r}")


def execute(plan: RunPlan) -> dict[str, Any]:
    """Run ``plan`` (a Dask task) and return its row (``COLUMNS``); never raises for a bad
    run: an MGDDF-safe run whose conditions fail is ``conditions_failed``, any other failure
    ``error`` with the message."""
    from ..loops.planner import Planner
    from ..maths.hand_paths import ball_catch

    t0, c0 = time.perf_counter(), time.thread_time()
    row: dict[str, Any] = dict.fromkeys(COLUMNS)
    row.update(plan.row())
    try:
        p = prepare(plan)
        row["conditions"] = ",".join(p.conditions) or "ok"
        row["solver"] = p.config.solver
        robot = p.robot
        if plan.method == "mgddf-safe" and p.conditions:
            row["status"] = "conditions_failed"
            try:
                validate_safe_margin(p.config.bounds, robot.q_min, robot.q_max, p.goal_lower,
                                     p.goal_upper, robot.qd_max, plan.dt,
                                     names=robot.joint_names, q0=p.q0, duration=plan.duration)
                row["message"] = f"conditions {row['conditions']} fail"
            except MGDDFError as exc:
                row["message"] = str(exc)
        else:
            path = ball_catch(robot.hand_positions(p.q0), plan.amplitude, plan.duration)
            traj = Planner(robot, p.goal_lower, p.goal_upper, p.config).run(
                path, p.q0, duration=plan.duration)
            row.update(flat_summary(traj))
            row["status"] = "ok"
    except Exception as exc:  # a bad run is a row, not the end of the sweep
        row["status"] = "error"
        row["message"] = (str(exc) if isinstance(exc, MGDDFError)
                          else f"{type(exc).__name__}: {exc}")
    row["seconds"] = time.perf_counter() - t0
    row["cpu_seconds"] = time.thread_time() - c0
    return row


WORST_FLOOR = 1e-10  # [rad] a band excess below this names no worst joint (round-off decides)


def flat_summary(traj: Any) -> dict[str, Any]:
    """The keys of ``mgddf run --json`` as flat columns: ``robot`` becomes ``model``, the
    per-joint band excess becomes ``worst_joint`` and ``worst_time_s`` (None when it is below
    ``WORST_FLOOR``: which joint is "worst" at 1e-16 rad is round-off)."""
    s = summary(traj)
    out = {k: v for k, v in s.items() if k in RESULT_COLUMNS and not isinstance(v, dict)}
    out["model"] = s.get("robot")
    exc = excess(traj.q, traj.band_lower, traj.band_upper)
    if exc.size and exc.max() > WORST_FLOOR:  # below it: round-off, no joint to name
        k, j = np.unravel_index(int(exc.argmax()), exc.shape)
        out["worst_joint"], out["worst_time_s"] = traj.joint_names[j], float(traj.t[k])
    return out


# ---------------------------------------------------------------------------------------------
# results on disk

def _convert(kind: str, text: str) -> Any:
    if text == "":
        return None
    if kind == "int":
        return int(text)
    if kind == "float":
        return float(text)
    if kind == "bool":
        return text == "True"
    return text


class ResultStore:
    """The rows of a sweep in ``out``: part files in ``out/parts/`` (module doc).

    fmt: ``parquet`` (one part file per :meth:`flush`, written atomically) or ``csv`` (rows
    appended to ``parts/rows.csv``, flushed and synced per :meth:`flush`).
    """

    def __init__(self, out: Path, fmt: str = "auto") -> None:
        self.out, self.parts = Path(out), Path(out) / "parts"
        existing = self._existing_format()
        if fmt == "auto":
            fmt = existing or ("parquet" if _have_pyarrow() else "csv")
        if existing and existing != fmt:
            raise TaskError(f"{self.out} holds {existing} results; resume it with "
                            f"--format {existing}")
        if fmt == "parquet" and not _have_pyarrow():
            raise MGDDFError(f"Parquet results need pyarrow: {EXTRA_HINT}; or --format csv")
        self.fmt = fmt
        self.pending: list[dict[str, Any]] = []
        self._seq = len(list(self.parts.glob("part-*.parquet"))) if self.parts.is_dir() else 0

    def _existing_format(self) -> str | None:
        if not self.parts.is_dir():
            return None
        if any(self.parts.glob("part-*.parquet")):
            return "parquet"
        if (self.parts / "rows.csv").is_file():
            return "csv"
        return None

    def has_rows(self) -> bool:
        return self._existing_format() is not None

    def read(self) -> list[dict[str, Any]]:
        """Every row written so far (a run written twice: its first row)."""
        rows: list[dict[str, Any]] = []
        if not self.parts.is_dir():
            return rows
        if self.fmt == "parquet":
            import pyarrow.parquet as pq

            for part in sorted(self.parts.glob("part-*.parquet")):
                try:
                    rows.extend(pq.read_table(part).to_pylist())
                except (OSError, ValueError) as exc:  # pyarrow's ArrowInvalid is a ValueError
                    why = (str(exc).splitlines() or ["unreadable"])[0][:120]
                    raise TaskError(f"sweep part file {str(part)!r} is corrupt ({why}); "
                                    f"delete it and --resume: its runs are planned again"
                                    ) from exc
        elif (self.parts / "rows.csv").is_file():
            with (self.parts / "rows.csv").open(newline="") as f:
                for r in csv.DictReader(f):
                    if None in r.values() or None in r:  # a line cut off by a kill
                        continue
                    rows.append({k: _convert(COLUMNS.get(k, "str"), v) for k, v in r.items()})
        first: dict[str, int] = {}
        out = []
        for r in rows:  # a run lost, then retried: its retried row
            at = first.get(r.get("run_id"))
            if at is None:
                first[r["run_id"]] = len(out)
                out.append(r)
            elif out[at]["status"] == LOST and r["status"] != LOST:
                out[at] = r
        return out

    def add(self, row: dict[str, Any]) -> None:
        self.pending.append(row)

    def flush(self) -> None:
        """Write the pending rows (a part file, or appended CSV lines)."""
        if not self.pending:
            return
        self.parts.mkdir(parents=True, exist_ok=True)
        if self.fmt == "parquet":
            import pyarrow.parquet as pq

            self._seq += 1
            final = self.parts / f"part-{self._seq:06d}-{os.getpid()}.parquet"
            tmp = final.with_suffix(".tmp")
            pq.write_table(_arrow_table(self.pending), tmp)
            os.replace(tmp, final)
        else:
            path = self.parts / "rows.csv"
            new = not path.is_file() or path.stat().st_size == 0
            if not new:
                _cut_partial_line(path)
            with path.open("a", newline="") as f:
                w = csv.DictWriter(f, fieldnames=list(COLUMNS), extrasaction="ignore")
                if new:
                    w.writeheader()
                for r in self.pending:
                    w.writerow({k: "" if v is None else v for k, v in r.items()})
                f.flush()
                os.fsync(f.fileno())
        self.pending.clear()

    def consolidate(self, order: Mapping[str, int]) -> tuple[Path, list[dict[str, Any]]]:
        """Write ``results.parquet`` (or ``.csv``): the rows of the run ids in ``order``
        (run id -> position), sorted by it. Returns the path and the rows."""
        rows = [r for r in self.read() if r["run_id"] in order]
        rows.sort(key=lambda r: order[r["run_id"]])
        path = self.out / f"results.{self.fmt}"
        tmp = path.with_suffix(".tmp")
        if self.fmt == "parquet":
            import pyarrow.parquet as pq

            pq.write_table(_arrow_table(rows), tmp)
        else:
            with tmp.open("w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=list(COLUMNS), extrasaction="ignore")
                w.writeheader()
                for r in rows:
                    w.writerow({k: "" if v is None else v for k, v in r.items()})
        os.replace(tmp, path)
        return path, rows


def _cut_partial_line(path: Path) -> None:
    """Drop a last line without its newline (a write cut off by a kill)."""
    with path.open("rb+") as f:
        data = f.read()
        if data and not data.endswith(b"\n"):
            f.truncate(data.rfind(b"\n") + 1)


def _have_pyarrow() -> bool:
    try:
        import pyarrow  # noqa: F401
        import pyarrow.parquet  # noqa: F401
    except ImportError:
        return False
    return True


def _arrow_table(rows: list[dict[str, Any]]) -> Any:
    import pyarrow as pa

    types = {"str": pa.string(), "int": pa.int64(), "float": pa.float64(), "bool": pa.bool_()}
    schema = pa.schema([(k, types[v]) for k, v in COLUMNS.items()])
    return pa.Table.from_pylist([{k: r.get(k) for k in COLUMNS} for r in rows], schema=schema)


def read_results(out: str | Path) -> list[dict[str, Any]]:
    """The rows of ``out/results.parquet`` (or ``.csv``) as dicts."""
    out = Path(out)
    if (out / "results.parquet").is_file():
        import pyarrow.parquet as pq

        return pq.read_table(out / "results.parquet").to_pylist()
    with (out / "results.csv").open(newline="") as f:
        return [{k: _convert(COLUMNS.get(k, "str"), v) for k, v in r.items()}
                for r in csv.DictReader(f)]


# ---------------------------------------------------------------------------------------------
# the summary

def _where(r: Mapping[str, Any]) -> str:
    at = f" at t = {r['worst_time_s']:.3g} s" if r.get("worst_time_s") is not None else ""
    return (f"{r['robot']} {r.get('worst_joint') or '?'}{at}; start {r['start']}, goal "
            f"{r['goal']}, {r['scheme']}, rho={r['rho']:g}, N={r['N']:g}, "
            f"kappa={r['kappa']:g}, nu={r['nu']:g}, dt={r['dt']:g}, T={r['duration']:g} "
            f"(run {r['run_id']})")


def _share(k: int, n: int) -> str:
    return f"{100.0 * k / n:.1f} % ({k}/{n})" if n else "-"


def summarize(rows: Sequence[Mapping[str, Any]], methods: Sequence[str] | None = None,
              tolerance_deg: float = DEFAULT_TOLERANCE_DEG, title: str = "") -> str:
    """The sweep's summary (markdown): per method the share of runs with band excess above
    ``tolerance_deg`` [deg] (against the GDDF band), the worst excess and where it was, over
    all runs and over the runs whose MGDDF-safe conditions hold; the runs whose conditions fail
    (MGDDF-safe: not run) and the failed runs, counted apart; the share per robot."""
    methods = list(methods or dict.fromkeys(r["method"] for r in rows))
    lines = [f"# Sweep summary{': ' + title if title else ''}", ""]
    ok = [r for r in rows if r["status"] == "ok"]
    lines.append(f"{len(rows)} runs, {len(ok)} planned; band excess against the GDDF band "
                 f"Theta_set(t), counted as > 0 above {tolerance_deg:g} deg. Conditions: "
                 f"(S1) |Delta|/(4 rho) <= qd_max, (S2) kappa rho nu >= 1, (S3) start inside "
                 f"the band at t = 0 ((S0) nu dt <= 1 holds for every run).")
    lines += ["", "| method | runs | planned | conditions fail | errors | band excess > 0 | "
              "worst [deg] | where |", "|---|---|---|---|---|---|---|---|"]
    for m in methods:
        mine = [r for r in rows if r["method"] == m]
        ran = [r for r in mine if r["status"] == "ok"]
        bad = [r for r in ran if r["max_band_excess_deg"] > tolerance_deg]
        failing = [r for r in mine if r["conditions"] not in (None, "ok")]
        codes = {c: sum(c in (r["conditions"] or "") for r in failing)
                 for c in ("S0", "S1", "S2", "S3")}
        fail_text = f"{len(failing)}" + (" (" + ", ".join(f"{c} {k}" for c, k in codes.items()
                                                         if k) + ")" if failing else "")
        if m == "mgddf-safe" and failing:
            fail_text += ", not run"
        errors = sum(r["status"] in ("error", LOST) for r in mine)
        worst = max(ran, key=lambda r: r["max_band_excess_deg"], default=None)
        wtext = f"{worst['max_band_excess_deg']:.4g}" if worst else "-"
        where = _where(worst) if worst and worst["max_band_excess_deg"] > tolerance_deg else "-"
        lines.append(f"| {m} | {len(mine)} | {len(ran)} | {fail_text} | {errors} | "
                     f"{_share(len(bad), len(ran))} | {wtext} | {where} |")
    lines += ["", "Runs whose conditions (S0)-(S3) hold:", "",
              "| method | planned | band excess > 0 | worst [deg] | where |",
              "|---|---|---|---|---|"]
    for m in methods:
        held = [r for r in ok if r["method"] == m and r["conditions"] == "ok"]
        bad = [r for r in held if r["max_band_excess_deg"] > tolerance_deg]
        worst = max(held, key=lambda r: r["max_band_excess_deg"], default=None)
        wtext = f"{worst['max_band_excess_deg']:.4g}" if worst else "-"
        where = _where(worst) if worst and worst["max_band_excess_deg"] > tolerance_deg else "-"
        lines.append(f"| {m} | {len(held)} | {_share(len(bad), len(held))} | {wtext} | "
                     f"{where} |")
    robots = list(dict.fromkeys(r["robot"] for r in rows))
    lines += ["", "Band excess > 0, per robot (planned runs):", "",
              "| robot | " + " | ".join(methods) + " |", "|---|" + "---|" * len(methods)]
    for rob in robots:
        cells = []
        for m in methods:
            ran = [r for r in ok if r["robot"] == rob and r["method"] == m]
            cells.append(_share(sum(r["max_band_excess_deg"] > tolerance_deg for r in ran),
                                len(ran)))
        lines.append(f"| {rob} | " + " | ".join(cells) + " |")
    if ok:
        urdf = max(r["max_limit_excess_deg"] for r in ok)
        relaxed = sum((r["relaxed_steps"] or 0) > 0 for r in ok)
        track = max(r["max_tracking_error_m"] for r in ok)
        lines += ["", f"URDF-limit excess: max {urdf:.3g} deg over the planned runs; runs with "
                  f"relaxed steps: {_share(relaxed, len(ok))}; max tracking error "
                  f"{track * 1e3:.3g} mm."]
    errors = [r for r in rows if r["status"] in ("error", LOST)]
    if errors:
        lines += ["", f"First error ({len(errors)} runs failed): {errors[0]['message']} "
                  f"(run {errors[0]['run_id']})"]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------------
# the sweep

class _Bar:
    """A plain progress bar with an ETA, when tqdm is not installed."""

    def __init__(self, total: int, initial: int, stream: IO[str]) -> None:
        self.total, self.n, self.start, self.stream = total, initial, initial, stream
        self.t0 = self.last = time.perf_counter()

    def update(self, k: int = 1) -> None:
        self.n += k
        now = time.perf_counter()
        if now - self.last < 1.0 and self.n < self.total:
            return
        self.last = now
        rate = (self.n - self.start) / max(now - self.t0, 1e-9)
        eta = (self.total - self.n) / rate if rate > 0 else float("inf")
        self.stream.write(f"sweep {self.n}/{self.total} runs, {rate:.2f} runs/s, ETA "
                          f"{eta:.0f} s\n")
        self.stream.flush()

    def close(self) -> None:
        pass


def _progress(total: int, initial: int, enabled: bool) -> Any:
    if not enabled:
        return None
    try:
        from tqdm import tqdm
    except ImportError:
        return _Bar(total, initial, sys.stderr)
    return tqdm(total=total, initial=initial, unit="run", desc="sweep", file=sys.stderr,
                smoothing=0.05, dynamic_ncols=True)


@dataclass
class SweepResult:
    """What :func:`run_sweep` returns: the consolidated rows and file, the summary, counts and
    the wall time [s] of the runs done in this call."""

    rows: list[dict[str, Any]]
    path: Path
    summary: str
    total: int
    skipped: int
    done: int
    seconds: float

    @property
    def runs_per_second(self) -> float:
        return self.done / self.seconds if self.seconds > 0 else 0.0


def _client(scheduler: str | None, workers: int | None, threads: bool) -> tuple[Any, Any]:
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise MGDDFError(f"mgddf sweep needs Dask: {EXTRA_HINT}") from None
    if scheduler:
        try:
            return Client(scheduler, timeout="20s"), None
        except (OSError, TimeoutError, ValueError) as exc:
            raise MGDDFError(f"cannot reach the Dask scheduler at {scheduler!r} ({exc}); check "
                             f"the address (e.g. tcp://host:8786)") from None
    n = workers or os.cpu_count() or 1
    check_count("--workers", n, max_workers(), f"give at most {max_workers()} (4 per CPU)")
    # Ctrl-C reaches every process of the terminal's group: the worker processes start with
    # SIGINT ignored (a disposition they inherit through exec, unlike a handler or, here, the
    # signal mask), so only this process sees it and ends the sweep in one line. A Ctrl-C in
    # the seconds the workers take to start is lost (ignored here too): press it again.
    main = threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
    try:
        # ":0": any free port (None still binds 8787, and a second sweep warns in 4 lines)
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=not threads,
                               dashboard_address=":0", silence_logs=logging.ERROR)
    finally:
        if main:
            signal.signal(signal.SIGINT, old)
    client = Client(cluster)
    if not threads:  # the worker processes' own loggers, beyond _close's reach
        client.run(_quiet_worker_logs)
    return client, cluster


def _quiet_worker_logs() -> None:
    """In each worker process of the sweep's own cluster: Dask's loggers at CRITICAL. After a
    Ctrl-C a worker whose heartbeat met the closing scheduler logged an ERROR with a traceback
    (``silence_logs`` reaches only the worker's nanny logger there); a run that fails is
    reported in the sweep's table (LOST, with its exception), not in a log."""
    names = [n for n in list(logging.root.manager.loggerDict) if n.split(".")[0] == "distributed"]
    for name in ["distributed", *names]:
        logging.getLogger(name).setLevel(logging.CRITICAL)


def run_sweep(spec: SweepSpec, out: str | Path, scheduler: str | None = None,
              workers: int | None = None, resume: bool = False, threads: bool = False,
              batch: int = 32, flush_seconds: float = 2.0, fmt: str = "auto",
              progress: bool = True, client: Any = None) -> SweepResult:
    """Run ``spec`` on Dask and write its results to ``out`` (module doc).

    scheduler: address of a running Dask scheduler (default: a LocalCluster of ``workers``
    processes, one thread each; ``threads``: worker threads in this process instead).
    client: an existing ``dask.distributed.Client`` (overrides both). resume: run only the run
    ids not yet in ``out``. batch / flush_seconds [s]: rows are written every ``batch`` results
    or ``flush_seconds`` s, whichever comes first. fmt: ``auto`` | ``parquet`` | ``csv``.
    """
    out = check_output(out, "--out", folder=True)  # its parent must exist: no parents made
    store = ResultStore(out, fmt)
    if store.has_rows() and not resume:
        raise TaskError(f"{out} already holds sweep results ({len(store.read())} runs); pass "
                        f"--resume to continue that sweep or choose another --out")
    plans = list(spec.plans())
    order = {p.run_id: i for i, p in enumerate(plans)}
    done_ids = {r["run_id"] for r in store.read() if r["status"] != LOST} if resume else set()
    todo = [p for p in plans if p.run_id not in done_ids]
    skipped = len(plans) - len(todo)
    out.mkdir(exist_ok=True)
    for tmp in out.glob("parts/*.tmp"):
        tmp.unlink()
    (out / "spec.json").write_text(json.dumps(
        {"source": spec.source, "description": spec.description, "runs": len(plans),
         "robots": [asdict(r) for r in spec.robots], "methods": spec.methods,
         "schemes": spec.schemes, "seed": spec.seed, "starts": spec.start_indices(),
         "goals": spec.goal_indices(), "axes": spec.axes, "random": asdict(spec.random),
         "tolerance_deg": spec.tolerance_deg}, indent=1))
    t0 = time.perf_counter()
    if todo:
        own = client is None
        cluster = None
        if own:
            client, cluster = _client(scheduler, workers, threads)
        bar = _progress(len(plans), skipped, progress)
        interrupted = False
        try:
            _gather(client, todo, store, bar, batch, flush_seconds)
        except BaseException:
            interrupted = True
            raise
        finally:
            store.flush()
            if bar is not None:
                bar.close()
            if own:
                _close(client, cluster, quiet=interrupted)
    seconds = time.perf_counter() - t0
    path, rows = store.consolidate(order)
    text = summarize(rows, spec.methods, spec.tolerance_deg, spec.description)
    (out / "summary.md").write_text(text)
    return SweepResult(rows, path, text, len(plans), skipped, len(todo), seconds)


def _close(client: Any, cluster: Any, quiet: bool) -> None:
    """Close our own client and cluster. After an interrupt (``quiet``) the scheduler, which runs
    in this process, logs an ERROR for each future the interrupt abandoned ("Couldn't gather
    keys ... forgotten"): not news to the user who pressed Ctrl-C, so Dask's loggers are held at
    CRITICAL while it shuts down, then restored."""
    names = [n for n in list(logging.root.manager.loggerDict)
             if n.split(".")[0] in ("distributed", "dask")]  # children may set their own level
    loggers = [logging.getLogger(name) for name in names]
    levels = [lg.level for lg in loggers]
    if quiet:
        for lg in loggers:
            lg.setLevel(logging.CRITICAL)
    try:
        client.close()
        if cluster is not None:
            cluster.close()
    finally:
        for lg, level in zip(loggers, levels, strict=True):
            lg.setLevel(level)


def _gather(client: Any, todo: Sequence[RunPlan], store: ResultStore, bar: Any, batch: int,
            flush_seconds: float) -> None:
    """Submit ``todo`` in a window of a few tasks per worker thread and store each row as it
    comes back; a task that Dask itself loses (a worker killed) becomes a ``lost`` row, which
    ``--resume`` runs again."""
    from dask.distributed import as_completed

    nthreads = max(1, sum(client.nthreads().values()))
    window = max(16, 8 * nthreads)
    it = iter(todo)

    def submit(plan: RunPlan) -> Any:
        fut = client.submit(execute, plan, key=f"mgddf-sweep-{plan.run_id}", pure=False)
        pending[fut.key] = plan
        return fut

    pending: dict[str, RunPlan] = {}
    ac = as_completed([submit(p) for p in itertools.islice(it, window)])
    last = time.perf_counter()
    for fut in ac:
        plan = pending.pop(fut.key)
        try:
            row = fut.result()
        except Exception as exc:  # the task was lost (e.g. KilledWorker): --resume retries it
            row = dict.fromkeys(COLUMNS)
            row.update(plan.row(), status=LOST, message=f"{type(exc).__name__}: {exc}")
        fut.release()
        store.add(row)
        nxt = next(it, None)
        if nxt is not None:
            ac.add(submit(nxt))
        if len(store.pending) >= batch or time.perf_counter() - last >= flush_seconds:
            store.flush()
            last = time.perf_counter()
        if bar is not None:
            bar.update(1)


# ---------------------------------------------------------------------------------------------
# command line

def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def _cmd_sweep(args: argparse.Namespace) -> int:
    if args.scheduler and args.workers is not None:
        raise TaskError("--workers is for the local cluster; with --scheduler the cluster's "
                        "own workers run the sweep")
    if args.workers is not None and args.workers < 1:
        raise ParameterError(f"--workers = {args.workers} must be >= 1")
    if args.workers is not None:
        check_count("--workers", args.workers, max_workers(),
                    f"give at most {max_workers()} (4 per CPU on this machine)")
    check_output(args.out, "--out", folder=True)
    if args.batch < 1:
        raise ParameterError(f"--batch = {args.batch} must be >= 1")
    spec = load_spec(args.spec)
    try:
        import dask.distributed  # noqa: F401
    except ImportError:
        raise MGDDFError(f"mgddf sweep needs Dask: {EXTRA_HINT}") from None
    old = (signal.signal(signal.SIGTERM, _interrupt)
           if threading.current_thread() is threading.main_thread() else None)
    try:
        result = run_sweep(spec, args.out, scheduler=args.scheduler, workers=args.workers,
                           resume=args.resume, threads=args.threads, batch=args.batch,
                           fmt=args.format, progress=not args.no_progress)
    except KeyboardInterrupt:
        store = ResultStore(Path(args.out), args.format)
        print(f"mgddf: interrupted: {len(store.read())} of {spec.count()} runs are in "
              f"{args.out}; rerun with --resume to finish", file=sys.stderr)
        return 130
    finally:
        if old is not None:
            signal.signal(signal.SIGTERM, old)
    print(result.summary, end="")
    print(f"\n{result.done} runs in {result.seconds:.1f} s ({result.runs_per_second:.2f} "
          f"runs/s), {result.skipped} already done; results: {result.path}; summary: "
          f"{Path(args.out) / 'summary.md'}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``sweep`` subcommand."""
    p = subparsers.add_parser(
        "sweep", help="parameter sweeps (safety maps) on a Dask cluster",
        description="Run every combination of a sweep spec (robots, methods, schemes, rho, N, "
                    "kappa, nu, dt, random start postures and goal bands) as Dask tasks; one "
                    "row per run in DIR/results.parquet and a summary in DIR/summary.md. "
                    "Needs the [sweep] extra.")
    p.add_argument("spec", metavar="SPEC.toml", help="sweep spec (see mgddf_pin/commands/sweep.py)")
    p.add_argument("--out", required=True, metavar="DIR", help="folder of the results")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="address of a running Dask scheduler, e.g. tcp://host:8786 "
                        "(default: a local cluster)")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="worker processes of the local cluster (default: the number of cores)")
    p.add_argument("--threads", action="store_true",
                   help="local cluster of worker threads in this process instead of processes")
    p.add_argument("--resume", action="store_true",
                   help="continue the sweep in DIR: skip the runs already written")
    p.add_argument("--batch", type=int, default=32, metavar="K",
                   help="write results every K runs (and every 2 s; default 32)")
    p.add_argument("--format", choices=("auto", "parquet", "csv"), default="auto",
                   help="results format (default: parquet with pyarrow, else csv)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.set_defaults(func=_cmd_sweep)
