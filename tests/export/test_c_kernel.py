"""The generated C99 kernel equals the golden model bit for bit (host gcc, and ARM under
qemu-user when the cross compiler is installed), on random, extreme and real inputs."""

import shutil

import numpy as np
import pytest

from export.bundle import Bundle
from export.c_export import compile_c, run_c, write_c
from export.golden import GoldenModel
from export.pipeline import extreme_codes

from export_testnets import planner_inputs, tracker_inputs

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not installed")


def stress_bundle(seed=0) -> Bundle:
    """Every op and activation, full-range int16 weights and int32 biases, so sums are huge,
    shifts are large and many outputs saturate."""
    rng = np.random.default_rng(seed)
    t = {"c1.w": rng.integers(-32768, 32768, (3, 2, 3, 2, 3)).astype(np.int16),
         "c1.b": rng.integers(-(2**31), 2**31, 3).astype(np.int32),
         "c2.w": rng.integers(-32768, 32768, (4, 3, 2, 2, 2)).astype(np.int16),
         "c2.b": rng.integers(-(2**31), 2**31, 4).astype(np.int32),
         "d1.w": np.full((5, 27), -32768, dtype=np.int16),
         "d1.b": np.array([2**31 - 1, -(2**31), 0, 1, -1], dtype=np.int32),
         "d2.w": rng.integers(-32768, 32768, (6, 5)).astype(np.int16),
         "d2.b": rng.integers(-(2**31), 2**31, 6).astype(np.int32)}
    fr = {"c1.w": 10, "c1.b": 13, "c2.w": 12, "c2.b": 14, "d1.w": 9, "d1.b": 9, "d2.w": 15, "d2.b": 19}
    v = {"g": ([2, 5, 4, 6], 3), "c1": ([3, 3, 3, 4], 2), "p1": ([3, 2, 1, 2], 2), "c2": ([4, 3, 2, 1], 1),
         "f": ([24], 1), "vec": ([3], 5), "j": ([27], 0), "d1": ([5], 4), "out": ([6], 3)}
    values = {k: {"shape": s, "frac_bits": f} for k, (s, f) in v.items()}
    layers = [
        {"name": "c1", "op": "conv3d", "inputs": ["g"], "output": "c1", "weight": "c1.w", "bias": "c1.b",
         "shift": 11, "activation": "leaky_relu", "leaky_shift": 5, "stride": [2, 1, 2], "padding": [1, 0, 2]},
        {"name": "p1", "op": "maxpool3d", "inputs": ["c1"], "output": "p1", "kernel": [2, 3, 3], "stride": [2, 2, 2],
         "ceil_mode": True},
        {"name": "c2", "op": "conv3d", "inputs": ["p1"], "output": "c2", "weight": "c2.w", "bias": "c2.b",
         "shift": 13, "activation": "relu", "stride": [1, 1, 2], "padding": [1, 1, 0]},
        {"name": "f", "op": "flatten", "inputs": ["c2"], "output": "f"},
        {"name": "j", "op": "concat", "inputs": ["f", "vec"], "output": "j", "shifts": [1, 5]},
        {"name": "d1", "op": "dense", "inputs": ["j"], "output": "d1", "weight": "d1.w", "bias": "d1.b", "shift": 5,
         "activation": "none"},
        {"name": "d2", "op": "dense", "inputs": ["d1"], "output": "out", "weight": "d2.w", "bias": "d2.b",
         "shift": 16, "activation": "leaky_relu", "leaky_shift": 15},
    ]
    io = lambda n: {"name": n, "shape": values[n]["shape"], "frac_bits": values[n]["frac_bits"]}  # noqa: E731
    out = {**io("out"), "scale": [1.0] * 6, "offset": [0.0] * 6}
    return Bundle("stress", "test", [io("g"), io("vec")], [out], values, layers, t, fr)


def _check(bundle, codes, tmp_path, cc="gcc", extra=(), runner=()):
    write_c(bundle, tmp_path)
    exe = compile_c(tmp_path, bundle.name, cc=cc, extra=extra, output=f"{bundle.name}_{cc}")
    got = run_c(exe, bundle, codes, runner=runner)
    want = GoldenModel(bundle).run_codes(codes)
    for k in want:
        assert got[k].shape == want[k].shape
        assert np.array_equal(got[k], want[k]), f"{np.count_nonzero(got[k] != want[k])} mismatches in {k}"
    return want


def test_stress_bundle_bit_exact_and_saturating(tmp_path):
    b = stress_bundle()
    codes = extreme_codes(b, n_random=300, seed=1)
    stats = {}
    GoldenModel(b).run_codes(codes, stats=stats)
    assert stats["c1"] > 0 and stats["d1"] > 0  # saturation really is exercised
    _check(b, codes, tmp_path)


def test_tracker_bit_exact_on_random_extreme_and_real_inputs(tracker_bundle, tmp_path):
    m = GoldenModel(tracker_bundle)
    codes = extreme_codes(tracker_bundle, n_random=1000, seed=2)
    real = m.quantize_inputs(tracker_inputs(500, seed=9))
    both = {k: np.concatenate([codes[k], real[k]]) for k in codes}
    _check(tracker_bundle, both, tmp_path)


def test_planner_bit_exact(planner_bundle, tmp_path):
    m = GoldenModel(planner_bundle)
    codes = extreme_codes(planner_bundle, n_random=100, seed=3)
    real = m.quantize_inputs(planner_inputs(100, seed=9))
    _check(planner_bundle, {k: np.concatenate([codes[k], real[k]]) for k in codes}, tmp_path)


@pytest.mark.skipif(shutil.which("arm-linux-gnueabihf-gcc") is None or shutil.which("qemu-arm") is None,
                    reason="needs Debian gcc-arm-linux-gnueabihf and qemu-user")
def test_arm_cortex_a9_build_under_qemu_bit_exact(tracker_bundle, tmp_path):
    b = stress_bundle(seed=5)
    _check(b, extreme_codes(b, n_random=100, seed=4), tmp_path / "s", cc="arm-linux-gnueabihf-gcc",
           extra=("-static", "-mcpu=cortex-a9", "-mfpu=neon", "-mfloat-abi=hard"), runner=("qemu-arm",))
    _check(tracker_bundle, extreme_codes(tracker_bundle, n_random=300, seed=6), tmp_path / "t",
           cc="arm-linux-gnueabihf-gcc", extra=("-static", "-mcpu=cortex-a9"), runner=("qemu-arm",))


def test_header_holds_the_bundle_weights(tracker_bundle, tmp_path):
    paths = write_c(tracker_bundle, tmp_path)
    header = next(p for p in paths if p.name.endswith("_model.h")).read_text()
    w = tracker_bundle.tensors["fc1.weight"]
    block = header.split("tracker_fc1_weight[")[1].split("};")[0].split("{", 1)[1]
    nums = np.array([int(s) for s in block.replace("\n", " ").split(",") if s.strip()])
    assert np.array_equal(nums, w.reshape(-1))


def pointwise_bundle(seed=3) -> Bundle:
    """1x1x1 convolutions, full-range weights: unpadded with stride 1 and (2, 1, 3) (the C
    kernel's one-sum-over-channels path), symmetric and asymmetric padding (the general path)."""
    rng = np.random.default_rng(seed)
    t, fr, layers = {}, {}, []
    v = {"g": ([5, 4, 5, 7], 2), "a": ([6, 4, 5, 7], 1), "b": ([3, 2, 5, 3], 1), "c": ([4, 4, 7, 5], 0),
         "out": ([2, 5, 8, 8], 0)}
    specs = [("a", "g", [1, 1, 1], [0, 0, 0], "relu"), ("b", "a", [2, 1, 3], [0, 0, 0], "none"),
             ("c", "b", [1, 1, 1], [1, 1, 1], "leaky_relu"), ("out", "c", [1, 1, 1], [0, 1, 2, 1, 0, 1], "none")]
    for name, src, stride, padding, act in specs:
        m, c = v[name][0][0], v[src][0][0]
        t[f"{name}.w"] = rng.integers(-32768, 32768, (m, c, 1, 1, 1)).astype(np.int16)
        t[f"{name}.b"] = rng.integers(-(2**31), 2**31, m).astype(np.int32)
        fr[f"{name}.w"], fr[f"{name}.b"] = 12, 12 + v[src][1]
        layers.append({"name": name, "op": "conv3d", "inputs": [src], "output": name, "weight": f"{name}.w",
                       "bias": f"{name}.b", "shift": 12 + v[src][1] - v[name][1], "activation": act,
                       "stride": stride, "padding": padding, **({"leaky_shift": 3} if act == "leaky_relu" else {})})
    values = {k: {"shape": s, "frac_bits": f} for k, (s, f) in v.items()}
    io = lambda n: {"name": n, "shape": values[n]["shape"], "frac_bits": values[n]["frac_bits"]}  # noqa: E731
    n_out = int(np.prod(values["out"]["shape"]))
    out = {**io("out"), "scale": [1.0] * n_out, "offset": [0.0] * n_out}
    return Bundle("pointwise", "test", [io("g")], [out], values, layers, t, fr)


def test_pointwise_convolutions_bit_exact(tmp_path):
    b = pointwise_bundle()
    _check(b, extreme_codes(b, n_random=40, seed=4), tmp_path)
