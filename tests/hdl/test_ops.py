"""Ops of the bring-your-own-model networks on the MAC array: average pool, residual add and
conv with asymmetric padding, bit-exact against the golden model in the compiler's numpy
model (every lane count) and in the RTL (Amaranth simulation, cycles = predicted); what the
array cannot run (lookup tables, clip activations, pools past the edge) is refused with one
line naming the layer and the op."""

import copy

import numpy as np
import pytest

from export.golden import GoldenModel
from hdl.compiler import compile_bundle
from hdl.params import ArrayConfig
from hdl.program_model import execute
from hdl.testbundles import random_codes, random_residual_bundle
from hdl.verify import verify
from uav.errors import InputError


@pytest.fixture(scope="module")
def residual():
    return random_residual_bundle(grid=6, channels=4, seed=1)


@pytest.mark.parametrize("lanes", [1, 2, 4, 8, 16])
def test_numpy_model_bit_exact(residual, lanes):
    prog = compile_bundle(residual, ArrayConfig(lanes=lanes))
    assert [op.op for op in prog.layers] == ["conv3d", "avgpool3d", "conv3d", "conv3d", "add", "dense"]
    for kind in ("random", "max", "min", "calib"):
        x = random_codes(residual, 4, seed=lanes, kind=kind)
        got, want = execute(prog, x), GoldenModel(residual).run_codes(x)
        assert all(np.array_equal(got[k], want[k]) for k in want), kind


def test_rtl_bit_exact_and_cycles(residual):
    prog = compile_bundle(residual, ArrayConfig(lanes=4))
    x = {k: np.concatenate([random_codes(residual, 1, 5, kind)[k] for kind in ("calib", "max")]) for k in prog.inputs}
    rep = verify(residual, prog, x)
    assert rep["mismatches"] == 0 and rep["cycles_match_prediction"]


def _with(bundle, **changes):
    b = copy.deepcopy(bundle)
    for name, fields in changes.items():
        layer = next(ly for ly in b.layers if ly["name"] == name)
        layer.update(fields)
    return b


def test_unsupported_refused_in_one_line(residual):
    with pytest.raises(InputError, match=r"layer 'res': activation 'clip' of op 'add' is not supported"):
        compile_bundle(_with(residual, res={"activation": "clip", "clip_min": 0, "clip_max": 100}))
    with pytest.raises(InputError, match=r"layer 'sig': op 'lut' is not supported by the MAC array") as err:
        compile_bundle(_lut_bundle(), ArrayConfig(lanes=2))
    assert "\n" not in str(err.value)


def _lut_bundle():
    from export.graph import graph_from_layers
    from export.quantize import quantize_graph

    rng = np.random.default_rng(0)
    state = {"fc.weight": rng.normal(0, 0.3, (3, 6)), "fc.bias": rng.normal(0, 0.1, 3)}
    layers = [{"op": "dense", "param": "fc", "name": "fc"}, {"op": "lut", "function": "sigmoid", "name": "sig"}]
    graph = graph_from_layers("lut", "tracker_actor", {"state": (6,)}, layers, state)
    return quantize_graph(graph, {"state": rng.normal(0, 1, (64, 6))})
