"""Telemetry of the simulated vehicle: the one place where vehicle state becomes MAVLink.

Owns the message builders (pure functions: the vehicle's state in, one pymavlink message
out; PX4's mavlink streams), the default stream rates `STREAMS`, the lockstep frame
`FRAME_MESSAGES`, what the vehicle says about itself (`AUTOPILOT_CAPABILITIES`,
`FLIGHT_SW_VERSION`) and `build(name, s)`. A builder reads `s`, the vehicle's state holder
(`SitlServer`): `s.vehicle`, `s.autopilot`, `s.home`, `s.config`, `s.params`, `s.links` (error
counters), `s.load` (CPU load of the loop, 0..1) and `s.wall_start` (wall time at start,
for SYSTEM_TIME). Times in messages are sim time: time_boot_ms / time_usec of the vehicle.
Attitude conversions are `uav.so3`'s scalar twins.
Must not: change any state, send anything, or schedule streams (that is `streams.py`).
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as M

from uav.px4 import FlightMode
from uav.so3 import euler_from_rotation_rows, quaternion_from_rotation_rows, yaw_from_rotation_rows

__all__ = ["STREAMS", "STREAM_IDS", "FRAME_MESSAGES", "REQUESTABLE", "AUTOPILOT_CAPABILITIES", "FLIGHT_SW_VERSION",
           "BUILDERS", "build", "param_value"]

# PX4-compatible protocol level this vehicle emulates (1.15.0 release), encoded as PX4 does.
FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255
AUTOPILOT_CAPABILITIES = (
    M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE | M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
)
# message -> (default rate on the offboard link, on the GCS / serial link) [Hz]; 0 = off
STREAMS = {
    "HEARTBEAT": (1.0, 1.0),
    "SYS_STATUS": (2.0, 1.0),
    "EXTENDED_SYS_STATE": (5.0, 1.0),
    "ATTITUDE": (50.0, 20.0),
    "ATTITUDE_QUATERNION": (50.0, 10.0),
    "LOCAL_POSITION_NED": (50.0, 30.0),
    "GLOBAL_POSITION_INT": (50.0, 10.0),
    "HOME_POSITION": (0.5, 0.5),
    "HIGHRES_IMU": (50.0, 5.0),
    "GPS_RAW_INT": (10.0, 5.0),
    "BATTERY_STATUS": (1.0, 0.5),
    "MISSION_CURRENT": (1.0, 1.0),
    "VFR_HUD": (4.0, 4.0),
    "ALTITUDE": (10.0, 1.0),
    "ATTITUDE_TARGET": (10.0, 2.0),
    "POSITION_TARGET_LOCAL_NED": (10.0, 2.0),
    "SYSTEM_TIME": (1.0, 1.0),
    "HIL_STATE_QUATERNION": (0.0, 0.0),  # ground truth, on request (SET_MESSAGE_INTERVAL)
}
STREAM_IDS = {getattr(M, f"MAVLINK_MSG_ID_{name}"): name for name in STREAMS}
# what MAV_CMD_REQUEST_MESSAGE can ask for besides the streams
REQUESTABLE = {M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: "AUTOPILOT_VERSION"}
# the lockstep frame, in the order it is sent (HIGHRES_IMU last: "the frame is complete")
FRAME_MESSAGES = ("ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "HIGHRES_IMU")
SENSORS = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL | M.MAV_SYS_STATUS_SENSOR_3D_MAG
           | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | M.MAV_SYS_STATUS_SENSOR_GPS
           | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
           | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
           | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
           | M.MAV_SYS_STATUS_AHRS | M.MAV_SYS_STATUS_SENSOR_BATTERY | M.MAV_SYS_STATUS_PREARM_CHECK)
UINT16_MAX = 65535


def _time_ms(s) -> int:
    return int(s.vehicle.t * 1000.0) & 0xFFFFFFFF


def _time_us(s) -> int:
    return int(round(s.vehicle.t * 1e6))


def heartbeat(s):
    ap = s.autopilot
    base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if ap.armed:
        base |= M.MAV_MODE_FLAG_SAFETY_ARMED
    if ap.mode.is_auto or ap.mode is FlightMode.OFFBOARD:
        base |= M.MAV_MODE_FLAG_AUTO_ENABLED | M.MAV_MODE_FLAG_GUIDED_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
    else:
        base |= M.MAV_MODE_FLAG_STABILIZE_ENABLED | M.MAV_MODE_FLAG_GUIDED_ENABLED
    if ap.crashed:
        status = M.MAV_STATE_EMERGENCY
    elif ap.failsafe and ap.armed:
        status = M.MAV_STATE_CRITICAL
    else:
        status = M.MAV_STATE_ACTIVE if ap.armed else M.MAV_STATE_STANDBY
    return M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, base, ap.mode.custom_mode,
                                       status, 3)


def _battery_fields(bat) -> tuple[int, int, int]:
    """(voltage [mV], current [cA], remaining [%]) in MAVLink's units and field ranges
    (uint16 with UINT16_MAX = unknown, int16, int8; remaining rounded up as PX4 does)."""
    return (min(int(round(bat.voltage * 1000)), UINT16_MAX - 1), max(-1, min(int(round(bat.current_a * 100)), 32767)),
            max(0, min(100, math.ceil(bat.remaining * 100 - 1e-9))))


def sys_status(s):
    ap, bat = s.autopilot, s.vehicle.battery
    # Health as PX4 fills it: a bit is set for every component without an error, present or
    # not, so a component that does not exist is not reported as failing. The geofence is
    # neither present nor enabled (a stored fence plan is not enforced) and never breached.
    health = SENSORS | M.MAV_SYS_STATUS_GEOFENCE
    if not ap.prearm_ok()[0]:
        health &= ~M.MAV_SYS_STATUS_PREARM_CHECK
    enabled = SENSORS if ap.armed else SENSORS & ~M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    errors = sum(link.counters.rx_bad_crc + link.counters.rx_bad_data for link in s.links)
    mv, ca, pct = _battery_fields(bat)
    return M.MAVLink_sys_status_message(
        SENSORS, enabled, health, int(s.load * 1000), mv, ca, pct, 0, min(errors, UINT16_MAX), 0, 0, 0, 0, 0, 0, 0)


def extended_sys_state(s):
    return M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_UNDEFINED, s.autopilot.landed_state)


def attitude(s):
    est = s.vehicle.sensors.estimate
    roll, pitch, yaw = euler_from_rotation_rows(est.rotation)
    w = est.body_rate
    return M.MAVLink_attitude_message(_time_ms(s), roll, pitch, yaw, w[0], w[1], w[2])


def attitude_quaternion(s):
    est = s.vehicle.sensors.estimate
    q = quaternion_from_rotation_rows(est.rotation)
    w = est.body_rate
    return M.MAVLink_attitude_quaternion_message(_time_ms(s), q[0], q[1], q[2], q[3], w[0], w[1], w[2],
                                                 [0.0, 0.0, 0.0, 0.0])


def local_position_ned(s):
    est = s.vehicle.sensors.estimate
    p, v = est.position, est.velocity
    return M.MAVLink_local_position_ned_message(_time_ms(s), p[0], p[1], p[2], v[0], v[1], v[2])


def global_position_int(s):
    est = s.vehicle.sensors.estimate
    p, v = est.position, est.velocity
    lat, lon, alt = s.home.to_geodetic(*p)
    hdg = int(round(math.degrees(yaw_from_rotation_rows(est.rotation)) * 100)) % 36000
    return M.MAVLink_global_position_int_message(
        _time_ms(s), int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
        int(round(-p[2] * 1000)), int(round(v[0] * 100)), int(round(v[1] * 100)), int(round(v[2] * 100)), hdg)


def home_position(s):
    h = s.home
    return M.MAVLink_home_position_message(int(round(h.latitude_deg * 1e7)), int(round(h.longitude_deg * 1e7)),
                                           int(round(h.altitude_m * 1000)), 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0],
                                           0.0, 0.0, 0.0, _time_us(s))


def highres_imu(s):
    imu = s.vehicle.sensors.imu
    a, g, m = imu.accel, imu.gyro, imu.mag
    return M.MAVLink_highres_imu_message(_time_us(s), a[0], a[1], a[2], g[0], g[1], g[2], m[0], m[1], m[2],
                                         imu.pressure_hpa, 0.0, imu.pressure_alt, imu.temperature, 0x1FFF, 0)


def gps_raw_int(s):
    gps = s.vehicle.sensors.gps
    lat, lon, alt = s.home.to_geodetic(*gps.position)
    vel = math.hypot(gps.velocity[0], gps.velocity[1])
    cog = int(round(math.degrees(math.atan2(gps.velocity[1], gps.velocity[0])) * 100)) % 36000
    n = s.config.noise
    return M.MAVLink_gps_raw_int_message(
        _time_us(s), M.GPS_FIX_TYPE_3D_FIX, int(round(lat * 1e7)), int(round(lon * 1e7)),
        int(round(alt * 1000)), int(gps.eph * 100), int(gps.epv * 100), int(round(vel * 100)), cog,
        gps.satellites, int(round(alt * 1000)), int(n.gps_horizontal_std * 1000), int(n.gps_vertical_std * 1000),
        int(n.gps_velocity_std * 1000), 0, 0)


def battery_status(s):
    """BATTERY_STATUS in MAVLink's units: total voltage in cell 0 [mV] (cells not measured:
    UINT16_MAX), current [cA], consumed charge [mAh] and energy [hJ], remaining [%], time
    remaining at the present current [s] (0: unknown), charge state from BAT_LOW_THR /
    BAT_CRIT_THR."""
    bat, p = s.vehicle.battery, s.params
    mv, ca, pct = _battery_fields(bat)
    volts = [mv] + [UINT16_MAX] * 9
    left_mah = max(0.0, bat.remaining * p["BAT1_CAPACITY"])
    time_left = int(left_mah * 3.6 / bat.current_a) if bat.current_a > 0.1 else 0
    if bat.remaining <= p["BAT_CRIT_THR"]:
        state = M.MAV_BATTERY_CHARGE_STATE_CRITICAL
    elif bat.remaining <= p["BAT_LOW_THR"]:
        state = M.MAV_BATTERY_CHARGE_STATE_LOW
    else:
        state = M.MAV_BATTERY_CHARGE_STATE_OK
    return M.MAVLink_battery_status_message(
        0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, 32767, volts, ca, int(bat.consumed_mah),
        int(bat.energy_j / 100.0), pct, min(time_left, 2**31 - 1), state, [0, 0, 0, 0], 0, 0)


def mission_current(s):
    ap = s.autopilot
    total = len(ap.mission) if ap.mission else UINT16_MAX
    mode = 1 if ap.mode is FlightMode.MISSION else 2
    return M.MAVLink_mission_current_message(ap.mission_seq, total, ap.mission_state, mode)


def vfr_hud(s):
    est = s.vehicle.sensors.estimate
    v = est.velocity
    wind = s.vehicle.wind_now
    air = math.hypot(v[0] - wind[0], v[1] - wind[1])
    heading = int(round(math.degrees(yaw_from_rotation_rows(est.rotation)))) % 360
    throttle = int(round(100 * s.vehicle.last_thrust / s.config.quad.thrust_max))
    return M.MAVLink_vfr_hud_message(air, math.hypot(v[0], v[1]), heading, throttle,
                                     s.home.altitude_m - est.position[2], -v[2])


def altitude(s):
    est = s.vehicle.sensors.estimate
    h = -est.position[2]
    return M.MAVLink_altitude_message(_time_us(s), s.vehicle.sensors.imu.pressure_alt,
                                      s.home.altitude_m + h, h, h, h, h)


def attitude_target(s):
    ap = s.autopilot
    q = quaternion_from_rotation_rows(ap.control.target_rotation)
    w = ap.control.target_rate
    return M.MAVLink_attitude_target_message(_time_ms(s), 0, q, w[0], w[1], w[2],
                                             ap.last_thrust / s.config.quad.thrust_max)


def position_target_local_ned(s):
    ap = s.autopilot
    p, v = ap.control.target_position, ap.control.target_velocity
    mask = (M.POSITION_TARGET_TYPEMASK_AX_IGNORE | M.POSITION_TARGET_TYPEMASK_AY_IGNORE
            | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE | M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
    return M.MAVLink_position_target_local_ned_message(_time_ms(s), M.MAV_FRAME_LOCAL_NED, mask, p[0], p[1],
                                                       p[2], v[0], v[1], v[2], 0.0, 0.0, 0.0,
                                                       ap.control.yaw_sp, 0.0)


def system_time(s):
    return M.MAVLink_system_time_message(int((s.wall_start + s.vehicle.t) * 1e6), _time_ms(s))


def hil_state_quaternion(s):
    v = s.vehicle
    p, vel = v.position, v.velocity
    lat, lon, alt = s.home.to_geodetic(*p)
    w = v.body_rate
    return M.MAVLink_hil_state_quaternion_message(
        _time_us(s), quaternion_from_rotation_rows(v.rotation), w[0], w[1], w[2], int(round(lat * 1e7)),
        int(round(lon * 1e7)), int(round(alt * 1000)), int(round(vel[0] * 100)), int(round(vel[1] * 100)),
        int(round(vel[2] * 100)), 0, 0, 0, 0, 0)


def autopilot_version(s):
    uid = (0xEDF1 << 32) | (s.config.seed & 0xFFFFFFFF)
    return M.MAVLink_autopilot_version_message(
        AUTOPILOT_CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, b"edgeflt\x00", bytes(8), bytes(8), 0, 0, uid,
        [0] * 18)


BUILDERS = {
    "HEARTBEAT": heartbeat,
    "SYS_STATUS": sys_status,
    "EXTENDED_SYS_STATE": extended_sys_state,
    "ATTITUDE": attitude,
    "ATTITUDE_QUATERNION": attitude_quaternion,
    "LOCAL_POSITION_NED": local_position_ned,
    "GLOBAL_POSITION_INT": global_position_int,
    "HOME_POSITION": home_position,
    "HIGHRES_IMU": highres_imu,
    "GPS_RAW_INT": gps_raw_int,
    "BATTERY_STATUS": battery_status,
    "MISSION_CURRENT": mission_current,
    "VFR_HUD": vfr_hud,
    "ALTITUDE": altitude,
    "ATTITUDE_TARGET": attitude_target,
    "POSITION_TARGET_LOCAL_NED": position_target_local_ned,
    "SYSTEM_TIME": system_time,
    "HIL_STATE_QUATERNION": hil_state_quaternion,
    "AUTOPILOT_VERSION": autopilot_version,
}
assert set(STREAMS) <= set(BUILDERS)


def build(name: str, s):
    """The message `name` (a STREAMS or REQUESTABLE name) for the state `s`, now."""
    return BUILDERS[name](s)


def param_value(s, name: str):
    """PARAM_VALUE for the parameter `name` (INT32 bytewise, as PX4)."""
    value, kind = s.params.wire(name)
    return M.MAVLink_param_value_message(name.encode(), value, kind, len(s.params), s.params.index_of(name))
