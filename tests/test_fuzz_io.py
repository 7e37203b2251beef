"""Fuzz of every reader (issue 27): flags, task files, records and sweep specs, each case a real
``mgddf`` subprocess (:mod:`fuzzio`, the harness and the generator).

Every case must end in exit 0 with a right result (strict JSON, an output that is written and
reads back), exit 1 with one ``limit crossed`` line, or exit 2 with exactly one line on stderr;
never a traceback, never over 2 GiB of peak resident memory (``ru_maxrss`` of the child), never
a hang (a 60 s watchdog that detects hangs only: nothing here asserts speed).

The suite runs the representative set (:func:`fuzzio.ci_cases`: the issue's 49 examples, 8
record mutations and 4 seeded mutations of each other kind, ~73 cases, two at a time). The full
seeded set (~460 cases) runs with ``MGDDF_FUZZ_FULL=1``.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import fuzzio
import pytest

FULL = os.environ.get("MGDDF_FUZZ_FULL") == "1"
KINDS = ("issue", "records", "flags", "task", "sweep", "outputs")


def _cases() -> dict[str, list[fuzzio.Case]]:
    cases = fuzzio.generate() if FULL else fuzzio.ci_cases()
    issue = {c.name for c in fuzzio.issue_cases()}
    groups: dict[str, list[fuzzio.Case]] = {k: [] for k in KINDS}
    for c in cases:
        groups["issue" if c.name in issue else c.kind].append(c)
    return groups


GROUPS = _cases()


@pytest.fixture(scope="module")
def base_record():
    return fuzzio.base_record()


@pytest.mark.parametrize("kind", KINDS)
def test_every_case_ends_well(kind, tmp_path: Path, base_record):
    cases = GROUPS[kind]
    assert cases, f"no {kind} case generated"
    with ThreadPoolExecutor(2) as ex:
        outs = list(ex.map(lambda ic: fuzzio.run_case(ic[1], tmp_path / f"{ic[0]:04d}"),
                           enumerate(cases)))
    bad = [o.line() for o in outs if o.verdict == "bad"]
    assert not bad, f"{len(bad)} of {len(outs)} {kind} cases ended badly:\n" + "\n".join(bad)
    assert max(o.rss for o in outs) < fuzzio.MAX_RSS


def test_the_cases_cover_every_outcome():
    """The generator is not vacuous: its CI set holds refusals, accepted runs and the issue's
    own examples, and the record mutations cover every array kind of damage."""
    cases = [c for g in GROUPS.values() for c in g]
    assert len(cases) >= (400 if FULL else 60)
    expects = {c.expect for c in cases}
    assert {"ok", "refused", "any"} <= expects
    names = {c.name for c in fuzzio.generate()}
    for m in fuzzio.RECORD_MUTATIONS:
        assert f"rec_export_{m}" in names and f"rec_replay_{m}" in names


def test_a_traceback_fails_the_judge(tmp_path):
    """The judge catches what it is for: a case whose command cannot parse its argument gives
    argparse's one line (refused), while a Python traceback is 'bad'."""
    ok = fuzzio.run_case(fuzzio.Case("x", ["run", "--rho", "abc"], "refused"), tmp_path / "a")
    assert ok.verdict == "refused", ok.line()
    o = fuzzio.Outcome("y", 1, ["Traceback (most recent call last):", "  x", "E: y"], "", 0.1, 1)
    fuzzio.judge(fuzzio.Case("y", [], "any"), o, tmp_path, hung=False)
    assert o.verdict == "bad" and o.why == "traceback"
    o = fuzzio.Outcome("z", 0, [], "", 0.1, fuzzio.MAX_RSS + 1)
    fuzzio.judge(fuzzio.Case("z", [], "any"), o, tmp_path, hung=False)
    assert o.verdict == "bad" and "memory" in o.why
