"""The generated Verilog is clean and deterministic: `verilator --lint-only` (default
warnings, no -Wall) exits 0 without a warning, the text carries no absolute path, and two
copies of the sources in two folders write byte-identical files."""

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from hdl import verilator
from hdl.compiler import compile_bundle
from hdl.params import ArrayConfig
from hdl.synth import collapse_replication, to_verilog

ROOT = Path(__file__).resolve().parents[2]
needs_verilator = pytest.mark.skipif(not verilator.available(), reason="verilator (Debian package) not installed")


@needs_verilator
@pytest.mark.parametrize("which,lanes", [("small_planner", 1), ("small_planner", 4), ("small_mlp", 2)])
def test_lint_clean(tmp_path, request, which, lanes):
    prog = compile_bundle(request.getfixturevalue(which), ArrayConfig(lanes=lanes))
    path = tmp_path / "edgeflight_mac.v"
    path.write_text(to_verilog(prog))
    proc = subprocess.run(["verilator", "--lint-only", path.name], cwd=tmp_path, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[:2000]
    assert "%Warning" not in proc.stderr and "%Error" not in proc.stderr, proc.stderr[:2000]


def test_no_paths_in_verilog(small_planner):
    text = to_verilog(compile_bundle(small_planner, ArrayConfig(lanes=2)))
    assert "src =" not in text
    assert str(ROOT) not in text and "/home/" not in text and "site-packages" not in text


_WRITE = """
import sys
from hdl.compiler import compile_bundle
from hdl.params import ArrayConfig
from hdl.synth import collapse_replication, to_verilog
from hdl.testbundles import random_planner_bundle
b = random_planner_bundle(grid=5, channels=(2, 4), fc=8, actions=5, seed=4)
open(sys.argv[1], "w").write(to_verilog(compile_bundle(b, ArrayConfig(lanes=2))))
"""


def test_two_folders_byte_identical(tmp_path):
    outs = []
    for tag in ("first", "second_copy"):
        src = tmp_path / tag
        for pkg in ("hdl", "export", "uav"):
            shutil.copytree(ROOT / pkg, src / pkg, ignore=shutil.ignore_patterns("__pycache__"))
        out = tmp_path / f"{tag}.v"
        proc = subprocess.run([sys.executable, "-c", _WRITE, str(out)], cwd=src, capture_output=True, text=True,
                              env={"PYTHONPATH": str(src), "PATH": "/usr/bin:/bin"})
        assert proc.returncode == 0, proc.stderr[-2000:]
        outs.append(out.read_bytes())
    assert outs[0] == outs[1]


def test_repeated_bits_are_replications(small_planner):
    assert collapse_replication("{ x[31], x[31], x[31], x }") == "{ {3{x[31]}}, x }"
    assert collapse_replication("{ \\$6 [3], \\$6 [3], \\$6 [3:0] }") == "{ {2{\\$6 [3]}}, \\$6 [3:0] }"
    assert collapse_replication("{ xa[1], a[1], a[10] }") == "{ xa[1], a[1], a[10] }"  # no repeat, no change
    text = to_verilog(compile_bundle(small_planner, ArrayConfig(lanes=2)))
    assert re.search(r"(\w+\[\d+\]), \1, \1", text) is None  # no sign extension spelled bit by bit
    assert "{16{" in text  # the lanes' 32 -> 48 bit products
