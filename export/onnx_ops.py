"""The map from ONNX operators to `export.graph` nodes (used by `export.onnx_import`).

Owns: one converter per supported operator (attributes, constant operands, the per-sample
layout described in `export.onnx_import`'s docstring), the refusal text for each
thing an operator may do that the bundle cannot (`fail`), and the bookkeeping of a conversion
(`Builder`: constants, ONNX shapes, aliases of values that need no layer, imported formats).
Must not: import torch, evaluate ONNX (folding and shape inference are `export.onnx_import`'s).
"""

from __future__ import annotations

import math
import re

import numpy as np

from export.graph import Node
from export.onnx_support import fail
from uav.errors import InputError


def attrs(node) -> dict:
    from onnx import helper

    return {a.name: helper.get_attribute_value(a) for a in node.attribute}


def canon(shape: list, what: str) -> tuple:
    """ONNX shape with batch axis -> per-sample graph shape (module docstring)."""
    per = [int(d) for d in shape[1:]]
    if len(per) == 1:
        return (per[0],)
    if len(per) == 2:
        return (per[0], 1, 1, per[1])
    if len(per) == 3:
        return (per[0], 1, per[1], per[2])
    if len(per) == 4:
        return tuple(per)
    raise InputError(f"{what} has rank {len(shape)}; supported are (B, F), (B, C, L), (B, C, H, W), (B, C, D, H, W)")


def _pow2_frac(scale) -> int | None:
    s = np.asarray(scale, dtype=np.float64).reshape(-1)
    if s.size == 0 or not np.all(s == s[0]) or not s[0] > 0:
        return None
    m, e = math.frexp(float(s[0]))
    return -(e - 1) if m == 0.5 else None


class Builder:
    """State of one ONNX -> Graph conversion."""

    def __init__(self, model, name: str):
        self.model = model
        self.name = name
        self.consts: dict = {}
        self.shapes: dict = {}  # ONNX value -> ONNX shape (batch first, -1 where symbolic)
        self.alias: dict = {}  # ONNX value -> the graph value it equals
        self.values: set = set()  # graph values (inputs and node outputs)
        self.nodes: list[Node] = []
        self.names: set = set()
        self.pins: dict = {}  # graph value -> {"frac", "min", "max"} from QDQ / Quant
        self.notes: list = []
        self.pending_q: dict = {}  # QuantizeLinear output -> (input, scale, zero point, node)

    def v(self, node, name: str) -> str:
        """The graph value an ONNX value stands for; refusal if it is none (e.g. integer codes)."""
        while name in self.alias:
            name = self.alias[name]
        if name not in self.values:
            raise fail(node, f"its input {name!r} is not a float value of the network (a constant where a "
                             "computed value is needed, or integer codes)")
        return name

    def const(self, node, name: str, what: str) -> np.ndarray:
        if not name or name not in self.consts:
            raise fail(node, f"its {what} must be a constant (an initializer)")
        return np.asarray(self.consts[name], dtype=np.float64)

    def emit(self, op: str, node, inputs: list, arrays: dict | None = None, attrs_: dict | None = None,
             output: str | None = None) -> None:
        base = re.sub(r"[^0-9A-Za-z_.-]", "_", node.name).strip("_.") or node.op_type
        name, k = base, 1
        while name in self.names:
            k += 1
            name = f"{base}_{k}"
        self.names.add(name)
        out = output or node.output[0]
        self.nodes.append(Node(op, name, [self.v(node, s) for s in inputs], out, dict(arrays or {}),
                               dict(attrs_ or {})))
        self.values.add(out)

    def rank(self, name: str) -> int:
        return len(self.shapes[name])


def _channel_vector(node, c: np.ndarray, shape: list) -> np.ndarray | None:
    """A constant operand that broadcasts along the channel axis only -> its per-channel vector
    (None for a scalar); refusal for anything that varies along other axes."""
    if c.size == 1:
        return None
    r = len(shape)
    full = c.reshape((1,) * (r - c.ndim) + c.shape)
    ch = shape[1]
    if full.shape[1] == ch and all(d == 1 for i, d in enumerate(full.shape) if i != 1):
        return full.reshape(ch)
    raise fail(node, f"its constant operand of shape {list(c.shape)} varies along more than the channel axis "
                     f"of a {shape} value")


def _affine(b: Builder, node, x: str, scale, bias) -> None:
    """x * scale + bias per channel as an eval-mode BatchNorm (it folds into the layer before, or
    becomes a diagonal layer)."""
    ch = canon(b.shapes[x], f"input of {node.name!r}")[0]
    gamma = np.broadcast_to(np.asarray(scale, dtype=np.float64), (ch,)).copy()
    beta = np.broadcast_to(np.asarray(bias, dtype=np.float64), (ch,)).copy()
    b.emit("batchnorm", node, [x], {"gamma": gamma, "beta": beta, "mean": np.zeros(ch), "var": np.ones(ch)},
           {"eps": 0.0})


def _pads(node, a: dict, in_sp: list, k: list, strides: list, dil: list) -> tuple[list, list]:
    n = len(in_sp)
    mode = a.get("auto_pad", b"NOTSET")
    mode = mode.decode() if isinstance(mode, bytes) else str(mode)
    if mode in ("NOTSET", ""):
        p = list(a.get("pads", [0] * (2 * n)))
        return p[:n], p[n:]
    if mode == "VALID":
        return [0] * n, [0] * n
    if mode in ("SAME_UPPER", "SAME_LOWER"):
        begin, end = [], []
        for size, kk, s, d in zip(in_sp, k, strides, dil):
            total = max((math.ceil(size / s) - 1) * s + (kk - 1) * d + 1 - size, 0)
            small = total // 2
            begin.append(small if mode == "SAME_UPPER" else total - small)
            end.append(total - begin[-1])
        return begin, end
    raise fail(node, f"auto_pad {mode!r} is not known")


def _conv(b: Builder, node, a: dict) -> None:
    ins = list(node.input)
    x = ins[0]
    r = b.rank(x)
    if r not in (3, 4, 5):
        raise fail(node, f"a {r}-D input; 1-D, 2-D and 3-D convolutions are supported")
    w = b.const(node, ins[1], "weight")
    bias = b.const(node, ins[2], "bias") if len(ins) > 2 and ins[2] else np.zeros(w.shape[0])
    nsp = r - 2
    k = list(w.shape[2:])
    strides = list(a.get("strides", [1] * nsp))
    dil = list(a.get("dilations", [1] * nsp))
    group = int(a.get("group", 1))
    begin, end = _pads(node, a, b.shapes[x][2:], k, strides, dil)
    if any(d != 1 for d in dil):  # a dilated kernel is the kernel with zeros between its taps (exact)
        big = np.zeros(w.shape[:2] + tuple((kk - 1) * d + 1 for kk, d in zip(k, dil)))
        big[(slice(None), slice(None)) + tuple(slice(None, None, d) for d in dil)] = w
        w, k = big, list(big.shape[2:])
    cin = b.shapes[x][1]
    m = w.shape[0]
    if group != 1:  # grouped / depthwise: the full kernel with zero blocks between groups (exact)
        if cin % group or m % group or w.shape[1] != cin // group:
            raise fail(node, f"group {group} does not divide {cin} input and {m} output channels")
        full = np.zeros((m, cin) + tuple(k))
        cg, mg = cin // group, m // group
        for gi in range(group):
            full[gi * mg:(gi + 1) * mg, gi * cg:(gi + 1) * cg] = w[gi * mg:(gi + 1) * mg]
        w = full
    fill = 3 - nsp
    w3 = w.reshape((m, cin) + (1,) * fill + tuple(k))
    pb, pe = [0] * fill + list(begin), [0] * fill + list(end)
    b.emit("conv3d", node, [x], {"weight": w3, "bias": np.broadcast_to(bias, (m,)).copy()},
           {"stride": [1] * fill + strides, "padding": pb if pb == pe else pb + pe, "activation": "none"})


def _pool(b: Builder, node, a: dict, op: str) -> None:
    x = node.input[0]
    r = b.rank(x)
    if r not in (3, 4, 5):
        raise fail(node, f"a {r}-D input; 1-D, 2-D and 3-D pooling is supported")
    if len([o for o in node.output if o]) > 1:
        raise fail(node, "the indices output is not supported")
    nsp = r - 2
    if node.op_type.startswith("Global"):
        k, strides = list(b.shapes[x][2:]), [1] * nsp
    else:
        k = list(a["kernel_shape"])
        strides = list(a.get("strides", [1] * nsp))
        begin, end = _pads(node, a, b.shapes[x][2:], k, strides, [1] * nsp)
        if any(begin) or any(end):
            raise fail(node, "padded pooling is not in the bundle format (pad with the convolution before it)")
        if any(d != 1 for d in a.get("dilations", [1] * nsp)):
            raise fail(node, "dilated pooling is not in the bundle format")
        if op == "avgpool3d" and a.get("ceil_mode", 0):
            raise fail(node, "average pooling in ceil mode is not in the bundle format")
    fill = 3 - nsp
    b.emit(op, node, [x], {}, {"kernel": [1] * fill + k, "stride": [1] * fill + strides,
                               "ceil_mode": bool(a.get("ceil_mode", 0)) and op == "maxpool3d"})


def _reshape(b: Builder, node) -> None:
    x, out = node.input[0], node.output[0]
    s, t = b.shapes[x], b.shapes[out]
    if len(t) == 2 and len(s) >= 2:  # (B, N): N is the per-sample size whatever the batch dimension did
        if len(s) == 2:
            b.alias[out] = b.v(node, x)
        else:
            b.emit("flatten", node, [x])
        b.shapes[out] = [s[0], int(np.prod(s[1:]))]
        return
    if any(d < 1 for d in t[1:]):
        raise fail(node, f"its output shape {t} is not static after the batch axis")
    if len(t) >= 2 and len(s) >= 2 and int(np.prod(s[1:])) == int(np.prod(t[1:])):
        try:
            same = canon(s, "input") == canon(t, "output")
        except InputError:
            same = False
        if same or (len(t) == 2 and len(s) == 2):
            b.alias[out] = b.v(node, x)
            return
    raise fail(node, f"it reshapes {s} to {t}; only flattening to (B, N) and adding or removing unit axes "
                     "are supported")


def _qdq_pin(b: Builder, node, value: str, scale, zero, qmin: int, qmax: int) -> None:
    """Keep a power-of-two, zero-offset quantizer as the value's format (and its integer range as
    clip bounds); anything else is re-quantized by calibration, and the notes say so."""
    frac = _pow2_frac(scale)
    z = np.asarray(zero, dtype=np.float64).reshape(-1) if zero is not None else np.zeros(1)
    if frac is not None and np.all(z == 0):
        b.pins[value] = {"frac": int(frac), "min": int(qmin), "max": int(qmax)}
    else:
        s = np.asarray(scale, dtype=np.float64).reshape(-1)
        why = "has a zero point" if np.any(z != 0) else (
            f"scale {float(s[0]):.6g} is not a power of two" if s.size == 1 else "scale is per-axis")
        b.notes.append(f"{node.name}: quantizer {why}; value {value!r} re-quantized to a power-of-two int16 format "
                       "from calibration")


def _int_range(dtype_or_bits, signed=True, narrow=False) -> tuple[int, int]:
    if isinstance(dtype_or_bits, (int, np.integer)):
        n = int(dtype_or_bits)
        lo, hi = (-(2 ** (n - 1)), 2 ** (n - 1) - 1) if signed else (0, 2**n - 1)
    else:
        info = np.iinfo(dtype_or_bits)
        lo, hi = int(info.min), int(info.max)
    return (lo + 1 if narrow and lo < 0 else lo), hi


def convert_node(b: Builder, node) -> None:
    """Append the graph node(s) for one ONNX node (after folding and shape inference)."""
    op, a = node.op_type, attrs(node)
    ins = list(node.input)
    out = node.output[0]
    consts = b.consts
    if op in ("Identity", "Dropout"):
        if op == "Dropout" and len(ins) > 2 and ins[2] and bool(np.asarray(consts.get(ins[2], False)).item()):
            raise fail(node, "training_mode is true")
        b.alias[out] = b.v(node, ins[0])
    elif op in ("Gemm", "MatMul"):
        if b.rank(ins[0]) != 2:
            raise fail(node, f"a {b.rank(ins[0])}-D input; only (B, K) inputs are supported")
        w = b.const(node, ins[1], "second operand")
        if op == "Gemm":
            if a.get("transA", 0):
                raise fail(node, "transA = 1 (the batch would be the reduced axis)")
            w = (w if a.get("transB", 0) else w.T) * float(a.get("alpha", 1.0))
            c = b.const(node, ins[2], "bias") * float(a.get("beta", 1.0)) if len(ins) > 2 and ins[2] else 0.0
        else:
            if w.ndim != 2:
                raise fail(node, f"a {w.ndim}-D weight; only 2-D weights are supported")
            w, c = w.T, 0.0
        bias = np.asarray(c, dtype=np.float64)
        if bias.size not in (1, w.shape[0]):
            raise fail(node, f"a bias of shape {list(bias.shape)} for {w.shape[0]} outputs")
        b.emit("dense", node, [ins[0]], {"weight": w, "bias": np.broadcast_to(bias.reshape(-1), (w.shape[0],)).copy()},
               {"activation": "none"})
    elif op in ("Add", "Sub", "Mul", "Div"):
        is_c = [s in consts for s in ins]
        if not any(is_c):
            if op != "Add":
                raise fail(node, f"{op} of two computed values is not in the bundle format (only Add is)")
            if b.shapes[ins[0]] != b.shapes[ins[1]]:
                raise fail(node, f"broadcasting add of {b.shapes[ins[0]]} and {b.shapes[ins[1]]}; residual adds "
                                 "need equal shapes")
            b.emit("add", node, ins, {}, {"activation": "none"})
            return
        if all(is_c):  # pragma: no cover - folded before
            raise fail(node, "constant inputs only (should have been folded)")
        x, c = (ins[1], consts[ins[0]]) if is_c[0] else (ins[0], consts[ins[1]])
        c = np.asarray(c, dtype=np.float64)
        if (op in ("Sub", "Div")) and is_c[0]:
            raise fail(node, f"constant {'minus' if op == 'Sub' else 'divided by'} a computed value")
        if op in ("Div",) and np.any(c == 0):
            raise fail(node, "division by zero")
        vec = _channel_vector(node, c, b.shapes[x])
        val = c.reshape(-1)[0] if vec is None else vec
        if op in ("Add", "Sub"):
            _affine(b, node, x, 1.0, val if op == "Add" else -val)
        elif vec is None:
            b.emit("mul", node, [x], {}, {"value": float(val if op == "Mul" else 1.0 / val)})
        else:
            _affine(b, node, x, val if op == "Mul" else 1.0 / val, 0.0)
    elif op == "Conv":
        _conv(b, node, a)
    elif op == "BatchNormalization":
        if a.get("training_mode", 0):
            raise fail(node, "training_mode = 1")
        arr = {k: b.const(node, s, k) for k, s in zip(("gamma", "beta", "mean", "var"), ins[1:5])}
        b.emit("batchnorm", node, [ins[0]], arr, {"eps": float(a.get("epsilon", 1e-5))})
    elif op == "Relu":
        b.emit("relu", node, [ins[0]])
    elif op == "LeakyRelu":
        b.emit("leaky_relu", node, [ins[0]], {}, {"slope": float(a.get("alpha", 0.01))})
    elif op == "PRelu":
        slope = b.const(node, ins[1], "slope").reshape(-1)
        if not np.all(slope == slope[0]):
            raise fail(node, "per-channel slopes that differ; the bundle's LeakyReLU has one slope per layer")
        b.emit("leaky_relu", node, [ins[0]], {}, {"slope": float(slope[0])})
    elif op == "Clip":
        lo = float(b.const(node, ins[1], "min").reshape(-1)[0]) if len(ins) > 1 and ins[1] else -np.inf
        hi = float(b.const(node, ins[2], "max").reshape(-1)[0]) if len(ins) > 2 and ins[2] else np.inf
        if lo == 0.0 and hi == np.inf:
            b.emit("relu", node, [ins[0]])
        else:
            b.emit("clip", node, [ins[0]], {}, {"min": lo, "max": hi})
    elif op in ("Sigmoid", "Tanh"):
        b.emit("lut", node, [ins[0]], {}, {"function": op.lower()})
    elif op in ("MaxPool", "GlobalMaxPool"):
        _pool(b, node, a, "maxpool3d")
    elif op in ("AveragePool", "GlobalAveragePool"):
        _pool(b, node, a, "avgpool3d")
    elif op == "Flatten":
        axis = int(a.get("axis", 1))
        if axis != 1:
            raise fail(node, f"axis {axis}; only flattening after the batch axis (axis 1) is supported")
        if b.rank(ins[0]) == 2:
            b.alias[out] = b.v(node, ins[0])
        else:
            b.emit("flatten", node, [ins[0]])
    elif op in ("Reshape", "Squeeze", "Unsqueeze"):
        _reshape(b, node)
    elif op == "Concat":
        r = b.rank(ins[0])
        axis = int(a["axis"])
        if axis not in (1, 1 - r):
            raise fail(node, f"axis {axis}; only concatenation along the channel axis (1) is supported")
        b.emit("concat", node, ins)
    elif op == "QuantizeLinear":
        scale = b.const(node, ins[1], "scale")
        zp = consts.get(ins[2]) if len(ins) > 2 and ins[2] else None
        b.pending_q[out] = (ins[0], scale, zp, node)
    elif op == "DequantizeLinear":
        if ins[0] not in b.pending_q:
            raise fail(node, "it dequantizes integer codes that no QuantizeLinear of this network produced")
        src, qscale, zp, qnode = b.pending_q[ins[0]]
        scale = b.const(node, ins[1], "scale")
        value = b.v(node, src)
        if qscale.shape != scale.shape or not np.array_equal(qscale, scale):
            b.notes.append(f"{node.name}: its scale differs from {qnode.name}'s; value {value!r} re-quantized")
        else:
            lo, hi = _int_range(np.asarray(zp).dtype if zp is not None else np.uint8)
            _qdq_pin(b, qnode, value, scale, zp, lo, hi)
        b.alias[out] = value
    elif op == "Quant":  # QONNX: quantize and dequantize in one node
        scale = b.const(node, ins[1], "scale")
        zero = b.const(node, ins[2], "zero point")
        bits = b.const(node, ins[3], "bit width").reshape(-1)[0]
        if bits != int(bits):
            raise fail(node, f"a non-integer bit width {bits}")
        value = b.v(node, ins[0])
        lo, hi = _int_range(int(bits), bool(a.get("signed", 1)), bool(a.get("narrow", 0)))
        _qdq_pin(b, node, value, scale, zero, lo, hi)
        b.alias[out] = value
    else:  # pragma: no cover - SUPPORTED lists exactly the branches above
        raise fail(node, "the operator has no mapping to the bundle format")
