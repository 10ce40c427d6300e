"""Faults on the wire: garbage, bad CRCs, unknown message ids, truncated packets and a flood
of 10,000 packets/s on loopback (1 s here, 10 s in the slow test): the vehicle counts and
drops them, keeps flying and keeps answering. Also link losses: offboard setpoints that
stop (or turn NaN) trigger the COM_OF_LOSS_T failsafe, a silent GCS the NAV_DLL_ACT one."""

from __future__ import annotations

import math
import socket
import struct
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M
from test_sitl_common import gcs_for, offline_server, running_sitl, step_until

from firmware_sim.sitl import FlightMode

NAN = float("nan")


def _packer(system_id=77):
    mav = M.MAVLink(None, system_id, 1)
    return lambda msg: bytes(msg.pack(mav))


def _bad_crc(packet: bytes) -> bytes:
    return packet[:-1] + bytes([packet[-1] ^ 0x5A])


def _unknown_id(rng, msg_id=0xFACADE) -> bytes:
    payload = rng.integers(0, 256, 20, dtype=np.uint8).tobytes()
    header = struct.pack("<BBBBBBB", 0xFD, len(payload), 0, 0, 0, 77, 1) + msg_id.to_bytes(3, "little")
    return header + payload + b"\x12\x34"


def _send_raw(port, packets):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for p in packets:
            s.sendto(p, ("127.0.0.1", port))


def test_garbage_bad_crc_unknown_ids_and_truncation_are_counted_and_dropped():
    rng = np.random.default_rng(1)
    with running_sitl() as (server, port), gcs_for(port) as gcs:
        assert gcs.heartbeat()
        vport = server.offboard_link.local_port
        pack = _packer()
        arm = pack(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
        garbage = [rng.integers(0, 256, int(n), dtype=np.uint8).tobytes() for n in rng.integers(1, 280, 50)]
        _send_raw(vport, garbage)
        _send_raw(vport, [_bad_crc(arm)] * 5)  # a corrupted ARM must not arm
        _send_raw(vport, [_unknown_id(rng) for _ in range(7)])
        _send_raw(vport, [arm[:9], arm[:-3]])  # truncated
        # a good packet behind garbage in the same datagram is still read
        request = pack(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                                      M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0))
        gcs.conn.port.sendto(b"\x00\x01\x02garbage" + request, ("127.0.0.1", vport))  # replies go to the sender
        assert gcs.wait("AUTOPILOT_VERSION", timeout=3) is not None
        assert gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION) == M.MAV_RESULT_ACCEPTED
        c = server.offboard_link.counters
        assert c.rx_bad_crc >= 5 and c.rx_unknown_id >= 7 and c.rx_bad_data >= 20  # garbage may look like either
        assert not server.autopilot.armed
        assert gcs.heartbeat(timeout=3) is not None and server.error is None


_FLOOD = textwrap.dedent("""
    import socket, sys, time, struct
    import numpy as np
    from pymavlink.dialects.v20 import common as M
    port, seconds, rate = int(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3])
    rng = np.random.default_rng(2)
    mav = M.MAVLink(None, 77, 1)
    packets = []
    for i in range(1000):
        kind = i % 5
        if kind in (0, 1):
            packets.append(rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8).tobytes())
        elif kind == 2:
            p = bytes(M.MAVLink_heartbeat_message(2, 0, 0, 0, 0, 3).pack(mav))
            packets.append(p[:-1] + bytes([p[-1] ^ 1]))
        elif kind == 3:
            payload = rng.integers(0, 256, 30, dtype=np.uint8).tobytes()
            packets.append(struct.pack('<BBBBBBB', 0xFD, 30, 0, 0, 0, 77, 1) + (0xFACADE).to_bytes(3, 'little')
                           + payload + b'\\x00\\x00')
        else:
            packets.append(bytes(M.MAVLink_heartbeat_message(2, 0, 0, 0, 0, 3).pack(mav)))
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sent, t0, batch = 0, time.monotonic(), rate // 100
    while time.monotonic() - t0 < seconds:
        for _ in range(batch):
            try:
                s.sendto(packets[sent % 1000], ('127.0.0.1', port))
            except BlockingIOError:
                pass
            sent += 1
        pause = t0 + sent / rate - time.monotonic()
        if pause > 0:
            time.sleep(pause)
    print(sent)
""")


def _flood_while_flying(seconds: float):
    with running_sitl() as (server, port), gcs_for(port) as gcs:
        assert gcs.heartbeat()
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == M.MAV_RESULT_ACCEPTED
        assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN) == M.MAV_RESULT_ACCEPTED
        assert gcs.wait("LOCAL_POSITION_NED", lambda m: m.z < -2.2, 15) is not None
        time.sleep(1.0)
        target_z = -server.params["MIS_TAKEOFF_ALT"]
        vport = server.offboard_link.local_port
        before = server.offboard_link.counters.rx_datagrams
        sim0, wall0 = server.t, time.monotonic()
        flood = subprocess.Popen([sys.executable, "-c", _FLOOD, str(vport), str(seconds), "10000"],
                                 stdout=subprocess.PIPE, text=True)
        try:
            worst, acks, beats = 0.0, 0, 0
            while flood.poll() is None:
                worst = max(worst, abs(server.vehicle.position[2] - target_z))
                if gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION, timeout=0.5) == 0:
                    acks += 1
                if gcs.wait("HEARTBEAT", lambda m: m.get_srcSystem() == 1, timeout=0.2) is not None:
                    beats += 1
            sent = int(flood.communicate(timeout=30)[0].strip())
        finally:
            if flood.poll() is None:
                flood.kill()
                flood.wait()
        sim_advance, wall = server.t - sim0, time.monotonic() - wall0
        received = server.offboard_link.counters.rx_datagrams - before
        assert sent >= 0.8 * 10000 * seconds
        assert received >= 0.3 * sent  # the rest the kernel dropped: the vehicle never blocks on input
        assert acks >= 1 and beats >= 1  # it kept answering
        assert worst < 0.5  # it kept flying
        assert sim_advance > 0.5 * wall  # and its clock kept going (real time, give or take load)
        assert server.autopilot.armed and not server.autopilot.crashed and server.error is None
        assert gcs.command(M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED


def test_flood_of_10000_packets_per_second_for_1_s():
    _flood_while_flying(1.0)


@pytest.mark.slow
def test_flood_of_10000_packets_per_second_for_10_s():
    _flood_while_flying(10.0)


def test_nan_setpoints_over_the_wire_are_never_applied_and_trigger_the_offboard_loss_failsafe():
    with running_sitl(speed=2.0) as (server, port), gcs_for(port) as gcs:
        assert gcs.heartbeat()
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == 0
        assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN) == 0
        assert gcs.wait("LOCAL_POSITION_NED", lambda m: m.z < -2.2, 15) is not None
        mask = 0b0000_1101_1111_1000

        def send(x):
            gcs.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, mask, x, 0.0, -3.0,
                                                       0, 0, 0, 0, 0, 0, 0, 0)

        texts = []

        def pump(x, seconds, until=lambda: False):
            # send at 20 Hz and keep reading, so that nothing the vehicle says is lost
            t_end = time.monotonic() + seconds
            while time.monotonic() < t_end and not until():
                send(x)
                t_next = time.monotonic() + 0.05
                while (m := gcs.conn.recv_match(blocking=True, timeout=max(0.0, t_next - time.monotonic()))):
                    if m.get_type() == "STATUSTEXT":
                        texts.append(m)

        send(1.0)
        assert gcs.command(M.MAV_CMD_DO_SET_MODE, 1, 6, 0) == M.MAV_RESULT_ACCEPTED
        pump(1.0, 1.5)
        good = server.autopilot.offboard
        pump(NAN, 2.5, until=lambda: server.autopilot.mode is not FlightMode.OFFBOARD)  # a broken controller
        pump(NAN, 0.3)
        assert server.counters["setpoints_rejected"] >= 5
        assert server.autopilot.offboard is good  # the last good one, never the NaN
        assert server.autopilot.mode is FlightMode.HOLD and server.autopilot.failsafe == "offboard signal lost"
        p = server.vehicle.position
        assert all(math.isfinite(x) for x in p) and p[2] < -2.0
        assert any(t is not None and "Failsafe" in t.text and t.severity == M.MAV_SEVERITY_CRITICAL for t in texts), [
            t.text for t in texts if t]
        assert any(t is not None and "setpoint rejected" in t.text for t in texts)


def test_gcs_heartbeat_loss_triggers_the_data_link_failsafe():
    server = offline_server(params={"NAV_DLL_ACT": 2, "COM_DL_LOSS_T": 5.0, "RTL_RETURN_ALT": 5.0})
    try:
        ap = server.autopilot
        ap.arm()
        ap.takeoff()
        server.handle(None, None, M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, 8, 0, 0, 0, 3))
        assert step_until(server, lambda: ap.mode is FlightMode.HOLD, 10.0)
        t_beat = server.t
        server.handle(None, None, M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, 8, 0, 0, 0, 3))
        assert step_until(server, lambda: ap.mode is FlightMode.RTL, 8.0)
        assert server.t - t_beat == pytest.approx(5.0, abs=0.02)
        assert ap.failsafe == "no connection to the ground station"
    finally:
        server.close()


def test_vehicle_restart_by_command_resets_the_simulation():
    with running_sitl() as (server, port), gcs_for(port) as gcs:
        assert gcs.heartbeat()
        assert gcs.wait("LOCAL_POSITION_NED", lambda m: m.time_boot_ms > 1000, 5) is not None
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == 0
        assert gcs.command(M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1) == M.MAV_RESULT_DENIED  # armed
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0) == 0
        t_before = server.t
        assert gcs.command(M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1) == M.MAV_RESULT_ACCEPTED
        assert gcs.heartbeat(timeout=3) is not None
        assert server.counters["reboots"] == 1 and server.t < t_before
