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
from hdl.program import ValueLayout, op_cycles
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


def remainder_plan(n: int, m_out: int, ow: int, kernel: tuple, c_in: int, st_c: int, padded: bool):
    """The schedule of a conv's last, partial channel group (rem = M mod G channels), or None:
    rem*OW outputs times s = 2^k lanes each (the largest s with rem*OW*s <= N, s >= 2), the
    tree adding each output's s lanes. Lane l = (i*OW + j)*s + q takes channel i, position j
    and part q: the kernel's w offsets q, q + s, ... ('kw': it reads slot e + j + q, its w
    coordinate is w + j + q) or, in a conv without padding, the input channels q, q + s, ...
    ('ci': it reads slot e + j + q*st_c). Returns (mode, k, steps per output row) for the
    mode with fewer steps."""
    g_ch = n // ow
    rem = m_out % g_ch
    if rem == 0 or 2 * rem * ow > n:
        return None
    k = 1
    while rem * ow << (k + 1) <= n:
        k += 1
    s = 1 << k
    kd, kh, kw = kernel
    best = None
    if kw > 1:
        best = ("kw", k, kd * kh * -(-kw // s) * c_in)
    if not padded and c_in > 1 and (s - 1) * st_c + ow <= n:
        steps = kd * kh * kw * -(-c_in // s)
        if best is None or steps < best[2]:
            best = ("ci", k, steps)
    return best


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
    padded = bool(pd or ph or pw or any(end))
    plan = remainder_plan(n, m_out, ow, (kd, kh, kw), c_in, st_c, padded) if bld.remainders else None
    if plan is not None:  # the remainder pass only where it saves cycles, its own setup and drain included
        full = m_out // g_ch
        with_rem = (op_cycles(full * od * oh * taps, 0) if full else 0) + op_cycles(od * oh * plan[2], plan[1])
        if with_rem < op_cycles(groups * od * oh * taps, 0):
            groups = full
        else:
            plan = None
    out = rows_layout(bld, layer["output"], (m_out, od, oh, ow))
    bld.place(out)
    cp = _roundup(m_out, g_ch)
    geom = dict(src=src, out=out, cp=cp, pads=(pd, ph, pw), strides=(sd, sh), dims=[d_in, h_in, w_in],
                padded=padded, post=bld.post_fields(layer))
    if groups:
        wt = np.transpose(w, (0, 2, 3, 4, 1)).reshape(m_out, taps)  # (m, (i, j, l', c))
        wpad = np.zeros((-(-m_out // g_ch) * g_ch, taps), dtype=np.int64)
        wpad[:m_out] = wt
        per_ch = wpad[:groups * g_ch].reshape(groups, g_ch, taps)
        stream = np.zeros((n, groups * taps), dtype=np.int64)
        for lane in range(g_ch * ow):
            stream[lane] = per_ch[:, lane // ow, :].reshape(-1)
        bslots = np.zeros((groups, n), dtype=np.int64)
        lanes = np.arange(g_ch * ow)
        for g in range(groups):
            ch = g * g_ch + lanes // ow
            bslots[g, :lanes.size] = np.where(ch < m_out, bias[np.minimum(ch, m_out - 1)], 0)
        _rows_pass(bld, layer["name"], geom, [groups, od, oh, 1, kd, kh, kw, c_in], (1, 1), stream,
                   bslots.reshape(-1), 0, dict(macs=groups * g_ch * od * oh * ow * taps if plan else
                                               m_out * od * oh * ow * taps, wcount=g_ch * ow))
    if plan is not None:
        _remainder_pass(bld, layer, geom, w[groups * g_ch:], bias[groups * g_ch:], groups * g_ch, plan)


def _rows_pass(bld, name, geom, counts, steps_wc, stream, bslots, ch0, extra, k=0, lane_off=None):
    """One slide pass of the rows schedule: loop nest (groups, od, oh, 1, kd, kh, kw', c'),
    the kernel's w offsets advancing by steps_wc[0] positions and the input channels by
    steps_wc[1]; its first output channel ch0; tree levels k."""
    n = bld.n
    src, out, cp = geom["src"], geom["out"], geom["cp"]
    st_d, st_h, st_w, st_c = src.st
    pd, ph, pw = geom["pads"]
    sd, sh = geom["strides"]
    groups, od, oh, _, kd, kh, kw, c_in = counts
    ow = bld.shapes[out.name][3]
    g_ch = n // ow
    wb = bld.add_weights(stream)
    bb = bld.add_bias(bslots)
    strides = {
        "e": [0, sd * st_d, sh * st_h, 0, st_d, st_h, st_w * steps_wc[0], st_c * steps_wc[1]],
        "wa": [kd * kh * kw * c_in, 0, 0, 0, kh * kw * c_in, kw * c_in, c_in, 1],
        "o": [g_ch * ow, oh * cp * ow, cp * ow, 0, 0, 0, 0, 0],
        "b": [n, 0, 0, 0, 0, 0, 0, 0],
        "d": [0, sd, 0, 0, 1, 0, 0, 0], "h": [0, 0, sh, 0, 0, 1, 0, 0], "w": [0, 0, 0, 0, 0, 0, steps_wc[0], 0],
    }
    init = {"e": ("value", src, -(pd * st_d + ph * st_h + pw * st_w)), "wa": wb, "o": ("value", out, ch0 * ow),
            "b": bb, "d": -pd, "h": -ph, "w": -pw}
    bld.ops.append(("conv3d", name, counts, strides, init,
                    dict(max_mode=False, split_log2=k if lane_off else bld.cfg.log2_lanes, reduce_log2=k,
                         dims=geom["dims"], pad_check=geom["padded"], slide=True, rot_write=True, seg=ow,
                         lane_off=lane_off, **extra, **geom["post"])))


def _remainder_pass(bld, layer, geom, w, bias, ch0, plan):
    """The last rem channels of a conv (`remainder_plan`): rem*OW outputs of 2^k lanes each."""
    n = bld.n
    mode, k, _ = plan
    s = 1 << k
    rem, c_in, kd, kh, kw = w.shape
    od, oh, ow = bld.shapes[layer["output"]][1:]
    st_c = geom["src"].st[3]
    if mode == "kw":  # part q takes the kernel's w offsets q, q + s, ...
        kw2, c2 = -(-kw // s), c_in
        wp = np.zeros((rem, c_in, kd, kh, kw2 * s), dtype=np.int64)
        wp[..., :kw] = w
        parts = [np.transpose(wp.reshape(rem, c_in, kd, kh, kw2, s)[..., q], (0, 2, 3, 4, 1)) for q in range(s)]
    else:  # part q takes the input channels q, q + s, ...
        kw2, c2 = kw, -(-c_in // s)
        wp = np.zeros((rem, c2 * s, kd, kh, kw), dtype=np.int64)
        wp[:, :c_in] = w
        parts = [np.transpose(wp.reshape(rem, c2, s, kd, kh, kw)[:, :, q], (0, 2, 3, 4, 1)) for q in range(s)]
    steps = kd * kh * kw2 * c2
    stream = np.zeros((n, steps), dtype=np.int64)
    lane_off = [0] * n
    for lane in range(rem * ow * s):
        i, j, q = lane // (ow * s), (lane // s) % ow, lane % s
        stream[lane] = parts[q][i].reshape(-1)
        lane_off[lane] = j + q * (1 if mode == "kw" else st_c)
    bslots = np.zeros(n, dtype=np.int64)
    bslots[:rem * ow] = np.repeat(bias, ow)
    name = f"{layer['name']}[rem]" if ch0 else layer["name"]  # a pass of its own, or the conv's only one
    _rows_pass(bld, name, geom, [1, od, oh, 1, kd, kh, kw2, c2],
               (s, 1) if mode == "kw" else (1, s), stream, bslots, ch0,
               dict(macs=rem * od * oh * ow * kd * kh * kw * c_in, wcount=rem * ow), k=k, lane_off=lane_off)
