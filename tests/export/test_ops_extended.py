"""The ops beyond the shipped networks' (average pool, residual add, clip/ReLU6, sigmoid/tanh
lookup tables, channel concat of 4-D values, asymmetric padding, diagonal layers for
BatchNorms and activations that follow no layer): float graph -> bundle, golden == C bit for
bit on extreme, random and calibrated codes, and int16 error small against float."""

import shutil

import numpy as np
import pytest

from export.bundle import decode, encode
from export.c_export import compile_c, run_c, write_c
from export.golden import GoldenModel
from export.graph import graph_from_layers
from export.pipeline import extreme_codes
from export.quantize import quantize_graph


def _state(rng, spec: dict) -> dict:
    return {k: rng.normal(0, 0.4, shape) for k, shape in spec.items()}


def residual_cnn(seed=0):
    """conv (asymmetric padding) -> bn -> relu6 -> [conv a | conv b] add -> relu -> avgpool ->
    concat(channels) with a second branch -> global average pool -> flatten -> dense -> tanh/sigmoid."""
    rng = np.random.default_rng(seed)
    state = _state(rng, {"c1.weight": (4, 2, 1, 3, 3), "c1.bias": (4,), "c2.weight": (4, 4, 1, 3, 3),
                         "c2.bias": (4,), "c3.weight": (3, 4, 1, 1, 1), "c3.bias": (3,),
                         "fc.weight": (5, 7), "fc.bias": (5,), "fc2.weight": (2, 5), "fc2.bias": (2,)})
    state.update({"bn.weight": rng.uniform(0.5, 1.5, 4), "bn.bias": rng.normal(0, 0.1, 4),
                  "bn.running_mean": rng.normal(0, 0.1, 4), "bn.running_var": rng.uniform(0.5, 2, 4)})
    layers = [
        {"op": "conv3d", "param": "c1", "padding": [0, 1, 0, 0, 1, 2], "name": "c1"},
        {"op": "batchnorm", "param": "bn", "name": "bn"},
        {"op": "clip", "min": 0.0, "max": 6.0, "name": "relu6"},
        {"op": "conv3d", "param": "c2", "padding": [0, 1, 1], "name": "c2"},
        {"op": "add", "inputs": ["relu6", "c2"], "name": "res"},
        {"op": "relu", "name": "r2"},
        {"op": "avgpool3d", "kernel": [1, 2, 3], "stride": [1, 2, 3], "name": "pool"},
        {"op": "conv3d", "param": "c3", "name": "c3"},
        {"op": "concat", "inputs": ["pool", "c3"], "name": "cat"},
        {"op": "avgpool3d", "kernel": [1, 3, 2], "stride": [1, 1, 1], "name": "gap"},
        {"op": "flatten", "name": "f"},
        {"op": "dense", "param": "fc", "name": "fc"},
        {"op": "lut", "function": "tanh", "name": "t"},
        {"op": "dense", "param": "fc2", "name": "fc2"},
        {"op": "lut", "function": "sigmoid", "name": "s"},
    ]
    return graph_from_layers("rescnn", "test", {"x": (2, 1, 6, 6)}, layers, state)


def orphans(seed=1):
    """A BatchNorm and a LeakyReLU at the input (no layer to fold into), a mul after a dense."""
    rng = np.random.default_rng(seed)
    state = _state(rng, {"fc.weight": (3, 5), "fc.bias": (3,)})
    state.update({"bn.weight": rng.uniform(0.5, 1.5, 5), "bn.bias": rng.normal(0, 0.1, 5),
                  "bn.running_mean": rng.normal(0, 0.1, 5), "bn.running_var": rng.uniform(0.5, 2, 5)})
    layers = [{"op": "batchnorm", "param": "bn", "name": "bn"}, {"op": "leaky_relu", "slope": 0.25, "name": "lr"},
              {"op": "dense", "param": "fc", "name": "fc"}, {"op": "mul", "value": 3.0, "name": "m"}]
    return graph_from_layers("orphans", "test", {"x": (5,)}, layers, state)


@pytest.fixture(scope="module", params=["rescnn", "orphans"])
def case(request):
    g = residual_cnn() if request.param == "rescnn" else orphans()
    rng = np.random.default_rng(7)
    feeds = {k: rng.normal(0, 1, (300, *s)) for k, s in g.inputs.items()}
    calib = {k: v[:200] for k, v in feeds.items()}
    test = {k: v[200:] for k, v in feeds.items()}
    return g, quantize_graph(g, calib), test


def test_bundle_has_the_new_ops_and_round_trips(case):
    g, b, _ = case
    ops = {layer["op"] for layer in b.layers}
    if g.name == "rescnn":
        assert {"add", "avgpool3d", "lut", "concat"} <= ops
        assert any(layer.get("activation") == "clip" for layer in b.layers)
        assert any(len(layer.get("padding", [])) == 6 for layer in b.layers)
    back = decode(encode(b))
    x = extreme_codes(b, 16)
    assert all(np.array_equal(GoldenModel(back).run_codes(x)[k], v) for k, v in GoldenModel(b).run_codes(x).items())


def test_int16_error_is_small_against_float(case):
    g, b, test = case
    ref = g.forward(test)
    got = GoldenModel(b).predict_raw(test)
    for k in ref:
        rng = np.ptp(ref[k], axis=0).max()
        assert np.max(np.abs(got[k] - ref[k])) < 0.005 * rng, k


@pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not installed")
def test_c_kernel_equals_golden_bit_for_bit(case, tmp_path):
    g, b, test = case
    model = GoldenModel(b)
    codes = extreme_codes(b, 200, seed=3)
    real = model.quantize_inputs(test)
    codes = {k: np.concatenate([codes[k], real[k]]) for k in codes}
    write_c(b, tmp_path)
    exe = compile_c(tmp_path, b.name)
    got = run_c(exe, b, codes)
    want = model.run_codes(codes)
    for k in want:
        assert np.array_equal(got[k], want[k])
