"""Bundles from random weights, written with export's own graph/quantize/bundle code.

Owns: seeded random tracker-actor-like MLPs and planner-like Conv3d networks, for tests and
benchmarks until (and besides) the trained artifacts. Uses only export's public API
(`graph_from_layers`, `quantize_graph`, `write_bundle`), so the bundles are real ones.
Must not: import torch.
"""

from __future__ import annotations

import numpy as np

from export.bundle import Bundle
from export.graph import graph_from_layers
from export.quantize import quantize_graph
from uav.errors import InputError

ACTOR_SIZES = (36, 64, 128, 128, 4)  # the tracker's actor (42 inputs with the extended state)


def _he(rng, fan_in, shape):
    return rng.normal(0.0, np.sqrt(2.0 / fan_in), shape)


def random_mlp_bundle(sizes=ACTOR_SIZES, activation: str = "leaky_relu", seed: int = 0, calib: int = 256,
                      slope: float = 2.0**-7, name: str = "random_actor") -> Bundle:
    """A dense network sizes[0] -> ... -> sizes[-1] with `activation` between layers."""
    rng = np.random.default_rng(seed)
    layers, state = [], {}
    for i, (k, m) in enumerate(zip(sizes[:-1], sizes[1:])):
        state[f"fc{i}.weight"] = _he(rng, k, (m, k))
        state[f"fc{i}.bias"] = rng.normal(0.0, 0.1, m)
        layers.append({"op": "dense", "param": f"fc{i}", "name": f"fc{i}"})
        if i < len(sizes) - 2 and activation != "none":
            layers.append({"op": activation, **({"slope": slope} if activation == "leaky_relu" else {})})
    graph = graph_from_layers(name, "tracker_actor", {"state": (sizes[0],)}, layers, state)
    x = rng.normal(0.0, 1.0, (calib, sizes[0]))
    return quantize_graph(graph, {"state": x})


def random_planner_bundle(grid: int = 6, channels=(4, 8), fc: int = 16, actions: int = 26, seed: int = 0,
                          padding2: int = 1, calib: int = 64, name: str = "random_planner",
                          conv3: int | None = None) -> Bundle:
    """conv3d(1->c1, 3^3) + relu -> maxpool 2 -> conv3d(c1->c2, 3^3, padding2) + relu
    [-> conv3d(c2->conv3, kernel = the remaining map) + relu] -> flatten, concat with the
    9-vector -> dense fc + relu -> dense actions (the planner's structure, train/dqn.py;
    grid=10, channels=(16, 32), conv3=64, fc=128, padding2=0 is its default preset)."""
    rng = np.random.default_rng(seed)
    c1, c2 = channels
    state = {"conv1.weight": _he(rng, 27, (c1, 1, 3, 3, 3)), "conv1.bias": rng.normal(0, 0.1, c1),
             "conv2.weight": _he(rng, 27 * c1, (c2, c1, 3, 3, 3)), "conv2.bias": rng.normal(0, 0.1, c2)}
    s = (grid - 2) // 2
    s2 = s + 2 * padding2 - 2
    feat = c2 * s2**3
    if conv3:
        state["conv3.weight"] = _he(rng, c2 * s2**3, (conv3, c2, s2, s2, s2))
        state["conv3.bias"] = rng.normal(0, 0.1, conv3)
        feat = conv3
    state.update({"fc1.weight": _he(rng, feat + 9, (fc, feat + 9)), "fc1.bias": rng.normal(0, 0.1, fc),
                  "fc2.weight": _he(rng, fc, (actions, fc)), "fc2.bias": rng.normal(0, 0.1, actions)})
    layers = [
        {"op": "conv3d", "param": "conv1", "name": "conv1", "input": "grid", "stride": 1, "padding": 0},
        {"op": "relu", "name": "relu1"},
        {"op": "maxpool3d", "name": "pool1", "kernel": 2, "stride": 2},
        {"op": "conv3d", "param": "conv2", "name": "conv2", "stride": 1, "padding": padding2},
        {"op": "relu", "name": "relu2"},
    ] + ([{"op": "conv3d", "param": "conv3", "name": "conv3", "stride": 1, "padding": 0},
          {"op": "relu", "name": "relu3c"}] if conv3 else []) + [
        {"op": "flatten", "name": "features"},
        {"op": "concat", "name": "joined", "inputs": ["features", "state"]},
        {"op": "dense", "param": "fc1", "name": "fc1"},
        {"op": "relu", "name": "relu3"},
        {"op": "dense", "param": "fc2", "name": "q"},
    ]
    graph = graph_from_layers(name, "planner_q", {"grid": (1, grid, grid, grid), "state": (9,)}, layers, state)
    g = rng.integers(-1, 3, (calib, 1, grid, grid, grid)).astype(np.float64)
    v = rng.normal(0, 1, (calib, 9))
    return quantize_graph(graph, {"grid": g, "state": v})


def random_codes(bundle: Bundle, count: int, seed: int = 0, kind: str = "random") -> dict:
    """int16 input codes: 'random' (uniform over int16), 'max' (+32767), 'min' (-32767),
    'zeros', or 'calib' (normal, within the calibrated range)."""
    rng = np.random.default_rng(seed)
    out = {}
    for it in bundle.inputs:
        shape = (count,) + tuple(it["shape"])
        if kind == "random":
            q = rng.integers(-32768, 32768, shape)
        elif kind == "max":
            q = np.full(shape, 32767)
        elif kind == "min":
            q = np.full(shape, -32767)
        elif kind == "zeros":
            q = np.zeros(shape, dtype=np.int64)
        elif kind == "calib":
            q = np.clip(np.round(rng.normal(0, 1, shape) * 2.0 ** (it["frac_bits"])), -32768, 32767)
        else:
            raise InputError(f"unknown input kind {kind!r}")
        out[it["name"]] = q.astype(np.int16)
    return out


class _InputsOnly:
    """The one attribute export.calibration's recorders read from a graph (local adapter)."""

    def __init__(self, inputs: dict):
        self.inputs = inputs


def recorded_tracker_codes(bundle: Bundle, count: int, seed: int = 0) -> dict:
    """int16 codes of tracker observations recorded in closed-loop flight (the geometric
    controller flying seeded references, export.calibration.flown_tracker), quantized per
    docs/bundle-format.md 4.7. InputError for bundles whose input is not a 36/42 tracker state."""
    from export.calibration import flown_tracker
    from export.golden import GoldenModel

    if len(bundle.inputs) != 1 or tuple(bundle.inputs[0]["shape"]) not in ((36,), (42,)):
        raise InputError("recorded flight states exist for tracker bundles (one input of 36 or 42) only")
    name = bundle.inputs[0]["name"]
    states = flown_tracker(_InputsOnly({"state": tuple(bundle.inputs[0]["shape"])}), count, seed)["state"]
    return GoldenModel(bundle).quantize_inputs({name: states})


def random_residual_bundle(grid: int = 6, channels: int = 4, seed: int = 0, calib: int = 64, pool: str = "avgpool3d",
                           activation: str = "relu", name: str = "random_residual") -> Bundle:
    """conv3d(1->c, 3^3, padding 1) + relu -> `pool` 2 -> conv3d(c->c, 3^3, asymmetric
    padding (1,1,1 | 1,0,1)) + relu = a -> conv3d(c->c, 1^3) = b -> add(a, b) + `activation`
    -> flatten -> dense 5: the ops of the bring-your-own-model networks (average pool,
    residual add, conv with asymmetric padding)."""
    rng = np.random.default_rng(seed)
    c = channels
    state = {"conv1.weight": _he(rng, 27, (c, 1, 3, 3, 3)), "conv1.bias": rng.normal(0, 0.1, c),
             "conv2.weight": _he(rng, 27 * c, (c, c, 3, 3, 3)), "conv2.bias": rng.normal(0, 0.1, c),
             "conv3.weight": _he(rng, c, (c, c, 1, 1, 1)), "conv3.bias": rng.normal(0, 0.1, c)}
    s = grid // 2
    s2 = (s + 2 - 3 + 1, s + 1 - 3 + 1, s + 2 - 3 + 1)
    feat = c * int(np.prod(s2))
    state.update({"fc.weight": _he(rng, feat, (5, feat)), "fc.bias": rng.normal(0, 0.1, 5)})
    layers = [
        {"op": "conv3d", "param": "conv1", "name": "conv1", "input": "grid", "stride": 1, "padding": 1},
        {"op": "relu", "name": "relu1"},
        {"op": pool, "name": "pool1", "kernel": 2, "stride": 2},
        {"op": "conv3d", "param": "conv2", "name": "a", "stride": 1, "padding": [1, 1, 1, 1, 0, 1]},
        {"op": "relu", "name": "relu2"},
        {"op": "conv3d", "param": "conv3", "name": "b", "stride": 1, "padding": 0},
        {"op": "add", "name": "res", "inputs": ["relu2", "b"]},
    ] + ([{"op": activation, "name": "act3"}] if activation != "none" else []) + [
        {"op": "flatten", "name": "features"},
        {"op": "dense", "param": "fc", "name": "q"},
    ]
    graph = graph_from_layers(name, "planner_q", {"grid": (1, grid, grid, grid)}, layers, state)
    g = rng.integers(-1, 3, (calib, 1, grid, grid, grid)).astype(np.float64)
    return quantize_graph(graph, {"grid": g})


def random_wave_bundle(grid: int = 4, channels: int = 2, seed: int = 0, calib: int = 64,
                       name: str = "random_wave") -> Bundle:
    """The planner's wave propagation in small, on 1-channel maps: cost = conv3d(1->1, 1^3) and
    h = conv3d(1->1, 3^3, padding 2) on the grid -> maxpool 3 stride 1 -> add(h, cost) + relu
    -> conv3d(1->c, 3^3, padding 1) + relu -> conv3d(c->1, 1^3) -> flatten -> dense 4."""
    rng = np.random.default_rng(seed)
    c = channels
    state = {"cost.weight": _he(rng, 1, (1, 1, 1, 1, 1)), "cost.bias": rng.normal(0, 0.1, 1),
             "h.weight": _he(rng, 27, (1, 1, 3, 3, 3)), "h.bias": rng.normal(0, 0.1, 1),
             "f.weight": _he(rng, 27, (c, 1, 3, 3, 3)), "f.bias": rng.normal(0, 0.1, c),
             "g1.weight": _he(rng, c, (1, c, 1, 1, 1)), "g1.bias": rng.normal(0, 0.1, 1),
             "fc.weight": _he(rng, grid**3, (4, grid**3)), "fc.bias": rng.normal(0, 0.1, 4)}
    layers = [
        {"op": "conv3d", "param": "cost", "name": "cost", "input": "grid", "stride": 1, "padding": 0},
        {"op": "conv3d", "param": "h", "name": "h", "input": "grid", "stride": 1, "padding": 2},
        {"op": "maxpool3d", "name": "v", "kernel": 3, "stride": 1},
        {"op": "add", "name": "wave", "inputs": ["v", "cost"]},
        {"op": "relu", "name": "wave_relu"},
        {"op": "conv3d", "param": "f", "name": "f", "stride": 1, "padding": 1},
        {"op": "relu", "name": "f_relu"},
        {"op": "conv3d", "param": "g1", "name": "g1", "stride": 1, "padding": 0},
        {"op": "flatten", "name": "features"},
        {"op": "dense", "param": "fc", "name": "q"},
    ]
    graph = graph_from_layers(name, "planner_q", {"grid": (1, grid, grid, grid)}, layers, state)
    g = rng.integers(-1, 3, (calib, 1, grid, grid, grid)).astype(np.float64)
    return quantize_graph(graph, {"grid": g})


def random_rows_bundle(grid=(3, 4, 5), channels=(3, 5, 4, 2), seed: int = 0, calib: int = 64,
                       name: str = "random_rows") -> Bundle:
    """The shipped planner's wave step in small, on multi-channel maps: enc = conv3d(1->c0, 1^3)
    + relu on the grid, fu = conv3d(c0->2, 1^3) + relu; conv3d(c0->c1, 3^3, padding 1) + relu
    -> conv3d(c1->c2, 1^3) + relu -> conv3d(c2->c3, 1^3) + relu -> conv3d(c3->1, 1^3) + relu
    = d; add(conv3d(d: 1->6, 3^3, padding 1), conv3d(fu: 2->6, 3^3, padding 1)) + relu ->
    conv3d(6->5, 1^3) + relu -> global maxpool -> flatten -> dense 4. grid = (D, H, W)."""
    rng = np.random.default_rng(seed)
    c0, c1, c2, c3 = channels
    gd, gh, gw = grid
    state = {}

    def conv(key, m, c, k):
        state[f"{key}.weight"] = _he(rng, c * k**3, (m, c, k, k, k))
        state[f"{key}.bias"] = rng.normal(0, 0.1, m)

    for key, m, c, k in (("enc", c0, 1, 1), ("fu", 2, c0, 1), ("a", c1, c0, 3), ("b", c2, c1, 1), ("c", c3, c2, 1),
                         ("d", 1, c3, 1), ("rd", 6, 1, 3), ("rf", 6, 2, 3), ("e", 5, 6, 1)):
        conv(key, m, c, k)
    state.update({"fc.weight": _he(rng, 5, (4, 5)), "fc.bias": rng.normal(0, 0.1, 4)})

    def c3d(key, inp=None, pad=0, relu=True):
        out = [{"op": "conv3d", "param": key, "name": key, "stride": 1, "padding": pad}
               | ({"input": inp} if inp else {})]
        return out + ([{"op": "relu", "name": f"{key}_relu"}] if relu else [])

    layers = (c3d("enc", "grid") + c3d("fu") + c3d("a", "enc_relu", 1) + c3d("b") + c3d("c") + c3d("d")
              + c3d("rd", "d_relu", 1, relu=False) + c3d("rf", "fu_relu", 1, relu=False)
              + [{"op": "add", "name": "sum", "inputs": ["rd", "rf"]}, {"op": "relu", "name": "sum_relu"}]
              + c3d("e") + [{"op": "maxpool3d", "name": "pool", "kernel": list(grid), "stride": list(grid)},
                            {"op": "flatten", "name": "features"}, {"op": "dense", "param": "fc", "name": "q"}])
    graph = graph_from_layers(name, "planner_q", {"grid": (1, gd, gh, gw)}, layers, state)
    g = rng.integers(-1, 3, (calib, 1, gd, gh, gw)).astype(np.float64)
    return quantize_graph(graph, {"grid": g})
