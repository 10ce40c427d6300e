"""The golden integer model: runs a `.ef16` bundle exactly as docs/bundle-format.md defines.

Owns: the reference integer interpreter (numpy int64, batched over a leading axis B) that the
C kernel, the RTL (hdl) and the flight side (firmware_sim) must match bit for bit, plus the
float <-> code conversions at its boundary and saturation counting.
Must not: import torch (firmware_sim runs it where only numpy exists), train, hdl or firmware_sim.

Usage::

    model = GoldenModel.load("artifacts/tracker.ef16")
    codes = model.run_codes({"state": q})          # int16 in -> int16 out, bit-exact contract
    action = model.predict({"state": x})           # float in -> physical units out
    y = model.predict_raw({"state": x})            # float in -> output reals (no scale/offset)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from export import ndops
from export.bundle import Bundle, read_bundle, validate
from export.fixedpoint import dequantize, quantize, rshift, sat16, saturation_count
from uav.errors import InputError


def post_process(acc: np.ndarray, shift: int, activation: str, leaky_shift: int = 0,
                 clip: tuple = (-32768, 32767)) -> tuple[np.ndarray, int]:
    """Section 4.3 after the sum: one rounding shift (carrying the leaky slope), ReLU or clip, sat16.

    acc: exact int64 accumulators (bias included). Returns (int16 codes, saturated count).
    """
    if activation == "clip":
        t = rshift(acc, shift)
        n_sat = saturation_count(t)  # codes the clip bounds cut are intended, not saturation
        return np.minimum(np.maximum(t, clip[0]), clip[1]).astype(np.int16), n_sat
    if activation == "leaky_relu":
        t = rshift(acc, shift)
        neg = acc < 0
        if neg.any():
            t = np.where(neg, rshift(acc, shift + leaky_shift), t)
    else:
        t = rshift(acc, shift)
        if activation == "relu":
            t = np.maximum(t, 0)
    return sat16(t).astype(np.int16), saturation_count(t)


def lut_interpolate(x: np.ndarray, table: np.ndarray, in_shift: int, index_min: int) -> np.ndarray:
    """Section 4.10: i = floor(x / 2^s), r = x - i 2^s; below the table -> first entry, at or
    past its last knot -> last entry, else T[i] + rshift((T[i+1] - T[i]) r, s)."""
    x = x.astype(np.int64)
    i = x >> in_shift  # arithmetic shift: floor
    r = x - (i << in_shift)
    j = i - index_min
    n = table.size
    t = table.astype(np.int64)
    jc = np.clip(j, 0, n - 2) if n > 1 else np.zeros_like(j)
    lo, hi = t[jc], t[np.minimum(jc + 1, n - 1)]
    y = lo + rshift((hi - lo) * r, in_shift)
    y = np.where(j < 0, t[0], np.where(j >= n - 1, t[n - 1], y))
    return y.astype(np.int16)


# Sums of int16 x int16 products are computed with float64 BLAS: every product (|p| <= 2^30)
# and every partial sum of K of them (|s| <= K * 2^30) is an integer below 2^53, so each is
# exactly representable and no addition (FMA or not, in any order) ever rounds. The result
# converts to int64 exactly. Fan-ins beyond EXACT_FLOAT_FANIN fall back to int64 matmul.
EXACT_FLOAT_FANIN = 2**22


def exact_dot(x: np.ndarray, w_t: np.ndarray, w_t_int: np.ndarray) -> np.ndarray:
    """Exact integer x @ w_t (x int (..., K), w_t (K, M)) as int64; see EXACT_FLOAT_FANIN."""
    if w_t.shape[0] <= EXACT_FLOAT_FANIN:
        return (x.astype(np.float64) @ w_t).astype(np.int64)
    return x.astype(np.int64) @ w_t_int


@dataclass
class _Step:
    layer: dict
    weight: np.ndarray | None = None  # int64 (K, M), transposed
    weight_f: np.ndarray | None = None  # the same as float64 (exact)
    bias: np.ndarray | None = None  # int64 (M,)


class GoldenModel:
    """Integer interpreter of one bundle (validated on construction)."""

    def __init__(self, bundle: Bundle):
        self.shapes = validate(bundle)
        self.bundle = bundle
        self.fracs = {k: int(v["frac_bits"]) for k, v in bundle.values.items()}
        self.input_names = [it["name"] for it in bundle.inputs]
        # per-element extra input bits (docs/bundle-format.md 4.7): element i is quantized
        # with frac_bits + element_shift[i]
        self.element_shift = {it["name"]: np.asarray(it["element_shift"], dtype=np.int64).reshape(it["shape"])
                              for it in bundle.inputs if "element_shift" in it}
        self.output_names = [it["name"] for it in bundle.outputs]
        self._steps = []
        # value -> index of the last layer that reads it (len(layers) for outputs): stream_codes frees it then
        self._last = {s: i for i, layer in enumerate(bundle.layers) for s in layer["inputs"]}
        self._last.update({name: len(bundle.layers) for name in self.output_names})
        for layer in bundle.layers:
            step = _Step(layer)
            if layer["op"] == "lut":
                step.bias = bundle.tensors[layer["table"]].astype(np.int16)
            if layer["op"] in ("dense", "conv3d"):
                w = bundle.tensors[layer["weight"]].astype(np.int64)
                step.weight = np.ascontiguousarray(w.reshape(w.shape[0], -1).T)
                step.weight_f = step.weight.astype(np.float64)
                step.bias = bundle.tensors[layer["bias"]].astype(np.int64)
            self._steps.append(step)

    @classmethod
    def load(cls, path) -> GoldenModel:
        return cls(read_bundle(path))

    # --- the integer contract --------------------------------------------------------
    def _feeds(self, inputs) -> dict:
        if not isinstance(inputs, dict):
            seq = list(inputs) if isinstance(inputs, (list, tuple)) else [inputs]
            if len(seq) != len(self.input_names):
                raise InputError(f"model takes {len(self.input_names)} inputs {self.input_names}, got {len(seq)}")
            inputs = dict(zip(self.input_names, seq))
        return inputs

    def run_codes(self, inputs, return_all: bool = False, stats: dict | None = None) -> dict:
        """int16 codes in -> int16 codes out.

        inputs: dict name -> integer array (B, *shape) (or a sequence in input order, or one
        array for a one-input model), every element in [-32768, 32767].
        Returns output name -> int16 array (B, *shape) (every value with return_all).
        stats, if given, receives layer name -> number of saturated elements.
        """
        want = set(self.output_names)
        env = {k: v for k, v in self.stream_codes(inputs, stats) if return_all or k in want}
        return env if return_all else {name: env[name] for name in self.output_names}

    def stream_codes(self, inputs, stats: dict | None = None):
        """`run_codes` as a stream: yields (value name, int16 codes) for every input and then
        every layer output in order; each value is dropped once the last layer that reads it
        ran, so memory holds only the live values (inputs as for `run_codes`)."""
        inputs = self._feeds(inputs)
        env = {}
        batch = None
        for name in self.input_names:
            if name not in inputs:
                raise InputError(f"missing input {name!r}")
            x = np.asarray(inputs[name])
            shape = self.shapes[name]
            if x.shape[1:] != shape:
                if x.shape == shape:
                    x = x[None]
                else:
                    raise InputError(f"input {name!r} must have shape (B, {', '.join(map(str, shape))}), got {x.shape}")
            if not np.issubdtype(x.dtype, np.integer):
                raise InputError(f"input {name!r} must hold integer codes, got {x.dtype} (use predict for floats)")
            if x.dtype != np.int16 and x.size and (x.min() < -32768 or x.max() > 32767):
                raise InputError(f"input {name!r} has codes outside int16")
            if batch is not None and x.shape[0] != batch:
                raise InputError("inputs have different batch sizes")
            batch = x.shape[0]
            env[name] = x.astype(np.int16)
        for name in self.input_names:
            yield name, env[name]
        for i, step in enumerate(self._steps):
            layer = step.layer
            op = layer["op"]
            xs = [env[s] for s in layer["inputs"]]
            post = (layer.get("shift", 0), layer.get("activation", "none"), layer.get("leaky_shift", 0),
                    (layer.get("clip_min", -32768), layer.get("clip_max", 32767)))
            if op == "dense":
                acc = exact_dot(xs[0], step.weight_f, step.weight) + step.bias
                y, n_sat = post_process(acc, *post)
            elif op == "conv3d":
                kernel = self.bundle.tensors[layer["weight"]].shape[2:]
                cols = ndops.im2col3d(xs[0], kernel, layer["stride"], layer["padding"])
                acc = exact_dot(cols, step.weight_f, step.weight) + step.bias  # (B, OD, OH, OW, M)
                y, n_sat = post_process(np.moveaxis(acc, 4, 1), *post)
                y = np.ascontiguousarray(y)
            elif op == "add":
                acc = (xs[0].astype(np.int64) << layer["align"][0]) + (xs[1].astype(np.int64) << layer["align"][1])
                y, n_sat = post_process(acc, *post)
            elif op == "avgpool3d":
                acc = ndops.sumpool3d(xs[0], layer["kernel"], layer["stride"]) * int(layer["multiplier"])
                t = rshift(acc, layer["shift"])
                y, n_sat = sat16(t).astype(np.int16), saturation_count(t)
            elif op == "lut":
                y, n_sat = lut_interpolate(xs[0], step.bias, layer["in_shift"], layer["index_min"]), 0
            elif op == "maxpool3d":
                y, n_sat = ndops.maxpool3d(xs[0], layer["kernel"], layer["stride"], layer["ceil_mode"]), 0
            elif op == "flatten":
                y, n_sat = xs[0].reshape(xs[0].shape[0], -1), 0
            elif op == "concat":
                parts = [rshift(x.astype(np.int64), s).astype(np.int16) for x, s in zip(xs, layer["shifts"])]
                y, n_sat = np.concatenate(parts, axis=1), 0
            else:  # validate() rules this out
                raise ValueError(f"unknown op {op!r}")
            if stats is not None:
                stats[layer["name"]] = stats.get(layer["name"], 0) + int(n_sat)
            for src in layer["inputs"]:
                if self._last[src] == i:
                    env.pop(src, None)
            if layer["output"] in self._last:
                env[layer["output"]] = y
            yield layer["output"], y
            del y

    # --- float boundary --------------------------------------------------------------
    def quantize_inputs(self, inputs, stats: dict | None = None) -> dict:
        """Real inputs -> int16 codes per section 4.7 (InputError on NaN/inf)."""
        inputs = self._feeds(inputs)
        out = {}
        for name in self.input_names:
            if name not in inputs:
                raise InputError(f"missing input {name!r}")
            x = np.asarray(inputs[name], dtype=np.float64)
            if name in self.element_shift:
                x = np.ldexp(x, np.broadcast_to(self.element_shift[name], x.shape[-len(self.shapes[name]):]))
            q, n_sat = quantize(x, self.fracs[name])
            if stats is not None:
                stats[f"input:{name}"] = stats.get(f"input:{name}", 0) + n_sat
            out[name] = q
        return out

    def to_physical(self, outputs: dict) -> dict:
        """Output codes -> offset + scale * q * 2^-frac (float64, per element)."""
        res = {}
        for it in self.bundle.outputs:
            q = np.asarray(outputs[it["name"]])
            real = dequantize(q, it["frac_bits"]).reshape(q.shape[0], -1)
            real = np.asarray(it["offset"]) + np.asarray(it["scale"]) * real
            res[it["name"]] = real.reshape(q.shape)
        return res

    def predict(self, inputs, stats: dict | None = None) -> dict:
        """Real inputs -> physical outputs (quantize, run_codes, dequantize + scale/offset)."""
        return self.to_physical(self.run_codes(self.quantize_inputs(inputs, stats), stats=stats))

    def predict_raw(self, inputs, stats: dict | None = None) -> dict:
        """Real inputs -> output values as reals, q * 2^-frac, without scale/offset (the
        tracker's y, which `uav.controllers.command_from_output` turns into commands)."""
        codes = self.run_codes(self.quantize_inputs(inputs, stats), stats=stats)
        return {k: self.dequantize(k, v) for k, v in codes.items()}

    def dequantize(self, name: str, codes: np.ndarray) -> np.ndarray:
        """Codes of any value -> reals (no output scaling)."""
        return dequantize(codes, self.fracs[name])
