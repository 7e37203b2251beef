"""PlaCo's row of ``mgddf bench`` (issue 17): the worker in PlaCo's own environment, the metrics
computed with our code, the options.

The tests that run PlaCo need its python: ``MGDDF_PLACO_PYTHON`` or the venv of
``mgddf bench --placo-setup``. Without one they are skipped, except on CI (``CI`` set), where
they fail: CI must run them (``.ci/run`` sets PlaCo up).
"""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from mgddf_pin.commands import placo_row
from mgddf_pin.commands.bench import format_table, make_setup, run_bench
from mgddf_pin.commands.placo_row import PlacoError, find_placo_python, run_placo, run_worker

# A whole ball catch in 2 s (2000 steps): the hands go 0.06 m up, left, down and back, at up to
# a quarter of the joints' velocity limits. PlaCo's hard tasks are met to ~6e-8 m (measured;
# its position task is a dead-beat one, J dq = p_target - p, so only the linearisation is left).
TASK_S = 2.0
TRACKING_BOUND_M = 1e-6
PATH_REACH_M = 0.06 * np.sqrt(2)  # the hands' farthest point from the start (up + left)


# the costly module fixtures, each built on one xdist worker (conftest.py)
ONE_WORKER_FIXTURES = ("placo_run",)


@pytest.fixture(scope="module")
def placo_python() -> str:
    try:
        python = find_placo_python()
    except PlacoError as exc:  # MGDDF_PLACO_PYTHON set to something that is not a python
        pytest.fail(str(exc))
    if python is None:
        why = f"no PlaCo python ({placo_row.SETUP_HINT})"
        if os.environ.get("CI"):
            pytest.fail(f"CI must run the PlaCo tests, but there is {why}")
        pytest.skip(why)
    return python


@pytest.fixture(scope="module")
def placo_run(placo_python):
    setup = make_setup(TASK_S)
    return setup, run_placo(setup, placo_python, rounds=1)


def test_placo_tracks_the_path_inside_the_limits(placo_run):
    setup, res = placo_run
    K = int(round(TASK_S / setup.dt))
    assert res["step_ns"].shape == (1, K)
    assert np.isfinite(res["step_ns"]).all() and (res["step_ns"] > 0).all()
    assert res["version"] == placo_row.PLACO_VERSION
    assert res["failures"] == 0
    assert res["limit_excess_deg"] <= 1e-9
    assert res["tracking_error_m"] < TRACKING_BOUND_M
    # ... and the hands really went along the path (a PlaCo that did not move would fail here)
    assert res["hand_moved_m"] == pytest.approx(PATH_REACH_M, abs=1e-5)
    assert np.abs(res["q"] - res["q"][0]).max() > 0.05  # [rad]
    # the velocity limits hold; on this path they do not bind
    assert res["max_speed_ratio"] <= 1 + 1e-9
    assert res["max_speed_ratio"] < 0.5


def test_placo_world_frame_is_ours(placo_run):
    setup, res = placo_run
    # PlaCo adds a floating base; masked, at its identity placement it is our fixed root
    assert res["world_frame_error_m"] <= 1e-9
    assert res["base_moved_m"] == 0.0 and res["masked_moved"] == 0.0  # torso, head held
    assert res["position_limit_diff"] <= 1e-12
    P0 = setup.robot.hand_positions(setup.q0)
    assert np.linalg.norm(P0 - setup.path.sample(0.0)[0], axis=-1).max() <= 1e-12


def test_placo_velocity_limits_bind_on_a_fast_path(placo_python):
    """The ball catch squeezed into 0.3 s needs more than the joints' velocity limits: PlaCo
    keeps them (|dq| <= dt qd_max, our qd_max), its hard tasks then have no solution (it
    raises, the step is counted) and the tracking error shows it."""
    res = run_placo(make_setup(0.3), placo_python, rounds=1)
    assert res["max_speed_ratio"] == pytest.approx(1.0, abs=1e-9)
    assert res["failures"] > 0
    assert res["tracking_error_m"] > 1e-2
    assert res["limit_excess_deg"] <= 1e-9


def test_placo_worker_error_is_one_line(placo_python):
    inp = placo_row.worker_input(make_setup(0.01), 1)
    inp["arm_joints"] = np.array(["no_such_joint", *inp["arm_joints"][1:]])
    with pytest.raises(PlacoError, match="failed.*'no_such_joint' is not in PlaCo's model"):
        run_worker(placo_python, inp, timeout=60)


def test_bench_placo_row(placo_python):
    res = run_bench(duration=0.3, rounds=1, warmup=10, pink=False, placo_python=placo_python)
    assert res["placo_median_us"] > 0
    assert set(res["placo_over_ours"]) == {"proxsuite", "daqp"}
    assert res["placo_over_ours"]["daqp"] == pytest.approx(
        res["placo_median_us"] / res["ours_daqp_median_us"]["mvn"])
    assert res["rows"]["placo:placo"]["name"] == f"PlaCo {placo_row.PLACO_VERSION}"
    assert res["rows"]["placo:placo"]["limit_excess_deg"] <= 1e-9
    assert res["versions"]["placo_pin"] == "3.8.0"
    table = format_table(res)
    assert f"PlaCo {placo_row.PLACO_VERSION} (hard tasks)" in table and "PlaCo / ours" in table


# ---------------------------------------------------------------- without PlaCo
def test_bench_json_keys_without_placo():
    res = run_bench(duration=0.3, rounds=1, warmup=10, pink=False, placo=False)
    for key in ("ours_median_us", "pink_median_us", "floor_median_us", "task_wall_s"):
        assert key in res
    assert res["placo_median_us"] is None and res["placo_over_ours"] == {}
    assert res["ours_solver_median_us"] == {"proxsuite": res["ours_median_us"]["mvn"],
                                            "daqp": res["ours_daqp_median_us"]["mvn"]}
    assert "placo:placo" not in res["rows"]
    assert "PlaCo" not in format_table(res)


def test_bench_bad_placo_python_is_one_line():
    out = subprocess.run([sys.executable, "-m", "mgddf_pin.commands.cli", "bench", "--placo-python",
                          "/nonexistent/python"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in out.stderr
    assert lines[0].startswith("mgddf: error: --placo-python '/nonexistent/python'")
    assert out.stdout == ""


def test_bad_env_var_is_an_error(monkeypatch, tmp_path):
    monkeypatch.setenv(placo_row.ENV_VAR, str(tmp_path / "missing"))
    with pytest.raises(PlacoError, match=placo_row.ENV_VAR):
        find_placo_python()
    assert find_placo_python(sys.executable) == sys.executable  # the option comes first


def test_failed_setup_is_one_error_and_leaves_nothing(monkeypatch, tmp_path):
    monkeypatch.setattr(sys, "executable", str(tmp_path / "no-python"))
    target = tmp_path / "venv"
    with pytest.raises(PlacoError, match="setting up PlaCo .* failed"):
        placo_row.setup_placo(target, log=None)
    assert not target.exists()
