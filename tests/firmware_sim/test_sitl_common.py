"""Shared helpers for the SITL tests (free loopback ports, a running vehicle, a pymavlink
ground station), plus unit tests of the pure pieces: parameter encoding, geodesy, PX4
mode encoding, attitude telemetry, mission item validation."""

from __future__ import annotations

import contextlib
import math
import os
import socket
import struct
import time

os.environ.setdefault("MAVLINK20", "1")  # mavutil speaks MAVLink 2 (and checks signatures) only with this

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as M

from firmware_sim.sitl import FlightMode, Home, SensorNoise, SitlConfig, SitlServer, custom_mode, decode_custom_mode
from firmware_sim.sitl.mission import MissionItem, validate_item
from firmware_sim.sitl.params import MAV_PARAM_TYPE_INT32, ParamStore, decode_param_value, encode_param_value
from firmware_sim.sitl.telemetry import build
from uav.px4 import mode_from_px4
from uav.so3 import euler_from_rotation, quaternion_from_rotation, rotation_from_euler

NAN = float("nan")


# ---------------------------------------------------------------------- helpers
def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def running_sitl(**overrides):
    """A vehicle in a thread, sending to a free loopback port; yields (server, port)."""
    port = free_udp_port()
    cfg = dict(offboard_port=port, offboard_local_port=0, gcs_port=None)
    cfg.update(overrides)
    server = SitlServer(SitlConfig(**cfg)).start()
    try:
        yield server, port
    finally:
        server.stop()
        assert server.error is None, server.error


class Gcs:
    """pymavlink mavutil as a ground station listening on a loopback port."""

    def __init__(self, port: int, source_system: int = 255, **kwargs):
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=source_system,
                                               source_component=190, dialect="common", **kwargs)
        # room for seconds of telemetry: a test thread the machine's load holds up loses nothing
        self.conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.mav = self.conn.mav

    def close(self):
        self.conn.close()

    def wait(self, kind, condition=lambda m: True, timeout: float = 30.0):
        """First message of type `kind` (str or list) satisfying `condition`, or None."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            msg = self.conn.recv_match(type=kind, blocking=True, timeout=min(0.2, deadline - time.monotonic()))
            if msg is not None and condition(msg):
                return msg
        return None

    def heartbeat(self, timeout: float = 30.0):
        msg = self.wait("HEARTBEAT", timeout=timeout)
        if msg is not None:
            self.conn.target_system, self.conn.target_component = msg.get_srcSystem(), msg.get_srcComponent()
        return msg

    def command(self, command: int, *params, timeout: float = 30.0):
        """COMMAND_LONG -> the COMMAND_ACK result (None: no ack)."""
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(self.conn.target_system or 1, 1, command, 0, *p)  # the heartbeat's system
        ack = self.wait("COMMAND_ACK", lambda m: m.command == command, timeout)
        return None if ack is None else ack.result

    def send_gcs_heartbeat(self):
        self.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)


@contextlib.contextmanager
def gcs_for(port: int, **kwargs):
    gcs = Gcs(port, **kwargs)
    try:
        yield gcs
    finally:
        gcs.close()


def step_until(server: SitlServer, predicate, sim_seconds: float) -> bool:
    """Step the vehicle (no thread, no network) until predicate() or sim_seconds pass."""
    end = server.t + sim_seconds
    while server.t < end:
        server.step()
        if predicate():
            return True
    return predicate()


def offline_server(**overrides) -> SitlServer:
    """A server whose links go nowhere (ephemeral ports): step it by hand."""
    cfg = dict(offboard_port=free_udp_port(), offboard_local_port=0, gcs_port=None)
    cfg.update(overrides)
    return SitlServer(SitlConfig(**cfg))


# ---------------------------------------------------------------------- unit tests
def test_int_params_are_sent_bytewise_like_px4():
    store = ParamStore()
    spec = store.spec("COM_OBL_RC_ACT")
    for value in (0, 3, -1, 123456, -2**31, 2**31 - 1):
        wire = encode_param_value(spec, value)
        assert struct.pack("<f", wire) == struct.pack("<i", value)
        assert decode_param_value(wire, MAV_PARAM_TYPE_INT32) == value


def test_param_set_validates_and_rounds_through_float32():
    store = ParamStore()
    assert store.set("MPC_XY_CRUISE", 7.1) == struct.unpack("<f", struct.pack("<f", 7.1))[0]
    for name, bad in [("MPC_XY_CRUISE", NAN), ("MPC_XY_CRUISE", math.inf), ("MPC_XY_CRUISE", 99.0),
                      ("COM_OBL_RC_ACT", 1.5), ("NO_SUCH_PARAM", 1.0)]:
        before = store.values.get(name)
        with pytest.raises(ValueError):
            store.set(name, bad)
        assert store.values.get(name) == before
    assert all(len(spec.name) <= 16 for spec in store.specs)
    assert all(spec.minimum <= spec.default <= spec.maximum for spec in store.specs)


def test_geodesy_round_trip_and_scale():
    home = Home(47.397742, 8.545594, 488.0)
    lat, lon, alt = home.to_geodetic(1000.0, -250.0, -30.0)
    assert alt == pytest.approx(518.0)
    n, e, d = home.to_local(lat, lon, alt)
    assert (n, e, d) == pytest.approx((1000.0, -250.0, -30.0), abs=1e-6)
    # one degree of latitude at 47.4 deg is 111,183 m on WGS84 (meridian arc, standard tables: 111.18 km)
    assert home.to_local(home.latitude_deg + 0.01, home.longitude_deg, 488.0)[0] == pytest.approx(1111.8, rel=2e-4)
    with pytest.raises(ValueError):
        Home(95.0, 0.0, 0.0)
    with pytest.raises(ValueError):
        Home.parse("1,2")


def test_px4_custom_mode_encoding():
    assert FlightMode.HOLD.custom_mode == (4 << 16) | (3 << 24)
    assert FlightMode.OFFBOARD.custom_mode == 6 << 16
    assert FlightMode.MISSION.custom_mode == custom_mode(4, 4)
    for mode in FlightMode:
        assert mode_from_px4(*decode_custom_mode(mode.custom_mode)) is mode
    assert mode_from_px4(1, 0) is None  # MANUAL is not flown (no RC)


def test_attitude_telemetry_agrees_with_uav_so3():
    """ATTITUDE / ATTITUDE_QUATERNION of a rotated estimate are uav.so3's Euler angles and
    quaternion of it (the telemetry uses so3's scalar twins)."""
    server = offline_server(noise=SensorNoise.none())
    try:
        rng = np.random.default_rng(3)
        for roll, pitch, yaw in rng.uniform([-1.5, -1.4, -3.1], [1.5, 1.4, 3.1], size=(20, 3)):
            r = np.asarray(rotation_from_euler(roll, pitch, yaw)).reshape(3, 3)
            est = server.vehicle.sensors.estimate
            server.vehicle.sensors.estimate = type(est)(est.position, est.velocity,
                                                        tuple(tuple(row) for row in r.tolist()), est.body_rate)
            att, quat = build("ATTITUDE", server), build("ATTITUDE_QUATERNION", server)
            assert (att.roll, att.pitch, att.yaw) == pytest.approx(tuple(float(x) for x in euler_from_rotation(r)))
            assert (att.roll, att.pitch, att.yaw) == pytest.approx((roll, pitch, yaw), abs=1e-9)
            q = quaternion_from_rotation(r)
            assert (quat.q1, quat.q2, quat.q3, quat.q4) == pytest.approx(tuple(q.tolist()))
    finally:
        server.close()


def _item(command=M.MAV_CMD_NAV_WAYPOINT, frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, x=473977420, y=85455940,
          z=10.0, p=(0.0, 2.0, 0.0, NAN)):
    return MissionItem(0, frame, command, 0, 1, *p, x, y, z)


def test_mission_item_validation():
    home = Home()
    ok = M.MAV_MISSION_ACCEPTED
    assert validate_item(_item(), home, 10000.0) == ok
    assert validate_item(_item(z=NAN), home, 10000.0) == M.MAV_MISSION_INVALID_PARAM7
    assert validate_item(_item(z=math.inf), home, 10000.0) == M.MAV_MISSION_INVALID_PARAM7
    assert validate_item(_item(p=(math.inf, 0, 0, 0)), home, 10000.0) == M.MAV_MISSION_INVALID_PARAM1
    assert validate_item(_item(x=950_000_000), home, 10000.0) == M.MAV_MISSION_INVALID_PARAM5_X
    assert validate_item(_item(frame=M.MAV_FRAME_LOCAL_NED), home, 10000.0) == M.MAV_MISSION_UNSUPPORTED_FRAME
    assert validate_item(_item(command=31337), home, 10000.0) == M.MAV_MISSION_UNSUPPORTED
    far = _item(x=int(round((home.latitude_deg + 0.2) * 1e7)))  # ~22 km north
    assert validate_item(far, home, 10000.0) == M.MAV_MISSION_INVALID_PARAM5_X
    assert validate_item(_item(command=M.MAV_CMD_NAV_TAKEOFF, x=0, y=0), home, 10000.0) == ok
    assert validate_item(_item(command=M.MAV_CMD_DO_CHANGE_SPEED, frame=M.MAV_FRAME_MISSION, x=0, y=0, z=NAN,
                               p=(1.0, 3.0, -1.0, 0.0)), home, 10000.0) == ok
    n, e, d = _item(z=10.0).local_target(home)
    assert d == pytest.approx(-10.0) and abs(n) < 0.1 and abs(e) < 0.1
