"""Configuration of the MAC array and the fixed pipeline latencies the compiler predicts with.

Owns: `ArrayConfig` (lane count, memory depths, supported fan-in and the accumulator width
derived from it), `Hardware` (the sizes one generic array is built with: every bundle that
fits them runs on it, its weights, biases and layer program written at run time) and the
latency constants shared by the RTL (`hdl.array`, `hdl.sequencer`)
and the compiler's cycle prediction (`hdl.compiler`).
Must not: import amaranth (the compiler runs without building hardware) or torch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from uav.errors import InputError

WORD_BITS = 16  # activations and weights: int16 codes
BIAS_BITS = 32  # biases: int32 at accumulator scale
HOST_DATA_BITS = 32  # host bus data width

# Pipeline latencies (cycles). The compiler's cycle prediction uses exactly these numbers; the
# RTL builds its delay lines from them, so a change here changes both.
MEM_LATENCY = 1  # synchronous BRAM read: address at cycle c, data at c + 1
LANE_LATENCY = 3  # MacLane: input registers, product register, accumulator register
POST_LATENCY = 4  # PostProcess: bias add, shift, rounding bit, activation + saturation
LAYER_SETUP = 2  # sequencer: register the layer's descriptor, then load the loop nest


def lanes_ok(n: int) -> bool:
    return isinstance(n, int) and 1 <= n <= 64 and n & (n - 1) == 0


@dataclass(frozen=True)
class ArrayConfig:
    """One hardware configuration of the array.

    lanes: N parallel MAC lanes (power of two, 1..64).
    weight_depth: int16 words per lane (each lane has its own weight bank).
    act_depth: int16 activation slots in total (N banks of act_depth / N words).
    bias_depth: int32 bias slots in total (N banks of bias_depth / N words).
    max_fan_in: largest supported number of products in one sum (power of two).
    max_passes: depth of the layer-program memory (descriptors).
    Depths of None are sized by the compiler to the bundle (rounded up to a power of two).
    """

    lanes: int = 16
    weight_depth: int | None = None
    act_depth: int | None = None
    bias_depth: int | None = None
    max_fan_in: int = 1 << 15
    max_passes: int | None = None

    def __post_init__(self):
        if not lanes_ok(self.lanes):
            raise InputError(f"lanes must be a power of two in 1..64, got {self.lanes}")
        if not (isinstance(self.max_fan_in, int) and self.max_fan_in >= 1
                and self.max_fan_in & (self.max_fan_in - 1) == 0 and self.max_fan_in <= 1 << 24):
            raise InputError(f"max_fan_in must be a power of two in 1..2^24, got {self.max_fan_in}")
        for name in ("weight_depth", "act_depth", "bias_depth", "max_passes"):
            v = getattr(self, name)
            if v is not None and (not isinstance(v, int) or v < 1):
                raise InputError(f"{name} must be a positive integer, got {v!r}")

    @property
    def acc_bits(self) -> int:
        """Signed accumulator width: |b + sum_k w_k x_k| <= K 2^30 + 2^31 < 2^(acc_bits - 1)
        for every K <= max_fan_in (docs/bundle-format.md 4.3: 33 + ceil(log2 K) bits)."""
        return 33 + int(math.log2(self.max_fan_in))

    @property
    def log2_lanes(self) -> int:
        return int(math.log2(self.lanes))




COUNT_BITS = 16  # loop-nest counters: every loop of a pass runs at most 2^16 times
DIM_BITS = 10  # padding coordinates (signed): feature maps up to 511 per axis
MAX_PASSES_LIMIT = 1024  # descriptor slots: 1024 x a stride of 64 words fit the host program window (2^20)
WEIGHT_WINDOW_BITS = 23  # host word addresses 0x800000.. hold the weight banks


@dataclass(frozen=True)
class Hardware:
    """The sizes of one built array: lanes N, weight words per lane W,
    activation slots, bias slots, descriptor slots (passes) and the accumulator's fan-in bound.
    The register widths of the sequencer follow from them (`channel_bits`), not from a bundle."""

    lanes: int
    weight_depth: int
    act_depth: int
    bias_depth: int
    max_passes: int
    max_fan_in: int = 1 << 15

    def __post_init__(self):
        ArrayConfig(lanes=self.lanes, max_fan_in=self.max_fan_in)  # the same checks
        for name in ("weight_depth", "act_depth", "bias_depth", "max_passes"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise InputError(f"{name} must be a positive integer, got {v!r}")
        for name in ("act_depth", "bias_depth"):
            if getattr(self, name) % self.lanes:
                raise InputError(f"{name} {getattr(self, name)} is not a multiple of the {self.lanes} lanes")
        if self.weight_bits + self.log2_lanes > WEIGHT_WINDOW_BITS:
            raise InputError(f"{self.lanes} lanes of {self.weight_depth} weight words exceed the host weight window "
                             f"(2^{WEIGHT_WINDOW_BITS} words)")
        if max(self.act_depth, self.bias_depth) > 1 << 20:
            raise InputError("act_depth and bias_depth must be at most 2^20 (host window)")
        if self.max_passes > MAX_PASSES_LIMIT:
            raise InputError(f"max_passes must be at most {MAX_PASSES_LIMIT}, got {self.max_passes}")

    @property
    def acc_bits(self) -> int:
        return ArrayConfig(lanes=self.lanes, max_fan_in=self.max_fan_in).acc_bits

    @property
    def log2_lanes(self) -> int:
        return self.lanes.bit_length() - 1

    @property
    def weight_bits(self) -> int:
        """Address bits of one lane's weight bank (the host writes lane << weight_bits | word)."""
        return max(1, (self.weight_depth - 1).bit_length())

    def channel_bits(self) -> dict:
        """Signed width of each loop-nest channel: read/output slots reach below 0 (padding
        offsets) and up to the memory depth, so one bit of sign and one of headroom."""
        a = (self.act_depth - 1).bit_length() + 2
        return {"e": a, "o": a, "wa": self.weight_bits + 2, "b": (self.bias_depth - 1).bit_length() + 2,
                "d": DIM_BITS, "h": DIM_BITS, "w": DIM_BITS}

    def as_dict(self) -> dict:
        return {"lanes": self.lanes, "weight_depth": self.weight_depth, "act_depth": self.act_depth,
                "bias_depth": self.bias_depth, "max_passes": self.max_passes, "max_fan_in": self.max_fan_in}
