"""The per-kind checkpoint adapters against the trainers' own torch networks (train/dqn.py,
train/td3.py): export reads only the file, and must reproduce what the trainer computes."""

import numpy as np
import pytest
import torch

from export.checkpoint import graph_from_checkpoint, load_checkpoint_file
from export.golden import GoldenModel
from export.quantize import quantize_graph
from train.checkpoint import save_checkpoint
from uav.errors import InputError

TOLERANCE_LSB = 8


def _planner_ckpt(tmp_path, size):
    from train.dqn import KIND
    from train.planner_net import QNetwork, network_config

    torch.manual_seed(size)
    cfg = network_config("default", size)
    net = QNetwork(cfg)
    with torch.no_grad():
        for m in net.modules():
            if isinstance(m, torch.nn.BatchNorm3d):
                m.running_mean.normal_(0, 0.3)
                m.running_var.uniform_(0.5, 2.0)
                m.weight.uniform_(0.5, 1.5)
                m.bias.normal_(0, 0.1)
    net.eval()
    return net, save_checkpoint(tmp_path / f"planner{size}.pt", KIND, cfg, net.state_dict())


def _planner_obs(n, size, seed):
    from uav.world import encode, generate_scenarios

    sc = generate_scenarios(n, seed, size=size, obstacles=(0, min(25, size**3 // 4)))
    rng = np.random.default_rng(seed)
    grid = encode(sc.occupancy, sc.target, sc.start).astype(np.float64)
    state = np.concatenate([(sc.start - sc.target).astype(float), rng.normal(0, 0.7, (n, 3)),
                            rng.normal(0, 1.5, (n, 3))], axis=1)
    return grid, state


@pytest.mark.parametrize("size", [10, 5])  # 5: the ceil-mode pool has a partial window
def test_planner_checkpoint_matches_qnetwork(tmp_path, size):
    net, path = _planner_ckpt(tmp_path, size)
    g = graph_from_checkpoint(load_checkpoint_file(path), kind="planner_dqn")
    grid, state = _planner_obs(200, size, seed=1)
    with torch.no_grad():
        ref = net(torch.as_tensor(grid, dtype=torch.float32), torch.as_tensor(state, dtype=torch.float32))
    ref = ref.double().numpy()
    feeds = {"grid": grid[:, None], "state": state}
    assert np.max(np.abs(g.forward(feeds)["q"] - ref)) < 1e-4  # float32 torch vs float64 numpy
    calib_grid, calib_state = _planner_obs(300, size, seed=2)
    bundle = quantize_graph(g, {"grid": calib_grid[:, None], "state": calib_state})
    got = GoldenModel(bundle).predict(feeds)["q"]
    lsb = 2.0 ** -bundle.outputs[0]["frac_bits"]
    assert np.max(np.abs(got - ref)) <= TOLERANCE_LSB * lsb + 1e-4
    assert np.mean(got.argmax(1) == ref.argmax(1)) >= 0.97


def _tracker_ckpt(tmp_path, extended=False, with_layers=True):
    from train.td3 import KIND, Actor, actor_config
    from uav.dynamics import QuadrotorParams

    dim = 42 if extended else 36
    torch.manual_seed(dim)
    actor = Actor(dim)
    with torch.no_grad():
        actor.obs_std.uniform_(0.5, 2.0)
        actor.obs_mean.normal_(0, 0.3)
        actor.net[-2].weight.mul_(10.0)  # spread the outputs so both LeakyReLU sides are used
        actor.net[-2].bias.zero_()
    cfg = actor_config(dim, extended, (64, 128, 128), QuadrotorParams(), 0.01)
    if not with_layers:
        cfg = {k: v for k, v in cfg.items() if k not in ("layers",)}
    return actor.eval(), cfg, save_checkpoint(tmp_path / f"tracker{dim}.pt", KIND, cfg, actor.folded_state_dict())


@pytest.mark.parametrize("extended,with_layers", [(False, True), (True, True), (False, False)])
def test_tracker_checkpoint_matches_actor(tmp_path, extended, with_layers):
    from export.calibration import synthetic_tracker
    from export.pipeline import loss_report

    actor, cfg, path = _tracker_ckpt(tmp_path, extended, with_layers)
    g = graph_from_checkpoint(load_checkpoint_file(path), kind="tracker_actor")
    feeds = synthetic_tracker(g, 400, seed=3)
    with torch.no_grad():
        ref = actor(torch.as_tensor(feeds["state"], dtype=torch.float32)).double().numpy()
    assert np.max(np.abs(g.forward(feeds)["action"] - ref)) < 1e-4
    from export.bundle import decode, encode

    bundle = decode(encode(quantize_graph(g, synthetic_tracker(g, 400, seed=4))))  # the bundle, as written
    assert bundle.outputs[0]["scale"] == cfg["output_scaling"]["gain"]
    es = bundle.inputs[0]["element_shift"]
    if with_layers:  # layout known: the position slot (identically 0) and rotation entries get extra bits
        assert es[18:21] == [15, 15, 15] and min(es[27:36]) >= 1
    assert any("2^-7" in n for n in bundle.meta["notes"])  # slope 0.01 became 1/128, and says so
    got = GoldenModel(bundle).predict_raw(feeds)["action"]
    lsb = 2.0 ** -bundle.outputs[0]["frac_bits"]
    pos = ref >= 0  # on the positive side the networks are the same function
    assert np.max(np.abs(got - ref)[pos]) <= TOLERANCE_LSB * lsb + 1e-4
    neg = ~pos
    assert neg.any() and np.max(np.abs(got[neg] - ref[neg] * 0.78125)) <= TOLERANCE_LSB * lsb + 1e-4
    rep = loss_report(g, bundle, feeds)["outputs"]["action"]
    # the applied command clip(offset + gain * y) is what flies: the slope change vanishes there
    assert rep["command_max_error_of_range"] < 1e-3


def test_wrong_kind_and_unknown_kind(tmp_path):
    _, _, path = _tracker_ckpt(tmp_path)
    data = load_checkpoint_file(path)
    with pytest.raises(InputError, match="expected 'planner_dqn'"):
        graph_from_checkpoint(data, kind="planner_dqn")
    p = save_checkpoint(tmp_path / "c.pt", "critic", {}, {"w": torch.zeros(2, 2)})
    with pytest.raises(InputError, match="cannot export a 'critic'"):
        graph_from_checkpoint(load_checkpoint_file(p))
