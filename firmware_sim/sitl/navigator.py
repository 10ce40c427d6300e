"""Navigation of the simulated vehicle: what the controller tracks in each flight mode.

Owns `Navigator`, the navigation half of `Autopilot` (a mixin; PX4's navigator and
flight tasks): HOLD / POSCTL (hold a point), TAKEOFF, LAND (PX4's landing speed profile,
MPC_LAND_ALT1/2), RTL (climb to RTL_RETURN_ALT unless within RTL_MIN_DIST, return,
descend to RTL_DESCEND_ALT, loiter RTL_LAND_DELAY, land), MISSION (implicit takeoff,
NAV_WAYPOINT with hold time, acceptance radius and yaw, NAV_TAKEOFF, NAV_LAND,
NAV_LOITER_TIME/UNLIM, NAV_RETURN_TO_LAUNCH, DO_CHANGE_SPEED, DO_JUMP) and OFFBOARD
position setpoints, each turned into a `NavTarget` once per step. The navigation and
mission state it reads and advances (hold point, takeoff target, RTL phase, mission
progress) is initialised by `Autopilot.reset`.
Must not: compute thrust or torque (that is `control.py`), arm, disarm or trigger failsafes,
do I/O.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

from firmware_sim.sitl.control import NavTarget, wrap_angle
from firmware_sim.sitl.mission import MissionItem
from uav.px4 import FlightMode

__all__ = ["Navigator"]

_DEG = math.pi / 180.0


class Navigator:
    """Mode -> `NavTarget` (mixed into `Autopilot`, whose state it uses)."""

    def _cruise(self) -> float:
        return self._speed_override or self.params["MPC_XY_CRUISE"]

    def _target(self, pos, speed_xy=None, yaw=None) -> NavTarget:
        p = self.params
        return NavTarget(position=list(pos), yaw=yaw, speed_xy=speed_xy or p["MPC_XY_VEL_MAX"],
                         speed_up=p["MPC_Z_VEL_MAX_UP"], speed_down=p["MPC_Z_VEL_MAX_DN"])

    def _land_target(self, xy) -> NavTarget:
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

    def _navigate(self, est, dt: float) -> NavTarget:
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

    def _navigate_rtl(self, est) -> NavTarget:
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

    def _navigate_mission(self, est, dt: float) -> NavTarget:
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

    def _mission_item(self, item: MissionItem, est, ph: dict) -> NavTarget | None:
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
                    self.control.yaw_sp = wrap_angle(item.param4 * _DEG)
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
