"""The verification of the RTL against export's golden model: run a bundle's compiled program
on one of the simulators of the array and compare every output code.

Owns: `verify` (the report `edgeflight rtl verify` prints: vectors, mismatches, cycles per
inference against the compiler's prediction, utilization, simulation speed), the choice of
simulator (`SIMULATORS`) and the default reference (`golden_reference`).
Must not: import torch; simulate by itself (that is `hdl.sim` and `hdl.verilator`, which never
import this module); have a reference of its own (the golden model is export.golden).
"""

from __future__ import annotations

import numpy as np

from export.golden import GoldenModel
from hdl import verilator
from hdl.program import Program
from hdl.sim import simulate
from uav.errors import InputError

SIMULATORS = ("amaranth", "verilator")


def golden_reference(bundle):
    """The reference outputs: export.golden.GoldenModel(bundle).run_codes."""
    return GoldenModel(bundle).run_codes


def verify(bundle, program: Program, inputs, reference=None, vcd: str | None = None, progress=None,
           simulator: str = "amaranth", build_dir=None) -> dict:
    """Simulate `inputs` on the RTL and compare every output code with the reference
    (default: the golden model). Returns the report `edgeflight rtl verify` prints.
    simulator: 'amaranth' (Amaranth's Python simulator) or 'verilator' (the generated Verilog).
    build_dir: an `rtl build` folder: Verilator runs that generic array, the program loaded
    over its AXI4-Lite slave (program must be compiled for the build's sizes); the Amaranth
    simulator runs the same sizes with the program's images in the memories."""
    if simulator not in SIMULATORS:
        raise InputError(f"simulator must be one of {', '.join(SIMULATORS)}, got {simulator!r}")
    ref = reference or golden_reference(bundle)
    if simulator == "verilator":
        if vcd:
            raise InputError("--vcd needs the amaranth simulator")
        res = verilator.simulate(program, inputs, build_dir=build_dir)
        if progress is not None:
            progress(len(res.cycles))
    else:
        res = simulate(program, inputs, vcd=vcd, progress=progress)
    want = ref(inputs)
    mismatches = 0
    first_bad = None
    for name in program.outputs:
        got, exp = np.asarray(res.outputs[name]), np.asarray(want[name])
        bad = got != exp
        mismatches += int(np.count_nonzero(bad))
        if first_bad is None and bad.any():
            b = int(np.argwhere(bad)[0][0])
            first_bad = {"output": name, "vector": b, "rtl": got[b].reshape(-1).tolist()[:8],
                         "golden": exp[b].reshape(-1).tolist()[:8]}
    cycles = sorted(set(res.cycles))
    per_inf = res.cycles[0] if len(cycles) == 1 else float(np.mean(res.cycles))
    batch = len(res.cycles)
    return {
        "bundle": program.bundle_name,
        "lanes": program.lanes,
        "vectors": batch,
        "outputs_compared": int(sum(np.asarray(want[n]).size for n in program.outputs)),
        "mismatches": mismatches,
        "first_mismatch": first_bad,
        "cycles_per_inference": per_inf,
        "cycles_constant": len(cycles) == 1,
        "predicted_cycles": program.predicted_cycles,
        "cycles_match_prediction": cycles == [program.predicted_cycles],
        "ideal_cycles": program.ideal_cycles,
        "utilization": program.ideal_cycles / per_inf if per_inf else float("nan"),
        "macs": program.macs,
        "sim_cycles": res.sim_cycles,
        "sim_wall_s": res.wall_s,
        "sim_cycles_per_s": res.sim_cycles_per_s,
        "simulator": "amaranth-pysim" if simulator == "amaranth" else "verilator",
        "run_cycles_per_s": (res.run_cycles / res.run_wall_s if res.run_cycles and res.run_wall_s else None),
        "run_cycles_per_cpu_s": (res.run_cycles / res.run_cpu_s if res.run_cycles and res.run_cpu_s else None),
        "layers": program.layer_table(),
    }
