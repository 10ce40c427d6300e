"""The shipped planner artifacts/planner.pt: loads with torch alone (weights_only), rebuilds from its
plain config, is small, and plans tier-'thesis' worlds (a short regression check, not the benchmark)."""

from pathlib import Path

import numpy as np
import pytest
import torch

from train.eval_planner import env_config_of, load_planner, rollout_dqn
from train.planner_env import RECOVERED, SUCCESS
from uav.world import tier_scenarios

MODEL = Path(__file__).resolve().parents[2] / "artifacts" / "planner.pt"
pytestmark = pytest.mark.skipif(not MODEL.is_file(), reason="artifacts/planner.pt not shipped")


def test_artifact_is_a_small_plain_checkpoint():
    from train.planner_net import build_network

    data = torch.load(MODEL, weights_only=True)
    assert data["kind"] == "planner_dqn" and data["config"]["preset"] == "wave_dist"  # the shipped preset
    assert data["extra"] == {}  # no resume state in the shipped file
    assert MODEL.stat().st_size < 3 * 2**20
    net = build_network(data["config"])  # the plain config alone rebuilds it: exactly these tensors
    assert net.load_state_dict(data["state_dict"], strict=True) is not None
    assert set(net.state_dict()) == set(data["state_dict"])


def test_artifact_plans_thesis_worlds():
    net, ck = load_planner(MODEL)
    sc = tier_scenarios("thesis", 40, seed=424242)
    cfg = env_config_of(ck, size=10, w_max=100, on_collision="stay", max_failures=5)
    res = rollout_dqn(net, sc, cfg)
    reached = np.isin(res["outcome"], (SUCCESS, RECOVERED))
    assert reached.mean() >= 0.9
    # a reached plan needs at least the Chebyshev distance in moves
    cheb = np.abs(sc.target - sc.start).max(axis=1)
    assert np.all(res["waypoints"][reached] >= cheb[reached])
