"""Export a run to ROS 2 (pip install '.[ros]'): plan 1 s of the ball catch, write it as an
MCAP file and a CSV table, and read the MCAP back with rosbags' reader.

    python examples/export_ros2.py [OUT_DIR]
"""

import sys
import tempfile
from pathlib import Path

from rosbags.highlevel import AnyReader

from mgddf_pin import PlannerConfig
from mgddf_pin.io.export import export_trajectory
from mgddf_pin.loops.planner import run_embedded

out = Path(sys.argv[1] if len(sys.argv) > 1 else tempfile.mkdtemp())
robot, traj = run_embedded(PlannerConfig(solver="daqp"), 1.0, 0.03)  # duration [s], amplitude [m]
mcap = export_trajectory(traj, out / "ball_catch.mcap", robot=robot, overwrite=True)
csv = export_trajectory(traj, out / "ball_catch.csv", overwrite=True)
with AnyReader([mcap]) as reader:
    counts = {c.topic: c.msgcount for c in reader.connections}
print(f"{mcap}: {counts}")
print(f"{csv}: {len(csv.read_text().splitlines()) - 1} rows")
