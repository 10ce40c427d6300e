"""ONNX exports (float vs torch, int16 QDQ vs golden) and the $readmemh memory images."""

import json

import numpy as np
import torch

from export.golden import GoldenModel
from export.memimage import hex_words, parse_hex, write_memory_images
from export.onnx_export import float_model, qdq_model, run_onnx, save, torch_forward

from export_testnets import planner_inputs, tracker_inputs


def test_float_onnx_matches_torch(planner, tmp_path):
    net, g = planner
    feeds = planner_inputs(32, seed=4)
    path = save(float_model(g), tmp_path / "p.onnx")
    got = run_onnx(path, feeds)["q"]
    with torch.no_grad():
        ref = net(torch.as_tensor(feeds["grid"]), torch.as_tensor(feeds["state"])).numpy()
    assert np.max(np.abs(got - ref)) < 1e-4 * max(1.0, np.abs(ref).max())  # float32 vs float64
    assert np.max(np.abs(torch_forward(g, feeds)["q"] - ref)) < 1e-4 * max(1.0, np.abs(ref).max())


def test_qdq_onnx_is_close_to_golden_in_lsb(tracker_bundle, planner_bundle):
    for bundle, feeds in ((tracker_bundle, tracker_inputs(200, seed=5)), (planner_bundle, planner_inputs(50, seed=5))):
        m = GoldenModel(bundle)
        gold = m.run_codes(m.quantize_inputs(feeds))
        out = run_onnx(qdq_model(bundle), {k: v for k, v in feeds.items()})
        for k, codes in gold.items():
            lsb_diff = np.abs(out[k] * 2.0 ** m.fracs[k] - codes)
            assert np.all(np.abs(lsb_diff - np.round(lsb_diff)) < 1e-3)  # QDQ output is on the int16 grid
            # ties round to even in onnxruntime and sums are float32: a few LSB, not more
            assert lsb_diff.max() <= 8 and lsb_diff.mean() < 1.5


def test_hex_words_two_complement():
    assert hex_words(np.array([0, 1, -1, 32767, -32768], dtype=np.int16)) == ["0000", "0001", "ffff", "7fff", "8000"]
    assert hex_words(np.array([-1, 2**31 - 1, -(2**31)], dtype=np.int32)) == ["ffffffff", "7fffffff", "80000000"]


def test_memory_images_round_trip(planner_bundle, tmp_path):
    paths = write_memory_images(planner_bundle, tmp_path)
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert {p.name for p in paths} >= {"weights.mem", "bias.mem", "manifest.json"}
    images = {name: (tmp_path / name).read_text().splitlines() for name in ("weights.mem", "bias.mem")}
    for t in manifest["tensors"]:
        bits = 16 if t["dtype"] == "int16" else 32
        own = parse_hex((tmp_path / t["file"]).read_text().splitlines(), bits)
        assert np.array_equal(own.reshape(t["shape"]), planner_bundle.tensors[t["name"]])
        # the combined image: words after the @address line of this tensor
        lines = images[t["image"]]
        at = lines.index(f"@{t['base_address']:x}")
        words = parse_hex(lines[at + 1: at + 1 + t["words"]], bits)
        assert np.array_equal(words, own)
