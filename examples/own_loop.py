"""The controller in your own loop: one `Controller.step` per control period.

The embedded 14-DOF humanoid follows the paper's ball-catch hand path for 3 s under MGDDF's
moving joint limits. On a robot, `q` is the measured posture and `qd` goes to the joints'
velocity controllers; here the loop integrates `qd` itself. Prints the step counters and the
largest excess over the URDF limits [deg] (0: no limit crossed).

    python examples/own_loop.py
"""

import numpy as np

from mgddf_pin import Controller, PlannerConfig, ball_catch, load_humanoid
from mgddf_pin.io import humanoid

robot = load_humanoid()                              # a DualArm: URDF -> Pinocchio, two arms
q0 = humanoid.start_posture()                        # (14,) rad
goal_lower, goal_upper = humanoid.goal_band()        # the paper's gesture (section V.A)
duration, dt = 3.0, 1e-3                             # [s]
path = ball_catch(robot.hand_positions(q0), amplitude=0.03, duration=duration)

ctrl = Controller(robot, goal_lower, goal_upper, PlannerConfig(solver="daqp"),
                  duration=duration)
ctrl.reset(q0)
q, qd = q0.copy(), np.zeros(robot.n)
excess = 0.0
for k in range(round(duration / dt)):
    p_des, v_des = path.sample(k * dt)               # (2, 3) m and m/s, left hand first
    ctrl.step(k * dt, q, p_des, v_des, out=qd)       # measured q -> command qd [rad/s]
    q += dt * qd                                     # on a robot: send qd, measure q
    excess = max(excess, float(np.max(q - robot.q_max)), float(np.max(robot.q_min - q)))

print(ctrl.counters)
print(f"URDF-limit excess {np.degrees(max(excess, 0.0)):.3g} deg, "
      f"tracking error {np.abs(robot.hand_positions(q) - path.sample(duration)[0]).max():.2e} m")
