"""Sensor models of the simulated vehicle: IMU, magnetometer, barometer, GPS and the
autopilot's own state estimate, all seeded.

Owns `Sensors` (the noise levels, `SensorNoise`, live in `uav.sensor_noise`), which turns the true state of the
physics into what an autopilot would see:
- IMU (every physics step): accelerometer = specific force in the body frame,
  R^T (a - g e3) [m/s^2] (reads (0, 0, -9.81) at rest, z down), gyroscope = body rate plus
  a constant seeded bias [rad/s], each with white noise; magnetometer = a fixed earth field
  rotated into the body frame [gauss]; barometer = ISA pressure at the altitude [hPa].
- GPS (10 Hz): position with a first-order Gauss-Markov error (slowly wandering, like a
  real receiver), velocity with white noise; reported as GPS_RAW_INT.
- Estimate: what the vehicle reports in ATTITUDE / LOCAL_POSITION_NED and flies on, like
  PX4's EKF output: truth plus smooth (Gauss-Markov, time constant `estimate_tau`) errors.
  The rate controller uses the gyro directly, as PX4 does.

All values are plain Python floats (3-tuples): for one vehicle that is several times
faster than small numpy arrays. The random stream is drawn in a fixed order per step, so a
seed gives the same noise whatever the wall clock does (lockstep determinism).
Must not: do I/O, step the physics or know about MAVLink.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from uav.constants import GRAVITY
from uav.errors import InputError
from uav.sensor_noise import SensorNoise  # the noise figures' one home (shared with tracker evaluation)

__all__ = ["SensorNoise", "Sensors", "ImuSample", "GpsSample", "Estimate", "EARTH_FIELD_NED", "isa_pressure_hpa"]

EARTH_FIELD_NED = (0.21, 0.01, 0.43)  # gauss, roughly Zurich (PX4 SITL home)


def isa_pressure_hpa(altitude_m: float) -> float:
    """ISA static pressure [hPa] at an altitude AMSL [m] (troposphere)."""
    return 1013.25 * (1.0 - 2.25577e-5 * altitude_m) ** 5.25588


@dataclass
class ImuSample:
    """One IMU sample: accel (3,) body [m/s^2], gyro (3,) body [rad/s], mag (3,) body
    [gauss], pressure [hPa], pressure altitude [m AMSL], temperature [degC]."""

    accel: tuple
    gyro: tuple
    mag: tuple
    pressure_hpa: float
    pressure_alt: float
    temperature: float


@dataclass
class GpsSample:
    """One GPS fix in local NED: position (3,) [m], velocity (3,) [m/s], satellites."""

    position: tuple
    velocity: tuple
    satellites: int = 12
    eph: float = 0.9  # HDOP
    epv: float = 1.2  # VDOP


@dataclass
class Estimate:
    """The autopilot's state estimate: position (3,) [m], velocity (3,) [m/s] (NED),
    rotation 3x3 nested tuples body -> world, body rate (3,) [rad/s] (the gyro)."""

    position: tuple
    velocity: tuple
    rotation: tuple
    body_rate: tuple


def _mat_t_vec(r, v):
    """R^T v for nested-tuple R (rows) and 3-tuple v."""
    return (r[0][0] * v[0] + r[1][0] * v[1] + r[2][0] * v[2],
            r[0][1] * v[0] + r[1][1] * v[1] + r[2][1] * v[2],
            r[0][2] * v[0] + r[1][2] * v[1] + r[2][2] * v[2])


def _small_rotation(r, e):
    """R (I + hat(e)) re-orthonormalized (Gram-Schmidt on the columns): R exp(hat(e)) to
    first order in the small error angles e (3,) [rad]; rows of the result as tuples."""
    ex, ey, ez = e
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = r
    # columns of R (I + hat(e)): c0 = R (1, ez, -ey), c1 = R (-ez, 1, ex)
    a0, a1, a2 = r00 + r01 * ez - r02 * ey, r10 + r11 * ez - r12 * ey, r20 + r21 * ez - r22 * ey
    n = 1.0 / math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
    a0, a1, a2 = a0 * n, a1 * n, a2 * n
    b0, b1, b2 = -r00 * ez + r01 + r02 * ex, -r10 * ez + r11 + r12 * ex, -r20 * ez + r21 + r22 * ex
    d = a0 * b0 + a1 * b1 + a2 * b2
    b0, b1, b2 = b0 - d * a0, b1 - d * a1, b2 - d * a2
    n = 1.0 / math.sqrt(b0 * b0 + b1 * b1 + b2 * b2)
    b0, b1, b2 = b0 * n, b1 * n, b2 * n
    c0, c1, c2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
    return ((a0, b0, c0), (a1, b1, c1), (a2, b2, c2))


class Sensors:
    """Seeded sensor models for one vehicle stepped at `dt` seconds.

    Call `update(...)` once per physics step (it draws a fixed block of random numbers);
    read `imu`, `estimate` and, when `gps_fresh` is True, `gps`.
    """

    _DRAWS = 16  # normal variates per step: accel 3, gyro 3, mag 3, baro 1, estimate 6 (pos 3 + att 3)

    def __init__(self, dt: float, seed: int, noise: SensorNoise | None = None, home_altitude: float = 488.0,
                 gps_rate_hz: float = 10.0):
        if not (math.isfinite(dt) and dt > 0):
            raise InputError(f"dt must be a positive number of seconds, got {dt!r}")
        if not (math.isfinite(gps_rate_hz) and 0 < gps_rate_hz <= 1.0 / dt):
            raise InputError(f"gps rate must be in (0, {1.0 / dt:g}] Hz, got {gps_rate_hz!r}")
        self.dt = float(dt)
        self.noise = noise or SensorNoise()
        self.home_altitude = float(home_altitude)
        self._rng = np.random.default_rng(seed)
        n = self.noise
        self.gyro_bias = tuple((self._rng.standard_normal(3) * n.gyro_bias_std).tolist())
        self._gps_every = max(1, round(1.0 / (gps_rate_hz * dt)))
        self._step = 0
        # Gauss-Markov states: e_{k+1} = a e_k + sqrt(1 - a^2) sigma w_k (stationary std sigma)
        self._a_est = math.exp(-dt / n.estimate_tau)
        self._b_est = math.sqrt(1.0 - self._a_est**2)
        a_gps = math.exp(-self._gps_every * dt / n.gps_tau)
        self._a_gps, self._b_gps = a_gps, math.sqrt(1.0 - a_gps**2)
        init = self._rng.standard_normal(12).tolist()
        self._e_pos = [init[i] * n.position_std for i in range(3)]
        self._e_vel = [init[3 + i] * n.velocity_std for i in range(3)]
        self._e_att = [init[6 + i] * n.attitude_std for i in range(3)]
        self._e_gps = [init[9] * n.gps_horizontal_std, init[10] * n.gps_horizontal_std,
                       init[11] * n.gps_vertical_std]
        self._normals: list[float] = []  # variates drawn ahead, in stream order (`_draw`)
        self._next = 0
        self.imu: ImuSample | None = None
        self.gps: GpsSample | None = None
        self.estimate: Estimate | None = None
        self.gps_fresh = False

    _AHEAD = 4096  # variates drawn per refill

    def _draw(self, n: int) -> list[float]:
        """The next n standard normal variates of the generator's stream: the numbers
        `standard_normal(n)` would give here (the generator fills an array one variate after
        the other, so drawing ahead in blocks changes none of them), one numpy call per
        refill instead of one per step."""
        k = self._next
        if k + n > len(self._normals):
            self._normals = self._normals[k:] + self._rng.standard_normal(self._AHEAD).tolist()
            k = 0
        self._next = k + n
        return self._normals[k:k + n]

    def update(self, position, velocity, rotation, body_rate, accel_world) -> None:
        """New samples from the true state after a step: position, velocity (3,) NED [m, m/s],
        rotation 3x3 (nested sequences, body -> world), body_rate (3,) [rad/s] and the true
        world acceleration over the step (3,) [m/s^2] (gravity included in the motion)."""
        n = self.noise
        w = self._draw(self._DRAWS)
        # IMU: specific force = a - g e3, in the body frame
        sf = _mat_t_vec(rotation, (accel_world[0], accel_world[1], accel_world[2] - GRAVITY))
        accel = (sf[0] + n.accel_std * w[0], sf[1] + n.accel_std * w[1], sf[2] + n.accel_std * w[2])
        b = self.gyro_bias
        gyro = (body_rate[0] + b[0] + n.gyro_std * w[3], body_rate[1] + b[1] + n.gyro_std * w[4],
                body_rate[2] + b[2] + n.gyro_std * w[5])
        mb = _mat_t_vec(rotation, EARTH_FIELD_NED)
        mag = (mb[0] + n.mag_std * w[6], mb[1] + n.mag_std * w[7], mb[2] + n.mag_std * w[8])
        alt = self.home_altitude - position[2] + n.baro_std * w[9]
        self.imu = ImuSample(accel, gyro, mag, isa_pressure_hpa(alt), alt, 15.0 - 0.0065 * alt)
        # Estimate: smooth errors on position, velocity (shares the position draws, scaled
        # and lagged through its own state) and attitude.
        a, bb = self._a_est, self._b_est
        ep, ev, ea = self._e_pos, self._e_vel, self._e_att
        for i in range(3):
            ep[i] = a * ep[i] + bb * n.position_std * w[10 + i]
            ev[i] = a * ev[i] + bb * n.velocity_std * w[10 + i]
            ea[i] = a * ea[i] + bb * n.attitude_std * w[13 + i]
        rot_est = _small_rotation(rotation, ea) if n.attitude_std > 0 else tuple(tuple(row) for row in rotation)
        self.estimate = Estimate(
            (position[0] + ep[0], position[1] + ep[1], position[2] + ep[2]),
            (velocity[0] + ev[0], velocity[1] + ev[1], velocity[2] + ev[2]),
            rot_est, gyro)
        # GPS at its own rate
        self.gps_fresh = self._step % self._gps_every == 0
        if self.gps_fresh:
            g = self._draw(6)
            eg = self._e_gps
            sig = (n.gps_horizontal_std, n.gps_horizontal_std, n.gps_vertical_std)
            for i in range(3):
                eg[i] = self._a_gps * eg[i] + self._b_gps * sig[i] * g[i]
            self.gps = GpsSample(
                (position[0] + eg[0], position[1] + eg[1], position[2] + eg[2]),
                (velocity[0] + n.gps_velocity_std * g[3], velocity[1] + n.gps_velocity_std * g[4],
                 velocity[2] + n.gps_velocity_std * g[5]))
        self._step += 1
