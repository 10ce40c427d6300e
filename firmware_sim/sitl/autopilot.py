"""The simulated vehicle's autopilot: flight modes, navigation, failsafes and a PX4-like
cascaded controller (position -> velocity -> acceleration/thrust -> attitude -> rate -> torque).

Owns `Autopilot`: arming state, the mode machine (HOLD, TAKEOFF, LAND, RTL, MISSION,
OFFBOARD, POSCTL), mission execution, the land detector, the offboard-loss (COM_OF_LOSS_T),
data-link-loss, battery and auto-disarm logic, and the controller that turns a navigation
target into the collective thrust [N] and body torque [N m] fed to `uav.dynamics`.
`update` runs once per physics step on the autopilot's own estimate (`sensors.Estimate`);
the rate loop uses the gyro, as PX4's does.

Offboard setpoints arrive already validated (NaN/inf/out-of-range are refused by the
MAVLink side and never reach this module). `SET_ACTUATOR_CONTROL_TARGET` maps normalized
controls to the physics directly: thrust = controls[3] * thrust_max, torque_i =
controls[i] * torque_max[i] (i = roll, pitch, yaw), i.e. the tracker actor's own outputs.

Commands return (MAV_RESULT, reason text or None); events for the MAVLink side
(STATUSTEXT, MISSION_CURRENT, MISSION_ITEM_REACHED) are queued in `events`.
Must not: do I/O, know about sockets, step the physics. Plain floats, no numpy: for one
vehicle that is several times faster than small arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from firmware_sim.sitl.geodesy import Home
from firmware_sim.sitl.mission import MissionItem
from uav.px4 import FlightMode
from firmware_sim.sitl.params import ParamStore
from uav.constants import GRAVITY
from uav.dynamics import QuadrotorParams

__all__ = ["Autopilot", "OffboardSetpoint", "ACCEPTED", "DENIED", "TEMPORARILY_REJECTED", "UNSUPPORTED", "FAILED"]

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
TEMPORARILY_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = mavlink.MAV_RESULT_DENIED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
FAILED = mavlink.MAV_RESULT_FAILED

ARM_FORCE_MAGIC = 21196.0  # param2 of MAV_CMD_COMPONENT_ARM_DISARM that skips the checks
_DEG = math.pi / 180.0
_LANDED_AFTER_S = 0.3  # continuous ground contact before the land detector says "landed"
_AIRBORNE_AFTER_S = 0.05
_GROUND_IDLE = 0.05  # normalized thrust of spinning rotors on the ground


@dataclass
class OffboardSetpoint:
    """A validated offboard setpoint, in the local NED frame.

    kind "position": per-axis position / velocity / acceleration (None = not controlled),
    yaw [rad] or yaw_rate [rad/s] (None = hold). kind "attitude": rotation (rows, body ->
    world) or None for rate-only, body_rate (3,) or None per axis, thrust normalized [0, 1]
    or None (keep the last). kind "actuator": controls (roll, pitch, yaw in [-1, 1],
    thrust in [0, 1]). `time` is the sim time it arrived [s].
    """

    kind: str
    time: float
    position: tuple = (None, None, None)
    velocity: tuple = (None, None, None)
    acceleration: tuple = (None, None, None)
    yaw: float | None = None
    yaw_rate: float | None = None
    rotation: tuple | None = None
    body_rate: tuple = (None, None, None)
    thrust: float | None = None
    controls: tuple = (0.0, 0.0, 0.0, 0.0)


@dataclass
class _Target:
    """What the position controller tracks this step (per axis None = not controlled)."""

    position: list = field(default_factory=lambda: [None, None, None])
    velocity: list = field(default_factory=lambda: [None, None, None])
    acceleration: list = field(default_factory=lambda: [0.0, 0.0, 0.0])
    yaw: float | None = None
    yaw_rate: float = 0.0
    speed_xy: float = 5.0
    speed_up: float = 3.0
    speed_down: float = 1.5


def _yaw_of(r) -> float:
    return math.atan2(r[1][0], r[0][0])


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


class Autopilot:
    """PX4-style autopilot for one simulated quadrotor.

    quad: the physical parameters (mass, thrust and torque limits); params: the live
    parameter table; home: the home point (local NED origin).
    """

    def __init__(self, quad: QuadrotorParams, params: ParamStore, home: Home):
        self.quad, self.home = quad, home
        # The live values dict (ParamStore.set updates it in place): plain dict lookups in
        # the 250 Hz loop instead of a method call per parameter.
        self.params = params.values
        self.mass = quad.mass
        self.thrust_max = quad.thrust_max
        self.torque_max = tuple(float(t) for t in quad.torque_max)
        self.events: list[tuple] = []
        self.reset()

    def reset(self) -> None:
        """Power-on state: disarmed, landed, HOLD, no mission progress."""
        self.t = 0.0
        self.armed = False
        self.mode = FlightMode.HOLD
        self.landed = True
        self.crashed = False
        self.failsafe: str | None = None
        self._contact_s = _LANDED_AFTER_S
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
        self._last_thrust_norm = 0.5
        self._gcs_seen_at: float | None = None
        self._dll_triggered = False
        self._battery_level = 2  # 2 ok, 1 low warned, 0 critical handled
        self._hold = [0.0, 0.0, 0.0]
        self._yaw_sp = 0.0
        self._yaw_initialized = False
        self._takeoff_target = [0.0, 0.0, -2.5]
        self._land_xy = [0.0, 0.0]
        self._rtl: dict = {}
        self._reset_integrators()
        self._gyro_prev = (0.0, 0.0, 0.0)
        self._dgyro = [0.0, 0.0, 0.0]
        self._vel_prev = (0.0, 0.0, 0.0)
        self._dvel = [0.0, 0.0, 0.0]
        # what the controller last produced (telemetry: ATTITUDE_TARGET, POSITION_TARGET_LOCAL_NED)
        self.last_thrust = 0.0
        self.last_torque = (0.0, 0.0, 0.0)
        self.target_position = (math.nan, math.nan, math.nan)
        self.target_velocity = (math.nan, math.nan, math.nan)
        self.target_rotation = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
        self.target_rate = (0.0, 0.0, 0.0)
        self._estimate = None

    def _reset_integrators(self) -> None:
        self._vel_int = [0.0, 0.0, 0.0]
        self._rate_int = [0.0, 0.0, 0.0]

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
        return _yaw_of(est.rotation) if est is not None else 0.0

    def _enter(self, mode: FlightMode, hold_at=None) -> None:
        """Switch mode and initialise its navigation state."""
        previous = self.mode
        self.mode = mode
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
            if self.mode in (FlightMode.LAND, FlightMode.RTL):
                return DENIED, f"Arming denied: not in {self.mode.name} mode"
        self.armed = True
        self._t_armed = self.t
        self._flew_since_arm = False
        self._reset_integrators()
        self._yaw_sp = self._yaw_here()
        self._yaw_initialized = True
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
        self._reset_integrators()
        self._text(mavlink.MAV_SEVERITY_INFO, f"Disarmed by {reason}")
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
            self._yaw_sp = yaw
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
            self._yaw_sp = yaw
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

    def note_gcs_heartbeat(self, t: float) -> None:
        self._gcs_seen_at = t
        self._dll_triggered = False

    def note_crash(self, speed: float) -> None:
        if self.crashed:
            return
        self.crashed = True
        self._text(mavlink.MAV_SEVERITY_CRITICAL, f"Crash detected: ground impact at {speed:.1f} m/s")
        if self.armed:
            self.disarm(force=True, reason="crash")

    def note_battery(self, remaining: float) -> None:
        """Battery state of charge in [0, 1]: warnings and the COM_LOW_BAT_ACT failsafe."""
        if self._battery_level >= 2 and remaining <= self.params["BAT_LOW_THR"]:
            self._battery_level = 1
            self._text(mavlink.MAV_SEVERITY_WARNING, "Low battery level")
        if self._battery_level >= 1 and remaining <= self.params["BAT_CRIT_THR"]:
            self._battery_level = 0
            self._text(mavlink.MAV_SEVERITY_CRITICAL, "Critical battery level")
            action = self.params["COM_LOW_BAT_ACT"]
            if self.armed and not self.landed and action in (2, 3):
                self._failsafe("battery critical", FlightMode.LAND if action == 2 else FlightMode.RTL)

    # ------------------------------------------------------------------ failsafes
    def _offboard_fresh(self) -> bool:
        sp = self.offboard
        return sp is not None and (self.t - sp.time) <= self.params["COM_OF_LOSS_T"]

    def _failsafe(self, why: str, mode: FlightMode) -> None:
        self.failsafe = why
        self._text(mavlink.MAV_SEVERITY_CRITICAL, f"Failsafe activated: {why}, switching to {mode.name}")
        self._enter(mode)

    def _check_failsafes(self) -> None:
        p = self.params
        if self.mode is FlightMode.OFFBOARD and not self._offboard_fresh():
            action = p["COM_OBL_RC_ACT"]
            mode = {3: FlightMode.RTL, 4: FlightMode.LAND, 1: FlightMode.LAND, 2: FlightMode.LAND}.get(
                action, FlightMode.HOLD)
            if self.landed and mode is not FlightMode.HOLD:
                mode = FlightMode.HOLD
            self._failsafe("offboard signal lost", mode)
        action = p["NAV_DLL_ACT"]
        if (action and self.armed and not self.landed and self._gcs_seen_at is not None and not self._dll_triggered
                and self.t - self._gcs_seen_at > p["COM_DL_LOSS_T"]):
            self._dll_triggered = True
            mode = {1: FlightMode.HOLD, 2: FlightMode.RTL, 3: FlightMode.LAND}.get(action, FlightMode.HOLD)
            self._failsafe("no connection to the ground station", mode)
        if self.armed and self.landed:
            if not self._flew_since_arm:
                limit = p["COM_DISARM_PRFLT"]
                waiting = self.mode in (FlightMode.TAKEOFF, FlightMode.MISSION)
                if limit >= 0 and not waiting and self.t - self._t_armed > limit:
                    self.disarm(reason="auto preflight disarming")
            else:
                limit = p["COM_DISARM_LAND"]
                if limit >= 0 and self.t - self._t_landed > limit:
                    self.disarm(reason="auto disarm on land")

    # ------------------------------------------------------------------ land detector
    def _land_detector(self, dt: float, contact: bool) -> None:
        if contact:
            self._contact_s += dt
            self._air_s = 0.0
        else:
            self._air_s += dt
            self._contact_s = 0.0
        if self.landed and self._air_s >= _AIRBORNE_AFTER_S:
            self.landed = False
            if self.armed:
                self._flew_since_arm = True
        elif not self.landed and self._contact_s >= _LANDED_AFTER_S:
            self.landed = True
            self._t_landed = self.t
            if self.armed:
                self._text(mavlink.MAV_SEVERITY_INFO, "Landing detected")

    def observe(self, estimate) -> None:
        """Take a state estimate without stepping (so commands work before the first step)."""
        self._estimate = estimate

    # ------------------------------------------------------------------ main entry
    def update(self, t: float, dt: float, estimate, contact: bool) -> tuple[float, tuple]:
        """One control step at sim time t [s]: (thrust [N], torque (3,) [N m]) to apply."""
        self.t = t
        self._estimate = estimate
        if not self._yaw_initialized:
            self._yaw_sp = _yaw_of(estimate.rotation)
            self._yaw_initialized = True
        self._land_detector(dt, contact)
        self._check_failsafes()
        gyro = estimate.body_rate
        # gyro and velocity derivatives (first-order low-pass, ~30 Hz), for the D terms
        alpha = min(1.0, dt * 2.0 * math.pi * 30.0)
        for i in range(3):
            self._dgyro[i] += alpha * ((gyro[i] - self._gyro_prev[i]) / dt - self._dgyro[i])
            self._dvel[i] += alpha * ((estimate.velocity[i] - self._vel_prev[i]) / dt - self._dvel[i])
        self._gyro_prev = gyro
        self._vel_prev = estimate.velocity
        if not self.armed:
            self._reset_integrators()
            self.last_thrust, self.last_torque = 0.0, (0.0, 0.0, 0.0)
            return self.last_thrust, self.last_torque
        if self.mode is FlightMode.OFFBOARD and self.offboard is not None and self.offboard.kind != "position":
            thrust, torque = self._offboard_low_level(self.offboard, estimate, dt)
        else:
            target = self._navigate(estimate, dt)
            thrust, torque = self._fly_target(target, estimate, dt)
        self.last_thrust, self.last_torque = thrust, torque
        return thrust, torque

    # ------------------------------------------------------------------ navigation
    def _cruise(self) -> float:
        return self._speed_override or self.params["MPC_XY_CRUISE"]

    def _target(self, pos, speed_xy=None, yaw=None) -> _Target:
        p = self.params
        return _Target(position=list(pos), yaw=yaw, speed_xy=speed_xy or p["MPC_XY_VEL_MAX"],
                       speed_up=p["MPC_Z_VEL_MAX_UP"], speed_down=p["MPC_Z_VEL_MAX_DN"])

    def _land_target(self, xy) -> _Target:
        p = self.params
        height = -self._estimate.position[2]
        alt1, alt2 = p["MPC_LAND_ALT1"], p["MPC_LAND_ALT2"]
        fast, slow = p["MPC_Z_VEL_MAX_DN"], p["MPC_LAND_SPEED"]
        if height >= alt1:
            speed = fast
        elif height <= alt2 or alt1 <= alt2:
            speed = slow
        else:
            speed = slow + (fast - slow) * (height - alt2) / (alt1 - alt2)
        tgt = self._target([xy[0], xy[1], None])
        tgt.velocity = [None, None, speed]
        return tgt

    def _navigate(self, est, dt: float) -> _Target:
        p = self.params
        mode = self.mode
        if mode in (FlightMode.HOLD, FlightMode.POSCTL):
            return self._target(self._hold)
        if mode is FlightMode.TAKEOFF:
            tgt = self._target(self._takeoff_target)
            tgt.speed_up = p["MPC_TKO_SPEED"]
            if not self.landed and abs(est.position[2] - self._takeoff_target[2]) < 0.3:
                self._enter(FlightMode.HOLD, hold_at=self._takeoff_target)
            return tgt
        if mode is FlightMode.LAND:
            return self._land_target(self._land_xy)
        if mode is FlightMode.RTL:
            return self._navigate_rtl(est)
        if mode is FlightMode.MISSION:
            return self._navigate_mission(est, dt)
        if mode is FlightMode.OFFBOARD:
            sp = self.offboard
            tgt = self._target([None, None, None])
            tgt.position = list(sp.position)
            tgt.velocity = list(sp.velocity)
            tgt.acceleration = [a or 0.0 for a in sp.acceleration]
            if sp.yaw is not None:
                tgt.yaw = sp.yaw
            elif sp.yaw_rate is not None:
                tgt.yaw_rate = sp.yaw_rate
            return tgt
        return self._target(self._hold)

    def _navigate_rtl(self, est) -> _Target:
        p = self.params
        rtl = self._rtl
        pos = est.position
        dist = math.hypot(pos[0], pos[1])
        height = -pos[2]
        if "return_alt" not in rtl:
            rtl["return_alt"] = height if dist < p["RTL_MIN_DIST"] else max(height, p["RTL_RETURN_ALT"])
            rtl["start_xy"] = (pos[0], pos[1])
        phase = rtl["phase"]
        if phase == "climb":
            if height >= rtl["return_alt"] - 0.5:
                rtl["phase"] = phase = "return"
            else:
                return self._target([rtl["start_xy"][0], rtl["start_xy"][1], -rtl["return_alt"]])
        if phase == "return":
            if dist <= p["NAV_ACC_RAD"]:
                rtl["phase"] = phase = "descend"
            else:
                return self._target([0.0, 0.0, -rtl["return_alt"]], speed_xy=self._cruise())
        if phase == "descend":
            descend_to = min(rtl["return_alt"], p["RTL_DESCEND_ALT"])
            if height <= descend_to + 0.5:
                rtl["phase"] = phase = "loiter"
                rtl["t"] = self.t
            else:
                return self._target([0.0, 0.0, -descend_to])
        if phase == "loiter":
            delay = p["RTL_LAND_DELAY"]
            if delay >= 0 and self.t - rtl["t"] >= delay:
                rtl["phase"] = "land"
            else:
                return self._target([0.0, 0.0, -min(rtl["return_alt"], p["RTL_DESCEND_ALT"])])
        return self._land_target((0.0, 0.0))

    def _navigate_mission(self, est, dt: float) -> _Target:
        p = self.params
        ph = self._mission_phase
        pos = est.position
        if self.mission_state == mavlink.MISSION_STATE_COMPLETE or not self.armed:
            if "end" not in ph:
                ph["end"] = list(pos)
            return self._target(ph["end"])
        # Implicit takeoff (PX4 inserts one when a mission starts on the ground).
        if self.landed and not ph.get("flying"):
            item = self.mission[self.mission_seq]
            if item.command in (mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_LAND):
                pass
            else:
                ph["implicit_takeoff"] = [pos[0], pos[1], pos[2] - p["MIS_TAKEOFF_ALT"]]
        if "implicit_takeoff" in ph:
            tko = ph["implicit_takeoff"]
            if not self.landed and abs(pos[2] - tko[2]) < p["NAV_MC_ALT_RAD"]:
                del ph["implicit_takeoff"]
                ph["flying"] = True
            else:
                tgt = self._target(tko)
                tgt.speed_up = p["MPC_TKO_SPEED"]
                return tgt
        for _ in range(len(self.mission) + 1):  # pass over instant (DO) items
            item = self.mission[self.mission_seq]
            result = self._mission_item(item, est, ph)
            if result is not None:
                return result
            # item done
            self.events.append(("mission_reached", self.mission_seq))
            nxt = self._next_seq(item)
            self._mission_phase = ph = {"flying": True}
            if nxt >= len(self.mission):
                self.mission_state = mavlink.MISSION_STATE_COMPLETE
                self._text(mavlink.MAV_SEVERITY_INFO, "Mission finished, loitering")
                ph["end"] = list(pos) if "last_target" not in ph else ph["last_target"]
                return self._target(ph["end"])
            self._set_mission_seq(nxt)
            if self.mode is not FlightMode.MISSION:  # an item switched mode (RTL)
                return self._navigate(est, dt)
        return self._target(list(pos))

    def _next_seq(self, item: MissionItem) -> int:
        if item.command == mavlink.MAV_CMD_DO_JUMP:
            target, repeats = int(item.param1), int(item.param2)
            done = self._jump_counts.get(item.seq, 0)
            if repeats < 0 or done < repeats:
                self._jump_counts[item.seq] = done + 1
                if 0 <= target < len(self.mission):
                    return target
        return self.mission_seq + 1

    def _mission_item(self, item: MissionItem, est, ph: dict) -> _Target | None:
        """Target for the current item, or None when it is done."""
        p = self.params
        cmd = item.command
        pos = est.position
        if cmd in (mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_CMD_NAV_LOITER_TIME, mavlink.MAV_CMD_NAV_LOITER_UNLIM,
                   mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_LAND):
            if "target" not in ph:
                n, e, d = item.local_target(self.home)
                ph["target"] = [pos[0] if math.isnan(n) else n, pos[1] if math.isnan(e) else e, d]
                if cmd == mavlink.MAV_CMD_NAV_WAYPOINT and math.isfinite(item.param4):
                    self._yaw_sp = _wrap(item.param4 * _DEG)
            target = ph["target"]
            if cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
                tgt = self._target([pos[0] if "xy" not in ph else ph["xy"][0],
                                    pos[1] if "xy" not in ph else ph["xy"][1], target[2]])
                ph.setdefault("xy", (pos[0], pos[1]))
                tgt.position[0], tgt.position[1] = ph["xy"]
                tgt.speed_up = p["MPC_TKO_SPEED"]
                if not self.landed and abs(pos[2] - target[2]) < p["NAV_MC_ALT_RAD"]:
                    ph["last_target"] = tgt.position
                    return None
                return tgt
            if cmd == mavlink.MAV_CMD_NAV_LAND:
                if not ph.get("descending"):
                    if math.hypot(pos[0] - target[0], pos[1] - target[1]) <= p["NAV_ACC_RAD"] or self.landed:
                        ph["descending"] = True
                    else:
                        return self._target([target[0], target[1], min(pos[2], ph.setdefault("z", pos[2]))],
                                            speed_xy=self._cruise())
                if self.landed:
                    return None
                return self._land_target(target)
            radius = item.param2 if (cmd == mavlink.MAV_CMD_NAV_WAYPOINT and math.isfinite(item.param2)
                                      and item.param2 > 0) else p["NAV_ACC_RAD"]
            tgt = self._target(target, speed_xy=self._cruise())
            if "arrived" not in ph:
                if (math.hypot(pos[0] - target[0], pos[1] - target[1]) <= radius
                        and abs(pos[2] - target[2]) <= p["NAV_MC_ALT_RAD"]):
                    ph["arrived"] = self.t
                else:
                    return tgt
            if cmd == mavlink.MAV_CMD_NAV_LOITER_UNLIM:
                return tgt
            hold = item.param1 if math.isfinite(item.param1) and item.param1 > 0 else 0.0
            if self.t - ph["arrived"] >= hold:
                ph["last_target"] = target
                return None
            return tgt
        if cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._enter(FlightMode.RTL)
            self.mission_state = mavlink.MISSION_STATE_COMPLETE
            return None
        if cmd == mavlink.MAV_CMD_DO_CHANGE_SPEED:
            if math.isfinite(item.param2) and item.param2 > 0:
                self._speed_override = item.param2
            return None
        return None  # other DO / camera / gimbal items: nothing to simulate

    # ------------------------------------------------------------------ control
    def _fly_target(self, tgt: _Target, est, dt: float) -> tuple[float, tuple]:
        """Position/velocity/acceleration target -> thrust, torque (with the ground idle rule)."""
        p = self.params
        pos, vel = est.position, est.velocity
        # yaw setpoint
        if tgt.yaw is not None:
            self._yaw_sp = _wrap(tgt.yaw)
        elif tgt.yaw_rate:
            self._yaw_sp = _wrap(self._yaw_sp + tgt.yaw_rate * dt)
        # velocity setpoint
        kp = (p["MPC_XY_P"], p["MPC_XY_P"], p["MPC_Z_P"])
        vs = [None, None, None]
        for i in range(3):
            if tgt.position[i] is not None:
                vs[i] = kp[i] * (tgt.position[i] - pos[i]) + (tgt.velocity[i] or 0.0)
            elif tgt.velocity[i] is not None:
                vs[i] = tgt.velocity[i]
        if vs[0] is not None and vs[1] is not None:
            h = math.hypot(vs[0], vs[1])
            if h > tgt.speed_xy:
                vs[0] *= tgt.speed_xy / h
                vs[1] *= tgt.speed_xy / h
        if vs[2] is not None:
            vs[2] = max(-tgt.speed_up, min(tgt.speed_down, vs[2]))
        climbing = (vs[2] is not None and vs[2] < -0.1) or (vs[2] is None and tgt.acceleration[2] < -0.5)
        if self.landed and not climbing:
            # Ground idle: rotors spin, the vehicle sits; no integrator wind-up on the ground.
            self._reset_integrators()
            self.target_position = tuple(math.nan if x is None else x for x in tgt.position)
            self.target_velocity = tuple(math.nan if x is None else x for x in vs)
            return _GROUND_IDLE * self.thrust_max, (0.0, 0.0, 0.0)
        # acceleration setpoint
        kv = (p["MPC_XY_VEL_P_ACC"], p["MPC_XY_VEL_P_ACC"], p["MPC_Z_VEL_P_ACC"])
        ki = (p["MPC_XY_VEL_I_ACC"], p["MPC_XY_VEL_I_ACC"], p["MPC_Z_VEL_I_ACC"])
        kd = (p["MPC_XY_VEL_D_ACC"], p["MPC_XY_VEL_D_ACC"], p["MPC_Z_VEL_D_ACC"])
        acc = [0.0, 0.0, 0.0]
        int_lim = (3.0, 3.0, 0.6 * GRAVITY)
        for i in range(3):
            a_ff = tgt.acceleration[i] or 0.0
            if vs[i] is None:
                acc[i] = a_ff
                continue
            err = vs[i] - vel[i]
            self._vel_int[i] = max(-int_lim[i], min(int_lim[i], self._vel_int[i] + ki[i] * err * dt))
            acc[i] = kv[i] * err + self._vel_int[i] - kd[i] * self._dvel[i] + a_ff
        a_max = p["MPC_ACC_HOR_MAX"]
        h = math.hypot(acc[0], acc[1])
        if h > a_max:
            acc[0] *= a_max / h
            acc[1] *= a_max / h
        self.target_position = tuple(math.nan if x is None else x for x in tgt.position)
        self.target_velocity = tuple(math.nan if x is None else x for x in vs)
        # thrust vector T = m (g e3 - a), tilt-limited
        m = self.mass
        tx, ty, tz = -m * acc[0], -m * acc[1], m * (GRAVITY - acc[2])
        tz = max(tz, 0.1 * m * GRAVITY)
        hmax = tz * math.tan(p["MPC_TILTMAX_AIR"] * _DEG)
        h = math.hypot(tx, ty)
        if h > hmax:
            tx, ty = tx * hmax / h, ty * hmax / h
        norm = math.sqrt(tx * tx + ty * ty + tz * tz)
        b3d = (tx / norm, ty / norm, tz / norm)
        r = est.rotation
        f = tx * r[0][2] + ty * r[1][2] + tz * r[2][2]  # project on the current body z axis
        f = max(p["MPC_THR_MIN"] * self.thrust_max, min(p["MPC_THR_MAX"] * self.thrust_max, f))
        rd = self._rotation_from_b3(b3d, self._yaw_sp)
        rate_sp = self._attitude_control(rd, r, tgt.yaw_rate if tgt.yaw is None else 0.0)
        torque = self._rate_control(rate_sp, est.body_rate, dt)
        return f, torque

    @staticmethod
    def _rotation_from_b3(b3, yaw: float) -> tuple:
        """Desired rotation (rows) with body z along b3 and heading yaw."""
        c, s = math.cos(yaw), math.sin(yaw)
        # b2 = b3 x (c, s, 0)
        b2 = (-b3[2] * s, b3[2] * c, b3[0] * s - b3[1] * c)
        n = math.sqrt(b2[0] ** 2 + b2[1] ** 2 + b2[2] ** 2)
        if n < 1e-9:  # b3 horizontal and along the heading: cannot happen under the tilt limit
            b2 = (0.0, 1.0, 0.0)
            n = 1.0
        b2 = (b2[0] / n, b2[1] / n, b2[2] / n)
        b1 = (b2[1] * b3[2] - b2[2] * b3[1], b2[2] * b3[0] - b2[0] * b3[2], b2[0] * b3[1] - b2[1] * b3[0])
        return ((b1[0], b2[0], b3[0]), (b1[1], b2[1], b3[1]), (b1[2], b2[2], b3[2]))

    def _attitude_control(self, rd, r, yaw_rate_ff: float) -> tuple:
        """Geometric attitude error e_R = vee(R_d^T R - R^T R_d) / 2 -> body rate setpoint."""
        p = self.params
        self.target_rotation = rd

        def m(i, j):  # (R_d^T R)_ij = column i of R_d . column j of R
            return rd[0][i] * r[0][j] + rd[1][i] * r[1][j] + rd[2][i] * r[2][j]

        e = (0.5 * (m(2, 1) - m(1, 2)), 0.5 * (m(0, 2) - m(2, 0)), 0.5 * (m(1, 0) - m(0, 1)))
        rp_max = p["MC_ROLLRATE_MAX"] * _DEG
        y_max = p["MC_YAWRATE_MAX"] * _DEG
        w = (max(-rp_max, min(rp_max, -p["MC_ROLL_P"] * e[0])),
             max(-rp_max, min(rp_max, -p["MC_PITCH_P"] * e[1])),
             max(-y_max, min(y_max, -p["MC_YAW_P"] * e[2] + yaw_rate_ff)))
        return w

    def _rate_control(self, rate_sp, gyro, dt: float) -> tuple:
        """PX4 rate loop: normalized torque = P e + I int(e) - D d(gyro)/dt, times the axis limit."""
        p = self.params
        gains = ((p["MC_ROLLRATE_P"], p["MC_ROLLRATE_I"], p["MC_ROLLRATE_D"]),
                 (p["MC_PITCHRATE_P"], p["MC_PITCHRATE_I"], p["MC_PITCHRATE_D"]),
                 (p["MC_YAWRATE_P"], p["MC_YAWRATE_I"], 0.0))
        lim = p["MC_RR_INT_LIM"]
        out = []
        self.target_rate = tuple(rate_sp)
        for i in range(3):
            kp, ki, kd = gains[i]
            err = rate_sp[i] - gyro[i]
            if not self.landed:
                self._rate_int[i] = max(-lim, min(lim, self._rate_int[i] + ki * err * dt))
            u = kp * err + self._rate_int[i] - kd * self._dgyro[i]
            u = max(-1.0, min(1.0, u))
            out.append(u * self.torque_max[i])
        return (out[0], out[1], out[2])

    def _offboard_low_level(self, sp: OffboardSetpoint, est, dt: float) -> tuple[float, tuple]:
        """Attitude / rate / actuator offboard setpoints."""
        if sp.kind == "actuator":
            c = sp.controls
            self._reset_integrators()
            return (c[3] * self.thrust_max,
                    (c[0] * self.torque_max[0], c[1] * self.torque_max[1], c[2] * self.torque_max[2]))
        thrust = sp.thrust if sp.thrust is not None else self._last_thrust_norm
        self._last_thrust_norm = thrust
        ff = tuple(0.0 if w is None else w for w in sp.body_rate)
        if sp.rotation is not None:
            rate_sp = self._attitude_control(sp.rotation, est.rotation, 0.0)
            rate_sp = (rate_sp[0] + ff[0], rate_sp[1] + ff[1], rate_sp[2] + ff[2])
        else:
            rate_sp = ff
        torque = self._rate_control(rate_sp, est.body_rate, dt)
        return thrust * self.thrust_max, torque
