"""pymavlink's mavutil as a ground station against the running vehicle on loopback:
PX4 identity and telemetry set, commands and their acks (including refusals), message
intervals, the parameter protocol, mission upload/download and execution, offboard.
Rates are measured on the vehicle's sim clock (message timestamps), state is read under
the vehicle's lock; wall-clock timeouts only bound how long a failure takes to show."""

from __future__ import annotations

import math
import struct
import time

import pytest
from pymavlink.dialects.v20 import common as M
from test_sitl_common import gcs_for, running_sitl

from firmware_sim.sitl import FlightMode
from firmware_sim.sitl.telemetry import AUTOPILOT_CAPABILITIES, STREAMS

NAN = float("nan")
REQUIRED = ["HEARTBEAT", "SYS_STATUS", "ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED",
            "GLOBAL_POSITION_INT", "HOME_POSITION", "EXTENDED_SYS_STATE", "HIGHRES_IMU", "GPS_RAW_INT",
            "BATTERY_STATUS"]


def test_px4_identity_and_telemetry_set():
    with running_sitl() as (server, port), gcs_for(port) as gcs:
        hb = gcs.heartbeat(timeout=30)
        assert hb is not None
        assert (hb.type, hb.autopilot) == (M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4)
        assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        assert hb.custom_mode == FlightMode.HOLD.custom_mode and hb.get_srcComponent() == 1
        seen = {}
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and len(seen) < len(REQUIRED):
            msg = gcs.conn.recv_match(blocking=True, timeout=0.2)
            if msg is not None and msg.get_type() in REQUIRED:
                seen.setdefault(msg.get_type(), msg)
        assert sorted(seen) == sorted(REQUIRED)
        st = seen["SYS_STATUS"]
        for bit in (M.MAV_SYS_STATUS_SENSOR_3D_GYRO, M.MAV_SYS_STATUS_SENSOR_3D_ACCEL, M.MAV_SYS_STATUS_SENSOR_GPS,
                    M.MAV_SYS_STATUS_PREARM_CHECK):
            assert st.onboard_control_sensors_present & bit and st.onboard_control_sensors_health & bit
        home = seen["HOME_POSITION"]
        assert home.latitude == round(server.home.latitude_deg * 1e7)
        g = seen["GLOBAL_POSITION_INT"]
        assert abs(g.lat - home.latitude) < 20 and abs(g.alt - home.altitude) < 500  # noise: cm, not m
        assert seen["EXTENDED_SYS_STATE"].landed_state == M.MAV_LANDED_STATE_ON_GROUND
        imu = seen["HIGHRES_IMU"]
        assert imu.zacc == pytest.approx(-9.81, abs=0.3)
        assert seen["GPS_RAW_INT"].fix_type == M.GPS_FIX_TYPE_3D_FIX
        assert seen["BATTERY_STATUS"].battery_remaining > 90
        # AUTOPILOT_VERSION, both ways MAVSDK asks for it
        for command, params in ((M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, (1,)),
                                (M.MAV_CMD_REQUEST_MESSAGE, (M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,))):
            assert gcs.command(command, *params, timeout=30) == M.MAV_RESULT_ACCEPTED
            ver = gcs.wait("AUTOPILOT_VERSION", timeout=30)
            assert ver.capabilities == AUTOPILOT_CAPABILITIES
            assert ver.capabilities & M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        assert gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION,
                           timeout=30) == M.MAV_RESULT_ACCEPTED
        assert gcs.wait("HOME_POSITION", timeout=30) is not None


def test_refused_commands_get_denied_or_unsupported_and_change_nothing():
    with running_sitl() as (server, port), gcs_for(port) as gcs:
        assert gcs.heartbeat()
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, NAN) == M.MAV_RESULT_DENIED
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 7.0) == M.MAV_RESULT_DENIED
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, math.inf) == M.MAV_RESULT_DENIED
        assert not server.autopilot.armed
        assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN) == M.MAV_RESULT_DENIED  # disarmed
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == M.MAV_RESULT_ACCEPTED
        home_alt = server.home.altitude_m
        for alt in (math.inf, home_alt - 10.0, home_alt + 5000.0):
            assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, alt) == M.MAV_RESULT_DENIED
        assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, 95.0, 0.0, NAN) == M.MAV_RESULT_DENIED  # lat
        assert server.autopilot.mode is FlightMode.HOLD and server.autopilot.landed
        assert gcs.command(M.MAV_CMD_DO_SET_MODE, 1, 1, 0) == M.MAV_RESULT_DENIED  # MANUAL: no RC
        assert gcs.command(M.MAV_CMD_DO_SET_MODE, 1, NAN, 0) == M.MAV_RESULT_DENIED
        assert gcs.command(M.MAV_CMD_DO_SET_MODE, 1, 6, 0) == M.MAV_RESULT_DENIED  # offboard without setpoints
        assert gcs.command(M.MAV_CMD_DO_SET_MODE, 1, 4, 4) == M.MAV_RESULT_DENIED  # mission without a mission
        assert gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, NAN) == M.MAV_RESULT_DENIED
        assert gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -5) == M.MAV_RESULT_DENIED
        assert gcs.command(42424) == M.MAV_RESULT_UNSUPPORTED
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0.0) == M.MAV_RESULT_ACCEPTED
        assert server.counters["commands_denied"] >= 11


def _fly_frames(gcs, sim_seconds: float, kinds) -> dict:
    """Answer the lockstep frames (zero controls: ignored outside OFFBOARD) for `sim_seconds`
    of sim time from the first frame heard; returns the `kinds` messages stamped after that
    frame and up to the last one answered, by type. Complete: a frame is sent after all the
    telemetry of the steps before it, on the same link."""
    got = {kind: [] for kind in kinds}
    start = end = None
    last = -1
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        m = gcs.conn.recv_match(type=list(kinds) + ["HIGHRES_IMU"], blocking=True, timeout=1.0)
        if m is None:
            continue
        if m.get_type() in got:
            got[m.get_type()].append(m)
        elif m.time_usec > last:  # a frame (not a repeat of one already answered)
            last = m.time_usec
            start = m.time_usec if start is None else start
            if end is None:
                end = start + int(round(sim_seconds * 1e6))
            if m.time_usec >= end:
                break
            gcs.mav.set_actuator_control_target_send(m.time_usec, 0, 1, 1, [0.0] * 8)
    else:
        raise AssertionError("the lockstep vehicle stopped sending frames")

    def stamp(msg):
        return msg.time_usec if hasattr(msg, "time_usec") else msg.time_boot_ms * 1000
    return {kind: [m for m in msgs if start < stamp(m) <= end] for kind, msgs in got.items()}


def test_set_message_interval_changes_disables_and_restores_a_stream():
    # lockstep: the clock moves only while this test answers frames, so what is stamped when
    # is exact, whatever the machine's load
    with running_sitl(lockstep=True) as (server, port), gcs_for(port) as gcs:
        assert gcs.heartbeat(timeout=30)
        att = M.MAVLINK_MSG_ID_ATTITUDE
        _fly_frames(gcs, 0.1, ["ATTITUDE"])
        assert gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, att, 100_000, timeout=30) == M.MAV_RESULT_ACCEPTED  # 10 Hz
        stamps = [m.time_boot_ms for m in _fly_frames(gcs, 1.5, ["ATTITUDE"])["ATTITUDE"]]
        assert 14 <= len(stamps) <= 16 and all(96 <= b - a <= 104 for a, b in zip(stamps, stamps[1:]))
        assert gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, att, -1, timeout=30) == M.MAV_RESULT_ACCEPTED
        assert _fly_frames(gcs, 1.0, ["ATTITUDE"])["ATTITUDE"] == []  # off
        assert gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, 50_000,
                           timeout=30) == 0
        truth = _fly_frames(gcs, 0.2, ["HIL_STATE_QUATERNION"])["HIL_STATE_QUATERNION"]
        assert 3 <= len(truth) <= 5 and truth[0].attitude_quaternion[0] == pytest.approx(1.0, abs=1e-6)
        assert gcs.command(M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, timeout=30) == 0
        assert gcs.wait("MESSAGE_INTERVAL", timeout=30).interval_us == 50_000
        assert gcs.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, att, 0, timeout=30) == M.MAV_RESULT_ACCEPTED  # default
        stamps = _fly_frames(gcs, 1.0, ["ATTITUDE"])["ATTITUDE"]
        assert abs(len(stamps) - STREAMS["ATTITUDE"][0]) <= 1  # 50 in one second of sim time


def test_parameter_protocol_list_read_set():
    with running_sitl() as (server, port), gcs_for(port) as gcs:
        assert gcs.heartbeat(timeout=30)
        gcs.mav.param_request_list_send(1, 1)
        got = {}
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and len(got) < len(server.params):
            m = gcs.wait("PARAM_VALUE", timeout=1)
            if m is not None:
                got[m.param_id] = m
        assert len(got) == len(server.params) and {m.param_count for m in got.values()} == {len(server.params)}
        assert sorted(m.param_index for m in got.values()) == list(range(len(server.params)))
        assert got["MIS_TAKEOFF_ALT"].param_value == pytest.approx(2.5)
        # INT32 is bytewise (PX4)
        raw = got["COM_OBL_RC_ACT"]
        assert raw.param_type == M.MAV_PARAM_TYPE_INT32
        assert struct.unpack("<i", struct.pack("<f", raw.param_value))[0] == 0
        gcs.mav.param_request_read_send(1, 1, b"MPC_XY_CRUISE", -1)
        assert gcs.wait("PARAM_VALUE", lambda m: m.param_id == "MPC_XY_CRUISE", 30).param_value == pytest.approx(5.0)
        gcs.mav.param_set_send(1, 1, b"MPC_XY_CRUISE", 7.5, M.MAV_PARAM_TYPE_REAL32)
        echo = gcs.wait("PARAM_VALUE", lambda m: m.param_id == "MPC_XY_CRUISE", 30)
        assert echo.param_value == pytest.approx(7.5) and server.params["MPC_XY_CRUISE"] == pytest.approx(7.5)
        int_wire = struct.unpack("<f", struct.pack("<i", 4))[0]
        gcs.mav.param_set_send(1, 1, b"COM_OBL_RC_ACT", int_wire, M.MAV_PARAM_TYPE_INT32)
        assert gcs.wait("PARAM_VALUE", lambda m: m.param_id == "COM_OBL_RC_ACT", 30) is not None
        assert server.params["COM_OBL_RC_ACT"] == 4
        for bad in (NAN, math.inf, 1e6):  # refused: the unchanged value comes back
            gcs.mav.param_set_send(1, 1, b"MPC_XY_CRUISE", bad, M.MAV_PARAM_TYPE_REAL32)
            echo = gcs.wait("PARAM_VALUE", lambda m: m.param_id == "MPC_XY_CRUISE", 30)
            assert echo.param_value == pytest.approx(7.5)
        assert server.counters["params_rejected"] == 3


def _upload(gcs, items, mission_type=0):
    gcs.mav.mission_count_send(1, 1, len(items), mission_type)
    while True:
        req = gcs.wait(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], timeout=30)
        if req is None or req.get_type() == "MISSION_ACK":
            return req
        gcs.mav.send(items[req.seq])


def _waypoint(server, seq, north, east, alt, command=M.MAV_CMD_NAV_WAYPOINT, p=(0.0, 1.0, 0.0, NAN)):
    lat, lon, _ = server.home.to_geodetic(north, east, 0.0)
    return M.MAVLink_mission_item_int_message(1, 1, seq, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, command, 0, 1, *p,
                                             int(round(lat * 1e7)), int(round(lon * 1e7)), alt, 0)


def test_mission_upload_download_and_flight_with_progress():
    with running_sitl(speed=2.0, params={"NAV_ACC_RAD": 1.0}) as (server, port), gcs_for(port) as gcs:
        assert gcs.heartbeat()
        items = [
            _waypoint(server, 0, 0, 0, 4.0, command=M.MAV_CMD_NAV_TAKEOFF, p=(NAN, NAN, NAN, NAN)),
            _waypoint(server, 1, 6.0, 0.0, 4.0),
            M.MAVLink_mission_item_int_message(1, 1, 2, M.MAV_FRAME_MISSION, M.MAV_CMD_DO_CHANGE_SPEED, 0, 1,
                                               1.0, 3.0, -1.0, 0.0, 0, 0, NAN, 0),
            _waypoint(server, 3, 6.0, 6.0, 5.0),
            _waypoint(server, 4, 0, 0, 0, command=M.MAV_CMD_NAV_LAND, p=(NAN, NAN, NAN, NAN)),
        ]
        ack = _upload(gcs, items)
        assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED
        assert server.missions.counters["uploads"] == 1
        # download it again
        gcs.mav.mission_request_list_send(1, 1, 0)
        count = gcs.wait("MISSION_COUNT", timeout=30)
        assert count.count == len(items)
        for i, sent in enumerate(items):
            gcs.mav.mission_request_int_send(1, 1, i, 0)
            got = gcs.wait("MISSION_ITEM_INT", lambda m, i=i: m.seq == i, 30)
            assert (got.command, got.x, got.y) == (sent.command, sent.x, sent.y)
            assert got.z == pytest.approx(sent.z, nan_ok=True)
        gcs.mav.mission_ack_send(1, 1, M.MAV_MISSION_ACCEPTED, 0)
        # fly it: arm, mission mode, watch progress
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == M.MAV_RESULT_ACCEPTED
        assert gcs.command(M.MAV_CMD_MISSION_START, 0, len(items) - 1) == M.MAV_RESULT_ACCEPTED
        reached = []
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and len(reached) < len(items):
            m = gcs.wait("MISSION_ITEM_REACHED", timeout=1)
            if m is not None and (not reached or m.seq != reached[-1]):
                reached.append(m.seq)
        assert reached == list(range(len(items)))
        assert server.wait_for(lambda: not server.autopilot.armed, timeout=120)  # landed, auto-disarmed
        with server.lock:
            end = server.vehicle.position
            assert math.hypot(end[0], end[1]) < 1.5 and end[2] == 0.0 and not server.autopilot.crashed
        cur = gcs.wait("MISSION_CURRENT", timeout=30)
        assert cur.mission_state == M.MISSION_STATE_COMPLETE and cur.total == len(items)


def test_mission_upload_refusals():
    with running_sitl() as (server, port), gcs_for(port) as gcs:
        assert gcs.heartbeat()
        bad = [_waypoint(server, 0, 5, 0, 5.0), _waypoint(server, 1, 5, 5, NAN)]
        ack = _upload(gcs, bad)
        with server.lock:
            assert ack.type == M.MAV_MISSION_INVALID_PARAM7 and server.autopilot.mission == []
        unsupported = [_waypoint(server, 0, 5, 0, 5.0, command=M.MAV_CMD_NAV_VTOL_TAKEOFF)]
        assert _upload(gcs, unsupported).type == M.MAV_MISSION_UNSUPPORTED
        gcs.mav.mission_count_send(1, 1, 60_000, 0)
        assert gcs.wait("MISSION_ACK", timeout=30).type == M.MAV_MISSION_NO_SPACE
        # fence and rally are stored (not enforced); clear all empties everything
        fence = [M.MAVLink_mission_item_int_message(1, 1, 0, M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION,
                                                    0, 1, 100.0, 0, 0, 0, 473977420, 85455940, 0, 1)]
        assert _upload(gcs, fence, mission_type=1).type == M.MAV_MISSION_ACCEPTED
        gcs.mav.mission_clear_all_send(1, 1, M.MAV_MISSION_TYPE_ALL)
        assert gcs.wait("MISSION_ACK", timeout=30).type == M.MAV_MISSION_ACCEPTED
        assert server.missions.plans == {0: [], 1: [], 2: []}


def test_arm_takeoff_offboard_position_and_land_over_mavlink():
    with running_sitl(speed=2.0) as (server, port), gcs_for(port) as gcs:
        assert gcs.heartbeat(timeout=30)
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, timeout=30) == M.MAV_RESULT_ACCEPTED
        assert gcs.wait("HEARTBEAT", lambda m: m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 30) is not None
        assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, server.home.altitude_m + 3.0,
                           timeout=30) == 0
        assert gcs.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == M.MAV_LANDED_STATE_IN_AIR, 120)
        assert gcs.wait("LOCAL_POSITION_NED", lambda m: m.z < -2.6, 120) is not None
        mask = 0b0000_1101_1111_1000  # position + yaw

        t0 = time.monotonic()

        def send():
            gcs.mav.set_position_target_local_ned_send(int((time.monotonic() - t0) * 1000), 1, 1,
                                                       M.MAV_FRAME_LOCAL_NED, mask, 3.0, 2.0, -4.0, 0, 0, 0,
                                                       0, 0, 0, 0.0, 0.0)

        send()
        assert gcs.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0,
                           timeout=30) == M.MAV_RESULT_ACCEPTED
        assert gcs.wait("HEARTBEAT", lambda m: m.custom_mode == FlightMode.OFFBOARD.custom_mode, 30) is not None
        arrived = None
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and arrived is None:
            send()
            m = gcs.wait("LOCAL_POSITION_NED", timeout=0.1)
            if m is not None and math.dist((m.x, m.y, m.z), (3.0, 2.0, -4.0)) < 0.3:
                arrived = m
        assert arrived is not None
        assert gcs.command(M.MAV_CMD_NAV_LAND, timeout=30) == M.MAV_RESULT_ACCEPTED
        assert gcs.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == M.MAV_LANDED_STATE_ON_GROUND, 120)
        assert gcs.wait("HEARTBEAT", lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 120) is not None
        with server.lock:
            assert server.counters["setpoints"] > 10 and server.counters["setpoints_rejected"] == 0


def test_return_to_launch_climbs_returns_and_lands():
    params = {"RTL_RETURN_ALT": 6.0, "RTL_DESCEND_ALT": 4.0, "RTL_MIN_DIST": 2.0}
    with running_sitl(speed=2.0, params=params) as (server, port), gcs_for(port) as gcs:
        assert gcs.heartbeat(timeout=30)
        assert gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, timeout=30) == 0
        assert gcs.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN, NAN, timeout=30) == 0
        assert gcs.wait("LOCAL_POSITION_NED", lambda m: m.z < -2.2, 120) is not None
        lat, lon, _ = server.home.to_geodetic(8.0, 0.0, 0.0)
        gcs.mav.command_int_send(1, 1, M.MAV_FRAME_GLOBAL, M.MAV_CMD_DO_REPOSITION, 0, 0, -1, 1, 0, NAN,
                                 int(round(lat * 1e7)), int(round(lon * 1e7)), server.home.altitude_m + 3.0)
        assert gcs.wait("COMMAND_ACK", lambda m: m.command == M.MAV_CMD_DO_REPOSITION, 30).result == 0
        assert gcs.wait("LOCAL_POSITION_NED", lambda m: m.x > 7.0, 120) is not None
        assert gcs.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH, timeout=30) == 0
        top = gcs.wait("LOCAL_POSITION_NED", lambda m: m.z < -5.5, 120)
        assert top is not None and top.x > 5.0  # climbed before coming back
        assert gcs.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == M.MAV_LANDED_STATE_ON_GROUND, 300)
        with server.lock:
            p = server.vehicle.position
            assert math.hypot(p[0], p[1]) < 1.5
