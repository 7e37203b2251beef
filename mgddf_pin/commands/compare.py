"""``mgddf compare``: the paper's GDDF/MGDDF comparison (section V.B) plus MGDDF-safe.

For every parameter group ``(rho, N)`` of section V.B -- (2, 1), (2, 2), (2, 3), (2, 4), (3, 1),
(4, 1) -- and every method (``gddf``, ``mgddf``, ``mgddf-safe``) the ball-catch task of section
V.C is planned on the embedded humanoid (kappa = 0.85, nu = 2 by default, the goal bands of
section V.A). Runs go in parallel processes; each worker receives plain parameters (a
:class:`~.PlannerConfig`, the duration and the amplitude), builds its own
robot and returns the :func:`~mgddf_pin.io.record.summary` of its run plus down-sampled arrays for
the figures.

Outputs in ``--out`` (default ``results/``):

* ``table.md``, ``table.csv``: one row per (group, method): band excess [deg] of joints 6, 7,
  13, 14 (the wrists, zero-width goal bands) and over all 14 joints, measured against the GDDF
  band Theta_set(t) of eq. (18) for every method; URDF-limit excess [deg]; max tracking error;
  relaxed steps.
* ``figures/``: one PNG per group (joints 6, 7, 13, 14 against the moving limits of each
  method, the paper's Figs. 6-10), ``fig5_adjustment.png`` (Fig. 5) and
  ``fig11_ball_catch.png`` (Fig. 11); see :mod:`mgddf_pin.commands.figures`.

``--json`` prints the rows on stdout as a JSON list of objects with ``rho``, ``N``, ``method``
and the keys of ``mgddf run --json``.
"""

from __future__ import annotations

import argparse
import csv
import os
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import replace
from pathlib import Path
from typing import IO

from ..checks.counts import check_count, max_workers
from ..checks.outputs import check_output
from ..exceptions import ParameterError
from ..io import humanoid
from ..loops.planner import PlannerConfig
from ..maths.bounds import METHODS, BoundParams
from .cliargs import add_planner_args, config_from_args, dumps_json, number
from .study import RunResult, RunSpec, run_one

GROUPS: tuple[tuple[float, float], ...] = ((2, 1), (2, 2), (2, 3), (2, 4), (3, 1), (4, 1))
COMPARE_METHODS: tuple[str, ...] = ("gddf", "mgddf", "mgddf-safe")
FOCUS_JOINTS: tuple[int, ...] = (6, 7, 13, 14)  # paper numbering, 1-based


class Progress:
    """A plain-text progress bar ``[#####.....] 7/18`` on a stream (stderr by default)."""

    def __init__(self, total: int, stream: IO[str] | None = None, width: int = 20) -> None:
        self.total, self.done, self.width = total, 0, width
        self.stream = sys.stderr if stream is None else stream
        self.t0 = time.perf_counter()
        self._tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._draw("")

    def step(self, label: str = "") -> None:
        self.done += 1
        self._draw(label)

    def _draw(self, label: str) -> None:
        filled = int(round(self.width * self.done / max(self.total, 1)))
        bar = "#" * filled + "." * (self.width - filled)
        text = f"[{bar}] {self.done}/{self.total} {time.perf_counter() - self.t0:5.1f} s {label}"
        end = "\r" if self._tty and self.done < self.total else "\n"
        self.stream.write(text.rstrip().ljust(70) + end if self._tty else text.rstrip() + end)
        self.stream.flush()


def parse_groups(text: str) -> list[tuple[float, float]]:
    """``"2,1 3,1"`` or ``"2:1;3:1"`` -> ``[(2.0, 1.0), (3.0, 1.0)]``: (rho [s], N) pairs."""
    groups = []
    for item in text.replace(";", " ").split():
        parts = item.replace(":", ",").split(",")
        try:
            if len(parts) != 2:
                raise ValueError
            rho, n = float(parts[0]), float(parts[1])
        except ValueError:
            raise ParameterError(f"group {item!r} is not 'rho,N' (e.g. --groups '2,1 3,1')"
                                 ) from None
        groups.append((rho, n))
    if not groups:
        raise ParameterError("--groups is empty; give at least one 'rho,N' pair, e.g. '2,1'")
    return groups


def make_specs(config: PlannerConfig, groups: Sequence[tuple[float, float]],
               methods: Sequence[str], duration: float | None = None,
               amplitude: float | None = None) -> list[RunSpec]:
    """One :class:`.RunSpec` per (group, method), each validated before any run starts."""
    if not methods:
        raise ParameterError(f"--methods is empty; give some of: {', '.join(METHODS)}")
    for m in methods:
        if m not in METHODS:
            raise ParameterError(f"unknown method {m!r}; choose from: {', '.join(METHODS)}")
    specs = []
    for rho, n in groups:
        for m in methods:
            bounds = replace(config.bounds, method=m, rho=float(rho), N=float(n))
            cfg = replace(config, bounds=bounds)
            cfg.validate(duration if duration is not None else humanoid.BALL_CATCH_DURATION)
            specs.append(RunSpec(cfg, duration, amplitude))
    return specs


def run_study(specs: Sequence[RunSpec], jobs: int | None = None,
              progress: IO[str] | None | bool = True) -> list[RunResult]:
    """Run every spec, ``jobs`` processes at a time (default: all cores), in spec order.

    progress: True for a bar on stderr, a stream for a bar there, False/None for none.
    """
    jobs = max(1, min(jobs or os.cpu_count() or 1, len(specs)))
    bar = None
    if progress:
        bar = Progress(len(specs), None if progress is True else progress)  # type: ignore[arg-type]
    results: dict[int, RunResult] = {}

    def label(r: RunResult) -> str:
        return f"{r.method} rho={r.rho:g} N={r.N:g} ({r.seconds:.1f} s)"

    if jobs == 1:
        for i, spec in enumerate(specs):
            results[i] = run_one(spec)
            if bar:
                bar.step(label(results[i]))
    else:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futures = {pool.submit(run_one, spec): i for i, spec in enumerate(specs)}
            for fut in as_completed(futures):
                try:
                    r = fut.result()
                except BaseException:
                    pool.shutdown(cancel_futures=True)  # do not wait for the other runs
                    raise
                results[futures[fut]] = r
                if bar:
                    bar.step(label(r))
    return [results[i] for i in range(len(specs))]


# ---------------------------------------------------------------------------------------------
# tables

def focus_names() -> list[str]:
    """Names of joints 6, 7, 13, 14 (paper numbering) of the embedded humanoid."""
    return [humanoid.JOINT_NAMES[j - 1] for j in FOCUS_JOINTS]


CSV_COLUMNS = (["rho", "N", "method"]
               + [f"band_excess_j{j}_deg" for j in FOCUS_JOINTS]
               + ["band_excess_deg", "worst_joint", "urdf_excess_deg", "margin_excess_deg",
                  "max_tracking_error_m", "relaxed_steps", "max_accel"])


def table_row(row: dict) -> dict:
    """A study row (see :attr:`.RunResult.row`) -> the columns of ``table.csv``."""
    by_joint = row["band_excess_deg_by_joint"]
    worst = max(by_joint, key=by_joint.get) if row["max_band_excess_deg"] > 0 else ""
    out = {"rho": row["rho"], "N": row["N"], "method": row["method"]}
    for j, name in zip(FOCUS_JOINTS, focus_names(), strict=True):
        out[f"band_excess_j{j}_deg"] = by_joint[name]
    out.update(band_excess_deg=row["max_band_excess_deg"], worst_joint=worst,
               urdf_excess_deg=row["max_limit_excess_deg"],
               margin_excess_deg=row["max_margin_excess_deg"],
               max_tracking_error_m=row["max_tracking_error_m"],
               relaxed_steps=row["relaxed_steps"], max_accel=row.get("max_accel"))
    return out


def _deg(x: float) -> str:
    return "0" if x == 0 else f"{x:.3f}" if x >= 5e-4 else f"{x:.1e}"


def markdown_table(rows: Sequence[dict]) -> str:
    """The rows as a GitHub markdown table (degrees to 3 decimals, errors in µm)."""
    head = (["rho [s]", "N", "method"]
            + [f"j{j} {n}" for j, n in zip(FOCUS_JOINTS, focus_names(), strict=True)]
            + ["all 14 (worst joint)", "URDF excess", "margin excess", "max track. err. [µm]",
               "relaxed", "max accel. [rad/s²]"])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in map(table_row, rows):
        cells = [f"{r['rho']:g}", f"{r['N']:g}", r["method"]]
        cells += [_deg(r[f"band_excess_j{j}_deg"]) for j in FOCUS_JOINTS]
        worst = f" ({r['worst_joint']})" if r["worst_joint"] else ""
        accel = "–" if r["max_accel"] is None else f"{r['max_accel']:.3g}"
        cells += [_deg(r["band_excess_deg"]) + worst, _deg(r["urdf_excess_deg"]),
                  _deg(r["margin_excess_deg"]), f"{r['max_tracking_error_m'] * 1e6:.3g}",
                  str(r["relaxed_steps"]), accel]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_tables(rows: Sequence[dict], out: Path) -> tuple[Path, Path]:
    """Write ``table.md`` (band excess in deg) and ``table.csv`` (full precision) to ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    md, cv = out / "table.md", out / "table.csv"
    md.write_text("Band excess [deg] against the GDDF band Theta_set(t) of eq. (18); URDF-limit "
                  "excess [deg].\n\n" + markdown_table(rows))
    with cv.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=CSV_COLUMNS)
        w.writeheader()
        for r in map(table_row, rows):
            w.writerow({k: repr(v) if isinstance(v, float) else v for k, v in r.items()})
    return md, cv


# ---------------------------------------------------------------------------------------------
# the study

def compare(
    out: str | Path = "results",
    config: PlannerConfig | None = None,
    groups: Sequence[tuple[float, float]] = GROUPS,
    methods: Sequence[str] = COMPARE_METHODS,
    duration: float | None = None,
    amplitude: float | None = None,
    jobs: int | None = None,
    figures: bool = True,
    progress: IO[str] | None | bool = True,
    log: Callable[[str], None] | None = None,
) -> list[dict]:
    """Run the study, write tables (and figures) to ``out``, return the rows.

    config: base planner configuration (default: kappa 0.85, nu 2, dt 1 ms, MVN, ProxSuite);
    its method, rho and N are replaced per run. duration [s], amplitude [m]: of the ball-catch
    task (default 18 s, 0.06 m). jobs: worker processes (default all cores). log: where notes
    go (default stderr).
    """
    log = log or (lambda msg: print(msg, file=sys.stderr))
    config = config or PlannerConfig()
    specs = make_specs(config, groups, methods, duration, amplitude)
    out = Path(out)
    t0 = time.perf_counter()
    results = run_study(specs, jobs, progress)
    rows = [r.row for r in results]
    write_tables(rows, out)
    for r in results:
        if r.start_outside_band:
            log(f"note: rho={r.rho:g} N={r.N:g}: the start posture is outside the GDDF band at "
                f"t = 0 for {', '.join(r.start_outside_band)} (no method can keep it inside)")
    if figures:
        from . import figures as fig

        fig.all_figures(results, out / "figures", config, jobs)
    log(f"compare: {len(specs)} runs in {time.perf_counter() - t0:.1f} s -> {out}")
    return rows


def _cmd_compare(args: argparse.Namespace) -> int:

    config = config_from_args(args)
    if args.groups is not None:
        groups = parse_groups(args.groups)
    elif args.rho is not None or args.N is not None:
        b = BoundParams()
        groups = [(args.rho if args.rho is not None else b.rho,
                   args.N if args.N is not None else b.N)]
    else:
        groups = list(GROUPS)
    if args.methods is not None:
        methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    elif args.method is not None:
        methods = [args.method]
    else:
        methods = list(COMPARE_METHODS)
    if args.jobs is not None and args.jobs < 1:
        raise ParameterError(f"--jobs = {args.jobs} must be a whole number >= 1")
    if args.jobs is not None:
        check_count("--jobs", args.jobs, max_workers(),
                    f"give at most {max_workers()} (4 per CPU on this machine)")
    check_output(args.out, "--out", folder=True)
    rows = compare(args.out, config, groups, methods, args.duration, args.amplitude,
                   int(args.jobs) if args.jobs else None, figures=not args.no_figures,
                   progress=not args.quiet)
    if args.json:
        print(dumps_json(rows))
    else:
        print(markdown_table(rows), end="")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``mgddf compare`` to the CLI."""

    p = subparsers.add_parser(
        "compare", help="GDDF vs MGDDF vs MGDDF-safe over the paper's parameter groups",
        description="Plan the ball-catch task for every (rho, N) group of the paper's section "
                    "V.B and every method; write table.md, table.csv and figures.")
    add_planner_args(p)
    p.add_argument("--duration", type=number, default=None,
                   help=f"task time T_d [s] (default {humanoid.BALL_CATCH_DURATION:g})")
    p.add_argument("--amplitude", type=number, default=None,
                   help=f"ball-path leg [m] (default {humanoid.BALL_CATCH_AMPLITUDE:g})")
    p.add_argument("--groups", default=None,
                   help="(rho,N) groups, e.g. '2,1 3,1' (default: the six of the paper; "
                        "--rho/--N alone select one group)")
    p.add_argument("--methods", default=None,
                   help=f"comma-separated methods (default {','.join(COMPARE_METHODS)}; "
                        f"--method alone selects one)")
    p.add_argument("--out", default="results", help="output folder (default results/)")
    p.add_argument("--jobs", type=int, default=None,
                   help="worker processes (default: all cores)")
    p.add_argument("--json", action="store_true", help="print the rows as a JSON list")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_compare)
