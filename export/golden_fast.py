"""A fast path of the golden integer model for one input vector at a time (batch 1).

Owns `DenseFastPath`: for bundles whose graph is a chain of `dense` layers from one input to
one output (the tracker actors), everything `GoldenModel.quantize_inputs` + `run_codes` does,
with the per-layer constants (weights as exact float64, bias, rounding offsets, shift scales,
clip bounds) prepared once and a handful of numpy calls per layer, instead of the reference
interpreter's generic dispatch, validation and int64 round trips (which at batch 1 cost
about 1 ms per inference in numpy call overhead). The codes are the reference's, bit for bit
(tests/export/test_golden_fast.py compares them on many random inputs).

Why the float64 arithmetic is exact: every input code, weight and bias is an integer; a
dense layer's sum of K int16 x int16 products and the int32 bias stays below 2^53 (checked
when the path is built), so the BLAS dot product, the bias and the rounding offset 2^(n-1)
add without rounding, and the round-half-up right shift floor((acc + 2^(n-1)) / 2^n) is a
multiplication by the power of two 2^-n (exact) and a floor (exact). The multiplication by
2^-n is folded into the weights and the bias beforehand: scaling by a power of two changes
no mantissa, so every product and partial sum is the same number times 2^-n, still exact.

`unsupported(model)` says in one line why a bundle cannot take this path (any other op, a
branching graph, bounds past the exact range); callers then use the reference model.
Must not: import torch; change any rule (those are `export.fixedpoint`'s and `export.golden`'s).
"""

from __future__ import annotations

import numpy as np

from export.golden import EXACT_FLOAT_FANIN, GoldenModel
from uav.errors import InputError

__all__ = ["DenseFastPath", "unsupported"]

_EXACT = 2.0**53
_ACTIVATIONS = ("none", "relu", "leaky_relu", "clip")


def unsupported(model: GoldenModel) -> str | None:
    """None if `model` can run on `DenseFastPath`, else the reason in one line."""
    if len(model.input_names) != 1 or len(model.output_names) != 1:
        return "the fast path runs one-input, one-output models"
    current = model.input_names[0]
    if len(model.shapes[current]) != 1:
        return "the fast path takes a vector input"
    for step in model._steps:
        layer = step.layer
        if layer["op"] != "dense":
            return f"layer {layer['name']!r} is {layer['op']!r}: the fast path runs dense layers only"
        if list(layer["inputs"]) != [current]:
            return f"layer {layer['name']!r} does not take the previous layer's output: not a chain"
        act = layer.get("activation", "none")
        if act not in _ACTIVATIONS:
            return f"layer {layer['name']!r}: activation {act!r} is not on the fast path"
        k = step.weight.shape[0]
        shift = int(layer.get("shift", 0)) + (int(layer.get("leaky_shift", 0)) if act == "leaky_relu" else 0)
        bias = float(np.max(np.abs(step.bias))) if step.bias.size else 0.0
        if k > EXACT_FLOAT_FANIN or k * 2.0**30 + bias + (2.0 ** (shift - 1) if shift else 0.0) >= _EXACT:
            return f"layer {layer['name']!r}: sums beyond 2^53, not exact in float64"
        if act == "clip" and not (-32768 <= layer.get("clip_min", -32768) <= layer.get("clip_max", 32767) <= 32767):
            return f"layer {layer['name']!r}: clip bounds outside int16"
        current = layer["output"]
    if current != model.output_names[0]:
        return "the last dense layer is not the model's output"
    return None


class _Dense:
    """One dense layer with the shift folded in: t = floor(q . (W 2^-n) + (b + 2^(n-1)) 2^-n),
    every term an exact multiple of 2^-n (a power-of-two scaling changes no mantissa)."""

    __slots__ = ("weight", "bias", "raw_bias", "leaky_bias", "leaky_scale", "lo", "hi", "relu")

    def __init__(self, step):
        layer = step.layer
        act = layer.get("activation", "none")
        n = int(layer.get("shift", 0))
        scale = 2.0**-n
        self.weight = np.ascontiguousarray(step.weight_f * scale)  # (K, M), exact
        bias = step.bias.astype(np.float64)
        self.raw_bias = bias * scale
        self.bias = (bias + (float(1 << (n - 1)) if n > 0 else 0.0)) * scale  # + the rounding offset, exact
        self.leaky_bias = self.leaky_scale = None
        if act == "leaky_relu":
            m = n + int(layer.get("leaky_shift", 0))
            self.leaky_scale = 2.0 ** (n - m)  # acc 2^-n -> acc 2^-m
            self.leaky_bias = (bias + (float(1 << (m - 1)) if m > 0 else 0.0)) * 2.0**-m
        self.relu = act == "relu"
        self.lo, self.hi = -32768.0, 32767.0
        if act == "clip":
            self.lo, self.hi = float(layer.get("clip_min", -32768)), float(layer.get("clip_max", 32767))


class DenseFastPath:
    """`GoldenModel` of a dense chain at batch 1: `codes(x)` (reals in -> int16 codes out,
    as quantize_inputs + run_codes), `run_codes(q)` (codes in -> codes out) and
    `predict_raw(x)` (reals in -> output reals q 2^-frac, as GoldenModel.predict_raw).
    Inputs are one vector (D,) or a (1, D) row; outputs are (1, M)."""

    def __init__(self, model: GoldenModel):
        why = unsupported(model)
        if why is not None:
            raise InputError(f"no fast path for this bundle: {why}")
        self.model = model
        self.input, self.output = model.input_names[0], model.output_names[0]
        self.size = int(model.shapes[self.input][0])
        shift = model.element_shift.get(self.input)
        e = np.zeros(self.size, dtype=np.int64) if shift is None else np.asarray(shift, dtype=np.int64).reshape(-1)
        # quantize_inputs: x 2^(element shift), then quantize(): sat(floor(x 2^frac + 1/2)), two exact scalings
        self._element_scale = np.ldexp(np.ones(self.size), e)
        self._frac_scale = 2.0 ** model.fracs[self.input]
        self._out_scale = 2.0 ** -model.fracs[self.output]
        self._layers = [_Dense(step) for step in model._steps]

    def _quantize(self, x) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64).reshape(-1)
        if x.shape[0] != self.size:
            raise InputError(f"input {self.input!r} must have {self.size} values, got {x.shape[0]}")
        if not np.isfinite(x).all():
            raise InputError("cannot quantize NaN or infinite values")
        q = np.floor(x * self._element_scale * self._frac_scale + 0.5)
        np.maximum(q, -32768.0, out=q)
        return np.minimum(q, 32767.0, out=q)

    def _run(self, q: np.ndarray) -> np.ndarray:
        dot, add, floor, maximum, minimum = np.dot, np.add, np.floor, np.maximum, np.minimum
        for layer in self._layers:
            acc = dot(q, layer.weight)  # exact sums 2^-n (module docstring)
            t = floor(add(acc, layer.bias))
            if layer.relu:
                maximum(t, 0.0, out=t)
            else:
                if layer.leaky_bias is not None:
                    neg = add(acc, layer.raw_bias) < 0.0  # the accumulator (bias included) is negative
                    if neg.any():
                        t[neg] = floor(acc[neg] * layer.leaky_scale + layer.leaky_bias[neg])
                maximum(t, layer.lo, out=t)
            q = minimum(t, layer.hi, out=t)
        return q

    def codes(self, x) -> np.ndarray:
        """Reals (D,) -> the output's int16 codes (1, M)."""
        return self._run(self._quantize(x)).astype(np.int16)[None]

    def quantize(self, x) -> np.ndarray:
        """Reals (D,) -> the input's int16 codes (1, D) (GoldenModel.quantize_inputs)."""
        return self._quantize(x).astype(np.int16)[None]

    def run_codes(self, q) -> np.ndarray:
        """Input codes (D,) or (1, D) -> output codes (1, M) (GoldenModel.run_codes)."""
        q = np.asarray(q)
        if not np.issubdtype(q.dtype, np.integer) or q.size != self.size:
            raise InputError(f"input {self.input!r} must be {self.size} integer codes")
        return self._run(q.reshape(-1).astype(np.float64)).astype(np.int16)[None]

    def predict_raw(self, x) -> np.ndarray:
        """Reals (D,) -> output reals (1, M): codes 2^-frac (GoldenModel.predict_raw)."""
        return (self._run(self._quantize(x)) * self._out_scale)[None]
