"""The compiled program of the MAC array: value layouts, the passes and their cycle counts.

Owns: `ValueLayout` (where a value's elements live), `LayerOp` (one hardware pass: an
8-level loop nest over the sequencer's channels, LEVELS / CHANNELS), `Program` (the
compiler's whole output: passes, memory images, predicted cycles), the cycle model of a pass
(`op_cycles`, `layer_drain`) and the loop-nest arithmetic (`loop_channels`). The layout rules
and the passes' construction are `hdl.compiler`'s.
Must not: import amaranth or torch.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field

import numpy as np

from hdl.params import LANE_LATENCY, LAYER_SETUP, MEM_LATENCY, POST_LATENCY, ArrayConfig, Hardware

LEVELS = 8
CHANNELS = ("e", "wa", "o", "b", "d", "h", "w")
GROUP, POS0, KER0, INNER = 0, 1, 4, 7


def _roundup(n: int, a: int) -> int:
    return -(-n // a) * a


def _pow2_ceil(n: int) -> int:
    return 1 << max(0, int(n - 1).bit_length())


@dataclass
class ValueLayout:
    """Where a value's elements live: slot_of[element index in C order] (absolute slots once
    `base` is set); nslots is a multiple of N; 4-D values keep their channels-last geometry."""

    name: str
    shape: tuple
    rel: np.ndarray  # slot of each element relative to the value's base, C order
    nslots: int
    cs: int | None = None  # channel stride of a channels-last 4-D value
    alias_of: str | None = None
    base: int = 0
    st: tuple | None = None  # slot strides of d, h, w, c in a 4-D value
    rows: bool = False  # the row layout of hdl.rows (else channels-last)

    @property
    def slots(self) -> np.ndarray:
        return self.base + self.rel


@dataclass
class LayerOp:
    """One pass of the sequencer over the lanes (plain data; the ROM holds these fields)."""

    name: str  # bundle layer (concat parts get '<name>[i]')
    op: str  # dense | conv3d | maxpool3d | copy
    max_mode: bool
    split_log2: int  # read split s = 2^split_log2: lane l reads bank (e + l % s) % N
    reduce_log2: int  # reduction tree levels r: one output per 2^r lanes
    counts: list  # 8 loop counts
    init: dict  # channel -> initial value
    jumps: dict  # channel -> 8 jumps
    strides: dict  # channel -> 8 strides (informative; jumps are derived from them)
    dims: list  # D, H, W of the padding check (coordinates outside -> x = 0)
    pad_check: bool
    shift: int  # hardware shift field (min(shift, acc_bits): larger shifts give 0 anyway)
    leaky_shift: int
    activation: str
    bias_en: bool
    steps: int
    macs: int  # multiply-accumulates of the bundle layer done in this pass (0 for data moves)
    cycles: int  # predicted cycles of this pass
    slide: bool = False  # lanes take consecutive positions: lane l reads slot e + l (w coordinate w + l)
    rot_write: bool = False  # lane l writes slot o + l, lanes l < wcount only (else: the aligned block of o)
    wcount: int = 0  # lanes that write when rot_write
    seg: int = 0  # slide pass: lane l takes position l mod seg (0: position l)
    lane_off: list | None = None  # lane l's offset, where it is not the rule of `lane_offsets`


def lane_offsets(op: LayerOp, n: int):
    """Lane l's offset from `e` (and from the w coordinate in a slide pass), a descriptor
    field per lane: the pass's own `lane_off` where it has one (a remainder pass of
    `hdl.rows`), else l mod seg in a slide pass (l when seg is 0), else l mod 2^split_log2
    (the split read)."""
    lanes = np.arange(n)
    if op.lane_off is not None:
        return np.asarray(op.lane_off, dtype=np.int64)
    if op.slide:
        return lanes % op.seg if op.seg else lanes
    return lanes % (1 << op.split_log2)


@dataclass
class Program:
    """A compiled bundle: what the hardware is built with and what it should take."""

    config: ArrayConfig
    acc_bits: int
    weight_depth: int
    act_depth: int
    bias_depth: int
    layers: list
    weights: np.ndarray  # (N, weight_depth) int16: lane l's bank
    bias: np.ndarray  # (bias_depth,) int64 slots (bank = slot % N)
    values: dict  # name -> ValueLayout
    inputs: list  # input value names in bundle order
    outputs: list  # output value names
    shapes: dict
    macs: int
    predicted_cycles: int
    ideal_cycles: float
    bundle_name: str = ""
    meta: dict = field(default_factory=dict)
    max_passes: int = 1

    @property
    def lanes(self) -> int:
        return self.config.lanes

    @property
    def hardware(self) -> Hardware:
        """The array sizes this program was compiled for (a build sized to it runs it)."""
        return Hardware(lanes=self.lanes, weight_depth=self.weight_depth, act_depth=self.act_depth,
                        bias_depth=self.bias_depth, max_passes=self.max_passes, max_fan_in=self.config.max_fan_in)

    def input_slots(self, name: str) -> np.ndarray:
        return self.values[name].slots.reshape(-1)

    def output_slots(self, name: str) -> np.ndarray:
        return self.values[name].slots.reshape(-1)

    def layer_table(self) -> list:
        return [{"name": op.name, "op": op.op, "split": 1 << op.split_log2, "steps": op.steps, "macs": op.macs,
                 "ideal_cycles": op.macs / self.lanes, "predicted_cycles": op.cycles} for op in self.layers]

    def manifest(self) -> dict:
        """Plain-data description (for docs/rtl.md's host driver and `rtl verilog --out`)."""
        return {
            "bundle": self.bundle_name, "lanes": self.lanes, "acc_bits": self.acc_bits,
            "max_fan_in": self.config.max_fan_in, "weight_depth": self.weight_depth,
            "act_depth": self.act_depth, "bias_depth": self.bias_depth, "max_passes": self.max_passes,
            "predicted_cycles": self.predicted_cycles, "ideal_cycles": self.ideal_cycles,
            "inputs": {n: {"shape": list(self.shapes[n]), "slots": self.input_slots(n).tolist()} for n in self.inputs},
            "outputs": {n: {"shape": list(self.shapes[n]), "slots": self.output_slots(n).tolist()}
                        for n in self.outputs},
            "layers": [{k: v for k, v in asdict(op).items()} for op in self.layers],
        }

    def manifest_json(self) -> str:
        return json.dumps(self.manifest(), indent=1)


def layer_drain(reduce_log2: int) -> int:
    """Cycles after a layer's last step until its last result is in memory and the next
    layer may read: memory read, lane, reduction levels, post-processing, minus the one
    cycle the next layer's setup overlaps with the final write."""
    return MEM_LATENCY + LANE_LATENCY + reduce_log2 + POST_LATENCY - 1


def op_cycles(steps: int, reduce_log2: int) -> int:
    """Predicted cycles of one pass: descriptor load, one step per cycle, drain."""
    return LAYER_SETUP + steps + layer_drain(reduce_log2)


FINISH_CYCLES = 1  # the cycle in which `done` is raised after the last pass


# --- the loop nest ------------------------------------------------------------------------
def _jumps(counts, strides) -> list:
    out = []
    for k in range(LEVELS):
        j = strides[k] - sum((counts[i] - 1) * strides[i] for i in range(k + 1, LEVELS))
        out.append(int(j))
    return out


def _make_op(name, op, counts, strides: dict, init: dict, **kw) -> LayerOp:
    counts = [int(c) for c in counts]
    full = {ch: [int(v) for v in strides.get(ch, [0] * LEVELS)] for ch in CHANNELS}
    ini = {ch: int(init.get(ch, 0)) for ch in CHANNELS}
    steps = int(np.prod(counts))
    return LayerOp(name=name, op=op, counts=counts, init=ini, strides=full,
                   jumps={ch: _jumps(counts, full[ch]) for ch in CHANNELS}, steps=steps, cycles=0, **kw)


def loop_channels(op: LayerOp) -> dict:
    """Every step of a pass in issue order: channel -> int64 array (steps,), plus 'first' and
    'last' (start / end of a reduction). Computed from the strides (the hardware uses the jumps)."""
    idx = np.indices(op.counts).reshape(LEVELS, -1)
    res = {}
    for ch in CHANNELS:
        res[ch] = op.init[ch] + np.tensordot(np.asarray(op.strides[ch], dtype=np.int64), idx, axes=1)
    ker = idx[KER0:]
    res["first"] = np.all(ker == 0, axis=0)
    res["last"] = np.all(ker == (np.asarray(op.counts[KER0:])[:, None] - 1), axis=0)
    return res


# --- compiling ----------------------------------------------------------------------------
