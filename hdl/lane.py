"""One MAC lane: a pipelined 16x16 signed multiply feeding a wide accumulator.

Owns: the lane's arithmetic (exact products, exact accumulation in `acc_bits` bits, or a
running maximum for max pooling) and its fixed 3-cycle latency.
Must not: round, add biases or saturate (that is `hdl.postproc`), or know about layers.

Timing (LANE_LATENCY = 3): a step presented at cycle c (x, w, valid, first, last) is
registered at c+1 (input registers), its product at c+2 (multiplier register) and summed at
c+3 (accumulator register). When the step had `last` set, `done` is high at c+3 and `acc`
holds the complete sum for exactly that cycle: the next group's `first` step, presented at
c+1, restarts the sum at c+4, so a lane never idles between groups.
Reference: `lane_reference` (numpy, exact Python integers).
"""

from __future__ import annotations

import numpy as np
from amaranth.hdl import Module, Mux, Signal, signed
from amaranth.lib import wiring
from amaranth.lib.wiring import In, Out

from hdl.params import WORD_BITS
from hdl.widths import widen


class MacLane(wiring.Component):
    """acc <- (first ? 0 : acc) + x * w, or acc <- first ? x : max(acc, x) when `max_mode`.

    Bound: a sum of K products of int16 has |sum| <= K 2^30; with acc_bits = 33 + log2(Kmax)
    bits, K <= Kmax products plus an int32 bias never overflow (docs/bundle-format.md 4.3).
    """

    def __init__(self, acc_bits: int, control=None):
        self.acc_bits = acc_bits
        self.control = control  # a LaneControl shared by the lanes of an array, or None: own flags
        super().__init__({
            "x": In(signed(WORD_BITS)),
            "w": In(signed(WORD_BITS)),
            "valid": In(1),
            "first": In(1),
            "last": In(1),
            "max_mode": In(1),
            "acc": Out(signed(acc_bits)),
            "done": Out(1),
        })

    def elaborate(self, platform):
        m = Module()
        # datapath registers carry no reset (only the valid/first/last flags do): the values
        # matter only where a flag says so, and a reset-free register costs no reset logic
        x_r = Signal(signed(WORD_BITS), reset_less=True)
        w_r = Signal(signed(WORD_BITS), reset_less=True)
        m.d.sync += [x_r.eq(self.x), w_r.eq(self.w)]
        ctl = self.control
        if ctl is None:
            ctl = LaneControl()
            m.submodules.control = ctl
            m.d.comb += [ctl.valid.eq(self.valid), ctl.first.eq(self.first), ctl.last.eq(self.last)]
        v2, f2 = ctl.v2, ctl.f2

        term = Signal(signed(2 * WORD_BITS), reset_less=True)  # product, or x itself in max mode
        m.d.sync += term.eq(Mux(self.max_mode, x_r, x_r * w_r))

        acc = Signal(signed(self.acc_bits), reset_less=True)
        wide = widen(m, term, self.acc_bits, "term_wide")  # operands of one width in the Verilog
        total = Signal(signed(self.acc_bits))
        m.d.comb += total.eq(acc + wide)  # never wraps: the sum bound is in the class docstring
        with m.If(v2):
            with m.If(f2):
                m.d.sync += acc.eq(wide)
            with m.Elif(self.max_mode):
                m.d.sync += acc.eq(Mux(wide > acc, wide, acc))
            with m.Else():
                m.d.sync += acc.eq(total)
        m.d.comb += [self.acc.eq(acc), self.done.eq(ctl.done)]
        return m


class LaneControl(wiring.Component):
    """The flags of a lane's pipeline (valid, first, last delayed to the product and the
    accumulator stages): the same for every lane of an array, which builds one and gives it
    to all its lanes (a simulator then updates one set of flags, not one per lane)."""

    def __init__(self):
        super().__init__({"valid": In(1), "first": In(1), "last": In(1),
                          "v2": Out(1), "f2": Out(1), "done": Out(1)})

    def elaborate(self, platform):
        m = Module()
        v1, f1, l1, l2 = Signal(), Signal(), Signal(), Signal()
        m.d.sync += [v1.eq(self.valid), f1.eq(self.first), l1.eq(self.last),
                     self.v2.eq(v1), self.f2.eq(f1), l2.eq(l1), self.done.eq(self.v2 & l2)]
        return m


def lane_reference(x, w, first, last, max_mode: bool = False) -> list[int]:
    """The sums a lane reports, in order: one per step with `last` set (valid steps only).

    x, w: int16 sequences; first/last: 0/1 sequences of the same length. Exact integers.
    """
    out, acc = [], 0
    for xi, wi, fi, li in zip(np.asarray(x).tolist(), np.asarray(w).tolist(), first, last):
        term = xi if max_mode else xi * wi
        acc = term if fi else (max(acc, term) if max_mode else acc + term)
        if li:
            out.append(acc)
    return out
