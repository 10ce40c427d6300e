"""The simulated vehicle's parameter table: PX4 names, types, defaults, ranges, wire encoding.

Owns `PARAM_SPECS` (one `ParamSpec` per parameter), `ParamStore` (the live values, checked
on every set) and the MAVLink parameter wire encoding. PX4 sends INT32 parameters
*bytewise* (the four bytes of the int32 reinterpreted as the float `param_value`; flag
MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE), REAL32 as plain floats; so does this
vehicle, which is what MAVSDK and QGroundControl expect from a PX4 autopilot.

Defaults follow PX4 where PX4 has the parameter, except the attitude/rate gains, which are
tuned for the simulated airframe (4.34 kg, J = diag(0.082, 0.0845, 0.1377) kg m^2,
uav.dynamics defaults), as a PX4 airframe file would do. Rate gains keep PX4's meaning:
normalized torque (fraction of the axis torque limit) per rad/s of rate error.

Must not: do I/O, know about sockets, or step the vehicle.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from uav.errors import InputError
from uav.rate_control import RATE_DEFAULTS as _R  # the rate loop's defaults: one home

__all__ = ["ParamSpec", "PARAM_SPECS", "ParamStore", "MAV_PARAM_TYPE_INT32", "MAV_PARAM_TYPE_REAL32",
           "encode_param_value", "decode_param_value"]

MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: `name` (<= 16 chars), `kind` "INT32" or "REAL32", default and the
    inclusive range [minimum, maximum] a set must respect, unit and a one-line description."""

    name: str
    kind: str
    default: float
    minimum: float
    maximum: float
    unit: str
    description: str

    @property
    def mav_type(self) -> int:
        return MAV_PARAM_TYPE_INT32 if self.kind == "INT32" else MAV_PARAM_TYPE_REAL32


def _f(name, default, lo, hi, unit, text):
    return ParamSpec(name, "REAL32", float(default), float(lo), float(hi), unit, text)


def _i(name, default, lo, hi, unit, text):
    return ParamSpec(name, "INT32", int(default), int(lo), int(hi), unit, text)


PARAM_SPECS: tuple[ParamSpec, ...] = (
    # --- identity
    _i("MAV_SYS_ID", 1, 1, 250, "", "MAVLink system id of this vehicle (takes effect at restart)"),
    _i("MAV_COMP_ID", 1, 1, 250, "", "MAVLink component id of the autopilot (takes effect at restart)"),
    _i("MAV_TYPE", 2, 0, 40, "", "MAV_TYPE reported in HEARTBEAT (2 = quadrotor)"),
    _i("SYS_AUTOSTART", 10016, 0, 9999999, "", "airframe id (informational)"),
    _i("CA_ROTOR_COUNT", 4, 4, 4, "", "rotor count of the simulated airframe"),
    # --- mission / navigation
    _f("MIS_TAKEOFF_ALT", 2.5, 0.0, 500.0, "m", "takeoff altitude above home when a takeoff gives none"),
    _f("NAV_ACC_RAD", 2.0, 0.05, 200.0, "m", "default horizontal acceptance radius of waypoints"),
    _f("NAV_MC_ALT_RAD", 0.8, 0.05, 200.0, "m", "vertical acceptance radius of waypoints"),
    _f("MIS_DIST_WPS", 10000.0, 0.0, 100000.0, "m", "largest distance of a mission waypoint from home"),
    # --- position control (PX4 mc_pos_control)
    _f("MPC_XY_P", 0.95, 0.0, 2.0, "1/s", "horizontal position gain"),
    _f("MPC_Z_P", 1.0, 0.0, 2.0, "1/s", "vertical position gain"),
    _f("MPC_XY_VEL_P_ACC", 1.8, 1.2, 5.0, "1/s", "horizontal velocity P gain (m/s^2 per m/s)"),
    _f("MPC_XY_VEL_I_ACC", 0.4, 0.0, 60.0, "1/s^2", "horizontal velocity I gain"),
    _f("MPC_XY_VEL_D_ACC", 0.2, 0.0, 2.0, "", "horizontal velocity D gain"),
    _f("MPC_Z_VEL_P_ACC", 4.0, 2.0, 15.0, "1/s", "vertical velocity P gain (m/s^2 per m/s)"),
    _f("MPC_Z_VEL_I_ACC", 2.0, 0.2, 3.0, "1/s^2", "vertical velocity I gain"),
    _f("MPC_Z_VEL_D_ACC", 0.0, 0.0, 2.0, "", "vertical velocity D gain"),
    _f("MPC_XY_CRUISE", 5.0, 0.1, 20.0, "m/s", "horizontal cruise speed in missions and RTL"),
    _f("MPC_XY_VEL_MAX", 12.0, 0.1, 20.0, "m/s", "largest horizontal speed"),
    _f("MPC_Z_VEL_MAX_UP", 3.0, 0.1, 8.0, "m/s", "largest climb speed"),
    _f("MPC_Z_VEL_MAX_DN", 1.5, 0.1, 4.0, "m/s", "largest descent speed"),
    _f("MPC_TKO_SPEED", 1.5, 0.1, 5.0, "m/s", "climb speed of takeoff"),
    _f("MPC_LAND_SPEED", 0.7, 0.1, 3.0, "m/s", "descent speed of the last metres of a landing"),
    _f("MPC_LAND_ALT1", 10.0, 0.0, 122.0, "m", "below this height the descent slows towards MPC_LAND_SPEED"),
    _f("MPC_LAND_ALT2", 5.0, 0.0, 122.0, "m", "below this height the descent is MPC_LAND_SPEED"),
    _f("MPC_TILTMAX_AIR", 45.0, 20.0, 89.0, "deg", "largest tilt in flight"),
    _f("MPC_ACC_HOR_MAX", 5.0, 2.0, 15.0, "m/s^2", "largest horizontal acceleration setpoint"),
    _f("MPC_THR_MIN", 0.12, 0.05, 1.0, "norm", "lowest collective thrust in flight (fraction of the maximum)"),
    _f("MPC_THR_MAX", 1.0, 0.0, 1.0, "norm", "highest collective thrust (fraction of the maximum)"),
    _f("MPC_THR_HOVER", 0.5, 0.1, 0.8, "norm", "hover thrust estimate (informational; the mass is known)"),
    # --- attitude and rate control (PX4 mc_att_control / mc_rate_control), tuned for the airframe
    _f("MC_ROLL_P", 6.5, 0.0, 12.0, "1/s", "roll attitude gain"),
    _f("MC_PITCH_P", 6.5, 0.0, 12.0, "1/s", "pitch attitude gain"),
    _f("MC_YAW_P", 1.2, 0.0, 5.0, "1/s", "yaw attitude gain"),
    _f("MC_ROLLRATE_P", _R["MC_ROLLRATE_P"], 0.01, 0.5, "norm s/rad", "roll rate P gain (normalized torque per rad/s)"),
    _f("MC_ROLLRATE_I", _R["MC_ROLLRATE_I"], 0.0, 10.0, "norm/rad", "roll rate I gain"),
    _f("MC_ROLLRATE_D", _R["MC_ROLLRATE_D"], 0.0, 0.01, "norm s^2/rad", "roll rate D gain"),
    _f("MC_PITCHRATE_P", _R["MC_PITCHRATE_P"], 0.01, 0.6, "norm s/rad", "pitch rate P gain"),
    _f("MC_PITCHRATE_I", _R["MC_PITCHRATE_I"], 0.0, 10.0, "norm/rad", "pitch rate I gain"),
    _f("MC_PITCHRATE_D", _R["MC_PITCHRATE_D"], 0.0, 0.01, "norm s^2/rad", "pitch rate D gain"),
    _f("MC_YAWRATE_P", _R["MC_YAWRATE_P"], 0.0, 30.0, "norm s/rad",
       "yaw rate P gain (yaw torque authority is small: 0.034 N m)"),
    _f("MC_YAWRATE_I", _R["MC_YAWRATE_I"], 0.0, 50.0, "norm/rad", "yaw rate I gain"),
    _f("MC_RR_INT_LIM", _R["MC_RR_INT_LIM"], 0.0, 1.0, "norm", "roll/pitch/yaw rate integrator limit"),
    _f("MC_ROLLRATE_MAX", _R["MC_ROLLRATE_MAX"], 0.0, 1800.0, "deg/s", "largest roll/pitch rate setpoint"),
    _f("MC_YAWRATE_MAX", _R["MC_YAWRATE_MAX"], 0.0, 1800.0, "deg/s", "largest yaw rate setpoint"),
    # --- commander: arming, failsafes
    _f("COM_OF_LOSS_T", 1.0, 0.0, 60.0, "s", "offboard setpoints older than this trigger the offboard-loss failsafe"),
    _i("COM_OBL_RC_ACT", 0, 0, 5, "",
       "offboard-loss action: 0 position hold, 1 altitude / 2 manual (land: no RC), 3 return, 4 land, 5 hold"),
    _f("COM_DL_LOSS_T", 10.0, 5.0, 300.0, "s", "GCS heartbeat timeout of the data-link-loss failsafe"),
    _i("NAV_DLL_ACT", 0, 0, 6, "", "data-link-loss action: 0 disabled, 1 hold, 2 return, 3 land"),
    _f("COM_DISARM_LAND", 2.0, -1.0, 20.0, "s", "disarm this long after landing (< 0: never)"),
    _f("COM_DISARM_PRFLT", 10.0, -1.0, 20.0, "s", "disarm this long after arming without takeoff (< 0: never)"),
    _i("COM_ARM_WO_GPS", 1, 0, 2, "", "allow arming without a GPS fix (informational: the simulated fix is always 3D)"),
    _i("COM_LOW_BAT_ACT", 0, 0, 3, "", "battery failsafe: 0 warning only, 2 land, 3 return at critical"),
    _f("BAT_LOW_THR", 0.15, 0.12, 0.5, "norm", "battery warning level"),
    _f("BAT_CRIT_THR", 0.07, 0.05, 0.5, "norm", "battery critical level"),
    # --- return
    _f("RTL_RETURN_ALT", 60.0, 0.0, 1000.0, "m", "return altitude above home"),
    _f("RTL_DESCEND_ALT", 30.0, 2.0, 500.0, "m", "altitude above home to descend to before landing"),
    _f("RTL_LAND_DELAY", 0.0, -1.0, 300.0, "s", "hover time at RTL_DESCEND_ALT before landing (< 0: stay)"),
    _f("RTL_MIN_DIST", 10.0, 0.5, 100.0, "m", "closer than this to home the return keeps the current altitude"),
    # --- battery model
    _i("BAT1_N_CELLS", 4, 1, 14, "", "battery cell count"),
    _f("BAT1_CAPACITY", 5000.0, -1.0, 100000.0, "mAh", "battery capacity"),
    _f("BAT1_V_CHARGED", 4.05, 3.0, 5.0, "V", "cell voltage when full"),
    _f("BAT1_V_EMPTY", 3.5, 2.5, 4.0, "V", "cell voltage when empty"),
    _f("SIM_BAT_MIN_PCT", 50.0, 0.0, 100.0, "%", "the simulated battery never drains below this (PX4 SITL)"),
    _f("SIM_BAT_DRAIN", 0.0, 0.0, 100000.0, "s",
       "0: drain from the rotor power model; > 0: drain linearly in this time"),
    # --- geofence (accepted; 0 disables, as in PX4)
    _f("GF_MAX_HOR_DIST", 0.0, 0.0, 10000.0, "m", "horizontal geofence radius around home (0: off)"),
    _f("GF_MAX_VER_DIST", 0.0, 0.0, 10000.0, "m", "vertical geofence above home (0: off)"),
    # --- estimator output (what the vehicle reports as its own estimate)
    _i("EKF2_HGT_REF", 1, 0, 3, "", "height reference (1: GPS; informational)"),
)

_SPECS_BY_NAME = {spec.name: spec for spec in PARAM_SPECS}
assert all(len(s.name) <= 16 for s in PARAM_SPECS)


def encode_param_value(spec: ParamSpec, value) -> float:
    """The float sent in PARAM_VALUE.param_value: REAL32 as is, INT32 bytewise (PX4)."""
    if spec.kind == "INT32":
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode_param_value(wire_value: float, mav_type: int):
    """Inverse of `encode_param_value` for a received PARAM_SET (type from the message)."""
    if mav_type in (1, 2, 3, 4, 5, 6):  # UINT8 .. INT32: bytewise int32 (PX4 sends INT32 only)
        return struct.unpack("<i", struct.pack("<f", wire_value))[0]
    return float(wire_value)


class ParamStore:
    """The live parameter values, in the fixed order of PARAM_SPECS (index = wire index).

    `set` validates: known name, finite, within [minimum, maximum], integral for INT32;
    anything else raises InputError and leaves the value unchanged.
    """

    def __init__(self, overrides: dict | None = None):
        self.specs = PARAM_SPECS
        self.values: dict[str, float | int] = {s.name: s.default for s in PARAM_SPECS}
        for name, value in (overrides or {}).items():
            self.set(name, value)

    def __len__(self) -> int:
        return len(self.specs)

    def __getitem__(self, name: str):
        return self.values[name]

    def spec(self, name: str) -> ParamSpec:
        if name not in _SPECS_BY_NAME:
            raise InputError(f"unknown parameter {name!r}")
        return _SPECS_BY_NAME[name]

    def index_of(self, name: str) -> int:
        spec = self.spec(name)
        return self.specs.index(spec)

    def set(self, name: str, value):
        """Set a parameter (InputError if unknown, NaN/inf, out of range, non-integral INT32)."""
        spec = self.spec(name)
        try:
            number = float(value)
        except (TypeError, ValueError):
            raise InputError(f"parameter {name} needs a number, got {value!r}") from None
        if not math.isfinite(number):
            raise InputError(f"parameter {name} must be finite, got {value!r}")
        if not (spec.minimum <= number <= spec.maximum):
            raise InputError(f"parameter {name}={number:g} is outside [{spec.minimum:g}, {spec.maximum:g}]")
        if spec.kind == "INT32":
            if number != int(number):
                raise InputError(f"parameter {name} is an integer, got {value!r}")
            self.values[name] = int(number)
        else:
            # Round through float32 so that what is stored is what goes on the wire.
            self.values[name] = struct.unpack("<f", struct.pack("<f", number))[0]
        return self.values[name]

    def wire(self, name: str) -> tuple[float, int]:
        """(param_value, param_type) for PARAM_VALUE."""
        spec = self.spec(name)
        return encode_param_value(spec, self.values[name]), spec.mav_type
