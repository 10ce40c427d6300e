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
    ParamStore.set, read once per step)."""

    def __init__(self, quad: QuadrotorParams, params: dict):
        self.params = params
        self.mass = quad.mass
        self.thrust_max = quad.thrust_max
        self.torque_max = tuple(float(t) for t in quad.torque_max)
        self.yaw_sp = 0.0
        self.yaw_initialized = False
        self._last_thrust_norm = 0.5
        self.reset_integrators()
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
        pos, vel = est.position, est.velocity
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
        rd = self.rotation_from_b3(b3d, self.yaw_sp)
        rate_sp = self.attitude_control(rd, r, tgt.yaw_rate if tgt.yaw is None else 0.0)
        torque = self.rate_control(rate_sp, est.body_rate, dt, landed)
        return f, torque

    @staticmethod
    def rotation_from_b3(b3, yaw: float) -> tuple:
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

    def attitude_control(self, rd, r, yaw_rate_ff: float) -> tuple:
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
