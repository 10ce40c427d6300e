"""The waves over the legal moves ('wave_safe', 'wave_far'): their breadth-first fast path gives
exactly the features and fields of the layer-by-layer forward, on many random worlds and UAV
cells, with the wave capped at K steps; 'wave_far' reaches every cell of the families' worlds."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from test_planner_net_wave import _reference  # the layer-by-layer forward (pytest puts tests/train on the path)

from train.dqn import preset_config
from train.planner_env import N_ACTIONS
from train.planner_net import (
    FAR_STEPS,
    PLAN_GATE,
    WAVE_BLOCK,
    QNetwork,
    TiedPlanHead,
    network_config,
    wave_config,
    wave_limits,
)
from train.planning_baselines import distance_field
from uav.errors import InputError
from uav.world import ACTIONS, Scenarios, encode
from uav.world_families import family_scenarios


def _net(cfg: dict) -> QNetwork:
    torch.manual_seed(0)
    n = QNetwork(cfg).eval()
    TiedPlanHead().load_into(n)
    return n


@pytest.fixture(scope="module")
def worlds():
    """Worlds of five families, each with a UAV cell drawn among its free cells (not only the
    start: near the target, far from it, next to walls)."""
    parts = [family_scenarios(f, 4, 5, difficulty=d) for f in ("thesis", "dense", "maze", "gaps", "rooms")
             for d in (0.3, 1.0)]
    sc = Scenarios(np.concatenate([p.occupancy for p in parts]), np.concatenate([p.start for p in parts]),
                   np.concatenate([p.target for p in parts]))
    rng = np.random.default_rng(3)
    cells = []
    for occ, tgt in zip(sc.occupancy, sc.target):
        free = np.argwhere(~occ)
        free = free[~np.all(free == tgt, axis=1)]
        cells.append(free[rng.integers(len(free))])
    return sc, np.array(cells)


@pytest.mark.parametrize("steps", [1, 3, 7])
def test_breadth_first_path_equals_the_layers(worlds, steps):
    """Features (batched and at batch 1) and fields of the fast path equal the layers'; K = 1,
    3, 7 leave UAV cells both within and beyond the wave's reach."""
    sc, cells = worlds
    net = _net(wave_config(10, steps=steps, safe=True))
    assert net.fast_path()
    grid = torch.from_numpy(encode(sc.occupancy, sc.target, cells))
    with torch.no_grad():
        fast = net.features(grid)
        assert torch.equal(fast, _reference(net, net.features, grid))
        assert torch.equal(net.plan_field(grid), _reference(net, net.plan_field, grid))
        for i in (0, 9, 17, 33):
            assert torch.equal(net.features(grid[i:i + 1]), fast[i:i + 1])
    d_here = fast[:, N_ACTIONS].numpy()
    assert (d_here == 0).any() and (d_here > 0).any()  # some UAV cells out of reach, some within


def test_wave_far_reaches_every_cell_of_the_families():
    """'wave_far' (40 steps, the doubled obstacle cost and gate): its arrival times are the fewest
    legal moves to the target, capped at K, at every free cell; every start of the long-path
    families' worlds is within reach."""
    net = _net(network_config("wave_far", 10))
    assert net.fast_path() and net.config["steps"] == FAR_STEPS
    assert wave_limits(FAR_STEPS) == (2 * WAVE_BLOCK, 2 * PLAN_GATE)
    assert wave_limits(20) == (WAVE_BLOCK, PLAN_GATE)
    for fam in ("gaps", "maze", "rooms"):
        sc = family_scenarios(fam, 6, 8)
        grid = torch.from_numpy(encode(sc.occupancy, sc.target, sc.start))
        with torch.no_grad():
            field = net.plan_field(grid).numpy()
        for i in range(len(sc)):
            exact = distance_field(sc.occupancy[i], sc.target[i])
            assert exact[tuple(sc.start[i])] <= FAR_STEPS
            capped = np.where(exact <= FAR_STEPS, exact, -1)
            assert np.array_equal(np.where(field[i, 2] > 0, FAR_STEPS + 1 - field[i, 2], -1), capped)


def test_wave_far_config_and_errors():
    cfg = network_config("wave_far", 10)
    assert cfg["preset"] == "wave_far" and preset_config("wave_far").preset == "wave_far"
    assert all(s.get("block") == 2 * WAVE_BLOCK for s in cfg["layers"] if s.get("init", "").startswith("safe_"))
    assert "block" not in str(network_config("wave_safe", 10))  # the older preset's config is unchanged
    with pytest.raises(InputError):
        wave_config(10, steps=2 * int(PLAN_GATE) - 1, safe=True)
    with pytest.raises(InputError):
        wave_config(10, steps=int(PLAN_GATE) - 1)  # the max-pool wave keeps its limit


@pytest.mark.slow
def test_wave_far_fast_path_equals_the_layers(worlds):
    """The 40-step network's 498 layers on a few worlds (slow) give the fast path's values."""
    sc, cells = worlds
    net = _net(network_config("wave_far", 10))
    idx = np.array([13, 26])  # a maze and a gaps world
    grid = torch.from_numpy(encode(sc.occupancy[idx], sc.target[idx], cells[idx]))
    state = torch.randn(2, 9)
    with torch.no_grad():
        assert torch.equal(net.features(grid), _reference(net, net.features, grid))
        assert torch.equal(net(grid, state), _reference(net, net, grid, state))


def test_numpy_head_equals_the_torch_head():
    """The head of up to SMALL_BATCH rows (no autograd) runs in numpy: the torch layers' Q values
    to float rounding and the same greedy move, on random features and states."""
    from train.planner_net import SMALL_BATCH

    net = _net(network_config("wave_far", 10))
    gen = torch.Generator().manual_seed(1)
    for rows in (1, SMALL_BATCH):
        for _ in range(50):
            feat, state = torch.rand(rows, 53, generator=gen) * 3, torch.randn(rows, 9, generator=gen)
            with torch.no_grad():
                q = net.head(feat, state)
                ref = _reference(net, net.head, feat, state)
            assert torch.allclose(q, ref, rtol=1e-5, atol=1e-5) and torch.equal(q.argmax(1), ref.argmax(1))


def test_wave_dist_head_reads_the_moves_left_from_each_destination():
    """'wave_dist' is the 'wave_far' network whose tied head's second input is D(a) - (K + 1):
    minus the legal moves left from a free destination (the breadth-first distance), -(K + 1) on
    an obstacle or outside the grid; the other inputs and the layers are 'wave_far''s, and the
    dense form computes it."""
    from train.planner_head import head_reach

    far, dist = network_config("wave_far", 10), network_config("wave_dist", 10)
    assert dist["preset"] == "wave_dist" and preset_config("wave_dist").preset == "wave_dist"
    assert dist["layers"] == far["layers"] and head_reach(far) is None and head_reach(dist) == FAR_STEPS + 1
    torch.manual_seed(0)
    head, old = TiedPlanHead(head_reach(dist)), TiedPlanHead()
    net = QNetwork(dist).eval()
    head.load_into(net)
    sc = family_scenarios("rooms", 3, 4)
    grid = torch.from_numpy(encode(sc.occupancy, sc.target, sc.start))
    state = torch.randn(3, 9)
    with torch.no_grad():
        feat = net.features(grid)
        x = torch.cat([feat, state], dim=1)
        g = torch.einsum("amk,bk->bam", head.P, x) + head.C[None]
        g_old = torch.einsum("amk,bk->bam", old.P, x) + old.C[None]
        assert torch.allclose(net(grid, state), head(feat, state), atol=1e-5)
    scale = float(feat[0, N_ACTIONS + 1:].max())  # PLAN_FEATURE_SCALE: the free flag of a free neighbour
    for i in range(3):
        exact = distance_field(sc.occupancy[i], sc.target[i])
        for j, a in enumerate(ACTIONS):
            c = sc.start[i] + a
            inside = bool(np.all((c >= 0) & (c < 10)))
            want = -exact[tuple(c)] if inside and not sc.occupancy[i][tuple(c)] else -(FAR_STEPS + 1.0)
            assert float(g[i, j, 1]) / scale == pytest.approx(want, abs=1e-4)
    keep = [m for m in range(g.shape[2]) if m != 1]
    assert torch.equal(g[..., keep], g_old[..., keep])
