"""The simulated vehicle's control law: PX4's multicopter cascade for one quadrotor.

Owns `Controller` (position P -> velocity PID -> tilt-limited thrust vector -> geometric
attitude P -> rate PID -> normalized torque, with PX4's parameter names and meanings: the
roles of PX4's mc_pos_control, mc_att_control and mc_rate_control; the rate loop's law has its
one home in `uav.rate_control`), its integrator and derivative-filter state, the yaw
setpoint, and what it last produced (telemetry: ATTITUDE_TARGET, POSITION_TARGET_LOCAL_NED).
Also the types it consumes: `NavTarget` (what the navigator asks for this step) and
`OffboardSetpoint` (a validated offboard setpoint).
`SET_ACTUATOR_CONTROL_TARGET` maps normalized controls to the physics directly: thrust =
controls[3] * thrust_max, torque_i = controls[i] * torque_max[i] (i = roll, pitch, yaw),
i.e. the tracker actor's own outputs.

Must not: know about flight modes, missions, failsafes or MAVLink; do I/O. Plain floats, no
numpy: for one vehicle that is several times faster than small arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from uav.constants import GRAVITY
from uav.dynamics import QuadrotorParams
from uav.errors import InputError
from uav.rate_control import derivative_alpha, rate_control

__all__ = ["Controller", "NavTarget", "OffboardSetpoint", "GROUND_IDLE", "wrap_angle"]

_DEG = math.pi / 180.0
GROUND_IDLE = 0.05  # normalized thrust of spinning rotors on the ground


def wrap_angle(angle: float) -> float:
    """Angle [rad] wrapped to [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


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
class NavTarget:
    """What the position controller tracks this step (per axis None = not controlled)."""

    position: list = field(default_factory=lambda: [None, None, None])
    velocity: list = field(default_factory=lambda: [None, None, None])
    acceleration: list = field(default_factory=lambda: [0.0, 0.0, 0.0])
    yaw: float | None = None
    yaw_rate: float = 0.0
    speed_xy: float = 5.0
    speed_up: float = 3.0
    speed_down: float = 1.5


class Controller:
    """The cascaded controller of one quadrotor. quad: the physical parameters (mass, thrust
    and torque limits); params: the live parameter values dict (updated in place by
    ParamStore.set, read once per step); compiled: run `thrust_attitude` compiled by numba
    (None: where installed; False: as Python, the reference)."""

    def __init__(self, quad: QuadrotorParams, params: dict, compiled: bool | None = None):
        self.params = params
        self.mass = quad.mass
        self.thrust_max = quad.thrust_max
        self.torque_max = tuple(float(t) for t in quad.torque_max)
        self.yaw_sp = 0.0
        self.yaw_initialized = False
        self._last_thrust_norm = 0.5
        self.reset_integrators()
        self._kernel = _compiled_thrust_attitude() if compiled is not False else None
        if compiled and self._kernel is None:
            raise InputError("compiled controller not available (numba missing or switched off)")
        self.compiled = self._kernel is not None
        self._kernel = self._kernel or thrust_attitude
        self._gyro_prev = (0.0, 0.0, 0.0)
        self._dgyro = [0.0, 0.0, 0.0]
        self._vel_prev = (0.0, 0.0, 0.0)
        self._dvel = [0.0, 0.0, 0.0]
        # what the controller last produced (telemetry: ATTITUDE_TARGET, POSITION_TARGET_LOCAL_NED)
        self.target_position = (math.nan, math.nan, math.nan)
        self.target_velocity = (math.nan, math.nan, math.nan)
        self.target_rotation = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
        self.target_rate = (0.0, 0.0, 0.0)

    def reset_integrators(self) -> None:
        self._vel_int = [0.0, 0.0, 0.0]
        self._rate_int = [0.0, 0.0, 0.0]

    def filter_derivatives(self, estimate, dt: float) -> None:
        """Gyro and velocity derivatives (first-order low-pass, ~30 Hz), for the D terms;
        once per step, armed or not."""
        gyro = estimate.body_rate
        alpha = derivative_alpha(dt)
        for i in range(3):
            self._dgyro[i] += alpha * ((gyro[i] - self._gyro_prev[i]) / dt - self._dgyro[i])
            self._dvel[i] += alpha * ((estimate.velocity[i] - self._vel_prev[i]) / dt - self._dvel[i])
        self._gyro_prev = gyro
        self._vel_prev = estimate.velocity

    def fly_target(self, tgt: NavTarget, est, dt: float, landed: bool) -> tuple[float, tuple]:
        """Position/velocity/acceleration target -> thrust, torque (with the ground idle rule)."""
        p = self.params
        pos = est.position
        # yaw setpoint
        if tgt.yaw is not None:
            self.yaw_sp = wrap_angle(tgt.yaw)
        elif tgt.yaw_rate:
            self.yaw_sp = wrap_angle(self.yaw_sp + tgt.yaw_rate * dt)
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
        if landed and not climbing:
            # Ground idle: rotors spin, the vehicle sits; no integrator wind-up on the ground.
            self.reset_integrators()
            self.target_position = tuple(math.nan if x is None else x for x in tgt.position)
            self.target_velocity = tuple(math.nan if x is None else x for x in vs)
            return GROUND_IDLE * self.thrust_max, (0.0, 0.0, 0.0)
        # acceleration setpoint -> thrust vector -> attitude -> rate setpoint: `thrust_attitude`
        # (plain floats; compiled by numba where installed, the same function as Python otherwise)
        self.target_position = tuple(math.nan if x is None else x for x in tgt.position)
        self.target_velocity = tuple(math.nan if x is None else x for x in vs)
        nan = math.nan
        r = est.rotation
        vi = self._vel_int
        out = self._kernel(
            nan if vs[0] is None else float(vs[0]), nan if vs[1] is None else float(vs[1]),
            nan if vs[2] is None else float(vs[2]), float(tgt.acceleration[0] or 0.0),
            float(tgt.acceleration[1] or 0.0), float(tgt.acceleration[2] or 0.0), tuple(map(float, est.velocity)),
            (self._dvel[0], self._dvel[1], self._dvel[2]), (vi[0], vi[1], vi[2]),
            tuple(map(float, (p["MPC_XY_VEL_P_ACC"], p["MPC_Z_VEL_P_ACC"], p["MPC_XY_VEL_I_ACC"],
                              p["MPC_Z_VEL_I_ACC"], p["MPC_XY_VEL_D_ACC"], p["MPC_Z_VEL_D_ACC"], p["MPC_ACC_HOR_MAX"],
                              p["MPC_TILTMAX_AIR"], p["MPC_THR_MIN"], p["MPC_THR_MAX"], p["MC_ROLL_P"],
                              p["MC_PITCH_P"], p["MC_YAW_P"], p["MC_ROLLRATE_MAX"], p["MC_YAWRATE_MAX"]))),
            float(dt), float(self.mass), float(self.thrust_max),
            tuple(map(float, (r[0][0], r[0][1], r[0][2], r[1][0], r[1][1], r[1][2], r[2][0], r[2][1], r[2][2]))),
            float(self.yaw_sp), float(tgt.yaw_rate if tgt.yaw is None else 0.0))
        f = out[0]
        vi[0], vi[1], vi[2] = out[1], out[2], out[3]
        self.target_rotation = ((out[4], out[5], out[6]), (out[7], out[8], out[9]), (out[10], out[11], out[12]))
        torque = self.rate_control((out[13], out[14], out[15]), est.body_rate, dt, landed)
        return f, torque

    @staticmethod
    def rotation_from_b3(b3, yaw: float) -> tuple:
        """Desired rotation (rows) with body z along b3 and heading yaw."""
        d = rotation_from_b3(b3[0], b3[1], b3[2], yaw)
        return ((d[0], d[1], d[2]), (d[3], d[4], d[5]), (d[6], d[7], d[8]))

    def attitude_control(self, rd, r, yaw_rate_ff: float) -> tuple:
        """Geometric attitude error e_R = vee(R_d^T R - R^T R_d) / 2 -> body rate setpoint."""
        p = self.params
        self.target_rotation = rd
        return attitude_rate_setpoint(tuple(x for row in rd for x in row), tuple(x for row in r for x in row),
                                      yaw_rate_ff, p["MC_ROLL_P"], p["MC_PITCH_P"], p["MC_YAW_P"],
                                      p["MC_ROLLRATE_MAX"], p["MC_YAWRATE_MAX"])

    def rate_control(self, rate_sp, gyro, dt: float, landed: bool) -> tuple:
        """PX4 rate loop (`uav.rate_control.rate_control`, its one home): normalized torque =
        P e + I int(e) - D d(gyro)/dt, times the axis limit (the integrator holds while landed)."""
        self.target_rate = tuple(rate_sp)
        return rate_control(rate_sp, gyro, self._dgyro, self._rate_int, self.params, self.torque_max, dt, landed)

    def offboard_low_level(self, sp: OffboardSetpoint, est, dt: float, landed: bool) -> tuple[float, tuple]:
        """Attitude / rate / actuator offboard setpoints -> thrust, torque."""
        if sp.kind == "actuator":
            c = sp.controls
            self.reset_integrators()
            return (c[3] * self.thrust_max,
                    (c[0] * self.torque_max[0], c[1] * self.torque_max[1], c[2] * self.torque_max[2]))
        thrust = sp.thrust if sp.thrust is not None else self._last_thrust_norm
        self._last_thrust_norm = thrust
        ff = tuple(0.0 if w is None else w for w in sp.body_rate)
        if sp.rotation is not None:
            rate_sp = self.attitude_control(sp.rotation, est.rotation, 0.0)
            rate_sp = (rate_sp[0] + ff[0], rate_sp[1] + ff[1], rate_sp[2] + ff[2])
        else:
            rate_sp = ff
        torque = self.rate_control(rate_sp, est.body_rate, dt, landed)
        return thrust * self.thrust_max, torque


# ---------------------------------------------------------------------- the cascade on floats
# Plain functions of floats and tuples: run as Python (the reference) or compiled by numba
# (firmware_sim.compiled) from this same source.
def rotation_from_b3(b30, b31, b32, yaw):
    """Desired rotation, row-major 9-tuple, with body z along b3 and heading yaw."""
    c, s = math.cos(yaw), math.sin(yaw)
    # b2 = b3 x (c, s, 0)
    b20, b21, b22 = -b32 * s, b32 * c, b30 * s - b31 * c
    n = math.sqrt(b20 ** 2 + b21 ** 2 + b22 ** 2)
    if n < 1e-9:  # b3 horizontal and along the heading: cannot happen under the tilt limit
        b20, b21, b22 = 0.0, 1.0, 0.0
        n = 1.0
    b20, b21, b22 = b20 / n, b21 / n, b22 / n
    b10, b11, b12 = b21 * b32 - b22 * b31, b22 * b30 - b20 * b32, b20 * b31 - b21 * b30
    return (b10, b20, b30, b11, b21, b31, b12, b22, b32)


def attitude_rate_setpoint(rd, r, yaw_rate_ff, roll_p, pitch_p, yaw_p, rollrate_max, yawrate_max):
    """e_R = vee(R_d^T R - R^T R_d) / 2 (rd, r row-major 9-tuples) -> body rate setpoint (3,)."""
    # (R_d^T R)_ij = column i of R_d . column j of R
    m21 = rd[2] * r[1] + rd[5] * r[4] + rd[8] * r[7]
    m12 = rd[1] * r[2] + rd[4] * r[5] + rd[7] * r[8]
    m02 = rd[0] * r[2] + rd[3] * r[5] + rd[6] * r[8]
    m20 = rd[2] * r[0] + rd[5] * r[3] + rd[8] * r[6]
    m10 = rd[1] * r[0] + rd[4] * r[3] + rd[7] * r[6]
    m01 = rd[0] * r[1] + rd[3] * r[4] + rd[6] * r[7]
    e0, e1, e2 = 0.5 * (m21 - m12), 0.5 * (m02 - m20), 0.5 * (m10 - m01)
    rp_max = rollrate_max * _DEG
    y_max = yawrate_max * _DEG
    return (max(-rp_max, min(rp_max, -roll_p * e0)), max(-rp_max, min(rp_max, -pitch_p * e1)),
            max(-y_max, min(y_max, -yaw_p * e2 + yaw_rate_ff)))


def _axis(vs, a_ff, vel, dvel, vint, kv, ki, kd, lim, dt):
    """One axis of the velocity PID: (acceleration setpoint, integrator); vs NaN = not controlled."""
    if vs != vs:
        return a_ff, vint
    err = vs - vel
    vint = max(-lim, min(lim, vint + ki * err * dt))
    return kv * err + vint - kd * dvel + a_ff, vint


def thrust_attitude(vs0, vs1, vs2, af0, af1, af2, vel, dvel, vint, g, dt, mass, thrust_max, r, yaw_sp, yaw_ff):
    """Velocity setpoint (NaN = axis not controlled), feed-forward acceleration, velocity (3,),
    its filtered derivative (3,), the velocity integrators (3,), the gains g (MPC_XY/Z_VEL_P,
    I, D _ACC, MPC_ACC_HOR_MAX, MPC_TILTMAX_AIR, MPC_THR_MIN/MAX, MC_ROLL/PITCH/YAW_P,
    MC_ROLLRATE_MAX, MC_YAWRATE_MAX), the attitude r (row-major 9-tuple), the yaw setpoint and
    yaw-rate feed-forward -> (collective thrust [N], the 3 new integrators, the desired
    rotation (9, row-major), the body rate setpoint (3)) as 16 floats."""
    lim_xy, lim_z = 3.0, 0.6 * GRAVITY
    a0, i0 = _axis(vs0, af0, vel[0], dvel[0], vint[0], g[0], g[2], g[4], lim_xy, dt)
    a1, i1 = _axis(vs1, af1, vel[1], dvel[1], vint[1], g[0], g[2], g[4], lim_xy, dt)
    a2, i2 = _axis(vs2, af2, vel[2], dvel[2], vint[2], g[1], g[3], g[5], lim_z, dt)
    a_max = g[6]
    h = math.hypot(a0, a1)
    if h > a_max:
        a0 *= a_max / h
        a1 *= a_max / h
    # thrust vector T = m (g e3 - a), tilt-limited
    tx, ty, tz = -mass * a0, -mass * a1, mass * (GRAVITY - a2)
    tz = max(tz, 0.1 * mass * GRAVITY)
    hmax = tz * math.tan(g[7] * _DEG)
    h = math.hypot(tx, ty)
    if h > hmax:
        tx, ty = tx * hmax / h, ty * hmax / h
    norm = math.sqrt(tx * tx + ty * ty + tz * tz)
    f = tx * r[2] + ty * r[5] + tz * r[8]  # project on the current body z axis
    f = max(g[8] * thrust_max, min(g[9] * thrust_max, f))
    rd = rotation_from_b3(tx / norm, ty / norm, tz / norm, yaw_sp)
    w = attitude_rate_setpoint(rd, r, yaw_ff, g[10], g[11], g[12], g[13], g[14])
    return (f, i0, i1, i2, rd[0], rd[1], rd[2], rd[3], rd[4], rd[5], rd[6], rd[7], rd[8], w[0], w[1], w[2])


def _compiled_thrust_attitude():
    """`thrust_attitude` compiled (None without numba): firmware_sim.compiled."""
    from firmware_sim.compiled import compiled

    z3 = (0.0, 0.0, 0.0)
    eye = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
    return compiled(thrust_attitude, (rotation_from_b3, attitude_rate_setpoint, _axis),
                    (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, z3, z3, z3, (1.0,) * 15, 0.004, 3.0, 85.0, eye, 0.0, 0.0))
