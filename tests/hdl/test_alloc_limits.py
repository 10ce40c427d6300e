"""Activation-buffer reuse and the compiler's work bounds: values whose live ranges overlap
never share a slot, the shipped planner needs far fewer slots than one per value, and the
result is still bit-exact; bundles whose shapes imply more slots, weight words or cycles
than the array addresses are refused in one line before any layout is built; `rtl verify`
refuses a vector count past the limit and an input file with 0 rows."""

import subprocess
import sys

import numpy as np
import pytest

from artifacts import shipped
from export.bundle import read_bundle, write_bundle
from export.golden import GoldenModel
from hdl.compiler import compile_bundle
from hdl.limits import ACT_SLOTS_LIMIT
from hdl.params import ArrayConfig
from hdl.program_model import execute
from hdl.testbundles import random_codes, random_planner_bundle, random_residual_bundle
from uav.errors import InputError


def _overlaps(prog):
    """Pairs of root values that are live at the same pass and share a slot."""
    rng = prog.meta["live"]
    roots = [v for v in prog.values.values() if v.alias_of is None and v.name in rng]
    bad = []
    for i, a in enumerate(roots):
        for b in roots[i + 1:]:
            (a0, a1), (b0, b1) = rng[a.name], rng[b.name]
            if a0 <= b1 and b0 <= a1 and a.base < b.base + b.nslots and b.base < a.base + a.nslots:
                bad.append((a.name, b.name))
    return bad


@pytest.mark.parametrize("lanes", [1, 4, 16])
def test_reuse_keeps_live_values_apart_and_bit_exact(lanes):
    for bundle in (random_planner_bundle(grid=6, channels=(3, 5), fc=7, actions=4, seed=3),
                   random_residual_bundle(seed=1)):
        prog = compile_bundle(bundle, ArrayConfig(lanes=lanes))
        assert _overlaps(prog) == []
        x = random_codes(bundle, 3, seed=lanes, kind="calib")
        got, want = execute(prog, x), GoldenModel(bundle).run_codes(x)
        for name in want:
            assert np.array_equal(got[name], want[name])


def test_shipped_planner_reuses_slots():
    bundle = read_bundle(shipped("planner.ef16"))
    prog = compile_bundle(bundle, ArrayConfig(lanes=16))
    one_each = sum(v.nslots for v in prog.values.values() if v.alias_of is None)
    assert prog.meta["act_used"] == max(v.base + v.nslots for v in prog.values.values())
    assert prog.meta["act_used"] < 0.75 * one_each  # slots are reused (the 1-channel maps are compact)
    assert _overlaps(prog) == []


def test_value_past_the_slot_limit_is_refused_before_layout():
    # conv1's output: 2 channels (channel stride 16 at 16 lanes) over 42^3 positions
    bundle = random_planner_bundle(grid=44, channels=(2, 4), fc=4, actions=3, seed=0, calib=2)
    with pytest.raises(InputError, match=f"more than the {ACT_SLOTS_LIMIT}") as err:
        compile_bundle(bundle, ArrayConfig(lanes=16))
    assert "\n" not in str(err.value)
    compile_bundle(bundle, ArrayConfig(lanes=2, max_fan_in=1 << 16))  # stride 2: within the limit


def _rtl(*args):
    return subprocess.run([sys.executable, "-m", "edgeflight_cli.main", "rtl", *args], capture_output=True,
                          text=True, timeout=300)


def test_verify_refuses_huge_vector_counts_and_empty_inputs(tmp_path, small_mlp):
    path = write_bundle(small_mlp, tmp_path / "small.ef16")
    proc = _rtl("verify", str(path), "--lanes", "2", "-k", str(10**11))
    assert proc.returncode == 2
    assert proc.stderr.strip().startswith("error:") and "--vectors" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    np.save(tmp_path / "empty.npy", np.zeros((0, small_mlp.inputs[0]["shape"][0])))
    proc = _rtl("verify", str(path), "--lanes", "2", "--inputs", str(tmp_path / "empty.npy"))
    assert proc.returncode == 2
    want = f"error: {tmp_path / 'empty.npy'} holds 0 input rows: nothing to verify"
    assert proc.stderr.strip().splitlines() == [want]


def _map_concat_bundle(c1: int, c2: int, seed: int = 0):
    """conv(1->c1) + relu and conv(1->c2) on the grid, their channel concat, conv(c1+c2 -> 3),
    flatten, dense 4 (the shipped planner's 4-D concat in small)."""
    from export.graph import graph_from_layers
    from export.quantize import quantize_graph

    rng = np.random.default_rng(seed)
    g = 5
    state = {"c1.weight": rng.normal(0, 0.3, (c1, 1, 3, 3, 3)), "c1.bias": rng.normal(0, 0.1, c1),
             "c2.weight": rng.normal(0, 0.3, (c2, 1, 3, 3, 3)), "c2.bias": rng.normal(0, 0.1, c2),
             "c3.weight": rng.normal(0, 0.2, (3, c1 + c2, 3, 3, 3)), "c3.bias": rng.normal(0, 0.1, 3),
             "fc.weight": rng.normal(0, 0.1, (4, 3 * g**3)), "fc.bias": rng.normal(0, 0.1, 4)}
    layers = [
        {"op": "conv3d", "param": "c1", "name": "a", "input": "grid", "stride": 1, "padding": 1},
        {"op": "relu", "name": "ra"},
        {"op": "conv3d", "param": "c2", "name": "b", "input": "grid", "stride": 1, "padding": 1},
        {"op": "concat", "name": "cat", "inputs": ["ra", "b"]},
        {"op": "conv3d", "param": "c3", "name": "c", "stride": 1, "padding": 1},
        {"op": "flatten", "name": "features"},
        {"op": "dense", "param": "fc", "name": "q"},
    ]
    graph = graph_from_layers("map_concat", "planner_q", {"grid": (1, g, g, g)}, layers, state)
    return quantize_graph(graph, {"grid": rng.integers(-1, 3, (32, 1, g, g, g)).astype(np.float64)})


@pytest.mark.parametrize("lanes", [1, 2, 4, 8])
def test_channel_concat_of_maps_is_bit_exact(lanes):
    bundle = _map_concat_bundle(2, 1)
    prog = compile_bundle(bundle, ArrayConfig(lanes=lanes))
    assert [op.op for op in prog.layers].count("concat") == -(-3 // lanes)  # one pass per group of channels
    for kind in ("calib", "max", "min"):
        x = random_codes(bundle, 3, seed=lanes, kind=kind)
        assert np.array_equal(execute(prog, x)["q"], GoldenModel(bundle).run_codes(x)["q"])


def test_channel_concat_straddling_a_group_is_refused():
    with pytest.raises(InputError, match="straddles a group of the 4 lanes") as err:
        compile_bundle(_map_concat_bundle(3, 2), ArrayConfig(lanes=4))
    assert "\n" not in str(err.value)
