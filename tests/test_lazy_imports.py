"""What a command loads before it refuses its input: ``import mgddf_pin`` loads no numba, and
``mgddf`` refuses a bad record, export, sweep spec or task without loading the compiled step
(each refusal was ~2.5 s of imports; the I/O fuzz runs 73 of them); a bad planner parameter
likewise. Each check runs in a fresh
interpreter, since this one has the step loaded."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

import mgddf_pin

HEAVY = ("numba", "mgddf_pin.maths.kernels", "mgddf_pin.step.controller")


def _loaded_after(code: str, cwd: Path) -> dict:
    probe = (f"import json, sys\n{code}\n"
             f"print(json.dumps({{m: m in sys.modules for m in {HEAVY!r}}}))")
    done = subprocess.run([sys.executable, "-c", probe], cwd=cwd, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.splitlines()[-1])


def test_import_mgddf_pin_loads_no_compiled_code(tmp_path):
    assert not any(_loaded_after("import mgddf_pin", tmp_path).values())


@pytest.mark.parametrize("argv", [
    ["replay", "missing.npz"],
    ["export", "missing.npz", "--out", "out.csv"],
    ["sweep", "missing.toml", "--out", "out"],
    ["run", "missing.toml"],
    ["run", "--robot", "no_such_robot"],
    ["run", "--out", "/nonexistent/dir/x.npz"],
    ["run", "--scheme", "nope"],  # the planner's parameters (PlannerConfig.validate)
    ["run", "--gain", "-1"],
    ["run", "--dt", "0"],
    ["run", "--duration", "1e6"],  # 1e9 steps: over MAX_STEPS
    ["sim", "--timestep", "1e-9"],  # the simulation's flags (loops.sim_settings)
    ["sim", "--out", "/nonexistent/dir/x.npz"],
])
def test_a_refusal_loads_no_compiled_step(argv, tmp_path):
    code = ("import contextlib, io\nfrom mgddf_pin.commands.cli import main\n"
            "err = io.StringIO()\n"
            "with contextlib.redirect_stderr(err):\n"
            f"    rc = main({argv!r})\n"
            "assert rc == 2 and err.getvalue().startswith('mgddf: error: '), (rc, err.getvalue())")
    loaded = _loaded_after(code, tmp_path)
    assert not any(loaded.values()), loaded


def test_every_public_name_resolves():
    for name in mgddf_pin.__all__:
        assert getattr(mgddf_pin, name) is not None, name
    assert mgddf_pin.Controller.__module__ == "mgddf_pin.step.controller"
    assert set(mgddf_pin.__all__) <= set(dir(mgddf_pin))
    with pytest.raises(AttributeError, match="no_such_name"):
        mgddf_pin.no_such_name  # noqa: B018
