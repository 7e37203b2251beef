"""numba's on-disk cache kept in step with the sources (mgddf_pin.maths.jit_cache): a kernel whose
own module is unchanged but which reads a constant of another module that changed."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from mgddf_pin.maths.jit_cache import STAMP, clear_stale

_CONST = "K = {}\n"
_KERNEL = """from numba import njit

from .const import K


@njit(cache=True)
def read():
    return K
"""
_RUN = """import sys
from pathlib import Path
sys.path.insert(0, sys.argv[1])
if sys.argv[2] == "guard":
    from mgddf_pin.maths.jit_cache import clear_stale
    clear_stale(Path(sys.argv[1]) / "pkg")
from pkg.kernel import read
print(read())
"""


def _package(root: Path, k: int) -> Path:
    pkg = root / "pkg"
    pkg.mkdir(exist_ok=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "const.py").write_text(_CONST.format(k))
    (pkg / "kernel.py").write_text(_KERNEL)
    return pkg


def _read(root: Path, mode: str) -> int:
    script = root / "run.py"
    script.write_text(_RUN)
    out = subprocess.run([sys.executable, str(script), str(root), mode], capture_output=True,
                         text=True, timeout=300, check=True)
    return int(out.stdout.split()[-1])


def test_a_changed_constant_reaches_the_cached_kernel(tmp_path):
    """numba alone keeps the old constant (the kernel's own file did not change): the case
    this guards against. With clear_stale first, the kernel reads the new one."""
    bare, guarded = tmp_path / "bare", tmp_path / "guarded"
    for root, mode in ((bare, "bare"), (guarded, "guard")):
        root.mkdir()
        _package(root, 1)
        assert _read(root, mode) == 1
        (root / "pkg" / "const.py").write_text(_CONST.format(2))
    assert _read(bare, "bare") == 1  # numba's stale kernel (if this fails, numba now checks)
    assert _read(guarded, "guard") == 2


def test_clear_stale_deletes_only_when_the_sources_change(tmp_path):
    pkg = _package(tmp_path, 1)
    cached = [pkg / "__pycache__" / "kernel.read-5.py311.nbi",
              pkg / "__pycache__" / "kernel.read-5.py311.1.nbc"]
    for f in cached:
        f.parent.mkdir(exist_ok=True)
        f.write_bytes(b"x")
    assert clear_stale(pkg) == 2  # no stamp yet: whatever is cached may be stale
    assert (pkg / "__pycache__" / STAMP).is_file()
    for f in cached:
        f.write_bytes(b"x")
    assert clear_stale(pkg) == 0  # the same sources: the cache is kept
    assert all(f.exists() for f in cached)
    (pkg / "const.py").write_text(_CONST.format(3))
    assert clear_stale(pkg) == 2
    assert not any(f.exists() for f in cached)


def test_an_edit_outside_the_kernels_parts_keeps_the_cache(tmp_path):
    pkg = _package(tmp_path, 1)
    (pkg / "commands.py").write_text("X = 1\n")
    parts = ("const.py", "kernel.py")
    cached = pkg / "__pycache__" / "kernel.read-5.py311.nbi"
    cached.parent.mkdir(exist_ok=True)
    cached.write_bytes(b"x")
    assert clear_stale(pkg, parts) == 1
    cached.write_bytes(b"x")
    (pkg / "commands.py").write_text("X = 2\n")  # a layer no kernel reads
    assert clear_stale(pkg, parts) == 0 and cached.exists()
    (pkg / "const.py").write_text(_CONST.format(5))
    assert clear_stale(pkg, parts) == 1 and not cached.exists()


def test_a_child_started_in_the_repository_runs_the_installed_package():
    """A `python -c` (or `python -m mgddf_pin...`) started from the repository imports the
    package the tests import, not the source tree beside it: after a plain `pip install .`
    (CI) the source tree has no compiled kernels, and each such child compiled them all again
    (``PYTHONSAFEPATH`` in ``tests/conftest.py``)."""
    import mgddf_pin

    root = Path(__file__).resolve().parents[1]
    child = subprocess.run([sys.executable, "-c", "import mgddf_pin; print(mgddf_pin.__file__)"],
                           cwd=root, capture_output=True, text=True, timeout=120)
    assert child.returncode == 0, child.stderr
    assert Path(child.stdout.strip()).resolve() == Path(mgddf_pin.__file__).resolve()


_SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"
_IMPORTING = sorted(p.name for p in _SCRIPTS.glob("*.py")
                    if re.search(r"^(from|import) mgddf_pin", p.read_text(), re.M))
_RUN_SCRIPT = """import runpy, sys
script = sys.argv[1]
sys.path.insert(0, str(__import__("pathlib").Path(script).parent))  # as `python script` does
sys.argv = [script, "--help"]
try:
    runpy.run_path(script, run_name="__main__")
except SystemExit:
    pass
print(sys.modules["mgddf_pin"].__file__)
"""


@pytest.mark.parametrize("name", _IMPORTING)
def test_a_script_of_a_checkout_runs_the_installed_package(name, tmp_path):
    """A script of ``scripts/`` run from a checkout (``python scripts/x.py``) imports the
    installed package when there is one, not the checkout's copy: after a plain ``pip
    install .`` the checkout has no compiled kernels, and a script that put it first compiled
    them all (the control loop's test ran past its timeout so on CI). The script is copied
    into a checkout whose ``mgddf_pin`` is a stub that refuses to be imported, so a script
    that puts its checkout first fails here, whatever the install."""
    import mgddf_pin

    (tmp_path / "scripts").mkdir()
    (tmp_path / "mgddf_pin").mkdir()
    (tmp_path / "mgddf_pin" / "__init__.py").write_text(
        'raise ImportError("the checkout beside the script was imported")\n')
    script = tmp_path / "scripts" / name
    shutil.copy(_SCRIPTS / name, script)
    child = subprocess.run([sys.executable, "-c", _RUN_SCRIPT, str(script)], cwd=tmp_path,
                           capture_output=True, text=True, timeout=120)
    assert child.returncode == 0, child.stderr[-2000:]
    last = child.stdout.strip().splitlines()[-1]
    assert Path(last).resolve() == Path(mgddf_pin.__file__).resolve()
