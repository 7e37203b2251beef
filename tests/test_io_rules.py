"""The rules of issue 27 and the command-level metrics of issue 26 (item 6), one reader each:
the output check, the record reader, the count limits, strict JSON, the URDF numbers, the exit
code of a run that crossed a hard limit, and ``--resume`` of lost sweep runs. Real files, real
runs (short), real MuJoCo and Dask."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import fuzzio
import numpy as np
import pytest

from mgddf_pin.checks import counts
from mgddf_pin.checks.outputs import check_npz_output, check_output
from mgddf_pin.commands.cli import main
from mgddf_pin.commands.cliargs import dumps_json
from mgddf_pin.exceptions import MGDDFError, OutputError, ParameterError, RecordError
from mgddf_pin.io.record import Trajectory, limit_crossing, read_record

ROOT = Path(__file__).resolve().parents[1]
CONTROL_LOOP = ROOT / "scripts" / "control_loop.py"


# ----------------------------------------------------------------------------- outputs
def test_output_check_refuses_what_cannot_be_written(tmp_path):
    (tmp_path / "d").mkdir()
    (tmp_path / "f").write_text("x")
    for path, words in ((tmp_path / "no" / "x.npz", "does not exist"),
                        (tmp_path / "d", "is a folder"), ("/proc/x.npz", "/proc"),
                        ("", "empty"), (tmp_path / "f" / "x.npz", "not a folder"),
                        (tmp_path / ("x" * 300), "long")):
        with pytest.raises(OutputError, match=words):
            check_output(path, "--out")
    with pytest.raises(OutputError, match="is a folder"):
        check_npz_output(tmp_path / "d", "--out")  # not d.npz beside the folder
    assert check_output(tmp_path / "f", "--out") == tmp_path / "f"  # a file is replaced
    assert check_npz_output(tmp_path / "run", "--out") == tmp_path / "run.npz"
    # folders: an existing file refused; no parents made; the probe leaves nothing behind
    with pytest.raises(OutputError, match="not a folder"):
        check_output(tmp_path / "f", "--out", folder=True)
    with pytest.raises(OutputError, match="does not exist"):
        check_output(tmp_path / "a" / "b", "--out", folder=True)
    assert not (tmp_path / "a").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d", "f"]


def test_outputs_are_checked_before_the_run(tmp_path, capsys):
    """A bad --html fails before the plan (no --out written either) in one line."""
    code = main(["run", "--duration", "0.02", "--out", str(tmp_path / "r.npz"), "--html",
                 str(tmp_path / "no" / "x.html")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "--html" in err
    assert not (tmp_path / "r.npz").exists()


# ----------------------------------------------------------------------------- records
@pytest.fixture(scope="module")
def record_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("rec") / "r.npz"
    fuzzio.write_npz(path, fuzzio.base_record())
    return path


def test_a_record_round_trips(record_file, tmp_path):
    traj = Trajectory.load(record_file)
    out = traj.save(tmp_path / "again")
    assert out == tmp_path / "again.npz"
    back = Trajectory.load(out)
    assert np.array_equal(back.q, traj.q) and back.meta == traj.meta
    assert back.joint_names == traj.joint_names and back.relaxed.dtype == bool


@pytest.mark.parametrize("mutation, words", [
    ("meta_list", "JSON list"), ("q_1d", "'q' has shape"), ("q_complex", "'q' has dtype"),
    ("q_strings", "'q' has dtype"), ("q_transposed", "'q' has shape"),
    ("q_empty", "'q' has shape"), ("q_inf", "'q' is not finite"), ("t_nan", "'t' is not"),
    ("t_backwards", "does not increase"), ("t_short", "has shape"),
    ("p_des_shape", "'p_des' has shape"), ("p_act_nan", "'p_act' is not finite"),
    ("joint_names_short", "has shape"), ("claims_1e12_rows", "claims shape"),
    ("claims_negative", "claims shape|malformed"), ("object_dtype", "dtype|malformed"),
    ("bad_npy_header", "malformed"), ("truncated", "not a readable"),
    ("not_a_zip", "not a readable"), ("zip_bomb", "'q' has shape"),
    ("a_folder", "is a folder"), ("q_missing", "no array 'q'"),
])
def test_a_malformed_record_is_refused_naming_the_array(mutation, words, tmp_path):
    fuzzio.RECORD_MUTATIONS[mutation](tmp_path)
    with pytest.raises(RecordError, match=words):
        read_record(tmp_path / "r.npz")


def test_the_reader_checks_sizes_before_reading(tmp_path):
    """A member whose header claims more than its zip entry holds is refused from the headers
    (a 1e12-row claim in a file of a few kB), and so is a record over the size limit."""
    fuzzio.RECORD_MUTATIONS["claims_1e12_rows"](tmp_path)
    assert (tmp_path / "r.npz").stat().st_size < 1e6
    with pytest.raises(RecordError, match="112000000000000 bytes"):
        read_record(tmp_path / "r.npz")
    with zipfile.ZipFile(tmp_path / "r.npz") as z:
        assert z.getinfo("q.npy").file_size < 200


# ----------------------------------------------------------------------------- counts, JSON
def test_counts_have_stated_limits():
    with pytest.raises(ParameterError, match="more than the limit"):
        counts.check_count("x", math.nan, 10, "fix")
    with pytest.raises(ParameterError, match="1e\\+09.*limit of 1e\\+08"):
        counts.check_count("steps", 1e9, counts.MAX_STEPS, "fix")
    assert counts.check_count("x", 10, 10, "fix") == 10
    assert counts.max_workers() >= 8


def test_json_is_strict_with_null_for_non_finite():
    text = dumps_json({"a": math.inf, "b": [np.float64("nan"), 1.5], "c": np.int64(3)})
    assert json.loads(text) == {"a": None, "b": [None, 1.5], "c": 3}
    assert "Infinity" not in text and "NaN" not in text


# ----------------------------------------------------------------------------- hard limits
def test_limit_crossing_measured_on_the_state(record_file):
    traj = Trajectory.load(record_file)
    assert limit_crossing(traj) is None
    j = 3
    q = traj.q.copy()
    q[5:, j] = traj.q_max[j] + 1e-3
    crossed = Trajectory(**{**traj.__dict__, "q": q})
    line = limit_crossing(crossed)
    assert f"joint {traj.joint_names[j]} passed its upper URDF position limit" in line
    assert f"t = {traj.t[5]:.4g} s" in line and "0.001 rad" in line
    # the velocity of the state, (q_{k+1} - q_k) / dt, not the command
    v = traj.q.copy()
    v[6:, 0] += 0.01  # a jump of 10 mm in one 1 ms step: 10 rad/s
    line = limit_crossing(Trajectory(**{**traj.__dict__, "q": v}))
    assert "velocity limit" in line and traj.joint_names[0] in line
    # collision: d_s with collision on
    meta = {**traj.meta, "collision": True, "security_distance": 0.01,
            "min_collision_distance_m": 0.005, "min_collision_pair": "a|b",
            "min_collision_time_s": 0.25, "start_collision_distance_m": 0.05}
    line = limit_crossing(Trajectory(**{**traj.__dict__, "meta": meta}))
    assert "collision pair a|b came to 5 mm at t = 0.25 s, 5 mm inside" in line
    meta["collision"] = False
    assert limit_crossing(Trajectory(**{**traj.__dict__, "meta": meta})) is None


def test_run_json_has_the_new_figures(capsys):
    assert main(["run", "--duration", "0.05", "--json"]) == 0
    s = fuzzio.strict_json(capsys.readouterr().out)
    assert s["max_step_us"] >= s["p99_step_us"] >= s["median_step_us"] > 0
    assert s["limit_conflicts"] == 0
    assert s["min_collision_margin_m"] == pytest.approx(
        s["min_collision_distance_m"] - 0.01)


sim = pytest.importorskip("mujoco") and __import__("mgddf_pin.loops.sim", fromlist=["sim"])


def test_sim_push_beyond_effort_warns_and_exits_1(capsys):
    """100 N m on a 10 N m wrist: one warning line, the joint is thrown past its limit, and
    the run exits 1 with one line naming the limit, the joint and the time."""
    with pytest.warns(sim.EffortWarning, match="10 times its actuator limit") as warned:
        code = main(["sim", "--duration", "0.3", "--push", "0.05:L_wrist_roll:100:0.05",
                     "--json"])
    assert len(warned) == 1
    cap = capsys.readouterr()
    lines = cap.err.strip().splitlines()
    assert code == 1 and len(lines) == 1, cap.err
    assert lines[0].startswith("mgddf: limit crossed: joint L_wrist_roll passed")
    s = fuzzio.strict_json(cap.out)
    assert s["max_velocity_excess_rad_s"] > 1


def test_sim_accelerations_are_the_executed_ones():
    from mgddf_pin.io.taskfile import DEFAULT_TASK, load_task

    task = load_task(DEFAULT_TASK)
    task.trajectory.duration = 0.5
    cfg = task.planner_config()
    run = sim.simulate(task, cfg.__class__(**{**cfg.__dict__, "accel_max": 5.0}))
    m = run.metrics()
    executed = np.abs(np.diff(run.qvel, axis=0)).max() / 1e-3
    assert m["max_accel"] == pytest.approx(executed)
    assert m["max_accel_excess"] == pytest.approx(max(executed - 5.0, 0.0))
    assert m["max_command_accel"] != m["max_accel"]  # two figures, measured apart


# ----------------------------------------------------------------------------- control loop
def test_control_loop_plant_overshoots_a_step():
    """The plant's velocity step response peaks at 1 + exp(-pi zeta / sqrt(1 - zeta^2)) below
    zeta = 1 and never passes the command at zeta >= 1."""
    sys.path.insert(0, str(ROOT / "scripts"))
    try:
        import control_loop
    finally:
        sys.path.pop(0)
    for zeta in (0.2, 0.5, 0.7, 1.0, 1.5):
        p = control_loop.Plant(np.zeros(1), 1e-4, 0.01, zeta)
        peak = 0.0
        for _ in range(5000):
            p.step(np.ones(1))
            peak = max(peak, float(p.v[0]))
        want = 1 + math.exp(-math.pi * zeta / math.sqrt(1 - zeta ** 2)) if zeta < 1 else 1.0
        assert peak == pytest.approx(want, abs=2e-3), zeta
        assert p.v[0] == pytest.approx(1.0, abs=1e-3)


def test_control_loop_velocity_excess_can_fail():
    def run(*a):
        res = subprocess.run([sys.executable, str(CONTROL_LOOP), "--duration", "0.2", *a,
                              "--json"], capture_output=True, text=True, timeout=300)
        assert res.returncode == 0, res.stderr
        return json.loads(res.stdout)["max_velocity_excess"]

    assert run("--lag", "0.01", "--damping-ratio", "0.2") > 0.1  # the servo overshoots
    assert run("--lag", "0.01", "--damping-ratio", "1.0") == 0.0
    assert run() == 0.0  # the ideal actuator executes the command


# ----------------------------------------------------------------------------- sweep
def test_resume_retries_a_lost_run(tmp_path):
    pytest.importorskip("dask.distributed")
    from mgddf_pin.commands import sweep

    spec_path = tmp_path / "s.toml"
    spec_path.write_text(fuzzio.SWEEP_SMALL.format(extra="kappa = [0.8, 0.9]"))
    spec = sweep.load_spec(spec_path)
    plans = list(spec.plans())
    assert len(plans) == 2
    out = tmp_path / "out"
    out.mkdir()
    store = sweep.ResultStore(out)
    lost = dict.fromkeys(sweep.COLUMNS)
    lost.update(plans[0].row(), status=sweep.LOST, message="KilledWorker: lost")
    store.add(lost)
    store.add(sweep.execute(plans[1]))
    store.flush()
    res = sweep.run_sweep(spec, out, resume=True, workers=1, threads=True, progress=False)
    assert res.skipped == 1 and res.done == 1
    assert sorted(r["status"] for r in res.rows) == ["ok", "ok"]
    assert [r["status"] for r in sweep.ResultStore(out).read()] == ["ok", "ok"]


def test_every_new_error_is_an_mgddf_error():
    assert issubclass(OutputError, MGDDFError) and issubclass(RecordError, MGDDFError)
    assert os.path.exists(fuzzio.URDF)


# ----------------------------------------------------------------------------- properties
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from mgddf_pin.io.record import RECORD_LAYOUT  # noqa: E402

_DTYPES = ["<f8", "<f4", "<i8", "|u1", "|b1", "<c16", "<U8", "|S4", "<M8[s]"]


@settings(max_examples=30, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(name=st.sampled_from(sorted(RECORD_LAYOUT)),
       shape=st.lists(st.integers(0, 30), max_size=4), dtype=st.sampled_from(_DTYPES),
       fill=st.sampled_from([0.0, 1.0, float("nan"), float("inf"), -1e300]))
def test_any_damaged_array_is_loaded_right_or_refused(tmp_path, name, shape, dtype, fill):
    """One array of a real record replaced by one of any shape, dtype and value: the reader
    returns arrays of the layout's shapes, finite where they must be, or raises RecordError;
    never another exception."""
    arrays = fuzzio.base_record()
    try:
        with np.errstate(invalid="ignore", over="ignore"):
            arrays[name] = np.full(shape, fill).astype(dtype) if name != "meta" else \
                np.array(str(fill))
    except (ValueError, TypeError, OverflowError):
        arrays[name] = np.zeros(shape, dtype)
    path = tmp_path / f"{name}.npz"
    fuzzio.write_npz(path, arrays)
    try:
        a, names, meta = read_record(path)
    except RecordError:
        return
    S, n = len(a["t"]), len(names)
    assert a["q"].shape == (S, n) and a["qd"].shape == (S - 1, n)
    assert np.isfinite(a["q"]).all() and (np.diff(a["t"]) > 0).all()
    assert isinstance(meta, dict)


@settings(max_examples=100, deadline=None, derandomize=True)
@given(st.recursive(st.floats() | st.integers() | st.text(max_size=5) | st.none(),
                    lambda c: st.lists(c, max_size=4)
                    | st.dictionaries(st.text(max_size=4), c, max_size=4), max_leaves=20))
def test_json_is_always_strict(value):
    text = dumps_json(value)
    fuzzio.strict_json(text)  # no NaN, Infinity
