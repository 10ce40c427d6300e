"""Configuration of the MAC array and the fixed pipeline latencies the compiler predicts with.

Owns: `ArrayConfig` (lane count, memory depths, supported fan-in and the accumulator width
derived from it) and the latency constants shared by the RTL (`hdl.array`, `hdl.sequencer`)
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
    Depths of None are sized by the compiler to the bundle (rounded up to a power of two).
    """

    lanes: int = 16
    weight_depth: int | None = None
    act_depth: int | None = None
    bias_depth: int | None = None
    max_fan_in: int = 1 << 15

    def __post_init__(self):
        if not lanes_ok(self.lanes):
            raise InputError(f"lanes must be a power of two in 1..64, got {self.lanes}")
        if not (isinstance(self.max_fan_in, int) and self.max_fan_in >= 1
                and self.max_fan_in & (self.max_fan_in - 1) == 0 and self.max_fan_in <= 1 << 24):
            raise InputError(f"max_fan_in must be a power of two in 1..2^24, got {self.max_fan_in}")
        for name in ("weight_depth", "act_depth", "bias_depth"):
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


