"""The controller in closed loop with MuJoCo (pip install '.[sim]'): the ball catch on the
embedded humanoid for 2 s with measurement noise and two periods of delay; the figures are
measured on the simulated joints.

    python examples/mujoco_closed_loop.py
"""

from dataclasses import replace

from mgddf_pin.io.taskfile import DEFAULT_TASK, load_task, override_trajectory
from mgddf_pin.loops.sim import Faults, simulate

task = load_task(DEFAULT_TASK)                     # robots/ball_catch.toml
override_trajectory(task, duration=2.0, amplitude=None)  # a shorter run [s]
faults = Faults(noise=2e-4, delay=2, seed=1)       # rad of noise, control periods of delay
run = simulate(task, replace(task.planner_config(), solver="daqp"), faults=faults)
m = run.traj.metrics()
print(f"simulated: URDF-limit excess {m.max_limit_excess_deg} deg, "
      f"tracking error {m.max_tracking_error_m * 1e3:.3g} mm, relaxed steps {m.relaxed_steps}")
