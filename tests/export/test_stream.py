"""Bounded-memory export (export.stream, Graph.stream, GoldenModel.stream_codes): values are
dropped after their last reader, batched statistics equal the keep-everything ones, and the
bundles' integer programs are those of the export before streaming (committed digests).

A bundle's program (inputs, outputs, values, layers, tensors and their fraction bits) is what a
backend runs; its `meta` is informative and holds float statistics of the float forwards
(calibration ranges, output errors), whose last digits follow the CPU's BLAS kernels: on one
machine the whole file is reproduced byte for byte, on another CPU only the program is, and
the meta floats to about 1e-12."""

import gc
import hashlib
import json
import weakref
from pathlib import Path

import numpy as np
import pytest

from export import stream
from export.bundle import read_bundle
from export.golden import GoldenModel
from export.graph import graph_from_layers, prepare
from export.pipeline import export_checkpoint, export_graph
from export.quantize import quantize_graph

from export_testnets import planner_inputs

ARTIFACTS = Path(__file__).resolve().parents[2] / "artifacts"

RESNET = [{"op": "dense", "param": "fc1", "name": "fc1"}, {"op": "relu", "name": "h1"},
          {"op": "dense", "param": "fc2", "name": "fc2"}, {"op": "add", "inputs": ["fc2", "h1"], "name": "res"},
          {"op": "relu", "name": "r"}, {"op": "lut", "function": "tanh", "name": "t"},
          {"op": "dense", "param": "fc3", "name": "out"}]

# `_program_sha` of the bundles of these test networks (the streaming export in batches of 7; on
# the machine that recorded the earlier whole-file digests its files were those of the export
# before it streamed, whole-set forwards that kept every value)
DIGESTS = {"planner_testnet": "8fa5258364ceab46c707335cfc671825c0052b234973ca1f2a409f8ab3f0efc5",
           "resnet": "bfadfcc71f1ef1b5922594954cb0c048b89d5b950d3ab8738dd43a95ebda8ffc"}


def resnet():
    r = np.random.default_rng(5)
    state = {"fc1.weight": r.normal(0, .4, (16, 8)), "fc1.bias": r.normal(0, .1, 16),
             "fc2.weight": r.normal(0, .3, (16, 16)), "fc2.bias": r.normal(0, .1, 16),
             "fc3.weight": r.normal(0, .3, (3, 16)), "fc3.bias": r.normal(0, .1, 3)}
    return graph_from_layers("resnet", "test", {"x": (8,)}, RESNET, state)


def _program_sha(path) -> str:
    """sha256 of a bundle's program: everything a backend runs, its informative meta left out."""
    b = read_bundle(path)
    h = hashlib.sha256(json.dumps([b.name, b.kind, b.inputs, b.outputs, b.values, b.layers, b.tensor_frac],
                                  sort_keys=True).encode())
    for name in sorted(b.tensors):
        t = np.ascontiguousarray(b.tensors[name])
        h.update(f"{name}:{t.dtype.str}:{t.shape}".encode())
        h.update(t.tobytes())
    return h.hexdigest()


def _floats(obj) -> list:
    """The numbers of a JSON-like object in a fixed order."""
    if isinstance(obj, dict):
        return [x for k in sorted(obj) for x in _floats(obj[k])]
    if isinstance(obj, (list, tuple)):
        return [x for v in obj for x in _floats(v)]
    return [float(obj)] if isinstance(obj, (int, float)) and not isinstance(obj, bool) else []


def _strip_numbers(obj):
    if isinstance(obj, dict):
        return {k: _strip_numbers(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_strip_numbers(v) for v in obj]
    return None if isinstance(obj, (int, float)) and not isinstance(obj, bool) else obj


def _assert_same_bundle(path, reference) -> None:
    """The same program, byte for byte, and the same meta, its floats to 1e-12 (module docstring)."""
    assert _program_sha(path) == _program_sha(reference)
    got, want = read_bundle(path).meta, read_bundle(reference).meta
    assert _strip_numbers(got) == _strip_numbers(want)
    assert _floats(got) == pytest.approx(_floats(want), rel=1e-12, abs=1e-15)


def _alive_after_stream(items) -> dict:
    """name -> whether the value is still referenced after the stream has moved on by one item
    (the consumer keeps nothing)."""
    refs, alive = {}, {}
    for name, v in items:
        gc.collect()
        for k, r in refs.items():
            alive.setdefault(k, []).append(r() is not None)
        refs[name] = weakref.ref(v)
        del v
    return alive


def test_float_stream_drops_values_after_their_last_reader():
    g = prepare(resnet())
    alive = _alive_after_stream(g.stream({"x": np.ones((4, 8))}))
    # values in order: x, h1 (fc1 + relu), fc2, r (the residual add of fc2 and h1, + relu), t, out
    assert alive["h1"] == [True, False, False, False]  # still read by the add after fc2, then dropped
    assert alive["fc2"] == [False, False, False]
    assert alive["r"] == [False, False] and alive["t"] == [False]
    names = [n for n, _ in g.stream({"x": np.ones((2, 8))})]
    assert names == ["x"] + [n.output for n in g.nodes]


def test_golden_stream_drops_values_and_equals_run_codes(planner, planner_bundle):
    m = GoldenModel(planner_bundle)
    codes = m.quantize_inputs(planner_inputs(9, seed=3))
    everything = m.run_codes(codes, return_all=True)
    streamed = dict(m.stream_codes(codes))
    assert set(streamed) == set(everything) and all(np.array_equal(streamed[k], everything[k]) for k in everything)
    alive = _alive_after_stream(m.stream_codes(codes))
    first = planner_bundle.layers[0]["output"]
    assert alive[first][-1] is False


def test_value_ranges_equal_a_keep_all_forward_of_the_same_batches(planner):
    g = prepare(planner[1])
    feeds = planner_inputs(300, seed=2)
    for batch in (7, stream.CALIB_BATCH):
        want: dict = {}
        for start in range(0, 300, batch):  # the calibration before streaming: every value kept
            env = g.forward({k: v[start:start + batch] for k, v in feeds.items()}, keep_all=True)
            for k, v in env.items():
                want[k] = max(want.get(k, 0.0), float(np.max(np.abs(v))))
        assert stream.value_ranges(g, feeds, batch) == want
    assert stream.value_ranges(g, feeds) == want  # CALIB_BATCH is the default


def test_per_layer_error_in_batches_equals_whole_set(planner, planner_bundle):
    feeds = planner_inputs(53, seed=4)
    g = prepare(planner[1])
    m = GoldenModel(planner_bundle)
    ref = g.forward(feeds, keep_all=True)
    got = m.run_codes(m.quantize_inputs(feeds), return_all=True)
    res = stream.per_layer_error(planner[1], planner_bundle, feeds, batch=5)
    assert list(res) == [layer["name"] for layer in planner_bundle.layers]
    for layer in planner_bundle.layers:
        v = layer["output"]
        f = ref[v].reshape(len(ref[v]), -1)
        err = np.abs(m.dequantize(v, got[v]).reshape(f.shape) - f)
        row = res[layer["name"]]
        # the float values of a batch of 5 and of 53 may differ in the last bit (BLAS), nothing more
        assert row["max_abs_error"] == pytest.approx(float(err.max()), rel=1e-9, abs=1e-12)
        assert row["mean_abs_error"] == pytest.approx(float(err.mean()), rel=1e-9, abs=1e-12)
        assert row["max_error_pct_of_range"] == pytest.approx(100 * err.max() / np.ptp(f), rel=1e-9, abs=1e-12)


def test_batch_size_follows_the_budget(planner):
    g = planner[1]
    per_sample = 8 * stream.peak_elements(g)
    assert stream.batch_size(g, budget=per_sample * 5) == 5
    assert stream.batch_size(g, budget=1) == 1
    assert stream.batch_size(g, budget=per_sample * 10**6) == stream.MAX_BATCH


@pytest.fixture()
def small_batches(monkeypatch):
    monkeypatch.setattr(stream, "MAX_BATCH", 7)  # many batches per calibration / evaluation set


def test_bundle_programs_are_those_recorded(planner, small_batches, tmp_path):
    s = export_graph(planner[1], tmp_path / "p", calib=planner_inputs(300, seed=1), formats=("ef16",))
    assert _program_sha(s["bundle"]) == DIGESTS["planner_testnet"]
    s = export_graph(resnet(), tmp_path / "r", calib={"x": np.random.default_rng(6).normal(0, 1, (300, 8))},
                     formats=("ef16",))
    assert _program_sha(s["bundle"]) == DIGESTS["resnet"]


def test_bundles_in_small_batches_equal_one_batch(planner, monkeypatch, tmp_path):
    calib = planner_inputs(300, seed=1)
    whole = export_graph(planner[1], tmp_path / "whole", calib=calib, formats=("ef16",))
    monkeypatch.setattr(stream, "MAX_BATCH", 7)
    small = export_graph(planner[1], tmp_path / "small", calib=calib, formats=("ef16",))
    _assert_same_bundle(small["bundle"], whole["bundle"])


def test_shipped_tracker_bundle_is_reproduced_in_small_batches(small_batches, tmp_path, monkeypatch):
    monkeypatch.chdir(ARTIFACTS.parent)  # the bundle records the checkpoint path as given
    s = export_checkpoint("artifacts/tracker.pt", tmp_path / "t", formats=("ef16",))
    # the shipped bundle is the default `edgeflight export` of the shipped checkpoint
    _assert_same_bundle(s["bundle"], ARTIFACTS / "tracker.ef16")


def test_quantize_graph_is_independent_of_the_batch(planner, monkeypatch):
    feeds = planner_inputs(40, seed=8)
    a = quantize_graph(planner[1], feeds)
    monkeypatch.setattr(stream, "MAX_BATCH", 3)
    b = quantize_graph(planner[1], feeds)
    assert a.meta["calibration_max_abs"] == b.meta["calibration_max_abs"]
    assert all(np.array_equal(a.tensors[k], b.tensors[k]) for k in a.tensors)
