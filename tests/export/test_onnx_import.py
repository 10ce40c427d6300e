"""The ONNX frontend: every supported operator imports to a graph whose float forward equals
onnxruntime on the source file, quantizes to a bundle within 0.5 % of each output's range, and
runs bit for bit in C; the first unsupported node is refused by name (one line, exit 2, nothing
written); QDQ / QONNX power-of-two formats are imported exactly, other scales re-quantized."""

import os
import shutil
import subprocess
import sys

import numpy as np
import onnx
import onnx_testnets as nets
import pytest

from export.c_export import compile_c, run_c, write_c
from export.golden import GoldenModel
from export.onnx_export import run_onnx
from export.onnx_import import graph_from_onnx
from export.pipeline import extreme_codes
from export.quantize import quantize_graph
from uav.errors import InputError

MODELS = {"mlp": nets.mlp, "cnn1d": nets.cnn1d, "cnn23d": nets.cnn23d}


def _feeds(g, model, n, seed=0):
    name = next(iter(g.inputs))
    x = np.random.default_rng(seed).normal(size=(n, *g.meta["onnx_shapes"][name][1:]))
    return name, x


@pytest.fixture(scope="module", params=sorted(MODELS))
def imported(request):
    model = MODELS[request.param]()
    g = graph_from_onnx(model, name=request.param)
    name, x = _feeds(g, model, 400)
    per = x.reshape((x.shape[0], *g.inputs[name]))
    return request.param, model, g, name, x, quantize_graph(g, {name: per[:300]}), {name: per[300:]}


def test_float_import_equals_onnxruntime_on_the_source(imported):
    _, model, g, name, x, _, _ = imported
    ref = run_onnx(model, {name: x})
    got = g.forward({name: x.reshape((x.shape[0], *g.inputs[name]))})
    for k in got:
        assert np.max(np.abs(ref[k].reshape(got[k].shape) - got[k])) < 1e-5


def test_ops_are_mapped_as_documented(imported):
    key, _, g, _, _, b, _ = imported
    ops = [n.op for n in g.nodes]
    layer_ops = {layer["op"] for layer in b.layers}
    if key == "mlp":
        assert ops.count("dense") == 3 and "lut" in ops and "leaky_relu" in ops
        assert not any(layer["op"] == "dense" and layer["name"] == "shift" for layer in b.layers)  # Sub folded
    elif key == "cnn1d":
        conv = next(n for n in g.nodes if n.name == "conv1")
        assert conv.arrays["weight"].shape == (4, 2, 1, 1, 5)  # dilation 2 -> a 5-tap kernel with zeros
        assert conv.attrs["padding"] == [0, 0, 1, 0, 0, 2]  # asymmetric
        dw = next(n for n in g.nodes if n.name == "dwconv").arrays["weight"]
        assert np.count_nonzero(dw[:, :, 0, 0, :].sum(axis=2) * (1 - np.eye(4))) == 0  # depthwise: block diagonal
        assert {"avgpool3d", "lut", "maxpool3d"} <= layer_ops
        assert any(layer.get("activation") == "clip" for layer in b.layers)
    else:
        assert {"add", "concat", "avgpool3d", "flatten"} <= layer_ops


def test_int16_error_within_half_a_percent_of_range(imported):
    _, _, g, _, _, b, test = imported
    ref = g.forward(test)
    got = GoldenModel(b).predict(test)
    for k in ref:
        span = np.ptp(ref[k].reshape(ref[k].shape[0], -1), axis=0)
        err = np.abs(got[k] - ref[k]).reshape(span.shape[0] and ref[k].shape[0], -1).max(axis=0)
        assert np.all(err <= 0.005 * span), (err / span).max()


@pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not installed")
def test_c_kernel_equals_golden(imported, tmp_path):
    _, _, _, _, _, b, test = imported
    model = GoldenModel(b)
    codes = extreme_codes(b, 64, seed=1)
    real = model.quantize_inputs(test)
    codes = {k: np.concatenate([codes[k], real[k]]) for k in codes}
    write_c(b, tmp_path)
    got = run_c(compile_c(tmp_path, b.name), b, codes)
    for k, v in model.run_codes(codes).items():
        assert np.array_equal(got[k], v)


def test_first_unsupported_node_is_named():
    with pytest.raises(InputError) as err:
        graph_from_onnx(nets.unsupported_20())
    assert str(err.value).startswith("node 'Softmax_12' (Softmax) is not supported: ")


def test_unsupported_model_cli_one_line_exit_2_nothing_written(tmp_path):
    path = tmp_path / "bad.onnx"
    onnx.save(nets.unsupported_20(), str(path))
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "edgeflight_cli.main", "export", str(path), "--out", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert lines == ["error: node 'Softmax_12' (Softmax) is not supported: a normalisation over the whole output "
                     "has no int16 fixed-point form in the bundle; export the logits and apply softmax on the host"]
    assert not out.exists()


def test_unsupported_model_refused_before_numpy_or_onnx_load(tmp_path):
    """The refusal reads the node list alone: the command never imports numpy, onnx or the
    export pipeline for it (which is what keeps it well under a second)."""
    path = tmp_path / "bad.onnx"
    onnx.save(nets.unsupported_20(), str(path))
    code = ("import sys\nfrom edgeflight_cli.main import run\n"
            f"rc = run(['export', {str(path)!r}, '--out', {str(tmp_path / 'out')!r}])\n"
            "heavy = sorted(m for m in ('numpy', 'onnx', 'export.pipeline', 'torch') if m in sys.modules)\n"
            "print(rc, ','.join(heavy) or '-')\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.stdout.split() == ["2", "-"], proc.stdout + proc.stderr
    assert "Softmax_12" in proc.stderr


def test_refusals_name_node_and_reason():
    from onnx import helper

    m = nets.cnn1d()
    for n in m.graph.node:
        if n.name == "pool1":
            n.attribute.append(helper.make_attribute("pads", [1, 1]))
    with pytest.raises(InputError, match=r"node 'pool1' \(MaxPool\) is not supported: padded pooling"):
        graph_from_onnx(m)
    m = nets.mlp()
    for init in m.graph.initializer:
        if init.name == "ps":
            init.CopyFrom(onnx.numpy_helper.from_array(np.array([0.25, 0.5, 0.25, 0.25], dtype=np.float32), "ps"))
    with pytest.raises(InputError, match=r"node 'prelu' \(PRelu\) is not supported: per-channel slopes"):
        graph_from_onnx(m)


def test_qdq_power_of_two_scales_are_imported_exactly():
    model = nets.qdq_mlp()
    g = graph_from_onnx(model)
    b = quantize_graph(g, {"x": np.random.default_rng(1).normal(size=(300, 4))})
    assert b.inputs[0]["frac_bits"] == 5 and "element_shift" not in b.inputs[0]
    assert b.values["a"]["frac_bits"] == 4
    fc1 = next(layer for layer in b.layers if layer["name"] == "fc1")
    assert (fc1["activation"], fc1["clip_min"], fc1["clip_max"]) == ("clip", 0, 127)  # relu + the int8 range
    assert not b.meta["notes"]
    # the QAT model (onnxruntime, float32) and the bundle give the same hidden codes, except where
    # float32 rounding tips a near-tie the other way
    probe = onnx.load_from_string(model.SerializeToString())
    probe.graph.output.append(onnx.helper.make_tensor_value_info("aq", onnx.TensorProto.INT8, None))
    x = np.random.default_rng(2).normal(size=(500, 4))
    ort = run_onnx(probe, {"x": x})
    gm = GoldenModel(b)
    env = gm.run_codes(gm.quantize_inputs({"x": x}), return_all=True)
    assert np.mean(ort["aq"].astype(np.int64) == env["a"]) > 0.99
    assert np.max(np.abs(ort["aq"].astype(np.int64) - env["a"])) <= 1


def test_qdq_other_scales_are_requantized_and_reported():
    g = graph_from_onnx(nets.qdq_mlp(scale_h=0.07))
    b = quantize_graph(g, {"x": np.random.default_rng(1).normal(size=(300, 4))})
    assert any("scale 0.07 is not a power of two" in n and "re-quantized" in n for n in b.meta["notes"])
    assert b.values["a"]["frac_bits"] != 4


def test_qonnx_quant_nodes_import_like_qdq():
    from qonnx.core.modelwrapper import ModelWrapper
    from qonnx.transformation.qcdq_to_qonnx import QCDQToQuant

    model = ModelWrapper(onnx.shape_inference.infer_shapes(nets.qdq_mlp())).transform(QCDQToQuant()).model
    assert [n.op_type for n in model.graph.node].count("Quant") == 3
    g = graph_from_onnx(model)
    assert g.meta["value_frac"]["x"]["frac"] == 5 and g.meta["value_frac"]["a"]["frac"] == 4


def test_supported_onnx_is_scanned_once_by_the_export_command(tmp_path, monkeypatch):
    """`edgeflight export model.onnx` scans the node list before anything heavy loads and passes
    the stamp on: neither the pipeline nor the import scans the same file again."""
    from typer.testing import CliRunner

    from edgeflight_cli.main import app
    from export import onnx_import, onnx_support

    path = tmp_path / "mlp.onnx"
    onnx.save(nets.mlp(), str(path))
    scans = []
    real = onnx_support.first_unsupported

    def counting(model):
        scans.append(len(model.graph.node))
        return real(model)

    monkeypatch.setattr(onnx_support, "first_unsupported", counting)
    monkeypatch.setattr(onnx_import, "first_unsupported", counting)
    res = CliRunner().invoke(app, ["export", str(path), "--out", str(tmp_path / "o"), "--formats", "ef16", "--json"])
    assert res.exit_code == 0, res.output
    assert scans == [len(nets.mlp().graph.node)]
    stamp = onnx_support.refuse_unsupported_onnx(path)
    assert stamp is not None and stamp.matches(path)
    onnx.save(nets.mlp(seed=1), str(path))  # another file under the same name: the stamp no longer matches
    os.utime(path, ns=(stamp.mtime_ns + 10**9, stamp.mtime_ns + 10**9))
    assert not stamp.matches(path)
