"""The paper's solvers plan the same ball-catch motion as ProxSuite (issue 4).

The full 18 s run is in the README (lvi and rnn within 2.2e-7 rad of ProxSuite); the test runs a
0.5 s ball catch, because the reference solvers take milliseconds per step.
"""

from __future__ import annotations

import numpy as np
import pytest

from mgddf_pin.io import humanoid
from mgddf_pin.loops.planner import Planner, PlannerConfig
from mgddf_pin.maths.hand_paths import ball_catch


@pytest.mark.parametrize("solver", ["lvi", "rnn"])
def test_reference_solvers_follow_the_proxsuite_trajectory(humanoid_robot, solver):
    r = humanoid_robot
    q0 = humanoid.start_posture()
    gl, gu = humanoid.goal_band()
    path = ball_catch(r.hand_positions(q0), 0.02, 0.5)
    runs = {s: Planner(r, gl, gu, PlannerConfig(solver=s)).run(path, q0)
            for s in ("proxsuite", solver)}
    ref, got = runs["proxsuite"], runs[solver]
    m = got.metrics()
    assert m.max_limit_excess_deg == 0.0 and m.relaxed_steps == 0
    assert m.max_tracking_error_m < 1e-3
    assert np.abs(got.q - ref.q).max() < 1e-4
