"""A task file on another robot: PAL Talos from example-robot-data, elbows in a band and the
wrists turning to a goal (robots/talos_task.toml), planned offline and summarised.

    python examples/task_on_talos.py
"""

from pathlib import Path

from mgddf_pin.io.record import summary
from mgddf_pin.io.taskfile import load_task
from mgddf_pin.loops.planner import plan_task

task = load_task(Path(__file__).resolve().parent.parent / "robots" / "talos_task.toml")
robot, traj = plan_task(task)                          # the robot, the start, the band, the path
s = summary(traj)
print(f"{s['robot']}: {s['steps']} steps, URDF-limit excess {s['max_limit_excess_deg']} deg, "
      f"tracking error {s['max_tracking_error_m'] * 1e3:.3g} mm, "
      f"relaxed steps {s['relaxed_steps']}")
