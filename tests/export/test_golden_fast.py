"""export.golden_fast: the batch-1 fast path gives the reference golden model's codes bit for
bit (shipped tracker bundles and variants of them with every activation and two leaky slopes), on
random inputs across and beyond the int16 range; unsupported bundles are refused in one line."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest

from export.golden import GoldenModel
from export.golden_fast import DenseFastPath, unsupported
from uav.errors import InputError

ARTIFACTS = Path(__file__).resolve().parents[2] / "artifacts"
TRACKERS = [p for p in (ARTIFACTS / "tracker.ef16", ARTIFACTS / "tracker_rates.ef16") if p.is_file()]


def _variant(model: GoldenModel, activation: str, leaky_shift: int = 3) -> GoldenModel:
    bundle = copy.deepcopy(model.bundle)
    for layer in bundle.layers:
        layer["activation"] = activation
        layer.pop("leaky_shift", None)
        if activation == "leaky_relu":
            layer["leaky_shift"] = leaky_shift
        if activation == "clip":
            layer["clip_min"], layer["clip_max"] = -1000, 20000
    return GoldenModel(bundle)


def _models():
    out = []
    for path in TRACKERS:
        base = GoldenModel.load(path)
        out.append((path.name, base))
        for act in ("none", "relu", "leaky_relu", "clip"):
            out.append((f"{path.name}:{act}", _variant(base, act)))
        out.append((f"{path.name}:leaky9", _variant(base, "leaky_relu", 9)))
    return out


MODELS = _models()


@pytest.mark.skipif(not TRACKERS, reason="no shipped tracker bundle")
@pytest.mark.parametrize("name,model", MODELS, ids=[m[0] for m in MODELS])
def test_fast_codes_equal_reference_codes(name, model):
    fast = DenseFastPath(model)
    rng = np.random.default_rng(0)
    d = fast.size
    frac = model.fracs[fast.input]
    for i in range(300):
        # reals of every magnitude: inside the input format, near its limits, far past it (saturating)
        scale = 2.0 ** rng.uniform(-8, 8) * 2.0 ** (15 - frac)
        x = rng.normal(0.0, 1.0, d) * scale
        if i % 50 == 0:
            x[rng.integers(0, d)] = 1e300  # saturates in the reference too
        ref_q = model.quantize_inputs({fast.input: x[None]})[fast.input]
        assert np.array_equal(fast.quantize(x), ref_q)
        ref = model.run_codes({fast.input: ref_q})[fast.output]
        got = fast.codes(x)
        assert got.dtype == np.int16 and got.shape == ref.shape
        assert np.array_equal(got, ref), f"input {i}"
        assert np.array_equal(fast.run_codes(ref_q), ref)
        assert np.array_equal(fast.predict_raw(x), model.predict_raw({fast.input: x[None]})[fast.output])
    # random codes straight in (every int16 value possible)
    for _ in range(200):
        q = rng.integers(-32768, 32768, size=(1, d)).astype(np.int16)
        assert np.array_equal(fast.run_codes(q), model.run_codes({fast.input: q})[fast.output])


@pytest.mark.skipif(not TRACKERS, reason="no shipped tracker bundle")
def test_fast_path_refuses_nan_and_wrong_sizes():
    fast = DenseFastPath(GoldenModel.load(TRACKERS[0]))
    x = np.zeros(fast.size)
    x[3] = np.nan
    with pytest.raises(InputError, match="NaN"):
        fast.codes(x)
    with pytest.raises(InputError, match="values"):
        fast.codes(np.zeros(fast.size + 1))


def test_unsupported_graphs_are_named_in_one_line():
    planner = ARTIFACTS / "planner.ef16"
    if not planner.is_file():
        pytest.skip("no shipped planner bundle")
    model = GoldenModel.load(planner)
    why = unsupported(model)
    assert why is not None and "\n" not in why
    with pytest.raises(InputError, match="no fast path"):
        DenseFastPath(model)
