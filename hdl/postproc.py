"""Post-processing of one finished sum: bias add, the one rounding shift, activation, sat16.

Owns: the hardware form of docs/bundle-format.md 4.1-4.3 after the sum, with a fixed
4-cycle latency (POST_LATENCY): stage 1 adds the bias, stages 2-3 apply the one rounding
shift rshift(v, n) = floor((v + 2^(n-1)) / 2^n) with n = shift, or shift + leaky_shift when
the activation is leaky_relu and v < 0, computed as floor(v / 2^n) + bit n-1 of v (the
same integer, without a wide rounding adder in front of the shifter), stage 4 clamps
(ReLU) and saturates to int16.
Must not: change the rule: it mirrors `export.golden.post_process` exactly (`post_reference`).

A shift n >= acc_bits gives 0 (|v| < 2^(acc_bits - 1)): the shifter leaves 0 or -1 and
the rounding bit brings -1 back to 0.
"""

from __future__ import annotations

import numpy as np
from amaranth.hdl import Const, Module, Mux, Signal, signed
from amaranth.lib import enum, wiring
from amaranth.lib.wiring import In, Out

from hdl.descriptor import LEAKY_BITS, SHIFT_BITS
from hdl.params import BIAS_BITS, WORD_BITS
from hdl.widths import equals, widen


class Activation(enum.Enum, shape=2):
    NONE = 0
    RELU = 1
    LEAKY_RELU = 2


ACTIVATION_CODES = {"none": Activation.NONE, "relu": Activation.RELU, "leaky_relu": Activation.LEAKY_RELU}


class PostProcess(wiring.Component):
    """y = sat16(act(rshift(acc + bias, n))) four cycles after (acc, bias, valid); every
    control input travels with its data, so it may change every cycle."""

    def __init__(self, acc_bits: int, control=None):
        self.acc_bits = acc_bits
        self.control = control  # a PostControl shared by the units of an array, or None: own
        super().__init__({
            "acc": In(signed(acc_bits)),
            "bias": In(signed(BIAS_BITS)),
            "bias_en": In(1),
            "shift": In(SHIFT_BITS),
            "leaky_shift": In(LEAKY_BITS),
            "activation": In(Activation),
            "valid": In(1),
            "y": Out(signed(WORD_BITS)),
            "y_valid": Out(1),
        })

    def elaborate(self, platform):
        m = Module()
        a = self.acc_bits
        ctl = self.control
        if ctl is None:
            ctl = PostControl()
            m.submodules.control = ctl
            m.d.comb += [ctl.valid.eq(self.valid), ctl.shift.eq(self.shift), ctl.leaky_shift.eq(self.leaky_shift),
                         ctl.activation.eq(self.activation)]
        # stage 1: bias add (the sum bound already includes the bias: fits acc_bits); the two
        # shift amounts (v >= 0 and v < 0 under leaky_relu) are prepared alongside (PostControl)
        # only the valid flags carry a reset: the data registers matter where a flag says so
        v = Signal(signed(a), reset_less=True)
        # registers load only with valid data (fewer toggles in hardware and in simulation)
        bias = widen(m, Mux(self.bias_en, self.bias, 0), a, "bias_wide")
        with m.If(self.valid):
            m.d.sync += v.eq(self.acc + bias)

        # stage 2: u = floor(2v / 2^n) (arithmetic shift; n beyond the width leaves 0 or -1)
        n = Signal(SHIFT_BITS + 1)
        m.d.comb += n.eq(Mux(v[a - 1], ctl.nneg1, widen(m, ctl.shift1, SHIFT_BITS + 1, "shift1_wide")))
        u = Signal(signed(a + 1), reset_less=True)
        with m.If(ctl.v1):
            m.d.sync += u.eq((v << 1) >> n)

        # stage 3: rshift(v, n) = floor(v / 2^n) + bit n-1 of v = (u >> 1) + u[0]
        # (the same integer as floor((v + 2^(n-1)) / 2^n); for n = 0, u = 2v is even)
        t = Signal(signed(a), reset_less=True)
        with m.If(ctl.v2):
            m.d.sync += t.eq((u >> 1) + widen(m, u[0], a + 1, "round_bit", is_signed=False))

        # stage 4: ReLU (commutes with the shift) and saturation to int16
        lo, hi = -(1 << (WORD_BITS - 1)), (1 << (WORD_BITS - 1)) - 1
        relu = ctl.relu3 & t[a - 1]
        y = Signal(signed(WORD_BITS), reset_less=True)
        with m.If(~ctl.v3):
            pass
        with m.Elif(relu):
            m.d.sync += y.eq(0)
        with m.Elif(t > Const(hi, signed(a))):
            m.d.sync += y.eq(hi)
        with m.Elif(t < Const(lo, signed(a))):
            m.d.sync += y.eq(lo)
        with m.Else():
            m.d.sync += y.eq(t[:WORD_BITS])
        m.d.comb += [self.y.eq(y), self.y_valid.eq(ctl.y_valid)]
        return m


class PostControl(wiring.Component):
    """The per-stage controls of the post-processing pipeline (valid flags, the two shift
    amounts, the activation), which travel with the data but are the same for every unit of
    an array: it builds one and gives it to all its units (a simulator then updates one set
    of control registers, not one per unit)."""

    def __init__(self):
        super().__init__({
            "valid": In(1), "shift": In(SHIFT_BITS), "leaky_shift": In(LEAKY_BITS), "activation": In(Activation),
            "v1": Out(1), "v2": Out(1), "v3": Out(1), "y_valid": Out(1),
            "shift1": Out(SHIFT_BITS), "nneg1": Out(SHIFT_BITS + 1), "relu3": Out(1),
        })

    def elaborate(self, platform):
        m = Module()
        act1, act2, act3 = (Signal(Activation, reset_less=True) for _ in range(3))
        leaky = equals(self.activation.as_value(), Activation.LEAKY_RELU.value)
        leaky_n = widen(m, Mux(leaky, self.leaky_shift, 0), SHIFT_BITS + 1, "leaky_wide")
        shift_w = widen(m, self.shift, SHIFT_BITS + 1, "shift_wide")
        shift1 = Signal(SHIFT_BITS, reset_less=True)
        nneg1 = Signal(SHIFT_BITS + 1, reset_less=True)
        m.d.sync += [self.v1.eq(self.valid), self.v2.eq(self.v1), self.v3.eq(self.v2), self.y_valid.eq(self.v3)]
        with m.If(self.valid):
            m.d.sync += [shift1.eq(self.shift), nneg1.eq(shift_w + leaky_n), act1.eq(self.activation)]
        with m.If(self.v1):
            m.d.sync += act2.eq(act1)
        with m.If(self.v2):
            m.d.sync += act3.eq(act2)
        m.d.comb += [self.shift1.eq(shift1), self.nneg1.eq(nneg1),
                     self.relu3.eq(equals(act3.as_value(), Activation.RELU.value))]
        return m


def post_reference(acc, bias, shift: int, activation: str, leaky_shift: int = 0, bias_en: bool = True) -> np.ndarray:
    """The reference the hardware mirrors: export.golden.post_process on acc + bias."""
    from export.golden import post_process

    total = np.asarray(acc, dtype=np.int64) + (np.asarray(bias, dtype=np.int64) if bias_en else 0)
    return post_process(total, shift, activation, leaky_shift)[0]
