"""``mgddf sim``: a task in closed loop with a MuJoCo simulation of the robot, faults injected.

The command line of :mod:`mgddf_pin.loops.sim` (the loop, the model, the faults and their
figures live there): its options, the summary it prints, exit code 1 when the simulated state
crossed a hard limit (:func:`~mgddf_pin.commands.cliargs.limit_exit`, with the simulation's
tolerances ``mgddf_pin.loops.sim.POSITION_TOL``, ``mgddf_pin.loops.sim.VELOCITY_TOL``).
"""

from __future__ import annotations

import argparse
import sys

from ..exceptions import MGDDFError, ParameterError
from ..loops.sim_settings import (  # light: the flags are checked before the step is loaded
    POSITION_TOL,
    VELOCITY_TOL,
    Faults,
    Push,
    SimConfig,
    require_mujoco,
)


def _push_arg(text: str) -> Push:
    try:
        return Push.parse(text)
    except ParameterError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``mgddf sim``: those of ``mgddf run`` plus the simulation's."""
    from .cliargs import add_task_args, number, whole

    add_task_args(p)
    s, d = p.add_argument_group("simulated robot"), SimConfig()
    s.add_argument("--timestep", type=number, default=d.timestep,
                   help=f"physics step [s] (default {d.timestep:g}); dt must be a multiple")
    s.add_argument("--bandwidth", type=number, default=d.bandwidth,
                   help=f"joint servo natural frequency [Hz] (default {d.bandwidth:g})")
    s.add_argument("--damping-ratio", type=number, default=d.damping_ratio,
                   help=f"joint servo damping ratio (default {d.damping_ratio:g})")
    s.add_argument("--armature", type=number, default=d.armature, help="rotor inertia per N m "
                   f"of effort limit [kg m^2/(N m)] (default {d.armature:g})")
    s.add_argument("--joint-damping", type=number, default=d.damping, help="viscous damping "
                   f"per N m of effort limit [N m s/rad/(N m)] (default {d.damping:g})")
    s.add_argument("--gravcomp", action=argparse.BooleanOptionalAction, default=d.gravcomp,
                   help="actuators compensate gravity within their force limits (default on)")
    s.add_argument("--joint-stops", action="store_true", help="MuJoCo enforces the URDF "
                   "position limits as hard stops (default off: only the controller does)")
    s.add_argument("--contacts", action="store_true", help="simulate contacts between the "
                   "primitive collision shapes (default off)")
    f = p.add_argument_group("faults")
    f.add_argument("--noise", type=number, default=0.0,
                   help="std of Gaussian noise on the measured positions [rad]")
    f.add_argument("--delay", type=whole, default=0,
                   help="control periods between measurement and actuation")
    f.add_argument("--drop", type=number, default=0.0,
                   help="probability that a command is lost (the actuators keep the last one)")
    f.add_argument("--push", type=_push_arg, action="append", default=None,
                   metavar="T:JOINT:TORQUE[:DUR]", help="torque pulse [s, joint, N m, s "
                   "(default 0.05)] on an arm joint; repeatable")
    f.add_argument("--force-scale", type=number, default=1.0,
                   help="factor on the actuator force limits (< 1: weaker actuators)")
    f.add_argument("--seed", type=whole, default=0, help="random seed of noise and drops")
    p.add_argument("--kinematic", action="store_true", help="also plan the task kinematically "
                   "(mgddf run) and report each figure's difference")
    p.add_argument("--out", default=None, help="write the simulated trajectory (.npz)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    from .serve import add_sim_arguments

    add_sim_arguments(p)  # --ros and its DDS options


def settings_from_args(args: argparse.Namespace) -> tuple[SimConfig, Faults]:
    """The :class:`.SimConfig` and :class:`.Faults` of the parsed options."""
    sim = SimConfig(timestep=args.timestep, bandwidth=args.bandwidth,
                    damping_ratio=args.damping_ratio, armature=args.armature,
                    damping=args.joint_damping, gravcomp=args.gravcomp,
                    joint_stops=args.joint_stops, contacts=args.contacts)
    faults = Faults(noise=args.noise, delay=args.delay, drop=args.drop,
                    pushes=tuple(args.push or ()), force_scale=args.force_scale, seed=args.seed)
    faults.validate()
    return sim, faults


COMPARED = ("max_limit_excess_deg", "max_band_excess_deg", "max_margin_excess_deg",
            "max_tracking_error_m", "rms_tracking_error_m", "relaxed_steps")


def _cmd_sim(args: argparse.Namespace) -> int:
    from ..io.record import summary
    from .cliargs import (
        check_run_outputs,
        config_from_args,
        dumps_json,
        limit_exit,
        print_summary,
        task_from_args,
    )

    sim, faults = settings_from_args(args)
    check_run_outputs(args)
    task = task_from_args(args)
    config = config_from_args(args, task.planner_config())
    sim.validate(config.dt)
    require_mujoco()
    from ..loops.planner import plan_task  # the compiled step, once the flags are good
    from ..loops.sim import simulate

    if args.ros:  # the controller in its own process, over DDS (mgddf serve)
        from .serve import simulate_over_dds

        run = simulate_over_dds(task, config, sim, faults, args)
    else:
        run = simulate(task, config, sim, faults)
    out = run.traj.save(args.out) if args.out is not None else None
    s = summary(run.traj)
    s.update(run.metrics())
    s["sim"] = {k: v for k, v in run.traj.meta["sim"].items() if k not in ("kp", "kv")}
    if args.kinematic:
        _, ktraj = plan_task(task, config, check_reach=False)
        km = ktraj.metrics().to_dict()
        s["kinematic"] = {k: km[k] for k in COMPARED}
        s["sim_minus_kinematic"] = {k: s[k] - km[k] for k in COMPARED}
    code = limit_exit(run.traj, velocity=run.velocity_crossing(), position_tol=POSITION_TOL,
                      velocity_tol=VELOCITY_TOL)
    if args.json:
        print(dumps_json(s))
        return code
    print_summary(s)
    pushes = ", ".join(f"{p.torque:g} N m on {p.joint} at {p.t:g} s" for p in faults.pushes)
    print(f"  MuJoCo {s['sim']['mujoco']}: {sim.timestep * 1e3:g} ms x {s['sim']['substeps']} "
          f"physics steps per period, servo {sim.bandwidth:g} Hz, gravity compensation "
          f"{'on' if sim.gravcomp else 'off'}, force scale {faults.force_scale:g}")
    print(f"  faults              noise {faults.noise:g} rad, delay {faults.delay}, drop "
          f"{faults.drop:g} ({run.dropped} lost){', push ' + pushes if pushes else ''}")
    print(f"  executed vel. excess {s['max_velocity_excess_rad_s']:.3g} rad/s")
    print(f"  command-motion lag  {s['lag_ms']:.3g} ms")
    print(f"  actuator force      max {s['max_force_ratio']:.3g} of the limit, "
          f"{s['saturated_steps']} saturated physics steps")
    if args.kinematic:
        k, dlt = s["kinematic"], s["sim_minus_kinematic"]
        print(f"  vs kinematic run    URDF {dlt['max_limit_excess_deg']:+.3g} deg, band "
              f"{dlt['max_band_excess_deg']:+.3g} deg, margin {dlt['max_margin_excess_deg']:+.3g}"
              f" deg, tracking {dlt['max_tracking_error_m'] * 1e3:+.3g} mm (kinematic "
              f"{k['max_tracking_error_m'] * 1e3:.3g} mm)")
    print(f"  executed accel.     max {s['max_accel']:.3g} rad/s^2 (commands "
          f"{s['max_command_accel'] or 0:.3g}), excess {s['max_accel_excess']:.3g}")
    print(f"  simulated in        {run.wall_s:.2f} s")
    if out is not None:
        print(f"  trajectory          {out}")
    return code


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``sim`` subcommand."""
    p = subparsers.add_parser(
        "sim", help="run a task in closed loop with a MuJoCo simulation, faults injected",
        description="Run a task (default robots/ball_catch.toml) with the controller in closed "
                    "loop against a MuJoCo simulation of the robot (needs the [sim] extra: "
                    "pip install 'mgddf_pin[sim]'). Flags as mgddf run, plus the simulated "
                    "robot's and the faults'.")
    add_arguments(p)
    p.set_defaults(func=_cmd_sim)


def main(argv: list[str] | None = None) -> int:
    """``python -m mgddf_pin.commands.sim`` entry point (same options as ``mgddf sim``)."""
    from .cliargs import OneLineParser

    parser = OneLineParser(prog="mgddf sim", description=__doc__.splitlines()[0])
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return _cmd_sim(args)
    except MGDDFError as exc:
        print(f"mgddf sim: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
