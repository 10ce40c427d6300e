"""Sensor and state-estimate noise of the vehicle: the one home of the noise figures.

Owns `SensorNoise` (the standard deviations and correlation times that the SITL's sensor
models in `firmware_sim.sitl.sensors` draw from) and `EstimatorNoise`, the batched numpy
twin of the SITL's state-estimate errors, so that tracker evaluation and training see the
controller's input exactly as noisy as a flight against the simulated vehicle does:
- position and velocity: first-order Gauss-Markov errors (stationary std `position_std`,
  `velocity_std`, correlation time `estimate_tau`); like the SITL, both are driven by the
  same white draws (the velocity error is the position error's shape, scaled);
- attitude: a Gauss-Markov error angle per body axis (`attitude_std`), applied as
  R exp(hat(e));
- body rate: the gyroscope, as the SITL's rate loop uses it: a constant seeded bias
  (`gyro_bias_std`) plus white noise (`gyro_std`).
Input checks raise `uav.errors.InputError`. Must not: import anything beyond numpy and
`uav`; step the dynamics.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np

from uav.dynamics import QuadState
from uav.errors import InputError
from uav.so3 import expm_so3

__all__ = ["SensorNoise", "EstimatorNoise"]


@dataclass(frozen=True)
class SensorNoise:
    """Noise levels (standard deviations per sample unless noted)."""

    accel_std: float = 0.05
    """Accelerometer white noise [m/s^2]."""
    gyro_std: float = 0.003
    """Gyroscope white noise [rad/s]."""
    gyro_bias_std: float = 0.001
    """Std of the constant gyro bias drawn at start [rad/s]."""
    mag_std: float = 0.002
    """Magnetometer white noise [gauss]."""
    baro_std: float = 0.1
    """Barometric altitude white noise [m]."""
    gps_horizontal_std: float = 0.3
    """Stationary std of the GPS horizontal position error [m]."""
    gps_vertical_std: float = 0.5
    """Stationary std of the GPS vertical position error [m]."""
    gps_velocity_std: float = 0.05
    """GPS velocity white noise [m/s]."""
    gps_tau: float = 10.0
    """Correlation time of the GPS position error [s]."""
    position_std: float = 0.05
    """Stationary std of the estimate's position error (LOCAL_POSITION_NED) [m]."""
    velocity_std: float = 0.03
    """Stationary std of the estimate's velocity error [m/s]."""
    attitude_std: float = 0.002
    """Stationary std of the estimate's attitude error per axis [rad] (0.11 deg)."""
    estimate_tau: float = 1.0
    """Correlation time of the estimate errors [s]."""

    def __post_init__(self):
        for name in self.__dataclass_fields__:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise InputError(f"sensor noise {name} must be a finite number >= 0, got {value!r}")
        if self.gps_tau <= 0 or self.estimate_tau <= 0:
            raise InputError("gps_tau and estimate_tau must be > 0 s")

    @classmethod
    def none(cls) -> SensorNoise:
        """No noise at all (tests that compare against the truth)."""
        return cls(**{name: 0.0 for name in cls.__dataclass_fields__ if not name.endswith("tau")})

    def scaled(self, factor: float) -> SensorNoise:
        """Every standard deviation times `factor` (correlation times unchanged)."""
        if not (math.isfinite(factor) and factor >= 0):
            raise InputError(f"noise scale must be a finite number >= 0, got {factor!r}")
        return SensorNoise(**{name: (getattr(self, name) if name.endswith("tau") else getattr(self, name) * factor)
                              for name in self.__dataclass_fields__})


class EstimatorNoise:
    """Batched state-estimate errors of B vehicles stepped every `dt` seconds (seeded).

    `observe(state)` draws one step of the error processes and returns the state as the
    controller sees it (a new QuadState; the truth is untouched). `restart(rows)` draws
    fresh initial errors and gyro biases for the vehicles in the boolean mask `rows` (new
    episodes in training). The random stream depends only on the seed and the call order,
    never on the states, so every controller flown with the same seed meets the same noise.
    """

    def __init__(self, batch: int, dt: float, rng: np.random.Generator | int, noise: SensorNoise | None = None):
        if int(batch) != batch or batch < 1:
            raise InputError(f"batch must be a positive integer, got {batch}")
        if not (math.isfinite(dt) and dt > 0):
            raise InputError(f"dt must be a positive number of seconds, got {dt!r}")
        self.noise = noise or SensorNoise()
        self.batch = int(batch)
        self.dt = float(dt)
        self._rng = np.random.default_rng(rng)
        self._a = math.exp(-self.dt / self.noise.estimate_tau)
        self._b = math.sqrt(1.0 - self._a ** 2)
        self.e_pos = np.zeros((self.batch, 3))
        self.e_vel = np.zeros((self.batch, 3))
        self.e_att = np.zeros((self.batch, 3))
        self.gyro_bias = np.zeros((self.batch, 3))
        self._draws, self._first = self.batch, 0  # per-step draws are made for _draws vehicles (`rows`)
        self.restart(np.ones(self.batch, dtype=bool))

    def restart(self, rows: np.ndarray) -> None:
        """Fresh stationary initial errors and gyro biases for the vehicles in the mask `rows`."""
        if self._draws != self.batch:
            raise InputError("restart() is not available on a row view of the noise (EstimatorNoise.rows)")
        idx = np.flatnonzero(rows)
        if idx.size == 0:
            return
        n = self.noise
        w = self._rng.standard_normal((idx.size, 12))
        self.e_pos[idx] = w[:, 0:3] * n.position_std
        self.e_vel[idx] = w[:, 3:6] * n.velocity_std
        self.e_att[idx] = w[:, 6:9] * n.attitude_std
        self.gyro_bias[idx] = w[:, 9:12] * n.gyro_bias_std

    def rows(self, first: int, count: int) -> EstimatorNoise:
        """Vehicles first .. first + count - 1 as noise of their own that goes on drawing the
        whole batch's stream (and keeps its rows of every draw): a shard of a batched
        evaluation sees exactly the errors those rows see in the whole batch. This instance
        must not be used after (the two share the generator)."""
        if not (0 <= first and count >= 1 and first + count <= self.batch):
            raise InputError(f"rows {first}..{first + count - 1} are outside the batch of {self.batch}")
        sub = copy.copy(self)
        sub.batch = int(count)
        sub._first = self._first + int(first)
        for name in ("e_pos", "e_vel", "e_att", "gyro_bias"):
            setattr(sub, name, getattr(self, name)[first:first + count].copy())
        return sub

    def peek(self, state: QuadState) -> QuadState:
        """The estimate with the current errors and no new draws (gyro: bias only)."""
        rotation = state.rotation @ expm_so3(self.e_att) if self.noise.attitude_std > 0 else state.rotation.copy()
        return QuadState(state.position + self.e_pos, state.velocity + self.e_vel, rotation,
                         state.body_rate + self.gyro_bias)

    def observe(self, state: QuadState) -> QuadState:
        """One step of the error processes; the estimate (position, velocity, attitude, gyro)."""
        if state.batch_size != self.batch:
            raise InputError(f"state batch {state.batch_size} differs from the noise batch {self.batch}")
        n, a, b = self.noise, self._a, self._b
        w = self._rng.standard_normal((self._draws, 9))[self._first:self._first + self.batch]
        self.e_pos *= a
        self.e_pos += b * n.position_std * w[:, 0:3]
        self.e_vel *= a
        self.e_vel += b * n.velocity_std * w[:, 0:3]  # same draws as the position error (as the SITL)
        self.e_att *= a
        self.e_att += b * n.attitude_std * w[:, 3:6]
        rotation = state.rotation @ expm_so3(self.e_att) if n.attitude_std > 0 else state.rotation.copy()
        return QuadState(state.position + self.e_pos, state.velocity + self.e_vel, rotation,
                         state.body_rate + self.gyro_bias + n.gyro_std * w[:, 6:9])
