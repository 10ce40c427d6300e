"""The sequencer ("resource allocator"): runs the layer program over the lanes.

Owns: the program ROM (one descriptor per `LayerOp`, elaborated as constants), the 8-level
loop nest that generates one step per cycle (read slot, weight address, output and bias
slots, padding coordinates, first/last of each reduction), and the layer FSM with its cycle
counter: IDLE -> SETUP0 (the descriptor register takes the layer's ROM entry) -> SETUP (the
loop nest loads its initial values) -> RUN (one step per cycle) -> DRAIN (until the layer's
last result is written) -> next layer ... -> FINISH -> IDLE.
Must not: touch memories or arithmetic (that is `hdl.array` / `hdl.top`); its timing is
the one `hdl.compiler.op_cycles` predicts, and a test checks they agree cycle for cycle.
"""

from __future__ import annotations

from amaranth.hdl import Const, Module, Signal, signed
from amaranth.lib import wiring
from amaranth.lib.wiring import In, Out

from hdl.compiler import CHANNELS, KER0, LEVELS, Program, layer_drain, loop_channels
from hdl.postproc import ACTIVATION_CODES, LEAKY_BITS, SHIFT_BITS, Activation
from hdl.widths import equals, is_zero

IDLE, SETUP0, SETUP, RUN, DRAIN, FINISH = range(6)  # layer FSM states


def _sbits(lo: int, hi: int) -> int:
    """Signed width holding every integer in [lo, hi]."""
    n = 1
    while not (-(1 << (n - 1)) <= lo and hi < (1 << (n - 1))):
        n += 1
    return n


def channel_widths(program: Program) -> dict:
    """Signed register width of each loop-nest channel: enough for every value it takes
    (jumps are added modulo 2^width, which lands on the right value because every step's
    value fits)."""
    lo = {ch: 0 for ch in CHANNELS}
    hi = {ch: 1 for ch in CHANNELS}
    for op in program.layers:
        for ch in CHANNELS:
            v0 = op.init[ch] + sum((c - 1) * s for c, s in zip(op.counts, op.strides[ch]) if s < 0)
            v1 = op.init[ch] + sum((c - 1) * s for c, s in zip(op.counts, op.strides[ch]) if s > 0)
            lo[ch] = min(lo[ch], v0)
            hi[ch] = max(hi[ch], v1)
    widths = {ch: _sbits(lo[ch], hi[ch]) for ch in CHANNELS}
    # the padding compare needs room for the dimension itself
    for ch, i in (("d", 0), ("h", 1), ("w", 2)):
        dmax = max(op.dims[i] for op in program.layers)
        widths[ch] = max(widths[ch], _sbits(0, dmax))
    return widths


class Sequencer(wiring.Component):
    """Step stream and layer configuration for the array.

    Out, per cycle: `valid` (a step is issued), channel values `e`, `wa`, `o`, `b`,
    `zero` (the step reads padding), `first`/`last` (reduction boundaries), and the current
    layer's static fields (max_mode, split_log2, reduce_log2, shift, leaky_shift,
    activation, bias_en), registered, stable from SETUP to one cycle after DRAIN. `busy`, `done` (sticky
    until the next start), `cycles` (cycles since the last start, frozen when done), `layer`.
    """

    def __init__(self, program: Program):
        self.program = program
        self.widths = channel_widths(program)
        n_layers = len(program.layers)
        self.count_bits = max(1, max(max(c - 1 for c in op.counts) for op in program.layers).bit_length())
        self.layer_bits = max(1, (n_layers - 1).bit_length())
        lg = max(1, program.config.log2_lanes.bit_length())
        sig = {
            "start": In(1),
            "valid": Out(1),
            "zero": Out(1),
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

    def elaborate(self, platform):
        m = Module()
        prog = self.program
        ops = prog.layers
        w = self.widths
        layer = Signal(self.layer_bits)

        # --- program ROM (constants selected by the layer index), registered ----------
        # The ROM is combinational in `layer`; every field is registered once (the descriptor
        # register), so the wide constant decode is off the loop nest's critical path. SETUP0
        # is the cycle in which the register takes the new layer's descriptor.
        last_idx = [Signal(self.count_bits, name=f"last_idx{k}") for k in range(LEVELS)]
        jump = {ch: [Signal(signed(w[ch]), name=f"jump_{ch}{k}") for k in range(LEVELS)] for ch in CHANNELS}
        init = {ch: Signal(signed(w[ch]), name=f"init_{ch}") for ch in CHANNELS}
        dims = [Signal(signed(w[c]), name=f"dim_{c}") for c in "dhw"]
        pad_check = Signal()
        drain = Signal(8)
        fields = (last_idx + [j for ch in CHANNELS for j in jump[ch]] + [init[ch] for ch in CHANNELS] + dims
                  + [pad_check, drain, self.max_mode, self.split_log2, self.reduce_log2, self.shift,
                     self.leaky_shift, self.activation, self.bias_en])
        rom = {id(f): Signal(f.shape(), name=f"rom{i}") for i, f in enumerate(fields)}
        for f in fields:
            m.d.sync += f.eq(rom[id(f)])

        def put(f, value):
            return rom[id(f)].eq(value)

        with m.Switch(layer):
            # every value of `layer` gets a case (the last pass repeated): a fully covered case
            for i in range(1 << self.layer_bits):
                op = ops[min(i, len(ops) - 1)]
                with m.Case(i):
                    for k in range(LEVELS):
                        m.d.comb += put(last_idx[k], op.counts[k] - 1)
                        for ch in CHANNELS:
                            m.d.comb += put(jump[ch][k], Const(op.jumps[ch][k], signed(w[ch])))
                    for ch in CHANNELS:
                        m.d.comb += put(init[ch], Const(op.init[ch], signed(w[ch])))
                    for c, dim in zip(dims, op.dims):
                        m.d.comb += put(c, dim)
                    m.d.comb += [
                        put(pad_check, op.pad_check),
                        put(drain, layer_drain(op.reduce_log2) - 1),
                        put(self.max_mode, op.max_mode),
                        put(self.split_log2, op.split_log2),
                        put(self.reduce_log2, op.reduce_log2),
                        put(self.shift, op.shift),
                        put(self.leaky_shift, op.leaky_shift),
                        put(self.activation, ACTIVATION_CODES[op.activation]),
                        put(self.bias_en, op.bias_en),
                    ]

        # --- loop nest ------------------------------------------------------------------
        idx = [Signal(self.count_bits, name=f"idx{k}") for k in range(LEVELS)]
        val = {ch: Signal(signed(w[ch]), name=f"ch_{ch}") for ch in CHANNELS}
        at_max = [Signal(name=f"at_max{k}") for k in range(LEVELS)]
        for k in range(LEVELS):
            m.d.comb += at_max[k].eq(idx[k] == last_idx[k])  # both count_bits wide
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
        m.d.comb += [
            self.e.eq(val["e"]), self.wa.eq(val["wa"]), self.o.eq(val["o"]), self.b.eq(val["b"]),
            self.zero.eq(pad_check & ~inside),
            self.first.eq(sum_all([is_zero(idx[k]) for k in range(KER0, LEVELS)])),
            self.last.eq(sum_all(at_max[KER0:])),
        ]

        # --- layer FSM and cycle counter -------------------------------------------------
        count = Signal(8)
        cycles = Signal(32)
        done = Signal()
        m.d.comb += [self.layer.eq(layer), self.cycles.eq(cycles), self.done.eq(done)]
        # states as constants of one register; the last one takes the case's `default`, so
        # every value of the register is covered
        state = Signal(3, name="seq_state")
        # the combinational outputs decode the state outside the case (a comb signal assigned
        # in some cases only would leave the generated `case` incomplete)
        m.d.comb += [self.busy.eq(~is_zero(state)), load.eq(equals(state, SETUP)), self.valid.eq(equals(state, RUN)),
                     advance.eq(equals(state, RUN))]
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
                    m.d.sync += [count.eq(drain), state.eq(DRAIN)]
            with m.Case(DRAIN):
                m.d.sync += [cycles.eq(cycles + 1), count.eq(count - 1)]
                with m.If(is_zero(count)):
                    with m.If(equals(layer, len(ops) - 1)):
                        m.d.sync += state.eq(FINISH)
                    with m.Else():
                        m.d.sync += [layer.eq(layer + 1), state.eq(SETUP0)]
            with m.Default():  # FINISH
                # layer and count hold: assigned here so that every case drives them (a case
                # without the assignment would leave the generated `case` incomplete)
                m.d.sync += [cycles.eq(cycles + 1), done.eq(1), state.eq(IDLE), layer.eq(layer), count.eq(count)]
        return m


def sum_all(bits):
    """AND of a list of 1-bit values."""
    out = Const(1, 1)
    for b in bits:
        out = out & b
    return out


def sequencer_reference(program: Program) -> list:
    """The step stream the sequencer should issue, per layer (from the compiler's strides)."""
    return [loop_channels(op) for op in program.layers]
