"""Structured pruning (train/prune.py, train/structured_pruning.py): projection, dependency groups,
ADMM, removal, the whole run, CLI."""

import copy
import dataclasses
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn as nn

from train.checkpoint import load_checkpoint, save_checkpoint
from train.dqn import KIND
from train.planner_net import QNetwork, count_params, network_config
from train.prune import planner_example, planner_layers, prune_planner_oneshot, pruned_planner_config
from train.structured_pruning import (
    admm_round,
    apply_masks,
    dependency_groups,
    keep_count,
    parse_ratios,
    physically_prune,
    project,
    select_kept,
)
from uav.errors import InputError

ROOT = Path(__file__).resolve().parents[2]
torch.set_num_threads(1)


def _net(seed=0, size=6):
    torch.manual_seed(seed)
    net = QNetwork(network_config("default", size)).eval()
    with torch.no_grad():  # non-trivial BN statistics and shifts, so a wrong slice would show
        for m in net.modules():
            if isinstance(m, nn.BatchNorm3d):
                m.running_mean.normal_(0, 0.3)
                m.running_var.uniform_(0.5, 2.0)
                m.weight.normal_(1.0, 0.2)
                m.bias.normal_(0, 0.2)
    return net


def _inputs(net, b=5, seed=1):
    g = torch.Generator().manual_seed(seed)
    n = net.config["grid_size"]
    grid = torch.randint(0, 3, (b, n, n, n), generator=g).float() * 5.0 - 5.0
    return grid, torch.randn(b, 9, generator=g)


def _groups(net, ratios):
    layers = planner_layers(net)
    return dependency_groups(net, planner_example(net), {k: net.layers[layers[k]] for k in ratios})


def test_projection_keeps_exactly_the_largest_norm_groups():
    rng = np.random.default_rng(3)
    for n, ratio in [(10, 0.3), (32, 0.7), (64, 0.82), (7, 0.5)]:
        norms = torch.tensor(rng.permutation(n).astype(float) + rng.random(n) * 0.1)
        keep = select_kept(norms, ratio)
        k = keep_count(n, ratio)
        assert int(keep.sum()) == k == max(1, round((1 - ratio) * n))
        assert set(torch.nonzero(keep).flatten().tolist()) == set(np.argsort(-norms.numpy())[:k].tolist())


def test_group_norms_cover_filter_bn_and_next_input_slice():
    net = _net()
    _, groups = _groups(net, {"conv2": 0.5})
    conv2, bn2, conv3 = net.layers[4], net.layers[5], net.layers[7]
    expect = (conv2.weight.pow(2).sum(dim=(1, 2, 3, 4)) + conv2.bias.pow(2) + bn2.weight.pow(2) + bn2.bias.pow(2)
              + conv3.weight.pow(2).sum(dim=(0, 2, 3, 4))).detach().double()
    assert torch.allclose(groups["conv2"].sq_norms(), expect)
    kept, masks = project(groups, {"conv2": 0.5})
    apply_masks(masks)
    drop = torch.nonzero(~kept["conv2"]).flatten()
    assert (conv2.weight[drop] == 0).all() and (bn2.bias[drop] == 0).all() and (conv3.weight[:, drop] == 0).all()
    assert int(kept["conv2"].sum()) == 16


@pytest.mark.parametrize("ratios", [{"conv2": 0.7, "conv3": 0.82}, {"conv3": 0.5, "fc1": 0.5, "fc2": 0.25},
                                    {"conv1": 0.3, "conv2": 0.5, "fc1": 0.5}])  # Table 5.3 prunes conv1 too
def test_removed_model_equals_masked_model_and_param_count(ratios):
    net = _net()
    x = _inputs(net)
    graph, groups = _groups(net, ratios)
    kept, masks = project(groups, ratios)
    apply_masks(masks)
    masked = copy.deepcopy(net)
    physically_prune(graph, groups, kept)
    cfg = pruned_planner_config(net)
    rebuilt = QNetwork(cfg)
    rebuilt.load_state_dict(net.state_dict())  # the config really describes the smaller weights
    rebuilt.eval()
    with torch.no_grad():
        assert torch.allclose(rebuilt(*x), masked(*x), atol=1e-6)
    # expected parameter count from the kept channel counts, worked out by hand
    ch = {"conv1": 16, "conv2": 32, "conv3": 64, "fc1": 128, "fc2": 128}
    for k, r in ratios.items():
        ch[k] = keep_count(ch[k], r)
    c1, c2, c3, f1, f2 = ch["conv1"], ch["conv2"], ch["conv3"], ch["fc1"], ch["fc2"]
    k3 = net.config["layers"][7]["kernel"]
    expect = (1 * 27 * c1 + c1 + 2 * c1 + c1 * 27 * c2 + c2 + 2 * c2 + c2 * k3 ** 3 * c3 + c3 + 2 * c3
              + (c3 + 9) * f1 + f1 + f1 * f2 + f2 + f2 * 26 + 26)
    assert count_params(cfg) == expect == sum(p.numel() for p in rebuilt.parameters())


def test_removing_already_zero_groups_keeps_outputs_identical():
    net = _net()
    x = _inputs(net)
    with torch.no_grad():
        net.layers[4].weight[:5] = 0
        net.layers[4].bias[:5] = 0
        net.layers[5].weight[:5] = 0
        net.layers[5].bias[:5] = 0
        y0 = net(*x)
    small, kept = prune_planner_oneshot(net, {"conv2": 5 / 32})
    assert not kept["conv2"][:5].any() and kept["conv2"][5:].all()
    with torch.no_grad():
        assert torch.allclose(small(*x), y0, atol=1e-6)


@pytest.mark.parametrize("every", ["minibatch", "episode"])
def test_admm_penalty_drives_w_towards_the_sparse_set(every):
    torch.manual_seed(0)
    model = nn.Sequential(nn.Linear(6, 12), nn.ReLU(), nn.Linear(12, 3))
    x = torch.randn(64, 6)
    y = torch.randn(64, 3)
    graph, groups = dependency_groups(model, x[:2], {"fc1": model[0]})
    ratios = {"fc1": 0.5}
    _, masks = project(groups, ratios)
    tensors = {k: t for k, (t, _) in masks.items()}
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)

    def train_fn(penalty):
        for _ in range(40):
            loss = nn.functional.mse_loss(model(x), y) + penalty()
            opt.zero_grad()
            loss.backward()
            opt.step()
            penalty.after_update()

    res = admm_round(groups, ratios, tensors, train_fn, rho0=1e-2, penalty_episodes=4, every=every)
    r = res["residuals"]
    assert r[-1] < 0.2 * r[0] and r[-1] < r[1] < r[0]
    # Algorithm 2 updates Z and U after every minibatch; 'episode' once per penalty episode
    assert res["zu_updates"] == (4 * 40 if every == "minibatch" else 4)


def test_masks_survive_retraining():
    from train.dqn import DQNConfig
    from train.planner_env import PlannerEnvConfig
    from train.prune import Learner, PruneConfig

    net = _net(size=6)
    graph, groups = _groups(net, {"conv3": 0.5, "fc1": 0.5})
    kept, masks = project(groups, {"conv3": 0.5, "fc1": 0.5})
    apply_masks(masks)
    cfg = DQNConfig(size=6, num_envs=4, learning_starts=32, updates_per_step=1, buffer_size=500)
    learner = Learner(net, cfg, PlannerEnvConfig(size=6), PruneConfig(lr=1e-2), episode0=0)
    learner.run(3, masks=masks)
    assert learner.updates > 0
    for t, m in masks.values():
        assert (t[m == 0] == 0).all()


@pytest.mark.parametrize("loss,double", [("huber", True), ("mse", False)])
def test_learner_update_is_the_dqn_td_loss(loss, double):
    """Pruning's update computes train/dqn.py's td_loss under the run's training config."""
    from train.dqn import DQNConfig, td_loss
    from train.planner_env import PlannerEnvConfig
    from train.prune import Learner, PruneConfig

    cfg = DQNConfig(size=6, num_envs=4, learning_starts=32, updates_per_step=1, buffer_size=500, loss=loss,
                    double=double)
    learner = Learner(_net(size=6), cfg, PlannerEnvConfig(size=6), PruneConfig(), episode0=0)
    learner.restore_replay(64)
    rng_state = copy.deepcopy(learner.replay.rng.bit_generator.state)
    net, target = copy.deepcopy(learner.net), copy.deepcopy(learner.target)
    got = learner._update(None, None)
    learner.replay.rng.bit_generator.state = rng_state
    assert got == float(td_loss(net, target, learner.replay.sample(cfg.batch_size), cfg).detach())


def test_parse_ratios_rejects_bad_input():
    assert parse_ratios("conv2=0.7,conv3=0.82") == {"conv2": 0.7, "conv3": 0.82}
    for bad in ["conv2", "conv2=x", "conv2=1.0", "conv2=-0.1", ""]:
        with pytest.raises(InputError):
            parse_ratios(bad)
    with pytest.raises(InputError, match="kept unpruned"):
        prune_planner_oneshot(_net(), {"out": 0.5})


def test_pruned_tracker_checkpoint(tmp_path):
    from train.prune import prune_tracker
    from train.td3 import KIND as TKIND
    from train.td3 import Actor, build_actor

    torch.manual_seed(0)
    actor = Actor(36)
    cfg = {"input_dim": 36, "layers": [
        {"name": f"net.{2 * i}", "type": "linear", "in": a, "out": b, "activation": "relu" if i < 3 else "leaky_relu",
         **({"negative_slope": 0.01} if i == 3 else {})}
        for i, (a, b) in enumerate(zip([36, 64, 128, 128], [64, 128, 128, 4]))]}
    src = save_checkpoint(tmp_path / "a.pt", TKIND, cfg, actor.folded_state_dict())
    s = prune_tracker(src, tmp_path / "b.pt", "net.0=0.5,net.4=0.25")
    ck = load_checkpoint(tmp_path / "b.pt", kind=TKIND)
    net = build_actor(ck["config"], ck["state_dict"])
    assert s["widths"] == [36, 32, 128, 96, 4]
    expected = 36 * 32 + 32 + 32 * 128 + 128 + 128 * 96 + 96 + 96 * 4 + 4
    assert sum(p.numel() for p in net.parameters()) == s["params_after"] == expected
    assert s["max_abs_diff_masked_vs_removed"] < 1e-5


CLI = ("import edgeflight_cli.main as m\nfrom edgeflight_cli import prune_cmds\ng = m.Groups()\n"
       "prune_cmds.register(m.app, g)\nfor k, v in g.items():\n    m.app.add_typer(v, name=k)\nm.main()\n")


BAD = [
    ["planner", "--from", "/nonexistent.pt", "--out", "{out}"],
    ["planner", "--from", "{ckpt}", "--ratios", "conv2=abc", "--out", "{out}"],
    ["planner", "--from", "{ckpt}", "--ratios", "out=0.5", "--out", "{out}"],
    ["planner", "--from", "{ckpt}", "--ratios", "nolayer=0.5", "--out", "{out}"],
    ["planner", "--from", "{ckpt}", "--ratios", "conv2=1.5", "--out", "{out}"],
    ["tracker", "--from", "{ckpt}", "--ratios", "net.0=0.5", "--out", "{out}"],
]


def _bad_args(tmp_path, args):
    net = _net()
    ckpt = save_checkpoint(tmp_path / "p.pt", KIND, net.config, net.state_dict())
    return [a.format(ckpt=ckpt, out=tmp_path / "o.pt") for a in args]


@pytest.mark.parametrize("args", [BAD[0], BAD[2]])
def test_cli_bad_input_exit_2_one_line_subprocess(tmp_path, args):
    proc = subprocess.run([sys.executable, "-c", CLI, "prune", *_bad_args(tmp_path, args)], capture_output=True,
                          text=True, cwd=ROOT, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert "Traceback" not in proc.stderr and proc.stdout == ""
    assert not (tmp_path / "o.pt").exists()


@pytest.mark.parametrize("args", BAD)
def test_cli_bad_input_exit_2_in_process(tmp_path, args):
    import typer
    from typer.testing import CliRunner

    from edgeflight_cli import prune_cmds
    from edgeflight_cli.main import Groups

    app, groups = typer.Typer(), Groups()
    prune_cmds.register(app, groups)
    for k, v in groups.items():
        app.add_typer(v, name=k)
    result = CliRunner().invoke(app, ["prune", *_bad_args(tmp_path, args)])
    assert result.exit_code == 2, result.output
    assert not (tmp_path / "o.pt").exists()


def test_prune_planner_end_to_end_algorithm_2(tmp_path):
    """A tiny whole run: conv1 pruned too, Z/U stepped per minibatch, FLOPs counted by torch,
    the pruned checkpoint loads and is physically smaller."""
    from train.dqn import DQNConfig
    from train.prune import PruneConfig, prune_planner

    net = _net(size=6)
    tc = DQNConfig(size=6, num_envs=4, learning_starts=16, updates_per_step=1, buffer_size=300, batch_size=8)
    src = save_checkpoint(tmp_path / "p.pt", KIND, net.config, net.state_dict(),
                          meta={"train_config": dataclasses.asdict(tc)})
    pcfg = PruneConfig(ratios={"conv1": 0.25, "conv2": 0.5, "fc1": 0.5}, rounds=1, penalty_episodes=2,
                       episodes_per_penalty=2, retrain_episodes=2, restore_transitions=32, loss="mse")
    s = prune_planner(src, tmp_path / "q.pt", pcfg)
    ck = load_checkpoint(tmp_path / "q.pt", kind=KIND)
    assert s["layers"]["conv1"] == {"before": 16, "after": 12}
    assert ck["config"]["layers"][0]["out_channels"] == 12
    (point,) = s["history"]
    assert point["zu_updates"] > pcfg.penalty_episodes  # one Z/U step per minibatch, not per episode
    assert s["admm_training_flops"] > 0 and s["retrain_training_flops"] > 0
    assert s["prune_config"]["loss"] == "mse" and s["params_after"] < s["params_before"]
    assert s["max_abs_diff_masked_vs_removed"] < 1e-5


def test_bias_term_shrinks_the_biases():
    """Algorithm 2's lambda ||b||^2: with a large lambda the conv/linear biases decay; with 0 they do not."""
    from train.dqn import DQNConfig
    from train.planner_env import PlannerEnvConfig
    from train.prune import Learner, PruneConfig

    cfg = DQNConfig(size=6, num_envs=4, learning_starts=16, updates_per_step=1, buffer_size=300, batch_size=8)
    norms = {}
    for lam in (0.0, 10.0):
        learner = Learner(_net(size=6), cfg, PlannerEnvConfig(size=6), PruneConfig(lr=1e-2, bias_l2=lam, seed=3),
                          episode0=0)
        learner.restore_replay(32)
        with torch.no_grad():  # the network starts with zero biases: give them something to shrink
            for b in learner.biases:
                b.uniform_(0.5, 1.0)
        before = sum(float(b.detach().pow(2).sum()) for b in learner.biases)
        for _ in range(30):
            learner._update(None, None)
        norms[lam] = sum(float(b.detach().pow(2).sum()) for b in learner.biases) / before
    assert norms[10.0] < 0.5 * norms[0.0]
