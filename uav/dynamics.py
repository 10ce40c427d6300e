"""Batched quadrotor rigid-body dynamics on SE(3) (§3.3.1, §4.2.1, eq. 3.5).

Owns the vehicle parameters (`QuadrotorParams`), the batched state (`QuadState`) and the
integrators that step B vehicles at once (`Quadrotor.step`). World frame is z **down**,
gravity acts along +e3, the thrust f pushes along -b3 (the body third axis points down,
so positive thrust lifts the vehicle):

    p'     = v
    m v'   = m g e3 - f R e3 + F_ext
    R'     = R hat(Omega)                      (R: body -> world)
    J Om'  = tau - Omega x (J Omega) + tau_ext

Inputs (f, tau) are held constant over a step (zero-order hold) and are saturated to the
parameter limits before use. External force F_ext (world frame, N) and torque tau_ext
(body frame, N m) are optional; wind acts through F_ext (see `uav.disturbances`).

Integrators (both keep R on SO(3) by construction: R is only ever multiplied by exact
Rodrigues exponentials, never added to):
- ``"rkmk4"`` (default): Runge-Kutta-Munthe-Kaas of order 4. The attitude is written as
  R(t) = R0 exp(hat(theta(t))) and theta' = dexp^{-1}_{-theta}(Omega) (truncated after the
  double bracket, which is what order 4 needs) is integrated with classical RK4 together
  with p, v, Omega. Global error O(dt^4).
- ``"lie_euler"``: first-order Lie-Euler, R_{k+1} = R_k exp(dt hat(Omega_k)), explicit
  Euler for p, v, Omega. Global error O(dt); 2-3x cheaper; meant for bulk training with
  a controller in the loop. Explicit Euler on Euler's equations slowly pumps energy into
  uncontrolled tumbling (growth ~ sqrt(1 + (dt w)^2) per step, w the precession rate), so
  do not use it for long open-loop runs at large dt * |Omega|.

Drift off SO(3): each step multiplies by a matrix that is orthonormal to a few ulp, so the
orthonormality error ||R^T R - I||_F grows at most linearly, <= n * 1e-15 after n steps
(in practice like a random walk, ~1e-13 after 1e5 steps); `tests/uav/test_dynamics.py`
checks 1e5 steps stay below 1e-10.

Input checks (shapes, NaN/inf, out-of-range parameters) raise `uav.errors.InputError`.
This module must not import torch or any package outside numpy; it does no I/O and holds
no controller logic.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from uav.constants import GRAVITY
from uav.errors import InputError

__all__ = ["QuadrotorParams", "QuadState", "Quadrotor", "INTEGRATORS", "STATE_VECTOR_SIZE"]

INTEGRATORS = ("rkmk4", "lie_euler")
STATE_VECTOR_SIZE = 18  # [p(3), v(3), R row-major(9), Omega(3)]

_HOVER_MASS = 4.34  # kg
_HOVER_WEIGHT = _HOVER_MASS * GRAVITY  # N, 42.58


@dataclass(frozen=True)
class QuadrotorParams:
    """Physical parameters of the quadrotor (defaults: Lee, Leok & McClamroch 2010).

    The inertia is diagonal (body axes are principal axes). Note: the dissertation prints
    J_xx = 0.820 kg m^2; that is a typo for 0.0820 (the value in Lee et al. 2010, and the
    only one consistent with J_yy = 0.0845 for a symmetric X/+ frame).
    """

    mass: float = _HOVER_MASS
    """Vehicle mass [kg]."""
    inertia: tuple[float, float, float] = (0.0820, 0.0845, 0.1377)
    """Principal moments of inertia (J_xx, J_yy, J_zz) [kg m^2]."""
    thrust_min: float = 0.0
    """Lowest total thrust [N]; rotors cannot push downwards, so >= 0."""
    thrust_max: float = 85.0
    """Highest total thrust [N]: about 2x hover (2 * 42.58 N), a common thrust-to-weight
    ratio for multirotors that must reject gusts; 21.25 N per rotor."""
    torque_max: tuple[float, float, float] = (6.7, 6.7, 0.034)
    """Per-axis body torque limits |tau_i| <= torque_max[i] [N m]. Derived from the rotor
    geometry at hover: roll/pitch = arm_length * (thrust_max / 4) = 0.315 * 21.25 = 6.69;
    yaw = drag_torque_ratio * thrust_max / 2 = 8.004e-4 * 42.5 = 0.034 (rotor drag torque
    is small, so yaw authority is weak). A box approximation of the true mixer polytope."""
    arm_length: float = 0.315
    """Distance from the centre of mass to each rotor axis, d [m] (Lee et al. 2010)."""
    drag_torque_ratio: float = 8.004e-4
    """Rotor reaction (drag) torque per unit rotor thrust, c_tau_f = k_m / k_f [m]
    (Lee et al. 2010). Yaw torque = c_tau_f * (-f1 + f2 - f3 + f4)."""
    rotor_thrust_coeff: float = 2.95e-5
    """Rotor thrust coefficient k_f in f_i = k_f w_i^2 [N s^2 / rad^2]. Not given by Lee et
    al.; assumed so that hover (10.6 N per rotor) is at w ~ 600 rad/s (~5700 rpm), typical
    of 15-inch propellers on a 4 kg vehicle. For a later rotor power model."""
    rotor_radius: float = 0.19
    """Propeller radius [m] (15-inch propeller, assumed), for momentum-theory power
    P_i = f_i^1.5 / sqrt(2 rho pi r^2) in a later rotor power model."""

    def __post_init__(self):
        j = np.asarray(self.inertia, dtype=float)
        t = np.asarray(self.torque_max, dtype=float)
        if not (np.isfinite(self.mass) and self.mass > 0):
            raise InputError(f"mass must be a positive finite number, got {self.mass}")
        if j.shape != (3,) or not np.all(np.isfinite(j)) or np.any(j <= 0):
            raise InputError(f"inertia must be three positive finite moments, got {self.inertia}")
        if not (0.0 <= self.thrust_min < self.thrust_max < np.inf):
            raise InputError(
                f"need 0 <= thrust_min < thrust_max < inf, got {self.thrust_min}, {self.thrust_max}"
            )
        if t.shape != (3,) or not np.all(np.isfinite(t)) or np.any(t <= 0):
            raise InputError(f"torque_max must be three positive finite limits, got {self.torque_max}")
        for name in ("arm_length", "drag_torque_ratio", "rotor_thrust_coeff", "rotor_radius"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise InputError(f"{name} must be a positive finite number, got {value}")

    @property
    def hover_thrust(self) -> float:
        """Thrust that balances gravity, m g [N]."""
        return self.mass * GRAVITY

    @property
    def inertia_matrix(self) -> np.ndarray:
        """J as a (3, 3) diagonal matrix [kg m^2]."""
        return np.diag(np.asarray(self.inertia, dtype=float))

    @property
    def mixer(self) -> np.ndarray:
        """(4, 4) matrix A with [f, tau_x, tau_y, tau_z] = A @ [f1, f2, f3, f4] [N, N m].

        Lee et al. 2010 layout: rotors 1 and 3 on the body x axis (front, back), 2 and 4
        on the y axis, rotors 1/3 spinning so that their drag torque is -c f_i about b3.
        """
        d, c = self.arm_length, self.drag_torque_ratio
        return np.array(
            [[1.0, 1.0, 1.0, 1.0], [0.0, -d, 0.0, d], [d, 0.0, -d, 0.0], [-c, c, -c, c]]
        )

    def rotor_thrusts(self, thrust: np.ndarray, torque: np.ndarray) -> np.ndarray:
        """Per-rotor thrusts (B, 4) [N] that produce total thrust (B,) [N] and torque (B, 3) [N m].

        Not clipped: entries outside [0, thrust_max / 4] mean the command is not realisable
        by the rotors even if it is inside the per-axis box limits.
        """
        wrench = np.concatenate(
            [np.asarray(thrust, dtype=float)[..., None], np.asarray(torque, dtype=float)], axis=-1
        )
        return wrench @ np.linalg.inv(self.mixer).T


@dataclass
class QuadState:
    """Batched vehicle state; every array has the leading batch axis B.

    position (B, 3) [m] and velocity (B, 3) [m/s] in the world frame (z down), rotation
    (B, 3, 3) body -> world (columns are the body axes in world coordinates), body_rate
    (B, 3) [rad/s] in the body frame. The flat layout of `to_vector` is (B, 18):
    [p_x, p_y, p_z, v_x, v_y, v_z, R_00, R_01, R_02, R_10, ..., R_22, Om_x, Om_y, Om_z]
    (R row-major).
    """

    position: np.ndarray
    velocity: np.ndarray
    rotation: np.ndarray
    body_rate: np.ndarray

    def __post_init__(self):
        b = np.shape(self.position)[0] if np.ndim(self.position) >= 1 else -1
        expected = {
            "position": (b, 3),
            "velocity": (b, 3),
            "rotation": (b, 3, 3),
            "body_rate": (b, 3),
        }
        for name, shape in expected.items():
            arr = getattr(self, name)
            if not isinstance(arr, np.ndarray) or arr.dtype != np.float64:
                arr = np.asarray(arr, dtype=np.float64)
                setattr(self, name, arr)
            if arr.shape != shape:
                raise InputError(f"QuadState.{name} must have shape {shape} (B, ...), got {arr.shape}")

    @property
    def batch_size(self) -> int:
        """Number of vehicles B."""
        return self.position.shape[0]

    @classmethod
    def hover(cls, batch: int, position=None) -> QuadState:
        """B vehicles at rest, level (R = I), at `position` (3,) or (B, 3) [m] (default origin)."""
        if int(batch) != batch or batch < 1:
            raise InputError(f"batch must be a positive integer, got {batch}")
        batch = int(batch)
        pos = np.zeros((batch, 3))
        if position is not None:
            p = np.asarray(position, dtype=float)
            if p.shape not in ((3,), (batch, 3)):
                raise InputError(f"position must have shape (3,) or ({batch}, 3), got {p.shape}")
            if not np.all(np.isfinite(p)):
                raise InputError("position contains NaN or inf")
            pos[:] = p
        rot = np.zeros((batch, 3, 3))
        rot[:, 0, 0] = rot[:, 1, 1] = rot[:, 2, 2] = 1.0
        return cls(pos, np.zeros((batch, 3)), rot, np.zeros((batch, 3)))

    def copy(self) -> QuadState:
        """Deep copy (new arrays)."""
        return QuadState(
            self.position.copy(), self.velocity.copy(), self.rotation.copy(), self.body_rate.copy()
        )

    def to_vector(self) -> np.ndarray:
        """Flat (B, 18) array [p, v, R row-major, Omega] (see the class docstring)."""
        b = self.batch_size
        return np.concatenate(
            [self.position, self.velocity, self.rotation.reshape(b, 9), self.body_rate], axis=1
        )

    @classmethod
    def from_vector(cls, vector: np.ndarray) -> QuadState:
        """Inverse of `to_vector`: (B, 18) -> QuadState (arrays are copies). Checks finiteness."""
        x = np.asarray(vector, dtype=float)
        if x.ndim != 2 or x.shape[1] != STATE_VECTOR_SIZE:
            raise InputError(f"state vector must have shape (B, {STATE_VECTOR_SIZE}), got {x.shape}")
        if not np.all(np.isfinite(x)):
            raise InputError("state vector contains NaN or inf")
        b = x.shape[0]
        return cls(
            x[:, 0:3].copy(), x[:, 3:6].copy(), x[:, 6:15].reshape(b, 3, 3).copy(), x[:, 15:18].copy()
        )

    def is_finite(self) -> np.ndarray:
        """(B,) bool: True where every entry of that vehicle's state is finite."""
        return (
            np.isfinite(self.position).all(axis=1)
            & np.isfinite(self.velocity).all(axis=1)
            & np.isfinite(self.rotation).all(axis=(1, 2))
            & np.isfinite(self.body_rate).all(axis=1)
        )


# Taylor coefficients (highest power first) of sin(t)/t and (1 - cos t)/t^2 in t^2.
_SINC_TAYLOR = np.array(
    [
        [-1.0 / 39916800.0, -1.0 / 479001600.0],
        [1.0 / 362880.0, 1.0 / 3628800.0],
        [-1.0 / 5040.0, -1.0 / 40320.0],
        [1.0 / 120.0, 1.0 / 720.0],
        [-1.0 / 6.0, -1.0 / 24.0],
        [1.0, 0.5],
    ]
)[:, :, None]


def _rodrigues_coeffs(t2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """a = sin(t)/t and b = (1 - cos t)/t^2 for t^2 = |theta|^2 (B,) -> two (B,) arrays.

    Each element's formula depends on its own t only (never on the rest of the batch), so a
    vehicle's step is bit for bit the same in any batch (sharded evaluation relies on it)."""
    # |theta| < 0.1 (dt * rate small, the common case): Taylor series through t^10, whose
    # remainder (< t^12 / 6e9 < 2e-22) is far below double precision; no trig needed.
    ab = _SINC_TAYLOR[0] * t2
    for coeff in _SINC_TAYLOR[1:-1]:
        ab += coeff
        ab *= t2
    ab += _SINC_TAYLOR[-1]
    a, b = ab[0], ab[1]
    big = t2 >= 1e-2
    if big.any():
        t = np.sqrt(t2[big])
        a[big] = np.sin(t) / t
        b[big] = (1.0 - np.cos(t)) / (t * t)
    return a, b


def _cyc(x: np.ndarray) -> np.ndarray:
    """(3, B) -> (5, B) [x0, x1, x2, x0, x1], so rows 1:4 and 2:5 are the cyclic shifts."""
    return np.concatenate((x, x[:2]))


def _cross_cyc(ac: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b for component-major b (3, B), with a given as _cyc(a) (5, B) -> (3, B)."""
    bc = _cyc(b)
    out = ac[1:4] * bc[2:5]
    out -= ac[2:5] * bc[1:4]
    return out


def _expm_t(th: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """exp(hat(th)) for component-major th (3, B), as (3, 3, B) (Rodrigues), into `out`."""
    t2 = np.einsum("ib,ib->b", th, th)
    a, b = _rodrigues_coeffs(t2)
    e = np.multiply((b * th)[:, None, :], th[None, :, :], out=out)  # b th th^T
    d = 1.0 - b * t2
    for i in range(3):
        e[i, i] += d
    ath = a * th
    e[0, 1] -= ath[2]
    e[0, 2] += ath[1]
    e[1, 0] += ath[2]
    e[1, 2] -= ath[0]
    e[2, 0] -= ath[1]
    e[2, 1] += ath[0]
    return e


def _expm_e3_t(th: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """exp(hat(th)) e3 for component-major th (3, N), as (3, N), into `out`."""
    t2 = np.einsum("ib,ib->b", th, th)
    a, b = _rodrigues_coeffs(t2)
    # exp(K) e3 = e3 + a th x e3 + b th x (th x e3);  th x e3 = (y, -x, 0),
    # th x (th x e3) = z th - t2 e3.
    c = np.multiply(b * th[2], th, out=out)
    c[0] += a * th[1]
    c[1] -= a * th[0]
    c[2] += 1.0 - b * t2
    return c


@dataclass(eq=False)
class Quadrotor:
    """Batched quadrotor model: `step` advances B vehicles by one time step.

    `integrator` is "rkmk4" (order 4, default) or "lie_euler" (order 1, cheaper); see the
    module docstring. After each step `last_saturated` (B,) is True for vehicles whose
    thrust or torque command was clipped to the limits.
    """

    params: QuadrotorParams = field(default_factory=QuadrotorParams)
    integrator: str = "rkmk4"
    last_saturated: np.ndarray | None = field(default=None, init=False, repr=False)
    _work: dict | None = field(default=None, init=False, repr=False)

    def __post_init__(self):
        if self.integrator not in INTEGRATORS:
            raise InputError(f"unknown integrator {self.integrator!r}; choose one of {INTEGRATORS}")
        p = self.params
        jx, jy, jz = (float(v) for v in p.inertia)
        self._inv_j = np.array([1.0 / jx, 1.0 / jy, 1.0 / jz])
        # (Omega x J Omega)_i / J_i = gyro_i * Omega_{i+1} * Omega_{i+2}
        self._gyro = np.array([(jz - jy) / jx, (jx - jz) / jy, (jy - jx) / jz])
        self._tau_max_col = np.asarray(p.torque_max, dtype=float)[:, None]  # (3, 1) N m
        self._weight = p.mass * GRAVITY  # N, identical float to p.hover_thrust

    # ------------------------------------------------------------------ inputs
    def saturate(self, thrust, torque) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Clip thrust (B,) to [thrust_min, thrust_max] N and torque (B, 3) to +-torque_max N m.

        Returns (thrust (B,), torque (B, 3), saturated (B,) bool). No validation.
        """
        thrust = np.atleast_1d(np.asarray(thrust, dtype=float))
        torque = np.asarray(torque, dtype=float)
        b = max(thrust.shape[0], torque.shape[0] if torque.ndim == 2 else 1)
        f, tau_t, saturated = self._saturate_t(
            np.broadcast_to(thrust, (b,)), self._component_major(torque, b)
        )
        return f, tau_t.T.copy(), saturated

    def _saturate_t(self, thrust, torque_t):
        """Saturate thrust (B,) and component-major torque (3, B); torque_t is clipped in place."""
        p = self.params
        f = np.clip(thrust, p.thrust_min, p.thrust_max)
        saturated = f != thrust
        raw = torque_t.copy()
        np.clip(torque_t, -self._tau_max_col, self._tau_max_col, out=torque_t)
        changed = raw != torque_t
        saturated |= changed[0]
        saturated |= changed[1]
        saturated |= changed[2]
        return f, torque_t, saturated

    @staticmethod
    def _component_major(vec: np.ndarray, b: int) -> np.ndarray:
        """(B, 3) or (3,) -> new contiguous (3, B) array."""
        out = np.empty((3, b))
        out[...] = vec.T if vec.ndim == 2 else vec[:, None]
        return out

    @staticmethod
    def _check(name: str, value, shape_ok: tuple, b: int) -> np.ndarray:
        arr = np.asarray(value, dtype=float)
        if arr.shape not in shape_ok:
            want = " or ".join(str(s) for s in shape_ok)
            raise InputError(f"{name} must have shape {want} for batch {b}, got {arr.shape}")
        if not np.isfinite(arr).all():
            raise InputError(f"{name} contains NaN or inf")
        return arr

    # ------------------------------------------------------------------ step
    def step(
        self,
        state: QuadState,
        thrust,
        torque,
        dt: float,
        force=None,
        torque_ext=None,
        out: QuadState | None = None,
    ) -> QuadState:
        """Advance every vehicle by `dt` seconds and return the new state.

        state: QuadState with batch B. thrust: (B,) or scalar [N], along -b3 (lifts).
        torque: (B, 3) or (3,) body torque [N m]. force: optional (B, 3) or (3,) external
        force in the world frame [N] (e.g. gust, drag). torque_ext: optional (B, 3) or (3,)
        external body torque [N m]. Thrust and torque are saturated (see `saturate`;
        `last_saturated` (B,) tells which vehicles were clipped); external terms are not.
        out: optional QuadState of batch B to write into (may be `state` itself for an
        in-place step); it is returned. The state itself is not checked for finiteness
        (see `QuadState.is_finite`).
        Raises InputError on wrong shapes, non-finite inputs or dt <= 0.
        """
        if not isinstance(state, QuadState):
            raise ValueError(f"state must be a QuadState, got {type(state).__name__}")
        b = state.batch_size
        if not (isinstance(dt, (int, float, np.floating, np.integer)) and np.isfinite(dt) and dt > 0):
            raise InputError(f"dt must be a positive finite number of seconds, got {dt!r}")
        dt = float(dt)
        vec_shapes = ((b, 3), (3,))
        thrust = np.broadcast_to(self._check("thrust", thrust, ((b,), ()), b), (b,))
        torque_t = self._component_major(self._check("torque", torque, vec_shapes, b), b)
        f, torque_t, self.last_saturated = self._saturate_t(thrust, torque_t)
        if torque_ext is not None:
            torque_t += self._component_major(self._check("torque_ext", torque_ext, vec_shapes, b), b)
        force_t = None
        if force is not None:
            force_t = self._component_major(self._check("force", force, vec_shapes, b), b)
        if out is None:
            out = QuadState(np.empty((b, 3)), np.empty((b, 3)), np.empty((b, 3, 3)), np.empty((b, 3)))
        elif not isinstance(out, QuadState) or out.batch_size != b:
            raise ValueError(f"out must be a QuadState with batch {b}")
        if self.integrator == "rkmk4":
            self._step_rkmk4(state, f, torque_t, force_t, dt, out)
        else:
            self._step_lie_euler(state, f, torque_t, force_t, dt, out)
        return out

    # ------------------------------------------------------------------ internals
    # Internally vectors are component-major (3, B) and R is (3, 3, B): one numpy call
    # then works on all three components, and einsum does the small matrix products.
    def _alpha(self, w: np.ndarray, tau_j: np.ndarray) -> np.ndarray:
        """Omega' = J^-1 tau - J^-1 (Omega x J Omega) for diagonal J; tau_j = J^-1 tau (3, B)."""
        wc = _cyc(w)
        out = self._gyro[:, None] * wc[1:4]
        out *= wc[2:5]
        np.subtract(tau_j, out, out=out)
        return out

    def _accel_const(self, force_t) -> np.ndarray:
        """Constant part of v' over a step, g e3 + F_ext / m, as (3, B) or (3, 1)."""
        m = self.params.mass
        if force_t is None:
            return np.array([[0.0], [0.0], [self._weight / m]])
        c = force_t / m
        c[2] += self._weight / m
        return c

    def _workspace(self, b: int) -> dict[str, np.ndarray]:
        """Reusable (3, 3, B) buffers. Arrays this large (>128 KiB at B = 4096) would
        otherwise be fresh mmaps every step, and their page faults cost more than the maths.
        (So one Quadrotor must not step from two threads at once.)"""
        if self._work is None or self._work["rt"].shape[2] != b:
            self._work = {k: np.empty((3, 3, b)) for k in ("rt", "e", "r", "th", "c", "b3")}
        return self._work

    def _rotation_t(self, state) -> np.ndarray:
        """R0 as a contiguous (3, 3, B) copy in the workspace."""
        rt = self._workspace(state.batch_size)["rt"]
        rt[...] = state.rotation.transpose(1, 2, 0)
        return rt

    def _finish(self, state, out, rt, th, new_pos, new_vel, new_rate):
        """Write p, v, Omega (component-major) and R0 exp(hat(th)) into `out`."""
        work = self._workspace(state.batch_size)
        new_rt = np.einsum("ikb,kjb->ijb", rt, _expm_t(th, out=work["e"]), out=work["r"])
        out.rotation.transpose(1, 2, 0)[...] = new_rt
        out.position.T[...] = new_pos
        out.velocity.T[...] = new_vel
        out.body_rate.T[...] = new_rate

    def _step_lie_euler(self, state, f, tau_t, force_t, h, out):
        rt = self._rotation_t(state)
        w0 = np.ascontiguousarray(state.body_rate.T)
        v0 = state.velocity.T
        acc = self._accel_const(force_t) - (f / self.params.mass) * rt[:, 2]
        tau_t *= self._inv_j[:, None]
        alpha = self._alpha(w0, tau_t)
        new_pos = state.position.T + h * v0
        new_vel = v0 + h * acc
        new_rate = w0 + h * alpha
        self._finish(state, out, rt, h * w0, new_pos, new_vel, new_rate)

    def _step_rkmk4(self, state, f, tau_t, force_t, h, out):
        # R(t) = R0 exp(hat(theta(t))), theta' = dexp^{-1}_{-theta}(Omega), theta(0) = 0;
        # classical RK4 on (p, v, theta, Omega). (theta, Omega) do not depend on p, v, so
        # their four stages run first; only b3 = R e3 enters v', so the translational
        # stages need R0 exp(hat(theta_k)) e3 only, computed for stages 2-4 in one batch.
        work = self._workspace(state.batch_size)
        rt = self._rotation_t(state)
        w0 = np.ascontiguousarray(state.body_rate.T)
        tau_t *= self._inv_j[:, None]  # now J^-1 tau
        hh = 0.5 * h
        th_stages = work["th"]  # (3 components, stages 2..4, B)

        def dexpinv(th, w):
            """theta' for R' = R hat(w): dexp^{-1}_{-th}(w) = w + th x w / 2 + th x (th x w) / 12
            + O(th^3 w) (the truncation order 4 needs; mind the sign for body-frame rates)."""
            thc = _cyc(th)
            c1 = _cross_cyc(thc, w)
            out = _cross_cyc(thc, c1)
            out *= 1.0 / 12.0
            c1 *= 0.5
            out += c1
            out += w
            return out

        k1 = w0  # theta = 0: dexp^{-1} is the identity
        a1 = self._alpha(w0, tau_t)
        th = np.multiply(hh, k1, out=th_stages[:, 0])
        w = w0 + hh * a1
        k2 = dexpinv(th, w)
        a2 = self._alpha(w, tau_t)
        th = np.multiply(hh, k2, out=th_stages[:, 1])
        w = w0 + hh * a2
        k3 = dexpinv(th, w)
        a3 = self._alpha(w, tau_t)
        th = np.multiply(h, k3, out=th_stages[:, 2])
        w = w0 + h * a3
        k4 = dexpinv(th, w)
        a4 = self._alpha(w, tau_t)
        b = state.batch_size
        c_stages = _expm_e3_t(th_stages.reshape(3, 3 * b), out=work["c"].reshape(3, 3 * b))
        b3 = np.einsum("ikb,ksb->isb", rt, c_stages.reshape(3, 3, b), out=work["b3"])

        # v' = c - (f/m) b3(t) with c constant over the step. RK4 stage velocities are
        # v1 = v0, v2 = v0 + h/2 acc1, v3 = v0 + h/2 acc2, v4 = v0 + h acc3, hence
        # p1 = p0 + h v0 + h^2/6 (acc1 + acc2 + acc3).
        h6 = h / 6.0
        fm = f / self.params.mass
        c = self._accel_const(force_t)
        v0 = state.velocity.T
        s123 = rt[:, 2] + b3[:, 0]  # b3 at stage 1 is R0 e3
        s123 += b3[:, 1]
        new_pos = state.position.T + h * v0
        s = 3.0 * c - fm * s123
        s *= h * h6
        new_pos += s
        s = s123 + b3[:, 1]
        s += b3[:, 0]
        s += b3[:, 2]
        s *= h6 * fm
        new_vel = v0 + h * c
        new_vel -= s
        th = k2 + k3
        th *= 2.0
        th += k1
        th += k4
        th *= h6
        rate = a2 + a3
        rate *= 2.0
        rate += a1
        rate += a4
        rate *= h6
        rate += w0
        self._finish(state, out, rt, th, new_pos, new_vel, rate)
