"""State estimation of the ARM-side controller: position and velocity from the noisy IMU and the
vehicle's position report, with filterpy.

Owns `NavigationFilter`, a Kalman filter over x = [p (3) m, v (3) m/s] in the local NED frame
(z down) and `world_acceleration`, the accelerometer's specific force turned into the world
acceleration that drives it.
Must not: talk MAVLink, know about missions or controllers, import torch. The attitude comes
in as a rotation matrix (`uav.so3` converts the vehicle's quaternion). Non-finite input
raises `uav.errors.InputError` before it reaches the state.

Model
-----
The accelerometer measures the specific force in the body frame, f = R^T (a - g e3) (every
non-gravitational force, thrust, drag and ground contact alike), so with the attitude R taken
from the vehicle's own estimate (ATTITUDE_QUATERNION) the world acceleration is
a = R f + g e3 and

    p' = p + v dt + a dt^2 / 2,   v' = v + a dt          (prediction, u = a)

Given R the model is linear in x, so the EKF's Jacobians are the exact matrices
F = [[I, dt I], [0, I]] and B = [dt^2/2 I; dt I]; the filter runs filterpy's Kalman
`predict` / `update` (Joseph-form covariance update; `kf_predict` / `kf_update` here are the
same operations in the same order, without filterpy's per-call argument handling, which
costs more than the 6x6 arithmetic: tested equal to filterpy's results) with those per-step F, B and the
discrete white-acceleration process noise Q = B B^T sigma_a^2. Measurements
(LOCAL_POSITION_NED): position, and by default velocity,
z = H x + noise with H = I (6 x 6) or [I 0] (position only).

The vehicle's position report is itself an estimator's output whose errors are correlated in
time; the filter treats them as white, which makes it somewhat over-confident but not biased.
"""

from __future__ import annotations

import math

import numpy as np

from uav.constants import GRAVITY
from uav.errors import InputError

__all__ = ["NavigationFilter", "world_acceleration", "kf_predict", "kf_update", "kf_update_eye", "kf_update_h",
           "compiled_steps"]

_EYE6 = np.eye(6)


def kf_predict(x: np.ndarray, P: np.ndarray, F: np.ndarray, Q: np.ndarray, u: np.ndarray, B: np.ndarray):
    """filterpy.kalman.predict (alpha = 1): x' = F x + B u, P' = F P F^T + Q."""
    return F @ x + B @ u, (F @ P) @ F.T + Q


def kf_update(x: np.ndarray, P: np.ndarray, z: np.ndarray, R: np.ndarray, H: np.ndarray):
    """filterpy.kalman.update for a 1-d state and measurement: K = P H^T (H P H^T + R)^-1,
    x' = x + K (z - H x), Joseph form P' = (I - K H) P (I - K H)^T + K R K^T."""
    if H is _EYE6 or (H.shape == (6, 6) and np.array_equal(H, _EYE6)):
        return kf_update_eye(x, P, z, R)
    return kf_update_h(x, P, z, R, H)


def kf_update_eye(x, P, z, R):
    """`kf_update` for H = I: H x = x, P H^T = H P H^T = P and K H = K exactly, so the same
    numbers without 4 products."""
    K = P @ np.linalg.inv(P + R)
    x = x + K @ (z - x)
    i_kh = _EYE6 - K
    return x, (i_kh @ P) @ i_kh.T + (K @ R) @ K.T


def kf_update_h(x, P, z, R, H):
    """`kf_update` for a general H (m x 6)."""
    ht = H.T
    y = z - H @ x
    K = (P @ ht) @ np.linalg.inv((H @ P) @ ht + R)
    x = x + K @ y
    i_kh = _EYE6 - K @ H
    return x, (i_kh @ P) @ i_kh.T + (K @ R) @ K.T


def compiled_steps():
    """(kf_predict, kf_update_eye, kf_update_h) compiled by numba (firmware_sim.compiled; the
    same numpy expressions, BLAS / LAPACK underneath: equal to rounding), or None without
    numba. Arguments must be C-contiguous float64 arrays."""
    from firmware_sim.compiled import compiled

    x, P, h = np.zeros(6), np.eye(6), np.ascontiguousarray(_EYE6[:3])
    f = np.eye(6)
    steps = (compiled(kf_predict, (), (x, P, f, P, np.zeros(3), np.zeros((6, 3)))),
             compiled(kf_update_eye, (), (x, P, x, P)),
             compiled(kf_update_h, (), (x, P, np.zeros(3), np.eye(3), h)))
    return None if any(k is None for k in steps) else steps

_E3G = np.array([0.0, 0.0, GRAVITY])


def world_acceleration(rotation: np.ndarray, specific_force) -> np.ndarray:
    """a = R f + g e3 (3,) [m/s^2]: accelerometer specific force f (3,) body [m/s^2], R body -> world."""
    f = np.asarray(specific_force, dtype=float)
    r = np.asarray(rotation, dtype=float)
    if f.shape != (3,) or r.shape != (3, 3) or not (np.isfinite(f).all() and np.isfinite(r).all()):
        raise InputError("IMU sample or attitude is not finite")
    return r @ f + _E3G


class NavigationFilter:
    """Kalman filter over [p, v] (NED, SI units) driven by IMU accelerations (module docstring).

    accel_std: std of the world acceleration input [m/s^2] (accelerometer noise plus what a
    point sample misses between predictions); position_std [m] and velocity_std [m/s]: the
    measurement noise of the vehicle's position report; fuse_velocity: also fuse its velocity;
    max_dt: a prediction gap longer than this [s] is split (a stalled stream) -- gaps longer
    than `reset_after` [s] re-initialize at the next measurement instead.
    compiled: run the Kalman steps compiled by numba (`compiled_steps`); None (default) where
    numba is installed, False: as numpy (the reference).
    """

    def __init__(self, accel_std: float = 0.3, position_std: float = 0.05, velocity_std: float = 0.05,
                 fuse_velocity: bool = True, max_dt: float = 0.05, reset_after: float = 1.0,
                 compiled: bool | None = None):
        for name, v in (("accel_std", accel_std), ("position_std", position_std), ("velocity_std", velocity_std),
                        ("max_dt", max_dt), ("reset_after", reset_after)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise InputError(f"{name} must be a positive finite number, got {v!r}")
        self.accel_std = float(accel_std)
        self.position_std = float(position_std)
        self.velocity_std = float(velocity_std)
        self.fuse_velocity = bool(fuse_velocity)
        self.max_dt = float(max_dt)
        self.reset_after = float(reset_after)
        self._h_full, self._h_pos = _EYE6, np.eye(6)[:3].copy()
        self._r = np.diag([self.position_std**2] * 3 + [self.velocity_std**2] * 3)
        self._r_pos = self._r[:3, :3].copy()
        got = None if compiled is False else compiled_steps()
        if compiled and got is None:
            raise InputError("compiled Kalman steps not available (numba missing or switched off)")
        self.compiled = got is not None
        self._predict, self._update_eye, self._update_h = got or (kf_predict, kf_update_eye, kf_update_h)
        self._cache: dict[float, tuple] = {}
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget everything: the next measurement initializes the filter."""
        self.initialized = False
        self.t: float | None = None  # time of the filter state [s]
        self.t_measured: float | None = None  # time of the last position measurement [s]
        self.acceleration = np.zeros(3)  # last world acceleration input [m/s^2]
        self.x = np.zeros(6)  # [p, v]
        self.P = np.eye(6)
        self.predictions = 0
        self.updates = 0

    @property
    def position(self) -> np.ndarray:
        return self.x[0:3].copy()

    @property
    def velocity(self) -> np.ndarray:
        return self.x[3:6].copy()

    @property
    def covariance(self) -> np.ndarray:
        return self.P.copy()

    def age(self, t: float) -> float:
        """Seconds since the last position measurement (inf before the first)."""
        return math.inf if self.t_measured is None else t - self.t_measured

    # ------------------------------------------------------------------ steps
    def _matrices(self, dt: float):
        got = self._cache.get(dt)
        if got is None:
            f = np.eye(6)
            f[0:3, 3:6] = dt * np.eye(3)
            b = np.vstack([0.5 * dt * dt * np.eye(3), dt * np.eye(3)])
            q = b @ b.T * self.accel_std**2
            if len(self._cache) > 64:
                self._cache.clear()
            got = self._cache[dt] = (f, b, q)
        return got

    def _advance(self, t: float) -> None:
        if not self.initialized:
            return
        dt = t - self.t
        if dt <= 0.0:
            return  # same instant (lockstep frames) or a message out of order: no prediction
        steps = max(1, int(math.ceil(dt / self.max_dt - 1e-9)))
        h = round(dt / steps, 9)
        f, b, q = self._matrices(h)
        for _ in range(steps):
            self.x, self.P = self._predict(self.x, self.P, f, q, self.acceleration, b)
            self.predictions += 1
        self.t = t

    def predict_imu(self, t: float, rotation: np.ndarray, specific_force) -> None:
        """An IMU sample at time t [s]: move the state to t with the previous input, then
        take a = R f + g e3 as the input from t on."""
        a = world_acceleration(rotation, specific_force)
        self._advance(t)
        self.acceleration = a

    def update_position(self, t: float, position, velocity=None) -> None:
        """A position report at time t [s]: position (3,) m and velocity (3,) m/s (NED)."""
        p = np.array(position, dtype=float)
        v = None if velocity is None else np.array(velocity, dtype=float)
        if p.shape != (3,) or (v is not None and v.shape != (3,)) or not all(map(math.isfinite, p.tolist())) or (
                v is not None and not all(map(math.isfinite, v.tolist()))):
            raise InputError("position report must be finite 3-vectors")
        if self.initialized and self.t_measured is not None and t == self.t_measured:
            return  # the same report again (a repeated lockstep frame): fusing it twice would change the estimate
        if not self.initialized or (self.t is not None and (t - self.t > self.reset_after or t < self.t - 1.0)):
            self.x = np.concatenate([p, np.zeros(3) if v is None else v])
            self.P = np.diag([self.position_std**2] * 3 + [max(self.velocity_std, 0.5)**2] * 3)
            self.t = t
            self.t_measured = t
            self.initialized = True
            return
        self._advance(t)
        if self.fuse_velocity and v is not None:
            self.x, self.P = self._update_eye(self.x, self.P, np.concatenate([p, v]), self._r)
        else:
            self.x, self.P = self._update_h(self.x, self.P, p, self._r_pos, self._h_pos)
        self.t_measured = t
        self.updates += 1
