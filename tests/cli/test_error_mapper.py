"""The one error mapper of the edgeflight commands (edgeflight_cli.common.user_errors): bad
input in one line and exit status 2, other failures not disguised as bad input."""

import errno
import socket
import subprocess
import sys

import pytest
import typer
from typer.testing import CliRunner

from edgeflight_cli.common import InputError, user_errors


def _app(raise_it):
    app = typer.Typer()

    def cmd() -> None:
        raise_it()

    app.command("cmd")(user_errors(cmd))
    app.command("other")(lambda: None)  # two commands, so typer keeps the command name
    return app


def _run(raise_it):
    return CliRunner().invoke(_app(raise_it), ["cmd"])


def _write_under_a_file(tmp_path):
    (tmp_path / "f").write_text("x")
    (tmp_path / "f" / "out.json").write_text("{}")


def _read_only_folder(tmp_path):
    raise PermissionError(errno.EACCES, "Permission denied", str(tmp_path / "ro" / "x.npz"))


def _name_too_long(tmp_path):
    (tmp_path / ("n" * 300)).write_text("x")


@pytest.mark.parametrize("make", [_write_under_a_file, _read_only_folder, _name_too_long])
def test_an_unwritable_user_path_is_one_line_exit_2(tmp_path, make):
    res = _run(lambda: make(tmp_path))
    assert res.exit_code == 2, res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and str(tmp_path) in lines[0]


def test_end_of_file_is_bad_input_not_ctrl_c():
    def boom():
        raise EOFError("the inputs file is empty")

    res = _run(boom)
    assert res.exit_code == 2 and res.output.strip() == "error: unexpected end of input: the inputs file is empty"


def test_input_error_is_one_line():
    def boom():
        raise InputError("bad value\nsecond line is dropped")

    res = _run(boom)
    assert res.exit_code == 2 and res.output.strip() == "error: bad value"


@pytest.mark.parametrize("exc", [ConnectionRefusedError(errno.ECONNREFUSED, "refused"), RuntimeError("a bug"),
                                 OSError(errno.EIO, "I/O error")])  # no file named: a tool or the network
def test_other_failures_are_not_bad_input(exc):
    def boom():
        raise exc

    res = _run(boom)
    assert res.exit_code != 2 and isinstance(res.exception, type(exc))


def test_socket_errors_pass_through():
    def boom():
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.sendto(b"x", ("256.0.0.1", 9))  # invalid address: socket.gaierror, an OSError without a file
        finally:
            s.close()

    res = _run(boom)
    assert res.exit_code != 2 and isinstance(res.exception, OSError)


def test_edgeflight_world_into_a_file_path_is_one_line(tmp_path):
    """End to end through the real entry point: an --out whose folder is a file."""
    (tmp_path / "f").write_text("x")
    cmd = [sys.executable, "-m", "edgeflight_cli.main", "world", "--out", str(tmp_path / "f" / "w.npz")]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and "Traceback" not in proc.stderr
