"""The sequencer's own testbench: the step stream it issues equals the compiler's loop nest
(read slot, weight address, output/bias slots, padding zeros, first/last), and each pass takes
exactly op_cycles cycles (setup + steps + drain)."""

import numpy as np
from amaranth.sim import Simulator

from hdl.compiler import compile_bundle
from hdl.params import LAYER_SETUP, ArrayConfig
from hdl.program import layer_drain, loop_channels
from hdl.sequencer import Sequencer


def test_step_stream_and_timing(small_planner):
    prog = compile_bundle(small_planner, ArrayConfig(lanes=4))
    dut = Sequencer(prog)
    sim = Simulator(dut)
    sim.add_clock(1e-8)
    seen = []
    timeline = []

    async def bench(ctx):
        ctx.set(dut.start, 1)
        await ctx.tick()
        ctx.set(dut.start, 0)
        for _ in range(prog.predicted_cycles + 5):
            timeline.append((ctx.get(dut.busy), ctx.get(dut.done), ctx.get(dut.layer)))
            if ctx.get(dut.valid):
                seen.append({k: ctx.get(getattr(dut, k)) for k in ("e", "wa", "o", "b", "zero", "first", "last")}
                            | {"layer": ctx.get(dut.layer)})
            await ctx.tick()
        timeline.append((ctx.get(dut.busy), ctx.get(dut.done), ctx.get(dut.cycles)))

    sim.add_testbench(bench)
    sim.run()
    want = []
    for i, op in enumerate(prog.layers):
        ch = loop_channels(op)
        inside = np.ones(op.steps, bool)
        for c, dim in zip("dhw", op.dims):
            inside &= (ch[c] >= 0) & (ch[c] < dim)
        zero = ~inside if op.pad_check else np.zeros(op.steps, bool)
        for s in range(op.steps):
            want.append({"e": int(ch["e"][s]), "wa": int(ch["wa"][s]), "o": int(ch["o"][s]), "b": int(ch["b"][s]),
                         "zero": int(zero[s]), "first": int(ch["first"][s]), "last": int(ch["last"][s]), "layer": i})
    assert len(seen) == len(want)
    assert seen == want
    busy = [t[0] for t in timeline[:-1]]
    assert sum(busy) == prog.predicted_cycles  # busy exactly as long as predicted
    assert timeline[-1][1] == 1 and timeline[-1][2] == prog.predicted_cycles
    # steps of a pass are contiguous; between passes: drain + one setup cycle
    per_layer = [sum(1 for t in timeline[:-1] if t[0] and t[2] == i) for i in range(len(prog.layers))]
    for i, op in enumerate(prog.layers):
        extra = 1 if i == len(prog.layers) - 1 else 0  # FINISH
        assert per_layer[i] == LAYER_SETUP + op.steps + layer_drain(op.reduce_log2) + extra
