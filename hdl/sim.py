"""Cycle-accurate simulation of the accelerator with Amaranth's simulator, driven like the ARM
host drives it: write the input buffer, start, wait for the interrupt, read CYCLES and the
output buffer.

Owns: the host-side driver protocol in simulation, cycle counting, simulation speed, and
`SimResult`, the record every simulator of the array returns (this one and `hdl.verilator`).
Must not: import torch, or compare with the golden model (that is `hdl.verify`, which sits
above both simulators).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from amaranth.sim import Simulator

from hdl.compiler import _int16_codes
from hdl.program import Program
from hdl.top import ACT_WINDOW, REG_CTRL, REG_CYCLES, REG_INFO, Accelerator

CLOCK_PERIOD = 1e-8  # 100 MHz in the waveform (the simulation itself has no notion of speed)


@dataclass
class SimResult:
    outputs: dict  # name -> int16 (B, *shape)
    cycles: list  # CYCLES register after each inference
    sim_cycles: int  # clock cycles simulated in total (host accesses included)
    wall_s: float
    info: int
    run_cycles: int | None = None  # cycles between start and irq only (Verilator harness)
    run_wall_s: float | None = None
    cpu_s: float | None = None  # the simulator process's CPU time (Verilator harness)
    run_cpu_s: float | None = None  # ... over the cycles between start and irq only

    @property
    def sim_cycles_per_s(self) -> float:
        return self.sim_cycles / self.wall_s if self.wall_s > 0 else float("nan")


async def host_write(ctx, dut, addr: int, data: int):
    ctx.set(dut.addr, addr)
    ctx.set(dut.w_data, data & 0xFFFFFFFF)
    ctx.set(dut.w_en, 1)
    await ctx.tick()
    ctx.set(dut.w_en, 0)


async def host_read_many(ctx, dut, addrs) -> list:
    """Pipelined reads: one address per cycle, data one cycle later."""
    out = []
    addrs = list(addrs)
    for i, a in enumerate(addrs + [None]):
        if a is not None:
            ctx.set(dut.addr, a)
            ctx.set(dut.r_en, 1)
        else:
            ctx.set(dut.r_en, 0)
        await ctx.tick()
        if i < len(addrs):
            out.append(ctx.get(dut.r_data))
    return out


def simulate(program: Program, inputs, vcd: str | None = None, progress=None) -> SimResult:
    """Run every vector of `inputs` (name -> int16 codes (B, *shape)) through the RTL."""
    feeds = _int16_codes(program, inputs)
    batch = next(iter(feeds.values())).shape[0]
    dut = Accelerator(program)
    sim = Simulator(dut)
    sim.add_clock(CLOCK_PERIOD)
    out_slots = {name: program.output_slots(name) for name in program.outputs}
    outputs = {name: np.zeros((batch, len(s)), dtype=np.int64) for name, s in out_slots.items()}
    cycles = []
    state = {"ticks": 0, "info": 0}

    async def bench(ctx):
        ticks = 0
        state["info"] = (await host_read_many(ctx, dut, [REG_INFO]))[0]
        ticks += 2
        for b in range(batch):
            for name, x in feeds.items():
                for s, v in zip(program.input_slots(name).tolist(), x[b].reshape(-1).tolist()):
                    await host_write(ctx, dut, ACT_WINDOW + s, v)
                    ticks += 1
            await host_write(ctx, dut, REG_CTRL, 1)
            ticks += 1
            await ctx.tick().until(dut.irq)
            cyc = (await host_read_many(ctx, dut, [REG_CYCLES]))[0]
            cycles.append(int(cyc))
            ticks += cyc + 3  # busy cycles, the cycle that raises irq, the read
            for name, slots in out_slots.items():
                vals = await host_read_many(ctx, dut, [ACT_WINDOW + s for s in slots.tolist()])
                ticks += len(vals) + 1
                v = np.array(vals, dtype=np.int64)
                outputs[name][b] = np.where(v >= 1 << 31, v - (1 << 32), v)
            if progress is not None:
                progress(b + 1)
        state["ticks"] = ticks

    sim.add_testbench(bench)
    t0 = time.perf_counter()
    if vcd:
        with sim.write_vcd(vcd):
            sim.run()
    else:
        sim.run()
    wall = time.perf_counter() - t0
    shaped = {name: v.reshape((batch,) + program.shapes[name]).astype(np.int16) for name, v in outputs.items()}
    return SimResult(shaped, cycles, state["ticks"], wall, state["info"])
