"""Command line: ``mgddf serve [TASK]`` and the ``--ros`` options of ``mgddf sim``.

``mgddf serve`` runs the controller of a task (default ``robots/ball_catch.toml``: the robot,
its goal band, the planner parameters and the task time T_d; the start posture is the robot's
first joint state) as a ROS 2 node (:mod:`~mgddf_pin.loops.ros2.node`) until SIGINT or SIGTERM,
prints its topics at the start and its counters at the end. This module imports
``cyclonedds`` only when a command runs, so ``mgddf --help`` works without the extra.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from typing import TYPE_CHECKING

from .cliargs import add_task_args, number, task_from_args

if TYPE_CHECKING:  # the simulation's types, without importing MuJoCo's module here
    from ..io.taskfile import Task
    from ..loops.sim import SimRun
    from ..loops.sim_settings import Faults, SimConfig
    from ..step.config import PlannerConfig

DEFAULTS = {"joint_states": "/joint_states", "commands": "/velocity_controller/commands",
            "namespace": "/mgddf"}
TIMEOUT = 0.05  # [s] default --timeout


def joint_list(text: str) -> list[str]:
    """argparse type of --command-joints: comma-separated joint names."""
    names = [t.strip() for t in text.split(",") if t.strip()]
    if not names:
        raise argparse.ArgumentTypeError(f"{text!r} names no joint; give JOINT,JOINT,...")
    return names


def whole_id(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None


def add_dds_arguments(g: argparse._ArgumentGroup) -> None:
    """The options both sides share: domain, the two topics of the loop, the command order."""
    g.add_argument("--domain-id", type=whole_id, default=None, metavar="D",
                   help="DDS domain id, 0-232 (default: $ROS_DOMAIN_ID, else 0); the network "
                        "is Cyclone's configuration, $CYCLONEDDS_URI")
    g.add_argument("--joint-states", default=DEFAULTS["joint_states"], metavar="TOPIC",
                   help="sensor_msgs/JointState topic (default %(default)s)")
    g.add_argument("--commands", default=DEFAULTS["commands"], metavar="TOPIC",
                   help="std_msgs/Float64MultiArray velocity command topic (default "
                        "%(default)s, a JointGroupVelocityController's)")
    g.add_argument("--command-joints", type=joint_list, default=None, metavar="J1,J2,...",
                   help="the command's joint order (the velocity controller's `joints`; "
                        "default: the controller's, printed at the start)")


def add_sim_arguments(p: argparse.ArgumentParser) -> None:
    """``mgddf sim --ros`` and its options."""
    g = p.add_argument_group("ROS 2 (--ros: the controller is `mgddf serve`, over DDS)")
    g.add_argument("--ros", action="store_true",
                   help="publish the simulated joint states and apply the commands of `mgddf "
                        "serve` (in lock-step: each period waits for its command) instead of "
                        "running the controller here; needs the [ros2] extra")
    add_dds_arguments(g)
    g.add_argument("--ros-wait", type=number, default=30.0, metavar="S",
                   help="how long to wait for `mgddf serve` to appear and for each command "
                        "before giving up [s] (default %(default)g)")


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``serve`` subcommand."""
    p = subparsers.add_parser(
        "serve", help="run the controller as a ROS 2 node (DDS, no ROS install needed)",
        description="Run a task's controller (default robots/ball_catch.toml) as a ROS 2 "
                    "node: a Controller.step per sensor_msgs/JointState, the command out as "
                    "std_msgs/Float64MultiArray for a JointGroupVelocityController, the hands' "
                    "targets from geometry_msgs/PoseStamped topics (or --play), the safe stop "
                    "on a stale, out-of-order, incomplete or NaN joint state. Needs the "
                    "[ros2] extra. Stops on SIGINT or SIGTERM, braking the robot to rest.")
    add_task_args(p)
    g = p.add_argument_group("ROS 2")
    add_dds_arguments(g)
    g.add_argument("--namespace", default=DEFAULTS["namespace"], metavar="NS",
                   help="prefix of the target and status topics (default %(default)s: "
                        "%(default)s/left_target, .../status)")
    g.add_argument("--timeout", type=number, default=TIMEOUT, metavar="S",
                   help="brake when no joint state came for S seconds (default %(default)g)")
    g.add_argument("--play", action="store_true",
                   help="play the task's trajectory as the targets, from the first joint "
                        "state (the target topics are not read)")
    g.add_argument("--json", action="store_true",
                   help="print the final counters as one JSON object on stdout")
    p.set_defaults(func=_cmd_serve)


def _cmd_serve(args: argparse.Namespace) -> int:
    from ..io.ros2 import Ros2Error, require_cyclonedds
    from ..step.controller import Controller
    from .cliargs import config_from_args

    require_cyclonedds()
    from ..io.ros2 import dds
    from ..loops.ros2.live import LiveController
    from ..loops.ros2.node import Node

    topics = dds.Topics(args.joint_states, args.commands, args.namespace)
    domain = dds.domain_id(args.domain_id)
    if not 0 < args.timeout < float("inf"):
        raise Ros2Error(f"--timeout = {args.timeout!r} s must be a finite number > 0")
    task = task_from_args(args)
    config = config_from_args(args, task.planner_config())
    robot = task.build_robot()
    gl, gu = task.goal_band(robot)
    duration = task.duration(task.hand_path(robot, robot.start_posture()))
    ctrl = Controller(robot, gl, gu, config, duration=duration)
    play = None
    if args.play:
        def play(q0):
            return task.hand_path(robot, q0), task.orientation_path(robot, q0)
    live = LiveController(ctrl, args.timeout, args.command_joints, play)
    node = Node(live, topics, domain)
    node.on_note = lambda message: print(f"mgddf serve: {message}", file=sys.stderr,
                                         flush=True)
    out = sys.stderr if args.json else sys.stdout
    _banner(node, task, config, args, out)
    stopping: list[int] = []

    def stop(signum, frame):
        stopping.append(signum)

    old = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        node.spin(lambda: bool(stopping))
        node.shutdown()
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
    summary = node.summary()
    if args.json:
        print(json.dumps(summary))
    else:
        _print_summary(summary)
    return 0


def _banner(node, task, config, args, out) -> None:
    live, topics = node.live, node.topics
    b = config.bounds
    w = max(len(topics.commands), len(topics.target_velocity(1)), len(topics.joint_states))

    def row(direction: str, topic: str, kind: str, note: str = "") -> None:
        print(f"  {direction:3s} {topic:{w}s}  {kind}{note}", file=out)

    print(f"mgddf serve: {live.robot.model.name}, {live.n} joints, {b.method} / {config.scheme} "
          f"/ {config.solver}, dt {config.dt * 1e3:g} ms, T_d {live.ctrl.duration:g} s, "
          f"DDS domain {node.domain}", file=out)
    row("in", topics.joint_states, "sensor_msgs/msg/JointState", " (best effort)")
    if live.play is None:
        for hand in (0, 1):
            row("in", topics.target(hand), "geometry_msgs/msg/PoseStamped")
            row("in", topics.target_velocity(hand), "geometry_msgs/msg/TwistStamped")
    row("out", topics.commands, "std_msgs/msg/Float64MultiArray", " (reliable, keep last 10)")
    row("out", topics.status, "diagnostic_msgs/msg/DiagnosticArray", ", once a second")
    print(f"  command joint order: {', '.join(live.command_joints)}", file=out)
    if live.play is not None:
        print(f"  targets: {task.source}'s trajectory, played from the first joint state",
              file=out)
    else:
        print(f"  targets: in frame {live.root_frame!r}; without one the hands hold where "
              f"they are", file=out)
    print(f"  safe stop: no joint state for {live.timeout:g} s, or one out of order, missing "
          f"a joint or NaN; Ctrl-C brakes to rest and stops", file=out, flush=True)


def _print_summary(s: dict) -> None:
    print(f"mgddf serve: {s['states']} joint states ({s['states_per_s']:.0f}/s), {s['steps']} "
          f"steps, {s['brakes']} safe stops, {s['shutdown']} stop commands at the end")
    print(f"  causes              stale {s['stale']}, out of order {s['out_of_order']}, "
          f"incomplete {s['incomplete']}, NaN {s['nan']}, rejected {s['rejected']}")
    print(f"  controller          relaxed {s['relaxed_steps']}, limit conflicts "
          f"{s['limit_conflicts']}, budget hits {s['budget_hits']}")
    print(f"  targets             {s['targets']} ({s['targets_rejected']} rejected)")
    print(f"  step                median {s['step_us_median']:.1f} us, p99 "
          f"{s['step_us_p99']:.1f} us, max {s['step_us_max']:.1f} us; CPU "
          f"{s['cpu_us_per_state']:.0f} us per joint state (all threads)", flush=True)


def simulate_over_dds(task: Task, config: PlannerConfig, sim: SimConfig, faults: Faults,
                      args: argparse.Namespace) -> SimRun:
    """``mgddf sim --ros``: :func:`mgddf_pin.loops.sim.simulate` with the commands of ``mgddf
    serve``
    over DDS (:class:`~mgddf_pin.loops.ros2.sim_bridge.DdsCommands`; ``args``: its options)."""
    from ..io.ros2 import require_cyclonedds

    require_cyclonedds()
    from ..io.ros2 import dds
    from ..loops.ros2.sim_bridge import DdsCommands
    from ..loops.sim import simulate

    topics = dds.Topics(args.joint_states, args.commands)
    source = DdsCommands(topics, args.domain_id, args.ros_wait, args.command_joints)
    run = simulate(task, config, sim, faults, command=source)
    run.traj.meta["ros2"] = {"domain_id": source.domain, "joint_states": topics.joint_states,
                             "commands": topics.commands, "unmatched": source.unmatched,
                             "repeats": source.repeats,
                             "resent": source.resent}
    return run
