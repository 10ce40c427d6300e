"""PX4 behaviour clients depend on: the mode after an automatic disarm and the arming
refusal's wording (commander), MAVLink FTP answers for every opcode, SYS_STATUS health
without false fence flags, battery fields in MAVLink's units."""

from __future__ import annotations

import math
import struct

from pymavlink.dialects.v20 import common as M
from test_sitl_common import gcs_for, offline_server, running_sitl, step_until

from firmware_sim.sitl import FlightMode
from firmware_sim.sitl.ftp import DATA_MAX, ERR, OP
from firmware_sim.sitl.telemetry import build

NAN = float("nan")


def test_after_auto_land_disarm_the_vehicle_returns_to_hold_and_arms_again():
    server = offline_server()
    try:
        ap = server.autopilot
        assert ap.arm() == (M.MAV_RESULT_ACCEPTED, None)
        assert ap.takeoff()[0] == M.MAV_RESULT_ACCEPTED
        assert step_until(server, lambda: ap.mode is FlightMode.HOLD and not ap.landed, 15.0)
        assert ap.land()[0] == M.MAV_RESULT_ACCEPTED
        assert step_until(server, lambda: not ap.armed, 30.0)  # landed, then COM_DISARM_LAND
        assert ap.mode is FlightMode.HOLD  # PX4: back to the last mode that allows arming
        assert ap.arm() == (M.MAV_RESULT_ACCEPTED, None)  # a second client's plain arm()
    finally:
        server.close()


def test_arming_in_land_is_refused_with_px4s_wording_and_a_failsafe_mode_is_not_kept():
    server = offline_server()
    try:
        ap = server.autopilot
        assert ap.set_mode(FlightMode.LAND)[0] == M.MAV_RESULT_ACCEPTED  # allowed while disarmed
        result, text = ap.arm()
        assert result == M.MAV_RESULT_DENIED and text == "Arming denied: Resolve system health failures first"
        assert any("mode not suitable for arming" in e[2] for e in ap.events if e[0] == "text")
        assert ap.arm(force=True)[0] == M.MAV_RESULT_ACCEPTED  # 21196 forces, as in PX4
        ap.disarm(force=True)
        assert ap.mode is FlightMode.HOLD  # Land was never a mode to return to
        # an offboard failsafe's Land does not become the mode after disarm either
        assert ap.set_mode(FlightMode.POSCTL)[0] == M.MAV_RESULT_ACCEPTED
        assert ap.arm()[0] == M.MAV_RESULT_ACCEPTED
        ap._failsafe("offboard signal lost", FlightMode.LAND)
        assert ap.mode is FlightMode.LAND
        ap.disarm(force=True)
        assert ap.mode is FlightMode.POSCTL  # the operator's last choice
    finally:
        server.close()


def test_sys_status_health_has_no_false_fence_breach_and_battery_units():
    server = offline_server(params={"SIM_BAT_DRAIN": 60.0, "SIM_BAT_MIN_PCT": 0.0})
    try:
        ap, bat = server.autopilot, server.vehicle.battery
        ap.arm()
        ap.takeoff()
        step_until(server, lambda: bat.remaining < 0.10, 60.0)  # drains in 60 s while armed
        msg = build("SYS_STATUS", server)
        fence = M.MAV_SYS_STATUS_GEOFENCE
        assert not msg.onboard_control_sensors_present & fence and not msg.onboard_control_sensors_enabled & fence
        assert msg.onboard_control_sensors_health & fence  # MAVProxy reads a clear bit as "fence breach"
        assert msg.voltage_battery == round(bat.voltage * 1000)  # mV
        assert msg.current_battery == round(bat.current_a * 100)  # cA
        assert msg.battery_remaining == math.ceil(bat.remaining * 100 - 1e-9)  # %
        st = build("BATTERY_STATUS", server)
        assert st.voltages[0] == msg.voltage_battery and st.voltages[1] == 65535
        assert st.current_battery == msg.current_battery and st.battery_remaining == msg.battery_remaining
        assert st.current_consumed == int(bat.consumed_mah) and st.energy_consumed == int(bat.energy_j / 100)
        assert st.charge_state == M.MAV_BATTERY_CHARGE_STATE_LOW and st.time_remaining > 0
        assert 10 < bat.current_a < 60 and 13.0 < bat.voltage < 17.0  # a 4S pack at hover power
    finally:
        server.close()


# ---------------------------------------------------------------------- MAVLink FTP over pymavlink
def _ftp(gcs, seq, opcode, session=0, offset=0, data=b"", size=None):
    """One FTP request -> the list of reply payloads (seq, session, opcode, size, req, burst, offset, data)."""
    header = struct.pack("<HBBBBBxI", seq, session, opcode, len(data) if size is None else size, 0, 0, offset)
    gcs.mav.file_transfer_protocol_send(0, 1, 1, list((header + data).ljust(251, b"\0")))
    replies = []
    while True:
        m = gcs.wait("FILE_TRANSFER_PROTOCOL", timeout=10 if not replies else 0.5)
        if m is None:
            return replies
        raw = bytes(m.payload)
        fields = struct.unpack_from("<HBBBBBxI", raw)
        replies.append(fields + (raw[12:12 + fields[3]],))
        if opcode != OP["BurstReadFile"] or fields[5] or fields[2] == OP["NAK"]:
            return replies


def test_ftp_list_open_read_burst_terminate_and_a_nak_for_everything_else():
    with running_sitl() as (server, port), gcs_for(port) as gcs:
        assert gcs.heartbeat(timeout=30)
        (r,) = _ftp(gcs, 10, OP["ListDirectory"], data=b"/\0")
        assert r[0] == 11 and r[2] == OP["ACK"] and r[4] == OP["ListDirectory"]
        assert r[7].split(b"\0")[:2] == [b"Detc", b"Dfs"]
        (r,) = _ftp(gcs, 12, OP["ListDirectory"], data=b"/fs\0")
        name, size = r[7].split(b"\0")[0][1:].split(b"\t")
        assert name == b"params.txt" and int(size) > 1000
        assert _ftp(gcs, 14, OP["ListDirectory"], offset=1, data=b"/fs\0")[0][7][0] == ERR["EOF"]
        (r,) = _ftp(gcs, 16, OP["OpenFileRO"], session=163, data=b"/fs/params.txt\0")  # MAVProxy picks 163
        assert r[2] == OP["ACK"] and struct.unpack("<I", r[7])[0] == int(size)
        session = r[1]
        assert session == 163  # the client's session id (MAVProxy drops replies for another)
        assert _ftp(gcs, 16, OP["OpenFileRO"], session=163, data=b"/fs/params.txt\0") == [r]  # a retry
        assert list(server.ftp.sessions) == [163] and server.ftp.counters["repeats"] == 1
        (first,) = _ftp(gcs, 18, OP["ReadFile"], session=session, offset=0, size=DATA_MAX)
        assert first[2] == OP["ACK"] and len(first[7]) == DATA_MAX
        chunks = _ftp(gcs, 20, OP["BurstReadFile"], session=session, offset=0, size=DATA_MAX)
        content = b"".join(c[7] for c in chunks)
        assert chunks[-1][5] == 1 and len(content) == int(size) and content.startswith(first[7])
        assert b"MIS_TAKEOFF_ALT\t2.5\n" in content and [c[6] for c in chunks] == list(range(0, int(size), DATA_MAX))
        assert _ftp(gcs, 22, OP["ReadFile"], session=session, offset=int(size))[0][7][0] == ERR["EOF"]
        assert _ftp(gcs, 24, OP["TerminateSession"], session=session)[0][2] == OP["ACK"]
        assert _ftp(gcs, 26, OP["ReadFile"], session=session)[0][7][0] == ERR["InvalidSession"]
        assert _ftp(gcs, 28, OP["OpenFileRO"], data=b"@PARAM/param.pck\0")[0][7][0] == ERR["FileNotFound"]
        for op in ("CreateFile", "WriteFile", "RemoveFile", "CreateDirectory", "RemoveDirectory", "OpenFileWO",
                   "TruncateFile", "Rename"):
            (r,) = _ftp(gcs, 30, OP[op], data=b"/fs/x\0")
            assert r[2] == OP["NAK"] and r[7][0] == ERR["FileProtected"], op
        for op in (0, 99, 200):
            (r,) = _ftp(gcs, 32, op)
            assert r[2] == OP["NAK"] and r[4] == op and r[7][0] == ERR["UnknownCommand"]
        assert _ftp(gcs, 34, OP["ResetSessions"])[0][2] == OP["ACK"]
        assert server.status()["ftp"]["requests"] >= 20
