"""The sequencer ("resource allocator"): runs the layer program over the lanes.

Owns: the descriptor memory (one descriptor per pass, `hdl.descriptor`'s layout; written by
the host through `desc_*`, or initialised with a compiled program), the pass-count register,
the 8-level loop nest that generates one step per cycle (read slot, weight address, output
and bias slots, padding coordinates, first/last of each reduction), and the layer FSM with its
cycle counter: IDLE -> SETUP0 (the descriptor memory reads the pass's entry) -> SETUP (the
loop nest loads its initial values) -> RUN (one step per cycle) -> DRAIN (until the pass's
last result is written) -> next pass ... -> FINISH -> IDLE.
Must not: touch the other memories or arithmetic (that is `hdl.array` / `hdl.top`); its
timing is the one `hdl.program.op_cycles` predicts, and a test checks they agree cycle for
cycle. Register widths come from the `Hardware` sizes, never from a particular bundle.
"""

from __future__ import annotations

from amaranth.hdl import Const, Module, Mux, Signal, signed, unsigned
from amaranth.lib import wiring
from amaranth.lib.memory import Memory
from amaranth.lib.wiring import In, Out

from hdl import descriptor
from hdl.descriptor import CHANNELS, DRAIN_BITS
from hdl.params import COUNT_BITS, HOST_DATA_BITS, Hardware
from hdl.postproc import LEAKY_BITS, SHIFT_BITS, Activation
from hdl.program import KER0, LEVELS, Program, loop_channels
from hdl.widths import equals, is_zero

IDLE, SETUP0, SETUP, RUN, DRAIN, FINISH = range(6)  # layer FSM states


def hardware_of(target) -> tuple:
    """(Hardware, Program or None) from a Program (its own sizes) or a Hardware."""
    if isinstance(target, Program):
        return target.hardware, target
    if isinstance(target, Hardware):
        return target, None
    raise TypeError("expected a hdl.program.Program or a hdl.params.Hardware")


class Sequencer(wiring.Component):
    """Step stream and pass configuration for the array.

    In: `start`; host writes of descriptor words (`desc_addr` = pass, `desc_word`, `desc_data`,
    `desc_en`), honoured while idle. The program ends after the pass flagged `last_pass` (or
    after the last descriptor slot).
    Out, per cycle: `valid` (a step is issued), channel values `e`, `wa`, `o`, `b`, `zero`
    (the step reads padding), `zero_lane` (per lane: in a `slide` pass lane l's w coordinate
    is w + off_l), `first`/`last` (reduction boundaries), and the current pass's
    static fields (max_mode, split_log2, reduce_log2, shift, leaky_shift, activation,
    bias_en, slide, rot_write, wcount, the lane offsets `lane_off`), stable from SETUP to one cycle after DRAIN. `busy`,
    `done` (sticky until the next start), `cycles` (cycles since the last start, frozen when done), `layer`.
    """

    def __init__(self, target):
        self.hw, self.program = hardware_of(target)
        hw = self.hw
        self.widths = hw.channel_bits()
        self.layout = descriptor.layout(hw)
        self.words = descriptor.words(hw)
        self.layer_bits = max(1, (hw.max_passes - 1).bit_length())
        lg = descriptor.split_bits(hw)
        sig = {
            "start": In(1),
            "desc_addr": In(self.layer_bits),
            "desc_word": In(max(1, (self.words - 1).bit_length())),
            "desc_data": In(HOST_DATA_BITS),
            "desc_en": In(1),
            "valid": Out(1),
            "zero": Out(1),
            "zero_lane": Out(hw.lanes),
            "slide": Out(1),
            "rot_write": Out(1),
            "wcount": Out(descriptor.wcount_bits(hw)),
            "lane_off": Out(max(1, hw.log2_lanes) * hw.lanes),
            "first": Out(1),
            "last": Out(1),
            "max_mode": Out(1),
            "split_log2": Out(lg),
            "reduce_log2": Out(lg),
            "shift": Out(SHIFT_BITS),
            "leaky_shift": Out(LEAKY_BITS),
            "activation": Out(Activation),
            "bias_en": Out(1),
            "busy": Out(1),
            "done": Out(1),
            "cycles": Out(32),
            "layer": Out(self.layer_bits),
        }
        for ch in ("e", "wa", "o", "b"):
            sig[ch] = Out(signed(self.widths[ch]))
        super().__init__(sig)

    def images(self) -> list:
        """The descriptor memory rows (integers) of the program, or empty."""
        if self.program is None:
            return []
        return [sum(word << (HOST_DATA_BITS * i) for i, word in enumerate(words))
                for words in descriptor.program_words(self.program, self.hw)]

    def elaborate(self, platform):
        m = Module()
        w = self.widths
        layer = Signal(self.layer_bits)
        rows = self.images()
        width = self.words * HOST_DATA_BITS
        m.submodules.desc = mem = Memory(shape=unsigned(width), depth=self.hw.max_passes, init=rows)
        rd = mem.read_port()
        wr = mem.write_port(granularity=HOST_DATA_BITS)

        # --- the descriptor: the memory's read register (address = the pass index, read in
        # SETUP0 only: the new pass's entry appears in SETUP and holds until the next SETUP0;
        # a simulator copies the whole row only then, not every cycle) ----------------------
        state = Signal(3, name="seq_state")  # the layer FSM's state (below)
        m.d.comb += [rd.addr.eq(layer), rd.en.eq(equals(state, SETUP0))]
        fields, pos = {}, 0
        for name, bits, sgn in self.layout:
            raw = rd.data[pos:pos + bits]
            fields[name] = raw.as_signed() if sgn else raw
            pos += bits
        last_idx = [fields[f"last_idx{k}"] for k in range(LEVELS)]
        jump = {ch: [fields[f"jump_{ch}{k}"] for k in range(LEVELS)] for ch in CHANNELS}
        init = {ch: fields[f"init_{ch}"] for ch in CHANNELS}
        dims = [fields[f"dim_{c}"] for c in "dhw"]
        m.d.comb += [self.max_mode.eq(fields["max_mode"]), self.split_log2.eq(fields["split_log2"]),
                     self.reduce_log2.eq(fields["reduce_log2"]), self.shift.eq(fields["shift"]),
                     self.leaky_shift.eq(fields["leaky_shift"]), self.activation.eq(fields["activation"]),
                     self.bias_en.eq(fields["bias_en"]), self.slide.eq(fields["slide"]),
                     self.rot_write.eq(fields["rot_write"]), self.wcount.eq(fields["wcount"])]

        # --- loop nest ------------------------------------------------------------------
        # the counters and channels are loaded in SETUP before they are used: no reset
        idx = [Signal(COUNT_BITS, name=f"idx{k}", reset_less=True) for k in range(LEVELS)]
        val = {ch: Signal(signed(w[ch]), name=f"ch_{ch}", reset_less=True) for ch in CHANNELS}
        at_max = [Signal(name=f"at_max{k}") for k in range(LEVELS)]
        for k in range(LEVELS):
            m.d.comb += at_max[k].eq(idx[k] == last_idx[k])  # both COUNT_BITS wide
        end = Signal()
        m.d.comb += end.eq(sum_all(at_max))
        load = Signal()
        advance = Signal()
        # level k advances when every level inside it is at its last index and it is not
        adv = [Signal(name=f"adv{k}") for k in range(LEVELS)]
        for k in range(LEVELS):
            inner = at_max[k + 1:]
            m.d.comb += adv[k].eq(~at_max[k] & (sum_all(inner) if inner else 1))
        with m.If(load):
            for k in range(LEVELS):
                m.d.sync += idx[k].eq(0)
            for ch in CHANNELS:
                m.d.sync += val[ch].eq(init[ch])
        with m.Elif(advance):
            for k in range(LEVELS):
                with m.If(adv[k]):
                    m.d.sync += idx[k].eq(idx[k] + 1)
                    for ch in CHANNELS:
                        m.d.sync += val[ch].eq(val[ch] + jump[ch][k])
                    for j in range(k + 1, LEVELS):
                        m.d.sync += idx[j].eq(0)

        inside = Signal()
        m.d.comb += inside.eq(sum_all([(val[c] >= 0) & (val[c] < d) for c, d in zip("dhw", dims)]))
        # per lane: d and h as above; w + l in a slide pass (lane l takes the position w + l)
        inside_dh = Signal()
        m.d.comb += inside_dh.eq(sum_all([(val[c] >= 0) & (val[c] < d) for c, d in zip("dh", dims[:2])]))
        # lane l's offset from e (and from w in a slide pass): a descriptor field per lane (the
        # compiler's hdl.program.lane_offsets), stable while the pass runs and drains
        n, lgo = self.hw.lanes, descriptor.offset_bits(self.hw)
        for lane in range(n):
            off = fields[f"off{lane}"]
            m.d.comb += self.lane_off[lane * lgo:(lane + 1) * lgo].eq(off)
            wl = Signal(signed(len(val["w"]) + 1), name=f"w_lane{lane}")
            in_w = Signal(name=f"in_w{lane}")
            m.d.comb += [wl.eq(val["w"] + off), in_w.eq((wl >= 0) & (wl < dims[2])),
                         self.zero_lane[lane].eq(fields["pad_check"] & ~Mux(fields["slide"], inside_dh & in_w, inside))]
        m.d.comb += [
            self.e.eq(val["e"]), self.wa.eq(val["wa"]), self.o.eq(val["o"]), self.b.eq(val["b"]),
            self.zero.eq(fields["pad_check"] & ~inside),
            self.first.eq(sum_all([is_zero(idx[k]) for k in range(KER0, LEVELS)])),
            self.last.eq(sum_all(at_max[KER0:])),
        ]

        # --- layer FSM and cycle counter -------------------------------------------------
        count = Signal(DRAIN_BITS, reset_less=True)  # loaded when RUN ends
        cycles = Signal(32)
        done = Signal()
        m.d.comb += [self.layer.eq(layer), self.cycles.eq(cycles), self.done.eq(done)]
        # states as constants of one register; the last one takes the case's `default`, so
        # every value of the register is covered
        # the combinational outputs decode the state outside the case (a comb signal assigned
        # in some cases only would leave the generated `case` incomplete)
        m.d.comb += [self.busy.eq(~is_zero(state)), load.eq(equals(state, SETUP)), self.valid.eq(equals(state, RUN)),
                     advance.eq(equals(state, RUN))]
        last_pass = Signal()
        m.d.comb += last_pass.eq(fields["last_pass"] | equals(layer, self.hw.max_passes - 1))
        with m.Switch(state):
            with m.Case(IDLE):
                with m.If(self.start):
                    m.d.sync += [layer.eq(0), cycles.eq(0), done.eq(0), state.eq(SETUP0)]
            with m.Case(SETUP0):
                m.d.sync += [cycles.eq(cycles + 1), state.eq(SETUP)]
            with m.Case(SETUP):
                m.d.sync += [cycles.eq(cycles + 1), state.eq(RUN)]
            with m.Case(RUN):
                m.d.sync += cycles.eq(cycles + 1)
                with m.If(end):
                    m.d.sync += [count.eq(fields["drain"]), state.eq(DRAIN)]
            with m.Case(DRAIN):
                m.d.sync += [cycles.eq(cycles + 1), count.eq(count - 1)]
                with m.If(is_zero(count)):
                    with m.If(last_pass):
                        m.d.sync += state.eq(FINISH)
                    with m.Else():
                        m.d.sync += [layer.eq(layer + 1), state.eq(SETUP0)]
            with m.Default():  # FINISH
                # layer and count hold: assigned here so that every case drives them (a case
                # without the assignment would leave the generated `case` incomplete)
                m.d.sync += [cycles.eq(cycles + 1), done.eq(1), state.eq(IDLE), layer.eq(layer), count.eq(count)]

        # --- host writes (idle only) -----------------------------------------------------
        idle = is_zero(state)
        m.d.comb += [wr.addr.eq(self.desc_addr), wr.data.eq(self.desc_data.replicate(self.words))]
        # word enables as one decoder (1 << desc_word; word numbers past the row enable none):
        # the same bits as desc_word == i for each i, in one shift instead of one compare per word
        onehot = Signal(self.words, name="desc_word_en")
        m.d.comb += [onehot.eq((Const(1, 1) << self.desc_word)[:self.words]),
                     wr.en.eq(Mux(idle & self.desc_en, onehot, 0))]
        return m


def sum_all(bits):
    """AND of a list of 1-bit values."""
    out = bits[0] if bits else 1
    for b in bits[1:]:
        out = out & b
    return out


def sequencer_reference(program: Program) -> list:
    """The step stream the sequencer should issue, per layer (from the compiler's strides)."""
    return [loop_channels(op) for op in program.layers]
