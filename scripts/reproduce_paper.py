"""Reproduce the paper's comparison (section V): the same study as ``mgddf compare``.

    python scripts/reproduce_paper.py                 # results/ (tables + figures)
    python scripts/reproduce_paper.py --docs          # also copy the README figures to docs/

Ball-catch on the embedded humanoid, groups (rho, N) = (2,1), (2,2), (2,3), (2,4), (3,1), (4,1),
kappa = 0.85, nu = 2, dt = 1 ms, 18 s, methods gddf, mgddf and mgddf-safe. Prints the markdown
table (band excess in degrees against the GDDF band of eq. 18) on stdout.
"""

from __future__ import annotations

import argparse
import importlib.util
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if importlib.util.find_spec("mgddf_pin") is None:  # not installed: this checkout's
    sys.path.insert(0, str(ROOT))  # (else the installed one, with its compiled kernels)

from mgddf_pin.commands.compare import compare, markdown_table

# the figures the README shows (its Results section links them)
README_FIGURES = ("group_rho2_N2.png", "fig5_adjustment.png", "fig11_ball_catch.png")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=str(ROOT / "results"), help="output folder (default "
                   "results/)")
    p.add_argument("--jobs", type=int, default=None, help="worker processes (default: all "
                   "cores)")
    p.add_argument("--docs", action="store_true", help="copy the README figures to "
                   "docs/figures/")
    args = p.parse_args(argv)
    rows = compare(args.out, jobs=args.jobs)
    print(markdown_table(rows), end="")
    if args.docs:
        dest = ROOT / "docs" / "figures"
        dest.mkdir(parents=True, exist_ok=True)
        for name in README_FIGURES:
            shutil.copy2(Path(args.out) / "figures" / name, dest / name)
            print(f"copied {name} -> {dest}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
