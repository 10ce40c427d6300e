"""Output positions over the lanes on 1-channel maps (the planner's wave propagation in small):
compact maps (channel stride 1), a conv with one output channel and a stride-1 pool take an
output row on the lanes (`slide`: lane l reads slot e + l, writes slot o + l), with a
per-lane padding check; where a row does not fit the lanes one lane does the work; a conv
from a multi-channel map to one channel takes the input channels on the lanes. Bit-exact
against the golden model in the numpy model of the program (every lane count) and in the RTL
(Amaranth simulation, cycles = predicted)."""

import numpy as np
import pytest

from export.golden import GoldenModel
from hdl.compiler import compile_bundle
from hdl.params import ArrayConfig
from hdl.program_model import execute
from hdl.testbundles import random_codes, random_wave_bundle
from hdl.verify import verify


@pytest.mark.parametrize("lanes", [1, 2, 4, 8, 16, 64])
def test_numpy_model_bit_exact(lanes):
    bundle = random_wave_bundle(grid=6, seed=1)
    prog = compile_bundle(bundle, ArrayConfig(lanes=lanes))
    slid = {op.name for op in prog.layers if op.slide}
    # rows of 6 (cost, pool, f) and 8 (h, padded) fit 8 lanes or more: f (1 -> 2 channels) takes
    # (channel, position) pairs (hdl.rows), g1 slides over f's row layout
    assert slid == ({"cost", "h", "v", "f", "g1"} if lanes >= 8 else set())
    g1 = next(op for op in prog.layers if op.name == "g1")  # below 8 lanes: 2 channels -> 1 over the lanes, tree sum
    assert g1.reduce_log2 == (lanes.bit_length() - 1 if 1 < lanes < 8 else 0)
    for kind in ("random", "max", "min", "calib"):
        x = random_codes(bundle, 4, seed=lanes, kind=kind)
        got, want = execute(prog, x), GoldenModel(bundle).run_codes(x)
        assert all(np.array_equal(got[k], want[k]) for k in want), kind


def test_positions_over_lanes_cut_cycles():
    bundle = random_wave_bundle(grid=6, seed=1)
    one = {op.name: op.cycles for op in compile_bundle(bundle, ArrayConfig(lanes=4)).layers}
    many = {op.name: op.cycles for op in compile_bundle(bundle, ArrayConfig(lanes=8)).layers}
    assert many["v"] * 5 < one["v"] and many["h"] * 5 < one["h"]  # 6 and 8 positions per step, not 1


@pytest.mark.parametrize("lanes", [8, pytest.param(4, marks=pytest.mark.slow)])
def test_rtl_bit_exact_and_cycles(lanes):
    # N = 8: every pass but the dense one slides; N = 4: the padded conv's rows of 5 do not fit (one lane)
    bundle = random_wave_bundle(grid=3, seed=3)
    prog = compile_bundle(bundle, ArrayConfig(lanes=lanes))
    assert {op.name for op in prog.layers if op.slide} == ({"cost", "h", "v", "f", "g1"} if lanes == 8
                                                           else {"cost", "v", "f", "g1"})
    x = {k: np.concatenate([random_codes(bundle, 1, 5, kind)[k] for kind in ("calib", "max", "min")])
         for k in prog.inputs}
    rep = verify(bundle, prog, x)
    assert rep["mismatches"] == 0 and rep["cycles_match_prediction"]
