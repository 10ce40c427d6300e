"""The int16 tracker actor at batch 1 as one compiled function (numba), for the flight loop.

Owns `DenseChainKernel`: `export.golden_fast.DenseFastPath`'s arithmetic (quantize the
observation, then per dense layer t = floor(q . W 2^-n + (b + 2^(n-1)) 2^-n), the
activation, saturation to int16; the output codes times 2^-frac) written as one function
over the same prepared float64 constants (the dot products on BLAS, the rest as loops) and
compiled by `firmware_sim.compiled`. At batch 1 the fast path's cost is its ~25 numpy calls,
not the arithmetic; one compiled call does the same work in about a third of the time.

Why the codes are the fast path's bit for bit: every product and partial sum is an exact
multiple of 2^-n below 2^53 (golden_fast's docstring; checked when that path is built), so
the sums are exact in any order: whichever order BLAS takes, with or without fused
multiply-add. The floors, comparisons, bounds and power-of-two scalings are the same IEEE
operations on the same numbers. tests/firmware_sim/test_fly_fastpaths.py compares the
kernel with `DenseFastPath.predict_raw` on many random inputs.
Must not: change any rule (those are `export.fixedpoint`'s and `export.golden`'s); import
numba at module import (`firmware_sim.compiled` does that, and returns None without it).
"""

from __future__ import annotations

import math

import numpy as np

from uav.errors import InputError

__all__ = ["DenseChainKernel", "dense_chain"]


def dense_chain(x, element_scale, frac_scale, out_scale, weights, bias, raw_bias, leaky_bias, layer_info,
                layer_scale, out):
    """Reals x (D,) -> out (M,) = output codes 2^-frac; False if x is not finite (out untouched).

    weights / bias / raw_bias / leaky_bias: every layer's constants, flat and one after the
    other; layer_info (L, 5) int64: K, M, offset of W, offset of the biases, activation
    (0 none/clip, 1 relu, 2 leaky_relu); layer_scale (L, 3): leaky scale, lo, hi."""
    d = x.shape[0]
    for i in range(d):
        if not math.isfinite(x[i]):
            return False
    q = np.empty(d)
    for i in range(d):  # quantize_inputs: sat(floor(x 2^(element shift) 2^frac + 1/2))
        v = np.floor(x[i] * element_scale[i] * frac_scale + 0.5)
        q[i] = min(max(v, -32768.0), 32767.0)
    for layer in range(layer_info.shape[0]):
        k_in, m_out, w0, b0, act = (layer_info[layer, 0], layer_info[layer, 1], layer_info[layer, 2],
                                    layer_info[layer, 3], layer_info[layer, 4])
        acc = np.dot(q, weights[w0:w0 + k_in * m_out].reshape((k_in, m_out)))  # exact sums (module docstring)
        lo, hi = layer_scale[layer, 1], layer_scale[layer, 2]
        for j in range(m_out):
            a = acc[j]
            t = np.floor(a + bias[b0 + j])
            if act == 1:
                t = max(t, 0.0)
            else:
                if act == 2 and a + raw_bias[b0 + j] < 0.0:  # the accumulator (bias included) is negative
                    t = np.floor(a * layer_scale[layer, 0] + leaky_bias[b0 + j])
                t = max(t, lo)
            acc[j] = min(t, hi)
        q = acc
    for j in range(out.shape[0]):
        out[j] = q[j] * out_scale
    return True


class DenseChainKernel:
    """`DenseFastPath.predict_raw` of one fast path (batch 1) as one compiled call.
    `DenseChainKernel.build(fast)` is None where numba is not available."""

    def __init__(self, fast, kernel):
        layers = fast._layers
        self.size = fast.size
        self._kernel = kernel
        self._element_scale = np.ascontiguousarray(fast._element_scale, dtype=np.float64)
        self._frac_scale, self._out_scale = float(fast._frac_scale), float(fast._out_scale)
        info, scale, w, b, rb, lb = [], [], [], [], [], []
        w_off = b_off = 0
        for layer in layers:
            k, m = layer.weight.shape
            act = 1 if layer.relu else (2 if layer.leaky_bias is not None else 0)
            info.append((k, m, w_off, b_off, act))
            scale.append((layer.leaky_scale if layer.leaky_scale is not None else 1.0, layer.lo, layer.hi))
            w.append(layer.weight.reshape(-1))
            b.append(layer.bias.reshape(-1))
            rb.append(layer.raw_bias.reshape(-1))
            lb.append(layer.leaky_bias.reshape(-1) if layer.leaky_bias is not None else np.zeros(m))
            w_off += k * m
            b_off += m
        self._weights = np.ascontiguousarray(np.concatenate(w), dtype=np.float64)
        self._bias, self._raw_bias, self._leaky_bias = (np.ascontiguousarray(np.concatenate(v), dtype=np.float64)
                                                         for v in (b, rb, lb))
        self._info = np.ascontiguousarray(info, dtype=np.int64)
        self._scale = np.ascontiguousarray(scale, dtype=np.float64)
        self.outputs = int(info[-1][1])

    @classmethod
    def build(cls, fast):
        """The compiled kernel of `fast` (a DenseFastPath), or None without numba."""
        from firmware_sim.compiled import compiled

        probe = cls(fast, dense_chain)  # the Python function: the sample arguments' types
        kernel = compiled(dense_chain, (), probe._args(np.zeros(fast.size), np.zeros(probe.outputs)))
        if kernel is None:
            return None
        probe._kernel = kernel
        return probe

    def _args(self, x, out):
        return (x, self._element_scale, self._frac_scale, self._out_scale, self._weights, self._bias,
                self._raw_bias, self._leaky_bias, self._info, self._scale, out)

    def predict_raw(self, x) -> np.ndarray:
        """Reals (D,) or (1, D) -> output reals (1, M), as DenseFastPath.predict_raw."""
        x = np.ascontiguousarray(x, dtype=np.float64).reshape(-1)
        if x.shape[0] != self.size:
            raise InputError(f"the actor's input must have {self.size} values, got {x.shape[0]}")
        out = np.empty(self.outputs)
        if not self._kernel(*self._args(x, out)):
            raise InputError("cannot quantize NaN or infinite values")
        return out[None]
