"""`edgeflight predict`: named inputs in, named outputs out; golden, C and RTL engines give the
same codes; --raw codes; source-model shapes; clean refusals (one line, exit 2)."""

import shutil

import numpy as np
import pytest
from typer.testing import CliRunner

from edgeflight_cli.main import app
from export.bundle import write_bundle
from export.golden import GoldenModel
from export.predict import predict

runner = CliRunner()


@pytest.fixture(scope="module")
def tracker_file(tracker_bundle, tmp_path_factory):
    return write_bundle(tracker_bundle, tmp_path_factory.mktemp("b") / "tracker.ef16")


def _cli(*args):
    res = runner.invoke(app, list(map(str, args)))
    return res.exit_code, res.output


@pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not installed")
def test_three_engines_identical_codes(tracker_file, tmp_path):
    x = np.random.default_rng(0).normal(0, 0.7, (4, 36))
    np.savez(tmp_path / "in.npz", state=x)
    outs = {}
    for engine in ("golden", "c", "rtl"):
        code, text = _cli("predict", tracker_file, tmp_path / "in.npz", "--out", tmp_path / f"{engine}.npz",
                          "--engine", engine, "--json")
        assert code == 0, text
        outs[engine] = np.load(tmp_path / f"{engine}.npz")["action"]
    assert np.array_equal(outs["golden"], outs["c"]) and np.array_equal(outs["golden"], outs["rtl"])
    model = GoldenModel.load(tracker_file)
    assert np.array_equal(outs["golden"], model.predict({"state": x})["action"])  # physical values


def test_raw_codes_and_single_sample(tracker_bundle):
    codes = np.random.default_rng(1).integers(-3000, 3000, (36,)).astype(np.int16)
    out, info = predict(tracker_bundle, {"state": codes}, raw=True)
    assert out["action"].dtype == np.int16 and out["action"].shape == (1, 4)
    assert np.array_equal(out["action"], GoldenModel(tracker_bundle).run_codes({"state": codes[None]})["action"])
    assert info["samples"] == 1


def test_bad_inputs_are_one_line_errors(tracker_file, tmp_path):
    np.savez(tmp_path / "wrong.npz", obs=np.zeros((2, 36)))
    code, text = _cli("predict", tracker_file, tmp_path / "wrong.npz", "--out", tmp_path / "o.npz")
    assert code == 2 and "inputs lack ['state']" in text
    np.savez(tmp_path / "shape.npz", state=np.zeros((2, 35)))
    code, text = _cli("predict", tracker_file, tmp_path / "shape.npz", "--out", tmp_path / "o.npz")
    assert code == 2 and "must have shape (B, 36)" in text
    np.savez(tmp_path / "f.npz", state=np.zeros((2, 36)))
    code, text = _cli("predict", tracker_file, tmp_path / "f.npz", "--out", tmp_path / "o.npz", "--raw")
    assert code == 2 and "int16 codes" in text
    code, text = _cli("predict", tracker_file, tmp_path / "f.npz", "--out", tmp_path / "o.npz", "--engine", "fpga")
    assert code == 2 and "--engine must be one of" in text


def test_rtl_refuses_layers_it_lacks(tmp_path):
    from export.graph import graph_from_layers
    from export.quantize import quantize_graph

    rng = np.random.default_rng(0)
    g = graph_from_layers("t", "test", {"x": (3,)}, [{"op": "dense", "param": "fc", "name": "fc"},
                                                    {"op": "lut", "function": "tanh", "name": "squash"}],
                          {"fc.weight": rng.normal(size=(2, 3)), "fc.bias": np.zeros(2)})
    path = write_bundle(quantize_graph(g, {"x": rng.normal(size=(50, 3))}), tmp_path / "t.ef16")
    np.savez(tmp_path / "in.npz", x=rng.normal(size=(2, 3)))
    code, text = _cli("predict", path, tmp_path / "in.npz", "--out", tmp_path / "o.npz", "--engine", "rtl")
    assert code == 2 and "layer 'squash' (lut) is not supported by the RTL MAC array" in text
    assert not (tmp_path / "o.npz").exists()


@pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not installed")
def test_new_ops_golden_c_rtl_identical():
    """Residual add, average pool and asymmetric padding run on all three engines, bit for bit."""
    from edgeflight_cli.predict_cmds import rtl_runner
    from export.graph import graph_from_layers
    from export.quantize import quantize_graph

    r = np.random.default_rng(0)
    state = {"c1.weight": r.normal(0, .4, (4, 1, 1, 3, 3)), "c1.bias": r.normal(0, .1, 4),
             "c2.weight": r.normal(0, .3, (4, 4, 1, 3, 3)), "c2.bias": r.normal(0, .1, 4),
             "fc.weight": r.normal(0, .3, (3, 16)), "fc.bias": np.zeros(3)}
    layers = [{"op": "conv3d", "param": "c1", "padding": [0, 1, 1], "name": "c1"}, {"op": "relu", "name": "r1"},
              {"op": "conv3d", "param": "c2", "padding": [0, 1, 0, 0, 1, 2], "name": "c2"},
              {"op": "add", "inputs": ["r1", "c2"], "name": "res"}, {"op": "relu", "name": "r2"},
              {"op": "avgpool3d", "kernel": [1, 2, 2], "stride": [1, 2, 2], "name": "pool"},
              {"op": "flatten", "name": "f"}, {"op": "dense", "param": "fc", "name": "fc"}]
    g = graph_from_layers("t", "test", {"x": (1, 1, 4, 4)}, layers, state)
    x = r.normal(size=(100, 1, 1, 4, 4))
    b = quantize_graph(g, {"x": x})
    assert {"add", "avgpool3d"} <= {layer["op"] for layer in b.layers}
    outs = [predict(b, {"x": x[:4]}, engine, raw=False, runner=rtl_runner)[0]["fc"]
            for engine in ("golden", "c", "rtl")]
    assert np.array_equal(outs[0], outs[1]) and np.array_equal(outs[0], outs[2])
