"""The golden integer model: against float torch within a stated tolerance, and against
hand-written loops (brute force) bit for bit on small layers."""

import numpy as np
import pytest
import torch

from export.bundle import Bundle
from export.fixedpoint import rshift, sat16
from export.golden import GoldenModel
from uav.errors import InputError

from export_testnets import planner_inputs, tracker_inputs

# Stated tolerance of the int16 model against float64 torch on held-out inputs: every output
# within 8 LSB of its format (each of the 4-5 layers adds at most 1/2 LSB of rounding plus the
# propagated input/weight quantization; measured: ~2-3 LSB).
TOLERANCE_LSB = 8


def test_golden_tracker_matches_torch_within_tolerance(tracker, tracker_bundle):
    net, _ = tracker
    x = tracker_inputs(500, seed=7)["state"]
    with torch.no_grad():
        ref = net(torch.as_tensor(x)).numpy()
    model = GoldenModel(tracker_bundle)
    got = model.predict({"state": x})["action"]
    lsb = 2.0 ** -tracker_bundle.outputs[0]["frac_bits"]
    assert np.max(np.abs(got - ref)) <= TOLERANCE_LSB * lsb
    assert np.max(np.abs(got - ref)) > 0  # it is quantized, not a float copy


def test_golden_planner_matches_torch_and_agrees_on_actions(planner, planner_bundle):
    net, _ = planner
    feeds = planner_inputs(300, seed=8)
    with torch.no_grad():
        ref = net(torch.as_tensor(feeds["grid"]), torch.as_tensor(feeds["state"])).numpy()
    got = GoldenModel(planner_bundle).predict(feeds)["q"]
    lsb = 2.0 ** -planner_bundle.outputs[0]["frac_bits"]
    assert np.max(np.abs(got - ref)) <= TOLERANCE_LSB * lsb
    margin = np.sort(ref, axis=1)
    clear = margin[:, -1] - margin[:, -2] > 2 * TOLERANCE_LSB * lsb  # greedy action not a near-tie
    assert np.array_equal(got.argmax(1)[clear], ref.argmax(1)[clear]) and clear.mean() > 0.8


def _bundle(layers, values, tensors, fracs, inputs, outputs):
    return Bundle("t", "test", [{"name": n, "shape": values[n]["shape"], "frac_bits": values[n]["frac_bits"]}
                                for n in inputs],
                  [{"name": n, "shape": values[n]["shape"], "frac_bits": values[n]["frac_bits"],
                    "scale": [1.0] * int(np.prod(values[n]["shape"])),
                    "offset": [0.0] * int(np.prod(values[n]["shape"]))} for n in outputs],
                  values, layers, tensors, fracs)


def test_dense_hand_computed():
    # y = sat16(rshift(b + W x, 2)) with ReLU; x frac 4, w frac 3 -> acc frac 7, out frac 5
    w = np.array([[3, -2], [100, 100], [-1, 0]], dtype=np.int16)
    b = np.array([5, 0, -1], dtype=np.int32)
    values = {"x": {"shape": [2], "frac_bits": 4}, "y": {"shape": [3], "frac_bits": 5}}
    layer = {"name": "fc", "op": "dense", "inputs": ["x"], "output": "y", "weight": "w", "bias": "b", "shift": 2,
             "activation": "relu"}
    m = GoldenModel(_bundle([layer], values, {"w": w, "b": b}, {"w": 3, "b": 7}, ["x"], ["y"]))
    x = np.array([[7, 3], [32767, 32767], [-2, 1]])
    y = m.run_codes({"x": x})["y"]
    # row 0: acc = [5+21-6, 1000, -1-7] = [20, 1000, -8] -> rshift 2: [5, 250, -2] -> relu [5, 250, 0]
    # row 1: acc = [5+32767, 6553400, -32768] -> [8193, 1638350 -> 32767, -8192 -> 0]
    # row 2: acc = [5-6-2, -100, -1+2] = [-3, -100, 1] -> [-1 -> 0, -25 -> 0, 0]
    assert y.tolist() == [[5, 250, 0], [8193, 32767, 0], [0, 0, 0]]
    stats = {}
    m.run_codes({"x": x}, stats=stats)
    assert stats["fc"] == 1


def _brute_conv(x, w, b, stride, pad, shift, act, k=0):
    bsz, c, d, h, wd = x.shape
    m, _, kd, kh, kw = w.shape
    od, oh, ow = ((n + 2 * p - kk) // s + 1 for n, p, kk, s in zip((d, h, wd), pad, (kd, kh, kw), stride))
    out = np.zeros((bsz, m, od, oh, ow), dtype=np.int64)
    for bi in range(bsz):
        for mi in range(m):
            for a in range(od):
                for bb in range(oh):
                    for cc in range(ow):
                        acc = int(b[mi])
                        for ci in range(c):
                            for i in range(kd):
                                for j in range(kh):
                                    for q in range(kw):
                                        z = a * stride[0] - pad[0] + i
                                        y = bb * stride[1] - pad[1] + j
                                        xx = cc * stride[2] - pad[2] + q
                                        if 0 <= z < d and 0 <= y < h and 0 <= xx < wd:
                                            acc += int(w[mi, ci, i, j, q]) * int(x[bi, ci, z, y, xx])
                        if act == "leaky_relu" and acc < 0:
                            t = int(rshift(np.int64(acc), shift + k))
                        else:
                            t = int(rshift(np.int64(acc), shift))
                            t = max(t, 0) if act == "relu" else t
                        out[bi, mi, a, bb, cc] = int(sat16(t))
    return out


@pytest.mark.parametrize("stride,pad,act", [((1, 1, 1), (1, 1, 1), "relu"), ((2, 1, 2), (0, 1, 1), "leaky_relu"),
                                            ((1, 2, 1), (0, 0, 2), "none")])
def test_conv3d_bit_exact_against_loops(stride, pad, act):
    rng = np.random.default_rng(3)
    x = rng.integers(-32768, 32768, (2, 2, 4, 5, 3))
    w = rng.integers(-32768, 32768, (3, 2, 2, 3, 2)).astype(np.int16)
    b = rng.integers(-(2**31), 2**31, 3).astype(np.int32)
    out_sp = [(n + 2 * p - k) // s + 1 for n, p, k, s in zip((4, 5, 3), pad, (2, 3, 2), stride)]
    values = {"x": {"shape": [2, 4, 5, 3], "frac_bits": 0}, "y": {"shape": [3, *out_sp], "frac_bits": 0}}
    layer = {"name": "c", "op": "conv3d", "inputs": ["x"], "output": "y", "weight": "w", "bias": "b", "shift": 18,
             "activation": act, "stride": list(stride), "padding": list(pad)}
    if act == "leaky_relu":
        layer["leaky_shift"] = 3
    values["y"]["frac_bits"] = 18 - 18  # w frac 18 + x frac 0 - shift 18
    m = GoldenModel(_bundle([layer], values, {"w": w, "b": b}, {"w": 18, "b": 18}, ["x"], ["y"]))
    got = m.run_codes({"x": x})["y"]
    assert np.array_equal(got, _brute_conv(x, w, b, stride, pad, 18, act, 3))


@pytest.mark.parametrize("shape,kernel,stride,ceil", [((3, 5, 4, 7), (2, 2, 2), (2, 2, 2), True),
                                                      ((3, 5, 4, 7), (2, 3, 2), (2, 1, 3), False),
                                                      ((2, 5, 5, 5), (1, 2, 3), (3, 2, 2), True)])
def test_maxpool3d_matches_torch_on_codes(shape, kernel, stride, ceil):
    rng = np.random.default_rng(4)
    x = rng.integers(-32768, 32768, (3, *shape))
    ref = torch.nn.functional.max_pool3d(torch.as_tensor(x, dtype=torch.float64), kernel, stride,
                                         ceil_mode=ceil).numpy()
    values = {"x": {"shape": list(shape), "frac_bits": 5}, "y": {"shape": list(ref.shape[1:]), "frac_bits": 5}}
    layer = {"name": "p", "op": "maxpool3d", "inputs": ["x"], "output": "y", "kernel": list(kernel),
             "stride": list(stride), "ceil_mode": ceil}
    got = GoldenModel(_bundle([layer], values, {}, {}, ["x"], ["y"])).run_codes({"x": x})["y"]
    assert np.array_equal(got, ref.astype(np.int64))


def test_concat_requantizes_with_the_rounding_rule():
    values = {"a": {"shape": [3], "frac_bits": 6}, "b": {"shape": [2], "frac_bits": 4},
              "y": {"shape": [5], "frac_bits": 4}}
    layer = {"name": "cat", "op": "concat", "inputs": ["a", "b"], "output": "y", "shifts": [2, 0]}
    m = GoldenModel(_bundle([layer], values, {}, {}, ["a", "b"], ["y"]))
    y = m.run_codes({"a": np.array([[6, -6, -32768]]), "b": np.array([[-7, 32767]])})["y"]
    assert y.tolist() == [[2, -1, -8192, -7, 32767]]  # 6/4 = 1.5 -> 2, -1.5 -> -1


def test_golden_rejects_bad_inputs(tracker_bundle):
    m = GoldenModel(tracker_bundle)
    with pytest.raises(InputError, match="shape"):
        m.run_codes({"state": np.zeros((2, 35), dtype=np.int16)})
    with pytest.raises(InputError, match="integer"):
        m.run_codes({"state": np.zeros((2, 36))})
    with pytest.raises(InputError, match="outside int16"):
        m.run_codes({"state": np.full((1, 36), 40000)})
    with pytest.raises(InputError, match="NaN"):
        m.predict({"state": np.full((1, 36), np.nan)})


def test_golden_imports_without_torch():
    import subprocess
    import sys

    code = ("import sys; sys.modules['torch'] = None\n"
            "import export.golden, export.bundle, export.fixedpoint\n"
            "assert 'onnx' not in sys.modules\nprint('ok')")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr


def test_float64_sums_are_exact_for_extreme_codes():
    from export.golden import exact_dot

    rng = np.random.default_rng(11)
    k = 50_000  # worst case: 50,000 products of 2^30 each, far beyond any layer here
    x = np.full((3, k), -32768, dtype=np.int16)
    x[1] = rng.integers(-32768, 32768, k)
    x[2, ::2] = 32767
    w = np.full((k, 2), -32768, dtype=np.int64)
    w[:, 1] = rng.integers(-32768, 32768, k)
    got = exact_dot(x, w.astype(np.float64), w)
    want = np.array([[sum(int(a) * int(b) for a, b in zip(row, col)) for col in w.T] for row in x])
    assert np.array_equal(got, want)
