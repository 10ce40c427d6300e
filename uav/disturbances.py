"""Batched wind disturbances for the quadrotor: discrete gusts, Dryden turbulence, drag.

Owns three things, all batched over B vehicles and seeded:
- `GustSchedule`: the gust of §4.3.4, a constant world-frame force that pushes each
  vehicle off its path for 5 consecutive steps starting at a random step (one onset and
  one direction per vehicle).
- `DrydenTurbulence`: continuous turbulence, the MIL-F-8785C low-altitude Dryden model,
  as exactly discretized shaping filters driven by seeded white noise; gives a wind
  velocity (B, 3) [m/s] per step.
- `LinearDrag`: a linear aerodynamic drag model turning the air-relative velocity into a
  force, so that wind acts on `uav.dynamics.Quadrotor.step` through its `force=` input.

Everything is in the world frame (z down) and SI units. Input checks raise
`uav.errors.InputError`. This module must not step the dynamics itself or import torch; it
only produces forces and wind velocities.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm, solve_continuous_lyapunov

from uav.errors import InputError

__all__ = [
    "GUST_MAGNITUDES",
    "GUST_DURATION_STEPS",
    "TURBULENCE_W20",
    "GustSchedule",
    "DrydenTurbulence",
    "LinearDrag",
    "dryden_scales",
]

GUST_DURATION_STEPS = 5  # steps a gust lasts (§4.3.4)

# Gust force magnitudes [N] for the default 4.34 kg vehicle (weight m g = 42.6 N).
# - "small": 10 N = 0.23 m g, a 2.3 m/s^2 shove; the vehicle holds against it with
#   5% more thrust and a 13 deg tilt.
# - "large": 40 N = 0.94 m g, about its own weight sideways; still rejectable, since
#   thrust_max = 85 N can hold against up to sqrt(85^2 - 42.6^2) = 73.5 N horizontally
#   (a 43 deg tilt), so a good tracker must recover but may saturate.
# Over the 5 steps of a gust the velocity change is F * 5 dt / m: 0.12 m/s (small) and
# 0.46 m/s (large) at dt = 0.01 s, ten times that at dt = 0.1 s.
GUST_MAGNITUDES = {"small": 10.0, "large": 40.0}  # N

# MIL-F-8785C low-altitude turbulence intensities: wind speed at 20 ft (6.1 m), W20,
# for light / moderate / severe turbulence (15 / 30 / 45 knots), in m/s.
TURBULENCE_W20 = {"light": 7.716, "moderate": 15.433, "severe": 23.150}  # m/s

_FT = 0.3048  # m per foot


def _generator(rng) -> np.random.Generator:
    """Accept a Generator or an integer seed (seeded randomness only)."""
    if isinstance(rng, np.random.Generator):
        return rng
    if isinstance(rng, (int, np.integer)) and not isinstance(rng, bool):
        return np.random.default_rng(int(rng))
    raise InputError(f"rng must be a numpy Generator or an integer seed, got {type(rng).__name__}")


def _positive_int(name: str, value, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise InputError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


# ====================================================================== gusts
@dataclass(frozen=True)
class GustSchedule:
    """One gust per vehicle: force `forces[b]` [N, world frame] acts during the steps
    onset_steps[b] <= k < onset_steps[b] + duration, zero otherwise.

    Build it with `GustSchedule.sample`; query it with `force_at(step)` each step and pass
    the result as `force=` to `Quadrotor.step` (add it to any drag force).
    """

    onset_steps: np.ndarray
    """(B,) int: first step of each vehicle's gust."""
    forces: np.ndarray
    """(B, 3) float: gust force while active [N], world frame."""
    duration: int = GUST_DURATION_STEPS
    """Number of consecutive steps a gust lasts."""

    def __post_init__(self):
        onset = np.asarray(self.onset_steps)
        forces = np.asarray(self.forces, dtype=float)
        if onset.ndim != 1 or not np.issubdtype(onset.dtype, np.integer):
            raise InputError(f"onset_steps must be a (B,) integer array, got {onset.dtype} {onset.shape}")
        if forces.shape != (onset.shape[0], 3) or not np.isfinite(forces).all():
            raise InputError(f"forces must be a finite ({onset.shape[0]}, 3) array, got {forces.shape}")
        _positive_int("duration", self.duration)

    @property
    def batch_size(self) -> int:
        return self.onset_steps.shape[0]

    @classmethod
    def sample(
        cls,
        batch: int,
        n_steps: int,
        magnitude: str | float,
        rng,
        duration: int = GUST_DURATION_STEPS,
        horizontal: bool = True,
        earliest: int = 0,
    ) -> GustSchedule:
        """Draw a gust for each of `batch` vehicles in an episode of `n_steps` steps.

        magnitude: "small" or "large" (see GUST_MAGNITUDES) or a force in N (>= 0).
        rng: numpy Generator or integer seed. Onsets are uniform over the integers
        [earliest, n_steps - duration], so the whole gust falls inside the episode.
        Directions are uniform on the horizontal circle (horizontal=True, the default:
        pushes off the path, not into the ground) or on the unit sphere.
        """
        batch = _positive_int("batch", batch)
        duration = _positive_int("duration", duration)
        n_steps = _positive_int("n_steps", n_steps, minimum=duration)
        earliest = _positive_int("earliest", earliest, minimum=0)
        if earliest > n_steps - duration:
            raise InputError(
                f"earliest={earliest} leaves no room for a {duration}-step gust in {n_steps} steps"
            )
        if isinstance(magnitude, str):
            if magnitude not in GUST_MAGNITUDES:
                raise InputError(
                    f"unknown gust magnitude {magnitude!r}; choose {sorted(GUST_MAGNITUDES)} or newtons"
                )
            newtons = GUST_MAGNITUDES[magnitude]
        else:
            newtons = float(magnitude)
            if not (np.isfinite(newtons) and newtons >= 0):
                raise InputError(f"gust magnitude must be a finite force >= 0 N, got {magnitude!r}")
        gen = _generator(rng)
        onset = gen.integers(earliest, n_steps - duration + 1, size=batch)
        if horizontal:
            heading = gen.uniform(0.0, 2.0 * np.pi, size=batch)
            direction = np.stack([np.cos(heading), np.sin(heading), np.zeros(batch)], axis=1)
        else:
            direction = gen.standard_normal((batch, 3))
            direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        return cls(onset_steps=onset, forces=newtons * direction, duration=duration)

    def active(self, step: int) -> np.ndarray:
        """(B,) bool: whose gust acts at integer `step`."""
        if isinstance(step, bool) or not isinstance(step, (int, np.integer)):
            raise ValueError(f"step must be an integer, got {step!r}")
        return (self.onset_steps <= step) & (step < self.onset_steps + self.duration)

    def force_at(self, step: int) -> np.ndarray:
        """(B, 3) gust force [N, world frame] at integer `step` (zero outside the gust)."""
        return self.forces * self.active(step)[:, None]


# ====================================================================== Dryden turbulence
def dryden_scales(altitude: float, wind_speed_20ft: float) -> tuple[np.ndarray, np.ndarray]:
    """MIL-F-8785C low-altitude Dryden scales: (sigma (3,) [m/s], length (3,) [m]) for the
    (u, v, w) = (along-wind, lateral, vertical) components.

    With h the altitude in feet (clamped to the model's range 10 ft <= h <= 1000 ft) and
    W20 the wind speed at 20 ft:
        L_w = h,  L_u = L_v = h / (0.177 + 0.000823 h)^1.2
        sigma_w = 0.1 W20,  sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4
    """
    if not (np.isfinite(altitude) and 0.0 < altitude <= 1000.0 * _FT):
        raise InputError(f"altitude must be in (0, 304.8] m for the low-altitude model, got {altitude!r}")
    if not (np.isfinite(wind_speed_20ft) and wind_speed_20ft >= 0.0):
        raise InputError(f"wind_speed_20ft must be a finite speed >= 0 m/s, got {wind_speed_20ft!r}")
    h_ft = max(altitude / _FT, 10.0)
    k = 0.177 + 0.000823 * h_ft
    length_u = h_ft / k**1.2 * _FT
    sigma_w = 0.1 * wind_speed_20ft
    sigma_u = sigma_w / k**0.4
    return np.array([sigma_u, sigma_u, sigma_w]), np.array([length_u, length_u, h_ft * _FT])


def _psd_sqrt(m: np.ndarray) -> np.ndarray:
    """Symmetric square root S (S S^T = m) of a positive semidefinite matrix, robust to
    the near-singular discrete noise covariances of small dt (where Cholesky can fail)."""
    vals, vecs = np.linalg.eigh(0.5 * (m + m.T))
    return vecs * np.sqrt(np.clip(vals, 0.0, None))


class DrydenTurbulence:
    """Seeded, batched Dryden turbulence (MIL-F-8785C low altitude), stepped at fixed dt.

    The three components follow the Dryden spectra for an air mass frozen and advected
    past the vehicle at `airspeed` V (Taylor's hypothesis):
        H_u(s) = sigma_u sqrt(2 L_u / (pi V)) / (1 + (L_u/V) s)
        H_v(s) = sigma_v sqrt(L_v / (pi V)) (1 + sqrt(3) (L_v/V) s) / (1 + (L_v/V) s)^2
        H_w(s) = same form as H_v with L_w, sigma_w.
    Each filter is written in state space and discretized exactly (matrix exponential for
    the transition, Van Loan's method for the noise covariance); the output gain is set
    so that the stationary standard deviation is exactly sigma (the spectra's
    normalization), and the filter state starts from its stationary distribution, so
    there is no warm-up transient. u is along `heading` (radians from world x, in the
    horizontal plane), v is 90 deg to its right, w is vertical (down positive); the
    returned wind also includes the constant `mean_wind`.

    Parameters: batch B; dt [s]; rng (Generator or int seed); intensity "light",
    "moderate", "severe" (TURBULENCE_W20) or a W20 wind speed in m/s; altitude [m]
    (default 10 m); airspeed V [m/s] > 0, the vehicle's speed relative to the mean air
    (a hovering vehicle in a mean wind W: V = |W|; default 5 m/s); heading [rad];
    mean_wind (3,) world frame [m/s].
    """

    def __init__(
        self,
        batch: int,
        dt: float,
        rng,
        intensity: str | float = "light",
        altitude: float = 10.0,
        airspeed: float = 5.0,
        heading: float = 0.0,
        mean_wind=(0.0, 0.0, 0.0),
    ):
        self.batch = _positive_int("batch", batch)
        if not (np.isfinite(dt) and dt > 0):
            raise InputError(f"dt must be a positive finite number of seconds, got {dt!r}")
        if not (np.isfinite(airspeed) and airspeed > 0):
            raise InputError(f"airspeed must be a positive finite speed in m/s, got {airspeed!r}")
        if isinstance(intensity, str):
            if intensity not in TURBULENCE_W20:
                raise InputError(
                    f"unknown intensity {intensity!r}; choose {sorted(TURBULENCE_W20)} or a W20 in m/s"
                )
            w20 = TURBULENCE_W20[intensity]
        else:
            w20 = float(intensity)
        self.mean_wind = np.asarray(mean_wind, dtype=float)
        if self.mean_wind.shape != (3,) or not np.isfinite(self.mean_wind).all():
            raise InputError(f"mean_wind must be a finite (3,) vector in m/s, got {mean_wind!r}")
        self.dt = float(dt)
        self.airspeed = float(airspeed)
        self.sigma, self.length_scale = dryden_scales(float(altitude), w20)
        self._rng = _generator(rng)
        c, s = np.cos(heading), np.sin(heading)
        self._to_world = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])  # (u,v,w) -> world

        # Block-diagonal 5-state system: u (1 state), v (2 states), w (2 states).
        blocks = [self._first_order(self.length_scale[0])]
        blocks += [self._second_order(self.length_scale[i]) for i in (1, 2)]
        n = sum(b[0].shape[0] for b in blocks)
        self._ad = np.zeros((n, n))  # discrete transition
        noise = np.zeros((n, n))  # square root of the discrete noise covariance
        stationary = np.zeros((n, n))  # square root of the stationary covariance
        out = np.zeros((3, n))  # state -> (u, v, w) [m/s]
        i = 0
        for comp, (a, b, cvec) in enumerate(blocks):
            k = a.shape[0]
            ad, qd = self._discretize(a, b, self.dt)
            p = solve_continuous_lyapunov(a, -b @ b.T)
            gain = self.sigma[comp] / np.sqrt(cvec @ p @ cvec)
            sl = slice(i, i + k)
            self._ad[sl, sl] = ad
            noise[sl, sl] = _psd_sqrt(qd)
            stationary[sl, sl] = _psd_sqrt(p)
            out[comp, sl] = gain * cvec
            i += k
        self._noise_t = noise.T.copy()
        self._ad_t = self._ad.T.copy()
        self._out_t = (self._to_world @ out).T.copy()  # state -> world wind, (n, 3)
        self._state = self._rng.standard_normal((self.batch, n)) @ stationary.T

    def _first_order(self, length: float):
        t = length / self.airspeed
        # 1 / (1 + T s), T = L / V:  x' = -x / T + xi,  y = x / T
        return np.array([[-1.0 / t]]), np.array([[1.0]]), np.array([1.0 / t])

    def _second_order(self, length: float):
        t = length / self.airspeed
        # (1 + sqrt(3) T s) / (1 + T s)^2 in controllable canonical form.
        a = np.array([[0.0, 1.0], [-1.0 / t**2, -2.0 / t]])
        b = np.array([[0.0], [1.0]])
        c = np.array([1.0 / t**2, np.sqrt(3.0) / t])
        return a, b, c

    @staticmethod
    def _discretize(a: np.ndarray, b: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Exact zero-mean Gauss-Markov discretization: (A_d, Q_d) with unit noise intensity."""
        n = a.shape[0]
        m = np.zeros((2 * n, 2 * n))
        m[:n, :n] = -a
        m[:n, n:] = b @ b.T
        m[n:, n:] = a.T
        g = expm(m * dt)
        ad = g[n:, n:].T
        return ad, ad @ g[:n, n:]

    def step(self) -> np.ndarray:
        """Advance one dt and return the wind velocity (B, 3) [m/s, world frame]."""
        noise = self._rng.standard_normal(self._state.shape)
        self._state = self._state @ self._ad_t + noise @ self._noise_t
        return self._state @ self._out_t + self.mean_wind

    def sample(self, n_steps: int) -> np.ndarray:
        """Wind velocities for the next n_steps steps, (n_steps, B, 3) [m/s, world frame]."""
        n_steps = _positive_int("n_steps", n_steps)
        return np.stack([self.step() for _ in range(n_steps)])


# ====================================================================== drag
@dataclass(frozen=True)
class LinearDrag:
    """Linear aerodynamic (rotor + body) drag, F = -R D R^T (v - w_air) [N].

    D = diag(coefficients) [N s/m] acts in the body frame (R body -> world; pass
    rotation=None to use D in the world frame). Defaults: 0.3 1/s mass-normalized
    horizontally and 0.15 1/s vertically for the 4.34 kg vehicle (1.30 and 0.65 N s/m):
    the order of magnitude identified for rotor drag of quadrotors in flight experiments
    (e.g. Faessler et al., RA-L 2018); assumed, not from the dissertation. At 5 m/s of
    relative air speed this is 6.5 N horizontally.
    """

    coefficients: tuple[float, float, float] = (1.30, 1.30, 0.65)
    """Body-frame drag coefficients (d_x, d_y, d_z) [N s/m]."""

    def __post_init__(self):
        d = np.asarray(self.coefficients, dtype=float)
        if d.shape != (3,) or not np.isfinite(d).all() or (d < 0).any():
            raise InputError(
                f"drag coefficients must be three finite values >= 0 N s/m, got {self.coefficients}"
            )

    def force(self, velocity, wind, rotation=None) -> np.ndarray:
        """Drag force (B, 3) [N, world frame] on vehicles with velocity (B, 3) [m/s] in wind
        (B, 3) or (3,) [m/s], with attitude rotation (B, 3, 3) body -> world (or None)."""
        v = np.asarray(velocity, dtype=float)
        if v.ndim != 2 or v.shape[1] != 3:
            raise InputError(f"velocity must have shape (B, 3), got {v.shape}")
        w = np.asarray(wind, dtype=float)
        if w.shape not in ((3,), v.shape):
            raise InputError(f"wind must have shape (3,) or {v.shape}, got {w.shape}")
        relative = v - w
        if not np.isfinite(relative).all():
            raise InputError("velocity or wind contains NaN or inf")
        d = np.asarray(self.coefficients, dtype=float)
        if rotation is None:
            return -d * relative
        r = np.asarray(rotation, dtype=float)
        if r.shape != (v.shape[0], 3, 3):
            raise InputError(f"rotation must have shape ({v.shape[0]}, 3, 3), got {r.shape}")
        body = np.einsum("bji,bj->bi", r, relative)  # R^T (v - w)
        return -np.einsum("bij,bj->bi", r, d * body)
