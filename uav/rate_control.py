"""PX4's multicopter rate controller (mc_rate_control): body-rate setpoint -> body torque.

The one home of the rate loop that turns a collective-thrust-and-body-rates (CTBR) command
into torques: the simulated vehicle (`firmware_sim.sitl.control`) runs it on every physics
step, and the tracker's rates action space (`uav.controllers.PolicyController` with
action "rates", train/tracker_env.py) runs it once per control period. Parameter names and
meanings are PX4's; RATE_DEFAULTS are the values the simulated vehicle ships with.

Law, per axis i (roll, pitch, yaw), in normalized torque u in [-1, 1]:
    e      = rate_sp_i - gyro_i
    I_i    = clip(I_i + K_I e dt, -MC_RR_INT_LIM, MC_RR_INT_LIM)     (held while landed)
    u      = clip(K_P e + I_i - K_D dgyro_i, -1, 1),  torque_i = u * torque_max_i
with dgyro the gyro's derivative through a first-order low-pass at D_FILTER_HZ (30 Hz):
dgyro += alpha ((gyro - gyro_prev) / dt - dgyro), alpha = min(1, 2 pi 30 dt). Yaw has no D.

Two forms of the same law: `rate_control` (plain floats for one vehicle, the simulated
vehicle's form) and `BatchRateController` (numpy over B vehicles); the arithmetic is the
same operation for operation, so both give identical floats (tests/uav/test_rate_control.py).
Also the rates actor's output scaling (`rates_output_scaling`: y in [0, 1] spans thrust 0..thrust_max
and rates -max..max). Must not: import anything beyond numpy and `uav`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from uav.dynamics import QuadrotorParams
from uav.errors import InputError

__all__ = ["RATE_DEFAULTS", "D_FILTER_HZ", "rate_gains", "rate_limits", "derivative_alpha", "rate_control",
           "BatchRateController", "rates_output_scaling", "rates_from_output", "output_from_rates"]

RATE_DEFAULTS = {
    "MC_ROLLRATE_P": 0.18, "MC_ROLLRATE_I": 0.2, "MC_ROLLRATE_D": 0.003,
    "MC_PITCHRATE_P": 0.18, "MC_PITCHRATE_I": 0.2, "MC_PITCHRATE_D": 0.003,
    "MC_YAWRATE_P": 12.0, "MC_YAWRATE_I": 2.0,
    "MC_RR_INT_LIM": 0.3,
    "MC_ROLLRATE_MAX": 220.0, "MC_YAWRATE_MAX": 200.0,
}
"""PX4 rate-loop parameters of the simulated airframe (gains in normalized torque per rad/s,
limits in deg/s). The simulated vehicle's parameter table (firmware_sim/sitl/params.py)
holds the live values; these are its defaults."""
D_FILTER_HZ = 30.0  # Hz, cut-off of the gyro-derivative low-pass of the D term
_DEG = math.pi / 180.0


def rate_gains(params: Mapping) -> tuple[tuple[tuple[float, float, float], ...], float]:
    """((P, I, D) roll, pitch, yaw (yaw D = 0), integrator limit) from PX4-named params."""
    gains = ((params["MC_ROLLRATE_P"], params["MC_ROLLRATE_I"], params["MC_ROLLRATE_D"]),
             (params["MC_PITCHRATE_P"], params["MC_PITCHRATE_I"], params["MC_PITCHRATE_D"]),
             (params["MC_YAWRATE_P"], params["MC_YAWRATE_I"], 0.0))
    return gains, params["MC_RR_INT_LIM"]


def rate_limits(params: Mapping = RATE_DEFAULTS) -> tuple[float, float, float]:
    """Largest body-rate setpoints (roll, pitch, yaw) [rad/s]: MC_ROLLRATE_MAX, MC_YAWRATE_MAX."""
    rp = params["MC_ROLLRATE_MAX"] * _DEG
    return (rp, rp, params["MC_YAWRATE_MAX"] * _DEG)


def derivative_alpha(dt: float) -> float:
    """Smoothing factor of the D-term low-pass for a loop period dt [s]."""
    return min(1.0, dt * 2.0 * math.pi * D_FILTER_HZ)


def rate_control(rate_sp, gyro, dgyro, integrator: list, params: Mapping, torque_max, dt: float,
                 landed: bool) -> tuple[float, float, float]:
    """One step for one vehicle (plain floats): torque (3,) [N m]. `integrator` (3 floats) is
    updated in place; dgyro is the filtered gyro derivative [rad/s^2]."""
    gains, lim = rate_gains(params)
    out = []
    for i in range(3):
        kp, ki, kd = gains[i]
        err = rate_sp[i] - gyro[i]
        if not landed:
            integrator[i] = max(-lim, min(lim, integrator[i] + ki * err * dt))
        u = kp * err + integrator[i] - kd * dgyro[i]
        u = max(-1.0, min(1.0, u))
        out.append(u * torque_max[i])
    return (out[0], out[1], out[2])


class BatchRateController:
    """The rate loop for B vehicles (numpy), with its integrator and D-filter state.

    `reset(batch, rows=None)` clears the state (of all vehicles or the boolean mask rows);
    `step(rate_sp (B, 3), gyro (B, 3), dt) -> torque (B, 3)` [N m] runs filter + law once
    (in flight, never landed: the integrator always runs)."""

    def __init__(self, torque_max, params: Mapping | None = None):
        self.params = dict(RATE_DEFAULTS if params is None else params)
        gains, lim = rate_gains(self.params)
        self._kp = np.array([g[0] for g in gains])
        self._ki = np.array([g[1] for g in gains])
        self._kd = np.array([g[2] for g in gains])
        self._lim = float(lim)
        self.torque_max = np.asarray(torque_max, dtype=float)
        if self.torque_max.shape != (3,) or not np.all(self.torque_max > 0):
            raise InputError(f"torque_max must be three positive limits, got {torque_max}")
        self.integrator = self.gyro_prev = self.dgyro = None

    def reset(self, batch: int, rows: np.ndarray | None = None) -> None:
        if rows is None or self.integrator is None or self.integrator.shape[0] != batch:
            self.integrator = np.zeros((batch, 3))
            self.dgyro = np.zeros((batch, 3))
            self.gyro_prev = None
            return
        rows = np.asarray(rows, dtype=bool)
        self.integrator[rows] = 0.0
        self.dgyro[rows] = 0.0
        if self.gyro_prev is not None:
            self.gyro_prev[rows] = np.nan  # the next step takes the gyro itself as previous

    def step(self, rate_sp: np.ndarray, gyro: np.ndarray, dt: float) -> np.ndarray:
        b = gyro.shape[0]
        if self.integrator is None or self.integrator.shape[0] != b:
            self.reset(b)
        if self.gyro_prev is None:
            self.gyro_prev = gyro.copy()
        fresh = np.isnan(self.gyro_prev[:, 0])
        self.gyro_prev[fresh] = gyro[fresh]
        alpha = derivative_alpha(dt)
        self.dgyro += alpha * ((gyro - self.gyro_prev) / dt - self.dgyro)
        self.gyro_prev = gyro.copy()
        err = rate_sp - gyro
        self.integrator = np.maximum(-self._lim, np.minimum(self._lim, self.integrator + self._ki * err * dt))
        u = self._kp * err + self.integrator - self._kd * self.dgyro
        u = np.maximum(-1.0, np.minimum(1.0, u))
        return u * self.torque_max


# ====================================================================== CTBR output scaling
def rates_output_scaling(params: QuadrotorParams | None = None, rate_params=None) -> tuple[np.ndarray, np.ndarray]:
    """(offset (4,), gain (4,)) of the rates actor: thrust = thrust_max y0, rate_i =
    rate_max_i (2 y_i - 1) with rate_max = (MC_ROLLRATE_MAX, MC_ROLLRATE_MAX, MC_YAWRATE_MAX)."""
    p = params or QuadrotorParams()
    r = np.asarray(rate_limits(rate_params or RATE_DEFAULTS), dtype=float)
    return np.concatenate([[0.0], -r]), np.concatenate([[p.thrust_max], 2.0 * r])


def rates_from_output(y: np.ndarray, params: QuadrotorParams | None = None, rate_params=None):
    """Rates-actor output y (B, 4) -> (thrust (B,) N, body-rate setpoint (B, 3) rad/s), clipped."""
    p = params or QuadrotorParams()
    offset, gain = rates_output_scaling(p, rate_params)
    u = offset + gain * np.asarray(y, dtype=float)
    r = -offset[1:]
    return np.clip(u[:, 0], p.thrust_min, p.thrust_max), np.clip(u[:, 1:], -r, r)


def output_from_rates(thrust: np.ndarray, rates: np.ndarray, params: QuadrotorParams | None = None,
                      rate_params=None) -> np.ndarray:
    """Inverse of `rates_from_output` (labels for pre-training)."""
    offset, gain = rates_output_scaling(params, rate_params)
    u = np.concatenate([np.asarray(thrust, dtype=float)[:, None], np.asarray(rates, dtype=float)], axis=1)
    return (u - offset) / gain
