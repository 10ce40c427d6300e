"""Network and vehicle hardening: signing keys that protect nothing are refused, `fly`
listens on loopback unless told otherwise and signs like the vehicle, SIGTERM ends the
vehicle with its counters, PARAM_SET of the wrong type is refused as PX4 refuses it, and a
run length that never ends is refused."""

from __future__ import annotations

import json
import signal
import struct
import subprocess
import sys

import pytest
from pymavlink.dialects.v20 import common as M
from test_sitl_common import free_udp_port, offline_server, running_sitl

from firmware_sim.controller.config import FlightConfig
from firmware_sim.controller.link import VehicleLink, parse_connection
from firmware_sim.signing import MIN_PASSPHRASE, signing_key_from_text
from uav.errors import InputError

KEY = signing_key_from_text("edgeflight hardening key")


def _cli(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "edgeflight_cli.main", *args], capture_output=True, text=True,
                          timeout=timeout)


def _one_line_exit_2(proc, needle):
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:") and needle in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr


# ---------------------------------------------------------------------- signing keys
@pytest.mark.parametrize("text", ["", "a", "x" * (MIN_PASSPHRASE - 1)])
def test_empty_or_short_signing_key_is_refused(text):
    with pytest.raises(InputError, match="signing-key"):
        signing_key_from_text(text)
    assert len(signing_key_from_text("x" * MIN_PASSPHRASE)) == 32


@pytest.mark.parametrize("command", ["sitl", "fly"])
@pytest.mark.parametrize("key", ["", "short"])
def test_cli_refuses_empty_or_short_signing_key(command, key):
    extra = ("--offboard-local-port", "0", "--no-gcs") if command == "sitl" else ("--backend", "pid")
    _one_line_exit_2(_cli(command, "--signing-key", key, *extra), "--signing-key")


@pytest.mark.parametrize("value", ["nan", "inf", "-1"])
def test_sitl_refuses_a_duration_that_never_ends(value):
    _one_line_exit_2(_cli("sitl", "--duration", value, "--offboard-local-port", "0", "--no-gcs"), "--duration")


# ---------------------------------------------------------------------- fly's link
def test_fly_listens_on_loopback_by_default():
    assert FlightConfig.__dataclass_fields__["connect"].default.startswith("udpin://127.0.0.1:")
    assert parse_connection("udp://:14540") == ("udpin:127.0.0.1:14540", 57600)
    port = free_udp_port()
    link = VehicleLink(f"udpin://:{port}")
    try:
        assert link.conn.port.getsockname() == ("127.0.0.1", port)
    finally:
        link.close()


def test_fly_link_signs_and_the_signed_vehicle_obeys_it():
    with running_sitl(signing_key=KEY) as (server, port):
        link = VehicleLink(f"udpin://127.0.0.1:{port}", source_system=245, signing_key=KEY)
        try:
            link.wait_readable(30)
            seen = []
            for _ in range(200):
                seen += [m for m in link.receive() if m.get_type() == "HEARTBEAT"]
                if seen:
                    break
                link.wait_readable(0.2)
            assert seen and seen[0].get_signed()  # the vehicle's signed telemetry reads back
            link.target_system = 1
            link.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
            assert server.wait_for(lambda: server.autopilot.armed)
            assert server.offboard_link.counters.rx_unsigned_rejected == 0
        finally:
            link.close()


def test_fly_link_with_a_key_drops_unsigned_input():
    with running_sitl() as (server, port):  # a vehicle that does not sign
        link = VehicleLink(f"udpin://127.0.0.1:{port}", signing_key=KEY)
        try:
            assert server.wait_for(lambda: server.offboard_link.counters.tx_messages > 20)
            got = []
            for _ in range(20):
                link.wait_readable(0.2)
                got += link.receive()
            assert got == [] and link.rx_bad > 0
        finally:
            link.close()


# ---------------------------------------------------------------------- PARAM_SET of the wrong type
def _recording(server):
    sent = []
    server.send = lambda link, addr, msg: sent.append(msg)
    server.broadcast = lambda msg, essential=True: sent.append(msg)
    return sent


@pytest.mark.parametrize("name, value, wrong_type", [
    ("COM_OBL_RC_ACT", 4.0, M.MAV_PARAM_TYPE_REAL32),  # an INT32 parameter sent as a float
    ("COM_OBL_RC_ACT", struct.unpack("<f", struct.pack("<i", 4))[0], M.MAV_PARAM_TYPE_UINT8),
    ("MPC_XY_CRUISE", struct.unpack("<f", struct.pack("<i", 7))[0], M.MAV_PARAM_TYPE_INT32),
    ("MPC_XY_CRUISE", 7.0, M.MAV_PARAM_TYPE_REAL64),
])
def test_param_set_of_the_wrong_type_is_refused_like_px4(name, value, wrong_type):
    server = offline_server()
    try:
        sent = _recording(server)
        before = server.params[name]
        server.handle(None, None, M.MAVLink_param_set_message(1, 1, name.encode(), value, wrong_type))
        assert server.params[name] == before
        assert server.counters["params_rejected"] == 1 and server.counters["params_set"] == 0
        assert [m.get_type() for m in sent] == ["STATUSTEXT"]  # no PARAM_VALUE, as PX4
        assert f"param types mismatch param: {name}" in sent[0].text
        # the right type is applied and echoed
        right = M.MAV_PARAM_TYPE_INT32 if name == "COM_OBL_RC_ACT" else M.MAV_PARAM_TYPE_REAL32
        wire = struct.unpack("<f", struct.pack("<i", 4))[0] if right == M.MAV_PARAM_TYPE_INT32 else 7.0
        server.handle(None, None, M.MAVLink_param_set_message(1, 1, name.encode(), wire, right))
        assert server.counters["params_set"] == 1 and sent[-1].get_type() == "PARAM_VALUE"
        assert server.params[name] == (4 if right == M.MAV_PARAM_TYPE_INT32 else 7.0)
    finally:
        server.close()


# ---------------------------------------------------------------------- SIGTERM
@pytest.mark.parametrize("instances", [1, 2])
def test_sigterm_prints_the_counters_as_sigint_does(instances):
    proc = subprocess.Popen([sys.executable, "-m", "edgeflight_cli.main", "sitl", "--json", "--offboard-port",
                             str(free_udp_port()), "--offboard-local-port", "0", "--no-gcs", "--instances",
                             str(instances)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # the vehicles are announced on stderr once the handler is in place
        seen = [proc.stderr.readline() for _ in range(1 + instances)]
        assert any("system 1:" in line for line in seen), seen
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    info = json.loads(out)  # one JSON object, as after Ctrl-C
    vehicles = [info] if instances == 1 else info["vehicles"]
    assert len(vehicles) == instances and all("counters" in v and v["error"] is None for v in vehicles)
    assert "Traceback" not in err


def test_sitl_without_a_fixed_peer_port_runs():
    """--offboard-port 0: no fixed peer, the vehicle answers whoever talks to it (was a traceback)."""
    proc = _cli("sitl", "--offboard-port", "0", "--offboard-local-port", "0", "--no-gcs", "--duration", "0.1",
                "--json")
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr
    assert json.loads(proc.stdout)["steps"] == 25
    assert "whoever talks to it" in proc.stderr
