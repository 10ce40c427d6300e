"""Statistics over seeds on known inputs: IQM, its bootstrap interval, one seed, the summary."""

import numpy as np
import pytest
import scipy.stats

from edgeflight_cli.sweep.stats import iqm, iqm_ci, numeric_leaves, summarize


def test_iqm_of_a_known_array():
    # 8 runs: the middle 50 % are 2, 3, 4, 5
    assert iqm(np.arange(8.0)) == pytest.approx(3.5)
    # an outlier in the top quartile does not move it, unlike the mean
    assert iqm([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 1000.0]) == pytest.approx(4.5)
    x = np.random.default_rng(1).normal(size=21)
    assert iqm(x) == pytest.approx(scipy.stats.trim_mean(x, 0.25))


def test_interval_contains_the_iqm_and_is_deterministic():
    x = np.array([0.61, 0.72, 0.55, 0.80, 0.67, 0.70, 0.58])
    point, ci = iqm_ci(x)
    assert ci[0] <= point <= ci[1]
    assert ci[0] >= x.min() and ci[1] <= x.max() and ci[0] < ci[1]
    assert iqm_ci(x) == (point, ci)  # fixed bootstrap seed
    _, other = iqm_ci(x, seed=7)
    assert other != ci  # the seed is what makes it repeatable, not a constant


def test_one_seed_and_identical_seeds():
    assert iqm_ci([0.5]) == (0.5, None)
    assert iqm_ci([2.0, 2.0, 2.0]) == (2.0, [2.0, 2.0])
    with pytest.raises(ValueError):
        iqm_ci([])


def test_numeric_leaves_skip_non_numbers_and_the_seed():
    leaves = numeric_leaves({"a": 1, "b": {"c": 2.5, "d": None}, "e": True, "f": [1, 2], "g": "x", "seed": 3,
                             "h": float("nan")})
    assert leaves == {"a": 1.0, "b.c": 2.5}


def test_summary_groups_by_setting_and_leaves_failures_out():
    recs = [{"settings": {"p": "a", "k": 1}, "seed": s, "status": "ok", "result": {"r": float(s)}} for s in (1, 2, 3)]
    recs.append({"settings": {"p": "b", "k": 1}, "seed": 1, "status": "failed", "result": None})
    recs.append({"settings": {"p": "b", "k": 1}, "seed": 2, "status": "ok", "result": {"r": 9.0}})
    summary = summarize(recs, ["p"])
    assert [s["settings"] for s in summary] == [{"p": "a"}, {"p": "b"}]
    a, b = summary
    assert (a["ok"], a["failed"], a["metrics"]["r"]["n"], a["metrics"]["r"]["iqm"]) == (3, 0, 3, 2.0)
    assert b["ok"] == 1 and b["failed"] == 1 and b["metrics"]["r"] == {"iqm": 9.0, "ci95": None, "n": 1,
                                                                         "seeds": [2], "values": [9.0]}
