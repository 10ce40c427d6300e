"""Board constraint files from amaranth-boards: the ULX3S's oscillator, button and LED pins for
the array's clock, reset and interrupt; unknown boards and a board/device mismatch refused in
one line (exit status 2)."""

import subprocess
import sys

import pytest

pytest.importorskip("amaranth_boards")

from hdl.board import BOARDS, lpf_text  # noqa: E402


def _rtl(*args):
    return subprocess.run([sys.executable, "-m", "edgeflight_cli.main", "rtl", *args], capture_output=True,
                          text=True, timeout=300)


def test_ulx3s_pins_and_clock():
    text = lpf_text("ulx3s-25f")
    assert 'LOCATE COMP "clk" SITE "G2";' in text  # the 25 MHz oscillator
    assert 'LOCATE COMP "rst" SITE "R1";' in text and 'LOCATE COMP "irq" SITE "B2";' in text
    assert 'FREQUENCY PORT "clk" 25 MHZ;' in text
    assert 'FREQUENCY PORT "clk" 100 MHZ;' in lpf_text("ulx3s-25f", 100.0)
    assert {BOARDS[b][2] for b in BOARDS} == {"ecp5-25k", "ecp5-45k", "ecp5-85k"}


def test_lpf_command_and_refusals(tmp_path):
    out = tmp_path / "u.lpf"
    proc = _rtl("lpf", "--board", "ulx3s-45f", "--out", str(out), "--json")
    assert proc.returncode == 0, proc.stderr
    assert "LFE5U-45F" in out.read_text()
    bad = _rtl("lpf", "--board", "nosuch", "--out", str(out))
    assert bad.returncode == 2 and bad.stderr.strip().count("\n") == 0 and "unknown board 'nosuch'" in bad.stderr
    mismatch = _rtl("synth", "artifacts/tracker.ef16", "--lanes", "1", "--board", "ulx3s-85f", "--device", "ecp5-25k")
    assert mismatch.returncode == 2 and "carries an ecp5-85k" in mismatch.stderr
