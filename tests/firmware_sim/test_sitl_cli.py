"""`edgeflight sitl` on the command line: bad input is one line and exit status 2; a timed
run prints one JSON object with its counters."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from test_sitl_common import free_udp_port


def _run(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "edgeflight_cli.main", "sitl", *args], capture_output=True,
                          text=True, timeout=timeout)


@pytest.mark.parametrize("args", [
    ("--rate-hz", "100"), ("--home", "95,0,0"), ("--param", "NO_SUCH=1"), ("--param", "MPC_XY_CRUISE=nan"),
    ("--lockstep-hz", "120"), ("--turbulence", "hurricane"), ("--instances", "0"), ("--instances", "251"),
    ("--instances", "3", "--system-id", "249"), ("--instance-spacing", "0.5"),
])
def test_bad_input_is_one_line_and_exit_2(args):
    proc = _run(*args, "--offboard-local-port", "0", "--gcs-local-port", "0")
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:"), proc.stderr
    assert "Traceback" not in proc.stderr


def test_busy_port_is_a_one_line_error():
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        busy = s.getsockname()[1]
        proc = _run("--offboard-local-port", str(busy), "--no-gcs")
    assert proc.returncode == 2 and "cannot bind" in proc.stderr and "Traceback" not in proc.stderr


def test_timed_run_prints_one_json_object():
    proc = _run("--duration", "1", "--json", "--offboard-port", str(free_udp_port()), "--offboard-local-port", "0",
                "--no-gcs", "--param", "MIS_TAKEOFF_ALT=4")
    assert proc.returncode == 0, proc.stderr
    info = json.loads(proc.stdout)
    assert info["sim_time_s"] == pytest.approx(1.0) and info["steps"] == 250  # on time, even on a busy machine
    assert info["mode"] == "HOLD" and info["armed"] is False
    assert info["links"]["offboard"]["tx_messages"] > 0


def test_timed_run_of_several_instances_prints_one_json_object():
    proc = _run("--instances", "2", "--duration", "1", "--json", "--offboard-port", str(free_udp_port()),
                "--offboard-local-port", "0", "--no-gcs")
    assert proc.returncode == 0, proc.stderr
    info = json.loads(proc.stdout)
    assert info["instances"] == 2 and info["collisions"] == []
    assert [v["steps"] for v in info["vehicles"]] == [250, 250]
    assert "system 1: offboard" in proc.stderr and "system 2: offboard" in proc.stderr
