"""The compiler: its numpy model of the compiled program is bit-exact with the golden model for
dense and conv networks at every lane count, the cycle prediction is the documented formula,
and bundles that do not fit are refused with one line naming the limit."""

import numpy as np
import pytest

from export.golden import GoldenModel
from hdl.compiler import compile_bundle
from hdl.params import ArrayConfig
from hdl.program import loop_channels, op_cycles
from hdl.program_model import execute
from hdl.testbundles import random_codes, random_mlp_bundle, random_planner_bundle
from uav.errors import InputError


@pytest.mark.parametrize("lanes", [1, 2, 4, 8, 16, 64])
@pytest.mark.parametrize("kind", ["random", "max", "min", "zeros", "calib"])
def test_compiled_program_matches_golden(actor, small_planner, lanes, kind):
    for bundle in (actor, small_planner):
        prog = compile_bundle(bundle, ArrayConfig(lanes=lanes))
        x = random_codes(bundle, 6, seed=lanes, kind=kind)
        got, want = execute(prog, x), GoldenModel(bundle).run_codes(x)
        for name in want:
            assert np.array_equal(got[name], want[name]), (bundle.name, lanes, kind)


def test_padded_conv_and_relu_variants_match_golden():
    for seed, grid, pad in ((1, 6, 1), (2, 8, 0)):
        b = random_planner_bundle(grid=grid, channels=(3, 5), fc=7, actions=4, seed=seed, padding2=pad)
        for lanes in (1, 4, 8):
            prog = compile_bundle(b, ArrayConfig(lanes=lanes))
            x = random_codes(b, 4, seed=seed, kind="calib")
            assert np.array_equal(execute(prog, x)["q"], GoldenModel(b).run_codes(x)["q"])
    b = random_mlp_bundle((10, 33, 17, 3), "relu", seed=5)
    prog = compile_bundle(b, ArrayConfig(lanes=8))
    x = random_codes(b, 8, seed=5)
    out = b.outputs[0]["name"]
    assert np.array_equal(execute(prog, x)[out], GoldenModel(b).run_codes(x)[out])


def test_actor_schedule_and_prediction(actor):
    prog = compile_bundle(actor, ArrayConfig(lanes=16))
    table = {row["name"]: row for row in prog.layer_table()}
    # 36 -> 64 -> 128 -> 128 -> 4: output-parallel where M >= N, split 4 for the 4 outputs
    assert [table[f"fc{i}"]["split"] for i in range(4)] == [1, 1, 1, 4]
    assert [table[f"fc{i}"]["steps"] for i in range(4)] == [36 * 4, 64 * 8, 128 * 8, 32]
    assert prog.ideal_cycles == 27392 / 16
    assert prog.predicted_cycles == sum(op_cycles(op.steps, op.reduce_log2) for op in prog.layers) + 1
    assert prog.ideal_cycles / prog.predicted_cycles >= 0.95


def test_loop_nest_jumps_reproduce_strides(small_planner):
    prog = compile_bundle(small_planner, ArrayConfig(lanes=4))
    for op in prog.layers:
        ch = loop_channels(op)
        # walk the nest the way the hardware does: add jump[k] of the advancing level
        idx = [0] * 8
        vals = dict(op.init)
        for step in range(op.steps):
            for c in ("e", "wa", "o", "b", "d"):
                assert vals[c] == ch[c][step]
            if step == op.steps - 1:
                break
            k = max(i for i in range(8) if idx[i] < op.counts[i] - 1)
            idx[k] += 1
            for i in range(k + 1, 8):
                idx[i] = 0
            for c in vals:
                vals[c] += op.jumps[c][k]


@pytest.mark.parametrize("cfg,needle", [
    (dict(lanes=16, act_depth=128), "activation memory depth 128"),
    (dict(lanes=16, weight_depth=1000), "weight memory depth 1000"),
    (dict(lanes=16, bias_depth=64), "bias memory depth 64"),
    (dict(lanes=16, max_fan_in=64), "supported fan-in 64"),
])
def test_refusals_name_the_limit(actor, cfg, needle):
    with pytest.raises(InputError, match=needle) as err:
        compile_bundle(actor, ArrayConfig(**cfg))
    assert "\n" not in str(err.value)


def test_bad_configs_are_refused():
    with pytest.raises(InputError, match="power of two"):
        ArrayConfig(lanes=3)
    with pytest.raises(InputError, match="power of two"):
        ArrayConfig(lanes=128)
    with pytest.raises(InputError, match="max_fan_in"):
        ArrayConfig(max_fan_in=100)


def test_accumulator_width_bound():
    cfg = ArrayConfig(max_fan_in=1 << 15)
    k = cfg.max_fan_in
    assert cfg.acc_bits == 48
    assert k * 2**30 + 2**31 < 2 ** (cfg.acc_bits - 1)  # no exact sum can overflow
    assert ArrayConfig(max_fan_in=1).acc_bits == 33
