"""Benchmark one planner step against Pink and the floor (issue 7); see ``mgddf bench --help``.

    python scripts/bench.py [--duration 18] [--rounds 2] [--warmup 200] [--no-pink] [--json]
"""

import sys

from mgddf_pin.commands.bench import main

if __name__ == "__main__":
    sys.exit(main())
