"""The simulated vehicle's autopilot: arming, the flight-mode state machine and commands
(PX4's commander), with navigation, failsafes and the control law in their own modules.

Owns `Autopilot`: arming state and pre-arm checks, the mode machine (HOLD, TAKEOFF, LAND,
RTL, MISSION, OFFBOARD, POSCTL) and mode entry, the commands (arm, disarm, set mode,
takeoff, land, return, reposition, change speed, mission and mission current, offboard
setpoints) and `update`, run once per physics step on the autopilot's own estimate
(`sensors.Estimate`): land detector and failsafes (`failsafe.Failsafes`), then the
navigation target (`navigator.Navigator`) or a low-level offboard setpoint, then the
control law (`control.Controller`, whose rate loop uses the gyro, as PX4's does), which
turns it into the collective thrust [N] and body torque [N m] fed to `uav.dynamics`.

Offboard setpoints arrive already validated (NaN/inf/out-of-range are refused by the
MAVLink side, `setpoints.py`, and never reach this module). Commands return (MAV_RESULT,
reason text or None); events for the MAVLink side (STATUSTEXT, MISSION_CURRENT,
MISSION_ITEM_REACHED) are queued in `events`.
Must not: do I/O, know about sockets, step the physics.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

from firmware_sim.sitl.control import Controller, OffboardSetpoint
from firmware_sim.sitl.failsafe import LANDED_AFTER_S, Failsafes
from firmware_sim.sitl.geodesy import Home
from firmware_sim.sitl.mission import MissionItem
from firmware_sim.sitl.navigator import Navigator
from firmware_sim.sitl.params import ParamStore
from uav.dynamics import QuadrotorParams
from uav.px4 import FlightMode
from uav.so3 import yaw_from_rotation_rows

__all__ = ["Autopilot", "OffboardSetpoint", "ACCEPTED", "DENIED", "TEMPORARILY_REJECTED", "UNSUPPORTED", "FAILED",
           "ARM_FORCE_MAGIC"]

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
TEMPORARILY_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = mavlink.MAV_RESULT_DENIED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
FAILED = mavlink.MAV_RESULT_FAILED

ARM_FORCE_MAGIC = 21196.0  # param2 of MAV_CMD_COMPONENT_ARM_DISARM that skips the checks
# Modes in which PX4 refuses to arm (mode_req_prevent_arming): the vehicle must be flying to use them.
_PREVENTS_ARMING = (FlightMode.LAND, FlightMode.RTL)


class Autopilot(Navigator, Failsafes):
    """PX4-style autopilot for one simulated quadrotor.

    quad: the physical parameters (mass, thrust and torque limits); params: the live
    parameter table; home: the home point (local NED origin).
    """

    def __init__(self, quad: QuadrotorParams, params: ParamStore, home: Home):
        self.quad, self.home = quad, home
        # The live values dict (ParamStore.set updates it in place): plain dict lookups in
        # the 250 Hz loop instead of a method call per parameter.
        self.params = params.values
        self.events: list[tuple] = []
        self.reset()

    def reset(self) -> None:
        """Power-on state: disarmed, landed, HOLD, no mission progress, a fresh controller."""
        self.t = 0.0
        self.armed = False
        self.mode = FlightMode.HOLD
        self._mode_after_disarm = FlightMode.HOLD  # PX4 UserModeIntention: _nav_state_after_disarming
        self.landed = True
        self.crashed = False
        self.failsafe: str | None = None
        self._contact_s = LANDED_AFTER_S
        self._air_s = 0.0
        self._t_armed = 0.0
        self._t_landed = 0.0
        self._flew_since_arm = False
        self.mission: list[MissionItem] = []
        self.mission_seq = 0
        self.mission_state = mavlink.MISSION_STATE_NO_MISSION
        self._mission_phase: dict = {}
        self._jump_counts: dict[int, int] = {}
        self._speed_override: float | None = None
        self.offboard: OffboardSetpoint | None = None
        self._gcs_seen_at: float | None = None
        self._dll_triggered = False
        self._battery_level = 2  # 2 ok, 1 low warned, 0 critical handled
        self._hold = [0.0, 0.0, 0.0]
        self._takeoff_target = [0.0, 0.0, -2.5]
        self._land_xy = [0.0, 0.0]
        self._rtl: dict = {}
        self.control = Controller(self.quad, self.params)
        # what was last applied (telemetry: ATTITUDE_TARGET, VFR_HUD)
        self.last_thrust = 0.0
        self.last_torque = (0.0, 0.0, 0.0)
        self._estimate = None

    # ------------------------------------------------------------------ events
    def _text(self, severity: int, text: str) -> None:
        self.events.append(("text", severity, text))

    def _set_mission_seq(self, seq: int) -> None:
        self.mission_seq = seq
        self.events.append(("mission_current", seq))

    # ------------------------------------------------------------------ state helpers
    def _here(self) -> list:
        est = self._estimate
        return list(est.position) if est is not None else [0.0, 0.0, 0.0]

    def _yaw_here(self) -> float:
        est = self._estimate
        return yaw_from_rotation_rows(est.rotation) if est is not None else 0.0

    def _enter(self, mode: FlightMode, hold_at=None, user: bool = True) -> None:
        """Switch mode and initialise its navigation state. user: a mode the operator (or the
        mission / navigator) chose, not a failsafe; as in PX4's commander, the last such mode
        that allows arming is the one the vehicle returns to when it disarms."""
        previous = self.mode
        self.mode = mode
        if user and mode not in _PREVENTS_ARMING and mode is not FlightMode.TAKEOFF:
            self._mode_after_disarm = mode
        here = self._here()
        if mode in (FlightMode.HOLD, FlightMode.POSCTL):
            self._hold = list(hold_at) if hold_at is not None else here
        elif mode is FlightMode.LAND:
            self._land_xy = [here[0], here[1]]
        elif mode is FlightMode.RTL:
            self._rtl = {"phase": "climb", "t": self.t}
        elif mode is FlightMode.MISSION:
            self._mission_phase = {}
            if self.mission_state in (mavlink.MISSION_STATE_NOT_STARTED, mavlink.MISSION_STATE_PAUSED,
                                      mavlink.MISSION_STATE_COMPLETE):
                if self.mission_state == mavlink.MISSION_STATE_COMPLETE:
                    self._set_mission_seq(0)
                    self._jump_counts = {}
                self.mission_state = mavlink.MISSION_STATE_ACTIVE
        if previous is FlightMode.MISSION and mode is not FlightMode.MISSION and \
                self.mission_state == mavlink.MISSION_STATE_ACTIVE:
            self.mission_state = mavlink.MISSION_STATE_PAUSED
        if mode is not previous:
            self.events.append(("mode", mode))

    @property
    def landed_state(self) -> int:
        """MAV_LANDED_STATE for EXTENDED_SYS_STATE."""
        if self.landed:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self.mode is FlightMode.TAKEOFF:
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        if self.mode is FlightMode.LAND or (self.mode is FlightMode.RTL and self._rtl.get("phase") == "land"):
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR

    def prearm_ok(self) -> tuple[bool, str | None]:
        """PX4-style pre-arm checks (SYS_STATUS PREARM_CHECK bit)."""
        if self.crashed:
            return False, "vehicle crashed: reboot to reset"
        if self._battery_level == 0:
            return False, "battery critical"
        if self._estimate is None:
            return False, "no state estimate yet"
        return True, None

    # ------------------------------------------------------------------ commands
    def arm(self, force: bool = False) -> tuple[int, str | None]:
        if self.armed:
            return ACCEPTED, None
        if not force:
            ok, why = self.prearm_ok()
            if not ok:
                return DENIED, f"Arming denied: {why}"
            if not self.landed:
                return DENIED, "Arming denied: not landed"
            if self.mode is FlightMode.MISSION and not self.mission:
                return DENIED, "Arming denied: no mission"
            if self.mode is FlightMode.OFFBOARD and not self._offboard_fresh():
                return DENIED, "Arming denied: no offboard setpoints"
            if self.mode in _PREVENTS_ARMING:
                # PX4's wording: the generic refusal, the reason as a separate report
                self._text(mavlink.MAV_SEVERITY_INFO, "Preflight Fail: mode not suitable for arming, switch mode first")
                return DENIED, "Arming denied: Resolve system health failures first"
        self.armed = True
        self._t_armed = self.t
        self._flew_since_arm = False
        self.control.reset_integrators()
        self.control.yaw_sp = self._yaw_here()
        self.control.yaw_initialized = True
        if self.mode is FlightMode.HOLD and self.landed:
            self._hold = self._here()
        self._text(mavlink.MAV_SEVERITY_INFO, "Armed by external command")
        return ACCEPTED, None

    def disarm(self, force: bool = False, reason: str = "external command") -> tuple[int, str | None]:
        if not self.armed:
            return ACCEPTED, None
        if not force and not self.landed:
            return DENIED, "Disarming denied: not landed"
        self.armed = False
        self.control.reset_integrators()
        self._text(mavlink.MAV_SEVERITY_INFO, f"Disarmed by {reason}")
        if self.mode is not self._mode_after_disarm:
            # PX4 (commander, UserModeIntention::onDisarm): after a disarm the vehicle goes back
            # to the last mode the operator chose that allows arming (Hold at boot), so Land,
            # Return or a failsafe's mode does not outlive the flight and a plain arm works.
            self._enter(self._mode_after_disarm, user=False)
        return ACCEPTED, None

    def set_mode(self, mode: FlightMode) -> tuple[int, str | None]:
        if mode is self.mode:
            return ACCEPTED, None
        if mode is FlightMode.OFFBOARD and not self._offboard_fresh():
            return DENIED, "Switching to Offboard denied: no recent setpoints"
        if mode is FlightMode.MISSION and not self.mission:
            return DENIED, "Switching to Mission denied: no mission"
        if mode is FlightMode.TAKEOFF:
            return self.takeoff()
        if mode is FlightMode.LAND and self.landed:
            self._enter(mode)
            return ACCEPTED, None
        self._enter(mode)
        return ACCEPTED, None

    def takeoff(self, altitude_amsl: float = math.nan, north: float = math.nan, east: float = math.nan,
                yaw: float = math.nan) -> tuple[int, str | None]:
        """MAV_CMD_NAV_TAKEOFF: NaN altitude -> MIS_TAKEOFF_ALT above home; NaN position -> here."""
        if not self.armed:
            return DENIED, "Takeoff denied: disarmed"
        here = self._here()
        if math.isnan(altitude_amsl):
            down = -self.params["MIS_TAKEOFF_ALT"]  # above home (the ground is at z = 0)
        else:
            down = self.home.altitude_m - altitude_amsl
        if down > here[2] - 0.3 and self.landed:
            return DENIED, "Takeoff denied: target altitude is not above the vehicle"
        self._takeoff_target = [here[0] if math.isnan(north) else north,
                                here[1] if math.isnan(east) else east, down]
        if not math.isnan(yaw):
            self.control.yaw_sp = yaw
        self._enter(FlightMode.TAKEOFF)
        return ACCEPTED, None

    def land(self, north: float = math.nan, east: float = math.nan) -> tuple[int, str | None]:
        if not self.armed and self.landed:
            self._enter(FlightMode.LAND)
            return ACCEPTED, None
        self._enter(FlightMode.LAND)
        here = self._here()
        self._land_xy = [here[0] if math.isnan(north) else north, here[1] if math.isnan(east) else east]
        return ACCEPTED, None

    def return_to_launch(self) -> tuple[int, str | None]:
        if not self.armed or self.landed:
            if self.armed:
                return DENIED, "Return denied: landed"
        self._enter(FlightMode.RTL)
        return ACCEPTED, None

    def reposition(self, north: float, east: float, down: float, yaw: float = math.nan) -> tuple[int, str | None]:
        """MAV_CMD_DO_REPOSITION: hold at a new position (NaN components: keep)."""
        if not self.armed or self.landed:
            return DENIED, "Reposition denied: not flying"
        here = self._hold if self.mode is FlightMode.HOLD else self._here()
        target = [here[0] if math.isnan(north) else north, here[1] if math.isnan(east) else east,
                  here[2] if math.isnan(down) else down]
        self._enter(FlightMode.HOLD, hold_at=target)
        self._hold = target
        if not math.isnan(yaw):
            self.control.yaw_sp = yaw
        return ACCEPTED, None

    def change_speed(self, speed: float) -> tuple[int, str | None]:
        if speed > 0:
            self._speed_override = speed
        return ACCEPTED, None

    def set_mission(self, items: list[MissionItem]) -> None:
        """A new mission replaced the stored one (upload or clear): progress restarts."""
        self.mission = list(items)
        self._jump_counts = {}
        self._mission_phase = {}
        self.mission_state = mavlink.MISSION_STATE_NOT_STARTED if items else mavlink.MISSION_STATE_NO_MISSION
        if self.mode is FlightMode.MISSION:
            self.mission_state = mavlink.MISSION_STATE_ACTIVE if items else mavlink.MISSION_STATE_NO_MISSION
            if not items:
                self._enter(FlightMode.HOLD)
        self._set_mission_seq(0)

    def set_mission_current(self, seq: int) -> tuple[int, str | None]:
        if not (0 <= seq < max(1, len(self.mission))):
            return DENIED, "mission item out of range"
        self._set_mission_seq(seq)
        self._mission_phase = {}
        if self.mission_state == mavlink.MISSION_STATE_COMPLETE:
            self.mission_state = (mavlink.MISSION_STATE_ACTIVE if self.mode is FlightMode.MISSION
                                  else mavlink.MISSION_STATE_NOT_STARTED)
        return ACCEPTED, None

    def offboard_setpoint(self, setpoint: OffboardSetpoint) -> None:
        """A validated offboard setpoint arrived (refreshes the offboard-loss timer)."""
        self.offboard = setpoint

    def observe(self, estimate) -> None:
        """Take a state estimate without stepping (so commands work before the first step)."""
        self._estimate = estimate

    # ------------------------------------------------------------------ main entry
    def update(self, t: float, dt: float, estimate, contact: bool) -> tuple[float, tuple]:
        """One control step at sim time t [s]: (thrust [N], torque (3,) [N m]) to apply."""
        self.t = t
        self._estimate = estimate
        control = self.control
        if not control.yaw_initialized:
            control.yaw_sp = yaw_from_rotation_rows(estimate.rotation)
            control.yaw_initialized = True
        self._land_detector(dt, contact)
        self._check_failsafes()
        control.filter_derivatives(estimate, dt)
        if not self.armed:
            control.reset_integrators()
            self.last_thrust, self.last_torque = 0.0, (0.0, 0.0, 0.0)
            return self.last_thrust, self.last_torque
        if self.mode is FlightMode.OFFBOARD and self.offboard is not None and self.offboard.kind != "position":
            thrust, torque = control.offboard_low_level(self.offboard, estimate, dt, self.landed)
        else:
            target = self._navigate(estimate, dt)
            thrust, torque = control.fly_target(target, estimate, dt, self.landed)
        self.last_thrust, self.last_torque = thrust, torque
        return thrust, torque
