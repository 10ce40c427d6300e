"""The computation array: N MAC lanes, the reduction tree and N post-processors.

Owns: composing `MacLane`s (shared control, own x/w), the pipelined pairwise adder tree
(level k: N >> k sums, one register per level; level r adds groups of 2^r neighbouring
lanes) and N `PostProcess` units, one per activation bank: unit p takes the level-r sum
p mod (N >> r), so the outputs of a group land in the banks their slots belong to.
Must not: address memories or sequence layers (that is `hdl.top` / `hdl.sequencer`).

Timing: lanes take a step at cycle c; a group whose last step was at c has its level-r sums
at the post-processors' inputs at c + LANE_LATENCY + r (`post_valid`, when the `bias`
inputs must hold that group's biases) and its results on `y` with `y_valid` at
c + LANE_LATENCY + r + POST_LATENCY.
"""

from __future__ import annotations

from amaranth.hdl import Module, Signal, signed
from amaranth.lib import wiring
from amaranth.lib.wiring import In, Out

from hdl.lane import LaneControl, MacLane
from hdl.params import BIAS_BITS, WORD_BITS
from hdl.postproc import LEAKY_BITS, SHIFT_BITS, Activation, PostControl, PostProcess
from hdl.widths import select


class MacArray(wiring.Component):
    def __init__(self, lanes: int, acc_bits: int):
        self.lanes = lanes
        self.acc_bits = acc_bits
        self.log2 = lanes.bit_length() - 1
        lg = max(1, self.log2.bit_length())
        super().__init__({
            "x": In(signed(WORD_BITS)).array(lanes),
            "w": In(signed(WORD_BITS)).array(lanes),
            "valid": In(1),
            "first": In(1),
            "last": In(1),
            "max_mode": In(1),
            "reduce_log2": In(lg),
            "bias": In(signed(BIAS_BITS)).array(lanes),
            "bias_en": In(1),
            "shift": In(SHIFT_BITS),
            "leaky_shift": In(LEAKY_BITS),
            "activation": In(Activation),
            "post_valid": Out(1),
            "y": Out(signed(WORD_BITS)).array(lanes),
            "y_valid": Out(1),
        })

    def elaborate(self, platform):
        m = Module()
        n, a = self.lanes, self.acc_bits
        lanes = []
        m.submodules.lane_control = ctl = LaneControl()  # one set of pipeline flags for all lanes
        m.d.comb += [ctl.valid.eq(self.valid), ctl.first.eq(self.first), ctl.last.eq(self.last)]
        for i in range(n):
            lane = MacLane(a, control=ctl)
            m.submodules[f"lane{i}"] = lane
            m.d.comb += [lane.x.eq(self.x[i]), lane.w.eq(self.w[i]), lane.max_mode.eq(self.max_mode)]
            lanes.append(lane)

        # reduction tree: level 0 is the lanes' accumulators (valid in the cycle of `done`)
        levels = [[lane.acc for lane in lanes]]
        done = [lanes[0].done]
        for k in range(1, self.log2 + 1):
            prev = levels[-1]
            cur = []
            with m.If(done[-1]):  # a level loads only when the level below holds a finished sum
                for i in range(n >> k):
                    s = Signal(signed(a), name=f"tree{k}_{i}", reset_less=True)
                    m.d.sync += s.eq(prev[2 * i] + prev[2 * i + 1])
                    cur.append(s)
            levels.append(cur)
            d = Signal(name=f"done_d{k}")
            m.d.sync += d.eq(done[-1])
            done.append(d)
        m.d.comb += self.post_valid.eq(select(done, self.reduce_log2))

        m.submodules.post_control = pctl = PostControl()  # one set of stage controls for all units
        m.d.comb += [pctl.valid.eq(self.post_valid), pctl.shift.eq(self.shift), pctl.leaky_shift.eq(self.leaky_shift),
                     pctl.activation.eq(self.activation), self.y_valid.eq(pctl.y_valid)]
        for p in range(n):
            post = PostProcess(a, control=pctl)
            m.submodules[f"post{p}"] = post
            choice = select([levels[k][p % (n >> k)] for k in range(self.log2 + 1)], self.reduce_log2)
            m.d.comb += [post.acc.eq(choice), post.bias.eq(self.bias[p]), post.bias_en.eq(self.bias_en),
                         post.valid.eq(self.post_valid), self.y[p].eq(post.y)]
        return m
