"""The 'wave' Q-network (its arrival times are checked with the 'plan' network's, in
test_planner_net_plan.py): its fast torch path equals its layer-by-layer forward (and falls back to it when its weights
are not the constructed ones), and its export graph computes what the torch network computes."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from train.dqn import preset_config
from train.dqn_plan import gather_features, plan_fields
from train.planner_env import N_ACTIONS
from train.planner_net import (
    WAVE_STEPS,
    QNetwork,
    TiedPlanHead,
    count_flops,
    network_config,
    wave_config,
)
from uav.errors import InputError
from uav.world import Scenarios, encode
from uav.world_families import family_scenarios


@pytest.fixture(scope="module")
def worlds():
    parts = [family_scenarios(f, 3, 21, difficulty=1.0) for f in ("thesis", "dense", "rooms", "gaps", "bugtrap")]
    return Scenarios(np.concatenate([p.occupancy for p in parts]), np.concatenate([p.start for p in parts]),
                     np.concatenate([p.target for p in parts]))


def _with_head(preset: str) -> QNetwork:
    torch.manual_seed(0)
    n = QNetwork(network_config(preset, 10)).eval()
    TiedPlanHead().load_into(n)
    return n


@pytest.fixture(scope="module")
def net():
    return _with_head("wave")


def _reference(net, fn, *args):
    net.reference = True
    try:
        with torch.no_grad():
            return fn(*args)
    finally:
        net.reference = False


def test_fast_path_equals_the_layers(worlds, net):
    assert net.fast_path()
    grid = torch.from_numpy(encode(worlds.occupancy, worlds.target, worlds.start))
    state = torch.randn(len(worlds), 9)
    with torch.no_grad():
        assert torch.equal(net.features(grid), _reference(net, net.features, grid))
        assert torch.equal(net.plan_field(grid), _reference(net, net.plan_field, grid))
        # the head of one row runs in numpy on the same weights: only the products' rounding differs
        q, ref = net(grid[:1], state[:1]), _reference(net, net, grid[:1], state[:1])
        assert torch.allclose(q, ref, rtol=1e-5, atol=1e-5) and torch.equal(q.argmax(1), ref.argmax(1))
        # the cached fields of the trainer give the same features
        assert np.array_equal(gather_features(plan_fields(net, grid.numpy()), worlds.start),
                              net.features(grid).numpy())
    # inputs the gate cannot silence (no UAV cell, two UAV cells, values off the encoding):
    # the general case of the fast path, still equal to the layers
    odd = grid[:4].clone()
    odd[0][odd[0] == 1] = 0
    odd[1][tuple(worlds.target[1])] = 1
    odd[2] = odd[2] * 2.5
    odd[3] = torch.randn(10, 10, 10) * 12
    with torch.no_grad():
        assert torch.allclose(net.features(odd), _reference(net, net.features, odd), atol=1e-5)


def test_changed_frozen_weights_turn_the_fast_path_off(net):
    other = QNetwork(network_config("wave", 10)).eval()
    sd = {k: v.clone() for k, v in net.state_dict().items()}
    cost = next(i for i, s in enumerate(other.config["layers"]) if s.get("init") == "wave_cost")
    sd[f"layers.{cost}.bias"] += 0.5
    other.load_state_dict(sd)
    assert not other.fast_path()
    other.load_state_dict(net.state_dict())
    assert other.fast_path()


def test_wave_config_size_and_errors():
    cfg = network_config("wave", 10)
    plan = network_config("plan", 10)
    assert cfg["steps"] == WAVE_STEPS
    assert count_flops(cfg) < count_flops(plan)  # 20 wave steps cost less than the 16 of 'plan'
    assert preset_config("wave").preset == "wave"
    with pytest.raises(InputError):
        network_config("wavy", 10)
    with pytest.raises(InputError):
        wave_config(10, steps=0)
    with pytest.raises(InputError):
        wave_config(2)


def test_export_graph_computes_the_network(worlds, net, tmp_path):
    """The checkpoint's export graph (float) gives the torch network's Q values, and the int16
    golden model its greedy move, on planner worlds."""
    from export.checkpoint import graph_from_checkpoint, load_checkpoint_file
    from train.checkpoint import save_checkpoint

    path = save_checkpoint(tmp_path / "wave.pt", "planner_dqn", net.config, net.state_dict(), meta={})
    g = graph_from_checkpoint(load_checkpoint_file(path))
    grid = encode(worlds.occupancy[:4], worlds.target[:4], worlds.start[:4])
    state = np.random.default_rng(0).normal(size=(4, 9)).astype(np.float32)
    out = g.forward({"grid": grid[:, None].astype(np.float64), "state": state.astype(np.float64)})
    q = out["q"] if isinstance(out, dict) else out
    with torch.no_grad():
        ref = net(torch.from_numpy(grid), torch.from_numpy(state)).numpy()
    assert np.allclose(q, ref, atol=1e-4)


@pytest.mark.parametrize("steps", [3, WAVE_STEPS])
def test_numpy_features_stop_early_and_equal_the_layers(worlds, steps):
    """The numpy path (int16 wave that stops one step after reaching the UAV cell) gives the
    torch fast path's and the layers' features, for UAV cells within and beyond K steps of the
    target (K = 3 leaves many beyond), at batch 1 and batched; off the encoding it declines."""
    from train.planner_fast import READOUT_PERM, offsets_27, wave_fast, wave_features_numpy

    torch.manual_seed(0)
    n = QNetwork(wave_config(10, steps=steps)).eval()
    TiedPlanHead().load_into(n)
    grid = encode(worlds.occupancy, worlds.target, worlds.start)
    args = n._fast_args()
    perm, offs = READOUT_PERM.numpy(), offsets_27(10).numpy()
    fast = wave_features_numpy(grid, steps, args[5], args[7], perm, offs)
    assert fast is not None
    with torch.no_grad():
        assert np.array_equal(fast, wave_fast(torch.from_numpy(grid), *args, False).numpy())
        assert np.array_equal(fast, _reference(n, n.features, torch.from_numpy(grid)).numpy())
    for i in range(len(grid)):
        assert np.array_equal(wave_features_numpy(grid[i:i + 1], steps, args[5], args[7], perm, offs), fast[i:i + 1])
    far = fast[:, N_ACTIONS] == 0  # D of the UAV cell: 0 beyond K steps
    if steps == 3:
        assert far.any() and (~far).any()
    odd = grid[:2].copy()
    odd[0][odd[0] == 1] = 0  # no UAV cell
    assert wave_features_numpy(odd, steps, args[5], args[7], perm, offs) is None
    odd[1] = grid[1] * 0.5  # values off the encoding
    assert wave_features_numpy(odd[1:], steps, args[5], args[7], perm, offs) is None



@pytest.fixture(scope="module")
def safe_net():
    return _with_head("wave_safe")


def test_wave_safe_counts_the_legal_moves(worlds, safe_net):
    """'wave_safe': its arrival times (fast path) are the fewest moves without corner cutting
    (what A* and the legal-move mask count), where the 'wave' preset's cut corners."""
    from train.planning_baselines import distance_field

    assert safe_net.fast_path()
    grid = torch.from_numpy(encode(worlds.occupancy, worlds.target, worlds.start))
    with torch.no_grad():
        field, wave = safe_net.plan_field(grid), plan_fields(QNetwork(network_config("wave", 10)).eval(), grid.numpy())
    k = safe_net.config["steps"]
    cut = 0
    for i in range(len(worlds)):
        exact = distance_field(worlds.occupancy[i], worlds.target[i])
        corner = distance_field(worlds.occupancy[i], worlds.target[i], corner_cutting=True)
        d = field[i, 2].numpy()
        assert np.array_equal(np.where(d > 0, k + 1 - d, -1), np.where(exact <= k, exact, -1))
        assert np.array_equal(np.where(wave[i, 2] > 0, k + 1 - wave[i, 2], -1), np.where(corner <= k, corner, -1))
        cut += int((corner != exact).sum())
    assert cut > 0  # the worlds have corners to cut


@pytest.mark.slow
def test_wave_safe_fast_path_equals_the_layers(worlds, safe_net):
    """The numpy path of 'wave_safe' (its 500 layers are slow to run one by one) equals its layers."""
    sub = worlds[np.array([6, 12])]  # a room world and a bugtrap
    grid = torch.from_numpy(encode(sub.occupancy, sub.target, sub.start))
    with torch.no_grad():
        assert torch.equal(safe_net.plan_field(grid), _reference(safe_net, safe_net.plan_field, grid))
        assert torch.equal(safe_net.features(grid), _reference(safe_net, safe_net.features, grid))
