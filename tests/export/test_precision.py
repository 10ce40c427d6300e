"""Per-layer precision configs: parsed from YAML/JSON with one-line errors, honoured by the
golden model, the C kernel (same codes) and the QDQ ONNX (same formats), and the export report
gives each layer's error against float."""

import shutil

import numpy as np
import pytest

from export.golden import GoldenModel
from export.graph import graph_from_layers
from export.pipeline import export_graph
from export.precision import check_precision, load_precision
from export.quantize import quantize_graph
from uav.errors import InputError


def _net():
    rng = np.random.default_rng(0)
    return graph_from_layers("p", "test", {"x": (6,)}, [{"op": "dense", "param": "fc1", "name": "fc1"},
                                                       {"op": "relu"}, {"op": "dense", "param": "fc2", "name": "fc2"}],
                             {"fc1.weight": rng.normal(size=(16, 6)), "fc1.bias": rng.normal(0, .1, 16),
                              "fc2.weight": rng.normal(size=(3, 16)), "fc2.bias": rng.normal(0, .1, 3)})


def _x(n, seed):
    return {"x": np.random.default_rng(seed).normal(size=(n, 6))}


def test_narrow_weights_and_activations_are_applied():
    cfg = check_precision({"layers": {"fc1": {"weight_bits": 6, "activation_bits": 8, "rounding": "floor"}}})
    b = quantize_graph(_net(), _x(300, 1), precision=cfg)
    w = b.tensors["fc1.weight"]
    assert np.abs(w).max() <= 31 and np.abs(w).max() >= 16  # 6-bit codes, full use of the range
    fc1 = next(layer for layer in b.layers if layer["name"] == "fc1")
    assert (fc1["activation"], fc1["clip_min"], fc1["clip_max"]) == ("clip", 0, 127)  # relu + 8 bits
    wide = quantize_graph(_net(), _x(300, 1))
    g = _net().forward(_x(200, 2))["fc2"]
    err_narrow = np.abs(GoldenModel(b).predict(_x(200, 2))["fc2"] - g).max()
    err_wide = np.abs(GoldenModel(wide).predict(_x(200, 2))["fc2"] - g).max()
    assert err_narrow > 10 * err_wide  # the config really changes the arithmetic


@pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not installed")
def test_c_and_qdq_honour_the_config_and_report_per_layer_error(tmp_path):
    cfg = check_precision({"default": {"weight_bits": 8}, "layers": {"fc2": {"activation_bits": 10}}})
    s = export_graph(_net(), tmp_path / "o", calib=_x(400, 3), formats=("ef16", "qdq", "c"), precision=cfg)
    assert s["c"]["mismatches"] == 0
    assert s["qdq"]["vs_golden_max_lsb"] <= 2
    assert set(s["per_layer_error"]) == {"fc1", "fc2"}
    assert s["per_layer_error"]["fc1"]["max_error_pct_of_range"] > 0


def test_config_errors_are_one_line(tmp_path):
    for bad, match in (({"default": {"weight_bits": 1}}, "weight_bits must be an integer in 2..16"),
                       ({"layers": {"fc1": {"bits": 8}}}, "unknown field 'bits'"),
                       ({"default": {"rounding": "even"}}, "rounding must be one of"),
                       ({"layer": {}}, "unknown top-level key")):
        with pytest.raises(InputError, match=match):
            check_precision(bad)
    with pytest.raises(InputError, match=r"names layer\(s\) \['fc9'\]"):
        quantize_graph(_net(), _x(50, 1), precision=check_precision({"layers": {"fc9": {"weight_bits": 8}}}))
    p = tmp_path / "p.yaml"
    p.write_text("default:\n  weight_bits: 12\nlayers:\n  fc1: {activation_bits: 9}\n")
    cfg = load_precision(p)
    assert cfg["default"]["weight_bits"] == 12 and cfg["layers"]["fc1"] == {"activation_bits": 9}
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(InputError, match="not valid JSON"):
        load_precision(tmp_path / "bad.json")
