"""A numpy model of a compiled program that performs the hardware's exact steps.

Owns: `execute` (bank reads with the split, padding zeros, per-lane weights, exact lane sums,
the reduction tree, post-processing and the banked writes, batched over vectors), the
reference the RTL's data layout is checked against before any hardware runs.
Must not: import amaranth or torch; compile (that is `hdl.compiler`).
"""

from __future__ import annotations

import numpy as np

from export.fixedpoint import rshift, sat16
from hdl.compiler import _int16_codes
from hdl.program import Program, lane_offsets, loop_channels


def execute(program: Program, inputs) -> dict:
    """Run the compiled program step by step as the hardware does (numpy, batched over B):
    bank reads with the split, padding zeros, per-lane weights, exact lane sums, the
    reduction tree, post-processing and the banked writes. Returns output name -> int16 (B, ...)."""
    feeds = _int16_codes(program, inputs)
    n = program.lanes
    batch = next(iter(feeds.values())).shape[0]
    mem = np.zeros((batch, program.act_depth), dtype=np.int64)
    for name, x in feeds.items():
        mem[:, program.input_slots(name)] = x.reshape(batch, -1)
    lanes = np.arange(n)
    for op in program.layers:
        ch = loop_channels(op)
        off = lane_offsets(op, n)
        if op.slide:  # lane l reads slot e + off(l): banks below e's bank read the next word
            slot = ch["e"][:, None] + off[None, :]
        else:  # one word for every bank: the split read rotates within the row
            word = np.floor_divide(ch["e"], n)
            bank = (ch["e"] % n)[:, None]
            slot = word[:, None] * n + (bank + off[None, :]) % n  # (steps, N)
        x = mem[:, np.clip(slot, 0, program.act_depth - 1)]  # (B, steps, N)
        if op.pad_check:
            inside = np.ones((op.steps, 1), dtype=bool)
            for c, dim in zip("dh", op.dims[:2]):
                inside &= ((ch[c] >= 0) & (ch[c] < dim))[:, None]
            wl = ch["w"][:, None] + (off[None, :] if op.slide else 0)  # lane l's w coordinate
            inside = inside & (wl >= 0) & (wl < op.dims[2])
            x = np.where(inside[None], x, 0)
        group = np.cumsum(ch["first"]) - 1  # reduction index of each step
        if op.max_mode:
            acc = np.full((batch, int(group[-1]) + 1, n), np.iinfo(np.int64).min)
            np.maximum.at(acc, (slice(None), group), x)
        else:
            w = program.weights[:, ch["wa"]].T.astype(np.int64)  # (steps, N)
            acc = np.zeros((batch, int(group[-1]) + 1, n), dtype=np.int64)
            np.add.at(acc, (slice(None), group), x * w[None])
        r = op.reduce_log2
        g_out = n >> r
        tree = acc.reshape(batch, -1, g_out, 1 << r).sum(axis=3)  # lanes i*2^r .. : output i
        ends = np.flatnonzero(ch["last"])
        o_slot = ch["o"][ends]
        b_slot = ch["b"][ends]
        p = lanes
        rot = o_slot % n
        active = ((p[None, :] - rot[:, None]) % n) < g_out  # (groups, N)
        val = tree[:, :, p % g_out]  # (B, groups, N)
        bias = program.bias[np.clip((b_slot // n)[:, None] * n + p[None, :], 0, program.bias_depth - 1)]
        total = val + (bias[None] if op.bias_en else 0)
        if op.activation == "leaky_relu":
            t = np.where(total >= 0, rshift(total, op.shift), rshift(total, op.shift + op.leaky_shift))
        else:
            t = rshift(total, op.shift)
            if op.activation == "relu":
                t = np.maximum(t, 0)
        y = sat16(t)
        if op.rot_write:  # lane l's result goes to slot o + l, for the first wcount lanes
            dest = o_slot[:, None] + p[None, :op.wcount]
            mem[:, dest] = y[:, :, :op.wcount]
        else:
            dest = (o_slot // n)[:, None] * n + p[None, :]
            gi, pi = np.nonzero(active)
            mem[:, dest[gi, pi]] = y[:, gi, pi]
    return {name: mem[:, program.output_slots(name)].reshape((batch,) + program.shapes[name]).astype(np.int16)
            for name in program.outputs}
