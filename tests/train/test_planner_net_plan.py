"""The 'plan' Q-network: its frozen layers (and the 'wave' network's) compute exact arrival
times, its readout equals the trainer's cached form, its tied head equals its dense form, and
its training resumes exactly."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from train.dqn import preset_config
from train.dqn_plan import gather_features, plan_fields, train_planner
from train.planner_net import PLAN_FEATURE_SCALE, PLAN_STEPS, WAVE_STEPS, QNetwork, TiedPlanHead, network_config
from uav.errors import InputError
from uav.world import ACTIONS, encode
from uav.world_families import family_scenarios


def _bfs(occ: np.ndarray, target) -> np.ndarray:
    """Moves to the target through free cells, 26-connected (-1: unreachable)."""
    n = occ.shape[0]
    d = np.full(occ.shape, -1)
    d[tuple(target)] = 0
    front = [tuple(target)]
    while front:
        nxt = []
        for c in front:
            for a in ACTIONS:
                y = tuple(np.array(c) + a)
                if all(0 <= v < n for v in y) and not occ[y] and d[y] < 0:
                    d[y] = d[c] + 1
                    nxt.append(y)
        front = nxt
    return d


@pytest.fixture(scope="module")
def worlds():
    parts = [family_scenarios(f, 4, 11, difficulty=1.0) for f in ("thesis", "dense", "maze", "bugtrap")]
    from uav.world import Scenarios

    return Scenarios(np.concatenate([p.occupancy for p in parts]), np.concatenate([p.start for p in parts]),
                     np.concatenate([p.target for p in parts]))


@pytest.fixture(scope="module")
def net():
    return QNetwork(network_config("plan", 10)).eval()


@pytest.mark.parametrize("preset", ["plan", "wave"])
def test_features_are_arrival_times_and_free_cells_around_the_uav(worlds, preset):
    """Both value-propagation networks ('wave' through its fast path) read the exact arrival
    times K + 1 - (moves to the target) within K moves around the UAV."""
    net = QNetwork(network_config(preset, 10)).eval()
    steps = net.config["steps"]
    assert steps == {"plan": PLAN_STEPS, "wave": WAVE_STEPS}[preset]
    grid = encode(worlds.occupancy, worlds.target, worlds.start)
    with torch.no_grad():
        f = net.features(torch.from_numpy(grid)).numpy() / PLAN_FEATURE_SCALE
    for i in range(len(worlds)):
        d = _bfs(worlds.occupancy[i], worlds.target[i])
        arrival = np.where((d >= 0) & (d <= steps), steps + 1 - d, 0)
        for j, a in enumerate(list(ACTIONS) + [np.zeros(3, int)]):
            y = worlds.start[i] + a
            inside = bool(np.all((y >= 0) & (y < 10)))
            assert f[i, j] == (arrival[tuple(y)] if inside else 0)
            if j < len(ACTIONS):
                assert f[i, 27 + j] == float(inside and not worlds.occupancy[i][tuple(y)])


def test_cached_fields_give_the_networks_features_wherever_the_uav_is(worlds, net):
    grid = encode(worlds.occupancy, worlds.target, worlds.start)
    fields = plan_fields(net, grid)
    with torch.no_grad():
        assert np.array_equal(gather_features(fields, worlds.start), net.features(torch.from_numpy(grid)).numpy())
    rng = np.random.default_rng(0)
    cells = worlds.start.copy()
    for i in range(len(worlds)):  # another free cell, not the target: the fields stay valid
        free = np.argwhere(~worlds.occupancy[i])
        free = free[np.any(free != worlds.target[i], axis=1)]
        cells[i] = free[rng.integers(len(free))]
    moved = encode(worlds.occupancy, worlds.target, cells)
    with torch.no_grad():
        assert np.array_equal(gather_features(fields, cells), net.features(torch.from_numpy(moved)).numpy())


def test_tied_head_equals_its_dense_form_in_the_network(net):
    torch.manual_seed(0)
    head = TiedPlanHead()
    copy = QNetwork(network_config("plan", 10)).eval()
    head.load_into(copy)
    f, s = torch.rand(6, 53) * 2, torch.randn(6, 9)
    assert torch.allclose(copy.head(f, s), head(f, s), atol=1e-5)


def test_shared_wave_weights_are_one_parameter_set_unrolled_in_the_state_dict(net):
    cfg = network_config("plan", 10)
    waves = [i for i, spec in enumerate(cfg["layers"]) if spec.get("init") == "plan_wave"]
    assert len(waves) == PLAN_STEPS
    sd = net.state_dict()
    assert all(torch.equal(sd[f"layers.{i}.weight"], sd[f"layers.{waves[0]}.weight"]) for i in waves)
    assert net.frozen_features()


def test_unknown_preset_and_bad_families_are_input_errors(tmp_path):
    with pytest.raises(InputError):
        network_config("planner", 10)
    with pytest.raises(InputError):
        train_planner(preset_config("plan", families="thesis,rooms", holdout="rooms", episodes=1), tmp_path)
    with pytest.raises(InputError):
        train_planner(preset_config("plan", families="nowhere", episodes=1), tmp_path)


def test_resume_continues_training_exactly(tmp_path):
    """A run split at episode 12 and resumed ends with the same weights, counters and curves
    as the same run in one piece (demonstrations, validation and n-step returns included)."""
    from train.checkpoint import load_checkpoint

    cfg = preset_config("plan", episodes=24, num_envs=4, learning_starts=16, batch_size=8, validate_every=10,
                        val_scenarios=2, log_every=6, checkpoint_every=10**6, demo_episodes=3, demo_updates=2,
                        seed=5)
    train_planner(cfg, tmp_path / "whole", resume=False)
    train_planner(cfg, tmp_path / "split", resume=False, stop_after=12)
    first = load_checkpoint(tmp_path / "split" / "checkpoint.pt")
    assert 12 <= first["meta"]["counters"]["episode"] < 24
    train_planner(cfg, tmp_path / "split", resume=True)
    a = load_checkpoint(tmp_path / "whole" / "checkpoint.pt")
    b = load_checkpoint(tmp_path / "split" / "checkpoint.pt")
    assert all(torch.equal(a["state_dict"][k], b["state_dict"][k]) for k in a["state_dict"])
    drop = ("wall_s",)
    assert {k: v for k, v in a["meta"]["counters"].items() if k not in drop} == \
        {k: v for k, v in b["meta"]["counters"].items() if k not in drop}
    strip = [{k: v for k, v in p.items() if k != "wall_s"} for p in a["meta"]["curves"]]
    assert strip == [{k: v for k, v in p.items() if k != "wall_s"} for p in b["meta"]["curves"]]
    assert "trajectory_gains" in a["config"]
