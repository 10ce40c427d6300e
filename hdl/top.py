"""The accelerator core: memories, sequencer, array and the host interface (a simple bus).

Owns: the banked activation memory (the "register array" whose results feed back as the
next layer's input, and the input/output buffers the host sees), the per-lane weight banks,
the bias banks and the descriptor memory (all written by the host at run time, or
initialised with a compiled program's images), the bank-select network in front of the lanes,
the delay lines that carry output/bias slots to the post-processors, and the control/status
registers (register map below and in docs/rtl.md). `hdl.axi` puts an AXI4-Lite slave in
front of this bus.
Must not: compute anything the compiler did not plan; no torch.

Host bus (synchronous, word addressed, one access per cycle; read data one cycle later):
  addr[24], w_data[32], w_en, r_en -> r_data[32], r_valid; irq = STATUS.done & IRQ_ENABLE.

| word address                  | name         | access | meaning                                        |
|-------------------------------|--------------|--------|------------------------------------------------|
| 0x000000                      | CTRL         | W      | bit 0: start an inference (ignored while busy) |
| 0x000001                      | STATUS       | R      | bit 0 busy, bit 1 done (cleared by start)      |
| 0x000002                      | CYCLES       | R      | cycles since the last start (frozen when done) |
| 0x000003                      | INFO         | R      | [7:0] lanes, [15:8] descriptor words,          |
|                               |              |        | [23:16] register map version (2)               |
| 0x000004                      | PASS         | R      | index of the pass being run                    |
| 0x000005                      | (reserved)   | R      | 0                                              |
| 0x000006 .. 0x000009          | *_DEPTH      | R      | weight words per lane, activation slots, bias  |
|                               |              |        | slots, descriptor slots of this build          |
| 0x00000A                      | IRQ_ENABLE   | R/W    | bit 0: irq follows STATUS.done (reset: 1)      |
| 0x100000 + slot               | ACT[slot]    | R/W    | activation memory, int16 (reads sign-extended) |
| 0x200000 + slot               | BIAS[slot]   | W      | bias memory, int32 (bank slot % N)             |
| 0x300000 + pass*stride + k    | PROGRAM      | W      | word k of a pass's descriptor (hdl.descriptor) |
| 0x800000 + lane<<wb + word    | WEIGHT       | W      | lane's weight bank (wb = ceil(log2 W))         |
Memories are accessed only while not busy (writes while busy are dropped).
"""

from __future__ import annotations

from amaranth.hdl import Array, Cat, Const, Module, Mux, Signal, signed
from amaranth.lib import wiring
from amaranth.lib.memory import Memory
from amaranth.lib.wiring import In, Out

from hdl import descriptor
from hdl.array import MacArray
from hdl.params import BIAS_BITS, HOST_DATA_BITS, LANE_LATENCY, MEM_LATENCY, POST_LATENCY, WORD_BITS
from hdl.sequencer import Sequencer, hardware_of
from hdl.widths import equals, select

ADDR_BITS = 24
(REG_CTRL, REG_STATUS, REG_CYCLES, REG_INFO, REG_PASS, _REG_RESERVED, REG_WEIGHT_DEPTH, REG_ACT_DEPTH, REG_BIAS_DEPTH,
 REG_MAX_PASSES, REG_IRQ_ENABLE) = range(11)
ACT_WINDOW = 0x100000
BIAS_WINDOW = 0x200000
PROGRAM_WINDOW = 0x300000
WEIGHT_WINDOW = 0x800000
REGMAP_VERSION = 2


def load_writes(program, skip_zeros: bool = False) -> list:
    """The host writes (word address, data) that load `program` into a built array: weights,
    biases and descriptors (what a driver sends before the first inference). skip_zeros
    leaves out zero weight and bias words: right for memories that hold zeros (after
    configuration), wrong for reloading over another program."""
    hw = program.hardware
    out = []
    for lane in range(program.lanes):
        base = WEIGHT_WINDOW + (lane << hw.weight_bits)
        for a, v in enumerate(program.weights[lane].tolist()):
            if v or not skip_zeros:
                out.append((base + a, v & 0xFFFFFFFF))
    for slot, v in enumerate(program.bias.tolist()):
        if v or not skip_zeros:
            out.append((BIAS_WINDOW + slot, int(v) & 0xFFFFFFFF))
    stride = descriptor.stride(hw)
    for i, words in enumerate(descriptor.program_words(program, hw)):
        for k, word in enumerate(words):
            out.append((PROGRAM_WINDOW + i * stride + k, word))
    return out


class Accelerator(wiring.Component):
    """The core for `target`: a Hardware (memories empty, loaded by the host) or a compiled
    Program (memories initialised with its images, sized to it; the host may still reload)."""

    def __init__(self, target):
        self.hw, self.program = hardware_of(target)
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
        hw, prog = self.hw, self.program
        n = hw.lanes
        lg = hw.log2_lanes
        act_words = hw.act_depth // n
        bias_words = hw.bias_depth // n

        m.submodules.seq = seq = Sequencer(hw if prog is None else prog)
        m.submodules.array = arr = MacArray(n, hw.acc_bits)

        act_rd, act_wr, w_rd, w_wr, b_rd, b_wr = [], [], [], [], [], []
        for p in range(n):
            mem = Memory(shape=signed(WORD_BITS), depth=act_words, init=[])
            m.submodules[f"act{p}"] = mem
            act_rd.append(mem.read_port())
            act_wr.append(mem.write_port())
            winit = prog.weights[p].tolist() if prog is not None else []
            wmem = Memory(shape=signed(WORD_BITS), depth=hw.weight_depth, init=winit)
            m.submodules[f"weight{p}"] = wmem
            w_rd.append(wmem.read_port())
            w_wr.append(wmem.write_port())
            binit = prog.bias[p::n].tolist() if prog is not None else []
            bmem = Memory(shape=signed(BIAS_BITS), depth=bias_words, init=binit)
            m.submodules[f"bias{p}"] = bmem
            b_rd.append(bmem.read_port())
            b_wr.append(bmem.write_port())

        busy = seq.busy
        # --- host decode --------------------------------------------------------------
        region = self.addr[20:ADDR_BITS]
        offset = self.addr[:20]
        in_act, in_bias, in_prog = equals(region, 1), equals(region, 2), equals(region, 3)
        in_weight = self.addr[ADDR_BITS - 1]
        host_bank = offset[:lg] if lg else Const(0, 1)
        host_word = offset[lg:]
        write = self.w_en & ~busy
        m.d.comb += seq.start.eq(self.w_en & equals(self.addr, REG_CTRL) & self.w_data[0])
        stride_bits = (descriptor.stride(hw) - 1).bit_length()
        m.d.comb += [seq.desc_addr.eq(offset[stride_bits:]), seq.desc_word.eq(offset[:max(1, stride_bits)]),
                     seq.desc_data.eq(self.w_data), seq.desc_en.eq(write & in_prog)]
        irq_enable = Signal(init=1)
        with m.If(self.w_en & equals(self.addr, REG_IRQ_ENABLE)):
            m.d.sync += irq_enable.eq(self.w_data[0])
        wb = hw.weight_bits
        w_lane = self.addr[wb:wb + lg] if lg else Const(0, 1)
        # the bank enables of a host write as decoders (1 << bank): the same bits as a compare
        # per bank, which a simulator would evaluate for every bank in every cycle
        w_sel, b_sel, a_sel = (Signal(n, name=f"host_{k}_banks") for k in "wba")
        m.d.comb += [w_sel.eq(Mux(write & in_weight, (Const(1, 1) << w_lane)[:n], 0)),
                     b_sel.eq(Mux(write & in_bias, (Const(1, 1) << host_bank)[:n], 0)),
                     a_sel.eq(Mux(write & in_act, (Const(1, 1) << host_bank)[:n], 0))]
        for p in range(n):
            m.d.comb += [w_wr[p].addr.eq(self.addr[:wb]), w_wr[p].data.eq(self.w_data[:WORD_BITS]),
                         w_wr[p].en.eq(w_sel[p]),
                         b_wr[p].addr.eq(host_word), b_wr[p].data.eq(self.w_data),
                         b_wr[p].en.eq(b_sel[p])]

        # --- step issue: memory addresses ---------------------------------------------
        # one word for every bank, except in a slide pass (lane l reads slot e + l): the banks
        # below e's bank hold the row's continuation, one word further
        e_word = Signal(signed(len(seq.e)))
        m.d.comb += e_word.eq(seq.e >> lg)
        for p in range(n):
            rd_addr = e_word
            if p < n - 1:  # bank p reads the next word when p < e mod N (never for the last bank)
                bump = Signal(name=f"rd_bump{p}")
                rd_addr = Signal(signed(len(seq.e)), name=f"rd_word{p}")
                m.d.comb += [bump.eq(seq.slide & (Const(p, lg) < seq.e[:lg])), rd_addr.eq(e_word + bump)]
            m.d.comb += [act_rd[p].addr.eq(Mux(busy, rd_addr, host_word)), w_rd[p].addr.eq(seq.wa)]

        # --- one cycle later: bank select in front of the lanes ------------------------
        v1, first1, last1 = Signal(), Signal(), Signal()
        zero1 = Signal(n, reset_less=True)
        rb1 = Signal(max(1, lg), reset_less=True)
        m.d.sync += [v1.eq(seq.valid), zero1.eq(seq.zero_lane), first1.eq(seq.first), last1.eq(seq.last),
                     rb1.eq(seq.e[:lg] if lg else 0)]
        lgo = max(1, lg)
        banks = Array(rp.data for rp in act_rd)
        for lane in range(n):
            sel = Signal(lgo, name=f"sel{lane}")
            m.d.comb += sel.eq(rb1 + seq.lane_off[lane * lgo:(lane + 1) * lgo])  # the sequencer's lane offset
            m.d.comb += [arr.x[lane].eq(Mux(zero1[lane], 0, banks[sel] if n > 1 else act_rd[0].data)),
                         arr.w[lane].eq(w_rd[lane].data)]
        m.d.comb += [arr.valid.eq(v1), arr.first.eq(first1), arr.last.eq(last1), arr.max_mode.eq(seq.max_mode),
                     arr.reduce_log2.eq(seq.reduce_log2), arr.bias_en.eq(seq.bias_en), arr.shift.eq(seq.shift),
                     arr.leaky_shift.eq(seq.leaky_shift), arr.activation.eq(seq.activation)]

        # --- delay lines for the output and bias slots ----------------------------------
        depth_o = MEM_LATENCY + LANE_LATENCY + lg  # o is needed when the sums reach the post-processors
        o_d = [seq.o]
        for k in range(depth_o):
            s = Signal(signed(len(seq.o)), name=f"o_d{k + 1}", reset_less=True)
            m.d.sync += s.eq(o_d[-1])
            o_d.append(s)
        b_d = [seq.b]
        for k in range(depth_o - 1):
            s = Signal(signed(len(seq.b)), name=f"b_d{k + 1}", reset_less=True)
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
            bias_r = Signal(signed(BIAS_BITS), name=f"bias_r{p}", reset_less=True)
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
        wa_d, wm_d, rot_d = [o_now >> lg], [wmask], [rot]
        for k in range(POST_LATENCY):
            a = Signal(len(seq.o), name=f"waddr_d{k + 1}", reset_less=True)
            mk = Signal(n, name=f"wmask_d{k + 1}", reset_less=True)
            rt = Signal(len(rot), name=f"wrot_d{k + 1}", reset_less=True)
            m.d.sync += [a.eq(wa_d[-1]), mk.eq(wm_d[-1]), rt.eq(rot_d[-1])]
            wa_d.append(a)
            wm_d.append(mk)
            rot_d.append(rt)
        for p in range(n):
            host_we = a_sel[p]
            w_addr, w_data, w_mine = wa_d[-1], arr.y[p], wm_d[-1][p]
            if n > 1:
                # rot_write: lane l's result goes to slot o + l (l < wcount): bank p takes lane
                # (p - o) mod N, one word further for the banks below o's bank
                src = Signal(lg, name=f"wlane{p}")
                w_data = Signal(signed(WORD_BITS), name=f"wdata{p}")
                w_mine = Signal(name=f"wen{p}")
                m.d.comb += [src.eq(Const(p, lg) - rot_d[-1]),
                             w_data.eq(Mux(seq.rot_write, select(list(arr.y), src), arr.y[p])),
                             w_mine.eq(Mux(seq.rot_write, src < seq.wcount, wm_d[-1][p]))]
                if p < n - 1:
                    w_addr = Signal(len(seq.o), name=f"waddr{p}")
                    m.d.comb += w_addr.eq(wa_d[-1] + (seq.rot_write & (Const(p, lg) < rot_d[-1])))
            m.d.comb += [
                act_wr[p].addr.eq(Mux(busy, w_addr, host_word)),
                act_wr[p].data.eq(Mux(busy, w_data, self.w_data[:WORD_BITS])),
                act_wr[p].en.eq(Mux(busy, arr.y_valid & w_mine, host_we)),
            ]

        # --- host reads -----------------------------------------------------------------
        r_act = Signal(reset_less=True)
        r_bank = Signal(max(1, lg), reset_less=True)
        r_reg = Signal(HOST_DATA_BITS, reset_less=True)
        m.d.sync += [self.r_valid.eq(self.r_en), r_act.eq(in_act), r_bank.eq(host_bank)]
        info = n | (descriptor.words(hw) << 8) | (REGMAP_VERSION << 16)
        regs = {REG_STATUS: Cat(busy, seq.done), REG_CYCLES: seq.cycles, REG_INFO: Const(info, 32),
                REG_PASS: seq.layer, REG_WEIGHT_DEPTH: Const(hw.weight_depth, 32),
                REG_ACT_DEPTH: Const(hw.act_depth, 32), REG_BIAS_DEPTH: Const(hw.bias_depth, 32),
                REG_MAX_PASSES: Const(hw.max_passes, 32), REG_IRQ_ENABLE: irq_enable}
        with m.Switch(self.addr):
            for a, v in regs.items():
                with m.Case(a):
                    m.d.sync += r_reg.eq(v)
            with m.Default():
                m.d.sync += r_reg.eq(0)
        act_word = Signal(signed(WORD_BITS))
        m.d.comb += act_word.eq(banks[r_bank] if n > 1 else act_rd[0].data)
        m.d.comb += [self.r_data.eq(Mux(r_act, act_word.as_signed(), r_reg)), self.irq.eq(seq.done & irq_enable)]
        return m
