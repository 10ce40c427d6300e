"""Calibration and quantization: a float `Graph` + recorded inputs -> an int16 `Bundle`.

Owns: measuring value ranges on calibration inputs (float64 forward of the folded graph,
streamed: `export.stream.value_ranges`),
choosing per-tensor power-of-two formats (docs/bundle-format.md section 6), quantizing
weights to int16 and biases to int32 at accumulator scale, power-of-two LeakyReLU slopes, and
refusing tensors that cannot be represented.
Must not: import torch, or write files.
"""

from __future__ import annotations

import math

import numpy as np

from export.bundle import Bundle, validate
from export.fixedpoint import (
    FRAC_MIN,
    INT16_MAX,
    INT32_MAX,
    MAX_SHIFT,
    WEIGHT_FRAC_MAX,
    frac_bits_for,
    quantize,
    weight_frac_bits,
)
from export.graph import COMPUTE_OPS, Graph, prepare
from export.precision import layer_precision, unknown_layers
from export.stream import CALIB_BATCH, value_ranges
from uav.errors import InputError

INPUT_FRAC_MAX = 14  # an input whose calibration range is ~0 still gets a usable format
DEFAULT_HEADROOM = 1.5
ELEMENT_HEADROOM = 4.0  # an input element is scaled up only so far that 4x its calibration max still fits
ELEMENT_SHIFT_MAX = 15


def _dense_columns(g: Graph, name: str):
    """(dense node, column offset) when input `name` (1-D) feeds exactly one dense layer,
    directly or as a segment of a concat that only that dense reads; else None."""
    readers = [n for n in g.nodes if name in n.inputs]
    uses = g.consumers()
    if len(readers) != 1 or uses.get(name, 0) != 1:
        return None
    r = readers[0]
    if r.op == "dense":
        return r, 0
    if r.op == "concat" and uses.get(r.output, 0) == 1:
        nxt = [n for n in g.nodes if r.output in n.inputs]
        if len(nxt) == 1 and nxt[0].op == "dense":
            shapes = g.shapes()
            start = 0
            for src in r.inputs:
                if src == name:
                    return nxt[0], start
                start += shapes[src][0]
    return None


def element_shifts(g: Graph, calib: dict, fracs: dict) -> dict:
    """Per-element extra input bits k_i >= 0 (docs/bundle-format.md 4.7) for 1-D inputs that
    feed a dense layer: element i is quantized as r * 2^(f + k_i) and the dense layer's
    column i is divided by 2^k_i, which is exact and leaves the network's function unchanged.
    k_i is the largest shift with bound_i * 2^k_i inside the input's int16 range, where
    bound_i is ELEMENT_HEADROOM x the element's calibration maximum, capped by a known bound
    (graph.meta["input_bounds"], e.g. 1 for rotation-matrix entries). Small-range inputs (the tracker's
    attitude entries) thereby get up to 15 more bits of resolution, and the dense weights
    shrink, never grow. Elements that were exactly 0 throughout calibration get k = 15.
    """
    known = g.meta.get("input_bounds", {})
    out = {}
    for name, shape in g.inputs.items():
        if len(shape) != 1 or _dense_columns(g, name) is None:
            continue
        x = np.abs(np.asarray(calib[name], dtype=np.float64)).max(axis=0)
        bound = x * ELEMENT_HEADROOM
        if name in known:
            kb = np.asarray(known[name], dtype=np.float64)
            # a known bound caps the range an element can need (|R_ij| <= 1): min(4 x max, bound)
            bound = np.where(np.isfinite(kb), np.maximum(np.minimum(kb, bound), x), bound)
        limit = INT16_MAX * 2.0 ** -fracs[name]
        with np.errstate(divide="ignore"):
            k = np.floor(np.log2(limit / np.where(bound > 0, bound, np.inf)))
        # an element that was exactly 0 throughout calibration (the tracker's position slot,
        # identically 0 in the vehicle-centred frame) gets the largest shift, so its weight
        # column no longer sets the weight format; a non-zero value there saturates (counted)
        k = np.where(bound > 0, np.where(np.isfinite(k), k, 0), ELEMENT_SHIFT_MAX)
        k = np.clip(k, 0, ELEMENT_SHIFT_MAX).astype(np.int64)
        over = (bound * 2.0**k > limit) & (k > 0)
        while np.any(over):  # guard log2 rounding
            k = np.where(over, k - 1, k)
            over = (bound * 2.0**k > limit) & (k > 0)
        if np.any(k):
            out[name] = k
    return out


def apply_element_shifts(g: Graph, shifts: dict) -> Graph:
    """Divide the dense columns read by each shifted input element by 2^k (exact)."""
    g = g.copy()
    for name, k in shifts.items():
        dense, start = _dense_columns(g, name)
        w = dense.arrays["weight"].copy()
        w[:, start:start + k.size] = np.ldexp(w[:, start:start + k.size], -k[None, :].astype(np.int64))
        dense.arrays["weight"] = w
    return g


ADD_ALIGN_MAX = 40  # |a| << 40 stays far inside int64
AVG_MULT_BITS = 14  # average pool: multiplier round(2^(14 + ceil(log2 K)) / K) lies in [2^14, 2^15)
LUT_OUT_FRAC = 15  # sigmoid and tanh outputs lie in [-1, 1]
LUT_MAX_ENTRIES = 1025  # 2 KB per table; linear interpolation keeps the error near 1 LSB
LUT_SATURATION = {"sigmoid": 12.0, "tanh": 6.5}  # beyond +-x the function is within 2^-16 of its limit


def lut_table(function: str, in_frac: int, out_frac: int) -> tuple[np.ndarray, int, int]:
    """(int16 table, in_shift, index_min) of a `lut` layer (docs/bundle-format.md 4.10).

    Entry j holds sat16(round_half_up(f((index_min + j) * 2^(in_shift - in_frac)) * 2^out_frac)); the
    interpreter interpolates linearly between neighbouring entries. The knot spacing
    2^(in_shift - in_frac) is the finest with at most LUT_MAX_ENTRIES entries covering the input's
    int16 range or the function's saturation range, whichever is smaller.
    """
    from export.ndops import lut_function

    reach = min(LUT_SATURATION[function], 32768.0 * 2.0 ** -in_frac)
    in_shift = 0
    while math.ceil(reach * 2.0 ** (in_frac - in_shift)) * 2 + 1 > LUT_MAX_ENTRIES:
        in_shift += 1
    half = math.ceil(reach * 2.0 ** (in_frac - in_shift))
    idx = np.arange(-half, half + 1, dtype=np.float64)
    table, _ = quantize(lut_function(function)(np.ldexp(idx, in_shift - in_frac)), out_frac)
    return table, in_shift, -half


def _post_fields(layer: dict, node, shift: int, fy: int, notes: list, pin: dict | None = None) -> None:
    """The activation fields of a conv3d/dense/add layer (leaky slope as a shift, clip bounds as
    codes). pin: an imported quantizer {"frac", "min", "max"} whose integer range becomes clip bounds."""
    act = node.attrs.get("activation", "none")
    layer["activation"] = act
    if pin is not None and act != "leaky_relu":
        lo, hi = pin["min"], pin["max"]
        if act == "relu":
            lo = max(lo, 0)
        elif act == "clip":
            lo = max(lo, _code(node.attrs["min"], fy))
            hi = min(hi, _code(node.attrs["max"], fy))
        layer.update(activation="clip", clip_min=int(max(lo, -32768)), clip_max=int(min(max(hi, lo), 32767)))
        return
    if pin is not None:
        notes.append(f"{node.name}: the imported quantizer's integer range is not applied after a LeakyReLU")
    if act == "leaky_relu":
        slope = float(node.attrs["slope"])
        k = leaky_shift_for(slope)
        if abs(2.0**-k - slope) > 1e-12 * slope:
            notes.append(f"{node.name}: LeakyReLU slope {slope:g} -> 2^-{k} = {2.0**-k:g}")
        if shift + k > MAX_SHIFT:
            raise InputError(f"layer {node.name!r}: needs a shift of {shift + k} bits, more than {MAX_SHIFT}")
        layer["leaky_shift"] = int(k)
    elif act == "clip":
        layer["clip_min"] = _code(node.attrs["min"], fy)
        layer["clip_max"] = max(_code(node.attrs["max"], fy), layer["clip_min"])
    if shift > MAX_SHIFT:
        raise InputError(f"layer {node.name!r}: needs a shift of {shift} bits, more than {MAX_SHIFT}")


def _frac_within(w: np.ndarray, limit: int) -> int:
    """Largest weight frac_bits f <= WEIGHT_FRAC_MAX with round(max|w| 2^f) <= limit."""
    m = float(np.max(np.abs(w))) if np.size(w) else 0.0
    f = frac_bits_for(m, 1.0, limit, lo=-64, hi=WEIGHT_FRAC_MAX)
    while f > -64 and math.floor(m * 2.0**f + 0.5) > limit:
        f -= 1
    return f


def _quant(x: np.ndarray, frac: int, bits: int, rounding: str, limit: int) -> tuple[np.ndarray, int]:
    """Codes of x at `frac` within +-limit (half_up: nearest, ties up; floor: truncation)."""
    if rounding == "half_up" and limit == (INT16_MAX if bits == 16 else INT32_MAX):
        return quantize(x, frac, bits=bits)
    scaled = np.floor(np.ldexp(np.asarray(x, dtype=np.float64), int(frac)) + (0.5 if rounding == "half_up" else 0.0))
    n_sat = int(np.count_nonzero((scaled < -limit) | (scaled > limit)))
    return np.clip(scaled, -limit, limit).astype(np.int16 if bits == 16 else np.int32), n_sat


def _code(v: float, frac: int) -> int:
    """A real bound -> the nearest int16 code at `frac` (infinite bounds -> the int16 ends)."""
    if not np.isfinite(v):
        return 32767 if v > 0 else -32768
    return int(np.clip(np.floor(v * 2.0**frac + 0.5), -32768, 32767))


def leaky_shift_for(slope: float) -> int:
    """Nearest k in [1, 15] with 2^-k ~ slope (in log scale); InputError if slope is not in (0, 1)."""
    if not 0.0 < slope < 1.0:
        raise InputError(f"LeakyReLU slope {slope} must lie in (0, 1) to become a right shift")
    k = int(round(-math.log2(slope)))
    return min(max(k, 1), 15)


def calibration_ranges(graph: Graph, feeds: dict, batch: int = CALIB_BATCH) -> dict:
    """max |value| over the calibration set for every value of `graph` (float64 forward,
    streamed in batches of `batch` samples: `export.stream.value_ranges`)."""
    n = None
    for name in graph.inputs:
        if name not in feeds:
            raise InputError(f"calibration data lacks input {name!r} (has {sorted(feeds)})")
        x = np.asarray(feeds[name], dtype=np.float64)
        if not np.all(np.isfinite(x)):
            raise InputError(f"calibration input {name!r} contains NaN or inf")
        if n is None:
            n = x.shape[0]
        elif x.shape[0] != n:
            raise InputError("calibration inputs have different numbers of samples")
    if not n:
        raise InputError("calibration set is empty")
    return value_ranges(graph, feeds, batch)


def quantize_graph(graph: Graph, calib: dict, headroom: float = DEFAULT_HEADROOM,
                   per_element_inputs: bool = True, precision=None) -> Bundle:
    """Fold, calibrate and quantize `graph` (float) into a validated int16 Bundle.

    calib: input name -> (B, *shape) recorded real inputs. headroom: >= 1, extra range kept
    above the calibration maximum of every value (1.5 = half a bit). per_element_inputs: give
    1-D inputs that feed a dense layer per-element extra bits (`element_shifts`).
    InputError if a tensor cannot be represented (bias beyond int32, slope not a power of two
    within [2^-15, 2^-1], NaN/inf).
    """
    if not headroom >= 1.0:
        raise InputError(f"headroom must be >= 1, got {headroom}")
    g = prepare(graph)
    shapes = g.shapes()
    ranges = calibration_ranges(g, calib)
    fracs: dict = {}
    for name in g.inputs:
        pin = g.meta.get("value_frac", {}).get(name)
        fracs[name] = int(pin["frac"]) if pin else frac_bits_for(ranges[name], headroom, hi=INPUT_FRAC_MAX)
    shifts = element_shifts(g, calib, fracs) if per_element_inputs else {}
    for name in g.meta.get("value_frac", {}):
        shifts.pop(name, None)  # an imported input format stays exactly as imported
    if shifts:
        g = apply_element_shifts(g, shifts)
    tensors, tensor_frac, layers, notes = {}, {}, [], []
    pins = dict(g.meta.get("value_frac", {}))  # formats imported from QDQ / QONNX Quant nodes

    notes += list(g.meta.get("import_notes", []))

    def out_frac(name: str, cap: int, bits: int = 16) -> int:
        if name in pins:
            f = int(pins[name]["frac"])
            if f <= cap:
                return f
            notes.append(f"{name}: imported format 2^-{f} is finer than the layer's accumulator (2^-{cap}); "
                         f"re-quantized to 2^-{cap}")
            pins.pop(name)
            return cap
        return min(frac_bits_for(ranges[name], headroom, limit=2 ** (bits - 1) - 1), cap)

    for node in g.nodes:
        fx = [fracs[s] for s in node.inputs]
        layer = {"name": node.name, "op": node.op, "inputs": list(node.inputs), "output": node.output}
        prec = layer_precision(precision, node.name)
        abits = prec["activation_bits"]
        if abits < 16 and node.output not in pins:  # a narrower activation: its codes are clipped to abits
            alim = 2 ** (abits - 1) - 1
            pins_clip = {"min": -alim, "max": alim}
        else:
            pins_clip = pins.get(node.output)
        if node.op in COMPUTE_OPS:
            w, b = node.arrays["weight"], node.arrays["bias"]
            wlim, blim = 2 ** (prec["weight_bits"] - 1) - 1, 2 ** (prec["bias_bits"] - 1) - 1
            fw = weight_frac_bits(w) if wlim == INT16_MAX else _frac_within(w, wlim)
            while fw > FRAC_MIN - 32 and np.max(np.abs(b), initial=0.0) * 2.0 ** (fw + fx[0]) + 0.5 > min(blim,
                                                                                                         INT32_MAX):
                fw -= 1
            facc = fw + fx[0]
            fy = out_frac(node.output, facc, abits)
            shift = facc - fy
            wq, n_w = _quant(w, fw, 16, prec["rounding"], wlim)
            bq, n_b = _quant(b, facc, 32, prec["rounding"], blim)
            if n_w or n_b:
                raise InputError(f"layer {node.name!r}: weights or bias overflow their format")
            wname, bname = f"{node.name}.weight", f"{node.name}.bias"
            tensors[wname], tensor_frac[wname] = wq, fw
            tensors[bname], tensor_frac[bname] = bq, facc
            layer.update(weight=wname, bias=bname, shift=int(shift))
            _post_fields(layer, node, shift, fy, notes, pins_clip)
            if node.op == "conv3d":
                layer.update(stride=list(node.attrs["stride"]), padding=list(node.attrs["padding"]))
            fracs[node.output] = fy
        elif node.op == "add":
            fc = max(fx)
            if fc - min(fx) > ADD_ALIGN_MAX:
                raise InputError(f"layer {node.name!r}: the formats of the added values differ by {fc - min(fx)} "
                                 f"bits, more than {ADD_ALIGN_MAX}")
            fy = out_frac(node.output, fc, abits)
            layer.update(align=[int(fc - f) for f in fx], shift=int(fc - fy))
            _post_fields(layer, node, fc - fy, fy, notes, pins_clip)
            fracs[node.output] = fy
        elif node.op == "maxpool3d":
            layer.update(kernel=list(node.attrs["kernel"]), stride=list(node.attrs["stride"]),
                         ceil_mode=bool(node.attrs.get("ceil_mode", False)))
            fracs[node.output] = fx[0]
        elif node.op == "avgpool3d":
            k = int(np.prod(node.attrs["kernel"]))
            c = (k - 1).bit_length()  # ceil(log2 k)
            fy = out_frac(node.output, fx[0] + AVG_MULT_BITS + c, abits)
            layer.update(kernel=list(node.attrs["kernel"]), stride=list(node.attrs["stride"]),
                         multiplier=int(round(2.0 ** (AVG_MULT_BITS + c) / k)),
                         shift=int(AVG_MULT_BITS + c - (fy - fx[0])))
            fracs[node.output] = fy
        elif node.op == "lut":
            fy = LUT_OUT_FRAC - (16 - abits)
            table, in_shift, lo = lut_table(node.attrs["function"], fx[0], fy)
            tname = f"{node.name}.table"
            tensors[tname], tensor_frac[tname] = table, fy
            layer.update(function=node.attrs["function"], table=tname, in_shift=int(in_shift), index_min=int(lo))
            fracs[node.output] = fy
        elif node.op == "flatten":
            fracs[node.output] = fx[0]
        elif node.op == "concat":
            fy = min(fx)
            layer["shifts"] = [int(f - fy) for f in fx]
            fracs[node.output] = fy
        else:  # prepare() leaves only the ops above
            raise InputError(f"layer {node.name!r}: op {node.op!r} cannot be quantized")
        layers.append(layer)
    bad = unknown_layers(precision, [layer["name"] for layer in layers])
    if bad:
        raise InputError(f"precision config names layer(s) {bad} that the bundle does not have; its layers are "
                         f"{[layer['name'] for layer in layers]}")
    values = {k: {"shape": list(shapes[k]), "frac_bits": int(fracs[k])} for k in shapes}
    inputs = [{"name": k, "shape": list(shapes[k]), "frac_bits": int(fracs[k])} for k in g.inputs]
    for it in inputs:
        if it["name"] in shifts:
            it["element_shift"] = [int(v) for v in shifts[it["name"]]]
    outputs = []
    for o in g.outputs:
        n = int(np.prod(shapes[o.name]))
        outputs.append({"name": o.name, "shape": list(shapes[o.name]), "frac_bits": int(fracs[o.name]),
                        "scale": [float(v) for v in (o.scale if o.scale is not None else np.ones(n))],
                        "offset": [float(v) for v in (o.offset if o.offset is not None else np.zeros(n))]})
    meta = {"headroom": float(headroom), **({"precision": precision} if precision is not None else {}),
            "calibration_samples": int(np.asarray(calib[next(iter(g.inputs))]).shape[0]),
            "calibration_max_abs": {k: float(ranges[k]) for k in shapes}, "notes": notes,
            **{k: v for k, v in g.meta.items() if k != "input_bounds"}}
    bundle = Bundle(name=g.name, kind=g.kind, inputs=inputs, outputs=outputs, values=values, layers=layers,
                    tensors=tensors, tensor_frac=tensor_frac, meta=meta)
    validate(bundle)
    return bundle
