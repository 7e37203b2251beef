"""The rough edges of issue 28 (item 5), each as a new user meets it: a browser that cannot be
opened, ``--help`` on every script, a mistyped flag, close names, a missing URDF, a CSV given
to ``replay``, Ctrl-C in a sweep. Real subprocesses where the behaviour is the process's."""

from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import fuzzio
import pytest

from mgddf_pin.checks.names import close_matches, close_names
from mgddf_pin.commands.cli import main
from mgddf_pin.model import presets as erd

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = sorted((ROOT / "scripts").glob("*.py"))
URDF = ROOT / "robots" / "humanoid_upper_body.urdf"


def _cli(args: list[str], cwd: Path, env: dict | None = None, timeout: float = 120):
    return subprocess.run([sys.executable, "-m", "mgddf_pin.commands.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout,
                          env=env or os.environ.copy(), stdin=subprocess.DEVNULL)


@pytest.fixture()
def record(tmp_path) -> Path:
    fuzzio.write_npz(tmp_path / "r.npz", fuzzio.base_record())
    return tmp_path / "r.npz"


def _no_display() -> dict:
    env = {k: v for k, v in os.environ.items()
           if k not in ("DISPLAY", "WAYLAND_DISPLAY", "BROWSER")}
    env["PATH"] = "/usr/bin:/bin"  # no console browser either (w3m, lynx, ...) on CI
    return env


def test_replay_open_without_a_browser_is_one_line(record):
    env = _no_display()
    if any(Path(d, b).exists() for d in ("/usr/bin", "/bin")
           for b in ("www-browser", "links", "elinks", "lynx", "w3m")):
        pytest.skip("a console browser is installed: webbrowser would start it")
    env["PATH"] = f"{Path(sys.executable).parent}:{env['PATH']}"
    res = _cli(["replay", str(record), "--open"], record.parent, env)
    assert res.returncode == 2, res.stderr
    assert res.stderr.count("\n") == 1 and "no browser can be started here" in res.stderr


def test_replay_open_gives_up_when_no_browser_connects(record):
    env = _no_display()
    env["BROWSER"] = "/bin/true"  # "opens" the page, and nothing ever connects
    res = _cli(["replay", str(record), "--open", "--connect-timeout", "2"], record.parent, env)
    assert res.returncode == 2, res.stderr
    assert res.stderr.count("\n") == 1 and "no browser connected" in res.stderr


@pytest.mark.parametrize("script", SCRIPTS, ids=[s.name for s in SCRIPTS])
def test_every_script_has_help_and_help_writes_nothing(script):
    before = hashlib.sha256(URDF.read_bytes()).hexdigest(), URDF.stat().st_mtime_ns
    res = subprocess.run([sys.executable, str(script), "--help"], capture_output=True,
                         text=True, timeout=120, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    assert res.stdout.startswith("usage:") and "wrote" not in res.stdout
    assert (hashlib.sha256(URDF.read_bytes()).hexdigest(), URDF.stat().st_mtime_ns) == before


def test_make_humanoid_urdf_check_says_the_committed_file_is_current():
    res = subprocess.run([sys.executable, str(ROOT / "scripts" / "make_humanoid_urdf.py"),
                          "--check"], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and "up to date" in res.stdout


def test_a_mistyped_flag_gets_its_close_flag(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["run", "--kapa", "0.8"])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and err.count("\n") == 1
    assert err.startswith("mgddf run: error: unrecognized arguments: --kapa")
    assert "did you mean --kappa?" in err
    with pytest.raises(SystemExit):
        main(["run", "--timestep", "1"])  # a flag of `sim`, far from every flag of `run`
    assert "did you mean" not in capsys.readouterr().err


def test_close_names_are_close_and_distinct():
    assert close_matches("baxtr", ["baxter", "baxter", "bolt", "xarm7"]) == ["baxter"]
    assert close_names("qqq", ["left_w0", "left_w1"], "frames") == \
        "none of the 2 frames is close"
    with pytest.raises(Exception, match="close names: baxter; or") as exc:
        erd.resolve("baxtr")
    assert str(exc.value).split("close names:")[1].count("baxter") == 1


def test_a_missing_urdf_is_named_first(capsys):
    assert main(["run", "--urdf", "missing.urdf"]) == 2
    err = capsys.readouterr().err
    assert err == "mgddf: error: URDF file 'missing.urdf' does not exist; check the path\n"


def test_a_csv_given_to_replay_is_one_line(record, capsys):
    assert main(["export", str(record), "--out", str(record.with_suffix(".csv"))]) == 0
    capsys.readouterr()
    assert main(["replay", str(record.with_suffix(".csv")), "--html", "x.html"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not a readable mgddf trajectory file" in err
    assert "pickle" not in err


def _default_sigint() -> None:
    """The child as a terminal starts it: SIGINT not ignored (a shell's background job, e.g.
    ``pytest &``, passes SIGINT ignored to its children)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_ctrl_c_in_a_sweep_is_one_line(tmp_path):
    """SIGINT to the whole process group (what a terminal's Ctrl-C does) once the worker
    processes run: one line, exit 130, no worker traceback."""
    pytest.importorskip("dask.distributed")
    (tmp_path / "s.toml").write_text(fuzzio.SWEEP_SMALL.replace("starts = 0", "starts = 40")
                                     .replace("duration = 0.02", "duration = 1.0")
                                     .format(extra=""))  # 40 runs: the interrupt comes first
    proc = subprocess.Popen([sys.executable, "-m", "mgddf_pin.commands.cli", "sweep", "s.toml",
                             "--out",
                             "out", "--workers", "2", "--batch", "1", "--no-progress"],
                            cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True, start_new_session=True, preexec_fn=_default_sigint)
    try:
        deadline = time.monotonic() + 120
        while not list((tmp_path / "out").glob("parts/*")):  # the workers run
            assert proc.poll() is None, proc.stderr.read()
            assert time.monotonic() < deadline, "no result after 120 s"
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGINT)
        err = proc.communicate(timeout=120)[1]
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, err
    assert err.count("\n") == 1 and err.startswith("mgddf: interrupted:"), err
