"""Desired trajectories for the tracker (§4.3.1) and their attitude by differential flatness.

Owns: the four reference shapes ('line', 'zshape', 'spiral', 'circle') as smooth analytic
functions of time, seeded random families of them (the training and test sets), references
built from user-supplied positions (`from_positions`, `load_reference_file`), and the
differential-flatness map from (acceleration, jerk, snap, yaw and its rates) to desired
rotation, thrust, body rate and body angular acceleration.
Input checks (user positions and files included) raise `uav.errors.InputError`.
Must not: simulate the vehicle or control it (`uav.dynamics`, `uav.controllers`), or import
anything but numpy/scipy and `uav`.

Conventions
-----------
- World frame z points **down**; gravity is +GRAVITY * e3; the vehicle obeys
  m dv/dt = m g e3 - f R e3 (eq. 3.5), so thrust acts along -b3 (b3 = R e3 points down in
  hover). Units: m, s, rad, N, kg.
- Time grid: t_n = n * dt, n = 0 .. n_samples - 1 (default 1000 samples, dt = 0.01 s, so
  0 to 9.99 s).
- Every generated reference starts at rest (zero velocity, acceleration and jerk, so a
  hovering vehicle at pos[:, 0] is on the reference) and speeds up over a ramp.
- Smoothness: ramps and z-shape corners use the septic smoothstep
  sigma(u) = 35u^4 - 84u^5 + 70u^6 - 20u^7, whose first three derivatives vanish at both
  ends. Position is therefore C^4 everywhere: velocity, acceleration, jerk and snap are
  continuous and analytic (the derivative of snap jumps at ramp ends and corner blends).
  Accelerations stay below MAX_ACCEL = 0.5 g (members violating it are redrawn).
- Yaw: b1 is chosen so that the ZYX Euler yaw of R_d (uav.so3.euler_from_rotation) equals
  the desired yaw exactly: y_c = (-sin psi, cos psi, 0), b1 = y_c x b3 / |y_c x b3|,
  b2 = b3 x b1 (Mellinger & Kumar 2011, rewritten for z down). Singular only when b3 is
  horizontal, far outside MAX_ACCEL.

Random families (`sample_family`), all parameters drawn uniformly per member:
  common   start position x, y in [-2, 2] m, z in [-3, -1] m (1-3 m up; a member that
           would come lower than MIN_ALTITUDE = 1 m is lifted as a whole); ramp half-width b
           in [0.75, 1.5] s (z-shape: below; the speed-up takes 2b); yaw psi0 in [-pi, pi), yaw rate in
           [-0.3, 0.3] rad/s (ramped like the speed).
  line     speed [0.5, 2.0] m/s; direction azimuth [0, 2 pi), elevation [-30, 30] deg.
  circle   radius [1, 3] m; speed [0.5, 2.0] m/s; plane normal tilted [0, 30] deg from
           vertical; phase [0, 2 pi); direction of travel +-1.
  spiral   a circle whose radius grows [0, 0.1] m/rad and which climbs or sinks
           [0.05, 0.2] m/rad along the plane normal (a conical helix).
  zshape   three straight legs (+w a, -w a + h c, +w a) with width w [2, 5] m, height h
           [1.5, 4] m, a horizontal at a random azimuth, c tilted [0, 90] deg from
           horizontal towards +z (0: a flat Z, 90: a Z standing in a vertical plane, drawn
           downwards); each corner is blended by cross-fading the legs' velocities with the
           smoothstep over 2b, b in [0.75, 1.25] s; legs take time in proportion to their
           length so the path ends at rest at the last sample.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.interpolate import make_interp_spline

from uav.constants import E3, GRAVITY
from uav.errors import InputError
from uav.so3 import vee

SHAPES = ("line", "zshape", "spiral", "circle")
DEFAULT_MASS = 4.34  # kg, the vehicle of Lee, Leok & McClamroch 2010 (as uav.dynamics)
DEFAULT_DT = 0.01  # s
DEFAULT_SAMPLES = 1000  # samples per reference (10 s at DEFAULT_DT)
MAX_ACCEL = 0.5 * GRAVITY  # m/s^2, the largest desired acceleration a family member may have
MIN_ALTITUDE = 1.0  # m, every generated reference stays this far above the ground z = 0
TRAIN_PER_SHAPE = 250  # 4 x 250 = 1000 training trajectories (§4.3.1)
TEST_PER_SHAPE = 200  # 4 x 200 = 800 test trajectories
_TRAIN_KEY, _TEST_KEY = 0, 1  # SeedSequence spawn-key domains of the two sets


# --- data --------------------------------------------------------------------------------
@dataclass
class References:
    """K desired trajectories on a common time grid (all float64, SI units).

    t (T,) s; pos, vel, acc (the dissertation's dvd), jerk, snap (K, T, 3) in m, m/s, m/s^2,
    m/s^3, m/s^4; yaw, yaw_rate, yaw_acc (K, T) rad, rad/s, rad/s^2; rotation (K, T, 3, 3)
    desired attitude R_d (body to world); body_rate (K, T, 3) rad/s, Omega_d with
    dR_d/dt = R_d hat(Omega_d); body_acc (K, T, 3) rad/s^2, dOmega_d/dt; thrust (K, T) N,
    f_d with m (g e3 - acc) = f_d R_d e3; shape (K,) str; mass kg used for the thrust.
    Indexing selects trajectories and keeps the K axis.
    """

    t: np.ndarray
    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray
    jerk: np.ndarray
    snap: np.ndarray
    yaw: np.ndarray
    yaw_rate: np.ndarray
    yaw_acc: np.ndarray
    rotation: np.ndarray
    body_rate: np.ndarray
    body_acc: np.ndarray
    thrust: np.ndarray
    shape: np.ndarray
    mass: float = DEFAULT_MASS

    _PER_TRAJECTORY = ("pos", "vel", "acc", "jerk", "snap", "yaw", "yaw_rate", "yaw_acc",
                       "rotation", "body_rate", "body_acc", "thrust", "shape")

    def __len__(self) -> int:
        return self.pos.shape[0]

    @property
    def dt(self) -> float:
        """Sample spacing in s (of the first interval; generated references are uniform)."""
        return float(self.t[1] - self.t[0]) if self.t.size > 1 else 0.0

    def __getitem__(self, index) -> References:
        if isinstance(index, (int, np.integer)):
            index = [int(index)]
        return References(self.t, **{k: getattr(self, k)[index] for k in self._PER_TRAJECTORY},
                          mass=self.mass)

    def desired_state(self) -> np.ndarray:
        """(K, T, 18) tracker input sd_t = [pd, vd, dvd, Rd] with Rd flattened row-major."""
        k, t = self.pos.shape[:2]
        return np.concatenate([self.pos, self.vel, self.acc, self.rotation.reshape(k, t, 9)], axis=-1)

    @staticmethod
    def concatenate(parts) -> References:
        """Join references that share one time grid and mass."""
        parts = list(parts)
        t, mass = parts[0].t, parts[0].mass
        for p in parts[1:]:
            if p.t.shape != t.shape or not np.array_equal(p.t, t) or p.mass != mass:
                raise InputError("references to concatenate must share the time grid and mass")
        return References(t, **{k: np.concatenate([getattr(p, k) for p in parts])
                                for k in References._PER_TRAJECTORY}, mass=mass)


class FlatAttitude(NamedTuple):
    """Outputs of `differential_flatness` (batched like its inputs)."""

    rotation: np.ndarray  # (..., 3, 3) R_d
    thrust: np.ndarray  # (...,) N
    body_rate: np.ndarray  # (..., 3) rad/s
    body_acc: np.ndarray  # (..., 3) rad/s^2


# --- differential flatness -----------------------------------------------------------------
def _unit_with_derivatives(w, w1, w2):
    """n = w / |w| and its first two time derivatives, from those of w (..., 3)."""
    rho = np.linalg.norm(w, axis=-1, keepdims=True)
    n = w / rho
    rho1 = np.sum(n * w1, axis=-1, keepdims=True)
    n1 = (w1 - n * rho1) / rho
    rho2 = (np.sum(w1 * w1, axis=-1, keepdims=True) + np.sum(w * w2, axis=-1, keepdims=True) - rho1**2) / rho
    n2 = (w2 - 2.0 * n1 * rho1 - n * rho2) / rho
    return n, n1, n2


def differential_flatness(acc, jerk, snap, yaw, yaw_rate=0.0, yaw_acc=0.0,
                          mass: float = DEFAULT_MASS) -> FlatAttitude:
    """Desired attitude, thrust, body rate and body angular acceleration of a flat output.

    acc, jerk, snap (..., 3) m/s^2, m/s^3, m/s^4; yaw, yaw_rate, yaw_acc (...) rad, rad/s,
    rad/s^2 (broadcast); mass kg. With thrust vector t = g e3 - acc (z down):
    b3 = t / |t|, f = m |t|; b1 = y_c x b3 / |y_c x b3| with y_c = (-sin yaw, cos yaw, 0),
    b2 = b3 x b1, R = [b1 b2 b3]. The time derivatives of R follow from those of t
    (-jerk, -snap) and of y_c; then hat(Omega) = R^T dR/dt and
    dOmega/dt = vee(R^T d2R/dt2) (the symmetric part -hat(Omega)^2 drops out).
    Raises InputError where |t| vanishes (free fall: thrust 0, attitude undefined) or
    b3 is horizontal (yaw undefined).
    """
    acc, jerk, snap = (np.asarray(x, dtype=float) for x in (acc, jerk, snap))
    yaw, yaw_rate, yaw_acc = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in (yaw, yaw_rate, yaw_acc)))
    w = GRAVITY * E3 - acc
    if np.any(np.linalg.norm(w, axis=-1) < 1e-6):
        raise InputError("desired acceleration reaches free fall (g e3 - acc = 0): thrust and attitude undefined")
    b3, b3d, b3dd = _unit_with_derivatives(w, -jerk, -snap)
    c, s = np.cos(yaw), np.sin(yaw)
    zero = np.zeros_like(c)
    y_c = np.stack([-s, c, zero], axis=-1)
    x_c = np.stack([c, s, zero], axis=-1)
    y_cd = -yaw_rate[..., None] * x_c
    y_cdd = -yaw_acc[..., None] * x_c + (yaw_rate**2)[..., None] * np.stack([s, -c, zero], axis=-1)
    v = np.cross(y_c, b3)
    if np.any(np.linalg.norm(v, axis=-1) < 1e-6):
        raise InputError("desired thrust direction is horizontal along the yaw axis: yaw undefined")
    v1 = np.cross(y_cd, b3) + np.cross(y_c, b3d)
    v2 = np.cross(y_cdd, b3) + 2.0 * np.cross(y_cd, b3d) + np.cross(y_c, b3dd)
    b1, b1d, b1dd = _unit_with_derivatives(v, v1, v2)
    b2 = np.cross(b3, b1)
    b2d = np.cross(b3d, b1) + np.cross(b3, b1d)
    b2dd = np.cross(b3dd, b1) + 2.0 * np.cross(b3d, b1d) + np.cross(b3, b1dd)
    rot = np.stack([b1, b2, b3], axis=-1)
    rot_d = np.stack([b1d, b2d, b3d], axis=-1)
    rot_dd = np.stack([b1dd, b2dd, b3dd], axis=-1)
    rt = np.swapaxes(rot, -1, -2)
    body_rate = vee(rt @ rot_d)
    body_acc = vee(rt @ rot_dd)
    thrust = mass * np.linalg.norm(w, axis=-1)
    return FlatAttitude(rot, thrust, body_rate, body_acc)


# --- smooth building blocks ----------------------------------------------------------------
def _septic(u):
    """sigma(u) and its first three derivatives for u already clipped to [0, 1]."""
    u2 = u * u
    s0 = u2 * u2 * (35.0 - 84.0 * u + 70.0 * u2 - 20.0 * u2 * u)
    s1 = 140.0 * u2 * u * (1.0 - u) ** 3
    s2 = 420.0 * u2 * (1.0 - u) ** 2 * (1.0 - 2.0 * u)
    s3 = 840.0 * u * (1.0 - u) * (1.0 - 5.0 * u + 5.0 * u2)
    return s0, s1, s2, s3


def smooth_ramp(x, half_width):
    """G(x) and its derivatives 1..4 (stacked, shape (5,) + x.shape) of the C^4 ramp.

    G(x) = 0 for x <= -b, G(x) = x for x >= b, and in between G = 2b S(u),
    u = (x + b) / (2b), S(u) = 7u^5 - 14u^6 + 10u^7 - 2.5u^8 = integral of the septic
    smoothstep. So G' is a smooth step from 0 to 1 over [-b, b] (b = half_width > 0, s).
    """
    x = np.asarray(x, dtype=float)
    b = np.asarray(half_width, dtype=float)
    u = np.clip((x + b) / (2.0 * b), 0.0, 1.0)
    s0, s1, s2, s3 = _septic(u)
    u2 = u * u
    integral = u2 * u2 * u * (7.0 - 14.0 * u + 10.0 * u2 - 2.5 * u2 * u)
    g0 = np.where(x >= b, x, 2.0 * b * integral)
    return np.stack([g0, s0, s1 / (2.0 * b), s2 / (2.0 * b) ** 2, s3 / (2.0 * b) ** 3])


def _compose(c, sig):
    """Derivatives 1..4 in time of c(sigma(t)) by Faa di Bruno.

    c: derivatives 0..4 of the curve in sigma, (5, K, T, 3); sig: derivatives 0..4 of
    sigma in time, (5, K, T). Returns (5, K, T, 3) with index 0 the position.
    """
    s1, s2, s3, s4 = (sig[i][..., None] for i in range(1, 5))
    return np.stack([
        c[0],
        c[1] * s1,
        c[2] * s1**2 + c[1] * s2,
        c[3] * s1**3 + 3.0 * c[2] * s1 * s2 + c[1] * s3,
        c[4] * s1**4 + 6.0 * c[3] * s1**2 * s2 + c[2] * (3.0 * s2**2 + 4.0 * s1 * s3) + c[1] * s4,
    ])


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _tilted_frame(rng, n, max_tilt):
    """Orthonormal (e1, e2, normal) per member: a plane whose 'up' normal (-e3 tilted by up
    to max_tilt rad towards a random azimuth) and a random in-plane e1."""
    tilt = rng.uniform(0.0, max_tilt, n)
    az = rng.uniform(0.0, 2.0 * np.pi, n)
    normal = np.stack([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), -np.cos(tilt)], axis=-1)
    helper = np.where(np.abs(normal[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    e1 = _unit(np.cross(normal, helper))
    rot = rng.uniform(0.0, 2.0 * np.pi, n)[:, None]
    e2 = np.cross(normal, e1)
    e1, e2 = np.cos(rot) * e1 + np.sin(rot) * e2, -np.sin(rot) * e1 + np.cos(rot) * e2
    return e1, e2, normal


# --- shapes ------------------------------------------------------------------------------
def _common(rng, n):
    start = np.stack([rng.uniform(-2, 2, n), rng.uniform(-2, 2, n), rng.uniform(-3, -1, n)], axis=-1)
    return dict(start=start, yaw0=rng.uniform(-np.pi, np.pi, n), yaw_rate=rng.uniform(-0.3, 0.3, n))


def _draw(shape, rng, n):
    p = _common(rng, n)
    if shape == "line":
        p["ramp"] = rng.uniform(0.75, 1.5, n)
        p["speed"] = rng.uniform(0.5, 2.0, n)
        az, el = rng.uniform(0, 2 * np.pi, n), np.deg2rad(rng.uniform(-30, 30, n))
        p["direction"] = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1)
    elif shape in ("circle", "spiral"):
        p["ramp"] = rng.uniform(0.75, 1.5, n)
        p["radius"] = rng.uniform(1.0, 3.0, n)
        p["speed"] = rng.uniform(0.5, 2.0, n)
        p["e1"], p["e2"], p["normal"] = _tilted_frame(rng, n, np.deg2rad(30.0))
        p["phase"] = rng.uniform(0, 2 * np.pi, n)
        p["turn"] = rng.choice([-1.0, 1.0], n)
        if shape == "spiral":
            p["growth"] = rng.uniform(0.0, 0.1, n)
            p["climb"] = rng.uniform(0.05, 0.2, n) * rng.choice([-1.0, 1.0], n)
        else:
            p["growth"] = np.zeros(n)
            p["climb"] = np.zeros(n)
    elif shape == "zshape":
        p["ramp"] = rng.uniform(0.75, 1.25, n)
        p["width"] = rng.uniform(2.0, 5.0, n)
        p["height"] = rng.uniform(1.5, 4.0, n)
        az = rng.uniform(0, 2 * np.pi, n)
        beta = np.deg2rad(rng.uniform(0, 90, n))
        a = np.stack([np.cos(az), np.sin(az), np.zeros(n)], axis=-1)
        side = np.stack([-np.sin(az), np.cos(az), np.zeros(n)], axis=-1)
        p["a"] = a
        p["c"] = np.cos(beta)[:, None] * side + np.sin(beta)[:, None] * E3
    else:
        raise InputError(f"unknown shape {shape!r}; choose one of {SHAPES}")
    return p


def _evaluate(shape, p, t):
    """Position derivatives (5, n, T, 3) and yaw derivatives (3, n, T) of drawn members."""
    n = p["start"].shape[0]
    ramp = p["ramp"][:, None]
    g = smooth_ramp(t[None, :] - ramp, ramp)  # (5, n, T): G(t - b), starts at rest at t = 0
    yaw = np.stack([p["yaw0"][:, None] + p["yaw_rate"][:, None] * g[0],
                    p["yaw_rate"][:, None] * g[1], p["yaw_rate"][:, None] * g[2]])
    zeros = np.zeros((n, t.size, 3))
    if shape == "line":
        u = p["direction"][:, None, :]
        sig = p["speed"][:, None] * g  # distance travelled, m
        c = np.stack([p["start"][:, None, :] + u * sig[0][..., None], u + zeros, zeros, zeros, zeros])
        return _compose(c, sig), yaw
    if shape in ("circle", "spiral"):
        r0, k, h = p["radius"][:, None], p["growth"][:, None], p["climb"][:, None]
        sig = (p["speed"] / p["radius"])[:, None] * g  # progress angle, rad
        theta = p["phase"][:, None] + p["turn"][:, None] * sig[0]
        e1, e2, nrm = (p[key][:, None, :] for key in ("e1", "e2", "normal"))
        # q(sigma) = cos(theta) e1 + sin(theta) e2, d^j q / d sigma^j = turn^j (rotated by j pi/2)
        q = [(p["turn"][:, None] ** j)[..., None]
             * (np.cos(theta + j * np.pi / 2)[..., None] * e1 + np.sin(theta + j * np.pi / 2)[..., None] * e2)
             for j in range(5)]
        radius = r0 + k * sig[0]
        center = p["start"][:, None, :] - (r0[..., None] * (np.cos(p["phase"])[:, None, None] * e1
                                                           + np.sin(p["phase"])[:, None, None] * e2))
        c = [center + radius[..., None] * q[0] + (h * sig[0])[..., None] * nrm]
        c.append(radius[..., None] * q[1] + k[..., None] * q[0] + h[..., None] * nrm)
        for j in range(2, 5):
            c.append(radius[..., None] * q[j] + j * k[..., None] * q[j - 1])
        return _compose(np.stack(c), sig), yaw
    # zshape: v(t) = sum_i legs_i / T_i * [G'(t - tau_i) - G'(t - tau_{i+1})], a velocity
    # cross-fade at each knot; the ramp half-width b is the blend half-width everywhere.
    w, hgt = p["width"][:, None], p["height"][:, None]
    legs = np.stack([w * p["a"], -w * p["a"] + hgt * p["c"], w * p["a"]], axis=1)  # (n, 3, 3)
    lengths = np.linalg.norm(legs, axis=-1)
    horizon = t[-1]
    b = p["ramp"]
    duration = (horizon - 2.0 * b)[:, None] * lengths / lengths.sum(axis=1, keepdims=True)
    knots = np.concatenate([b[:, None], b[:, None] + np.cumsum(duration, axis=1)], axis=1)  # (n, 4)
    p["leg_time"] = duration
    out = np.zeros((5, n, t.size, 3))
    out[0] = p["start"][:, None, :]
    gk = [smooth_ramp(t[None, :] - knots[:, i:i + 1], b[:, None]) for i in range(4)]
    for i in range(3):
        rate = (legs[:, i, :] / duration[:, i:i + 1])[None, :, None, :]
        out += rate * (gk[i] - gk[i + 1])[..., None]
    return out, yaw


def _valid(shape, p, derivs):
    ok = np.linalg.norm(derivs[2], axis=-1).max(axis=1) <= MAX_ACCEL
    if shape == "zshape":
        ok &= p["leg_time"].min(axis=1) >= 2.0 * p["ramp"]  # blends must not overlap
    return ok


def _time_grid(n_samples, dt):
    if int(n_samples) != n_samples or n_samples < 2:
        raise InputError(f"n_samples must be an integer >= 2, got {n_samples}")
    if not (np.isfinite(dt) and dt > 0):
        raise InputError(f"dt must be a positive number of seconds, got {dt}")
    return np.arange(int(n_samples)) * float(dt)


def _build(t, derivs, yaw, shape_names, mass) -> References:
    flat = differential_flatness(derivs[2], derivs[3], derivs[4], yaw[0], yaw[1], yaw[2], mass=mass)
    return References(t, derivs[0], derivs[1], derivs[2], derivs[3], derivs[4], yaw[0], yaw[1], yaw[2],
                      flat.rotation, flat.body_rate, flat.body_acc, flat.thrust,
                      np.asarray(shape_names, dtype=object), mass=mass)


def sample_family(shape: str, n: int, seed, n_samples: int = DEFAULT_SAMPLES, dt: float = DEFAULT_DT,
                  mass: float = DEFAULT_MASS) -> References:
    """n random references of one shape ('line', 'zshape', 'spiral', 'circle').

    seed: an int or np.random.SeedSequence (same seed -> same family). Parameters are drawn
    from the ranges in the module docstring; members whose acceleration would exceed
    MAX_ACCEL (or whose z-shape legs are too short for their corner blends) are redrawn,
    and members are lifted as a whole where needed to stay MIN_ALTITUDE above z = 0.
    Returns `References` with K = n, T = n_samples, sampled every dt seconds.
    """
    if shape not in SHAPES:
        raise InputError(f"unknown shape {shape!r}; choose one of {SHAPES}")
    if int(n) != n or n < 0:
        raise InputError(f"n must be a non-negative integer, got {n}")
    t = _time_grid(n_samples, dt)
    rng = np.random.default_rng(seed)
    got_d, got_y, have = [], [], 0
    for _ in range(100):
        if have >= n:
            break
        want = n - have
        draw = max(8, int(1.3 * want))  # a few spare members cover the redraws
        p = _draw(shape, rng, draw)
        derivs, yaw = _evaluate(shape, p, t)
        keep = np.flatnonzero(_valid(shape, p, derivs))[:want]
        got_d.append(derivs[:, keep])
        got_y.append(yaw[:, keep])
        have += keep.size
    if have < n:
        raise InputError(f"could not draw {n} {shape} references within MAX_ACCEL (dt or n_samples unusual?)")
    derivs = np.concatenate(got_d, axis=1)
    yaw = np.concatenate(got_y, axis=1)
    # keep every point at least MIN_ALTITUDE above the ground z = 0 (z down): lift if needed
    lift = np.maximum(0.0, derivs[0][..., 2].max(axis=1) + MIN_ALTITUDE)
    derivs[0][..., 2] -= lift[:, None]
    return _build(t, derivs, yaw, [shape] * n, mass)


def _dataset(seed, key, per_shape, n_samples, dt, mass):
    return References.concatenate(
        sample_family(shape, per_shape, np.random.SeedSequence(seed, spawn_key=(key, i)), n_samples, dt, mass)
        for i, shape in enumerate(SHAPES)
    )


def training_set(seed: int = 0, n_samples: int = DEFAULT_SAMPLES, dt: float = DEFAULT_DT,
                 mass: float = DEFAULT_MASS) -> References:
    """The 1000 training references of §4.3.1: 250 per shape, in the order of SHAPES.

    Shape i is drawn from np.random.SeedSequence(seed, spawn_key=(0, i)); `test_set` uses
    spawn_key (1, i). Different spawn keys give independent streams, so for any seeds the
    two sets share no trajectory (tests assert it), and neither equals a family drawn with a
    plain integer seed.
    """
    return _dataset(seed, _TRAIN_KEY, TRAIN_PER_SHAPE, n_samples, dt, mass)


def test_set(seed: int = 0, n_samples: int = DEFAULT_SAMPLES, dt: float = DEFAULT_DT,
             mass: float = DEFAULT_MASS) -> References:
    """The 800 test references: 200 per shape, from streams disjoint from `training_set`'s."""
    return _dataset(seed, _TEST_KEY, TEST_PER_SHAPE, n_samples, dt, mass)


test_set.__test__ = False  # not a pytest test when imported into a test module


# --- user references -----------------------------------------------------------------------
def from_positions(t, pd, yaw=None, mass: float = DEFAULT_MASS, shape: str = "user") -> References:
    """References from desired positions sampled at times t (the tracker's --reference-file).

    t (T,) s strictly increasing, T >= 6; pd (K, T, 3) or (T, 3) m; yaw None (0), a number,
    (T,) or (K, T) rad (unwrapped along time). Velocity, acceleration, jerk and snap come
    from an interpolating quintic B-spline per coordinate (scipy make_interp_spline, k = 5,
    not-a-knot ends), which is C^4 like the generated shapes. It reproduces smooth data
    closely (errors grow with the derivative order and near the two ends) but amplifies
    noise: filter noisy positions first. Raises InputError on bad shapes, NaN/inf, a
    non-increasing t, or an acceleration that reaches free fall.
    """
    t = np.asarray(t)
    pd = np.asarray(pd)
    if t.ndim != 1:
        raise InputError(f"t must be a 1-D array of times, got shape {t.shape}")
    if t.dtype.kind not in "iuf" or pd.dtype.kind not in "iuf":
        raise InputError("t and pd must be numeric arrays")
    t = t.astype(float)
    pd = pd.astype(float)
    if t.size < 6:
        raise InputError(f"need at least 6 samples for a quintic spline, got {t.size}")
    if not np.all(np.isfinite(t)):
        raise InputError("t contains NaN or inf")
    if np.any(np.diff(t) <= 0):
        raise InputError("t must be strictly increasing")
    if pd.ndim == 2:
        pd = pd[None]
    if pd.ndim != 3 or pd.shape[1:] != (t.size, 3):
        raise InputError(f"pd must have shape (K, {t.size}, 3) or ({t.size}, 3), got {np.shape(pd)}")
    if pd.shape[0] == 0:
        raise InputError("pd holds no trajectory (K = 0)")
    if not np.all(np.isfinite(pd)):
        raise InputError("pd contains NaN or inf")
    k = pd.shape[0]
    if yaw is None:
        yaw = np.zeros((k, t.size))
    else:
        yaw = np.asarray(yaw, dtype=float)
        if not np.all(np.isfinite(yaw)):
            raise InputError("yaw contains NaN or inf")
        if yaw.ndim == 0:
            yaw = np.full((k, t.size), float(yaw))
        elif yaw.shape == (t.size,):
            yaw = np.broadcast_to(yaw, (k, t.size))
        elif yaw.shape != (k, t.size):
            raise InputError(f"yaw must be a number or have shape ({t.size},) or ({k}, {t.size}), got {yaw.shape}")
    yaw = np.unwrap(yaw, axis=1)
    spline = make_interp_spline(t, pd, k=5, axis=1)
    derivs = np.stack([pd] + [spline.derivative(j)(t) for j in range(1, 5)])
    if np.ptp(yaw) == 0.0:
        yaws = np.stack([yaw, np.zeros_like(yaw), np.zeros_like(yaw)])
    else:
        ys = make_interp_spline(t, yaw, k=5, axis=1)
        yaws = np.stack([yaw, ys.derivative(1)(t), ys.derivative(2)(t)])
    return _build(t, derivs, yaws, [shape] * k, mass)


def load_reference_file(path, mass: float = DEFAULT_MASS) -> References:
    """References from an .npz with arrays `t` (T,) s and `pd` (K, T, 3) m (optional `yaw`).

    Errors (unreadable file, missing array, bad content) raise InputError with one line
    naming the file.
    """
    if not os.path.isfile(path):
        raise InputError(f"{path}: no such file")
    try:
        data = np.load(path, allow_pickle=False)
    except Exception as exc:
        raise InputError(f"{path}: not a readable .npz file ({type(exc).__name__})") from None
    if not hasattr(data, "files"):
        raise InputError(f"{path}: expected an .npz archive with arrays t and pd")
    for key in ("t", "pd"):
        if key not in data.files:
            raise InputError(f"{path}: missing array '{key}' (need t (T,) and pd (K, T, 3))")
    try:
        arrays = {key: data[key] for key in ("t", "pd", "yaw") if key in data.files}
    except Exception as exc:
        raise InputError(f"{path}: cannot read arrays ({exc})") from None
    try:
        return from_positions(arrays["t"], arrays["pd"], arrays.get("yaw"), mass=mass, shape="user")
    except ValueError as exc:
        raise InputError(f"{path}: {exc}") from None
