"""Faults on the wire: garbage, bad CRCs, unknown message ids, truncated packets and a flood
of 10,000 packets/s on loopback (1 s here, 10 s in the slow test): the vehicle counts and
drops them, keeps flying and keeps answering. Also link losses: offboard setpoints that
stop (or turn NaN) trigger the COM_OF_LOSS_T failsafe, a silent GCS the NAV_DLL_ACT one.
The tests synchronize on the vehicle's state (`SitlServer.wait_for`, reads under its lock);
wall-clock timeouts only bound how long a failure takes to show."""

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
        assert gcs.wait("AUTOPILOT_VERSION", timeout=30) is not None
        assert gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION,
                           timeout=30) == M.MAV_RESULT_ACCEPTED
        # the replies came after everything sent before them was read (one socket, in order)
        with server.lock:
            c = server.offboard_link.counters
            assert c.rx_bad_crc >= 5 and c.rx_unknown_id >= 7 and c.rx_bad_data >= 20  # garbage may look like either
            assert not server.autopilot.armed
        assert gcs.heartbeat(timeout=30) is not None and server.error is None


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
    with running_sitl() as (server, port):
        flood_while_flying(server, port, seconds)


def flood_while_flying(server, port: int, seconds: float):
    """Fly `server` (its vehicle sends to `port`), flood its offboard port with malformed
    packets at 10,000/s for `seconds`; it must keep flying and answering."""
    with gcs_for(port) as gcs:
        ap = server.autopilot
        assert gcs.heartbeat(timeout=30)
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, timeout=30) == M.MAV_RESULT_ACCEPTED
        assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN, timeout=30) == M.MAV_RESULT_ACCEPTED
        # takeoff done (HOLD at the takeoff altitude), then 1 s of sim time to settle
        assert server.wait_for(lambda: ap.mode is FlightMode.HOLD and not ap.landed, timeout=120)
        t_hold = server.t
        assert server.wait_for(lambda: server.t >= t_hold + 1.0, timeout=120)
        target_z = -server.params["MIS_TAKEOFF_ALT"]
        vport = server.offboard_link.local_port
        with server.lock:
            before, sim0 = server.offboard_link.counters.rx_datagrams, server.t
        flood = subprocess.Popen([sys.executable, "-c", _FLOOD, str(vport), str(seconds), "10000"],
                                 stdout=subprocess.PIPE, text=True)
        try:
            worst, commands, acks = 0.0, 0, 0
            while flood.poll() is None:  # commands and heartbeats during the flood (may be dropped)
                with server.lock:  # the truth at a step boundary, never mid-step
                    worst = max(worst, abs(server.vehicle.position[2] - target_z))
                commands += 1
                if gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION, timeout=0.5) == 0:
                    acks += 1
                gcs.wait("HEARTBEAT", lambda m: m.get_srcSystem() == server.system_id, timeout=0.2)
            sent = int(flood.communicate(timeout=120)[0].strip())
        finally:
            if flood.poll() is None:
                flood.kill()
                flood.wait()
        # after the flood the vehicle still answers (a command sent while its socket buffer is
        # still full is dropped by the kernel, so it is repeated as MAVLink clients do) ...
        deadline = time.monotonic() + 120
        while True:
            commands += 1
            if gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION, timeout=1.0) == 0:
                break
            assert time.monotonic() < deadline, "no answer after the flood"
        assert gcs.wait("HEARTBEAT", lambda m: m.get_srcSystem() == server.system_id, timeout=30) is not None
        with server.lock:
            received = server.offboard_link.counters.rx_datagrams - before
            sim_advance = server.t - sim0
            worst = max(worst, abs(server.vehicle.position[2] - target_z))
            assert ap.armed and not ap.crashed and server.error is None
        assert sent > 0 and 0 < received <= sent + commands  # what the socket could not hold, the kernel dropped
        assert worst < 0.5, (worst, acks, commands)  # it kept flying (the altitude hold runs on sim time)
        assert sim_advance > 0  # and its clock kept going
        assert gcs.command(M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED


def test_flood_of_10000_packets_per_second_for_1_s():
    _flood_while_flying(1.0)


@pytest.mark.slow
def test_flood_of_10000_packets_per_second_for_10_s():
    _flood_while_flying(10.0)


def test_nan_setpoints_over_the_wire_are_never_applied_and_trigger_the_offboard_loss_failsafe():
    # COM_OF_LOSS_T 5 s (sim; 2.5 s wall at speed 2): a busy machine that delays the good
    # setpoints of this test by less than that cannot trigger the failsafe early
    with running_sitl(speed=2.0, params={"COM_OF_LOSS_T": 5.0}) as (server, port), gcs_for(port) as gcs:
        ap = server.autopilot
        assert gcs.heartbeat(timeout=30)
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, timeout=30) == 0
        assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN, timeout=30) == 0
        assert server.wait_for(lambda: ap.mode is FlightMode.HOLD and not ap.landed, timeout=120)
        mask = 0b0000_1101_1111_1000
        texts = []

        def send(x):
            gcs.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, mask, x, 0.0, -3.0,
                                                       0, 0, 0, 0, 0, 0, 0, 0)

        def read(seconds):
            # keep reading, so that nothing the vehicle says is lost
            t_end = time.monotonic() + seconds
            while (m := gcs.conn.recv_match(blocking=True, timeout=max(0.0, t_end - time.monotonic()))):
                if m.get_type() == "STATUSTEXT":
                    texts.append(m)

        send(1.0)
        assert gcs.command(M.MAV_CMD_DO_SET_MODE, 1, 6, 0, timeout=30) == M.MAV_RESULT_ACCEPTED
        good_sent = 1
        t_offboard = server.t
        while server.t < t_offboard + 1.0:  # good setpoints at 20 Hz (wall) for 1 s of sim time
            send(1.0)
            good_sent += 1
            read(0.05)
        assert server.wait_for(lambda: server.counters["setpoints"] == good_sent)  # all of them handled
        with server.lock:
            good = ap.offboard
            assert ap.mode is FlightMode.OFFBOARD and good.position == (1.0, 0.0, -3.0)
        nan_sent = 0
        # a broken controller: only NaN from now on, until the vehicle gives up on it
        while nan_sent < 5 or not server.wait_for(lambda: ap.mode is not FlightMode.OFFBOARD, timeout=0.05):
            send(NAN)
            nan_sent += 1
            read(0.05)
            assert nan_sent < 2000, "no failsafe"
        assert server.wait_for(lambda: server.counters["setpoints_rejected"] == nan_sent)
        with server.lock:
            assert server.counters["setpoints"] == good_sent  # not one NaN was applied
            assert ap.offboard is good  # the last good one, never the NaN
            assert ap.mode is FlightMode.HOLD and ap.failsafe == "offboard signal lost"
            p = server.vehicle.position
            assert all(math.isfinite(x) for x in p) and p[2] < -2.0
        deadline = time.monotonic() + 30  # what the vehicle said about it is on its way
        while time.monotonic() < deadline and not (
                any("Failsafe" in t.text and t.severity == M.MAV_SEVERITY_CRITICAL for t in texts)
                and any("setpoint rejected" in t.text for t in texts)):
            read(0.1)
        assert any("Failsafe" in t.text and t.severity == M.MAV_SEVERITY_CRITICAL for t in texts), [
            t.text for t in texts]
        assert any("setpoint rejected" in t.text for t in texts)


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
        assert gcs.heartbeat(timeout=30)
        assert server.wait_for(lambda: server.t > 1.0)
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, timeout=30) == 0
        assert gcs.command(M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1, timeout=30) == M.MAV_RESULT_DENIED  # armed
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, timeout=30) == 0
        t_before = server.t
        assert gcs.command(M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1, timeout=30) == M.MAV_RESULT_ACCEPTED
        # the ack goes out first, then the vehicle restarts: wait for the restart itself
        assert server.wait_for(lambda: server.counters["reboots"] == 1)
        with server.lock:
            assert server.t < t_before and not server.autopilot.armed
            assert server.vehicle.position == (0.0, 0.0, 0.0)
        assert gcs.heartbeat(timeout=30) is not None
