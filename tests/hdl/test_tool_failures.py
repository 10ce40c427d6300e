"""A tool that fails (Verilator, yosys) is a RuntimeError naming the cause, never an InputError:
the command line then exits 1 with that cause instead of calling the user's input bad. The
refusals of what the array cannot run stay InputError. No real tool runs here: the
subprocess calls are replaced by failing ones."""

import subprocess

import pytest

from hdl import synth, verilator
from hdl.compiler import compile_bundle
from hdl.params import ArrayConfig
from hdl.testbundles import random_codes
from hdl.verify import verify
from uav.errors import InputError


@pytest.fixture(scope="module")
def program(small_mlp):
    return compile_bundle(small_mlp, ArrayConfig(lanes=2))


def _failing(returncode, stderr):
    def run(cmd, **kwargs):
        return subprocess.CompletedProcess(cmd, returncode, "", stderr)

    return run


def test_verilator_build_failure_is_a_tool_failure(program, tmp_path, monkeypatch):
    monkeypatch.setattr(verilator, "available", lambda: True)
    monkeypatch.setattr(verilator.subprocess, "run", _failing(1, "%Error: internal"))
    with pytest.raises(RuntimeError, match="verilator build failed") as err:
        verilator.build(program, cache_dir=tmp_path)
    assert not isinstance(err.value, InputError)
    assert "%Error: internal" in next(tmp_path.glob("vl_*/build.log")).read_text()


def test_missing_verilator_is_a_tool_failure(program, monkeypatch):
    monkeypatch.setattr(verilator, "available", lambda: False)
    with pytest.raises(RuntimeError, match="verilator") as err:
        verilator.build(program)
    assert not isinstance(err.value, InputError)


def test_crashed_verilator_simulation_is_a_tool_failure(program, small_mlp, tmp_path, monkeypatch):
    exe = tmp_path / "vsim"
    exe.write_text("")
    monkeypatch.setattr(verilator, "build", lambda program, cache_dir=None: exe)
    monkeypatch.setattr(verilator.subprocess, "run", _failing(139, "Segmentation fault"))
    with pytest.raises(RuntimeError, match="status 139: Segmentation fault") as err:
        verify(small_mlp, program, random_codes(small_mlp, 1, seed=0, kind="random"), simulator="verilator")
    assert not isinstance(err.value, InputError)


def test_yosys_failures_are_tool_failures(program, tmp_path, monkeypatch):
    monkeypatch.setattr(synth.subprocess, "run", _failing(1, "ERROR: crashed\n"))
    v = tmp_path / "x.v"
    v.write_text("module x; endmodule\n")
    with pytest.raises(RuntimeError, match="yosys could not parse") as err:
        synth.check_verilog(v)
    assert not isinstance(err.value, InputError)
    monkeypatch.setattr(synth, "to_rtlil", lambda program: "")
    with pytest.raises(RuntimeError, match="yosys failed") as err:
        synth.synthesize(program, work_dir=tmp_path / "syn")
    assert not isinstance(err.value, InputError)


def test_what_the_user_chose_wrongly_is_input_error(program, small_mlp):
    with pytest.raises(InputError, match="unknown device"):
        synth.synthesize(program, device="xc7a35t")
    with pytest.raises(InputError, match="simulator must be one of"):
        verify(small_mlp, program, random_codes(small_mlp, 1, seed=0, kind="random"), simulator="modelsim")
    with pytest.raises(InputError, match="--vcd needs the amaranth simulator"):
        verify(small_mlp, program, random_codes(small_mlp, 1, seed=0, kind="random"), simulator="verilator",
               vcd="x.vcd")
