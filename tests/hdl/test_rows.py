"""Lanes over (output channel, output position) pairs on multi-channel maps (the planner's
wave step in small, `hdl.rows`): a conv whose output rows fit the lanes takes G = N // OW
output channels times the OW positions of a row per step (`slide` with `seg` = OW), its
output in the row layout that the next convs and the residual add read. Bit-exact against
the golden model in the numpy model of the program (every lane count) and in the RTL
(Amaranth simulation, cycles = predicted)."""

import numpy as np
import pytest

from export.golden import GoldenModel
from hdl.compiler import compile_bundle
from hdl.params import ArrayConfig
from hdl.program_model import execute
from hdl.rows import channel_steps, rows_steps
from hdl.testbundles import random_codes, random_rows_bundle
from hdl.verify import verify

ROWS16 = {"enc", "fu", "a", "b", "c", "rd", "rf"}  # d (one channel) slides over its row layout input


@pytest.mark.parametrize("lanes", [1, 2, 4, 8, 16, 32, 64])
def test_numpy_model_bit_exact(lanes):
    bundle = random_rows_bundle(seed=1)
    prog = compile_bundle(bundle, ArrayConfig(lanes=lanes))
    rows = {op.name.split("[")[0] for op in prog.layers if op.seg}
    assert rows == {1: set(), 2: set(), 4: set(), 8: {"enc", "fu"}}.get(lanes, ROWS16)
    for kind in ("random", "max", "min", "calib"):
        x = random_codes(bundle, 4, seed=lanes, kind=kind)
        got, want = execute(prog, x), GoldenModel(bundle).run_codes(x)
        assert all(np.array_equal(got[k], want[k]) for k in want), kind


def test_rows_schedule_steps_and_layout():
    bundle = random_rows_bundle(seed=1)  # grid 3 x 4 x 5: rows of 5, G = 3 channels at 16 lanes
    prog = compile_bundle(bundle, ArrayConfig(lanes=16))
    a = next(op for op in prog.layers if op.name == "a")  # 3 -> 5 channels, 3^3, padding 1
    assert (a.seg, a.wcount, a.slide, a.rot_write) == (5, 15, True, True)
    assert a.steps == rows_steps(16, (5, 3, 4, 5), 27, 3) == 3 * 4 * 2 * 27 * 3
    assert a.steps * 2 < channel_steps(16, (5, 3, 4, 5), 27, 3)
    lay = prog.values["a_relu"]
    assert lay.rows and lay.st == (4 * 6 * 5, 6 * 5, 1, 5)  # Cp = roundup(5, 3) = 6
    # the global pool reads a channels-last map: the conv before it stays output-channel parallel
    assert not prog.values["e_relu"].rows and prog.values["e_relu"].cs == 16


def test_add_inputs_share_one_layout():
    # W = 5 does not fit 4 lanes: no rows anywhere, and at 16 both add inputs are row maps
    for lanes, want in ((4, False), (16, True)):
        prog = compile_bundle(random_rows_bundle(seed=2), ArrayConfig(lanes=lanes))
        assert prog.values["rd"].rows == prog.values["rf"].rows == prog.values["sum_relu"].rows == want


def test_remainder_passes():
    # rows of 2 at 4 lanes (G = 2): a (2 -> 9 channels, 3^3, padding 1) gives its 9th channel
    # a pass of its own whose lane pairs take the kernel's w offsets (0, 1), (2, -), b (9 -> 5,
    # 1^3) its 5th one whose lane pairs take input channels (0, 1), (2, 3), ...
    bundle = random_rows_bundle(grid=(2, 2, 2), channels=(2, 9, 5, 2), seed=3)
    prog = compile_bundle(bundle, ArrayConfig(lanes=4))
    a, b = (next(op for op in prog.layers if op.name == f"{k}[rem]") for k in "ab")
    assert (a.reduce_log2, a.wcount, a.counts[6], list(a.lane_off)) == (1, 2, 2, [0, 1, 1, 2])
    assert (b.reduce_log2, b.wcount, b.counts[7], list(b.lane_off)) == (1, 2, 5, [0, 2, 1, 3])
    x = random_codes(bundle, 4, seed=2, kind="random")
    got, want = execute(prog, x), GoldenModel(bundle).run_codes(x)
    assert all(np.array_equal(got[k], want[k]) for k in want)
    # a build with fewer descriptor slots gets the program without remainder passes
    plain = compile_bundle(bundle, ArrayConfig(lanes=4, max_passes=len(prog.layers) - 1))
    assert not any(op.lane_off for op in plain.layers) and len(plain.layers) < len(prog.layers)
    assert plain.predicted_cycles > prog.predicted_cycles


@pytest.mark.parametrize("lanes,channels", [(4, (2, 5, 2, 2)), (4, (2, 9, 5, 2)),
                                            pytest.param(8, (2, 5, 2, 2), marks=pytest.mark.slow)])
def test_rtl_bit_exact_and_cycles(lanes, channels):
    bundle = random_rows_bundle(grid=(2, 2, 2), channels=channels, seed=3)
    prog = compile_bundle(bundle, ArrayConfig(lanes=lanes))
    assert {"a", "b", "rd", "rf"} <= {op.name for op in prog.layers if op.seg}
    x = {k: np.concatenate([random_codes(bundle, 1, 5, kind)[k] for kind in ("calib", "max", "min")])
         for k in prog.inputs}
    rep = verify(bundle, prog, x)
    assert rep["mismatches"] == 0 and rep["cycles_match_prediction"]
