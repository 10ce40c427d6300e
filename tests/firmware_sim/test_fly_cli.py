"""`edgeflight fly` on the command line: bad input is one line on stderr and exit status 2,
never a traceback (a few cases through `python -m edgeflight_cli.main` in a subprocess, the
rest in-process with typer's runner: each subprocess costs seconds of imports); no vehicle
ends the flight (exit 1) with the reason in the JSON."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from test_fly_common import column_world, free_udp_port, heading_planner_bundle, write_world
from typer.testing import CliRunner

from edgeflight_cli.main import app
from firmware_sim.controller import WorldFrame

runner = CliRunner()


def _run(*args, timeout=60):
    return subprocess.run([sys.executable, "-m", "edgeflight_cli.main", "fly", *args], capture_output=True, text=True,
                          timeout=timeout)


def _invoke(*args):
    """In-process run: (exit code, stderr) like a subprocess's."""
    result = runner.invoke(app, ["fly", *args])
    return subprocess.CompletedProcess(args, result.exit_code, result.stdout, result.stderr)


def _one_line_exit_2(proc, needle=None):
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:"), proc.stderr
    assert "Traceback" not in proc.stderr
    if needle:
        assert needle in lines[0], lines[0]


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("fly_cli")
    occ = np.zeros((10, 10, 10), dtype=bool)
    occ[3, 3, 9] = True
    blocked = WorldFrame(occ, np.array([3, 3, 5]), np.array([6, 6, 9]))
    (d / "garbage.ef16").write_bytes(b"EF16BNDL" + bytes(200))
    return {"planner": heading_planner_bundle(d / "planner.ef16"), "world": write_world(column_world(), d / "w.npz"),
            "blocked": write_world(blocked, d / "blocked.npz"), "garbage": str(d / "garbage.ef16"), "dir": d}


@pytest.mark.parametrize("args, needle", [
    (("--backend", "neural"), "unknown backend"),
    (("--connect", "http://example.org:80"), "connection"),
    (("--connect", "udpin://0.0.0.0:99999"), "port"),
    (("--backend", "golden", "--tracker", "/no/such/tracker.ef16"), "no such file"),
    (("--planner", "/no/such/planner.ef16", "--backend", "pid"), "no such file"),
    (("--obstacles", "5,x", "--backend", "pid"), "--obstacles"),
    (("--rate-hz", "50", "--backend", "pid"), "rate-hz"),
    (("--rtl-sim", "modelsim", "--backend", "rtl"), "rtl-sim"),
    (("--grid", "2", "--backend", "pid"), "--grid"),
])
def test_bad_input_is_one_line_and_exit_2(args, needle):
    _one_line_exit_2(_invoke("--connect-timeout", "1", *args) if "--connect" not in args else _invoke(*args), needle)


def test_bad_input_through_the_console_entry_point(files):
    _one_line_exit_2(_run("--backend", "neural"), "unknown backend")
    _one_line_exit_2(_run("--connect-timeout", "1", "--backend", "pid", "--planner", files["garbage"]))


def test_bad_files_are_one_line_and_exit_2(files):
    base = ("--connect", f"udpin://127.0.0.1:{free_udp_port()}", "--connect-timeout", "1", "--backend", "pid")
    _one_line_exit_2(_invoke(*base, "--scenario-file", files["blocked"]), "below the start cell")
    _one_line_exit_2(_invoke(*base, "--scenario-file", files["world"], "--scenario-index", "3"), "scenario-index")
    _one_line_exit_2(_invoke(*base, "--scenario-file", str(files["dir"] / "none.npz")), "no such file")
    _one_line_exit_2(_invoke(*base, "--planner", files["garbage"]), "bundle version")
    _one_line_exit_2(_invoke(*base[:-2], "--backend", "golden", "--tracker", files["planner"]), "not a tracker")
    _one_line_exit_2(_invoke(*base, "--planner", files["planner"], "--grid", "6", "--obstacles", "3"), "10^3")


def test_no_vehicle_exits_1_with_the_reason(files):
    proc = _run("--connect", f"udpin://127.0.0.1:{free_udp_port()}", "--connect-timeout", "1", "--backend",
                "geometric", "--planner", files["planner"], "--scenario-file", files["world"], "--json", "--out",
                str(files["dir"] / "out"))
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    m = json.loads(proc.stdout)
    assert m["final_phase"] == "aborted" and "no vehicle" in m["outcome"] and m["reached"] is False
