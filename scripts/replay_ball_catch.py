"""Replay the ball-catch task in Meshcat: plan it on the embedded humanoid (or load a run) and
play it in the live viewer, or write a self-contained HTML page.

    python scripts/replay_ball_catch.py                       # plan 18 s, live viewer
    python scripts/replay_ball_catch.py --speed 2 --loop      # twice real time, repeated
    python scripts/replay_ball_catch.py --html replay.html    # page, 25 frames/s
    python scripts/replay_ball_catch.py run.npz --html run.html --package-dir /my/meshes

With a trajectory file (from ``mgddf run --out run.npz``) this is ``mgddf replay run.npz``.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
from collections.abc import Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if importlib.util.find_spec("mgddf_pin") is None:  # not installed: this checkout's
    sys.path.insert(0, str(ROOT))  # (else the installed one, with its compiled kernels)

from mgddf_pin.commands import replay as viz
from mgddf_pin.exceptions import MGDDFError
from mgddf_pin.loops.planner import PlannerConfig, run_embedded


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("trajectory", nargs="?", default=None,
                   help="a .npz file of `mgddf run --out` (default: plan the embedded task)")
    p.add_argument("--duration", type=float, default=None,
                   help="task time when planning [s] (default 18)")
    viz.add_replay_args(p)
    args = p.parse_args(argv)
    if args.trajectory is not None:
        try:
            return viz.replay(args)
        except MGDDFError as exc:
            print(f"replay_ball_catch: error: {exc}", file=sys.stderr)
            return 2
    try:
        robot, traj = run_embedded(PlannerConfig(), duration=args.duration)
        return viz.replay(args, robot, traj)
    except MGDDFError as exc:
        print(f"replay_ball_catch: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
