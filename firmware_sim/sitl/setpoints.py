"""Offboard setpoint validation: a MAVLink setpoint message in, a validated
`OffboardSetpoint` or the reason it is refused out.

Owns the setpoint limits (anything outside is refused, never applied) and one validator
per offboard message (PX4's mavlink_receiver checks):
- SET_POSITION_TARGET_LOCAL_NED: any mix of position / velocity / acceleration per axis
  (type_mask), yaw or yaw rate, frames LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED,
  BODY_OFFSET_NED, BODY_FRD (body frames rotated by the current heading, offset frames
  added to the current position);
- SET_ATTITUDE_TARGET: quaternion and/or body rates, thrust in [0, 1];
- SET_ACTUATOR_CONTROL_TARGET, group 0: roll, pitch, yaw in [-1, 1], thrust in [0, 1].
NaN/inf, out-of-range values, an unnormalized quaternion or nothing to control are
refused. `stamp_us` is the stamp a setpoint carries for lockstep (see `loop.py`).
Must not: apply a setpoint, count, send anything, or hold state.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as M

from firmware_sim.sitl.control import OffboardSetpoint
from uav.so3 import rotation_rows_from_quaternion, yaw_from_rotation_rows

__all__ = ["validate", "stamp_us", "position_target", "attitude_target", "actuator_target", "finite",
           "MAX_HORIZONTAL", "Z_RANGE", "MAX_VELOCITY", "MAX_ACCEL", "MAX_RATE", "MAX_YAW_RATE"]

MAX_HORIZONTAL = 10_000.0  # m
Z_RANGE = (-1000.0, 50.0)  # m (down)
MAX_VELOCITY = 20.0  # m/s
MAX_ACCEL = 20.0  # m/s^2
MAX_RATE = 20.0  # rad/s
MAX_YAW_RATE = 10.0  # rad/s

_FRAMES = (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_OFFSET_NED, M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED,
           M.MAV_FRAME_BODY_FRD)
_BODY = (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED, M.MAV_FRAME_BODY_FRD)
_OFFSET = (M.MAV_FRAME_LOCAL_OFFSET_NED, M.MAV_FRAME_BODY_OFFSET_NED, M.MAV_FRAME_BODY_FRD)


def finite(*values) -> bool:
    return all(math.isfinite(v) for v in values)


def stamp_us(msg) -> int:
    """The sim time [us] a setpoint is stamped with: SET_ACTUATOR_CONTROL_TARGET.time_usec,
    or time_boot_ms of the other two."""
    if msg.get_type() == "SET_ACTUATOR_CONTROL_TARGET":
        return int(msg.time_usec)
    return int(msg.time_boot_ms) * 1000


def position_target(msg, est, t: float) -> OffboardSetpoint | str:
    """SET_POSITION_TARGET_LOCAL_NED -> setpoint, or why not. est: the vehicle's estimate
    (body and offset frames); t: sim time [s] it arrived."""
    mask = msg.type_mask
    frame = msg.coordinate_frame
    if frame not in _FRAMES:
        return f"unsupported frame {frame}"
    raw_p, raw_v, raw_a = (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz), (msg.afx, msg.afy, msg.afz)
    use_p = [not mask & (1 << i) for i in range(3)]
    use_v = [not mask & (8 << i) for i in range(3)]
    use_a = [not mask & (64 << i) for i in range(3)]
    use_yaw = not mask & 1024
    use_rate = not mask & 2048
    values = [raw_p[i] for i in range(3) if use_p[i]] + [raw_v[i] for i in range(3) if use_v[i]]
    values += [raw_a[i] for i in range(3) if use_a[i]]
    values += ([msg.yaw] if use_yaw else []) + ([msg.yaw_rate] if use_rate else [])
    if not finite(*values):
        return "NaN or inf"
    if not any(use_p + use_v + use_a):
        return "nothing to control"
    if any(use_v[i] and abs(raw_v[i]) > MAX_VELOCITY for i in range(3)):
        return "velocity out of range"
    if any(use_a[i] and abs(raw_a[i]) > MAX_ACCEL for i in range(3)):
        return "acceleration out of range"
    if use_yaw and abs(msg.yaw) > 2 * math.pi or use_rate and abs(msg.yaw_rate) > MAX_YAW_RATE:
        return "yaw out of range"
    yaw_now = yaw_from_rotation_rows(est.rotation)
    body = frame in _BODY
    c, s = math.cos(yaw_now), math.sin(yaw_now)

    def rotate(vec, mask3):
        x, y, z = (vec[i] if mask3[i] else 0.0 for i in range(3))
        return (c * x - s * y, s * x + c * y, z) if body else (x, y, z)

    pos, vel, acc = rotate(raw_p, use_p), rotate(raw_v, use_v), rotate(raw_a, use_a)
    if frame in _OFFSET:
        pos = tuple(pos[i] + est.position[i] for i in range(3))
    if body and (use_p[0] != use_p[1] or use_v[0] != use_v[1] or use_a[0] != use_a[1]):
        return "body frame needs both x and y"
    if any(use_p[i] and abs(pos[i]) > MAX_HORIZONTAL for i in range(2)) or (
            use_p[2] and not Z_RANGE[0] <= pos[2] <= Z_RANGE[1]):
        return "position out of range"
    return OffboardSetpoint(
        "position", t,
        position=tuple(pos[i] if use_p[i] else None for i in range(3)),
        velocity=tuple(vel[i] if use_v[i] else None for i in range(3)),
        acceleration=tuple(acc[i] if use_a[i] else None for i in range(3)),
        yaw=msg.yaw if use_yaw else None, yaw_rate=msg.yaw_rate if use_rate else None)


def attitude_target(msg, est, t: float) -> OffboardSetpoint | str:
    """SET_ATTITUDE_TARGET -> setpoint, or why not (est is not used: same signature)."""
    mask = msg.type_mask
    use_rates = [not mask & (1 << i) for i in range(3)]
    use_thrust = not mask & 64
    use_att = not mask & 128
    rates = (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate)
    values = [rates[i] for i in range(3) if use_rates[i]] + ([msg.thrust] if use_thrust else [])
    values += list(msg.q) if use_att else []
    if not finite(*values):
        return "NaN or inf"
    if not use_att and not any(use_rates):
        return "nothing to control"
    if any(use_rates[i] and abs(rates[i]) > MAX_RATE for i in range(3)):
        return "body rate out of range"
    if use_thrust and not 0.0 <= msg.thrust <= 1.0:
        return "thrust outside [0, 1]"
    rotation = None
    if use_att:
        norm = math.sqrt(sum(q * q for q in msg.q))
        if not 0.9 <= norm <= 1.1:
            return "quaternion not normalized"
        rotation = rotation_rows_from_quaternion(msg.q)
    return OffboardSetpoint(
        "attitude", t, rotation=rotation,
        body_rate=tuple(rates[i] if use_rates[i] else None for i in range(3)),
        thrust=msg.thrust if use_thrust else None)


def actuator_target(msg, est, t: float) -> OffboardSetpoint | str:
    """SET_ACTUATOR_CONTROL_TARGET (group 0) -> setpoint, or why not (est is not used)."""
    c = list(msg.controls)
    if msg.group_mlx != 0:
        return f"control group {msg.group_mlx} not supported"
    if not finite(*c):
        return "NaN or inf"
    if any(abs(x) > 1.0 for x in c[:3]) or not 0.0 <= c[3] <= 1.0:
        return "controls outside [-1, 1] / thrust outside [0, 1]"
    return OffboardSetpoint("actuator", t, controls=(c[0], c[1], c[2], c[3]))


_VALIDATORS = {
    "SET_POSITION_TARGET_LOCAL_NED": position_target,
    "SET_ATTITUDE_TARGET": attitude_target,
    "SET_ACTUATOR_CONTROL_TARGET": actuator_target,
}


def validate(msg, est, t: float) -> OffboardSetpoint | str:
    """Any of the three offboard setpoint messages -> validated setpoint, or why not."""
    return _VALIDATORS[msg.get_type()](msg, est, t)
