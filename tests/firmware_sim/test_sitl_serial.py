"""MAVLink over a serial pseudo-terminal at a set baud rate (the UART of Fig. 4.3): a
pymavlink client on the pty hears the vehicle and commands it, and the link never sends
more than baud / 10 bytes per second (checked on the link's own clock, a fake one here,
so the bound is exact whatever the machine's load)."""

from __future__ import annotations

import os

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as M
from test_sitl_common import running_sitl

from firmware_sim.sitl.mavlink_link import PtyLink

pytest.importorskip("serial", reason="pymavlink's serial connections need pyserial")


def _serial_client(path: str, baud: int):
    return mavutil.mavlink_connection(path, baud=baud, source_system=255, dialect="common")


def test_pty_link_carries_telemetry_and_commands():
    with running_sitl(serial_baud=57600) as (server, port):
        link = server.serial_link
        assert link.slave_path.startswith("/dev/")
        client = _serial_client(link.slave_path, 57600)
        try:
            hb = client.wait_heartbeat(timeout=30)
            assert hb is not None and hb.autopilot == M.MAV_AUTOPILOT_PX4
            client.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
            ack = client.recv_match(type="COMMAND_ACK", blocking=True, timeout=30)
            assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED and server.autopilot.armed
            assert client.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=30) is not None
        finally:
            client.close()


class _Clock:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


def test_pty_link_budget_is_baud_over_10_bytes_per_second():
    clock = _Clock()
    link = PtyLink("serial", 9600, 1, 1, clock=clock)
    reader = os.open(link.slave_path, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY)
    try:
        attitude = M.MAVLink_attitude_message(0, 0.1, 0.2, 0.3, 0, 0, 0)
        heartbeat = M.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)
        size = max(len(link.pack(attitude)), len(link.pack(heartbeat)))
        start, received = link.counters.tx_bytes, 0
        for step in range(2000):  # 20 s: 10 messages every 10 ms, far more than 960 B/s
            clock.now += 0.01
            link.send_many([attitude] * 10 if step % 100 else [attitude] * 9 + [heartbeat])  # + 1 Hz heartbeat
            try:
                received += len(os.read(reader, 65536))
            except BlockingIOError:
                pass
        sent = link.counters.tx_bytes - start
        # 960 B/s over 20 s plus the 0.1 s burst; heartbeats go out even beyond the budget,
        # but are charged to it, so the average holds (one message of slack)
        assert 960 * 20.0 - 2 * size <= sent <= 960 * 20.0 + 96 + size
        assert link.counters.tx_dropped > 0
        assert received <= sent
    finally:
        os.close(reader)
        link.close()


def test_pty_link_drops_what_does_not_fit_but_heartbeats_go_out():
    with running_sitl(serial_baud=9600) as (server, port):
        link = server.serial_link
        client = _serial_client(link.slave_path, 9600)
        try:
            assert client.wait_heartbeat(timeout=30) is not None
            # the GCS streams (~4 kB/s) do not fit into 9600 baud
            assert server.wait_for(lambda: link.counters.tx_dropped > 0)
            assert client.recv_match(type="HEARTBEAT", blocking=True, timeout=30) is not None
        finally:
            client.close()
