"""The collision limit's guarantee (mgddf_pin.step.limits.collision): no kept pair comes below
``d_s`` at
any step of a run, on capsules and on real robots' meshes (convex hulls), and under
acceleration limits (the braking rows), with no URDF limit crossed.

Property tests: random crossing and approach tasks (the hands through each other, into the
chest), random approach speeds (the waypoint time), random acceleration limits and periods.
Every recorded posture is checked against every kept pair (``min_distance`` with one coarse
sample per posture). The step's work budget is counted in iterations, never in time.
"""

from __future__ import annotations

from dataclasses import replace
from functools import cache

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from mgddf_pin.io.taskfile import load_task, parse_task
from mgddf_pin.loops.planner import Planner
from mgddf_pin.maths.hand_paths import HandPath
from mgddf_pin.model import presets as erd
from mgddf_pin.model.robot import ROBOTS_DIR
from mgddf_pin.model.start_posture import chest_frame
from mgddf_pin.step.limits.collision import checked_pairs_model

D_S = 0.01
TOL = 1e-6  # [m] the guarantee is exact up to coal's precision
HANDS_CROSS = ROBOTS_DIR / "hands_cross.toml"
PHASES = (Phase.explicit, Phase.reuse, Phase.generate)  # no shrinking: each run takes seconds
# the presets' collision models (the embedded humanoid: capsules and spheres; Baxter:
# primitives; Talos, Romeo: meshes as convex hulls) and two example-robot-data robots with
# mesh geometry that no collision test used before (PR2: hulls and boxes, iCub: hulls)
ROBOTS = {
    "humanoid": None,
    "baxter": {"name": "baxter"},
    "talos": {"name": "talos"},
    "romeo": {"name": "romeo"},
    "pr2": {"name": "pr2", "left_frame": "l_gripper_palm_link",
            "right_frame": "r_gripper_palm_link"},
    "icub_reduced": {"name": "icub_reduced", "left_frame": "l_hand", "right_frame": "r_hand"},
}


@cache
def _setup(name: str):
    """The task set-up of ``name`` (robot, start posture, band, config), loaded once."""
    if ROBOTS[name] is None:
        task = load_task(HANDS_CROSS)
    else:
        task = parse_task({"robot": dict(ROBOTS[name]), "trajectory": {
            "kind": "waypoints", "times": [1.0], "left": [[0.0, 0.0, 0.0]],
            "right": [[0.0, 0.0, 0.0]]}}, ROBOTS_DIR)
    return task.setup(replace(task.planner_config(), collision=True))


def _targets(s, kind: str, rng: np.random.Generator, reach: float) -> np.ndarray:
    """The hands' end targets (2, 3) [m]: through each other (``cross``: each hand ``reach``
    times the way to where the other starts) or into the chest (``chest``), with noise."""
    p = s.robot.hand_positions(s.q0)
    if kind == "cross":
        end = p + reach * (p[::-1] - p)
    else:
        forward = chest_frame(s.robot, s.q0).forward
        end = p - reach * 0.5 * np.linalg.norm(p[0] - p[1]) * forward
    return end + rng.normal(0.0, 0.02, (2, 3))


def _run(s, cfg, end: np.ndarray, T: float):
    """Plan the straight path to ``end`` in ``T`` s (held 0.2 s); (trajectory, checked pairs)."""
    p0 = s.robot.hand_positions(s.q0)
    path = HandPath(np.array([0.0, T]), np.stack([p0, end]))
    traj = Planner(s.robot, s.goal_lower, s.goal_upper, cfg).run(path, s.q0, duration=T + 0.2)
    cm = checked_pairs_model(s.robot, cfg.collision_ignore, s.q0)
    return traj, cm


def _check(traj, cm) -> float:
    """The smallest distance [m] over every recorded posture; asserts the guarantee."""
    d = cm.min_distance(traj.q, coarse=len(traj.q))  # every posture, every kept pair
    assert d >= D_S - TOL, d
    m = traj.metrics()
    assert m.max_limit_excess_deg == 0.0
    return d


@settings(max_examples=8, deadline=None, derandomize=True, phases=PHASES,
          suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), kind=st.sampled_from(["cross", "chest"]),
       a_max=st.floats(2.0, 20.0), dt=st.sampled_from([0.001, 0.002]),
       T=st.floats(0.3, 1.2), solver=st.sampled_from(["daqp", "proxsuite"]))
def test_braking_rows_keep_d_s_under_acceleration_limits(seed, kind, a_max, dt, T, solver):
    """Issue 26 item 3: hands driven at each other (or at the chest) as fast as the
    acceleration limit ``a_max`` [rad/s^2] lets them, period ``dt``; the pairs brake in time:
    no pair under ``d_s``, each command within ``a_max dt`` of the last."""
    s = _setup("humanoid")
    rng = np.random.default_rng(seed)
    cfg = replace(s.config, accel_max=a_max, dt=dt, solver=solver)
    traj, cm = _run(s, cfg, _targets(s, kind, rng, rng.uniform(0.7, 1.2)), T)
    _check(traj, cm)
    dqd = np.abs(np.diff(np.vstack([np.zeros(s.robot.n), traj.qd]), axis=0))
    assert (dqd <= a_max * dt + 1e-9).all()


@pytest.mark.parametrize("name", list(ROBOTS))
def test_no_pair_below_d_s_on_the_presets_and_meshes(name):
    """Issue 33 item 3: random crossing and approach tasks on each robot's own collision
    model; ``d >= d_s - 1e-6 m`` at every step and 0 URDF excess."""
    if ROBOTS[name] is not None and erd.prefix() is None:
        pytest.skip("example-robot-data not installed")

    @settings(max_examples=3 if name != "humanoid" else 5, deadline=None, derandomize=True,
              database=None, phases=PHASES, suppress_health_check=[HealthCheck.too_slow])
    @given(seed=st.integers(0, 10_000), kind=st.sampled_from(["cross", "chest"]),
           T=st.floats(0.5, 1.2))
    def one(seed, kind, T):
        s = _setup(name)
        rng = np.random.default_rng(seed)
        cfg = replace(s.config, solver="daqp")
        traj, cm = _run(s, cfg, _targets(s, kind, rng, rng.uniform(0.8, 1.2)), T)
        _check(traj, cm)

    one()
