"""`mgddf run`: JSON keys, and one-line errors with exit code 2 for bad values."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from mgddf_pin.commands.cli import main

RUN_KEYS = {
    "robot", "urdf", "left_frame", "right_frame", "method", "scheme", "steps",
    "max_limit_excess_deg", "max_band_excess_deg", "band_excess_deg_by_joint",
    "max_tracking_error_m", "rms_tracking_error_m", "relaxed_steps", "median_step_us",
}


def test_run_json_has_the_documented_keys(capsys):
    assert main(["run", "--json", "--duration", "0.3", "--scheme", "mke"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert RUN_KEYS <= set(out)
    assert out["steps"] == 300 and out["scheme"] == "mke" and out["method"] == "mgddf"
    assert len(out["band_excess_deg_by_joint"]) == 14
    assert out["max_limit_excess_deg"] == 0.0 and isinstance(out["relaxed_steps"], int)


def test_run_human_summary_and_out_file(capsys, tmp_path):
    out = tmp_path / "t.npz"
    assert main(["run", "--duration", "0.2", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "URDF-limit excess" in text and "median step" in text
    assert out.is_file()


def _exit_code(argv: list[str]) -> int:
    """``main(argv)``'s exit code, whether it returns it or argparse raises SystemExit."""
    try:
        return main(argv)
    except SystemExit as exc:
        return int(exc.code)


@pytest.mark.parametrize(
    "args, word",
    [
        (["--kappa", "1.5"], "kappa"),
        (["--kappa", "0"], "kappa"),
        (["--dt", "0.6"], "nu * dt"),
        (["--N", "0"], "N"),
        (["--rho", "-1"], "rho"),
        (["--dt", "nan"], "dt"),
        (["--kappa", "abc"], "kappa"),
        (["--scheme", "xyz"], "scheme"),
        (["--method", "xyz"], "method"),
        (["--solver", "xyz"], "solver"),
    ],
)
def test_bad_values_exit_2_with_one_line(capsys, args, word):
    code = _exit_code(["run", "--duration", "0.05", *args])
    err = capsys.readouterr().err
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert word in lines[0]


def test_console_script_exit_code_and_no_traceback():
    proc = subprocess.run([sys.executable, "-m", "mgddf_pin.commands.cli", "run", "--kappa", "1.5"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and proc.stderr.count("\n") == 1


@pytest.mark.parametrize(
    "argv, word",
    [
        (["run", "--duration", "0.0004"], "shorter than one step"),
        (["run", "--method", "mgddf-safe", "--N", "20", "--duration", "2",
          "--posture", "L_shoulder_roll=1.74"], "L_shoulder_roll"),
        (["compare", "--methods", ",", "--out", "unused"], "--methods"),
        (["bench", "--duration", "inf"], "--duration"),
        (["replay", "not_a_trajectory.npy"], "not_a_trajectory.npy"),
    ],
)
def test_more_bad_input_exits_2_with_one_line(capsys, tmp_path, monkeypatch, argv, word):
    monkeypatch.chdir(tmp_path)
    if argv[0] == "replay":
        import numpy as np

        np.save(tmp_path / "not_a_trajectory.npy", np.zeros(3))
    code = _exit_code(argv)
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1, err
    assert word in err


def test_run_interpreted_gives_the_fused_runs_trajectory(capsys, tmp_path):
    """``--interpreted`` switches the fused step off; the trajectory is the same."""
    import numpy as np

    trajs = []
    for extra in ([], ["--interpreted"]):
        out = tmp_path / f"t{len(extra)}.npz"
        assert main(["run", "--duration", "0.5", "--solver", "daqp", "--out", str(out),
                     *extra]) == 0
        with np.load(out) as z:
            trajs.append(z["qd"].copy())
    capsys.readouterr()
    assert trajs[0].shape == (500, 14) and np.abs(trajs[0]).max() > 0
    assert np.array_equal(trajs[0], trajs[1])
