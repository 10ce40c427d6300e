"""The `.ef16` bundle: the in-memory `Bundle`, its validation, writer and reader.

Owns: the byte layout, header fields and graph rules of docs/bundle-format.md (sections 1-4):
`write_bundle`, `read_bundle` (every corruption -> one-line InputError), `validate` (shape,
format and shift consistency of the integer program, and the resource limits of uav.limits:
elements per value and in all, tensor sizes, layer count, work per sample, JSON nesting),
`encode`/`decode` on bytes. The limits are checked on the header alone, before a tensor is
copied or a value allocated, so an absurd but well-formed bundle is refused at once.
Must not: import torch, quantize, or run the model (that is `export.golden`).
"""

from __future__ import annotations

import json
import math
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from export import ndops
from export.fixedpoint import FRAC_MAX, FRAC_MIN, MAX_SHIFT
from uav import limits
from uav.errors import InputError
from uav.files import atomic_write
from uav.plain import to_plain

MAGIC = b"EF16BNDL"
VERSION = 1
FORMAT = "edgeflight-ef16"
PREAMBLE = struct.Struct("<8sIIIIQ")  # magic, version, header_nbytes, header_crc32, payload_crc32, payload_nbytes
assert PREAMBLE.size == 32
ARITHMETIC = {"word_bits": 16, "bias_bits": 32, "accumulator": "exact", "rounding": "half_up",
              "saturation": "int16"}
HEADER_ALIGN = 64
TENSOR_ALIGN = 16
MAX_HEADER = 1 << 24
DTYPES = {"int16": np.dtype("<i2"), "int32": np.dtype("<i4")}
LAYER_OPS = ("dense", "conv3d", "maxpool3d", "flatten", "concat", "avgpool3d", "add", "lut")
ACTIVATIONS = ("none", "relu", "leaky_relu", "clip")
LUT_MAX = 65536


@dataclass
class Bundle:
    """A quantized network: the integer program of docs/bundle-format.md and its tensors.

    inputs/outputs: lists of {"name", "shape", "frac_bits"} (outputs also "scale", "offset");
    values: name -> {"shape", "frac_bits"}; layers: list of layer dicts (section 4);
    tensors: name -> int16/int32 numpy array; tensor_frac: name -> frac_bits; meta: informative.
    """

    name: str
    kind: str
    inputs: list
    outputs: list
    values: dict
    layers: list
    tensors: dict
    tensor_frac: dict
    meta: dict = field(default_factory=dict)

    def macs(self) -> int:
        """Multiply-accumulates per sample (dense + conv3d)."""
        total = 0
        for layer in self.layers:
            if layer["op"] in ("dense", "conv3d"):
                w = self.tensors[layer["weight"]]
                total += int(np.prod(self.values[layer["output"]]["shape"])) * int(np.prod(w.shape[1:]))
        return total

    def params(self) -> int:
        return int(sum(t.size for t in self.tensors.values()))

    def payload_bytes(self) -> int:
        return int(sum(t.nbytes for t in self.tensors.values()))


def _err(msg: str) -> InputError:
    return InputError(msg)


def _int(v, what: str, lo=None, hi=None) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
        raise _err(f"{what} must be an integer, got {v!r}")
    v = int(v)
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise _err(f"{what} = {v} is outside [{lo}, {hi}]")
    return v


def _shape(v, what: str, limit: str = "value_elements") -> tuple:
    """A non-empty list of positive ints whose product is within the limit `limit`."""
    if not isinstance(v, (list, tuple)) or not v or len(v) > 8:
        raise _err(f"{what} must be a non-empty list of at most 8 positive ints, got {_short(v)}")
    shape = tuple(_int(d, what, 1, 1 << 30) for d in v)
    limits.check(limit, math.prod(shape), f"{what} {list(shape)}: elements")
    return shape


def _name(v, what: str) -> str:
    """A name field: a string (a list or number where a name belongs is refused, not hashed)."""
    if not isinstance(v, str):
        raise _err(f"{what} must be a string, got {_short(v)}")
    return v


def _short(v, n: int = 60) -> str:
    text = repr(v)
    return text if len(text) <= n else text[:n] + "..."


def _depth(obj) -> int:
    """Nesting depth of parsed JSON, without recursion."""
    deepest, stack = 0, [(obj, 1)]
    while stack:
        o, d = stack.pop()
        if isinstance(o, (list, dict)):
            deepest = max(deepest, d)
            stack.extend((x, d + 1) for x in (o.values() if isinstance(o, dict) else o))
    return deepest


def work(b: Bundle, shapes: dict) -> int:
    """Operations per sample the program implies: MACs of dense/conv3d, kernel volume x output
    elements of the pools, output elements of every other layer (Python ints, no overflow)."""
    total = 0
    for layer in b.layers:
        out = math.prod(shapes[layer["output"]])
        if layer["op"] in ("dense", "conv3d"):
            total += out * math.prod(b.tensors[layer["weight"]].shape[1:])
        elif layer["op"] in ("maxpool3d", "avgpool3d"):
            total += out * math.prod(layer["kernel"])
        else:
            total += out * len(layer["inputs"])
    return total


def _triple(v, what: str, lo: int) -> tuple:
    if not isinstance(v, (list, tuple)) or len(v) != 3:
        raise _err(f"{what} must be three ints, got {v!r}")
    return tuple(_int(d, what, lo, 1 << 16) for d in v)


def validate(b: Bundle) -> dict:
    """Check the integer program against docs/bundle-format.md section 4.

    Returns the shape of every value. InputError (one line) naming the first violation.
    """
    values = {}
    if not isinstance(b.values, dict) or not b.values:
        raise _err("bundle has no values table")
    for name, v in b.values.items():
        if not isinstance(v, dict):
            raise _err(f"value {name!r} must be an object")
        values[name] = (_shape(v.get("shape"), f"value {name!r} shape"),
                        _int(v.get("frac_bits"), f"value {name!r} frac_bits", FRAC_MIN, FRAC_MAX))
    limits.check("bundle_elements", sum(math.prod(s) for s, _ in values.values()), "elements of all values")
    limits.check("bundle_params", sum(int(t.size) for t in b.tensors.values()), "elements of all tensors")
    if isinstance(b.layers, list):
        limits.check("layers", len(b.layers), "layers")
    for name, t in b.tensors.items():
        limits.check("tensor_elements", int(t.size), f"tensor {name!r} elements")
        if t.dtype.name not in DTYPES:
            raise _err(f"tensor {name!r} has dtype {t.dtype}, expected int16 or int32")
        if name not in b.tensor_frac:
            raise _err(f"tensor {name!r} has no frac_bits")
    for kind, items in (("input", b.inputs), ("output", b.outputs)):
        if not isinstance(items, list) or not items:
            raise _err(f"bundle has no {kind}s")
        for it in items:
            if not isinstance(it, dict):
                raise _err(f"{kind} {_short(it)} must be an object")
            if _name(it.get("name"), f"{kind} name") not in values:
                raise _err(f"{kind} {it!r} does not name a value")
            shape, frac = values[it["name"]]
            if _shape(it.get("shape"), f"{kind} shape") != shape or it.get("frac_bits") != frac:
                raise _err(f"{kind} {it['name']!r} shape/frac_bits disagree with its value")
    for it in b.inputs:
        if "element_shift" in it:
            n = int(np.prod(values[it["name"]][0]))
            es = it["element_shift"]
            if not isinstance(es, list) or len(es) != n:
                raise _err(f"input {it['name']!r} element_shift must be {n} ints")
            for v in es:
                _int(v, f"input {it['name']!r} element_shift", 0, 15)
    for it in b.outputs:
        n = int(np.prod(values[it["name"]][0]))
        for key in ("scale", "offset"):
            arr = it.get(key)
            if not isinstance(arr, list) or len(arr) != n or not all(
                    isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in arr):
                raise _err(f"output {it['name']!r} {key} must be {n} finite numbers")
    written = {it["name"] for it in b.inputs}
    if len(written) != len(b.inputs):
        raise _err("an input is listed twice")
    used_tensors = set()
    if not isinstance(b.layers, list) or not b.layers:
        raise _err("bundle has no layers")
    for i, layer in enumerate(b.layers):
        if not isinstance(layer, dict):
            raise _err(f"layer {i} must be an object")
        lname = _name(layer.get("name", f"#{i}"), f"layer {i} name")
        op = layer.get("op")
        if not isinstance(op, str) or op not in LAYER_OPS:
            raise _err(f"layer {lname!r}: unknown op {_short(op)}")
        srcs = layer.get("inputs")
        if not isinstance(srcs, list) or not srcs:
            raise _err(f"layer {lname!r}: inputs must be a non-empty list")
        for s in srcs:
            if _name(s, f"layer {lname!r} input") not in written:
                raise _err(f"layer {lname!r} reads {s!r}, which is not an input or an earlier output")
        out = _name(layer.get("output"), f"layer {lname!r} output")
        if out not in values:
            raise _err(f"layer {lname!r} writes {out!r}, which is not in the values table")
        if out in written:
            raise _err(f"value {out!r} is written twice (layer {lname!r})")
        out_shape, out_frac = values[out]
        if op not in ("concat", "add") and len(srcs) != 1:
            raise _err(f"layer {lname!r}: {op} takes exactly one input")
        in_shape, in_frac = values[srcs[0]]
        if op in ("dense", "conv3d"):
            wname = _name(layer.get("weight"), f"layer {lname!r} weight")
            bname = _name(layer.get("bias"), f"layer {lname!r} bias")
            if wname not in b.tensors or bname not in b.tensors:
                raise _err(f"layer {lname!r}: weight {wname!r} or bias {bname!r} is not a tensor")
            if wname in used_tensors or bname in used_tensors or wname == bname:
                raise _err(f"layer {lname!r}: tensors {wname!r}/{bname!r} are used by another layer")
            used_tensors.update((wname, bname))
            w, bias = b.tensors[wname], b.tensors[bname]
            if w.dtype.name != "int16" or bias.dtype.name != "int32":
                raise _err(f"layer {lname!r}: weight must be int16 and bias int32")
            if op == "dense":
                if len(in_shape) != 1 or w.shape != (out_shape[0], in_shape[0]) or len(out_shape) != 1:
                    raise _err(f"layer {lname!r}: dense weight {w.shape} does not map {in_shape} to {out_shape}")
            else:
                stride = _triple(layer.get("stride"), f"layer {lname!r} stride", 1)
                padding = _padding(layer.get("padding"), f"layer {lname!r} padding")
                if len(in_shape) != 4 or w.ndim != 5 or w.shape[1] != in_shape[0]:
                    raise _err(f"layer {lname!r}: conv3d weight {w.shape} does not fit input {in_shape}")
                expect = (w.shape[0],) + ndops.conv3d_out_shape(in_shape[1:], w.shape[2:], stride, padding)
                if out_shape != expect:
                    raise _err(f"layer {lname!r}: conv3d output shape {out_shape} should be {expect}")
            if bias.shape != (w.shape[0],):
                raise _err(f"layer {lname!r}: bias shape {bias.shape} should be ({w.shape[0]},)")
            fw = b.tensor_frac[wname]
            if b.tensor_frac[bname] != fw + in_frac:
                raise _err(f"layer {lname!r}: bias frac_bits {b.tensor_frac[bname]} must equal weight + input "
                           f"frac_bits {fw + in_frac}")
            shift = _int(layer.get("shift"), f"layer {lname!r} shift", 0, MAX_SHIFT)
            if out_frac != fw + in_frac - shift:
                raise _err(f"layer {lname!r}: output frac_bits {out_frac} != {fw} + {in_frac} - shift {shift}")
            _check_activation(layer, lname, shift)
        elif op == "add":
            if len(srcs) != 2:
                raise _err(f"layer {lname!r}: add takes exactly two inputs")
            align = layer.get("align")
            if not isinstance(align, list) or len(align) != 2:
                raise _err(f"layer {lname!r}: add needs two align shifts")
            fc = None
            for s, sh in zip(srcs, align):
                shp, fr = values[s]
                if shp != out_shape:
                    raise _err(f"layer {lname!r}: add input {s!r} has shape {list(shp)}, output {list(out_shape)}")
                f = fr + _int(sh, f"layer {lname!r} align", 0, 40)
                if fc is not None and f != fc:
                    raise _err(f"layer {lname!r}: aligned inputs must share frac_bits ({fc} vs {f})")
                fc = f
            shift = _int(layer.get("shift"), f"layer {lname!r} shift", 0, MAX_SHIFT)
            if out_frac != fc - shift:
                raise _err(f"layer {lname!r}: output frac_bits {out_frac} != {fc} - shift {shift}")
            _check_activation(layer, lname, shift)
        elif op == "avgpool3d":
            kernel = _triple(layer.get("kernel"), f"layer {lname!r} kernel", 1)
            stride = _triple(layer.get("stride"), f"layer {lname!r} stride", 1)
            _int(layer.get("multiplier"), f"layer {lname!r} multiplier", 1, 32767)
            _int(layer.get("shift"), f"layer {lname!r} shift", 0, MAX_SHIFT)
            if len(in_shape) != 4:
                raise _err(f"layer {lname!r}: avgpool3d needs a (C, D, H, W) input, got {in_shape}")
            expect = (in_shape[0],) + ndops.pool3d_out_shape(in_shape[1:], kernel, stride, False)
            if out_shape != expect:
                raise _err(f"layer {lname!r}: avgpool3d output shape {out_shape} should be {expect}")
        elif op == "lut":
            tname = _name(layer.get("table"), f"layer {lname!r} table")
            if tname not in b.tensors or tname in used_tensors:
                raise _err(f"layer {lname!r}: table {tname!r} is not a tensor or is used by another layer")
            used_tensors.add(tname)
            t = b.tensors[tname]
            if t.dtype.name != "int16" or t.ndim != 1 or not 1 <= t.size <= LUT_MAX:
                raise _err(f"layer {lname!r}: table must be a 1-D int16 tensor of 1..{LUT_MAX} entries")
            _int(layer.get("in_shift"), f"layer {lname!r} in_shift", 0, 15)
            _int(layer.get("index_min"), f"layer {lname!r} index_min", -32768, 32767)
            if out_shape != in_shape or out_frac != b.tensor_frac[tname]:
                raise _err(f"layer {lname!r}: lut output must have the input's shape and the table's frac_bits")
        elif op == "maxpool3d":
            kernel = _triple(layer.get("kernel"), f"layer {lname!r} kernel", 1)
            stride = _triple(layer.get("stride"), f"layer {lname!r} stride", 1)
            ceil_mode = layer.get("ceil_mode")
            if not isinstance(ceil_mode, bool):
                raise _err(f"layer {lname!r}: ceil_mode must be true or false")
            if len(in_shape) != 4:
                raise _err(f"layer {lname!r}: maxpool3d needs a (C, D, H, W) input, got {in_shape}")
            expect = (in_shape[0],) + ndops.pool3d_out_shape(in_shape[1:], kernel, stride, ceil_mode)
            if out_shape != expect or out_frac != in_frac:
                raise _err(f"layer {lname!r}: maxpool3d output must be {expect} with the input's frac_bits")
        elif op == "flatten":
            if out_shape != (int(np.prod(in_shape)),) or out_frac != in_frac:
                raise _err(f"layer {lname!r}: flatten output must be ({int(np.prod(in_shape))},) "
                           "with the input's frac_bits")
        elif op == "concat":
            if len(srcs) < 2:
                raise _err(f"layer {lname!r}: concat needs two or more inputs")
            shifts = layer.get("shifts")
            if not isinstance(shifts, list) or len(shifts) != len(srcs):
                raise _err(f"layer {lname!r}: concat needs one shift per input")
            total = 0
            for s, sh in zip(srcs, shifts):
                shp, fr = values[s]
                if shp[1:] != in_shape[1:]:
                    raise _err(f"layer {lname!r}: concat input {s!r} differs from the first in more than axis 0")
                if _int(sh, f"layer {lname!r} shift", 0, MAX_SHIFT) != fr - out_frac:
                    raise _err(f"layer {lname!r}: concat shift for {s!r} must be {fr - out_frac}")
                total += shp[0]
            if out_shape != (total,) + in_shape[1:]:
                raise _err(f"layer {lname!r}: concat output shape {out_shape} should be {(total,) + in_shape[1:]}")
        written.add(out)
    for it in b.outputs:
        if it["name"] not in written:
            raise _err(f"output {it['name']!r} is never written")
    unused = set(b.tensors) - used_tensors
    if unused:
        raise _err(f"tensors not used by any layer: {sorted(unused)}")
    shapes = {k: v[0] for k, v in values.items()}
    limits.check("work", work(b, shapes), "operations per sample")
    return shapes


def _padding(v, what: str) -> tuple:
    if not isinstance(v, (list, tuple)) or len(v) not in (3, 6):
        raise _err(f"{what} must be three or six ints, got {v!r}")
    return tuple(_int(d, what, 0, 1 << 16) for d in v)


def _check_activation(layer: dict, lname: str, shift: int) -> None:
    act = layer.get("activation")
    if act not in ACTIVATIONS:
        raise _err(f"layer {lname!r}: unknown activation {act!r}")
    if act == "leaky_relu":
        k = _int(layer.get("leaky_shift"), f"layer {lname!r} leaky_shift", 1, 15)
        if shift + k > MAX_SHIFT:
            raise _err(f"layer {lname!r}: shift + leaky_shift = {shift + k} exceeds {MAX_SHIFT}")
    elif "leaky_shift" in layer:
        raise _err(f"layer {lname!r}: leaky_shift given for activation {act!r}")
    if act == "clip":
        lo = _int(layer.get("clip_min"), f"layer {lname!r} clip_min", -32768, 32767)
        if _int(layer.get("clip_max"), f"layer {lname!r} clip_max", lo, 32767) < lo:
            raise _err(f"layer {lname!r}: clip_max < clip_min")
    elif "clip_min" in layer or "clip_max" in layer:
        raise _err(f"layer {lname!r}: clip bounds given for activation {act!r}")


# --- bytes -------------------------------------------------------------------------------
def _align(n: int, a: int) -> int:
    return (n + a - 1) // a * a


def _tensor_order(b: Bundle) -> list:
    order = []
    for layer in b.layers:
        for key in ("weight", "bias", "table"):
            if key in layer and layer[key] not in order:
                order.append(layer[key])
    return order + [k for k in b.tensors if k not in order]


def encode(b: Bundle) -> bytes:
    """Bundle -> the bytes of a `.ef16` file (validates first)."""
    validate(b)
    payload = bytearray()
    entries = []
    for name in _tensor_order(b):
        t = b.tensors[name]
        raw = np.ascontiguousarray(t, dtype=DTYPES[t.dtype.name]).tobytes()
        payload += b"\0" * (_align(len(payload), TENSOR_ALIGN) - len(payload))
        entries.append({"name": name, "dtype": t.dtype.name, "shape": list(t.shape),
                        "frac_bits": int(b.tensor_frac[name]), "offset": len(payload), "nbytes": len(raw),
                        "crc32": zlib.crc32(raw)})
        payload += raw
    header = {
        "format": FORMAT, "version": VERSION, "name": b.name, "kind": b.kind, "arithmetic": dict(ARITHMETIC),
        "payload_offset": 0, "inputs": b.inputs, "outputs": b.outputs, "values": b.values,
        "tensors": entries, "layers": b.layers, "meta": to_plain(b.meta),
    }
    return seal(header, bytes(payload))


def seal(header: dict, payload: bytes) -> bytes:
    """A header object and the payload bytes -> the file's bytes, with payload_offset, both
    CRCs and the padding filled in (no validation: `encode` validates; tests build defective
    bundles with valid checksums through this)."""
    header = dict(header)
    # payload_offset depends on the header length, which depends on payload_offset's digits.
    offset = 0
    for _ in range(4):
        header["payload_offset"] = offset
        text = json.dumps(header, separators=(",", ":"), sort_keys=False, allow_nan=False).encode("utf-8")
        new = _align(PREAMBLE.size + len(text), HEADER_ALIGN)
        if new == offset:
            break
        offset = new
    else:  # pragma: no cover - converges in two rounds
        raise RuntimeError("payload offset did not converge")
    pre = PREAMBLE.pack(MAGIC, VERSION, len(text), zlib.crc32(text), zlib.crc32(bytes(payload)), len(payload))
    return pre + text + b"\0" * (offset - PREAMBLE.size - len(text)) + bytes(payload)


def write_bundle(b: Bundle, path) -> Path:
    """Write `b` to `path` atomically; returns the path."""
    data = encode(b)
    path = Path(path)
    with atomic_write(path) as tmp:
        tmp.write_bytes(data)
    return path


def decode(data: bytes, source: str = "bundle") -> Bundle:
    """Bytes of a `.ef16` file -> Bundle. InputError (one line, prefixed by `source`) on any defect."""
    try:
        return _decode(bytes(data))
    except ValueError as exc:  # the checks' InputError, or numpy refusing the corrupt bytes
        raise InputError(f"{source}: {exc}") from None


def _decode(data: bytes) -> Bundle:
    if len(data) < PREAMBLE.size:
        raise _err(f"truncated: {len(data)} bytes, shorter than the 32-byte preamble")
    magic, version, h_n, h_crc, p_crc, p_n = PREAMBLE.unpack_from(data)
    if magic != MAGIC:
        raise _err(f"bad magic {magic!r}, not an .ef16 bundle")
    if version != VERSION:
        raise _err(f"unsupported bundle version {version} (this reader knows {VERSION})")
    if not 2 <= h_n <= MAX_HEADER:
        raise _err(f"header length {h_n} is out of range")
    offset = _align(PREAMBLE.size + h_n, HEADER_ALIGN)
    if len(data) < offset + p_n:
        raise _err(f"truncated: {len(data)} bytes, header and payload need {offset + p_n}")
    if len(data) > offset + p_n:
        raise _err(f"{len(data) - offset - p_n} unexpected bytes after the payload")
    text = data[PREAMBLE.size:PREAMBLE.size + h_n]
    if zlib.crc32(text) != h_crc:
        raise _err("header checksum mismatch (corrupt header)")
    if any(data[PREAMBLE.size + h_n:offset]):
        raise _err("non-zero padding between header and payload")
    payload = data[offset:]
    if zlib.crc32(payload) != p_crc:
        raise _err("payload checksum mismatch (corrupt payload)")
    try:
        header = json.loads(text.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise _err(f"header is not UTF-8 JSON ({type(exc).__name__})") from None
    except RecursionError:  # brackets nested deeper than the parser's stack
        raise _err(f"header JSON nests deeper than the limit json_depth = {limits.limit('json_depth')}") from None
    if not isinstance(header, dict):
        raise _err("header is not a JSON object")
    limits.check("json_depth", _depth(header), "header JSON nesting depth")
    for key in ("format", "version", "name", "kind", "arithmetic", "payload_offset", "inputs", "outputs", "values",
                "tensors", "layers"):
        if key not in header:
            raise _err(f"header lacks required field {key!r}")
    if header["format"] != FORMAT:
        raise _err(f"header format {header['format']!r} is not {FORMAT!r}")
    if header["version"] != version:
        raise _err(f"header version {header['version']!r} disagrees with the preamble's {version}")
    if header["arithmetic"] != ARITHMETIC:
        raise _err(f"unsupported arithmetic {header['arithmetic']!r}")
    for key in ("name", "kind"):
        _name(header[key], f"header {key}")
    for key in ("inputs", "outputs", "layers"):
        if not isinstance(header[key], list):
            raise _err(f"header {key} must be a list, got {_short(header[key])}")
    if not isinstance(header["values"], dict):
        raise _err(f"header values must be an object, got {_short(header['values'])}")
    if header["payload_offset"] != offset:
        raise _err(f"header payload_offset {header['payload_offset']!r} should be {offset}")
    tensors, fracs = {}, {}
    if not isinstance(header["tensors"], list):
        raise _err("header tensors must be a list")
    spans = []
    for t in header["tensors"]:
        if not isinstance(t, dict):
            raise _err("tensor entry is not an object")
        name = t.get("name")
        if not isinstance(name, str) or name in tensors:
            raise _err(f"tensor name {name!r} is missing or repeated")
        if not isinstance(t.get("dtype"), str) or t["dtype"] not in DTYPES:
            raise _err(f"tensor {name!r}: dtype {t.get('dtype')!r} is not int16 or int32")
        dt = DTYPES[t["dtype"]]
        shape = _shape(t.get("shape"), f"tensor {name!r} shape", "tensor_elements")
        off = _int(t.get("offset"), f"tensor {name!r} offset", 0, len(payload))
        nbytes = _int(t.get("nbytes"), f"tensor {name!r} nbytes", 0, len(payload))
        if off % TENSOR_ALIGN:
            raise _err(f"tensor {name!r}: offset {off} is not a multiple of {TENSOR_ALIGN}")
        if nbytes != math.prod(shape) * dt.itemsize:
            raise _err(f"tensor {name!r}: nbytes {nbytes} does not match shape {list(shape)} of {t['dtype']}")
        if off + nbytes > len(payload):
            raise _err(f"tensor {name!r} runs past the end of the payload")
        raw = payload[off:off + nbytes]
        if zlib.crc32(raw) != t.get("crc32"):
            raise _err(f"tensor {name!r}: checksum mismatch")
        spans.append((off, off + nbytes, name))
        tensors[name] = np.frombuffer(raw, dtype=dt).reshape(shape).astype(dt.newbyteorder("="))
        fracs[name] = _int(t.get("frac_bits"), f"tensor {name!r} frac_bits", -64, 96)
    spans.sort()
    for (_, a1, an), (b0, _, bn) in zip(spans, spans[1:]):
        if b0 < a1:
            raise _err(f"tensors {an!r} and {bn!r} overlap")
    pos = 0
    for a0, a1, _ in spans + [(len(payload), len(payload), "")]:
        if any(payload[pos:a0]):
            raise _err(f"non-zero bytes between tensors at payload offset {pos}")
        pos = max(pos, a1)
    b = Bundle(name=str(header["name"]), kind=str(header["kind"]), inputs=header["inputs"], outputs=header["outputs"],
               values=header["values"], layers=header["layers"], tensors=tensors, tensor_frac=fracs,
               meta=header.get("meta", {}) if isinstance(header.get("meta", {}), dict) else {})
    validate(b)
    return b


def read_bundle(path) -> Bundle:
    """Read and fully validate a `.ef16` file. InputError (one line) on any defect."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"bundle {path} does not exist or is not a file")
    try:
        data = path.read_bytes()
    except PermissionError:
        raise InputError(f"bundle {path}: permission denied") from None
    return decode(data, source=str(path))
