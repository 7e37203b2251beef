"""``mgddf export TRAJ.npz --out PATH``: a run record as a ROS 2 bag, an MCAP file or CSV.

The command line of :mod:`mgddf_pin.io.export` (the formats and the writing live there).
"""

from __future__ import annotations

import argparse
from decimal import Decimal, InvalidOperation
from pathlib import Path

from ..io.export import (
    FORMATS,
    HAND_TOPICS,
    JOINT_STATES_TOPIC,
    TRAJECTORY_TOPIC,
    export_record,
)
from .cliargs import positive


def _start_time(text: str) -> Decimal:
    try:
        d = Decimal(text.strip())
    except InvalidOperation:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not d.is_finite() or d < 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be a finite number of seconds >= 0")
    return d


def _size(path: Path) -> int:
    if path.is_dir():
        return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
    return path.stat().st_size


def _cmd_export(args: argparse.Namespace) -> int:
    out, fmt, s = export_record(args.trajectory, args.out, args.format, args.rate, args.start_time,
                          args.all_joints, None, args.force)
    kind = {"csv": "CSV file", "bag": "ROS 2 bag (sqlite3)"}.get(
        fmt, "MCAP file" if out.suffix.lower() == ".mcap" else "ROS 2 bag (MCAP)")
    span = float(s.t[-1] - s.t[0])
    what = (f"{s.count} rows" if fmt == "csv" else
            f"{JOINT_STATES_TOPIC} {s.count}, {TRAJECTORY_TOPIC} 1 ({s.count} points), "
            f"{len(HAND_TOPICS)} hand topics {s.count} each"
            + (f", /obstacles {s.count} ({len(s.obstacles)} markers each)"
               if s.obstacles else ""))
    print(f"wrote {out}: {kind}, {s.count} samples of {len(s.names)} joints over {span:g} s; "
          f"{what}; {_size(out) / 1e6:.2f} MB")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``mgddf export TRAJ.npz --out PATH``."""
    p = subparsers.add_parser(
        "export", help="write a trajectory as a ROS 2 bag, an MCAP file or CSV",
        description="Export a run record (mgddf run --out) to a ROS 2 bag folder (sqlite3), an "
                    "MCAP file or CSV. Topics: /joint_states, /joint_trajectory, "
                    "/{left,right}_hand/{desired,actual}. The last sample's velocity is 0.")
    p.add_argument("trajectory", metavar="TRAJ.npz", help="a .npz file written by `mgddf run "
                   "--out`")
    p.add_argument("--out", required=True, metavar="PATH", help="NAME.csv, NAME.mcap or a bag "
                   "folder NAME (no suffix)")
    p.add_argument("--format", choices=FORMATS, default=None,
                   help="csv | mcap | bag (default: from the suffix of --out)")
    p.add_argument("--rate", type=positive, default=None, metavar="HZ",
                   help="sub-sample to about HZ samples per second (default: every step; the "
                   "final sample is always kept)")
    p.add_argument("--start-time", type=_start_time, default=Decimal(0), metavar="SEC",
                   help="time stamp of t = 0 [s], e.g. a Unix time (default 0)")
    p.add_argument("--all-joints", action="store_true",
                   help="also export the URDF's locked joints (constant, velocity 0)")
    p.add_argument("--force", action="store_true",
                   help="replace an existing output file or bag folder")
    p.set_defaults(func=_cmd_export)
