"""Failsafes and the land detector of the simulated vehicle (PX4's commander failsafes
and land_detector).

Owns `Failsafes`, a mixin of `Autopilot`: the offboard-loss failsafe (COM_OF_LOSS_T,
action COM_OBL_RC_ACT), the data-link-loss failsafe (NAV_DLL_ACT, COM_DL_LOSS_T), battery
warnings and COM_LOW_BAT_ACT, crash handling, auto-disarm before takeoff
(COM_DISARM_PRFLT) and after landing (COM_DISARM_LAND), and the land detector (ground
contact for LANDED_AFTER_S -> landed, none for AIRBORNE_AFTER_S -> airborne). All timers
run on sim time. The state it uses is initialised by `Autopilot.reset`.
Must not: navigate, compute thrust or torque, do I/O.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

from uav.px4 import FlightMode

__all__ = ["Failsafes", "LANDED_AFTER_S", "AIRBORNE_AFTER_S"]

LANDED_AFTER_S = 0.3  # continuous ground contact before the land detector says "landed"
AIRBORNE_AFTER_S = 0.05


class Failsafes:
    """Failsafe checks and notes from the vehicle (mixed into `Autopilot`)."""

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

    def _offboard_fresh(self) -> bool:
        sp = self.offboard
        return sp is not None and (self.t - sp.time) <= self.params["COM_OF_LOSS_T"]

    def _failsafe(self, why: str, mode: FlightMode) -> None:
        self.failsafe = why
        self._text(mavlink.MAV_SEVERITY_CRITICAL, f"Failsafe activated: {why}, switching to {mode.name}")
        self._enter(mode, user=False)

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

    def _land_detector(self, dt: float, contact: bool) -> None:
        if contact:
            self._contact_s += dt
            self._air_s = 0.0
        else:
            self._air_s += dt
            self._contact_s = 0.0
        if self.landed and self._air_s >= AIRBORNE_AFTER_S:
            self.landed = False
            if self.armed:
                self._flew_since_arm = True
        elif not self.landed and self._contact_s >= LANDED_AFTER_S:
            self.landed = True
            self._t_landed = self.t
            if self.armed:
                self._text(mavlink.MAV_SEVERITY_INFO, "Landing detected")
