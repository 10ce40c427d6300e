"""The CLI contract: --help everywhere, --json prints one JSON object, bad input (InputError,
a usage error, a missing or unreadable file) -> one line and exit 2, a tool failure or a bug ->
its cause and exit 1, never disguised as bad input."""

import json
import subprocess
import sys

import pytest
import typer.main
from typer.testing import CliRunner

from edgeflight_cli.main import app

runner = CliRunner()


def _command_paths(cmd, prefix=()):
    yield prefix
    if hasattr(cmd, "commands"):
        for name, sub in cmd.commands.items():
            yield from _command_paths(sub, prefix + (name,))


ALL_COMMANDS = list(_command_paths(typer.main.get_command(app)))


@pytest.mark.parametrize("path", ALL_COMMANDS, ids=lambda p: " ".join(p) or "edgeflight")
def test_every_command_has_help(path):
    result = runner.invoke(app, [*path, "--help"])
    assert result.exit_code == 0, result.output
    assert "Usage" in result.output


def test_version_json_is_one_object():
    result = runner.invoke(app, ["version", "--json"])
    assert result.exit_code == 0
    info = json.loads(result.stdout)
    assert info["edgeflight"] and info["numpy"]


def test_unknown_option_exits_2():
    result = runner.invoke(app, ["version", "--no-such-option"])
    assert result.exit_code == 2


def _run_main(*args):
    return subprocess.run([sys.executable, "-m", "edgeflight_cli.main", *args], capture_output=True, text=True,
                          timeout=120)


@pytest.mark.parametrize("args", [("gains", "--population", "1"), ("no-such-command",), ("version", "--bogus")])
def test_bad_input_is_one_line_and_exit_2(args):
    proc = _run_main(*args)
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:"), proc.stderr
    assert "Traceback" not in proc.stderr


def _commands(cmd, prefix=()):
    if hasattr(cmd, "commands"):
        for name, sub in cmd.commands.items():
            yield from _commands(sub, prefix + (name,))
    else:
        yield prefix, cmd


@pytest.mark.parametrize("path, cmd", list(_commands(typer.main.get_command(app))), ids=lambda p: str(p))
def test_every_command_turns_input_errors_into_exit_2(path, cmd):
    """Every registered command is wrapped by common.user_errors (the one exit-status rule)."""
    assert getattr(cmd.callback, "user_errors", False), f"edgeflight {' '.join(path)} is not wrapped by user_errors"


def _one_line_error(stderr: str) -> str:
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:"), stderr
    assert "Traceback" not in stderr
    return lines[0]


@pytest.mark.parametrize("args, needle", [
    (("world", "--obstacles", "5-x"), "--obstacles"),
    (("inspect", "/no/such/file.ef16"), "no such file"),
    (("inspect", "{dir}"), "is a folder"),
    (("rtl", "compile", "{dir}/not_a_folder.ef16/x.ef16"), "not a folder"),
])
def test_bad_input_through_the_entry_point_is_one_line_exit_2(tmp_path, args, needle):
    (tmp_path / "not_a_folder.ef16").write_bytes(b"")
    proc = _run_main(*[a.format(dir=tmp_path) for a in args])
    assert proc.returncode == 2, proc.stderr
    assert needle in _one_line_error(proc.stderr)


def test_input_file_names_what_is_wrong(tmp_path, monkeypatch):
    from edgeflight_cli.common import input_file
    from uav.errors import InputError

    f = tmp_path / "ok.npz"
    f.write_bytes(b"x")
    assert input_file(f) == f
    for path, needle in ((tmp_path / "none.npz", "no such file"), (tmp_path, "is a folder"),
                         (f / "x", "not a folder")):
        with pytest.raises(InputError, match=needle):
            input_file(path, "scenario file")

    def denied(*a, **k):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr("builtins.open", denied)  # root may read anything: simulate the refusal
    with pytest.raises(InputError, match="permission denied"):
        input_file(f, "model")


def test_a_plain_value_error_is_a_bug_not_bad_input(monkeypatch):
    """Only InputError is bad input: any other error (here a ValueError from inside a stage)
    is not shown as `error:` / exit 2 but propagates (exit 1 with its traceback)."""
    import uav.gains

    def broken(**kwargs):
        raise ValueError("internal: the population went negative")

    monkeypatch.setattr(uav.gains, "select_gains", broken)
    result = runner.invoke(app, ["gains", "--json"])
    assert result.exit_code == 1
    assert isinstance(result.exception, ValueError) and "population went negative" in str(result.exception)
    assert "error:" not in result.stderr


@pytest.fixture(scope="module")
def bundle_file(tmp_path_factory):
    from export.bundle import write_bundle
    from hdl.testbundles import random_mlp_bundle

    return write_bundle(random_mlp_bundle((6, 4, 2), "relu", seed=0), tmp_path_factory.mktemp("cli") / "tiny.ef16")


def test_failed_tool_build_exits_1_with_its_cause(bundle_file, tmp_path):
    """A Verilator that fails to build (a fake one on PATH) is a tool failure: exit 1, its
    cause on stderr, never the one-line `error:` of bad input."""
    import os

    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    for tool in ("verilator", "g++"):
        exe = bin_dir / tool
        exe.write_text("#!/bin/sh\necho 'fake tool: internal compiler error' >&2\nexit 1\n")
        exe.chmod(0o755)
    env = dict(os.environ, PATH=f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}",
               EDGEFLIGHT_VERILATOR_CACHE=str(tmp_path / "cache"))
    proc = subprocess.run([sys.executable, "-m", "edgeflight_cli.main", "rtl", "verify", str(bundle_file), "--lanes",
                           "2", "--vectors", "1", "--sim", "verilator"], capture_output=True, text=True, timeout=300,
                          env=env)
    assert proc.returncode == 1, proc.stderr
    assert "verilator build failed" in proc.stderr and "build.log" in proc.stderr
    assert not any(ln.startswith("error:") for ln in proc.stderr.splitlines()), proc.stderr
    assert "fake tool: internal compiler error" in next((tmp_path / "cache").glob("vl_*/build.log")).read_text()


def test_failed_subprocess_exits_1_not_2(bundle_file, tmp_path, monkeypatch):
    """yosys answering non-zero while checking the written Verilog: exit 1 with the cause."""
    import hdl.synth

    def failing_run(cmd, **kwargs):
        return subprocess.CompletedProcess(cmd, 3, "", "ERROR: simulated yosys crash\n")

    monkeypatch.setattr(hdl.synth.subprocess, "run", failing_run)
    result = runner.invoke(app, ["rtl", "verilog", str(bundle_file), "--lanes", "2", "--out", str(tmp_path / "v")])
    assert result.exit_code == 1
    assert isinstance(result.exception, RuntimeError) and "simulated yosys crash" in str(result.exception)
    assert "error:" not in result.stderr
