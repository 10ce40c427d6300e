"""The whole accelerator in Amaranth's simulator, driven through the host interface: bit-exact
against export's golden model for dense and conv/maxpool/concat bundles, measured cycles equal
the compiler's prediction, the register map behaves as documented, and a deliberately wrong
rule on either side (hardware image or reference) is detected."""

import numpy as np
import pytest
from amaranth.sim import Simulator

from export.golden import GoldenModel
from hdl import descriptor
from hdl.compiler import compile_bundle
from hdl.params import ArrayConfig
from hdl.sim import host_read_many, host_write, simulate
from hdl.testbundles import random_codes
from hdl.top import ACT_WINDOW, REG_CTRL, REG_CYCLES, REG_INFO, REG_STATUS, REG_WEIGHT_DEPTH, Accelerator
from hdl.verify import verify


@pytest.mark.parametrize("lanes", [1, 4, 8])
def test_dense_bit_exact_and_cycles(small_mlp, lanes):
    prog = compile_bundle(small_mlp, ArrayConfig(lanes=lanes))
    x = {k: np.concatenate([random_codes(small_mlp, 2, 3, kind)[k] for kind in ("random", "max", "min", "zeros")])
         for k in prog.inputs}
    rep = verify(small_mlp, prog, x)
    assert rep["vectors"] == 8 and rep["mismatches"] == 0
    assert rep["cycles_match_prediction"] and rep["cycles_per_inference"] == prog.predicted_cycles


def test_conv_pool_concat_bit_exact_and_cycles(small_planner):
    prog = compile_bundle(small_planner, ArrayConfig(lanes=4))
    assert {op.op for op in prog.layers} == {"conv3d", "maxpool3d", "copy", "dense"}
    x = random_codes(small_planner, 2, seed=9, kind="calib")
    rep = verify(small_planner, prog, x)
    assert rep["mismatches"] == 0 and rep["cycles_match_prediction"]


def test_wrong_rules_are_detected(small_mlp):
    prog = compile_bundle(small_mlp, ArrayConfig(lanes=4))
    x = random_codes(small_mlp, 2, seed=1, kind="calib")
    # a reference with truncating shifts instead of round-half-up
    model = GoldenModel(small_mlp)

    def truncating(inputs):
        import export.golden as g

        real = g.rshift
        try:
            g.rshift = lambda v, n: np.right_shift(np.asarray(v, dtype=np.int64), n)
            return model.run_codes(inputs)
        finally:
            g.rshift = real

    rep = verify(small_mlp, prog, x, reference=truncating)
    assert rep["mismatches"] > 0
    # hardware with a wrong rule: the first layer shifts one bit too far
    bad = compile_bundle(small_mlp, ArrayConfig(lanes=4))
    bad.layers[0].shift += 1
    rep = verify(small_mlp, bad, x)
    assert rep["mismatches"] > 0 and rep["first_mismatch"] is not None
    # and a hardware weight image with one weight negated
    bad = compile_bundle(small_mlp, ArrayConfig(lanes=4))
    lane, addr = np.argwhere(np.abs(bad.weights) > 1000)[0]
    bad.weights[lane, addr] = -bad.weights[lane, addr]
    assert verify(small_mlp, bad, x)["mismatches"] > 0


def test_register_map(small_mlp):
    prog = compile_bundle(small_mlp, ArrayConfig(lanes=4))
    dut = Accelerator(prog)
    sim = Simulator(dut)
    sim.add_clock(1e-8)
    seen = {}

    async def bench(ctx):
        info, status, depth = await host_read_many(ctx, dut, [REG_INFO, REG_STATUS, REG_WEIGHT_DEPTH])
        seen.update(info=info, idle=status, depth=depth)
        # the activation window reads back what was written, sign-extended
        await host_write(ctx, dut, ACT_WINDOW + 5, -3)
        await host_write(ctx, dut, ACT_WINDOW + 6, 32767)
        seen["act"] = await host_read_many(ctx, dut, [ACT_WINDOW + 5, ACT_WINDOW + 6])
        await host_write(ctx, dut, REG_CTRL, 1)
        seen["busy"] = (await host_read_many(ctx, dut, [REG_STATUS]))[0]
        await ctx.tick().until(dut.irq)
        seen["done"], seen["cycles"] = await host_read_many(ctx, dut, [REG_STATUS, REG_CYCLES])
        await ctx.tick()
        seen["cycles_later"] = (await host_read_many(ctx, dut, [REG_CYCLES]))[0]

    sim.add_testbench(bench)
    sim.run()
    words = descriptor.words(prog.hardware)
    assert seen["info"] & 0xFF == 4 and (seen["info"] >> 8) & 0xFF == words and seen["info"] >> 16 == 2
    assert seen["idle"] == 0 and seen["depth"] == prog.weight_depth
    assert seen["act"] == [(-3) & 0xFFFFFFFF, 32767]
    assert seen["busy"] == 1 and seen["done"] == 2
    assert seen["cycles"] == seen["cycles_later"] == prog.predicted_cycles


def test_vcd_written(tmp_path, small_mlp):
    prog = compile_bundle(small_mlp, ArrayConfig(lanes=2))
    path = tmp_path / "wave.vcd"
    res = simulate(prog, random_codes(small_mlp, 1, seed=0), vcd=str(path))
    assert path.stat().st_size > 1000 and res.cycles == [prog.predicted_cycles]
    assert b"$enddefinitions" in path.read_bytes()[:200000]
