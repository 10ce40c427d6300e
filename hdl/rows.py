"""Row-parallel convolution: lanes take (output channel, output position of a row) pairs.

Owns: the choice of which conv outputs are laid out by rows (`plan_rows`), that layout
(`rows_layout`) and the pass that computes such a conv (`conv3d_rows`).

Row layout of a (C, D, H, W) map with G = N // W channels per step: the W positions of one
row of one channel are consecutive slots, slot = ((d*H + h)*Cp + c)*W + w, Cp = roundup(C, G).
A conv with stride 1 along w and output rows of OW <= N positions into such a map runs
`slide` passes with `seg` = OW: lane l = i*OW + j (l < G*OW) computes output channel g*G + i
at position j of the row: it reads slot e + j (the input's row, any layout whose w stride is
1: a row map, a compact 1-channel map, a 1-channel graph input), checks its own padding
coordinate w + j, and writes slot o + l (`rot_write`, wcount = G*OW): the G*OW results of a
step are consecutive slots of the output. One step per (row, channel group, kernel offset,
input channel): OD*OH*ceil(C/G)*taps*Cin steps instead of the output-channel-parallel
ceil(C/N)*OD*OH*OW*taps*Cin; the compiler takes the rows schedule where it needs fewer.
Must not: import amaranth or torch.
"""

from __future__ import annotations

import numpy as np

from export.ndops import pads
from hdl.program import ValueLayout
from uav.errors import InputError

POOLS = ("maxpool3d", "avgpool3d")


def _roundup(n: int, a: int) -> int:
    return -(-n // a) * a


def rows_steps(n: int, shape_out: tuple, taps: int, c_in: int) -> int:
    m, od, oh, ow = shape_out
    return od * oh * -(-m // (n // ow)) * taps * c_in


def channel_steps(n: int, shape_out: tuple, taps: int, c_in: int) -> int:
    m, od, oh, ow = shape_out
    return -(-m // n) * od * oh * ow * taps * c_in


def plan_rows(layers: list, shapes: dict, tensors: dict, inputs: list, readers: dict, n: int, compact_ok) -> set:
    """The conv outputs to lay out by rows: a conv3d with several output channels, stride 1
    along w and rows of at most N positions, whose input has w stride 1, whose readers all
    read any layout (conv3d, flatten, an add whose output qualifies too) and for which the
    rows schedule needs fewer steps. Both inputs of an add share one layout: where one does
    not qualify, neither does the other (repeated until nothing changes)."""
    if n == 1:
        return set()
    producer = {layer["output"]: layer for layer in layers}
    graph_inputs = {it["name"] for it in inputs}

    def cs1(v) -> bool:  # a channel-stride-1 map: compact 1-channel or a 1-channel graph input
        if v in graph_inputs:
            return len(shapes[v]) == 4 and shapes[v][0] == 1
        layer = producer.get(v)
        if layer is None:
            return False
        if layer["op"] == "conv3d":
            return shapes[v][0] == 1 and compact_ok(v)
        if layer["op"] in POOLS + ("add",):
            return cs1(layer["inputs"][0])
        return False

    def readers_ok(v) -> bool:
        for op, out in readers.get(v, []):
            if op == "add":
                if not readers_ok(out):
                    return False
            elif op not in ("conv3d", "flatten"):
                return False
        return True

    def eligible(layer, rows) -> bool:
        out = layer["output"]
        m, od, oh, ow = shapes[out]
        if m == 1 or layer["stride"][2] != 1 or ow > n or not readers_ok(out):
            return False
        src = layer["inputs"][0]
        if not (src in rows or cs1(src)):
            return False
        _, c_in, kd, kh, kw = tensors[layer["weight"]].shape
        return rows_steps(n, shapes[out], kd * kh * kw, c_in) < channel_steps(n, shapes[out], kd * kh * kw, c_in)

    banned: set = set()

    def ban(v):
        layer = producer.get(v)
        if layer is not None and layer["op"] == "add":
            for s in layer["inputs"]:
                ban(s)
        else:
            banned.add(v)

    while True:
        rows: set = set()
        before = len(banned)
        for layer in layers:
            if layer["op"] == "conv3d" and layer["output"] not in banned and eligible(layer, rows):
                rows.add(layer["output"])
            elif layer["op"] == "add":
                a, b = layer["inputs"][:2]
                if a in rows and b in rows:
                    rows.add(layer["output"])
                elif a in rows or b in rows:
                    ban(a if a in rows else b)
        if len(banned) == before:
            return rows


def rows_layout(bld, name: str, shape: tuple):
    """A row-layout ValueLayout of a (C, D, H, W) map (G = N // W channels per step)."""
    c, d, h, w = shape
    cp = _roundup(c, bld.n // w)
    cc, dd, hh, ww = np.meshgrid(np.arange(c), np.arange(d), np.arange(h), np.arange(w), indexing="ij")
    rel = ((dd * h + hh) * cp + cc) * w + ww
    return ValueLayout(name, tuple(shape), rel.astype(np.int64), _roundup(d * h * cp * w, bld.n), cs=-1,
                       st=(h * cp * w, cp * w, 1, w), rows=True)


def conv3d_rows(bld, layer, src, w, bias):
    """The rows schedule of one conv3d (see the module docstring)."""
    n = bld.n
    m_out, c_in, kd, kh, kw = w.shape
    _, d_in, h_in, w_in = src.shape
    st_d, st_h, st_w, st_c = src.st
    if st_w != 1:
        raise InputError(f"layer {layer['name']!r}: conv3d input {src.name!r} does not keep a row's positions "
                         f"consecutive (internal layout error)")
    sd, sh, _ = layer["stride"]
    (pd, ph, pw), end = pads(layer["padding"])
    od, oh, ow = bld.shapes[layer["output"]][1:]
    g_ch = n // ow
    groups = -(-m_out // g_ch)
    taps = kd * kh * kw * c_in
    wt = np.transpose(w, (0, 2, 3, 4, 1)).reshape(m_out, taps)  # (m, (i, j, l', c))
    wpad = np.zeros((groups * g_ch, taps), dtype=np.int64)
    wpad[:m_out] = wt
    per_ch = wpad.reshape(groups, g_ch, taps)
    stream = np.zeros((n, groups * taps), dtype=np.int64)
    for lane in range(g_ch * ow):
        stream[lane] = per_ch[:, lane // ow, :].reshape(-1)
    wb = bld.add_weights(stream)
    out = rows_layout(bld, layer["output"], (m_out, od, oh, ow))
    bld.place(out)
    cp = _roundup(m_out, g_ch)
    bslots = np.zeros((groups, n), dtype=np.int64)
    lanes = np.arange(g_ch * ow)
    for g in range(groups):
        ch = g * g_ch + lanes // ow
        bslots[g, :lanes.size] = np.where(ch < m_out, bias[np.minimum(ch, m_out - 1)], 0)
    bb = bld.add_bias(bslots.reshape(-1))
    counts = [groups, od, oh, 1, kd, kh, kw, c_in]
    strides = {
        "e": [0, sd * st_d, sh * st_h, 0, st_d, st_h, st_w, st_c],
        "wa": [taps, 0, 0, 0, kh * kw * c_in, kw * c_in, c_in, 1],
        "o": [g_ch * ow, oh * cp * ow, cp * ow, 0, 0, 0, 0, 0],
        "b": [n, 0, 0, 0, 0, 0, 0, 0],
        "d": [0, sd, 0, 0, 1, 0, 0, 0], "h": [0, 0, sh, 0, 0, 1, 0, 0], "w": [0, 0, 0, 0, 0, 0, 1, 0],
    }
    init = {"e": ("value", src, -(pd * st_d + ph * st_h + pw * st_w)), "wa": wb, "o": ("value", out), "b": bb,
            "d": -pd, "h": -ph, "w": -pw}
    bld.ops.append(("conv3d", layer["name"], counts, strides, init,
                    dict(max_mode=False, split_log2=bld.cfg.log2_lanes, reduce_log2=0, dims=[d_in, h_in, w_in],
                         pad_check=bool(pd or ph or pw or any(end)), macs=m_out * od * oh * ow * taps,
                         slide=True, rot_write=True, wcount=g_ch * ow, seg=ow, **bld.post_fields(layer))))
