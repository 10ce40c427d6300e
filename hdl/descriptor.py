"""The layer program as data: one descriptor per pass, packed into 32-bit words.

Owns: the bit layout of a descriptor for a given `Hardware` (loop counts, the jumps and
initial values of every loop-nest channel, the padding dimensions and the pass's static
fields, least significant field first), `pack` (a `LayerOp` -> words, refusing with one line
a value that does not fit its field) and the host-visible stride between descriptors.
The sequencer slices the same layout out of its descriptor memory (`hdl.sequencer`).
Must not: import amaranth or torch.
"""

from __future__ import annotations

from hdl.params import COUNT_BITS, DIM_BITS, HOST_DATA_BITS, Hardware
from hdl.program import CHANNELS, LEVELS, lane_offsets, layer_drain
from uav.errors import InputError

ACTIVATIONS = {"none": 0, "relu": 1, "leaky_relu": 2}
SHIFT_BITS = 6  # shift + leaky_shift <= 62 (docs/bundle-format.md 4.3)
LEAKY_BITS = 4  # leaky_shift in [1, 15]
DRAIN_BITS = 8


def split_bits(hw: Hardware) -> int:
    return max(1, hw.log2_lanes.bit_length())


def wcount_bits(hw: Hardware) -> int:
    """Width of the write-lane count (0..N)."""
    return hw.lanes.bit_length()


def offset_bits(hw: Hardware) -> int:
    """Width of a lane's offset from the read slot (0..N-1)."""
    return max(1, hw.log2_lanes)


def layout(hw: Hardware) -> list:
    """[(field, width, signed)] in bit order (field names: last_idx<k>, jump_<ch><k>,
    init_<ch>, dim_<d|h|w>, then the static fields, then off<l>: lane l's offset from the
    read slot and, in a slide pass, from the w coordinate)."""
    w = hw.channel_bits()
    out = [(f"last_idx{k}", COUNT_BITS, False) for k in range(LEVELS)]
    out += [(f"jump_{ch}{k}", w[ch], True) for ch in CHANNELS for k in range(LEVELS)]
    out += [(f"init_{ch}", w[ch], True) for ch in CHANNELS]
    out += [(f"dim_{c}", DIM_BITS, True) for c in "dhw"]
    lg = split_bits(hw)
    out += [("pad_check", 1, False), ("drain", DRAIN_BITS, False), ("max_mode", 1, False), ("split_log2", lg, False),
            ("reduce_log2", lg, False), ("shift", SHIFT_BITS, False), ("leaky_shift", LEAKY_BITS, False),
            ("activation", 2, False), ("bias_en", 1, False), ("last_pass", 1, False), ("slide", 1, False),
            ("rot_write", 1, False), ("wcount", wcount_bits(hw), False)]
    out += [(f"off{lane}", offset_bits(hw), False) for lane in range(hw.lanes)]
    return out


def total_bits(hw: Hardware) -> int:
    return sum(width for _, width, _ in layout(hw))


def words(hw: Hardware) -> int:
    return -(-total_bits(hw) // HOST_DATA_BITS)


def stride(hw: Hardware) -> int:
    """Host words between two descriptors (a power of two, so the pass index is a bit field)."""
    return 1 << max(0, (words(hw) - 1).bit_length())


def field_values(op, last: bool, lanes: int) -> dict:
    vals = {f"last_idx{k}": op.counts[k] - 1 for k in range(LEVELS)}
    vals.update({f"jump_{ch}{k}": op.jumps[ch][k] for ch in CHANNELS for k in range(LEVELS)})
    vals.update({f"init_{ch}": op.init[ch] for ch in CHANNELS})
    vals.update({f"dim_{c}": d for c, d in zip("dhw", op.dims)})
    vals.update(pad_check=int(op.pad_check), drain=layer_drain(op.reduce_log2) - 1, max_mode=int(op.max_mode),
                split_log2=op.split_log2, reduce_log2=op.reduce_log2, shift=op.shift, leaky_shift=op.leaky_shift,
                activation=ACTIVATIONS[op.activation], bias_en=int(op.bias_en), last_pass=int(last),
                slide=int(op.slide), rot_write=int(op.rot_write), wcount=op.wcount)
    vals.update({f"off{lane}": int(v) for lane, v in enumerate(lane_offsets(op, lanes))})
    return vals


def pack(op, hw: Hardware, last: bool) -> list:
    """The descriptor words of pass `op` (a hdl.program.LayerOp); `last`: the program ends
    after this pass."""
    value, pos = 0, 0
    vals = field_values(op, last, hw.lanes)
    for name, width, sgn in layout(hw):
        v = int(vals[name])
        lo, hi = (-(1 << (width - 1)), (1 << (width - 1)) - 1) if sgn else (0, (1 << width) - 1)
        if not lo <= v <= hi:
            raise InputError(f"pass {op.name!r}: {name} = {v} does not fit the built array's {width}-bit field "
                             f"(range {lo}..{hi})")
        value |= (v & ((1 << width) - 1)) << pos
        pos += width
    mask = (1 << HOST_DATA_BITS) - 1
    return [(value >> (HOST_DATA_BITS * i)) & mask for i in range(words(hw))]


def program_words(program, hw: Hardware) -> list:
    """Every pass's descriptor words, in order (the last one flagged last_pass)."""
    if len(program.layers) > hw.max_passes:
        raise InputError(f"the program has {len(program.layers)} passes, more than the built array's "
                         f"{hw.max_passes} descriptor slots (max_passes)")
    ops = program.layers
    return [pack(op, hw, i == len(ops) - 1) for i, op in enumerate(ops)]
