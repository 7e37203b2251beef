"""Command line: ``mgddf run | compare | replay | bench | export | sim | sweep | serve``.

Every :class:`~mgddf_pin.exceptions.MGDDFError` becomes one line on stderr and exit code 2.
Subcommands live in their own modules; each exposes ``register(subparsers)`` which adds its
parser and sets ``func`` (taking the parsed args, returning an exit code). The helpers they
share are in :mod:`mgddf_pin.commands.cliargs`.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import sys
from collections.abc import Sequence

from ..exceptions import MGDDFError
from .cliargs import (
    OneLineParser,
    add_task_args,
    check_run_outputs,
    config_from_args,
    dumps_json,
    limit_exit,
    one_line,
    print_summary,
    task_from_args,
)

__all__ = ["build_parser", "main"]

# modules that add subcommands beside `run`, each with register(subparsers); only the one on
# the command line is imported (build_parser(only=...)): some load the compiled step, and a
# command that refuses its flags or files does so without it (~0.5 s instead of ~2.5 s)
SUBCOMMAND_MODULES = ("compare", "replay", "bench", "export", "sim", "sweep", "serve")


def __getattr__(name: str) -> object:  # (the names this module once re-exported)
    if name == "run_embedded":
        from ..loops.planner import run_embedded

        return run_embedded
    if name == "summary":
        from ..io.record import summary

        return summary
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _cmd_run(args: argparse.Namespace) -> int:
    check_run_outputs(args)
    task = task_from_args(args)
    config = config_from_args(args, task.planner_config())
    setup = task.setup(config)  # the task's checks, before the compiled step is loaded
    setup.config.validate(setup.duration)  # the planner's own (again in plan_task: ~1 s sooner)
    from ..io.record import summary
    from ..loops.planner import plan_task

    robot, traj = plan_task(task, record_every=args.record_every, setup=setup)
    out = traj.save(args.out) if args.out is not None else None
    if args.export:
        from ..io.export import export_trajectory

        export_trajectory(traj, args.export, robot=robot, overwrite=True)  # as --out does
    if args.html:
        from .replay import write_html

        write_html(robot, traj, args.html)
    s = summary(traj)
    if args.json:
        print(dumps_json(s))
    else:
        print_summary(s)
        if out is not None:
            print(f"  trajectory          {out}")
        if args.export:
            print(f"  export              {args.export}")
        if args.html:
            print(f"  animation           {args.html}")
    return limit_exit(traj)


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The ``mgddf`` parser with every subcommand, or with ``only`` that one (a name of
    :func:`subcommand`: the other subcommands' modules are then not imported)."""
    parser = OneLineParser(
        prog="mgddf", description="Joint-limit-safe dual-arm motion planning (MGDDF).")
    sub = parser.add_subparsers(dest="command", required=True)
    if only not in (None, "run"):
        importlib.import_module(f"{__package__}.{only}").register(sub)
        return parser
    run = sub.add_parser(
        "run", help="plan a task (default: the ball catch on the embedded humanoid)",
        description="Plan a task file (default robots/ball_catch.toml), or the ball-catch "
                    "motion on --urdf PATH / --robot NAME. Flags override the task file.")
    add_task_args(run)
    run.add_argument("--record-every", type=int, default=1, metavar="K",
                     help="keep every K-th sample of the record (long runs; default 1)")
    run.add_argument("--export", default=None, metavar="PATH",
                     help="also write the run as PATH.csv, PATH.mcap or a ROS 2 bag folder "
                          "(mgddf export; .mcap and bags need the [ros] extra)")
    run.add_argument("--out", default=None, help="write the trajectory to this .npz file")
    run.add_argument("--html", default=None, metavar="OUT.html",
                     help="write an animation of the run (mgddf_pin.commands.replay)")
    run.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    run.set_defaults(func=_cmd_run)
    if only is None:
        for name in SUBCOMMAND_MODULES:
            importlib.import_module(f"{__package__}.{name}").register(sub)
    return parser


def subcommand(argv: Sequence[str]) -> str | None:
    """The subcommand ``argv`` starts with, or None (no subcommand, an option first such as
    ``--help``, an unknown name: argparse then answers with every subcommand's parser built)."""
    first = argv[0] if argv else None
    return first if first in ("run", *SUBCOMMAND_MODULES) else None


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    for token in argv:  # argparse turns --flag=-- into [] without calling the flag's type
        if token.startswith("--") and token.endswith("=--"):
            flag = token[:-3]
            print(f"mgddf: error: {flag} needs a value, got '--' (see mgddf --help)",
                  file=sys.stderr)
            return 2
    parser = build_parser(only=subcommand(argv))
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except MGDDFError as exc:
        print(f"mgddf: error: {one_line(exc)}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # stdout closed early (| head): not an error of the run
        with contextlib.suppress(OSError):
            sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - the exit flush goes there
        return 0
    except KeyboardInterrupt:
        print("mgddf: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
