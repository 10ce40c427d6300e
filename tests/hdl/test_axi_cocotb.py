"""The AXI4-Lite slave with third-party verification IP: cocotb + cocotbext-axi drive the
generic array's Verilog under Icarus Verilog (or a Verilator new enough for cocotb 2):
weights, biases and the layer program loaded over the bus at run time, bit-exact against
the golden model, cycles equal to the prediction, interrupt on done. A small configuration
(2 lanes, a two-layer dense bundle), in the default test run wherever one of the two
simulators is installed (see `simulator`; the conv, pool and concat passes go over the same
bus in test_build_verify.py's native harness)."""

import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from cocotb_tools.runner import get_results, get_runner

from export.golden import GoldenModel
from hdl import verilator
from hdl.compiler import compile_bundle
from hdl.params import ArrayConfig
from hdl.synth import TOP, write_build
from hdl.testbundles import random_codes
from hdl.top import load_writes

HERE = Path(__file__).resolve().parent


def verilator_version() -> tuple:
    if not verilator.available():
        return (0, 0)
    out = subprocess.run(["verilator", "--version"], capture_output=True, text=True).stdout
    found = re.search(r"Verilator (\d+)\.(\d+)", out)
    return (int(found.group(1)), int(found.group(2))) if found else (0, 0)


def simulator() -> str | None:
    """Icarus Verilog (Debian package `iverilog`, cocotb 2's VPI works with its 11.0), else a
    Verilator new enough for cocotb 2: its Verilator main (share/lib/verilator/verilator.cpp)
    uses the VPI of Verilator 5.036+ (inertial puts, evalNeeded), which an older Verilator
    (Debian 12 ships 5.006) cannot build."""
    if shutil.which("iverilog") and shutil.which("vvp"):
        return "icarus"
    if verilator_version() >= (5, 36):
        return "verilator"
    return None


pytestmark = pytest.mark.skipif(simulator() is None,
                                reason="cocotb 2 needs Icarus Verilog (Debian package iverilog) or Verilator >= "
                                       "5.036 (installed: {}.{:03d})".format(*verilator_version()))


def test_axi_lite_program_load_and_inference(tmp_path, small_mlp):
    prog = compile_bundle(small_mlp, ArrayConfig(lanes=2))
    write_build(prog.hardware, tmp_path / "build")
    x = random_codes(small_mlp, 2, seed=11, kind="calib")
    want = GoldenModel(small_mlp).run_codes(x)
    out = prog.outputs[0]
    islots = np.concatenate([prog.input_slots(n) for n in prog.inputs]).tolist()
    vectors = np.concatenate([x[n].reshape(2, -1) for n in prog.inputs], axis=1).tolist()
    case = {"hardware": prog.hardware.as_dict(), "writes": load_writes(prog, skip_zeros=True),
            "input_slots": islots, "output_slots": prog.output_slots(out).tolist(), "inputs": vectors,
            "golden": want[out].reshape(2, -1).tolist(), "predicted_cycles": prog.predicted_cycles}
    (tmp_path / "case.json").write_text(json.dumps(case))
    sim = simulator()
    runner = get_runner(sim)
    runner.build(sources=[tmp_path / "build" / f"{TOP}.v"], hdl_toplevel=TOP, build_dir=tmp_path / "sim",
                 build_args=["-Wno-fatal"] if sim == "verilator" else [], timescale=("1ns", "1ps"), always=True)
    os.environ["EDGEFLIGHT_AXI_CASE"] = str(tmp_path / "case.json")
    try:
        results = runner.test(hdl_toplevel=TOP, test_module="cocotb_axi_accel", test_dir=HERE,
                              build_dir=tmp_path / "sim", extra_env={"PYTHONPATH": str(HERE)},
                              results_xml=str(tmp_path / "results.xml"))
    finally:
        os.environ.pop("EDGEFLIGHT_AXI_CASE", None)
    tests, fails = get_results(results)
    assert tests == 1 and fails == 0
