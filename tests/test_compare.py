"""`mgddf compare`: the table's columns and numbers against single runs, JSON rows, figures."""

from __future__ import annotations

import csv
import json

import pytest

from mgddf_pin.commands import compare
from mgddf_pin.commands.cli import main
from mgddf_pin.exceptions import ParameterError
from mgddf_pin.io import humanoid
from mgddf_pin.io.record import summary
from mgddf_pin.loops.planner import PlannerConfig, run_embedded
from mgddf_pin.maths.bounds import BoundParams

DURATION = 2.0
GROUP = (2.0, 2.0)
RUN_KEYS = {"robot", "method", "scheme", "steps", "max_limit_excess_deg", "max_band_excess_deg",
            "band_excess_deg_by_joint", "max_tracking_error_m", "relaxed_steps", "rho", "N",
            "kappa", "nu", "dt", "duration"}
TIMING = {"median_step_us", "p99_step_us", "max_step_us"}  # wall time: differs run to run


# the costly module fixtures, each built on one xdist worker (conftest.py)
ONE_WORKER_FIXTURES = ("study", "reference")


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """One small study through the CLI: group (2, 2), three methods, 2 s, figures on."""
    out = tmp_path_factory.mktemp("compare")
    import io
    from contextlib import redirect_stderr, redirect_stdout

    so, se = io.StringIO(), io.StringIO()
    with redirect_stdout(so), redirect_stderr(se):
        code = main(["compare", "--out", str(out), "--json", "--duration", str(DURATION),
                     "--groups", "2,2", "--jobs", "2"])
    assert code == 0, se.getvalue()
    return out, json.loads(so.getvalue()), se.getvalue()


@pytest.fixture(scope="module")
def reference():
    """The same three plans, each run alone through `run_embedded` and `summary`."""
    out = {}
    for method in compare.COMPARE_METHODS:
        cfg = PlannerConfig(bounds=BoundParams(method, rho=GROUP[0], N=GROUP[1]))
        out[method] = summary(run_embedded(cfg, DURATION)[1])
    return out


def test_json_rows_are_the_run_summaries(study, reference):
    _out, rows, _err = study
    assert [r["method"] for r in rows] == list(compare.COMPARE_METHODS)
    for row in rows:
        assert RUN_KEYS <= set(row)
        assert (row["rho"], row["N"]) == GROUP and row["duration"] == DURATION
        ref = reference[row["method"]]
        assert {k: v for k, v in row.items() if k not in TIMING} == \
            {k: v for k, v in ref.items() if k not in TIMING} | {"rho": GROUP[0], "N": GROUP[1]}
        assert row["max_limit_excess_deg"] == 0.0
        assert row["steps"] == int(DURATION / 1e-3)


def test_csv_columns_and_values_match_single_runs(study, reference):
    out, _rows, _err = study
    with (out / "table.csv").open() as f:
        reader = csv.DictReader(f)
        assert reader.fieldnames == compare.CSV_COLUMNS
        table = list(reader)
    assert len(table) == 3
    names = [humanoid.JOINT_NAMES[j - 1] for j in compare.FOCUS_JOINTS]
    assert names == ["L_wrist_pitch", "L_wrist_roll", "R_wrist_pitch", "R_wrist_roll"]
    for line in table:
        ref = reference[line["method"]]
        assert (float(line["rho"]), float(line["N"])) == GROUP
        for j, name in zip(compare.FOCUS_JOINTS, names, strict=True):
            assert float(line[f"band_excess_j{j}_deg"]) == ref["band_excess_deg_by_joint"][name]
        assert float(line["band_excess_deg"]) == ref["max_band_excess_deg"]
        assert float(line["urdf_excess_deg"]) == ref["max_limit_excess_deg"] == 0.0
        assert float(line["max_tracking_error_m"]) == ref["max_tracking_error_m"]
        assert int(line["relaxed_steps"]) == ref["relaxed_steps"]
        by_joint = ref["band_excess_deg_by_joint"]
        worst = max(by_joint, key=by_joint.get) if ref["max_band_excess_deg"] > 0 else ""
        assert line["worst_joint"] == worst
    by_method = {line["method"]: line for line in table}
    # what the study is about, already visible in 2 s: GDDF's wrists leave the band
    assert float(by_method["gddf"]["band_excess_deg"]) > 0.5
    assert float(by_method["mgddf"]["band_excess_deg"]) <= float(by_method["gddf"]
                                                                   ["band_excess_deg"])
    assert float(by_method["mgddf-safe"]["band_excess_deg"]) <= 1e-6


def test_markdown_table_has_one_row_per_run(study, reference):
    out, _rows, _err = study
    md = (out / "table.md").read_text().splitlines()
    body = [line for line in md if line.startswith("| 2 | 2 |")]
    assert [line.split(" | ")[2] for line in body] == list(compare.COMPARE_METHODS)
    gddf = body[0].split(" | ")
    assert gddf[3] == f"{reference['gddf']['band_excess_deg_by_joint']['L_wrist_pitch']:.3f}"


def test_figures_and_progress_bar(study):
    out, _rows, err = study
    pngs = sorted(p.name for p in (out / "figures").glob("*.png"))
    assert pngs == ["acceleration.png", "fig11_ball_catch.png", "fig5_adjustment.png",
                    "group_rho2_N2.png"]
    for name in pngs:
        data = (out / "figures" / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    assert "[####################] 3/3" in err


def test_groups_and_methods_options(tmp_path, capsys):
    code = main(["compare", "--out", str(tmp_path), "--duration", "0.2", "--rho", "3",
                 "--methods", "gddf", "--no-figures", "--quiet", "--jobs", "1", "--json"])
    assert code == 0
    rows = json.loads(capsys.readouterr().out)
    assert [(r["rho"], r["N"], r["method"]) for r in rows] == [(3.0, 1.0, "gddf")]
    assert not (tmp_path / "figures").exists()


@pytest.mark.parametrize("text", ["2", "a,b", "", "2,1,3"])
def test_bad_groups_are_refused(text):
    with pytest.raises(ParameterError, match="group"):
        compare.parse_groups(text)


def test_bad_method_is_refused_before_any_run(capsys):
    assert main(["compare", "--methods", "gddf,nope", "--no-figures", "--quiet"]) == 2
    assert "unknown method 'nope'" in capsys.readouterr().err
