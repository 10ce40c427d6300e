"""The accelerator for one compiled bundle: memories, sequencer, array and the host interface.

Owns: the banked activation memory (the "register array" whose results feed back as the
next layer's input, and the input/output buffers the host sees), the per-lane weight banks
and the bias banks (initialised from the compiler's images), the bank-select network in
front of the lanes, the delay lines that carry output/bias slots to the post-processors,
and the control/status registers of the host interface (register map below and in
docs/rtl.md).
Must not: compute anything the compiler did not plan; no torch.

Host bus (synchronous, word addressed, one access per cycle; read data one cycle later):
  addr[24], w_data[32], w_en, r_en -> r_data[32], r_valid; irq = STATUS.done.

| word address        | name      | access | meaning                                               |
|---------------------|-----------|--------|-------------------------------------------------------|
| 0x000000            | CTRL      | W      | bit 0: start an inference (ignored while busy)        |
| 0x000001            | STATUS    | R      | bit 0 busy, bit 1 done (cleared by start)             |
| 0x000002            | CYCLES    | R      | cycles since the last start (frozen when done)        |
| 0x000003            | INFO      | R      | [7:0] lanes, [15:8] passes, [23:16] register map v1   |
| 0x000004            | PASS      | R      | index of the pass being run                           |
| 0x000005            | PREDICTED | R      | cycles the compiler predicted for one inference       |
| 0x100000 + slot     | ACT[slot] | R/W    | activation memory (int16, reads sign-extended); the   |
|                     |           |        | input and output buffers are the slots the compiler's |
|                     |           |        | manifest lists; access only while not busy            |
"""

from __future__ import annotations

from amaranth.hdl import Array, Cat, Const, Module, Mux, Signal, signed
from amaranth.lib import wiring
from amaranth.lib.memory import Memory
from amaranth.lib.wiring import In, Out

from hdl.array import MacArray
from hdl.compiler import Program
from hdl.params import BIAS_BITS, HOST_DATA_BITS, LANE_LATENCY, MEM_LATENCY, POST_LATENCY, WORD_BITS
from hdl.sequencer import Sequencer
from hdl.widths import equals, select

ADDR_BITS = 24
REG_CTRL, REG_STATUS, REG_CYCLES, REG_INFO, REG_PASS, REG_PREDICTED = range(6)
ACT_WINDOW = 0x100000
REGMAP_VERSION = 1


class Accelerator(wiring.Component):
    def __init__(self, program: Program):
        self.program = program
        super().__init__({
            "addr": In(ADDR_BITS),
            "w_data": In(HOST_DATA_BITS),
            "w_en": In(1),
            "r_en": In(1),
            "r_data": Out(HOST_DATA_BITS),
            "r_valid": Out(1),
            "irq": Out(1),
        })

    def elaborate(self, platform):
        m = Module()
        prog = self.program
        n = prog.lanes
        lg = n.bit_length() - 1
        act_words = prog.act_depth // n
        bias_words = prog.bias_depth // n

        m.submodules.seq = seq = Sequencer(prog)
        m.submodules.array = arr = MacArray(n, prog.acc_bits)

        act_rd, act_wr, w_rd, b_rd = [], [], [], []
        for p in range(n):
            mem = Memory(shape=signed(WORD_BITS), depth=act_words, init=[])
            m.submodules[f"act{p}"] = mem
            act_rd.append(mem.read_port())
            act_wr.append(mem.write_port())
            wmem = Memory(shape=signed(WORD_BITS), depth=prog.weight_depth, init=prog.weights[p].tolist())
            m.submodules[f"weight{p}"] = wmem
            w_rd.append(wmem.read_port())
            bmem = Memory(shape=signed(BIAS_BITS), depth=bias_words, init=prog.bias[p::n].tolist())
            m.submodules[f"bias{p}"] = bmem
            b_rd.append(bmem.read_port())

        busy = seq.busy
        # --- host decode --------------------------------------------------------------
        in_act = Signal()
        slot = Signal(ADDR_BITS - 1)
        m.d.comb += [in_act.eq(self.addr >= ACT_WINDOW), slot.eq(self.addr - ACT_WINDOW)]
        host_bank = slot[:lg] if lg else Const(0, 1)
        host_word = slot[lg:]
        m.d.comb += seq.start.eq(self.w_en & equals(self.addr, REG_CTRL) & self.w_data[0])

        # --- step issue: memory addresses ---------------------------------------------
        for p in range(n):
            m.d.comb += [act_rd[p].addr.eq(Mux(busy, seq.e >> lg, host_word)), w_rd[p].addr.eq(seq.wa)]

        # --- one cycle later: bank select in front of the lanes ------------------------
        v1, zero1, first1, last1 = Signal(), Signal(), Signal(), Signal()
        rb1 = Signal(max(1, lg))
        m.d.sync += [v1.eq(seq.valid), zero1.eq(seq.zero), first1.eq(seq.first), last1.eq(seq.last),
                     rb1.eq(seq.e[:lg] if lg else 0)]
        smask = Signal(max(1, lg))
        m.d.comb += smask.eq(select([Const((1 << k) - 1, max(1, lg)) for k in range(lg + 1)], seq.split_log2))
        banks = Array(rp.data for rp in act_rd)
        for lane in range(n):
            sel = Signal(max(1, lg), name=f"sel{lane}")
            m.d.comb += sel.eq(rb1 + (lane & smask))
            m.d.comb += [arr.x[lane].eq(Mux(zero1, 0, banks[sel] if n > 1 else act_rd[0].data)),
                         arr.w[lane].eq(w_rd[lane].data)]
        m.d.comb += [arr.valid.eq(v1), arr.first.eq(first1), arr.last.eq(last1), arr.max_mode.eq(seq.max_mode),
                     arr.reduce_log2.eq(seq.reduce_log2), arr.bias_en.eq(seq.bias_en), arr.shift.eq(seq.shift),
                     arr.leaky_shift.eq(seq.leaky_shift), arr.activation.eq(seq.activation)]

        # --- delay lines for the output and bias slots ----------------------------------
        depth_o = MEM_LATENCY + LANE_LATENCY + lg  # o is needed when the sums reach the post-processors
        o_d = [seq.o]
        for k in range(depth_o):
            s = Signal(signed(len(seq.o)), name=f"o_d{k + 1}")
            m.d.sync += s.eq(o_d[-1])
            o_d.append(s)
        b_d = [seq.b]
        for k in range(depth_o - 1):
            s = Signal(signed(len(seq.b)), name=f"b_d{k + 1}")
            m.d.sync += s.eq(b_d[-1])
            b_d.append(s)
        r = seq.reduce_log2
        base = MEM_LATENCY + LANE_LATENCY
        o_now = Signal(signed(len(seq.o)))
        b_prev = Signal(signed(len(seq.b)))
        # the bias is read two cycles ahead and registered once: a BRAM's clock-to-out must
        # not run straight into the 48-bit bias adder (the critical path at N = 1 and 4)
        m.d.comb += [o_now.eq(select([o_d[base + k] for k in range(lg + 1)], r)),
                     b_prev.eq(select([b_d[base - 2 + k] for k in range(lg + 1)], r))]
        for p in range(n):
            bias_r = Signal(signed(BIAS_BITS), name=f"bias_r{p}")
            m.d.sync += bias_r.eq(b_rd[p].data)
            m.d.comb += [b_rd[p].addr.eq(b_prev >> lg), arr.bias[p].eq(bias_r)]

        # write address and bank mask, computed while the layer's r is valid, then carried
        # alongside the post-processors (their controls are pipelined the same way)
        wmask = Signal(n)
        rot = o_now[:lg] if lg else Const(0, 1)
        for p in range(n):
            mine = select([Const(p >> (lg - k), max(1, lg)) for k in range(lg + 1)], r)
            theirs = select([rot >> (lg - k) for k in range(lg + 1)], r) if lg else Const(0, 1)
            m.d.comb += wmask[p].eq(mine == theirs)
        wa_d, wm_d = [o_now >> lg], [wmask]
        for k in range(POST_LATENCY):
            a = Signal(len(seq.o), name=f"waddr_d{k + 1}")
            mk = Signal(n, name=f"wmask_d{k + 1}")
            m.d.sync += [a.eq(wa_d[-1]), mk.eq(wm_d[-1])]
            wa_d.append(a)
            wm_d.append(mk)
        for p in range(n):
            host_we = ~busy & self.w_en & in_act & equals(host_bank, p)
            m.d.comb += [
                act_wr[p].addr.eq(Mux(busy, wa_d[-1], host_word)),
                act_wr[p].data.eq(Mux(busy, arr.y[p], self.w_data[:WORD_BITS])),
                act_wr[p].en.eq(Mux(busy, arr.y_valid & wm_d[-1][p], host_we)),
            ]

        # --- host reads -----------------------------------------------------------------
        r_act = Signal()
        r_bank = Signal(max(1, lg))
        r_reg = Signal(HOST_DATA_BITS)
        m.d.sync += [self.r_valid.eq(self.r_en), r_act.eq(in_act), r_bank.eq(host_bank)]
        info = n | (len(prog.layers) << 8) | (REGMAP_VERSION << 16)
        status = Cat(busy, seq.done)
        with m.Switch(self.addr):
            with m.Case(REG_CTRL, REG_STATUS):
                m.d.sync += r_reg.eq(status)
            with m.Case(REG_CYCLES):
                m.d.sync += r_reg.eq(seq.cycles)
            with m.Case(REG_INFO):
                m.d.sync += r_reg.eq(info)
            with m.Case(REG_PASS):
                m.d.sync += r_reg.eq(seq.layer)
            with m.Case(REG_PREDICTED):
                m.d.sync += r_reg.eq(prog.predicted_cycles)
            with m.Default():
                m.d.sync += r_reg.eq(0)
        act_word = Signal(signed(WORD_BITS))
        m.d.comb += act_word.eq(banks[r_bank] if n > 1 else act_rd[0].data)
        m.d.comb += [self.r_data.eq(Mux(r_act, act_word.as_signed(), r_reg)), self.irq.eq(seq.done)]
        return m
