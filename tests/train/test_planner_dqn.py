"""The DQN agent: architecture from plain data, FLOPs, the TD loss, curriculum, target copy,
checkpoint/resume, and learning a trivially small world (asserted against a random policy).
The action selection rule is tested in tests/uav/test_planner_policy.py."""

import copy
import json

import numpy as np
import pytest
import torch

from train.checkpoint import load_checkpoint
from train.dqn import DQNConfig, curriculum, ship_model, td_loss, train
from train.eval_planner import rollout_dqn, summarize
from train.planner_env import SUCCESS, PlannerEnvConfig
from train.planner_net import QNetwork, count_flops, count_params, network_config
from uav.errors import InputError
from uav.world import generate_scenarios


def test_thesis_preset_has_table_5_1_sizes():
    cfg = network_config("thesis", 10)
    convs = [l for l in cfg["layers"] if l["type"] == "conv3d"]
    got = [(c["in_channels"], c["out_channels"], c["kernel"]) for c in convs]
    assert got == [(1, 128, 3), (128, 256, 3), (256, 256, 2)]
    fcs = [l for l in cfg["layers"] if l["type"] == "linear"]
    assert [(f["in_features"], f["out_features"]) for f in fcs] == [(256 + 9, 512), (512, 26)]
    assert 1.5e6 < count_params(cfg) < 1.6e6


def test_default_preset_params_and_flops_by_hand():
    cfg = network_config("default", 10)
    # conv1 1->16 3^3 on 10^3 -> 8^3; pool -> 4^3; conv2 16->32 3^3 -> 2^3; conv3 32->64 2^3 -> 1
    params = (16 * 27 + 16) + (32 * 16 * 27 + 32) + (64 * 32 * 8 + 64) + 2 * (16 + 32 + 64) \
        + (73 * 128 + 128) + (128 * 128 + 128) + (128 * 26 + 26)
    assert count_params(cfg) == params
    flops = (2 * 16 * 512 * 27 + 16 * 512) + 16 * 64 * 7 + 3 * 16 * 64 \
        + (2 * 32 * 8 * 16 * 27 + 32 * 8) + 3 * 32 * 8 \
        + (2 * 64 * 32 * 8 + 64) + 3 * 64 \
        + (2 * 73 * 128 + 128) + 128 + (2 * 128 * 128 + 128) + 128 + (2 * 128 * 26 + 26)
    assert count_flops(cfg) == flops


@pytest.mark.parametrize("size", [4, 5, 10])
def test_network_rebuilds_from_plain_config(size):
    cfg = network_config("default", size)
    cfg = json.loads(json.dumps(cfg))  # plain data only
    a = QNetwork(cfg)
    a.train()
    with torch.no_grad():  # move the BN running statistics away from their init
        a(torch.randn(8, size, size, size) * 10, torch.randn(8, 9))
    a.eval()
    b = QNetwork(cfg)
    b.load_state_dict(a.state_dict())
    b.eval()
    g, s = torch.randn(3, size, size, size), torch.randn(3, 9)
    torch.testing.assert_close(a(g, s), b(g, s))
    assert a(g, s).shape == (3, 26)
    assert any("running_mean" in k for k in a.state_dict())


def _batch(size=5, k=16, seed=0):
    rng = np.random.default_rng(seed)
    mask = rng.random((k, 26)) < 0.5
    mask[0] = False  # boxed in: every move counts as legal for the target
    t = torch.from_numpy
    return {"grid": t(rng.choice([-10.0, 0.0, 1.0, 10.0], size=(k, size, size, size)).astype(np.float32)),
            "state": t(rng.normal(size=(k, 9)).astype(np.float32)), "action": t(rng.integers(0, 26, k)),
            "reward": t(rng.normal(size=k).astype(np.float32)),
            "next_grid": t(rng.choice([-10.0, 0.0, 10.0], size=(k, size, size, size)).astype(np.float32)),
            "next_state": t(rng.normal(size=(k, 9)).astype(np.float32)), "next_mask": t(mask),
            "done": t((rng.random(k) < 0.3).astype(np.float32))}


@pytest.mark.parametrize("loss,double", [("huber", True), ("mse", False), ("mse", True), ("huber", False)])
def test_td_loss_honours_loss_and_double(loss, double):
    torch.manual_seed(0)
    cfg = DQNConfig(size=5, loss=loss, double=double, gamma=0.9)
    online, target = QNetwork(network_config("default", 5)), QNetwork(network_config("default", 5))
    online.eval(), target.eval()
    b = _batch()
    with torch.no_grad():  # by hand, with the statistics td_loss is going to refresh
        ref = copy.deepcopy(online)
        ref.train()
        ref(b["grid"], b["state"])
        ref.eval()
        legal = b["next_mask"] | ~b["next_mask"].any(dim=1, keepdim=True)
        q_t = target(b["next_grid"], b["next_state"])
        chooser = ref(b["next_grid"], b["next_state"]) if double else q_t
        pick = torch.where(legal, chooser, torch.full_like(q_t, -1e9)).argmax(dim=1, keepdim=True)
        y = b["reward"] + 0.9 * q_t.gather(1, pick).squeeze(1) * (1 - b["done"])
        q = ref(b["grid"], b["state"]).gather(1, b["action"][:, None]).squeeze(1)
        want = torch.nn.functional.smooth_l1_loss(q, y) if loss == "huber" else torch.nn.functional.mse_loss(q, y)
    got = td_loss(online, target, b, cfg)
    assert got.requires_grad and not online.training
    torch.testing.assert_close(got.detach(), want, rtol=1e-6, atol=1e-7)


def test_config_rejects_unknown_loss_and_bn_mode():
    with pytest.raises(InputError):
        DQNConfig(loss="l1")
    with pytest.raises(InputError):
        DQNConfig(bn_mode="frozen")


def test_curriculum_schedule():
    cfg = DQNConfig(episodes=1000, stage_fraction=0.1, w_max_start=20, w_max_final=100, size=10)
    assert curriculum(cfg, 0) == ((0, 0), 20, 5.0)
    assert curriculum(cfg, 100) == ((0, 5), 30, 7.5)
    assert curriculum(cfg, 250) == ((0, 10), 45, 11.25)
    assert curriculum(cfg, 999) == ((0, 25), 100, 0.0)  # cap beyond the grid's diagonal: none
    flat = DQNConfig(episodes=1000, progressive=False, controlled=False)
    assert curriculum(flat, 0) == curriculum(flat, 999) == ((0, 25), 100, 0.0)


def test_distance_cap_keeps_targets_reachable_and_near():
    from train.planner_env import cap_distance
    from uav.world import is_solvable

    sc = generate_scenarios(200, seed=8, size=10, obstacles=(0, 25))
    capped = cap_distance(sc, 3.0, 1.0, np.random.default_rng(0))
    assert np.all(capped.distance <= 3.0 + 1e-9) and np.all(capped.distance >= 1.0)
    assert is_solvable(capped.occupancy, capped.start, capped.target).all()
    near = sc.distance <= 3.0
    np.testing.assert_array_equal(capped.target[near], sc.target[near])


TINY = dict(size=4, obstacles_final=0, controlled=False, progressive=False, w_max_final=8, learning_starts=500,
            target_update=250, eps_fraction=0.5, lr=1e-3, updates_per_step=8, log_every=100, reward="thrust",
            buffer_size=20_000, lr_decay_every=10**9, num_envs=16)


def test_checkpoint_resume_and_curves(tmp_path):
    cfg = DQNConfig(**{**TINY, "episodes": 60, "learning_starts": 64, "log_every": 20, "checkpoint_every": 20})
    first = train(DQNConfig(**{**TINY, "episodes": 30, "learning_starts": 64, "log_every": 20}), tmp_path)
    assert first["episodes"] >= 30 and (tmp_path / "checkpoint.pt").is_file()
    ck = load_checkpoint(tmp_path / "checkpoint.pt", kind="planner_dqn")
    done_before = ck["meta"]["counters"]["episode"]
    # the target network's BN buffers are part of the resume state
    assert any("running_var" in k for k in ck["extra"]["target_state_dict"])
    second = train(cfg, tmp_path, resume=True)
    assert second["episodes"] >= 60 and second["updates"] > first["updates"]
    curves = json.loads((tmp_path / "curves.json").read_text())
    assert curves[0]["episode"] <= done_before < curves[-1]["episode"]
    assert (tmp_path / "curves.png").is_file()
    ship_model(tmp_path / "checkpoint.pt", tmp_path / "model.pt")
    small = torch.load(tmp_path / "model.pt", weights_only=True)
    assert small["extra"] == {} and small["config"]["layers"] == ck["config"]["layers"]


def test_learns_a_trivially_small_world_better_than_random(tmp_path):
    """Empty 4^3 world, W_max 8: the trained greedy planner must clearly beat random moves."""
    cfg = DQNConfig(**{**TINY, "episodes": 1200, "max_minutes": 1.0, "seed": 3})
    train(cfg, tmp_path)
    from train.eval_planner import load_planner

    net, _ = load_planner(tmp_path / "checkpoint.pt")
    sc = generate_scenarios(200, seed=12345, size=4, obstacles=0)
    env_cfg = PlannerEnvConfig(size=4, w_max=8, on_collision="stay", max_failures=5)
    greedy = rollout_dqn(net, sc, env_cfg)
    trained = np.mean(greedy["outcome"] == SUCCESS)

    class RandomNet(torch.nn.Module):
        def forward(self, grid, state):
            return torch.rand(grid.shape[0], 26, generator=gen)

    gen = torch.Generator().manual_seed(0)
    rand = rollout_dqn(RandomNet(), sc, env_cfg, loops_are_failures=False)
    random_rate = np.mean(rand["outcome"] == SUCCESS)
    assert trained >= random_rate + 0.3, (trained, random_rate)
    assert trained >= 0.7
    assert summarize(greedy["outcome"], greedy["waypoints"], greedy["thrust_cost"], sc.distance)["avg_waypoints"] < 4
