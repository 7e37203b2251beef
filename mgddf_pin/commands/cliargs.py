"""Helpers shared by the sub-commands: argument types, the planner and robot options, the
task a command line describes, the run summary's printout, the one-line error parser.

Every command module imports these from here (commands -> this module -> the core); nothing
below the commands imports a command.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..exceptions import TaskError
from ..io import humanoid
from ..io.taskfile import (
    DEFAULT_TASK,
    RobotSpec,
    Task,
    TrajectorySpec,
    load_gesture,
    load_task,
    override_trajectory,
    parse_torso,
)
from ..maths.bounds import BoundParams
from ..step.config import PlannerConfig


def number(text: str) -> float:
    """argparse type: a float; NaN and inf are rejected later with a named error."""
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None


def whole(text: str) -> int:
    """argparse type: an integer (ranges are checked later with a named error)."""
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None


def positive(text: str) -> float:
    """argparse type: a finite number > 0 (one-line usage error otherwise)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(v) or v <= 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be a finite number > 0")
    return v


def on_off(text: str) -> bool:
    """``on`` / ``off`` (also true/false, yes/no, 1/0) as a bool, for argparse."""
    t = text.strip().lower()
    if t in ("on", "true", "yes", "1"):
        return True
    if t in ("off", "false", "no", "0"):
        return False
    raise argparse.ArgumentTypeError(f"{text!r} is neither on nor off")


def add_planner_args(p: argparse.ArgumentParser) -> None:
    """Planner options shared by every command that plans."""
    d, b = PlannerConfig(), BoundParams()
    g = p.add_argument_group("planner")
    g.add_argument("--method", default=None, help=f"gesture-bound method (default {b.method})")
    g.add_argument("--scheme", default=None, help=f"mvn | rmp | mke (default {d.scheme})")
    g.add_argument("--rho", type=number, default=None, help=f"sigmoid time constant [s] "
                   f"(default {b.rho})")
    g.add_argument("--N", type=number, default=None, help=f"tau = T_d / N (default {b.N:g})")
    g.add_argument("--kappa", type=number, default=None, help=f"margin coefficient in (0, 1) "
                   f"(default {b.kappa})")
    g.add_argument("--nu", type=number, default=None, help=f"bound gain [1/s] (default {b.nu})")
    g.add_argument("--dt", type=number, default=None, help=f"control period [s] "
                   f"(default {d.dt})")
    g.add_argument("--gain", type=number, default=None, help=f"position feedback gain K [1/s] "
                   f"(default {d.gain})")
    g.add_argument("--solver", default=None, help=f"QP solver: proxsuite | daqp | lvi | rnn "
                   f"(default {d.solver})")
    g.add_argument("--accel-max", dest="accel_max", type=number, default=None,
                   metavar="A", help="acceleration limit of every arm joint [rad/s^2] "
                   "(default: none; per joint: [limits.acceleration] in a task file)")
    g.add_argument("--orientation", default=None, metavar="off|soft|hard",
                   help=f"the hands' orientation task: off, soft (a cost) or hard (an "
                   f"equality, relaxed before the positions) (default {d.orientation})")
    g.add_argument("--orientation-weight", dest="orientation_weight", type=number,
                   default=None, metavar="W", help=f"cost weight of a soft orientation task "
                   f"(default {d.orientation_weight:g})")
    g.add_argument("--relative", default=None, metavar="off|soft|hard",
                   help=f"hold the left hand's pose in the right hand's frame: off, soft or "
                   f"hard (default {d.relative})")
    g.add_argument("--relative-weight", dest="relative_weight", type=number, default=None,
                   metavar="W", help=f"cost weight of a soft relative task "
                   f"(default {d.relative_weight:g})")
    g.add_argument("--collision", action="store_true", default=None,
                   help="self-collision avoidance between the arms and the body (velocity "
                   "dampers on the URDF's collision geometry)")
    g.add_argument("--security-distance", dest="security_distance", type=number, default=None,
                   metavar="D", help=f"collision: security distance d_s [m] "
                   f"(default {d.security_distance:g})")
    g.add_argument("--influence-distance", dest="influence_distance", type=number,
                   default=None, metavar="D", help=f"collision: influence distance d_i [m] "
                   f"(default {d.influence_distance:g})")
    g.add_argument("--collision-gain", dest="collision_gain", type=number, default=None,
                   metavar="XI", help=f"collision: damper gain xi [m/s] "
                   f"(default {d.collision_gain:g})")
    g.add_argument("--torso-weight", dest="torso_weight", type=number, default=None,
                   metavar="W", help=f"cost w/2 |qd_torso|^2 on the torso joints' velocities "
                   f"(with --torso), so the arms do more of the work (default "
                   f"{d.torso_weight:g})")
    g.add_argument("--obstacles", dest="obstacle_avoidance", default=None,
                   type=on_off, metavar="on|off",
                   help="the damper rows against the task's obstacles ([[obstacle]], [scene]); "
                   "off keeps the scene for the figures and adds no row (default on)")
    g.add_argument("--interpreted", dest="compiled", action="store_false", default=None,
                   help="always run the interpreted step, never the fused compiled one (the "
                   "same commands; for comparison)")


def config_from_args(args: argparse.Namespace, base: PlannerConfig | None = None
                     ) -> PlannerConfig:
    """A :class:`.PlannerConfig` from ``base`` overridden by the options that were given."""
    base = base or PlannerConfig()
    b = base.bounds

    def pick(name, default):
        v = getattr(args, name, None)
        return default if v is None else v

    bounds = BoundParams(pick("method", b.method), pick("rho", b.rho), pick("N", b.N),
                         pick("kappa", b.kappa), pick("nu", b.nu))
    return replace(base, bounds=bounds, scheme=pick("scheme", base.scheme),
                   dt=pick("dt", base.dt), gain=pick("gain", base.gain),
                   solver=pick("solver", base.solver),
                   accel_max=pick("accel_max", base.accel_max),
                   orientation=pick("orientation", base.orientation),
                   orientation_weight=pick("orientation_weight", base.orientation_weight),
                   relative=pick("relative", base.relative),
                   relative_weight=pick("relative_weight", base.relative_weight),
                   collision=pick("collision", base.collision),
                   security_distance=pick("security_distance", base.security_distance),
                   influence_distance=pick("influence_distance", base.influence_distance),
                   collision_gain=pick("collision_gain", base.collision_gain),
                   torso_weight=pick("torso_weight", base.torso_weight),
                   obstacle_avoidance=pick("obstacle_avoidance", base.obstacle_avoidance),
                   compiled=pick("compiled", base.compiled))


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
    if s.get("max_orientation_error_deg") is not None:
        print(f"  orientation error   max {s['max_orientation_error_deg']:.3g} deg (each hand "
              f"against its target)", file=file)
        print(f"  relative pose       max {s['max_relative_error_m'] * 1e3:.3g} mm, "
              f"{s['max_relative_error_deg']:.3g} deg from the start", file=file)
    by_task = [f"{k} {s.get(f'relaxed_{k}_steps')}" for k in ("position", "relative",
               "orientation") if s.get(f"relaxed_{k}_steps")]
    print(f"  relaxed steps       {s['relaxed_steps']}"
          + (f" ({', '.join(by_task)})" if by_task else ""), file=file)
    print(f"  budget hits         {s['budget_hits']}", file=file)
    print(f"  limit conflicts     {s.get('limit_conflicts', 0)}", file=file)
    if s.get("min_collision_distance_m") is not None:
        print(f"  collision distance  min {s['min_collision_distance_m'] * 1e3:.3g} mm over "
              f"{s['collision_pairs']} pairs (negative: penetration); dampers active in "
              f"{s['collision_active_steps']} steps", file=file)
        if s.get("min_collision_margin_m") is not None:
            print(f"  collision margin    {s['min_collision_margin_m'] * 1e3:.3g} mm (min distance "
                  f"- d_s)", file=file)
    if s.get("obstacle_pairs"):
        d = s.get("min_obstacle_distance_m")
        print(f"  obstacle distance   min {'-' if d is None else f'{d * 1e3:.3g} mm'} over "
              f"{s['obstacle_pairs']} pairs ({s.get('min_obstacle_pair') or '-'}); rows active "
              f"in {s['obstacle_active_steps']} steps, {s.get('obstacle_conflicts', 0)} "
              f"conflicts", file=file)
    print(f"  median step         {s['median_step_us']:.1f} us (p99 "
          f"{s.get('p99_step_us', 0.0):.1f}, max {s.get('max_step_us', 0.0):.1f})", file=file)


def task_from_args(args: argparse.Namespace) -> Task:
    """The task of ``mgddf run``: the TASK file (default ``robots/ball_catch.toml`` unless
    ``--urdf`` or ``--robot`` is given), overridden by the command-line flags."""
    urdf, robot = getattr(args, "urdf", None), getattr(args, "robot", None)
    for flag, value in (("--urdf", urdf), ("--robot", robot)):
        if value is not None and not value.strip():
            what = "URDF path" if flag == "--urdf" else "robot name (talos, baxter, romeo, ...)"
            raise TaskError(f"{flag} is empty; give a {what}")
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
    if getattr(args, "torso", None) is not None:
        spec.torso = parse_torso(args.torso, "--torso")
    if getattr(args, "start", None) is not None:
        from ..model.start_posture import check_start_mode

        spec.start = check_start_mode(args.start, "--start")
    if getattr(args, "gesture", None):
        task.gesture = load_gesture(args.gesture)
    override_trajectory(task, getattr(args, "duration", None), getattr(args, "amplitude", None))
    return task


def posture_arg(text: str) -> dict[str, float]:
    """argparse type of --posture: ``joint=value,joint=value`` [rad or m]."""
    out = {}
    for item in filter(None, (t.strip() for t in text.split(","))):
        name, eq, value = item.partition("=")
        if not eq or not name.strip():
            raise argparse.ArgumentTypeError(
                f"posture item {item!r} is not joint=value (rad or m), e.g. L_elbow=0.5")
        out[name.strip()] = number(value.strip())
    return out


class MergePosture(argparse.Action):
    def __call__(self, parser, namespace, values, option_string=None):
        merged = dict(getattr(namespace, self.dest, None) or {})
        merged.update(values)
        setattr(namespace, self.dest, merged)


def json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(type(o).__name__)


def finite_json(o):
    """``o`` with every non-finite float (NaN, +-inf) replaced by None, recursively."""
    if isinstance(o, dict):
        return {k: finite_json(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [finite_json(v) for v in o]
    if isinstance(o, (np.generic, np.ndarray, Path)):
        return finite_json(json_default(o))
    if isinstance(o, float) and not math.isfinite(o):
        return None
    return o


def dumps_json(o) -> str:
    """The one JSON writer of the commands: strict JSON (``allow_nan=False``), every
    non-finite figure written as ``null``."""
    return json.dumps(finite_json(o), allow_nan=False, default=json_default)


def check_run_outputs(args: argparse.Namespace) -> None:
    """Every output of ``run`` / ``sim`` (``--out``, ``--html``, ``--export``) checked
    writable before the run (:func:`~mgddf_pin.checks.outputs.check_output`)."""
    from ..checks.outputs import check_npz_output, check_output

    if getattr(args, "out", None) is not None:
        check_npz_output(args.out, "--out")
    if getattr(args, "html", None) is not None:
        check_output(args.html, "--html")
    if getattr(args, "export", None) is not None:
        from ..io.export import resolve_format

        fmt = resolve_format(args.export)
        check_output(args.export, "--export", folder=fmt == "bag")


def one_line(exc: BaseException) -> str:
    """An error's message as one line (line breaks of a wrapped message become spaces)."""
    return " ".join(str(exc).split()) or type(exc).__name__


def limit_exit(traj, velocity=None, prog: str = "mgddf", **tolerances: float) -> int:
    """Exit code of a finished run: 1 with one line on stderr (``mgddf: limit crossed: ...``)
    when it crossed a hard limit (:func:`~mgddf_pin.io.record.limit_crossing`), else 0."""
    from ..io.record import limit_crossing

    line = limit_crossing(traj, velocity=velocity, **tolerances)
    if line is None:
        return 0
    print(f"{prog}: limit crossed: {line}", file=sys.stderr)
    return 1


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line on stderr and exit code 2; a
    mistyped flag gets the close flags of its command (``--kapa`` -> ``--kappa``)."""

    def error(self, message: str):  # type: ignore[override]
        message = " ".join(message.split())
        self.exit(2, f"{self.prog}: error: {message}{self._suggestion(message)} "
                     f"(see {self.prog} --help)\n")

    def parse_args(self, args=None, namespace=None):  # type: ignore[override]
        """As argparse's, but an unknown flag is reported by the sub-command that was given
        (``mgddf run: error: ...``), with that command's close flags."""
        ns, extras = self.parse_known_args(args, namespace)
        if extras:
            parser: argparse.ArgumentParser = self
            for a in self._actions:
                if isinstance(a, argparse._SubParsersAction):
                    parser = a.choices.get(getattr(ns, a.dest, None), self)
            parser.error(f"unrecognized arguments: {' '.join(extras)}")
        return ns

    def _options(self) -> list[str]:
        return list(dict.fromkeys(o for a in self._actions for o in a.option_strings
                                  if o.startswith("--")))

    def _suggestion(self, message: str) -> str:
        if not message.startswith("unrecognized arguments:"):
            return ""
        from ..checks.names import close_matches

        hints = []
        for token in message.split(":", 1)[1].split():
            flag = token.split("=", 1)[0]
            if flag.startswith("--") and len(flag) > 2:
                close = close_matches(flag, self._options(), n=1, cutoff=0.75)
                if close:
                    hints.append((flag, close[0]))
        if len(hints) == 1:
            return f"; did you mean {hints[0][1]}?"
        return ("; did you mean " + ", ".join(f"{c} (for {f})" for f, c in hints) + "?"
                if hints else "")


def add_task_args(p: argparse.ArgumentParser) -> None:
    """The task a command runs: ``TASK.toml``, the robot, its posture and gesture, the planner
    options, ``--duration`` and ``--amplitude`` (``mgddf run``, ``mgddf sim``)."""
    p.add_argument("task", nargs="?", default=None, metavar="TASK.toml",
                     help="task file (robot, posture, gesture, trajectory, planner)")
    g = p.add_argument_group("robot")
    g.add_argument("--urdf", default=None, help="URDF file of the robot")
    g.add_argument("--robot", default=None, help="example-robot-data robot: talos, baxter, "
                   "romeo (frames and locked joints preset) or a URDF stem (give the frames)")
    g.add_argument("--left-frame", default=None, help="left hand frame")
    g.add_argument("--right-frame", default=None, help="right hand frame")
    g.add_argument("--posture", type=posture_arg, action=MergePosture, default=None,
                   metavar="JOINT=VALUE,...", help="locked-joint values and arm start posture "
                   "[rad or m]; repeatable. Arm joints not given start as --start says")
    g.add_argument("--start", default=None, metavar="auto|neutral",
                   help="arm start posture: auto (searched: hands in front of the chest, away "
                   "from singularity and limits) or neutral (neutral clipped into the middle "
                   "80%% of each range). Default: auto unless arm start values are given")
    g.add_argument("--torso", default=None, metavar="auto|off|J1,J2,...",
                   help="shared torso / waist joints the step controls too: off (locked; the "
                   "default), auto (every actuated joint on both hands' paths to the root) or "
                   "their names")
    g.add_argument("--gesture", default=None, metavar="FILE.toml", help="goal bands per joint "
                   "in degrees ({lower, upper} or {goal}); joints left out keep their limits")
    g.add_argument("--package-dir", action="append", default=None, metavar="DIR",
                   help="folder for package:// mesh paths; repeatable")
    add_planner_args(p)
    p.add_argument("--duration", type=number, default=None, help="task time T_d [s] "
                     f"(default {humanoid.BALL_CATCH_DURATION:g})")
    p.add_argument("--amplitude", type=number, default=None, help="length of each leg of "
                     f"the ball path [m] (default {humanoid.BALL_CATCH_AMPLITUDE:g})")
