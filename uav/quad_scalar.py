"""Single-vehicle quadrotor dynamics on plain Python floats: the same integrators as
`uav.dynamics.Quadrotor.step`, for B = 1 without numpy.

Owns `ScalarQuadrotor`, whose `step` advances ONE vehicle by one time step with exactly
the equations, saturation and operation order of `Quadrotor.step` (its default
behaviour: the same "rkmk4" or "lie_euler" integrator, thrust and torque clipped to the
parameter limits, the optional world-frame force and body torque added), so the two agree
to rounding (tests/firmware_sim/test_sitl_scalar.py checks 1e-9 over long flights). Use it where
one vehicle is stepped at a time (a simulated MAVLink vehicle in lockstep): a batch-1
`Quadrotor.step` spends ~100-200 us in numpy call overhead. The integrator itself
(`integrate`, plain functions of floats and tuples, `INTEGRATE_HELPERS` the functions it
calls) can be given compiled (the simulated vehicle compiles this same source with numba
where numba is installed, firmware_sim.compiled); as Python it is the reference, and
tests/firmware_sim/test_sitl_scalar.py checks both against the batched path.

The state is a `ScalarState`: four small lists, position (3,) [m] and velocity (3,) [m/s]
in the world frame (z down), rotation (9,) body -> world row-major, body rate (3,)
[rad/s], updated in place (no allocation of state per step). The parameters are read once
from `uav.dynamics.QuadrotorParams` (the one home of the airframe numbers); the Rodrigues
coefficients use the same Taylor series as `uav.dynamics` for small angles.
Must not: import anything but the standard library and `uav` (numpy only for conversion
to and from `QuadState`); hold controller logic; do I/O.
"""

from __future__ import annotations

import math

import numpy as np

from uav.constants import GRAVITY
from uav.dynamics import INTEGRATORS, QuadrotorParams, QuadState
from uav.errors import InputError

__all__ = ["ScalarQuadrotor", "ScalarState", "integrate", "INTEGRATE_HELPERS"]

# sin(t)/t and (1 - cos t)/t^2 as polynomials in t2 = t^2 (highest power first): the
# coefficients of uav.dynamics._SINC_TAYLOR, evaluated in the same Horner order.
_TAYLOR_A = (-1.0 / 39916800.0, 1.0 / 362880.0, -1.0 / 5040.0, 1.0 / 120.0, -1.0 / 6.0, 1.0)
_TAYLOR_B = (-1.0 / 479001600.0, 1.0 / 3628800.0, -1.0 / 40320.0, 1.0 / 720.0, -1.0 / 24.0, 0.5)


def _coeffs(t2: float) -> tuple[float, float]:
    """(sin t / t, (1 - cos t) / t^2) for t2 = t^2, as uav.dynamics computes them."""
    if t2 < 1e-2:
        ca, cb = _TAYLOR_A, _TAYLOR_B
        a = ca[0] * t2
        b = cb[0] * t2
        for i in range(1, 5):
            a = (a + ca[i]) * t2
            b = (b + cb[i]) * t2
        return a + 1.0, b + 0.5
    t = math.sqrt(t2)
    if t < 1e-4:
        return 1.0 - t2 / 6.0, 0.5 - t2 / 24.0
    return math.sin(t) / t, (1.0 - math.cos(t)) / (t * t)


class ScalarState:
    """One vehicle's state: position, velocity, body_rate (3-lists), rotation (9-list,
    row-major body -> world). `from_quad_state` / `to_quad_state` convert from / to a
    batch-1 `QuadState`."""

    __slots__ = ("position", "velocity", "rotation", "body_rate")

    def __init__(self, position=(0.0, 0.0, 0.0), velocity=(0.0, 0.0, 0.0),
                 rotation=(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0), body_rate=(0.0, 0.0, 0.0)):
        self.position = [float(x) for x in position]
        self.velocity = [float(x) for x in velocity]
        self.rotation = [float(x) for x in rotation]
        self.body_rate = [float(x) for x in body_rate]
        if len(self.position) != 3 or len(self.velocity) != 3 or len(self.rotation) != 9 or len(self.body_rate) != 3:
            raise InputError("ScalarState needs position, velocity, body_rate of 3 and rotation of 9 numbers")

    @classmethod
    def from_quad_state(cls, state: QuadState, index: int = 0) -> ScalarState:
        """Vehicle `index` of a batched state."""
        return cls(state.position[index].tolist(), state.velocity[index].tolist(),
                   state.rotation[index].reshape(9).tolist(), state.body_rate[index].tolist())

    def to_quad_state(self) -> QuadState:
        """A new batch-1 `QuadState` with this state."""
        return QuadState(np.array([self.position]), np.array([self.velocity]),
                         np.array(self.rotation).reshape(1, 3, 3), np.array([self.body_rate]))

    def to_vector(self) -> list:
        """[p, v, R row-major, Omega] (18 floats), the layout of `QuadState.to_vector`."""
        return self.position + self.velocity + self.rotation + self.body_rate


class ScalarQuadrotor:
    """`uav.dynamics.Quadrotor` for one vehicle on floats. After each step
    `last_saturated` is True when the thrust or torque command was clipped.
    kernel: a replacement for `integrate` with the same signature and results, e.g. the same
    function compiled by numba (`firmware_sim.compiled.compiled_integrate`); None runs
    `integrate` as Python (the reference)."""

    def __init__(self, params: QuadrotorParams | None = None, integrator: str = "rkmk4", kernel=None):
        if integrator not in INTEGRATORS:
            raise InputError(f"unknown integrator {integrator!r}; choose one of {INTEGRATORS}")
        self.params = p = params or QuadrotorParams()
        self.integrator = integrator
        self._rk4 = integrator == "rkmk4"
        self.compiled = kernel is not None
        self._integrate = kernel or integrate
        jx, jy, jz = (float(v) for v in p.inertia)
        self._inv_j = (1.0 / jx, 1.0 / jy, 1.0 / jz)
        self._gyro = ((jz - jy) / jx, (jx - jz) / jy, (jy - jx) / jz)
        self._tau_max = tuple(float(t) for t in p.torque_max)
        self._mass = float(p.mass)
        self._weight = p.mass * GRAVITY
        self._thrust_min, self._thrust_max = float(p.thrust_min), float(p.thrust_max)
        self.last_saturated = False
        self.last_thrust = 0.0
        self.last_torque = (0.0, 0.0, 0.0)

    def step(self, state: ScalarState, thrust: float, torque, dt: float, force=None, torque_ext=None) -> ScalarState:
        """Advance `state` in place by dt [s] with thrust [N] (along -b3) and body torque (3,)
        [N m], both saturated to the limits (`last_thrust`, `last_torque` hold what was
        applied); force (3,) world [N] and torque_ext (3,) body [N m] are optional external
        terms, not saturated. Returns `state`. Raises InputError on NaN/inf input or dt <= 0
        (as `Quadrotor.step`)."""
        if not (dt > 0 and math.isfinite(dt)):
            raise InputError(f"dt must be a positive finite number of seconds, got {dt!r}")
        f = float(thrust)
        t0, t1, t2 = float(torque[0]), float(torque[1]), float(torque[2])
        if not math.isfinite(f + t0 + t1 + t2):
            raise InputError("thrust or torque contains NaN or inf")
        fs = min(max(f, self._thrust_min), self._thrust_max)
        m0, m1, m2 = self._tau_max
        s0, s1, s2 = min(max(t0, -m0), m0), min(max(t1, -m1), m1), min(max(t2, -m2), m2)
        self.last_saturated = fs != f or s0 != t0 or s1 != t1 or s2 != t2
        self.last_thrust, self.last_torque = fs, (s0, s1, s2)
        if torque_ext is not None:
            s0, s1, s2 = s0 + torque_ext[0], s1 + torque_ext[1], s2 + torque_ext[2]
        m = self._mass
        if force is None:
            c0, c1, c2 = 0.0, 0.0, self._weight / m
        else:
            c0, c1, c2 = force[0] / m, force[1] / m, force[2] / m + self._weight / m
            if not math.isfinite(c0 + c1 + c2):
                raise InputError("force contains NaN or inf")
        ij = self._inv_j
        tau = (float(s0 * ij[0]), float(s1 * ij[1]), float(s2 * ij[2]))
        p, v, r, w = state.position, state.velocity, state.rotation, state.body_rate
        f_ = float  # the compiled kernel is typed for floats: an int slipped into the state would recompile it
        out = self._integrate(self._rk4, (f_(p[0]), f_(p[1]), f_(p[2])), (f_(v[0]), f_(v[1]), f_(v[2])),
                              tuple(map(f_, r)), (f_(w[0]), f_(w[1]), f_(w[2])), fs / m, tau,
                              (f_(c0), f_(c1), f_(c2)), float(dt), self._gyro)
        p[:], v[:], r[:], w[:] = out[0:3], out[3:6], out[6:15], out[15:18]
        return state


# ---------------------------------------------------------------------- the integrators on floats
# Plain functions of floats and tuples (no lists, no objects): `integrate` runs as Python (the
# reference) or compiled by numba (firmware_sim.compiled) from this same source.
def _alpha(w0, w1, w2, tau, g):
    return tau[0] - g[0] * w1 * w2, tau[1] - g[1] * w2 * w0, tau[2] - g[2] * w0 * w1


def _rot_exp(r, x, y, z):
    """R exp(hat((x, y, z))) for R a row-major 9-tuple; returns a 9-tuple."""
    t2 = x * x + y * y + z * z
    a, b = _coeffs(t2)
    d = 1.0 - b * t2
    bx, by, bz = b * x, b * y, b * z
    ax, ay, az = a * x, a * y, a * z
    e00, e01, e02 = bx * x + d, bx * y - az, bx * z + ay
    e10, e11, e12 = by * x + az, by * y + d, by * z - ax
    e20, e21, e22 = bz * x - ay, bz * y + ax, bz * z + d
    return (r[0] * e00 + r[1] * e10 + r[2] * e20, r[0] * e01 + r[1] * e11 + r[2] * e21,
            r[0] * e02 + r[1] * e12 + r[2] * e22,
            r[3] * e00 + r[4] * e10 + r[5] * e20, r[3] * e01 + r[4] * e11 + r[5] * e21,
            r[3] * e02 + r[4] * e12 + r[5] * e22,
            r[6] * e00 + r[7] * e10 + r[8] * e20, r[6] * e01 + r[7] * e11 + r[8] * e21,
            r[6] * e02 + r[7] * e12 + r[8] * e22)


def _b3(r, x, y, z):
    """R exp(hat((x, y, z))) e3 (3-tuple)."""
    t2 = x * x + y * y + z * z
    a, b = _coeffs(t2)
    bz = b * z
    e0, e1, e2 = bz * x + a * y, bz * y - a * x, bz * z + (1.0 - b * t2)
    return (r[0] * e0 + r[1] * e1 + r[2] * e2, r[3] * e0 + r[4] * e1 + r[5] * e2,
            r[6] * e0 + r[7] * e1 + r[8] * e2)


def _dexpinv(x, y, z, u0, u1, u2):
    """dexp^{-1}_{-th}(u) = u + th x u / 2 + th x (th x u) / 12 for th = (x, y, z)."""
    c0, c1, c2 = y * u2 - z * u1, z * u0 - x * u2, x * u1 - y * u0
    d0, d1, d2 = y * c2 - z * c1, z * c0 - x * c2, x * c1 - y * c0
    return ((d0 * (1.0 / 12.0) + c0 * 0.5) + u0, (d1 * (1.0 / 12.0) + c1 * 0.5) + u1,
            (d2 * (1.0 / 12.0) + c2 * 0.5) + u2)


def _lie_euler(p, v, r, w, fm, tau, c, h, g):
    w0, w1, w2 = w
    a0, a1, a2 = _alpha(w0, w1, w2, tau, g)
    v0, v1, v2 = v
    rn = _rot_exp(r, h * w0, h * w1, h * w2)
    return ((p[0] + h * v0, p[1] + h * v1, p[2] + h * v2),
            (v0 + h * (c[0] - fm * r[2]), v1 + h * (c[1] - fm * r[5]), v2 + h * (c[2] - fm * r[8])),
            rn, (w0 + h * a0, w1 + h * a1, w2 + h * a2))


def _rkmk4(p, v, r, w, fm, tau, c, h, g):
    # The RK4 stages of uav.dynamics._step_rkmk4 on (theta, Omega), then the closed
    # form of the translational stages (v' = c - (f/m) b3(t), c constant over the step).
    hh = 0.5 * h
    w0, w1, w2 = w
    a1 = _alpha(w0, w1, w2, tau, g)
    # stage 2: theta = hh k1 (k1 = w0)
    x1, y1, z1 = hh * w0, hh * w1, hh * w2
    u0, u1, u2 = w0 + hh * a1[0], w1 + hh * a1[1], w2 + hh * a1[2]
    k2 = _dexpinv(x1, y1, z1, u0, u1, u2)
    a2 = _alpha(u0, u1, u2, tau, g)
    # stage 3
    x2, y2, z2 = hh * k2[0], hh * k2[1], hh * k2[2]
    u0, u1, u2 = w0 + hh * a2[0], w1 + hh * a2[1], w2 + hh * a2[2]
    k3 = _dexpinv(x2, y2, z2, u0, u1, u2)
    a3 = _alpha(u0, u1, u2, tau, g)
    # stage 4
    x3, y3, z3 = h * k3[0], h * k3[1], h * k3[2]
    u0, u1, u2 = w0 + h * a3[0], w1 + h * a3[1], w2 + h * a3[2]
    k4 = _dexpinv(x3, y3, z3, u0, u1, u2)
    a4 = _alpha(u0, u1, u2, tau, g)
    b31 = _b3(r, x1, y1, z1)
    b32 = _b3(r, x2, y2, z2)
    b33 = _b3(r, x3, y3, z3)
    h6 = h / 6.0
    hh6 = h * h6
    fh6 = h6 * fm
    s0 = r[2] + b31[0] + b32[0]
    s1 = r[5] + b31[1] + b32[1]
    s2 = r[8] + b31[2] + b32[2]
    pn = ((p[0] + h * v[0]) + (3.0 * c[0] - fm * s0) * hh6, (p[1] + h * v[1]) + (3.0 * c[1] - fm * s1) * hh6,
          (p[2] + h * v[2]) + (3.0 * c[2] - fm * s2) * hh6)
    vn = ((v[0] + h * c[0]) - (((s0 + b32[0]) + b31[0]) + b33[0]) * fh6,
          (v[1] + h * c[1]) - (((s1 + b32[1]) + b31[1]) + b33[1]) * fh6,
          (v[2] + h * c[2]) - (((s2 + b32[2]) + b31[2]) + b33[2]) * fh6)
    th0 = ((2.0 * (k2[0] + k3[0]) + w0) + k4[0]) * h6
    th1 = ((2.0 * (k2[1] + k3[1]) + w1) + k4[1]) * h6
    th2 = ((2.0 * (k2[2] + k3[2]) + w2) + k4[2]) * h6
    wn = (((2.0 * (a2[0] + a3[0]) + a1[0]) + a4[0]) * h6 + w0, ((2.0 * (a2[1] + a3[1]) + a1[1]) + a4[1]) * h6 + w1,
          ((2.0 * (a2[2] + a3[2]) + a1[2]) + a4[2]) * h6 + w2)
    return pn, vn, _rot_exp(r, th0, th1, th2), wn


def integrate(rk4, p, v, r, w, fm, tau, c, h, g):
    """One step of one vehicle: position, velocity (3-tuples), rotation (row-major 9-tuple),
    body rate (3-tuple); fm = saturated thrust / mass, tau = J^-1 (torque + external), c = the
    world acceleration besides thrust (force / m + g e3), h = dt, g = the gyroscopic
    coefficients. rk4: "rkmk4" (True) or "lie_euler". Returns the new state as 18 floats
    [p, v, R, Omega]."""
    if rk4:
        pn, vn, rn, wn = _rkmk4(p, v, r, w, fm, tau, c, h, g)
    else:
        pn, vn, rn, wn = _lie_euler(p, v, r, w, fm, tau, c, h, g)
    return (pn[0], pn[1], pn[2], vn[0], vn[1], vn[2], rn[0], rn[1], rn[2], rn[3], rn[4], rn[5], rn[6], rn[7], rn[8],
            wn[0], wn[1], wn[2])



INTEGRATE_HELPERS = (_coeffs, _alpha, _rot_exp, _b3, _dexpinv, _lie_euler, _rkmk4)
"""The functions `integrate` calls (what a compiler of `integrate` must compile with it)."""
