"""The compiler: a `.ef16` bundle -> memory images + a layer program + predicted cycles.

Owns: the data layout of the MAC array (which activation slot holds which element, which
lane's weight bank holds which weight at which address, where each bias lives), the layer
program the sequencer runs (one `LayerOp` per hardware pass, each an 8-level loop nest), the
cycle prediction and the refusals (one-line `InputError` naming the limit a bundle exceeds);
`hdl.program_model.execute` is the numpy model of the compiled program.
Must not: import amaranth (it runs without building hardware) or torch.

Layout (N lanes, N activation banks, N bias banks; slot s lives in bank s % N, word s // N):
- 1-D values occupy slots base + k. 4-D values (C, D, H, W) are channels-last:
  slot = base + ((d*H + h)*W + w)*cs + c, with channel stride cs = C for graph inputs and
  cs = roundup(C, N) for conv3d/maxpool3d outputs, so the N channels a group produces land
  in N different banks and are written in one cycle.
- 1-channel maps that conv3d, a pool or an add computes are compact (cs = 1) when N > 1 and
  every op that reads them can (conv3d, pools, add, flatten): a pool or a conv with one
  output channel then spreads output positions over the lanes (`slide`: lane l takes the
  position w + l of an output row, reads slot e + l and writes slot o + l, for the first
  wcount = OW lanes), and an add of two such maps takes N consecutive elements per step.
- flatten is free: its output aliases its input's slots (the permutation C-order ->
  channels-last is folded into the next dense layer's weight columns).
- concat copies each input (with its rounding shift) to an N-aligned part of the output;
  the gaps between parts get zero weight columns in the dense layer that reads it.
- Lane l of a dense layer with split s (a power of two, s | N) computes output
  m = g*(N/s) + l // s of group g over the input slots t*s + l % s, t = 0..T-1; the
  reduction tree adds the s partial sums (log2 s adder levels). s = 1 is the classic
  output-parallel schedule; s > 1 keeps lanes busy when a layer has fewer outputs than lanes.
- Lane l's weight bank holds, at address wbase(layer) + g*T + t, the weight it multiplies at
  that step (0 where the lane has no output or the slot no element), so every lane reads
  its own bank at one common address every cycle.

Loop nest (levels outer -> inner): 0 group, 1-3 output position (od, oh, ow), 4-6 kernel
offset (i, j, l), 7 input channel / step t. Each channel of the sequencer (read slot `e`,
weight address `wa`, output slot `o`, bias slot `b`, padding coordinates `d`, `h`, `w`) is
init + sum_k idx_k * stride_k; the hardware adds `jump[k]` when level k advances and the
levels inside it wrap (jump_k = stride_k - sum_{j>k} (count_j - 1) stride_j).
"""

from __future__ import annotations

import numpy as np

from export.bundle import Bundle, read_bundle, validate
from export.ndops import pads
from hdl.alloc import allocate
from hdl.concat import concat_items
from hdl.limits import CYCLES_LIMIT, check_work
from hdl.params import MAX_PASSES_LIMIT, ArrayConfig
from hdl.program import (
    FINISH_CYCLES,
    LEVELS,
    Program,
    ValueLayout,
    _make_op,
    _pow2_ceil,
    _roundup,
    op_cycles,
)
from hdl.rows import conv3d_rows, plan_rows
from uav.errors import InputError

SUPPORTED_OPS = ("dense", "conv3d", "maxpool3d", "avgpool3d", "add", "flatten", "concat")
HW_ACTIVATIONS = ("none", "relu", "leaky_relu")  # what the post-processors implement


class _Builder:
    def __init__(self, bundle: Bundle, config: ArrayConfig, remainders: bool = True):
        self.b = bundle
        self.remainders = remainders  # hdl.rows may give a conv's partial channel group a pass of its own
        self.cfg = config
        self.n = config.lanes
        self.shapes = validate(bundle)
        self.values: dict = {}
        self.weight_cols: list = []  # per op: (N, depth_part) int16
        self.bias_parts: list = []  # per op: slots array
        self.ops: list = []
        self.wbase = 0
        self.bbase = 0
        self.readers: dict = {}  # value -> [(op, output)] of the layers that read it
        for layer in bundle.layers:
            for v in layer.get("inputs", []):
                self.readers.setdefault(v, []).append((layer["op"], layer["output"]))
        self.rows = plan_rows(bundle.layers, self.shapes, bundle.tensors, bundle.inputs, self.readers, self.n,
                              self.compact_ok)

    def compact_ok(self, name: str) -> bool:
        """A 1-channel map `name` may be compact (cs = 1): N > 1 and every reader can take it
        (a pool or an add passes the layout on to its output, so its readers must too)."""
        if self.n == 1:
            return False
        for op, out in self.readers.get(name, []):
            if op not in ("conv3d", "maxpool3d", "avgpool3d", "add", "flatten"):
                return False
            if op in ("maxpool3d", "avgpool3d", "add") and not self.compact_ok(out):
                return False
        return True

    def slides(self, src_st_w: int, sw: int, ow: int) -> bool:
        """Output positions of a row can go over the lanes: an input whose row positions are
        consecutive slots (compact, or a row layout), stride 1 along w and a row that fits the N lanes."""
        return self.n > 1 and src_st_w == 1 and sw == 1 and ow <= self.n

    # layouts
    def identity(self, name, shape) -> ValueLayout:
        size = int(np.prod(shape))
        return ValueLayout(name, tuple(shape), np.arange(size, dtype=np.int64).reshape(shape), _roundup(size, self.n))

    def channels_last(self, name, shape, cs) -> ValueLayout:
        c, d, h, w = shape
        cc, dd, hh, ww = np.meshgrid(np.arange(c), np.arange(d), np.arange(h), np.arange(w), indexing="ij")
        rel = ((dd * h + hh) * w + ww) * cs + cc
        return ValueLayout(name, tuple(shape), rel.astype(np.int64), _roundup(d * h * w * cs, self.n), cs=cs,
                           st=(h * w * cs, w * cs, cs, 1))

    def place(self, layout: ValueLayout):
        self.values[layout.name] = layout

    def need_fan_in(self, lname, k):
        if k > self.cfg.max_fan_in:
            raise InputError(f"layer {lname!r}: fan-in {k} exceeds the supported fan-in {self.cfg.max_fan_in} "
                             f"(max_fan_in, accumulator {self.cfg.acc_bits} bits)")

    def add_weights(self, stream: np.ndarray) -> int:
        base = self.wbase
        self.weight_cols.append(stream.astype(np.int16))
        self.wbase += stream.shape[1]
        return base

    def add_bias(self, slots: np.ndarray) -> int:
        base = self.bbase
        self.bias_parts.append(slots.astype(np.int64))
        self.bbase += slots.size
        return base

    def post_fields(self, layer) -> dict:
        if layer["activation"] not in HW_ACTIVATIONS:
            raise InputError(f"layer {layer['name']!r}: activation {layer['activation']!r} of op {layer['op']!r} is "
                             f"not supported by the MAC array (it has {', '.join(HW_ACTIVATIONS)})")
        shift = int(layer["shift"])
        return dict(shift=min(shift, self.cfg.acc_bits), leaky_shift=int(layer.get("leaky_shift", 0)),
                    activation=layer["activation"], bias_en=True)

    # ops
    def dense(self, layer):
        n = self.n
        src = self.values[layer["inputs"][0]]
        w = self.b.tensors[layer["weight"]].astype(np.int64)
        bias = self.b.tensors[layer["bias"]].astype(np.int64)
        m_out, k_in = w.shape
        self.need_fan_in(layer["name"], k_in)
        rel = src.rel.reshape(-1)
        kslots = int(rel.max()) + 1
        wslot = np.zeros((m_out, kslots), dtype=np.int64)
        wslot[:, rel] = w  # columns in slot order (flatten permutation, concat gaps -> 0)
        best = None
        for r in range(self.cfg.log2_lanes + 1):
            s = 1 << r
            g_out = n // s
            t_steps = -(-kslots // s)
            groups = -(-m_out // g_out)
            cyc = op_cycles(groups * t_steps, r)
            if best is None or cyc < best[0]:
                best = (cyc, r, s, g_out, t_steps, groups)
        _, r, s, g_out, t_steps, groups = best
        # lane l = i*s + j: output g*g_out + i, slot t*s + j
        lane = np.arange(n)
        i_of, j_of = lane // s, lane % s
        g = np.arange(groups)[:, None, None]
        t = np.arange(t_steps)[None, :, None]
        m_idx = g * g_out + i_of[None, None, :]
        k_idx = t * s + j_of[None, None, :]
        ok = (m_idx < m_out) & (k_idx < kslots)
        vals = np.where(ok, wslot[np.minimum(m_idx, m_out - 1), np.minimum(k_idx, kslots - 1)], 0)
        stream = vals.reshape(groups * t_steps, n).T  # (N, steps)
        wb = self.add_weights(stream)
        out = self.identity(layer["output"], (m_out,))
        self.place(out)
        bslots = np.zeros(_roundup(groups * g_out, n), dtype=np.int64)
        bslots[:m_out] = bias
        bb = self.add_bias(bslots)
        counts = [groups, 1, 1, 1, 1, 1, 1, t_steps]
        strides = {"e": [0] * 7 + [s], "wa": [t_steps] + [0] * 6 + [1], "o": [g_out] + [0] * 7,
                   "b": [g_out] + [0] * 7}
        init = {"e": ("value", src), "wa": wb, "o": ("value", out), "b": bb}
        self.ops.append(("dense", layer["name"], counts, strides, init,
                         dict(max_mode=False, split_log2=r, reduce_log2=r, dims=[1, 1, 1], pad_check=False,
                              macs=m_out * k_in, **self.post_fields(layer))))

    def conv3d(self, layer):
        n = self.n
        src = self.values[layer["inputs"][0]]
        if src.cs is None:
            raise InputError(f"layer {layer['name']!r}: conv3d input {src.name!r} is not a 4-D feature map")
        w = self.b.tensors[layer["weight"]].astype(np.int64)
        bias = self.b.tensors[layer["bias"]].astype(np.int64)
        m_out, c_in, kd, kh, kw = w.shape
        self.need_fan_in(layer["name"], c_in * kd * kh * kw)
        _, d_in, h_in, w_in = src.shape
        sd, sh, sw = layer["stride"]
        (pd, ph, pw), end = pads(layer["padding"])  # the end padding only shapes the output
        od, oh, ow = self.shapes[layer["output"]][1:]
        if m_out == 1 and self.compact_ok(layer["output"]):
            return self.conv3d_one(layer, src, w, bias)
        if layer["output"] in self.rows:
            return conv3d_rows(self, layer, src, w, bias)
        st_d, st_h, st_w, st_c = src.st
        groups = -(-m_out // n)
        t_steps = kd * kh * kw * c_in
        # weight stream: lane l, group g, step (i, j, l', c) -> W[g*N + l, c, i, j, l']
        wt = np.transpose(w, (0, 2, 3, 4, 1)).reshape(m_out, t_steps)  # (m, (i, j, l', c))
        wpad = np.zeros((groups * n, t_steps), dtype=np.int64)
        wpad[:m_out] = wt
        stream = wpad.reshape(groups, n, t_steps).transpose(1, 0, 2).reshape(n, groups * t_steps)
        wb = self.add_weights(stream)
        cs_out = _roundup(m_out, n)
        out = self.channels_last(layer["output"], (m_out, od, oh, ow), cs_out)
        self.place(out)
        bslots = np.zeros(groups * n, dtype=np.int64)
        bslots[:m_out] = bias
        bb = self.add_bias(bslots)
        counts = [groups, od, oh, ow, kd, kh, kw, c_in]
        strides = {
            "e": [0, sd * st_d, sh * st_h, sw * st_w, st_d, st_h, st_w, st_c],
            "wa": [t_steps, 0, 0, 0, kh * kw * c_in, kw * c_in, c_in, 1],
            "o": [n, oh * ow * cs_out, ow * cs_out, cs_out, 0, 0, 0, 0],
            "b": [n, 0, 0, 0, 0, 0, 0, 0],
            "d": [0, sd, 0, 0, 1, 0, 0, 0], "h": [0, 0, sh, 0, 0, 1, 0, 0], "w": [0, 0, 0, sw, 0, 0, 1, 0],
        }
        init = {"e": ("value", src, -(pd * st_d + ph * st_h + pw * st_w)), "wa": wb, "o": ("value", out), "b": bb,
                "d": -pd, "h": -ph, "w": -pw}
        self.ops.append(("conv3d", layer["name"], counts, strides, init,
                         dict(max_mode=False, split_log2=0, reduce_log2=0, dims=[d_in, h_in, w_in],
                              pad_check=bool(pd or ph or pw or any(end)), macs=m_out * od * oh * ow * t_steps,
                              **self.post_fields(layer))))

    def conv_geometry(self, layer, src, w) -> tuple:
        """c_in, kernel, input dims, stride, begin padding, end padding, output dims."""
        _, c_in, kd, kh, kw = w.shape
        begin, end = pads(layer["padding"])
        return (c_in, (kd, kh, kw), tuple(src.shape[1:]), tuple(layer["stride"]), tuple(begin), end,
                tuple(self.shapes[layer["output"]][1:]))

    def conv3d_one(self, layer, src, w, bias):
        """conv3d with one output channel into a compact map: output positions over the lanes
        (slide) when the input is compact, stride 1 along w and a row fits the lanes; input
        channels over the lanes when the input's channel stride is a multiple of N; else one
        lane computes every position (the others hold zero weights) and writes it alone."""
        n, cs = self.n, src.cs
        c_in, (kd, kh, kw), (d_in, h_in, w_in), (sd, sh, sw), (pd, ph, pw), end, (od, oh, ow) = \
            self.conv_geometry(layer, src, w)
        st_d, st_h, st_w, st_c = src.st
        slide = self.slides(st_w, sw, ow)
        if not slide and st_c == 1 and cs % n == 0:
            return self.conv3d_one_split(layer, src, w, bias)
        t_steps = kd * kh * kw * c_in
        wt = np.transpose(w, (0, 2, 3, 4, 1)).reshape(1, t_steps)
        stream = np.repeat(wt, n, axis=0) if slide else np.vstack([wt, np.zeros((n - 1, t_steps), dtype=np.int64)])
        wb = self.add_weights(stream)
        out = self.channels_last(layer["output"], (1, od, oh, ow), 1)
        self.place(out)
        bb = self.add_bias(np.full(n, bias[0], dtype=np.int64))  # every post-processor adds the one bias
        counts = [1, od, oh, 1 if slide else ow, kd, kh, kw, c_in]
        strides = {
            "e": [0, sd * st_d, sh * st_h, sw * st_w, st_d, st_h, st_w, st_c],
            "wa": [0, 0, 0, 0, kh * kw * c_in, kw * c_in, c_in, 1],
            "o": [0, oh * ow, ow, 1, 0, 0, 0, 0],
            "d": [0, sd, 0, 0, 1, 0, 0, 0], "h": [0, 0, sh, 0, 0, 1, 0, 0], "w": [0, 0, 0, sw, 0, 0, 1, 0],
        }
        init = {"e": ("value", src, -(pd * st_d + ph * st_h + pw * st_w)), "wa": wb, "o": ("value", out), "b": bb,
                "d": -pd, "h": -ph, "w": -pw}
        self.ops.append(("conv3d", layer["name"], counts, strides, init,
                         dict(max_mode=False, split_log2=self.cfg.log2_lanes if slide else 0, reduce_log2=0,
                              dims=[d_in, h_in, w_in], pad_check=bool(pd or ph or pw or any(end)),
                              macs=od * oh * ow * t_steps, slide=slide, rot_write=True, wcount=ow if slide else 1,
                              **self.post_fields(layer))))

    def conv3d_one_split(self, layer, src, w, bias):
        """conv3d with one output channel over a map whose channel stride is a multiple of N:
        lane l takes input channels l, l + N, ... of each kernel offset (the split read of one
        bank row), the reduction tree adds the N partial sums, one output position per group
        (written to its own bank; every bias bank holds the one bias)."""
        n, cs = self.n, src.cs
        c_in, (kd, kh, kw), (d_in, h_in, w_in), (sd, sh, sw), (pd, ph, pw), end, (od, oh, ow) = \
            self.conv_geometry(layer, src, w)
        chunks = cs // n
        wfull = np.zeros((cs, kd, kh, kw), dtype=np.int64)
        wfull[:c_in] = w[0]
        stream = wfull.reshape(chunks, n, kd, kh, kw).transpose(1, 2, 3, 4, 0).reshape(n, -1)
        wb = self.add_weights(stream)
        out = self.channels_last(layer["output"], (1, od, oh, ow), 1)
        self.place(out)
        bb = self.add_bias(np.full(n, bias[0], dtype=np.int64))
        hw = h_in * w_in
        counts = [1, od, oh, ow, kd, kh, kw, chunks]
        strides = {
            "e": [0, sd * hw * cs, sh * w_in * cs, sw * cs, hw * cs, w_in * cs, cs, n],
            "wa": [0, 0, 0, 0, kh * kw * chunks, kw * chunks, chunks, 1],
            "o": [0, oh * ow, ow, 1, 0, 0, 0, 0],
            "d": [0, sd, 0, 0, 1, 0, 0, 0], "h": [0, 0, sh, 0, 0, 1, 0, 0], "w": [0, 0, 0, sw, 0, 0, 1, 0],
        }
        init = {"e": ("value", src, (-pd * hw - ph * w_in - pw) * cs), "wa": wb, "o": ("value", out), "b": bb,
                "d": -pd, "h": -ph, "w": -pw}
        lg = self.cfg.log2_lanes
        self.ops.append(("conv3d", layer["name"], counts, strides, init,
                         dict(max_mode=False, split_log2=lg, reduce_log2=lg, dims=[d_in, h_in, w_in],
                              pad_check=bool(pd or ph or pw or any(end)), macs=od * oh * ow * kd * kh * kw * c_in,
                              **self.post_fields(layer))))

    def pool_compact(self, layer, src):
        """A pool over a compact 1-channel map: output positions over the lanes (slide) when
        the stride along w is 1 and a row fits the lanes, else one lane (the others idle)."""
        _, d_in, h_in, w_in = src.shape
        kd, kh, kw = layer["kernel"]
        sd, sh, sw = layer["stride"]
        od, oh, ow = self.shapes[layer["output"]][1:]
        out = self.channels_last(layer["output"], (1, od, oh, ow), 1)
        self.place(out)
        slide = self.slides(1, sw, ow)
        hw = h_in * w_in
        counts = [1, od, oh, 1 if slide else ow, kd, kh, kw, 1]
        strides = {"e": [0, sd * hw, sh * w_in, sw, hw, w_in, 1, 0], "o": [0, oh * ow, ow, 1, 0, 0, 0, 0]}
        init = {"e": ("value", src), "o": ("value", out)}
        kw_ = dict(split_log2=self.cfg.log2_lanes if slide else 0, reduce_log2=0, dims=[1, 1, 1], pad_check=False,
                   leaky_shift=0, activation="none", bias_en=False, slide=slide, rot_write=True,
                   wcount=ow if slide else 1)
        if layer["op"] == "avgpool3d":
            strides["wa"] = [0] * LEVELS
            init["wa"] = self.add_weights(np.full((self.n, 1), int(layer["multiplier"]), dtype=np.int64))
            self.ops.append(("avgpool3d", layer["name"], counts, strides, init,
                             dict(max_mode=False, macs=od * oh * ow * kd * kh * kw,
                                  shift=min(int(layer["shift"]), self.cfg.acc_bits), **kw_)))
        else:
            self.ops.append(("maxpool3d", layer["name"], counts, strides, init,
                             dict(max_mode=True, macs=0, shift=0, **kw_)))

    def maxpool3d(self, layer):
        n = self.n
        src = self.values[layer["inputs"][0]]
        if src.cs is None:
            raise InputError(f"layer {layer['name']!r}: maxpool3d input {src.name!r} is not a 4-D feature map")
        if src.rows:
            raise InputError(f"layer {layer['name']!r}: {layer['op']} input {src.name!r} is in the row layout "
                             f"(internal layout error)")
        c, d_in, h_in, w_in = src.shape
        for o, k, st, dim in zip(self.shapes[layer["output"]][1:], layer["kernel"], layer["stride"],
                                 (d_in, h_in, w_in)):
            if (o - 1) * st + k > dim:
                raise InputError(f"layer {layer['name']!r}: op {layer['op']!r} with windows past the edge (ceil_mode) "
                                 f"is not supported by the MAC array")
        if src.cs == 1 and n > 1:
            return self.pool_compact(layer, src)
        if src.cs % n:
            raise InputError(f"layer {layer['name']!r}: maxpool3d input {src.name!r} has {src.cs} channel slots, "
                             f"not a multiple of the {n} lanes (a graph input must be pooled by a conv first)")
        kd, kh, kw = layer["kernel"]
        sd, sh, sw = layer["stride"]
        od, oh, ow = self.shapes[layer["output"]][1:]
        cs = src.cs
        out = self.channels_last(layer["output"], (c, od, oh, ow), cs)
        self.place(out)
        hw = h_in * w_in
        counts = [cs // n, od, oh, ow, kd, kh, kw, 1]
        strides = {"e": [n, sd * hw * cs, sh * w_in * cs, sw * cs, hw * cs, w_in * cs, cs, 0],
                   "o": [n, oh * ow * cs, ow * cs, cs, 0, 0, 0, 0]}
        init = {"e": ("value", src), "o": ("value", out)}
        if layer["op"] == "avgpool3d":
            # a sum over the window times the multiplier: every lane's weight is the
            # multiplier at every step (one weight word per lane), then the layer's shift
            mult = int(layer["multiplier"])
            wb = self.add_weights(np.full((n, 1), mult, dtype=np.int64))
            strides["wa"] = [0] * LEVELS
            init["wa"] = wb
            self.ops.append(("avgpool3d", layer["name"], counts, strides, init,
                             dict(max_mode=False, split_log2=self.cfg.log2_lanes, reduce_log2=0, dims=[1, 1, 1],
                                  pad_check=False, macs=c * od * oh * ow * kd * kh * kw,
                                  shift=min(int(layer["shift"]), self.cfg.acc_bits), leaky_shift=0,
                                  activation="none", bias_en=False)))
            return
        self.ops.append(("maxpool3d", layer["name"], counts, strides, init,
                         dict(max_mode=True, split_log2=self.cfg.log2_lanes, reduce_log2=0, dims=[1, 1, 1],
                              pad_check=False, macs=0, shift=0, leaky_shift=0, activation="none", bias_en=False)))

    avgpool3d = maxpool3d

    def concat_maps(self, layer):
        """Channel concat of 4-D maps into a channels-last map (channels contiguous, stride
        roundup(C, N)): one pass per group of output channels, one step per part in it, each
        part weighted 2^(S - shift_i) and the sum shifted by S = max shift (each part gets its
        own rounding shift exactly)."""
        n = self.n
        shifts = [int(v) for v in layer["shifts"]]
        big = max(shifts)
        if big - min(shifts) > 14:
            raise InputError(f"layer {layer['name']!r}: op 'concat' shifts {shifts} differ by more than 14")
        c_all, d, h, w = self.shapes[layer["output"]]
        out = self.channels_last(layer["output"], (c_all, d, h, w), _roundup(c_all, n))
        self.place(out)
        parts = [(self.values[v], sh) for v, sh in zip(layer["inputs"], shifts)]
        for g, items in sorted(concat_items(layer, parts, n).items()):
            wb = self.add_weights(np.array([[1 << (big - sh) for _, _, sh in items]] * n, dtype=np.int64))
            (src, e0, _), cs = items[0], items[0][0].cs
            inner = ("value_diff", items[1][0], src, items[1][1] - e0) if len(items) == 2 else 0
            strides = {"e": [0, h * w * cs, w * cs, cs, 0, 0, 0, inner], "wa": [0] * 7 + [1],
                       "o": [0, h * w * out.cs, w * out.cs, out.cs, 0, 0, 0, 0]}
            init = {"e": ("value", src, e0), "wa": wb, "o": ("value", out, g * n)}
            self.ops.append(("concat", f"{layer['name']}[{g}]", [1, d, h, w, 1, 1, 1, len(items)], strides, init,
                             dict(max_mode=False, split_log2=self.cfg.log2_lanes, reduce_log2=0, dims=[1, 1, 1],
                                  pad_check=False, macs=0, shift=min(big, self.cfg.acc_bits), leaky_shift=0,
                                  activation="none", bias_en=False)))

    def add(self, layer):
        """Residual add: acc = (a << align0) + (b << align1), then the layer's post-processing.
        Each lane takes one element (N elements per group, the split read of N consecutive
        slots), two steps: a with weight 2^align0, b with weight 2^align1."""
        n = self.n
        a, b = (self.values[v] for v in layer["inputs"])
        if a.alias_of or b.alias_of or a.cs != b.cs or a.nslots != b.nslots or not np.array_equal(a.rel, b.rel):
            raise InputError(f"layer {layer['name']!r}: op 'add' needs both inputs in the same memory layout "
                             f"(computed values of one shape); {a.name!r} and {b.name!r} differ")
        aligns = [int(v) for v in layer["align"]]
        if max(aligns) > 14:
            raise InputError(f"layer {layer['name']!r}: op 'add' alignment shift {max(aligns)} exceeds the 14 an "
                             f"int16 weight 2^k holds")
        wb = self.add_weights(np.array([[1 << aligns[0], 1 << aligns[1]]] * n, dtype=np.int64))
        out = ValueLayout(layer["output"], self.shapes[layer["output"]], a.rel.copy(), a.nslots, cs=a.cs, st=a.st,
                          rows=a.rows)
        self.place(out)
        groups = a.nslots // n
        counts = [groups, 1, 1, 1, 1, 1, 1, 2]
        strides = {"e": [n] + [0] * 6 + [("value_diff", b, a)], "wa": [0] * 7 + [1], "o": [n] + [0] * 7}
        init = {"e": ("value", a), "wa": wb, "o": ("value", out)}
        self.ops.append(("add", layer["name"], counts, strides, init,
                         dict(max_mode=False, split_log2=self.cfg.log2_lanes, reduce_log2=0, dims=[1, 1, 1],
                              pad_check=False, macs=2 * int(np.prod(self.shapes[layer["output"]])),
                              **{**self.post_fields(layer), "bias_en": False})))

    def flatten(self, layer):
        src = self.values[layer["inputs"][0]]
        root = src.alias_of or src.name
        self.place(ValueLayout(layer["output"], self.shapes[layer["output"]], src.rel.reshape(-1).copy(),
                               src.nslots, alias_of=root))

    def concat(self, layer):
        if all(self.values[v].cs is not None for v in layer["inputs"]):
            if any(self.values[v].rows for v in layer["inputs"]):
                raise InputError(f"layer {layer['name']!r}: concat of a map in the row layout (internal layout error)")
            return self.concat_maps(layer)
        n = self.n
        parts, off = [], 0
        for s in layer["inputs"]:
            parts.append((self.values[s], off))
            off += self.values[s].nslots
        rel = np.concatenate([p.rel.reshape(-1) + o for p, o in parts])
        out = ValueLayout(layer["output"], self.shapes[layer["output"]], rel, off)
        self.place(out)
        for i, ((src, o), sh) in enumerate(zip(parts, layer["shifts"])):
            groups = src.nslots // n
            counts = [groups, 1, 1, 1, 1, 1, 1, 1]
            strides = {"e": [n] + [0] * 7, "o": [n] + [0] * 7}
            init = {"e": ("value", src), "o": ("value", out, o)}
            self.ops.append(("copy", f"{layer['name']}[{i}]", counts, strides, init,
                             dict(max_mode=True, split_log2=self.cfg.log2_lanes, reduce_log2=0, dims=[1, 1, 1],
                                  pad_check=False, macs=0, shift=min(int(sh), self.cfg.acc_bits), leaky_shift=0,
                                  activation="none", bias_en=False)))


def _build(bundle: Bundle, config: ArrayConfig, remainders: bool) -> _Builder:
    bld = _Builder(bundle, config, remainders)
    for it in bundle.inputs:
        shape = tuple(bld.shapes[it["name"]])
        if len(shape) == 4:
            lay = bld.channels_last(it["name"], shape, shape[0])
        elif len(shape) == 1:
            lay = bld.identity(it["name"], shape)
        else:
            raise InputError(f"input {it['name']!r} has shape {shape}; "
                             "the array takes 1-D vectors or (C, D, H, W) maps")
        bld.place(lay)
    for layer in bundle.layers:
        op = layer["op"]
        if op not in SUPPORTED_OPS:
            raise InputError(f"layer {layer['name']!r}: op {op!r} is not supported by the MAC array")
        getattr(bld, op)(layer)
    return bld


def compile_bundle(bundle: Bundle, config: ArrayConfig | None = None) -> Program:
    """Map `bundle` onto `config`; InputError (one line, naming the limit) if it does not fit."""
    config = config or ArrayConfig()
    if not isinstance(bundle, Bundle):
        raise ValueError("compile_bundle needs an export.bundle.Bundle")
    n = config.lanes
    check_work(bundle, validate(bundle), n)  # before any layout array is built
    bld = _build(bundle, config, True)
    if len(bld.ops) > (config.max_passes or MAX_PASSES_LIMIT):  # too few descriptor slots: fewer passes
        bld = _build(bundle, config, False)
    act_used, live = allocate(bld.values, bld.ops, [it["name"] for it in bundle.inputs],
                        [it["name"] for it in bundle.outputs])
    act_depth = config.act_depth or max(_pow2_ceil(act_used), n)
    if act_depth % n:
        raise InputError(f"act_depth {act_depth} is not a multiple of the {n} lanes")
    if act_used > act_depth:
        raise InputError(f"activations need {act_used} slots, more than the activation memory depth {act_depth} "
                         f"(act_depth)")
    w_used = bld.wbase
    weight_depth = config.weight_depth or _pow2_ceil(max(w_used, 1))
    if w_used > weight_depth:
        raise InputError(f"weights need {w_used} words per lane at {n} lanes, more than the weight memory depth "
                         f"{weight_depth} (weight_depth)")
    b_used = bld.bbase
    bias_depth = config.bias_depth or max(_pow2_ceil(max(b_used, 1)), n)
    if bias_depth % n:
        raise InputError(f"bias_depth {bias_depth} is not a multiple of the {n} lanes")
    if b_used > bias_depth:
        raise InputError(f"biases need {b_used} slots, more than the bias memory depth {bias_depth} (bias_depth)")
    weights = np.zeros((n, weight_depth), dtype=np.int16)
    if bld.weight_cols:
        cat = np.concatenate(bld.weight_cols, axis=1)
        weights[:, :cat.shape[1]] = cat
    bias = np.zeros(bias_depth, dtype=np.int64)
    if bld.bias_parts:
        cat = np.concatenate(bld.bias_parts)
        bias[:cat.size] = cat
    ops = []
    for kind, name, counts, strides, init, kw in bld.ops:
        strides = {ch: [v[1].base - v[2].base + (v[3] if len(v) > 3 else 0) if isinstance(v, tuple) else v
                        for v in vs] for ch, vs in strides.items()}
        resolved = {}
        for ch, v in init.items():
            if isinstance(v, tuple):
                resolved[ch] = v[1].base + (v[2] if len(v) > 2 else 0)
            else:
                resolved[ch] = v
        op = _make_op(name, kind, counts, strides, resolved, **kw)
        op.cycles = op_cycles(op.steps, op.reduce_log2)
        ops.append(op)
    max_passes = config.max_passes or _pow2_ceil(len(ops))
    if len(ops) > max_passes:
        raise InputError(f"the program has {len(ops)} passes, more than the descriptor memory's {max_passes} "
                         f"(max_passes)")
    macs = int(bundle.macs())
    predicted = sum(op.cycles for op in ops) + FINISH_CYCLES
    if predicted > CYCLES_LIMIT:
        raise InputError(f"the program needs {predicted} cycles per inference, more than the {CYCLES_LIMIT} the "
                         f"32-bit CYCLES register counts")
    return Program(config=config, acc_bits=config.acc_bits, weight_depth=weight_depth, act_depth=act_depth,
                   bias_depth=bias_depth, layers=ops, weights=weights, bias=bias, values=bld.values,
                   inputs=[it["name"] for it in bundle.inputs], outputs=[it["name"] for it in bundle.outputs],
                   shapes={k: tuple(v) for k, v in bld.shapes.items()}, macs=macs, predicted_cycles=predicted,
                   ideal_cycles=macs / n, bundle_name=bundle.name, max_passes=max_passes,
                   meta={"live": live, "act_used": act_used})


def compile_file(path, config: ArrayConfig | None = None) -> Program:
    return compile_bundle(read_bundle(path), config)


# --- a numpy model of the compiled program -----------------------------------------------
def _int16_codes(program: Program, inputs) -> dict:
    if not isinstance(inputs, dict):
        seq = list(inputs) if isinstance(inputs, (list, tuple)) else [inputs]
        if len(seq) != len(program.inputs):
            raise InputError(f"the program takes {len(program.inputs)} inputs {program.inputs}, got {len(seq)}")
        inputs = dict(zip(program.inputs, seq))
    out = {}
    for name in program.inputs:
        if name not in inputs:
            raise InputError(f"missing input {name!r}")
        x = np.asarray(inputs[name])
        shape = program.shapes[name]
        if x.shape == shape:
            x = x[None]
        if x.shape[1:] != shape:
            raise InputError(f"input {name!r} must have shape (B, {', '.join(map(str, shape))}), got {x.shape}")
        if not np.issubdtype(x.dtype, np.integer) or (x.size and (x.min() < -32768 or x.max() > 32767)):
            raise InputError(f"input {name!r} must hold int16 codes")
        out[name] = x.astype(np.int64)
    return out
