"""BatchNorm folding, input-scale folding and activation fusion leave the float network unchanged."""

import numpy as np
import pytest
import torch

from export.graph import fold_batchnorm, fold_scales, fuse_activations, graph_from_layers, prepare
from uav.errors import InputError

from export_testnets import planner_inputs


def test_bn_folding_equals_unfolded_float_model(planner):
    net, g = planner
    feeds = planner_inputs(64, seed=2)
    folded = fold_batchnorm(g)
    assert not any(n.op == "batchnorm" for n in folded.nodes)
    assert len(folded.nodes) == len(g.nodes) - 2
    a = g.forward(feeds)["q"]
    b = folded.forward(feeds)["q"]
    c = prepare(g).forward(feeds)["q"]
    with torch.no_grad():
        ref = net(torch.as_tensor(feeds["grid"]), torch.as_tensor(feeds["state"])).numpy()
    assert np.max(np.abs(a - ref)) < 1e-10  # the numpy float reference is torch's network
    assert np.max(np.abs(b - a)) < 1e-10 and np.max(np.abs(c - a)) < 1e-10


def _conv_pool_bn(gamma_sign):
    torch.manual_seed(1)
    conv, bn = torch.nn.Conv3d(1, 3, 2), torch.nn.BatchNorm3d(3)
    with torch.no_grad():
        bn.weight.copy_(torch.tensor([0.7, 1.3 * gamma_sign, 0.0]))
        bn.running_mean.normal_()
        bn.running_var.uniform_(0.5, 2)
    state = {**{f"conv.{k}": v.double().numpy() for k, v in conv.state_dict().items()},
             **{f"bn.{k}": v.double().numpy() for k, v in bn.state_dict().items()}}
    layers = [{"op": "conv3d", "param": "conv", "name": "conv"}, {"op": "maxpool3d", "kernel": 2, "name": "pool"},
              {"op": "batchnorm", "param": "bn", "name": "bn"}, {"op": "relu", "name": "out"}]
    return graph_from_layers("t", "test", {"x": (1, 5, 5, 5)}, layers, state)


def test_bn_after_pool_folds_through_it_when_scales_are_non_negative():
    g = _conv_pool_bn(+1)
    x = {"x": np.random.default_rng(0).normal(size=(8, 1, 5, 5, 5))}
    p = prepare(g)
    assert [n.op for n in p.nodes] == ["conv3d", "maxpool3d"] and p.nodes[0].attrs["activation"] == "relu"
    assert np.max(np.abs(p.forward(x)["out"] - g.forward(x)["out"])) < 1e-12


def test_bn_after_pool_with_negative_gamma_stays_exact_as_a_per_channel_conv():
    # max(a x + c) != a max(x) + c for a < 0: folding before the pool would change the network,
    # so the BatchNorm must remain after the pool, as a diagonal 1x1x1 conv3d (ReLU fused).
    g = _conv_pool_bn(-1)
    x = {"x": np.random.default_rng(0).normal(size=(8, 1, 5, 5, 5))}
    p = prepare(g)
    assert [n.op for n in p.nodes] == ["conv3d", "maxpool3d", "conv3d"]
    bn_conv = p.nodes[2]
    assert bn_conv.attrs["activation"] == "relu" and bn_conv.arrays["weight"].shape == (3, 3, 1, 1, 1)
    w = bn_conv.arrays["weight"].reshape(3, 3)
    assert np.count_nonzero(w - np.diag(np.diag(w))) == 0 and np.diag(w)[1] < 0
    assert np.max(np.abs(p.forward(x)["out"] - g.forward(x)["out"])) < 1e-12
    # the wrong fold (BatchNorm moved before the pool) is really different on this network
    wrong = g.copy()
    wrong.nodes = [wrong.nodes[0], wrong.nodes[2], wrong.nodes[1], wrong.nodes[3]]
    wrong.nodes[1].inputs, wrong.nodes[2].inputs = [wrong.nodes[0].output], [wrong.nodes[1].output]
    wrong.nodes[1].output, wrong.nodes[2].output = "bn_first", wrong.nodes[3].inputs[0]
    wrong.nodes[2].inputs = ["bn_first"]
    assert np.max(np.abs(wrong.forward(x)["out"] - g.forward(x)["out"])) > 1e-3


def test_bn_not_after_a_layer_is_refused():
    rng = np.random.default_rng(0)
    state = {"bn.weight": np.ones(4), "bn.bias": np.zeros(4), "bn.running_mean": np.zeros(4),
             "bn.running_var": np.ones(4), "fc.weight": rng.normal(size=(2, 4)), "fc.bias": np.zeros(2)}
    g = graph_from_layers("t", "test", {"x": (4,)}, [{"op": "batchnorm", "param": "bn"},
                                                     {"op": "dense", "param": "fc"}], state)
    with pytest.raises(InputError, match="cannot be folded"):
        fold_batchnorm(g)


def test_input_scales_fold_into_conv_and_through_concat():
    rng = np.random.default_rng(5)
    state = {"conv.weight": rng.normal(size=(2, 1, 3, 3, 3)), "conv.bias": rng.normal(size=2),
             "fc.weight": rng.normal(size=(3, 2 * 27 + 4)), "fc.bias": rng.normal(size=3)}
    layers = [{"op": "mul", "input": "grid", "value": 0.1, "name": "gs"},
              {"op": "mul", "input": "vec", "value": 0.25, "name": "vs"},
              {"op": "conv3d", "param": "conv", "input": "gs", "padding": 1, "name": "conv"},
              {"op": "relu", "name": "r"}, {"op": "flatten", "name": "f"},
              {"op": "concat", "inputs": ["f", "vs"], "name": "j"}, {"op": "dense", "param": "fc", "name": "y"}]
    g = graph_from_layers("t", "test", {"grid": (1, 3, 3, 3), "vec": (4,)}, layers, state)
    feeds = {"grid": rng.normal(size=(6, 1, 3, 3, 3)) * 10, "vec": rng.normal(size=(6, 4))}
    f = fold_scales(g)
    assert not any(n.op == "mul" for n in f.nodes)
    assert np.max(np.abs(f.forward(feeds)["y"] - g.forward(feeds)["y"])) < 1e-12


def test_activation_not_after_a_layer_is_refused():
    g = graph_from_layers("t", "test", {"x": (3,)}, [{"op": "relu"}], {})
    with pytest.raises(InputError, match="does not follow"):
        fuse_activations(g)


def test_per_element_input_shifts_are_exact_and_quantize_with_more_bits(tracker):
    from export.bundle import decode, encode
    from export.golden import GoldenModel
    from export.quantize import apply_element_shifts, element_shifts, quantize_graph

    g = tracker[1].copy()
    g.nodes[0].arrays["weight"][:, 18:] *= 50.0  # like a folded input normalisation with std 0.02
    rng = np.random.default_rng(3)
    x = rng.normal(0, 1, (300, 36)) * np.r_[np.full(18, 5.0), np.full(18, 0.02)]  # two ranges
    x[:, 20] = 0.0  # an element that never moves
    p = prepare(g)
    p.meta["input_bounds"] = {"state": np.r_[np.full(35, np.nan), 1.0]}
    k = element_shifts(p, {"state": x}, {"state": 11})["state"]
    assert k[0] == 0 and k[30] >= 5 and k[20] == 15  # small-range elements get more bits
    shifted = apply_element_shifts(p, {"state": k})
    ref = p.forward({"state": x})["action"]
    assert np.max(np.abs(shifted.forward({"state": np.ldexp(x, k)})["action"] - ref)) < 1e-12
    b = decode(encode(quantize_graph(g, {"state": x})))
    es = np.asarray(b.inputs[0]["element_shift"])
    f = b.inputs[0]["frac_bits"]
    m = GoldenModel(b)
    q = m.quantize_inputs({"state": x[:5]})["state"]
    assert np.array_equal(q, np.floor(np.ldexp(x[:5], f + es) + 0.5))  # element i: frac_bits + k_i
    plain = quantize_graph(g, {"state": x}, per_element_inputs=False)
    # the small-range half is now resolved: weight it up so its quantization dominates
    x_small = x.copy()
    x_small[:, :18] = 0.0
    ref_small = p.forward({"state": x_small})["action"]
    err_k = np.abs(m.predict({"state": x_small})["action"] - ref_small).mean()
    err_plain = np.abs(GoldenModel(plain).predict({"state": x_small})["action"] - ref_small).mean()
    assert err_k < 0.5 * err_plain
