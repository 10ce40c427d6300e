"""cocotb test module (run by test_axi_cocotb.py, not collected by pytest): the Verilated
generic array driven only through its AXI4-Lite slave by cocotbext-axi's AxiLiteMaster.

Reads the case file named by EDGEFLIGHT_AXI_CASE (JSON: the build's sizes, the program's load
writes, input/output slots, input codes, golden outputs, predicted cycles), then checks the
read-only size registers, loads the program (weights, biases, descriptors), runs every
vector waiting for the interrupt, and compares CYCLES and every output with the golden model;
then that IRQ_ENABLE masks the interrupt and STATUS still reports done.
"""

import json
import os

import cocotb
from cocotb.clock import Clock
from cocotb.triggers import ClockCycles, RisingEdge
from cocotbext.axi import AxiLiteBus, AxiLiteMaster

REG = {"CTRL": 0, "STATUS": 1, "CYCLES": 2, "INFO": 3, "WEIGHT_DEPTH": 6, "ACT_DEPTH": 7, "BIAS_DEPTH": 8,
       "MAX_PASSES": 9, "IRQ_ENABLE": 10}
ACT_WINDOW = 0x100000


async def read(axi, word: int) -> int:
    return int.from_bytes((await axi.read(word * 4, 4)).data, "little")


async def write(axi, word: int, value: int):
    await axi.write(word * 4, (value & 0xFFFFFFFF).to_bytes(4, "little"))


def signed16(v: int) -> int:
    v &= 0xFFFFFFFF
    return v - (1 << 32) if v >= 1 << 31 else v


@cocotb.test(timeout_time=5, timeout_unit="ms")  # 500k cycles: a hang fails, not waits
async def run_program_over_axi(dut):
    case = json.loads(open(os.environ["EDGEFLIGHT_AXI_CASE"]).read())
    cocotb.start_soon(Clock(dut.clk, 10, unit="ns").start())
    dut.rst.value = 1
    await ClockCycles(dut.clk, 3)
    dut.rst.value = 0
    axi = AxiLiteMaster(AxiLiteBus.from_prefix(dut, "s_axil"), dut.clk, dut.rst)
    await ClockCycles(dut.clk, 2)

    hw = case["hardware"]
    assert await read(axi, REG["INFO"]) & 0xFF == hw["lanes"]
    for name, key in (("WEIGHT_DEPTH", "weight_depth"), ("ACT_DEPTH", "act_depth"), ("BIAS_DEPTH", "bias_depth"),
                      ("MAX_PASSES", "max_passes")):
        assert await read(axi, REG[name]) == hw[key], name
    assert await read(axi, REG["STATUS"]) == 0
    assert await read(axi, REG["IRQ_ENABLE"]) == 1

    for addr, data in case["writes"]:
        await write(axi, addr, data)
    dut._log.info("loaded %d words", len(case["writes"]))

    for k, vector in enumerate(case["inputs"]):
        for slot, v in zip(case["input_slots"], vector):
            await write(axi, ACT_WINDOW + slot, v)
        await write(axi, REG["CTRL"], 1)
        if not dut.irq.value:
            await RisingEdge(dut.irq)
        assert await read(axi, REG["STATUS"]) == 2  # done, not busy
        assert await read(axi, REG["CYCLES"]) == case["predicted_cycles"]
        got = [signed16(await read(axi, ACT_WINDOW + s)) for s in case["output_slots"]]
        assert got == case["golden"][k], (k, got, case["golden"][k])

    # the interrupt is masked by IRQ_ENABLE; STATUS still says done
    await write(axi, REG["IRQ_ENABLE"], 0)
    await write(axi, REG["CTRL"], 1)
    await ClockCycles(dut.clk, case["predicted_cycles"] + 20)
    assert not dut.irq.value
    assert await read(axi, REG["STATUS"]) == 2
    await write(axi, REG["IRQ_ENABLE"], 1)
    await ClockCycles(dut.clk, 2)
    assert dut.irq.value
