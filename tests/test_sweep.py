"""``mgddf sweep``: spec parsing, rows and metrics on a real Dask LocalCluster, the MGDDF-safe
guarantee over random starts and goals, kill-and-resume, bad specs."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

if os.environ.get("CI") == "true":  # the [test] extra brings Dask: missing it is a failure
    import dask.distributed  # noqa: F401
else:
    pytest.importorskip("dask.distributed")

from mgddf_pin.commands import sweep
from mgddf_pin.commands.cli import main
from mgddf_pin.exceptions import ParameterError, TaskError
from mgddf_pin.io.record import summary
from mgddf_pin.loops.planner import run_embedded
from mgddf_pin.step.config import PlannerConfig

ROOT = Path(__file__).resolve().parents[1]

SMALL = """
description = "test sweep"
seed = 3
robots = ["humanoid", "talos"]
methods = ["gddf", "mgddf-safe"]
starts = 2
goals = 1
task_start = true
task_goal = true

[parameters]
rho = [0.5, 2.0]            # rho = 0.5: kappa rho nu = 0.85 < 1, (S2) fails
duration = 1.0
dt = 0.002
amplitude = 0.03

[random]
goal_width = [0.0, 0.3]
"""


def write(tmp_path: Path, text: str, name: str = "spec.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def strip_timing(rows: list[dict]) -> list[dict]:
    out = [{k: v for k, v in r.items() if k not in sweep.TIMING_COLUMNS} for r in rows]
    return sorted(out, key=lambda r: r["run_id"])


# ------------------------------------------------------------------------------- the spec
def test_axes_lists_ranges_and_run_ids(tmp_path):
    assert sweep.parse_axis(2.0, "s", "rho") == [2.0]
    assert sweep.parse_axis([1, 2.5], "s", "rho") == [1.0, 2.5]
    assert sweep.parse_axis({"min": 0.5, "max": 4, "num": 8}, "s", "rho") == pytest.approx(
        np.linspace(0.5, 4, 8))
    log = sweep.parse_axis({"min": 0.5, "max": 4, "num": 4, "log": True}, "s", "rho")
    assert log == pytest.approx([0.5, 1.0, 2.0, 4.0]) and log[0] == 0.5 and log[-1] == 4.0
    spec = sweep.load_spec(write(tmp_path, SMALL))
    assert spec.start_indices() == [-1, 0, 1] and spec.goal_indices() == [-1, 0]
    plans = list(spec.plans())
    assert len(plans) == spec.count() == 2 * 3 * 2 * 2 * 2
    ids = [p.run_id for p in plans]
    assert len(set(ids)) == len(ids)
    assert ids == [p.run_id for p in sweep.load_spec(write(tmp_path, SMALL)).plans()]
    # the random draws: seeded, inside the limits (starts: the middle 90 %)
    lo, hi = np.array([-1.0, 0.0, -np.inf]), np.array([1.0, 2.0, np.inf])
    q = sweep.random_start(lo, hi, sweep._rng(3, "x", 0, 1))
    assert np.array_equal(q, sweep.random_start(lo, hi, sweep._rng(3, "x", 0, 1)))
    assert np.all(q[:2] >= lo[:2] + 0.05 * (hi - lo)[:2]) and -math.pi <= q[2] <= math.pi
    gl, gu = sweep.random_goal(lo, hi, sweep._rng(3, "x", 1, 0), (0.1, 0.3))
    assert np.all(lo[:2] <= gl[:2]) and np.all(gl <= gu) and np.all(gu[:2] <= hi[:2])
    assert np.all((gu - gl)[:2] <= 0.3 * (hi - lo)[:2] + 1e-12)
    assert np.isinf(gl[2]) and np.isinf(gu[2])  # a continuous joint: no goal band


BAD_SPECS = [
    ("robots = ['humanoid']\nspeed = 1\n", TaskError, "unknown key 'speed'"),
    ("robots = ['humanoid']\n[parameters]\nrhoo = 1.0\n", TaskError, "unknown key 'rhoo'"),
    ("robots = ['humanoid']\n[parameters]\nrho = { min = 4, max = 1, num = 3 }\n",
     ParameterError, "min 4 > max 1"),
    ("robots = ['humanoid']\n[parameters]\nnu = { min = 0, max = 1, num = 3, log = true }\n",
     ParameterError, "log range needs min > 0"),
    ("robots = ['humanoid']\n[parameters]\nrho = [1.0, nan]\n", TaskError, "not a finite"),
    ("robots = ['humanoid']\n[parameters]\nkappa = 1.5\n", ParameterError, "(0, 1)"),
    ("robots = ['humanoid']\n[parameters]\nnu = 600\ndt = 0.002\n", ParameterError,
     "nu * dt"),
    ("robots = ['tallos']\n", TaskError, "unknown robot 'tallos'"),
    ("robots = ['humanoid']\nmethods = ['mgddf', 'gdf']\n", TaskError, "'gdf'"),
    ("robots = ['humanoid']\nstarts = 0\ntask_start = false\n", TaskError, "no start"),
    ("methods = ['gddf']\n", TaskError, "no `robots`"),
]


@pytest.mark.parametrize(("text", "error", "words"), BAD_SPECS)
def test_bad_spec_is_one_line_and_exit_2(tmp_path, capsys, text, error, words):
    path = write(tmp_path, text)
    with pytest.raises(error, match=None) as info:
        sweep.load_spec(path)
    assert words in str(info.value)
    assert main(["sweep", str(path), "--out", str(tmp_path / "out"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("mgddf: error:") and words in err and err.count("\n") == 1
    assert not (tmp_path / "out").exists()


def test_missing_dask_names_the_extra(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "dask.distributed", None)
    path = write(tmp_path, "robots = ['humanoid']\n")
    assert main(["sweep", str(path), "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "mgddf_pin[sweep]" in err and err.count("\n") == 1


# ------------------------------------------------------------------------- the sweep
def test_rows_metrics_and_safe_guarantee(tmp_path):
    spec = sweep.load_spec(write(tmp_path, SMALL))
    builds = sweep.BUILDS["count"]
    res = sweep.run_sweep(spec, tmp_path / "out", workers=2, threads=True, progress=False)
    rows = res.rows
    assert res.path == tmp_path / "out" / "results.parquet" and res.path.is_file()
    assert [r["run_id"] for r in rows] == [p.run_id for p in spec.plans()]
    assert set(rows[0]) == set(sweep.COLUMNS)
    assert "band_excess_deg_by_joint" not in rows[0]
    # each worker thread builds each robot once: 2 robots x 2 threads at most, for 48 runs
    assert sweep.BUILDS["count"] - builds <= 4
    ok = [r for r in rows if r["status"] == "ok"]
    assert {r["status"] for r in rows} == {"ok", "conditions_failed"}
    for r in ok:
        assert r["steps"] == 500 and r["max_limit_excess_deg"] == 0.0
        assert r["solver"] == "proxsuite" and r["model"] in ("mgddf_humanoid", "talos")
        assert r["seconds"] > 0 and r["median_step_us"] > 0
        assert (r["worst_joint"] is None) == (r["max_band_excess_deg"] == 0.0)
    # MGDDF-safe: inside the GDDF band in every run whose conditions hold ...
    safe = [r for r in rows if r["method"] == "mgddf-safe"]
    held = [r for r in safe if r["conditions"] == "ok"]
    assert held and all(r["status"] == "ok" and r["max_band_excess_deg"] == 0.0 for r in held)
    # ... and the others are not run but counted, S2 for every rho = 0.5 run
    failed = [r for r in safe if r["conditions"] != "ok"]
    assert all(r["status"] == "conditions_failed" and r["steps"] is None for r in failed)
    assert all("S2" in r["conditions"] for r in failed if r["rho"] == 0.5)
    assert all("condition S" in r["message"] for r in failed)
    assert len(failed) >= 12 and len(held) + len(failed) == 24
    # GDDF leaves the band somewhere (or the sweep would show nothing)
    assert any(r["max_band_excess_deg"] > 0.1 for r in ok if r["method"] == "gddf")
    text = (tmp_path / "out" / "summary.md").read_text()
    assert text == res.summary
    line = next(s for s in text.splitlines() if s.startswith("| mgddf-safe | 24 |"))
    assert f"| {len(failed)} (" in line and "not run" in line and "| 0.0 % (0/" in line
    # a row is the metrics of `mgddf run --json` for the same run
    task_row = next(r for r in rows if r["robot"] == "humanoid" and r["start"] == -1
                    and r["goal"] == -1 and r["method"] == "gddf" and r["rho"] == 2.0)
    _robot, traj = run_embedded(PlannerConfig(dt=0.002,
                                              bounds=sweep.BoundParams("gddf", 2.0)), 1.0, 0.03)
    s = summary(traj)
    scalar = {k for k, v in s.items() if not isinstance(v, dict)} - {"robot"}
    assert scalar <= set(sweep.COLUMNS), scalar - set(sweep.COLUMNS)  # `run --json`, flattened
    assert task_row["relaxed_steps"] == s["relaxed_steps"] == 0
    for key in ("max_band_excess_deg", "max_tracking_error_m", "max_accel"):
        assert task_row[key] == pytest.approx(s[key], rel=1e-9, abs=1e-12)
    worst = max(s["band_excess_deg_by_joint"], key=s["band_excess_deg_by_joint"].get)
    assert task_row["worst_joint"] == worst
    # and one row again from its run id, through the Python API
    r = max((r for r in ok if r["relaxed_steps"] == 0), key=lambda r: r["max_band_excess_deg"])
    _robot, traj = sweep.plan_run(sweep.find_plan(spec, r["run_id"]))
    assert traj.metrics().max_band_excess_deg == pytest.approx(r["max_band_excess_deg"],
                                                               rel=1e-6)


KILL_SPEC = """
robots = ["humanoid"]
methods = ["gddf", "mgddf", "mgddf-safe"]
starts = 2
goals = 1
task_start = true
[parameters]
rho = [1.5, 3.0]
duration = 1.5
[random]                    # starts and goals the arms can follow: no relaxed step
start_margin = 0.3
goal_width = [0.7, 1.0]
"""


def table_difference(a: list[dict], b: list[dict]) -> str | None:
    """The first difference of two tables but for the timing columns (None: the same); floats
    to 1e-9 (ProxSuite's results vary in the last bits with the memory alignment of its
    inputs, so two runs agree to ~1e-12 only)."""
    a, b = strip_timing(a), strip_timing(b)
    if [r["run_id"] for r in a] != [r["run_id"] for r in b]:
        return "run ids differ"
    for ra, rb in zip(a, b, strict=True):
        for k, va in ra.items():
            vb = rb[k]
            if isinstance(va, float) and isinstance(vb, float):
                if not math.isclose(va, vb, rel_tol=1e-9, abs_tol=1e-12):
                    return f"{ra['run_id']} {k}: {va!r} != {vb!r}"
            elif k == "urdf" and isinstance(va, str) and isinstance(vb, str):
                # a subprocess may import the checkout, this process the installed package
                if Path(va).name != Path(vb).name:
                    return f"{ra['run_id']} {k}: {va!r} != {vb!r}"
            elif va != vb:
                return f"{ra['run_id']} {k}: {va!r} != {vb!r}"
    return None


def same_tables(a: list[dict], b: list[dict]) -> bool:
    return table_difference(a, b) is None


def test_killed_sweep_resumes_to_the_same_table(tmp_path):
    spec_path = write(tmp_path, KILL_SPEC)
    spec = sweep.load_spec(spec_path)
    total = spec.count()
    assert total == 18
    out = tmp_path / "killed"
    # the process path: `mgddf sweep` with one worker process, killed once rows are on disk
    proc = subprocess.Popen(
        [sys.executable, "-m", "mgddf_pin.commands.cli", "sweep", str(spec_path), "--out", str(out),
         "--workers", "1", "--batch", "2", "--no-progress"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True, cwd=ROOT)
    try:
        deadline = time.monotonic() + 90
        while not list(out.glob("parts/part-*.parquet")):
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline, "no results after 90 s"
            time.sleep(0.02)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the sweep and its worker processes
        proc.wait()
        proc.stderr.close()
    store = sweep.ResultStore(out)
    written = len(store.read())
    assert 0 < written < total and not (out / "results.parquet").exists()
    # rerun without --resume: refused; with it: only the missing runs
    assert main(["sweep", str(spec_path), "--out", str(out), "--no-progress"]) == 2
    resumed = sweep.run_sweep(spec, out, resume=True, workers=2, threads=True, progress=False)
    assert resumed.skipped == written and resumed.done == total - written
    fresh = sweep.run_sweep(spec, tmp_path / "fresh", workers=2, threads=True, progress=False)
    assert len(fresh.rows) == len(resumed.rows) == total
    assert all(r["relaxed_steps"] == 0 for r in fresh.rows)
    assert table_difference(resumed.rows, fresh.rows) is None, table_difference(
        resumed.rows, fresh.rows)
    assert table_difference(sweep.read_results(out), fresh.rows) is None


def test_scheduler_address_csv_and_resume_of_a_finished_sweep(tmp_path, capsys):
    from dask.distributed import LocalCluster

    spec_path = write(tmp_path, "robots = ['humanoid']\nmethods = ['mgddf']\n"
                                "[parameters]\nrho = [2.0, 3.0]\nduration = 0.5\n")
    out = tmp_path / "csv"
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                      dashboard_address=None) as cluster:
        argv = ["sweep", str(spec_path), "--out", str(out), "--scheduler",
                cluster.scheduler_address, "--format", "csv", "--no-progress"]
        assert main(argv) == 0
        text = capsys.readouterr().out
        assert "| mgddf | 2 | 2 |" in text and "2 runs in" in text
        rows = sweep.read_results(out)
        assert [r["rho"] for r in rows] == [2.0, 3.0] and rows[0]["steps"] == 500
        assert main(argv + ["--resume"]) == 0
        assert "0 runs in" in capsys.readouterr().out
    assert main(["sweep", str(spec_path), "--out", str(out), "--workers", "1", "--scheduler",
                 "tcp://x:1"]) == 2
    assert capsys.readouterr().err.count("\n") == 1


def test_csv_store_survives_a_cut_line(tmp_path):
    store = sweep.ResultStore(tmp_path, "csv")
    row = dict.fromkeys(sweep.COLUMNS)
    row.update(run_id="a", robot="r", start=0, goal=0, seed=1, method="gddf", rho=1.5,
               status="ok", max_band_excess_deg=0.25)
    store.add(row)
    store.flush()
    with (tmp_path / "parts" / "rows.csv").open("a") as f:
        f.write("b,r,0,0,1,gd")  # a write cut off by a kill
    assert [r["run_id"] for r in store.read()] == ["a"]
    store.add({**row, "run_id": "c"})
    store.flush()
    rows = sweep.ResultStore(tmp_path).read()
    assert [r["run_id"] for r in rows] == ["a", "c"]
    assert rows[0]["rho"] == 1.5 and rows[0]["start"] == 0 and rows[0]["message"] is None
