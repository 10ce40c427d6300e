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


@pytest.mark.parametrize("name", ["pid", "geometric", "geometric-rates"])
def test_a_tracker_shard_flies_its_rows_of_the_whole_batch_bit_for_bit(name):
    """Rows cut from a batch (uav.rollout.fly(part=...)) meet the batch's start offsets, vehicles,
    noise and gusts, and fly exactly as in the whole batch (under mismatch, PID's flights here
    include rotation steps beyond the dynamics' Taylor range in some vehicles only). Float32
    torch actors are not in this list: their matrix-multiply kernels depend on the batch size."""
    from train.eval_tracker import make_controller
    from uav.metrics import flight_metrics
    from uav.mismatch import Conditions
    from uav.references import test_set
    from uav.rollout import fly

    refs = test_set(0)[np.arange(0, 800, 100)]
    cond = Conditions(mismatch=0.2, noise=True, gust="large")
    whole = fly(make_controller(name=name), refs, seed=3, conditions=cond, record=True)
    parts = [fly(make_controller(name=name), refs[np.arange(a, b)], seed=3, conditions=cond,
                 record=True, part=(a, len(refs))) for a, b in shard_bounds(len(refs), 3)]
    assert np.array_equal(np.concatenate([p.positions for p in parts]), whole.positions)
    merged = concat([flight_metrics(p) for p in parts])
    for key, value in flight_metrics(whole).items():
        np.testing.assert_array_equal(merged[key], value)


def test_a_part_that_does_not_fit_its_batch_is_an_input_error():
    from train.eval_tracker import make_controller
    from uav.references import test_set
    from uav.rollout import fly

    refs = test_set(0)[np.arange(4)]
    with pytest.raises(InputError, match="part"):
        fly(make_controller(name="pid"), refs, part=(2, 5))
