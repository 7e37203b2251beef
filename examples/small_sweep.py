"""A parameter sweep on Dask (pip install '.[sweep]'): the ball catch on the embedded
humanoid for GDDF and MGDDF-safe at two values of rho, two worker processes; prints the
summary's first lines.

    python examples/small_sweep.py [OUT_DIR]
"""

import sys
import tempfile
from pathlib import Path

from mgddf_pin.commands.sweep import parse_spec, run_sweep

spec = parse_spec({
    "robots": ["humanoid"],
    "methods": ["gddf", "mgddf-safe"],
    "parameters": {"rho": [1.0, 2.0], "duration": 1.0, "amplitude": 0.03},  # [s], [s], [m]
})
if __name__ == "__main__":  # Dask's worker processes import this file
    out = Path(sys.argv[1] if len(sys.argv) > 1 else tempfile.mkdtemp()) / "map"
    run_sweep(spec, out, workers=2)
    print("\n".join((out / "summary.md").read_text().splitlines()[:12]))
