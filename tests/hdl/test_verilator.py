"""Both shipped networks (the planner in the slow set) and the row-parallel convs of a small
wave-step network on the generated Verilog under Verilator: one 4-lane generic array sized
for both (`rtl build` defaults), each bundle loaded over the
AXI4-Lite slave by the native harness, 0 mismatches against the golden model and measured
cycles equal to the prediction; plus the Verilator model against Amaranth's simulation on a
small bundle (skipped where verilator/g++ are not installed)."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from artifacts import shipped
from export.bundle import write_bundle
from export.golden import GoldenModel
from hdl import verilator
from hdl.compiler import compile_bundle
from hdl.params import ArrayConfig
from hdl.sim import simulate
from hdl.testbundles import random_codes, random_rows_bundle

pytestmark = pytest.mark.skipif(not verilator.available(), reason="verilator (Debian package) not installed")


def _rtl(*args, env=None):
    return subprocess.run([sys.executable, "-m", "edgeflight_cli.main", "rtl", *args], capture_output=True,
                          text=True, timeout=1800, env=env)


@pytest.mark.parametrize("planner", [False, pytest.param(True, marks=pytest.mark.slow)])
def test_shipped_networks_on_one_build(tmp_path, planner):
    # the shipped planner (40 wave steps: 5e7 cycles at 4 lanes) runs in the slow set; its
    # small configuration, the wave step in small, runs by default
    out = tmp_path / "array"
    proc = _rtl("build", "--lanes", "4", "--out", str(out), "--json")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["lint_ok"] is True
    env = {"EDGEFLIGHT_VERILATOR_CACHE": str(tmp_path / "cache"), "PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}
    # the wave step in small: its convs take (channel, position) pairs at 4 lanes (rows of 2),
    # the partial channel groups on lane pairs (the kernel's w offsets; input channels in rows_ci)
    rows = write_bundle(random_rows_bundle(grid=(2, 2, 2), channels=(2, 5, 2, 2), seed=3), tmp_path / "rows.ef16")
    rows_ci = write_bundle(random_rows_bundle(grid=(2, 2, 2), channels=(2, 9, 5, 2), seed=3), tmp_path / "ci.ef16")
    runs = [(shipped("tracker.ef16"), "6"), (rows, "4"), (rows_ci, "3")]
    runs += [(shipped("planner.ef16"), "1")] if planner else []
    for path, vectors in runs:
        name = Path(path).name
        proc = _rtl("verify", str(path), "--build", str(out), "--sim", "verilator", "--vectors", vectors,
                    "--json", env=env)
        assert proc.returncode == 0, proc.stderr
        rep = json.loads(proc.stdout)
        assert rep["mismatches"] == 0 and rep["cycles_match_prediction"], (name, rep["first_mismatch"])
        assert rep["vectors"] == int(vectors)


@pytest.mark.slow
def test_verilator_matches_amaranth_and_golden(tmp_path, small_planner):
    prog = compile_bundle(small_planner, ArrayConfig(lanes=2))
    x = random_codes(small_planner, 3, seed=5, kind="calib")
    fast = verilator.simulate(prog, x, cache_dir=tmp_path)
    slow = simulate(prog, x)
    want = GoldenModel(small_planner).run_codes(x)
    assert np.array_equal(fast.outputs["q"], slow.outputs["q"])
    assert np.array_equal(fast.outputs["q"], want["q"])
    assert fast.cycles == slow.cycles == [prog.predicted_cycles] * 3
