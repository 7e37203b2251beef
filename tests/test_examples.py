"""The examples (``examples/*.py``) and every Python block of the README and the docs run on
their own, as written, in a fresh process and an empty directory."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = sorted((ROOT / "examples").glob("*.py"))
# what each example must print (a figure that shows it did its job)
PRINTS = {
    "own_loop.py": r"URDF-limit excess 0 deg",
    "task_on_talos.py": r"talos: 6000 steps, URDF-limit excess 0\.0 deg",
    "mujoco_closed_loop.py": r"simulated: URDF-limit excess 0\.0 deg",
    "export_ros2.py": r"'/joint_states': 1001",
    "small_sweep.py": r"\| method \|",
}
BLOCK = re.compile(r"^```python\n(.*?)^```", re.S | re.M)


def _run(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *args], cwd=cwd, capture_output=True, text=True,
                          timeout=600)


def test_every_example_is_listed():
    assert {p.name for p in EXAMPLES} == set(PRINTS)


@pytest.mark.parametrize("example", EXAMPLES, ids=lambda p: p.name)
def test_example_runs(example, tmp_path):
    res = _run([str(example)], tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    assert re.search(PRINTS[example.name], res.stdout), res.stdout[-2000:]


def _blocks() -> list[tuple[str, str]]:
    found = []
    for page in [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]:
        for i, m in enumerate(BLOCK.finditer(page.read_text())):
            found.append((f"{page.relative_to(ROOT)}#{i + 1}", m.group(1)))
    return found


@pytest.mark.parametrize("name,code", _blocks(), ids=[n for n, _ in _blocks()])
def test_python_block_runs_on_its_own(name, code, tmp_path):
    script = tmp_path / "block.py"
    script.write_text(code)
    res = _run([str(script)], tmp_path)
    assert res.returncode == 0, f"{name}:\n{res.stderr[-2000:]}"
