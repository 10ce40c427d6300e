"""One generic array, many bundles: `rtl build` writes an array whose weights, biases and layer
program are loaded at run time; `rtl verify BUNDLE --build DIR --sim verilator` runs any
bundle that fits it on that one Verilator model (loaded over AXI4-Lite, bit-exact, cycles =
predicted) and refuses one that does not fit with one line; --preload gives $readmemh images."""

import json
import subprocess
import sys

import pytest

from export.bundle import write_bundle
from hdl import verilator
from hdl.testbundles import random_mlp_bundle

needs_verilator = pytest.mark.skipif(not verilator.available(), reason="verilator (Debian package) not installed")


def _run(*args, env=None):
    return subprocess.run([sys.executable, "-m", "edgeflight_cli.main", "rtl", *args], capture_output=True,
                          text=True, timeout=1200, env=env)


@pytest.fixture(scope="module")
def bundles(tmp_path_factory, small_mlp, small_planner):
    d = tmp_path_factory.mktemp("bundles")
    return {"mlp": write_bundle(small_mlp, d / "mlp.ef16"), "planner": write_bundle(small_planner, d / "planner.ef16"),
            "big": write_bundle(random_mlp_bundle((12, 200, 6), "relu", seed=3), d / "big.ef16")}


@pytest.fixture(scope="module")
def build_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("build") / "array"
    proc = _run("build", "--lanes", "2", "--weight-words", "256", "--act-slots", "256", "--bias-slots", "32",
                "--max-passes", "8", "--out", str(out), "--json")
    assert proc.returncode == 0, proc.stderr
    info = json.loads(proc.stdout)
    assert info["hardware"]["weight_depth"] == 256 and info["preloaded"] is None
    if verilator.available():
        assert info["lint_ok"] is True
    return out


def test_build_has_no_images_and_no_paths(build_dir):
    text = (build_dir / "edgeflight_mac.v").read_text()
    assert "$readmemh" not in text and "initial begin" not in text.split("module \\edgeflight_mac.core.seq")[0]
    assert str(build_dir) not in text and "src =" not in text


@needs_verilator
def test_two_bundles_on_one_build(build_dir, bundles, tmp_path):
    env = {"EDGEFLIGHT_VERILATOR_CACHE": str(tmp_path / "cache"), "PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}
    for name in ("planner", "mlp"):
        proc = _run("verify", str(bundles[name]), "--build", str(build_dir), "--sim", "verilator", "--vectors", "4",
                    "--json", env=env)
        assert proc.returncode == 0, proc.stderr
        rep = json.loads(proc.stdout)
        assert rep["mismatches"] == 0 and rep["cycles_match_prediction"] and rep["vectors"] == 4
    assert len(list((tmp_path / "cache").glob("vl_*"))) == 1  # one model, built once, ran both bundles


def test_a_bundle_that_does_not_fit_is_refused(build_dir, bundles):
    proc = _run("verify", str(bundles["big"]), "--build", str(build_dir), "--sim", "verilator")
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "does not fit the build" in lines[0] and "weight" in lines[0], proc.stderr


def test_not_a_build_folder_is_refused(tmp_path, bundles):
    proc = _run("verify", str(bundles["mlp"]), "--build", str(tmp_path))
    assert proc.returncode == 2 and "is not an array build" in proc.stderr


def test_preload_writes_readmemh_images(tmp_path, bundles):
    out = tmp_path / "pre"
    proc = _run("build", "--lanes", "2", "--weight-words", "256", "--act-slots", "256", "--bias-slots", "32",
                "--max-passes", "8", "--preload", str(bundles["mlp"]), "--out", str(out), "--json", "--no-lint")
    assert proc.returncode == 0, proc.stderr
    text = (out / "edgeflight_mac.v").read_text()
    assert '$readmemh("mem/weight_lane1.hex", weight1)' in text and '$readmemh("mem/program.hex", desc)' in text
    assert (out / "mem" / "program.hex").read_text().count("\n") == 8
    assert len((out / "mem" / "weight_lane0.hex").read_text().split()) == 256


@needs_verilator
def test_preloaded_images_run_without_loading(tmp_path, bundles, small_mlp):
    import numpy as np

    from export.golden import GoldenModel
    from hdl.compiler import compile_bundle
    from hdl.params import ArrayConfig
    from hdl.testbundles import random_codes

    out = tmp_path / "pre"
    proc = _run("build", "--lanes", "2", "--weight-words", "256", "--act-slots", "64", "--bias-slots", "32",
                "--max-passes", "2", "--preload", str(bundles["mlp"]), "--out", str(out), "--no-lint")
    assert proc.returncode == 0, proc.stderr
    prog = compile_bundle(small_mlp, ArrayConfig(lanes=2, weight_depth=256, act_depth=64, bias_depth=32, max_passes=2))
    x = random_codes(small_mlp, 3, seed=8, kind="random")
    res = verilator.simulate(prog, x, cache_dir=tmp_path / "cache", build_dir=out, load_program=False)
    want = GoldenModel(small_mlp).run_codes(x)
    assert all(np.array_equal(res.outputs[k], want[k]) for k in want)
    assert res.cycles == [prog.predicted_cycles] * 3
