"""Shared fixtures: the embedded humanoid is loaded once per session. Child Pythons run the
installed package (``PYTHONSAFEPATH``, below)."""

from __future__ import annotations

import os

import pytest

from mgddf_pin.io import humanoid
from mgddf_pin.maths.hand_paths import ball_catch
from mgddf_pin.model.robot import DualArm, embedded_urdf

# Every child Python of the tests imports the installed package, as the tests do: `python -m
# mgddf_pin...` and `python -c` put the working directory first on sys.path, and from the
# repository that is the source tree. After `pip install '.[test]'` (CI) its numba cache is
# empty, so each of the first subprocesses compiled every kernel again (~110 s of CPU each,
# several at once: the DDS ball catch's two processes spun for minutes and once ran out of its
# 300 s). An editable install is the source tree either way.
os.environ["PYTHONSAFEPATH"] = "1"


@pytest.fixture(scope="session")
def humanoid_robot() -> DualArm:
    return DualArm(embedded_urdf(), humanoid.LEFT_FRAME, humanoid.RIGHT_FRAME)


@pytest.fixture(scope="session")
def setup(humanoid_robot):
    """The paper's ball catch: ``(robot, q0, path, goal_lower, goal_upper)``."""
    q0 = humanoid.start_posture()
    path = ball_catch(humanoid_robot.hand_positions(q0), humanoid.BALL_CATCH_AMPLITUDE,
                      humanoid.BALL_CATCH_DURATION)
    gl, gu = humanoid.goal_band()
    return humanoid_robot, q0, path, gl, gu


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Keep the users of a test module's costly module-scoped fixtures on one xdist worker.

    ``pytest -n auto --dist loadgroup`` (``pyproject.toml``) sends each ungrouped test to any
    worker, and a module-scoped fixture is built once on *each* worker that runs one of its
    users: ``test_compare.py``'s study (a 25 s CLI run) was built twice. A module names such
    fixtures in ``ONE_WORKER_FIXTURES``; its tests that use one of them, directly or through
    another fixture, and the tests linked to those by a shared one get one ``xdist_group``
    (``<module>::<fixture>``), so each is built once. Tests already in a group (the DDS
    tests) keep theirs."""
    by_module: dict[str, list[tuple[pytest.Item, set[str]]]] = {}
    for item in items:
        wanted = set(getattr(getattr(item, "module", None), "ONE_WORKER_FIXTURES", ()))
        if not wanted or item.get_closest_marker("xdist_group") is not None:
            continue
        own = wanted & set(getattr(item, "fixturenames", ()))
        if own:
            by_module.setdefault(item.nodeid.split("::", 1)[0], []).append((item, own))
    for module, users in by_module.items():
        parent: dict[str, str] = {}
        for _, own in users:  # the fixtures one test uses together share a group
            first, *rest = sorted(own)
            for name in rest:
                parent[_root(parent, name)] = _root(parent, first)
        for item, own in users:
            item.add_marker(pytest.mark.xdist_group(f"{module}::{_root(parent, min(own))}"))


def _root(parent: dict[str, str], name: str) -> str:
    """The representative of ``name``'s set in the union-find forest ``parent``."""
    while parent.setdefault(name, name) != name:
        name = parent[name]
    return name
