"""The seed tables of benchmarks/bench_seeds.py on fixed inputs: IQM and interval per metric,
the seed choice on validation, the table text. No training or Ray here."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))

import bench_seeds  # noqa: E402


def test_seed_stats_iqm_interval_and_seed_order():
    st = bench_seeds.seed_stats({3: 0.9, 1: 1.0, 2: 0.5, 5: 0.8, 4: 1.0})
    assert st["seeds"] == [1, 2, 3, 4, 5]
    assert st["values"] == [1.0, 0.5, 0.9, 1.0, 0.8]
    # 25 % trimmed mean of 5 runs: scipy trims int(0.25 * 5) = 1 from each end -> mean of 0.8, 0.9, 1.0
    assert st["iqm"] == pytest.approx(0.9)
    lo, hi = st["ci95"]
    assert 0.5 <= lo <= st["iqm"] <= hi <= 1.0
    assert st["n"] == 5


def test_seed_stats_identical_missing_and_empty():
    assert bench_seeds.seed_stats({1: 1.0, 2: 1.0})["ci95"] == [1.0, 1.0]
    st = bench_seeds.seed_stats({1: 2.0, 2: None})
    assert (st["n"], st["iqm"], st["ci95"]) == (1, 2.0, None)
    assert bench_seeds.seed_stats({})["iqm"] is None


def test_choose_seed_by_score_then_tiebreak_then_lowest_seed():
    assert bench_seeds.choose_seed({1: (0.9, 5.0), 2: (1.0, 6.0), 3: (1.0, 5.5)}) == 3
    assert bench_seeds.choose_seed({4: (1.0, None), 2: (1.0, None)}) == 2
    assert bench_seeds.choose_seed({0: (1.2, None), 1: (0.99, None)}, higher_is_better=False) == 1
    with pytest.raises(ValueError):
        bench_seeds.choose_seed({})


def test_metric_rows_and_text():
    results = {("thesis", "raw"): {1: {"success_rate": 1.0, "avg_waypoints": 5.0},
                                   2: {"success_rate": 1.0, "avg_waypoints": 6.0}}}
    (row,) = bench_seeds.metric_rows(results, ("tier", "policy"), ("success_rate", "avg_waypoints"))
    assert (row["tier"], row["policy"]) == ("thesis", "raw")
    assert row["success_rate_text"] == "1 [1, 1]"
    assert row["success_rate_seeds"] == "1: 1, 2: 1"
    assert row["avg_waypoints"]["iqm"] == pytest.approx(5.5)
    assert row["avg_waypoints_text"].startswith("5.5 [")
    assert bench_seeds.fmt_stat(bench_seeds.seed_stats({})) == "-"
    assert bench_seeds.fmt_stat(bench_seeds.seed_stats({1: 4890.4, 2: 4890.4})) == "4,890 [4,890, 4,890]"
    assert bench_seeds.fmt_num(5.4432) == "5.443"
