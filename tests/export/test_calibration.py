"""Calibration sources: recorded flights of the geometric controller, .npz files, and the
headroom rule that keeps calibration states from saturating."""

import numpy as np
import pytest

from export.calibration import flown_tracker, load_npz, synthetic
from export.golden import GoldenModel
from export.graph import Graph
from export.quantize import quantize_graph
from uav.errors import InputError

from export_testnets import planner_inputs


def test_flown_tracker_states_follow_the_observation_layout():
    g = Graph("t", "tracker_actor", {"state": (42,)}, [], [])
    x = flown_tracker(g, 300, seed=0)["state"]
    assert x.shape == (300, 42) and np.all(np.isfinite(x))
    assert np.all(x[:, 18:21] == 0)  # positions are centred at the vehicle
    rd = x[:, 9:18].reshape(-1, 3, 3)
    assert np.allclose(rd @ rd.transpose(0, 2, 1), np.eye(3), atol=1e-6)  # rotation entries
    assert np.abs(x[:, 0:3]).max() > 0.05  # it really flew off the reference at the start
    feeds, source = synthetic(Graph("t", "tracker_actor", {"state": (36,)}, [], []), 50, seed=1)
    assert source.startswith("flown") and feeds["state"].shape == (50, 36)


def test_npz_grid_without_channel_axis_is_accepted(planner, tmp_path):
    _, g = planner
    feeds = planner_inputs(10, seed=0)
    f = tmp_path / "c.npz"
    np.savez(f, grid=feeds["grid"][:, 0], state=feeds["state"], other=np.zeros(3))
    got = load_npz(f, g)
    assert got["grid"].shape == (10, 1, 6, 6, 6) and np.array_equal(got["grid"], feeds["grid"])
    np.savez(f, grid=feeds["grid"][:, 0])
    with pytest.raises(ValueError, match="no array 'state'"):
        load_npz(f, g)
    bad = feeds["state"].copy()
    bad[0, 0] = np.nan
    np.savez(f, grid=feeds["grid"], state=bad)
    with pytest.raises(ValueError, match="NaN"):
        load_npz(f, g)


def test_calibration_set_does_not_saturate_and_larger_inputs_do(tracker):
    _, g = tracker
    rng = np.random.default_rng(0)
    calib = {"state": rng.normal(0, 1, (400, 36))}
    b = quantize_graph(g, calib, headroom=1.5)
    m = GoldenModel(b)
    stats = {}
    m.run_codes(m.quantize_inputs(calib, stats), stats=stats)
    assert sum(stats.values()) == 0
    stats = {}
    m.run_codes(m.quantize_inputs({"state": calib["state"] * 8}, stats), stats=stats)
    assert sum(stats.values()) > 0  # out-of-range states are counted, not hidden
    with pytest.raises(InputError, match="headroom"):
        quantize_graph(g, calib, headroom=0.5)
