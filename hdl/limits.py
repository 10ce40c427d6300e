"""Work bounds of compiling a bundle, checked before anything is allocated.

Owns: the documented limits of the MAC array's compiler, derived from the register map and
the hardware counters: at most ACT_SLOTS_LIMIT activation slots per value (the host's 20-bit
activation window), at most WEIGHT_WORDS_LIMIT weight words over all lanes (the 23-bit
weight window), at most CYCLES_LIMIT cycles per inference (the 32-bit CYCLES register) and
at most DENSE_SLOTS_LIMIT entries in one dense layer's weight table. `check_work` refuses a
bundle whose shapes exceed them in one line (InputError), from the shapes alone, before any
layout array exists.
Must not: import amaranth or torch.
"""

from __future__ import annotations

import math

from hdl.params import WEIGHT_WINDOW_BITS
from uav.errors import InputError

ACT_SLOTS_LIMIT = 1 << 20
WEIGHT_WORDS_LIMIT = 1 << WEIGHT_WINDOW_BITS
CYCLES_LIMIT = (1 << 32) - 1
DENSE_SLOTS_LIMIT = 1 << 24  # outputs x input slots of one dense layer (its weight table)


def _ceil(a: int, b: int) -> int:
    return -(-a // b)


def check_work(bundle, shapes: dict, lanes: int) -> None:
    """Refuse (InputError) a bundle whose values, weights or cycles exceed the limits above;
    exact integers from the shapes only (no array is built)."""
    slots = {}
    inputs = {it["name"] for it in bundle.inputs}
    for name, shape in shapes.items():
        size = math.prod(int(v) for v in shape)
        if len(shape) == 4 and name not in inputs:  # computed maps: channel stride rounded up to the lanes
            size = size // max(int(shape[0]), 1) * _ceil(int(shape[0]), lanes) * lanes
        slots[name] = size
        if size > ACT_SLOTS_LIMIT:
            raise InputError(f"value {name!r} of shape {tuple(shape)} needs {size} activation slots, more than the "
                             f"{ACT_SLOTS_LIMIT} the array addresses")
    cycles, words = 0, 0
    for layer in bundle.layers:
        op = layer["op"]
        out = shapes.get(layer.get("output"), ())
        if op == "conv3d":
            m_out, c_in, kd, kh, kw = (int(v) for v in bundle.tensors[layer["weight"]].shape)
            t = c_in * kd * kh * kw
            groups = _ceil(m_out, lanes)
            words += groups * t * lanes
            cycles += groups * math.prod(int(v) for v in out[1:]) * t
        elif op == "dense":
            m_out, k_in = (int(v) for v in bundle.tensors[layer["weight"]].shape)
            kslots = max(slots.get(layer["inputs"][0], k_in), k_in)  # the input's slot span
            words += m_out * k_in  # the schedule needs at least one word per weight
            cycles += _ceil(m_out * k_in, lanes)
            if m_out * kslots > DENSE_SLOTS_LIMIT:
                raise InputError(f"layer {layer['name']!r}: {m_out} outputs over {kslots} input slots exceed the "
                                 f"compiler's dense-layer bound of {DENSE_SLOTS_LIMIT} weight slots")
        elif op in ("maxpool3d", "avgpool3d"):
            k = math.prod(int(v) for v in layer["kernel"])
            cycles += _ceil(int(out[0]), lanes) * math.prod(int(v) for v in out[1:]) * k
        elif op in ("add", "concat"):
            cycles += 2 * _ceil(math.prod(int(v) for v in out), lanes)
        if words > WEIGHT_WORDS_LIMIT:
            raise InputError(f"layer {layer['name']!r}: the weights need more than the {WEIGHT_WORDS_LIMIT} weight "
                             f"words the array addresses")
        if cycles > CYCLES_LIMIT:
            raise InputError(f"layer {layer['name']!r}: the program needs more than {CYCLES_LIMIT} cycles per "
                             f"inference (the 32-bit CYCLES register)")
