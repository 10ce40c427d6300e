"""What the controller knows of the vehicle, tracked from the vehicle's MAVLink messages.

Owns `VehicleState`: the vehicle clock, armed flag and PX4 mode (HEARTBEAT, decoded by
`uav.px4`), the estimate (`estimation.NavigationFilter` fed by HIGHRES_IMU and
LOCAL_POSITION_NED; attitude and body rate from ATTITUDE_QUATERNION through `uav.so3`), home
and ground truth (HOME_POSITION, HIL_STATE_QUATERNION), landed state, command answers and
status texts; and the questions asked of them (is the estimate stale, the state for a
tracker, the heading).
Must not: send anything, know the phase, decide anything about the flight (the flight
reacts to what it reads here: `firmware_sim.controller.fly`); import torch.

Every message that carries a vehicle time first calls the flight's `on_clock(t)` hook (which
may detect a restart and `reset()` this state) and then applies its content, so a message
of a restarted vehicle lands in the fresh state.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np

from firmware_sim.controller.estimation import NavigationFilter
from firmware_sim.controller.link import mavlink as M
from uav.dynamics import QuadState
from uav.errors import InputError
from uav.px4 import decode_custom_mode
from uav.so3 import rotation_rows_from_quaternion, yaw_from_rotation_rows

__all__ = ["VehicleState"]

_E2_WGS84 = 6.69437999014e-3  # WGS84 first eccentricity squared
_A_WGS84 = 6378137.0  # WGS84 semi-major axis [m]


class VehicleState:
    """The vehicle as last reported (module docstring).

    on_clock(t): called with the vehicle time [s] of every stamped message before `vt` moves
    on; on_note(text): an event worth logging (a refused command).
    `statustext` (the vehicle's last 30 texts) is kept across `reset()`, the rest is not.
    """

    def __init__(self, on_clock: Callable[[float], None], on_note: Callable[[str], None]):
        self.on_clock = on_clock
        self.on_note = on_note
        self.nav = NavigationFilter()
        self.statustext: list[str] = []
        self.reset()

    def reset(self) -> None:
        """Forget the vehicle (it restarted): everything but the status texts."""
        self.nav.reset()
        self.rotation: np.ndarray | None = None  # attitude, body -> world
        self.body_rate = np.zeros(3)
        self.t_attitude: float | None = None
        self.t_imu: float | None = None
        self.wall_any: float | None = None  # wall time of the last estimate message of any kind
        self.frame_us: int | None = None  # time_usec of the last HIGHRES_IMU (the lockstep frame)
        self.vt: float | None = None  # vehicle time [s] of the newest stamped message
        self.armed = False
        self.mode_main = self.mode_sub = None
        self.landed_state = None
        self.crashed = False
        self.home_geo = None  # (lat, lon, alt) of HOME_POSITION
        self._geo_scale = None  # (lat0, m per degree of latitude, of longitude) of home_geo
        self.home_local = np.zeros(3)
        self.truth = None  # (t, ned (3,))
        self.acks: dict = {}  # command id -> last MAV_RESULT
        self.last_wall: float | None = None  # wall time the vehicle last spoke

    # ------------------------------------------------------------------ reading messages
    def read_heartbeat(self, msg) -> tuple[bool, bool]:
        """The mode of a HEARTBEAT; returns (armed flag, emergency reported). The armed flag
        is not applied here: the flight compares it with `armed` first."""
        self.mode_main, self.mode_sub = decode_custom_mode(msg.custom_mode)
        return bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED), msg.system_status == M.MAV_STATE_EMERGENCY

    def read(self, kind: str, msg) -> bool:
        """Apply one message from the vehicle (not a HEARTBEAT); True if it completes a
        lockstep frame (HIGHRES_IMU). Malformed content raises InputError before anything
        of it is applied."""
        if kind == "ATTITUDE_QUATERNION":
            t = msg.time_boot_ms * 1e-3
            r = np.array(rotation_rows_from_quaternion((msg.q1, msg.q2, msg.q3, msg.q4)))
            rates = (msg.rollspeed, msg.pitchspeed, msg.yawspeed)
            if not all(map(math.isfinite, rates)):
                raise InputError("body rate not finite")
            w = np.array(rates, dtype=float)
            self._clock(t)
            self.rotation, self.body_rate, self.t_attitude = r, w, t
            self.wall_any = time.monotonic()
        elif kind == "LOCAL_POSITION_NED":
            t = msg.time_boot_ms * 1e-3
            self._clock(t)
            self.nav.update_position(t, (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz))
            self.wall_any = time.monotonic()
        elif kind == "HIGHRES_IMU":
            t = msg.time_usec * 1e-6
            self._clock(t)
            if self.rotation is not None:
                self.nav.predict_imu(t, self.rotation, (msg.xacc, msg.yacc, msg.zacc))
            self.t_imu = t
            self.wall_any = time.monotonic()
            self.frame_us = int(msg.time_usec)
            return True
        elif kind == "HIL_STATE_QUATERNION":
            if self.home_geo is not None:
                self.truth = (msg.time_usec * 1e-6, self.geo_to_local(msg.lat * 1e-7, msg.lon * 1e-7,
                                                                      msg.alt * 1e-3))
        elif kind == "HOME_POSITION":
            vals = (msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
            if all(math.isfinite(v) for v in vals):
                self.home_geo = vals
                self.home_local = np.array([msg.x, msg.y, msg.z], dtype=float)
        elif kind == "EXTENDED_SYS_STATE":
            self.landed_state = msg.landed_state
        elif kind == "COMMAND_ACK":
            key = int(msg.command)
            self.acks[key] = int(msg.result)
            if msg.result != M.MAV_RESULT_ACCEPTED:
                self.on_note(f"command {key} answered {msg.result}")
        elif kind == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode(errors="replace")
            self.statustext.append(text.rstrip("\x00"))
            del self.statustext[:-30]
        return False

    def _clock(self, t: float) -> None:
        self.on_clock(t)
        if self.vt is None or t > self.vt:
            self.vt = t

    def geo_to_local(self, lat: float, lon: float, alt: float) -> np.ndarray:
        """Local NED [m] of a WGS84 position, about HOME_POSITION (flat earth at home)."""
        lat0, lon0, alt0 = self.home_geo
        if self._geo_scale is None or self._geo_scale[0] != lat0:  # metres per degree, once per home
            phi = math.radians(lat0)
            s2 = 1.0 - _E2_WGS84 * math.sin(phi) ** 2
            self._geo_scale = (lat0, _A_WGS84 * (1.0 - _E2_WGS84) / s2**1.5 * math.pi / 180.0,
                               _A_WGS84 / math.sqrt(s2) * math.cos(phi) * math.pi / 180.0)
        _, m_lat, m_lon = self._geo_scale
        dlon = (lon - lon0 + 180.0) % 360.0 - 180.0
        return self.home_local + np.array([(lat - lat0) * m_lat, dlon * m_lon, alt0 - alt])

    # ------------------------------------------------------------------ questions
    def in_mode(self, main: int, sub: int | None = None) -> bool:
        """The last HEARTBEAT showed PX4 main mode `main` (and sub mode `sub`, if given)."""
        return self.mode_main == main and (sub is None or self.mode_sub == sub)

    def estimate_stale(self, timeout_s: float, lockstep: bool) -> bool:
        """No position report or attitude for `timeout_s` vehicle seconds (or, in real time,
        no estimate message at all for 4 x max(timeout_s, 0.5) wall seconds)."""
        if self.vt is None:
            return True
        if self.nav.age(self.vt) > timeout_s:
            return True
        if self.t_attitude is None or self.vt - self.t_attitude > timeout_s:
            return True
        if lockstep:  # the vehicle's clock waits for us: vehicle time says it all
            return False
        return self.wall_any is None or time.monotonic() - self.wall_any > max(timeout_s, 0.5) * 4

    def no_messages(self) -> bool:
        """No estimate message for 0.5 wall seconds."""
        return self.wall_any is None or time.monotonic() - self.wall_any > 0.5

    def quad_state(self) -> QuadState:
        """The estimate as a tracker's state (batch 1)."""
        return QuadState(self.nav.position[None], self.nav.velocity[None], self.rotation[None], self.body_rate[None])

    def yaw(self) -> float:
        """Heading of the attitude [rad]."""
        return yaw_from_rotation_rows(self.rotation)

    def fresh_truth(self):
        """Ground-truth position (3,) if it is within 0.05 s of the vehicle time, else None."""
        if self.truth is not None and self.vt is not None and abs(self.truth[0] - self.vt) < 0.05:
            return self.truth[1]
        return None
