"""``mgddf bench`` machinery on a short task without Pink: the JSON keys and the table (no
timing is asserted: speed is measured in the bench, not tested)."""

from __future__ import annotations

from mgddf_pin.commands.bench import format_table, run_bench


def test_bench_smoke():
    res = run_bench(duration=0.3, rounds=1, warmup=10, pink=False)
    assert set(res["ours_median_us"]) == {"mvn", "rmp", "mke"}
    assert set(res["ours_daqp_median_us"]) == {"mvn", "rmp", "mke"}
    assert res["pink_median_us"] == {}
    for key in ("floor_median_us", "task_wall_s"):
        assert res[key] > 0
    for key in ("floor_median_us_by_scheme", "floor_daqp_median_us_by_scheme",
                "ours_over_floor", "ours_daqp_over_floor"):
        assert set(res[key]) == {"mvn", "rmp", "mke"} and min(res[key].values()) > 0
    interp = res["interpreted"]
    assert set(interp["ours_median_us"]) == set(interp["over_fused"]) == {"proxsuite", "daqp"}
    assert min(interp["over_fused"].values()) > 0
    table = format_table(res)
    assert "ours MVN" in table and "DAQP" in table and "best round" in table
    assert "ours MVN, interpreted (daqp)" in table and "interpreted / fused step" in table
    for row in res["rows"].values():  # one round: its median is the best round's
        assert row["best_us"] == row["median_us"]
    b = res["best_round"]
    assert b["ours_daqp_mvn_us"] == res["ours_daqp_median_us"]["mvn"]
    assert b["task_wall_s_daqp"] == res["rows"]["daqp:mvn"]["wall_s"]
    for row in res["rows"].values():
        assert row["limit_excess_deg"] == 0


def test_row_best_round_is_the_fastest_rounds_median():
    import numpy as np

    from mgddf_pin.commands.bench import Row

    row = Row("r", step_us=[np.array([10.0, 20.0, 30.0]), np.array([1.0, 2.0, 3.0, 4.0])])
    st = row.stats()
    assert st["best_us"] == 2.5 and st["median_us"] == 4.0
