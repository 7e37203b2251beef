"""Command line: ``mgddf run | compare | replay | bench``.

Every :class:`~mgddf_pin.exceptions.MGDDFError` becomes one line on stderr and exit code 2.
Subcommands live in their own modules; each exposes ``register(subparsers)`` which adds its
parser and sets ``func`` (taking the parsed args, returning an exit code).
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from . import humanoid
from .bounds import BoundParams
from .exceptions import MGDDFError, ParameterError, TaskError
from .planner import PlannerConfig
from .robot import DualArm
from .taskfile import DEFAULT_TASK, RobotSpec, Task, TrajectorySpec, load_gesture, load_task
from .trajectory import Trajectory

# modules that add subcommands beside `run`, each with register(subparsers)
SUBCOMMAND_MODULES = ("compare", "viz", "bench", "export")


def _number(text: str) -> float:
    """argparse type: a float; NaN and inf are rejected later with a named error."""
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None


def add_planner_args(p: argparse.ArgumentParser) -> None:
    """Planner options shared by every command that plans."""
    d, b = PlannerConfig(), BoundParams()
    g = p.add_argument_group("planner")
    g.add_argument("--method", default=None, help=f"gesture-bound method (default {b.method})")
    g.add_argument("--scheme", default=None, help=f"mvn | rmp | mke (default {d.scheme})")
    g.add_argument("--rho", type=_number, default=None, help=f"sigmoid time constant [s] "
                   f"(default {b.rho})")
    g.add_argument("--N", type=_number, default=None, help=f"tau = T_d / N (default {b.N:g})")
    g.add_argument("--kappa", type=_number, default=None, help=f"margin coefficient in (0, 1) "
                   f"(default {b.kappa})")
    g.add_argument("--nu", type=_number, default=None, help=f"bound gain [1/s] (default {b.nu})")
    g.add_argument("--dt", type=_number, default=None, help=f"control period [s] "
                   f"(default {d.dt})")
    g.add_argument("--gain", type=_number, default=None, help=f"position feedback gain K [1/s] "
                   f"(default {d.gain})")
    g.add_argument("--solver", default=None, help=f"QP solver: proxsuite | lvi | rnn "
                   f"(default {d.solver})")


def config_from_args(args: argparse.Namespace, base: PlannerConfig | None = None
                     ) -> PlannerConfig:
    """A :class:`PlannerConfig` from ``base`` overridden by the options that were given."""
    base = base or PlannerConfig()
    b = base.bounds

    def pick(name, default):
        v = getattr(args, name, None)
        return default if v is None else v

    bounds = BoundParams(pick("method", b.method), pick("rho", b.rho), pick("N", b.N),
                         pick("kappa", b.kappa), pick("nu", b.nu))
    return PlannerConfig(bounds=bounds, scheme=pick("scheme", base.scheme),
                         dt=pick("dt", base.dt), gain=pick("gain", base.gain),
                         rmp_lambda=base.rmp_lambda, solver=pick("solver", base.solver),
                         relax_weight=base.relax_weight)


def summary(traj: Trajectory) -> dict:
    """The JSON object of ``mgddf run --json``: the run's set-up and its metrics."""
    meta = traj.meta
    out = {k: meta.get(k) for k in ("robot", "urdf", "left_frame", "right_frame", "method",
                                    "scheme", "solver", "rho", "N", "kappa", "nu", "dt",
                                    "duration")}
    out.update(traj.metrics().to_dict())
    return out


def print_summary(s: dict, file=None) -> None:
    file = file or sys.stdout
    print(f"{s['robot']}: {s['method']} / {s['scheme']} / {s['solver']}, {s['steps']} steps of "
          f"{s['dt'] * 1e3:g} ms (rho={s['rho']:g}, N={s['N']:g}, kappa={s['kappa']:g}, "
          f"nu={s['nu']:g})", file=file)
    print(f"  URDF-limit excess   {s['max_limit_excess_deg']:.3g} deg", file=file)
    print(f"  band excess         {s['max_band_excess_deg']:.3g} deg (against the GDDF band)",
          file=file)
    print(f"  margin excess       {s['max_margin_excess_deg']:.3g} deg (against the method's "
          f"own moving limits L)", file=file)
    print(f"  tracking error      max {s['max_tracking_error_m'] * 1e3:.3g} mm, "
          f"RMS {s['rms_tracking_error_m'] * 1e3:.3g} mm", file=file)
    print(f"  relaxed steps       {s['relaxed_steps']}", file=file)
    print(f"  budget hits         {s['budget_hits']}", file=file)
    print(f"  median step         {s['median_step_us']:.1f} us", file=file)


def run_embedded(config: PlannerConfig, duration: float | None = None,
                 amplitude: float | None = None) -> tuple[DualArm, Trajectory]:
    """Plan the paper's ball-catch task on the embedded humanoid (``robots/ball_catch.toml``).

    ``config`` replaces the task file's planner parameters; ``duration`` [s] and
    ``amplitude`` [m] override the file's when given.
    """
    task = load_task(DEFAULT_TASK)
    _override_trajectory(task, duration, amplitude)
    return task.plan(config)


def _override_trajectory(task: Task, duration: float | None, amplitude: float | None) -> None:
    tr = task.trajectory
    if duration is not None:
        if not math.isfinite(duration) or duration <= 0:
            raise ParameterError(f"duration = {duration} must be a finite time > 0 s")
        tr.duration = float(duration)
    if amplitude is not None:
        if not math.isfinite(amplitude) or amplitude < 0:
            raise TaskError(f"amplitude = {amplitude} m must be a finite number >= 0")
        if tr.kind != "ball_catch":
            raise TaskError(f"--amplitude applies to a ball_catch trajectory, but the task's is "
                            f"{tr.kind!r}; edit its waypoints instead")
        tr.amplitude = float(amplitude)


def task_from_args(args: argparse.Namespace) -> Task:
    """The task of ``mgddf run``: the TASK file (default ``robots/ball_catch.toml`` unless
    ``--urdf`` or ``--robot`` is given), overridden by the command-line flags."""
    urdf, robot = getattr(args, "urdf", None), getattr(args, "robot", None)
    if urdf and robot:
        raise TaskError("give --urdf PATH or --robot NAME, not both")
    task_path = getattr(args, "task", None)
    if task_path is not None:
        task = load_task(task_path)
    elif urdf or robot:
        task = Task(robot=RobotSpec(), trajectory=TrajectorySpec(), source="command line")
    else:
        task = load_task(DEFAULT_TASK)
    spec = task.robot
    if urdf:
        spec.urdf, spec.name = Path(urdf), None
    if robot:
        spec.urdf, spec.name = None, robot
    if getattr(args, "left_frame", None):
        spec.left_frame = args.left_frame
    if getattr(args, "right_frame", None):
        spec.right_frame = args.right_frame
    for d in getattr(args, "package_dir", None) or ():
        spec.package_dirs.append(Path(d))
    for name, value in (getattr(args, "posture", None) or {}).items():
        spec.posture_deg.pop(name, None)
        spec.posture[name] = value
    if getattr(args, "start", None) is not None:
        from .start import check_start_mode

        spec.start = check_start_mode(args.start, "--start")
    if getattr(args, "gesture", None):
        task.gesture = load_gesture(args.gesture)
    _override_trajectory(task, getattr(args, "duration", None), getattr(args, "amplitude", None))
    return task


def _cmd_run(args: argparse.Namespace) -> int:
    task = task_from_args(args)
    config = config_from_args(args, task.planner_config())
    robot, traj = task.plan(config)
    if args.out:
        traj.save(args.out)
    if args.html:
        from .viz import write_html  # meshcat is imported only when a page is written

        write_html(robot, traj, args.html)
    s = summary(traj)
    if args.json:
        print(json.dumps(s, default=_json_default))
    else:
        print_summary(s)
        if args.out:
            print(f"  trajectory          {args.out}")
        if args.html:
            print(f"  animation           {args.html}")
    return 0


def _posture_arg(text: str) -> dict[str, float]:
    """argparse type of --posture: ``joint=value,joint=value`` [rad or m]."""
    out = {}
    for item in filter(None, (t.strip() for t in text.split(","))):
        name, eq, value = item.partition("=")
        if not eq or not name.strip():
            raise argparse.ArgumentTypeError(
                f"posture item {item!r} is not joint=value (rad or m), e.g. L_elbow=0.5")
        out[name.strip()] = _number(value.strip())
    return out


class _MergePosture(argparse.Action):
    def __call__(self, parser, namespace, values, option_string=None):
        merged = dict(getattr(namespace, self.dest, None) or {})
        merged.update(values)
        setattr(namespace, self.dest, merged)


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(type(o).__name__)


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line on stderr and exit code 2."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="mgddf", description="Joint-limit-safe dual-arm motion planning (MGDDF).")
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser(
        "run", help="plan a task (default: the ball catch on the embedded humanoid)",
        description="Plan a task file (default robots/ball_catch.toml), or the ball-catch "
                    "motion on --urdf PATH / --robot NAME. Flags override the task file.")
    run.add_argument("task", nargs="?", default=None, metavar="TASK.toml",
                     help="task file (robot, posture, gesture, trajectory, planner)")
    g = run.add_argument_group("robot")
    g.add_argument("--urdf", default=None, help="URDF file of the robot")
    g.add_argument("--robot", default=None, help="example-robot-data robot: talos, baxter, "
                   "romeo (frames and locked joints preset) or a URDF stem (give the frames)")
    g.add_argument("--left-frame", default=None, help="left hand frame")
    g.add_argument("--right-frame", default=None, help="right hand frame")
    g.add_argument("--posture", type=_posture_arg, action=_MergePosture, default=None,
                   metavar="JOINT=VALUE,...", help="locked-joint values and arm start posture "
                   "[rad or m]; repeatable. Arm joints not given start as --start says")
    g.add_argument("--start", default=None, metavar="auto|neutral",
                   help="arm start posture: auto (searched: hands in front of the chest, away "
                   "from singularity and limits) or neutral (neutral clipped into the middle "
                   "80%% of each range). Default: auto unless arm start values are given")
    g.add_argument("--gesture", default=None, metavar="FILE.toml", help="goal bands per joint "
                   "in degrees ({lower, upper} or {goal}); joints left out keep their limits")
    g.add_argument("--package-dir", action="append", default=None, metavar="DIR",
                   help="folder for package:// mesh paths; repeatable")
    add_planner_args(run)
    run.add_argument("--duration", type=_number, default=None, help="task time T_d [s] "
                     f"(default {humanoid.BALL_CATCH_DURATION:g})")
    run.add_argument("--amplitude", type=_number, default=None, help="length of each leg of "
                     f"the ball path [m] (default {humanoid.BALL_CATCH_AMPLITUDE:g})")
    run.add_argument("--out", default=None, help="write the trajectory to this .npz file")
    run.add_argument("--html", default=None, metavar="OUT.html",
                     help="write an animation of the run (mgddf_pin.viz)")
    run.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    run.set_defaults(func=_cmd_run)
    for name in SUBCOMMAND_MODULES:
        importlib.import_module(f"{__package__}.{name}").register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except MGDDFError as exc:
        print(f"mgddf: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
