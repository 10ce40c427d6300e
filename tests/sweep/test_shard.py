"""The shard split and merge, without Ray (the Ray run is in test_sweep_ray)."""

import numpy as np
import pytest

from edgeflight_cli.sweep.shard import concat, map_shards, shard_bounds
from uav.errors import InputError


@pytest.mark.parametrize("total, workers", [(2000, 2), (7, 3), (5, 8), (1, 1), (10, 10)])
def test_bounds_cover_the_range_in_order_with_near_equal_sizes(total, workers):
    bounds = shard_bounds(total, workers)
    assert len(bounds) == min(total, workers)
    assert [i for a, b in bounds for i in range(a, b)] == list(range(total))
    sizes = [b - a for a, b in bounds]
    assert min(sizes) >= 1 and max(sizes) - min(sizes) <= 1


def test_bad_splits_are_input_errors():
    with pytest.raises(InputError, match="--workers"):
        shard_bounds(10, 0)
    with pytest.raises(InputError):
        shard_bounds(0, 2)


def test_concat_keeps_scenario_order_and_one_shard_runs_here():
    parts = [{"a": np.arange(3), "v": [1, None]}, {"a": np.arange(3, 5), "v": [7]}]
    merged = concat(parts)
    assert merged["a"].tolist() == [0, 1, 2, 3, 4] and merged["v"] == [1, None, 7]
    assert map_shards(lambda s: s * 2, [21]) == [42]  # no Ray for one shard
