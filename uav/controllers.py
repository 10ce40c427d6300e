"""Trajectory-tracking controllers behind one interface (RotorPy style), numpy only.

Owns:
- `ReferenceSample`: the desired state of B vehicles at one instant (a time slice of
  `uav.references.References`), what every controller receives.
- `Controller`: the shared interface. ``reset(batch)`` clears internal memory,
  ``update(t, state, ref) -> (thrust (B,) [N], torque (B, 3) [N m])`` returns the command
  for the next control period, already saturated to the vehicle's limits (thrust in
  [thrust_min, thrust_max], |tau_i| <= torque_max[i]); thrust acts along -b3 (lifts),
  torque is in the body frame. Every controller is batched over B vehicles.
- `GeometricController`: the SE(3) controller of Lee, Leok & McClamroch (CDC 2010).
- `CascadedPID` (+ `PIDGains`): position -> velocity -> attitude -> rate PID cascade.
- `TrackerObservation` and `PolicyController`: the neural tracker's input vector (36-dim
  state of §4.2.1 or the extended 42-dim one with body rates) and output scaling, so that
  any policy function (the torch actor in train/, the int16 golden model of export/, the
  RTL) flies as a controller without this module knowing about it.
Input checks (shapes, NaN, out-of-range gains and periods) raise `uav.errors.InputError`.
Must not: import torch or any stage package (train, export, hdl, firmware_sim); step the
dynamics (the caller does: command -> `Quadrotor.step`, or `uav.rollout`).

Frames and units: world z down (gravity +g e3), R body -> world, SI units throughout
(m, m/s, m/s^2, rad, rad/s, N, N m). A controller runs once per control period `dt` [s]
(default 0.01 s, the reference sampling) with a zero-order hold on its command.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, fields

import numpy as np

from uav.constants import E3, GRAVITY
from uav.dynamics import QuadrotorParams, QuadState
from uav.errors import InputError
from uav.rate_control import RATE_DEFAULTS, BatchRateController, rates_from_output
from uav.references import References, differential_flatness
from uav.so3 import vee

__all__ = [
    "ReferenceSample",
    "Controller",
    "GeometricController",
    "PIDGains",
    "CascadedPID",
    "TrackerObservation",
    "PolicyController",
    "OBSERVATION_LAYOUT",
    "OUTPUT_NEGATIVE_SLOPE",
    "output_scaling",
    "command_from_output",
    "output_from_command",
    "ACTIONS",
    "CONTROLLERS",
]

DEFAULT_DT = 0.01  # s, control period (= reference sampling of uav.references)


# ====================================================================== reference sample
@dataclass
class ReferenceSample:
    """Desired state of B vehicles at one instant (the controller's flat-output input).

    pos, vel, acc, jerk, snap (B, 3) [m, m/s, m/s^2, m/s^3, m/s^4], world frame;
    yaw, yaw_rate, yaw_acc (B,) [rad, rad/s, rad/s^2]; rotation (B, 3, 3) desired attitude
    R_d; body_rate (B, 3) [rad/s] and body_acc (B, 3) [rad/s^2] of R_d (body frame);
    thrust (B,) [N] the flat feed-forward thrust.
    """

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

    @property
    def batch_size(self) -> int:
        return self.pos.shape[0]

    @classmethod
    def at(cls, refs: References, step, rows=None) -> ReferenceSample:
        """Sample `refs` at time index `step` (int or (B,) ints) for trajectories `rows`
        ((B,) ints; default all K, then B = K). Indices past the end are clamped to the last
        sample (a finished reference holds its final point)."""
        k, n = refs.pos.shape[:2]
        rows = np.arange(k) if rows is None else np.asarray(rows, dtype=int)
        step = np.minimum(np.broadcast_to(np.asarray(step, dtype=int), rows.shape), n - 1)
        if rows.ndim != 1 or np.any(step < 0):
            raise InputError("rows must be a 1-D index array and steps must be >= 0")
        take = {name: getattr(refs, name)[rows, step] for name in
                ("pos", "vel", "acc", "jerk", "snap", "yaw", "yaw_rate", "yaw_acc", "rotation",
                 "body_rate", "body_acc", "thrust")}
        return cls(**take)

    @classmethod
    def hover(cls, batch: int, position=None, yaw=0.0, mass: float = QuadrotorParams().mass) -> ReferenceSample:
        """Hold still at `position` (3,) or (B, 3) [m] with heading `yaw` [rad]."""
        pos = np.zeros((batch, 3))
        if position is not None:
            pos[:] = np.asarray(position, dtype=float)
        yaw = np.broadcast_to(np.asarray(yaw, dtype=float), (batch,)).copy()
        zero3, zero = np.zeros((batch, 3)), np.zeros(batch)
        flat = differential_flatness(zero3, zero3, zero3, yaw, mass=mass)
        return cls(pos, zero3.copy(), zero3.copy(), zero3.copy(), zero3.copy(), yaw, zero.copy(), zero.copy(),
                   flat.rotation, flat.body_rate, flat.body_acc, flat.thrust)


# ====================================================================== interface
class Controller:
    """Shared controller interface (every tracker implements `_control`).

    ``update(t, state, ref)``: t [s] time since the start of the flight, state a
    `QuadState` of batch B, ref a `ReferenceSample` of batch B. Returns (thrust (B,) [N],
    torque (B, 3) [N m]) saturated to `params` limits. Stateful controllers (integrators,
    filters, previous measurements) keep per-vehicle memory, cleared by ``reset(batch)``;
    `update` resets by itself when the batch size changes.
    """

    name = "controller"

    def __init__(self, params: QuadrotorParams | None = None, dt: float = DEFAULT_DT):
        if not (np.isfinite(dt) and dt > 0):
            raise InputError(f"dt must be a positive control period in seconds, got {dt!r}")
        self.params = params or QuadrotorParams()
        self.dt = float(dt)
        self._batch: int | None = None
        self._j = np.asarray(self.params.inertia, dtype=float)  # kg m^2 (diagonal)
        self._tau_max = np.asarray(self.params.torque_max, dtype=float)  # N m

    def reset(self, batch: int) -> None:
        """Forget all memory; the next `update` is the first of a new flight for B vehicles."""
        self._batch = int(batch)

    def update(self, t: float, state: QuadState, ref: ReferenceSample) -> tuple[np.ndarray, np.ndarray]:
        """Command (thrust (B,) N, torque (B, 3) N m) for `state` to follow `ref` at time t s."""
        if not isinstance(state, QuadState):
            raise ValueError(f"state must be a QuadState, got {type(state).__name__}")
        if not isinstance(ref, ReferenceSample):
            raise ValueError(f"ref must be a ReferenceSample, got {type(ref).__name__}")
        if ref.batch_size != state.batch_size:
            raise InputError(f"ref has batch {ref.batch_size} but state has batch {state.batch_size}")
        if self._batch != state.batch_size:
            self.reset(state.batch_size)
        thrust, torque = self._control(float(t), state, ref)
        return self.saturate(thrust, torque)

    def saturate(self, thrust: np.ndarray, torque: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Clip to the vehicle's box limits (the same clipping `Quadrotor.step` applies)."""
        p = self.params
        return np.clip(thrust, p.thrust_min, p.thrust_max), np.clip(torque, -self._tau_max, self._tau_max)

    def _control(self, t: float, state: QuadState, ref: ReferenceSample):
        raise NotImplementedError


def _attitude_error(r_des: np.ndarray, r: np.ndarray) -> np.ndarray:
    """e_R = vee(R_des^T R - R^T R_des) / 2 (B, 3), Lee et al.'s attitude error (body frame)."""
    m = np.swapaxes(r_des, -1, -2) @ r
    return vee(m - np.swapaxes(m, -1, -2))


def _mat_vec(m: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.einsum("bij,bj->bi", m, v)


def _safe_command_acc(acc_cmd: np.ndarray, min_vertical: float) -> np.ndarray:
    """Limit a commanded acceleration so the thrust direction g e3 - a keeps a vertical
    component >= min_vertical [m/s^2] (no free fall, no upside-down attitude command)."""
    out = acc_cmd.copy()
    out[:, 2] = np.minimum(out[:, 2], GRAVITY - min_vertical)
    return out


# ====================================================================== geometric
class GeometricController(Controller):
    """Geometric tracking controller on SE(3) of Lee, Leok & McClamroch (CDC 2010).

    With e_x = p - p_d, e_v = v - v_d and the commanded acceleration
    a_c = a_d - (k_x e_x + k_v e_v) / m (Lee's -A/m + g e3 = g e3 - a_c):
        f      = m (g e3 - a_c) . R e3                       thrust [N]
        R_c    = flat attitude of a_c with the desired yaw    (b3_c = (g e3 - a_c) / |.|)
        e_R    = vee(R_c^T R - R^T R_c) / 2,  e_W = W - R^T R_c W_c
        tau    = -k_R e_R - k_W e_W + W x J W - J (hat(W) R^T R_c W_c - R^T R_c dW_c)
    W_c and dW_c come from `uav.references.differential_flatness` applied to a_c and its
    derivatives: jerk_c = j_d - (k_x e_v + k_v e_a) / m, with e_a = g e3 - f R e3 / m - a_d
    the model acceleration error, and snap_c = s_d - k_x e_a / m (the k_v de_a/dt term,
    which needs df/dt, is dropped: a common approximation that only affects the
    feed-forward). The heading follows the references' convention (ZYX yaw of R_c equals
    the desired yaw) rather than Lee's projected b1_d; at zero error R_c = R_d exactly.

    Defaults are Lee et al.'s gains for this very vehicle (m = 4.34 kg):
    k_x = 16 m = 69.44 N/m, k_v = 5.6 m = 24.30 N s/m, k_R = 8.81 N m/rad,
    k_W = 2.54 N m s/rad. Safety (not in Lee et al.): the feedback acceleration is limited
    to `max_feedback_acc` [m/s^2] in norm and the thrust direction keeps a vertical
    component of at least `min_vertical_acc`, so large errors never command free fall.
    """

    name = "geometric"

    def __init__(self, params: QuadrotorParams | None = None, dt: float = DEFAULT_DT, kx: float | None = None,
                 kv: float | None = None, kr: float = 8.81, kw: float = 2.54,
                 max_feedback_acc: float = 0.8 * GRAVITY, min_vertical_acc: float = 0.2 * GRAVITY):
        super().__init__(params, dt)
        m = self.params.mass
        self.kx = 16.0 * m if kx is None else float(kx)  # N/m
        self.kv = 5.6 * m if kv is None else float(kv)  # N s/m
        self.kr = float(kr)  # N m / rad
        self.kw = float(kw)  # N m s / rad
        self.max_feedback_acc = float(max_feedback_acc)  # m/s^2
        self.min_vertical_acc = float(min_vertical_acc)  # m/s^2
        for name in ("kx", "kv", "kr", "kw", "max_feedback_acc", "min_vertical_acc"):
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise InputError(f"{name} must be a positive finite number, got {getattr(self, name)}")

    def _control(self, t, state, ref):
        thrust, er, ew, w, jw, ff, _ = self._terms(state, ref)
        torque = -self._attitude_gain(state, ref) * er - self.kw * ew + np.cross(w, jw) - self._j * ff
        return thrust, torque

    def _attitude_gain(self, state: QuadState, ref: ReferenceSample):
        """k_R of this step: the constant gain (`uav.joining` schedules it per vehicle)."""
        return self.kr

    def rates_command(self, state: QuadState, ref: ReferenceSample, attitude_gain: float | None = None):
        """The same law as collective thrust + body rates (the CTBR teacher): thrust (B,) [N]
        and rate setpoint W = R^T R_c W_c - k_att e_R (B, 3) [rad/s], with k_att the PX4
        attitude gain MC_ROLL_P (6.5 1/s) by default; a rate loop then makes the torque."""
        thrust, er, _, _, _, _, wc_body = self._terms(state, ref)
        k = 6.5 if attitude_gain is None else float(attitude_gain)
        return np.clip(thrust, self.params.thrust_min, self.params.thrust_max), wc_body - k * er

    def _position_feedback(self, ex: np.ndarray, ev: np.ndarray):
        """fb = (k_x e_x + k_v e_v) / m [m/s^2], rates(e_v, e_a) = m (d fb/dt, k_x e_a / m) for jerk_c, snap_c."""
        return (self.kx * ex + self.kv * ev) / self.params.mass, lambda v, a: (self.kx * v + self.kv * a, self.kx * a)

    def _terms(self, state, ref):
        m = self.params.mass
        r, w = state.rotation, state.body_rate
        ex = state.position - ref.pos
        ev = state.velocity - ref.vel
        fb, rates = self._position_feedback(ex, ev)  # m/s^2
        scale = np.minimum(1.0, self.max_feedback_acc / np.maximum(np.linalg.norm(fb, axis=1), 1e-12))[:, None]
        acc_c = _safe_command_acc(ref.acc - scale * fb, self.min_vertical_acc)
        b3 = r[:, :, 2]
        thrust = m * np.einsum("bi,bi->b", GRAVITY * E3 - acc_c, b3)
        thrust = np.clip(thrust, self.params.thrust_min, self.params.thrust_max)
        ea = GRAVITY * E3 - (thrust / m)[:, None] * b3 - ref.acc
        dfb, ddfb = rates(ev, ea)
        jerk_c = ref.jerk - scale * dfb / m
        snap_c = ref.snap - scale * ddfb / m
        flat = differential_flatness(acc_c, jerk_c, snap_c, ref.yaw, ref.yaw_rate, ref.yaw_acc, mass=m)
        rc = flat.rotation
        er = _attitude_error(rc, r)
        rtrc = np.swapaxes(r, -1, -2) @ rc
        wc_body = _mat_vec(rtrc, flat.body_rate)
        ew = w - wc_body
        jw = self._j * w
        ff = np.cross(w, wc_body) - _mat_vec(rtrc, flat.body_acc)  # hat(W) R^T R_c W_c - R^T R_c dW_c
        return thrust, er, ew, w, jw, ff, wc_body


# ====================================================================== cascaded PID
@dataclass(frozen=True)
class PIDGains:
    """Gains of `CascadedPID` (per-axis pairs are (horizontal or roll/pitch, vertical or yaw)).

    Defaults were tuned on training trajectories (`train.eval_tracker.tune_pid`: 350
    Nelder-Mead evaluations on the logarithms of the 12 gains in TUNED, minimising mean
    |p - p_d|_1 + 0.3 |v - v_d|_1 over 96 members of `uav.references.training_set(seed=0)`
    under the evaluation protocol; objective 0.0785 -> 0.0561 from the hand-set start
    pos_p (1.8, 2.2), vel_p (4, 5), vel_i (1, 2), att_p (8, 2), rate_p (18, 6),
    rate_i (5, 1); values rounded); see docs/tracker.md. The objective does not see yaw,
    so the yaw gains of att_p and rate_p stay at the hand-set 2.0 and 6.0 (the tuner had
    drifted them to 1.4, which leaves yaw errors of 0.2 rad after 5 s of hover); D gains
    and limits were set by hand.
    """

    pos_p: tuple[float, float] = (2.4, 2.8)
    """Position P gain [1/s]: velocity set-point correction per metre of error."""
    vel_p: tuple[float, float] = (7.3, 10.7)
    """Velocity P gain [1/s]: acceleration set-point per m/s of velocity error."""
    vel_i: tuple[float, float] = (1.0, 1.5)
    """Velocity I gain [1/s^2]."""
    vel_d: tuple[float, float] = (0.05, 0.05)
    """Velocity D gain [-] on the filtered derivative of the velocity error."""
    att_p: tuple[float, float] = (16.3, 2.0)
    """Attitude P gain [1/s]: body-rate set-point per radian of attitude error."""
    rate_p: tuple[float, float] = (28.0, 6.0)
    """Rate P gain [1/s]: angular acceleration per rad/s of rate error (torque = J * ...)."""
    rate_i: tuple[float, float] = (5.4, 1.0)
    """Rate I gain [1/s^2]."""
    rate_d: tuple[float, float] = (0.15, 0.0)
    """Rate D gain [-] on the filtered derivative of the rate error."""
    max_vel_correction: float = 3.0
    """Largest velocity correction of the position loop [m/s]."""
    max_acc_correction: float = 0.8 * GRAVITY
    """Largest feedback acceleration of the velocity loop [m/s^2] (tilt limit)."""
    max_rate: tuple[float, float] = (6.0, 1.5)
    """Largest body-rate set-point [rad/s] (roll/pitch, yaw)."""
    integral_limit: tuple[float, float] = (2.0, 1.0)
    """Anti-windup clamp of the velocity-loop integral (of I-gain * error) [m/s^2] and of
    the rate-loop integral [rad/s^2 / (1/s^2) -> rad/s^2 after the gain]."""
    derivative_cutoff: float = 20.0
    """Cut-off of the first-order low-pass on both D terms [rad/s]."""

    def as_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_vector(cls, log_gains: np.ndarray, base: PIDGains | None = None) -> PIDGains:
        """Inverse of `to_vector` (for tuning): exp of the 12 log-gains, in the order of TUNED."""
        base = base or cls()
        vals = np.exp(np.asarray(log_gains, dtype=float))
        kw = {}
        for i, name in enumerate(cls.TUNED):
            kw[name] = (float(vals[2 * i]), float(vals[2 * i + 1]))
        return cls(**{**asdict(base), **kw})

    def to_vector(self) -> np.ndarray:
        return np.log(np.array([v for name in self.TUNED for v in getattr(self, name)]))


PIDGains.TUNED = ("pos_p", "vel_p", "vel_i", "att_p", "rate_p", "rate_i")


class CascadedPID(Controller):
    """Cascaded PID: position (P) -> velocity (PID) -> attitude (P) -> body rate (PID).

    Loops (per control period dt; gains in `PIDGains`, horizontal/vertical and
    roll-pitch/yaw pairs):
        v_sp  = v_d + clip(K_pp (p_d - p))                     position P + velocity FF
        a_sp  = a_d + clip(K_vp e_v + K_vi int e_v + K_vd de_v/dt),  e_v = v_sp - v
        f     = m (g e3 - a_sp) . R e3                          thrust along the current b3
        R_sp  = attitude with b3 along g e3 - a_sp and the desired yaw
        W_sp  = clip(-K_ap e_R),  e_R = vee(R_sp^T R - R^T R_sp) / 2
        tau   = J (K_rp e_W + K_ri int e_W + K_rd de_W/dt),  e_W = W_sp - W
    This is the structure of PX4's multicopter controller (velocity and acceleration
    feed-forward from the trajectory, no body-rate feed-forward and no model-based
    gyroscopic compensation, which is what separates it from the geometric controller).
    Integrals use anti-windup clamps; D terms act on the error through a first-order
    low-pass (cut-off `derivative_cutoff`). Memory: integrals, filtered derivatives and
    previous errors per vehicle.
    """

    name = "pid"

    def __init__(self, params: QuadrotorParams | None = None, dt: float = DEFAULT_DT, gains: PIDGains | None = None):
        super().__init__(params, dt)
        self.gains = gains or PIDGains()
        g = self.gains
        for f in fields(PIDGains):
            v = np.asarray(getattr(g, f.name), dtype=float)
            if not np.all(np.isfinite(v)) or np.any(v < 0):
                raise InputError(f"PID gain {f.name} must be finite and >= 0, got {getattr(g, f.name)}")

        def xyz(pair):
            return np.array([pair[0], pair[0], pair[1]], dtype=float)

        self._k = {name: xyz(getattr(g, name)) for name in
                   ("pos_p", "vel_p", "vel_i", "vel_d", "att_p", "rate_p", "rate_i", "rate_d", "max_rate")}
        # discrete first-order low-pass coefficient for the D terms
        self._alpha = 1.0 - np.exp(-g.derivative_cutoff * self.dt)

    def reset(self, batch: int) -> None:
        super().reset(batch)
        self._mem = None

    def _control(self, t, state, ref):
        g, k, dt, m = self.gains, self._k, self.dt, self.params.mass
        b = state.batch_size
        if self._mem is None:
            self._mem = {key: np.zeros((b, 3)) for key in ("iv", "dv", "ev", "iw", "dw", "ew")}
            self._mem["first"] = True
        mem = self._mem
        # position -> velocity set-point
        dv_sp = k["pos_p"] * (ref.pos - state.position)
        n = np.linalg.norm(dv_sp, axis=1, keepdims=True)
        dv_sp *= np.minimum(1.0, g.max_vel_correction / np.maximum(n, 1e-12))
        ev = ref.vel + dv_sp - state.velocity
        # velocity PID -> acceleration set-point
        if mem["first"]:
            mem["ev"] = ev.copy()
        mem["dv"] += self._alpha * ((ev - mem["ev"]) / dt - mem["dv"])
        mem["ev"] = ev.copy()
        lim_v = g.integral_limit[0]
        mem["iv"] = np.clip(mem["iv"] + k["vel_i"] * ev * dt, -lim_v, lim_v)
        fb = k["vel_p"] * ev + mem["iv"] + k["vel_d"] * mem["dv"]
        n = np.linalg.norm(fb, axis=1, keepdims=True)
        fb *= np.minimum(1.0, g.max_acc_correction / np.maximum(n, 1e-12))
        acc_sp = _safe_command_acc(ref.acc + fb, 0.2 * GRAVITY)
        tvec = GRAVITY * E3 - acc_sp
        r = state.rotation
        thrust = m * np.einsum("bi,bi->b", tvec, r[:, :, 2])
        # attitude set-point: b3 along the thrust vector, heading from the desired yaw
        zero = np.zeros((b, 3))
        r_sp = differential_flatness(acc_sp, zero, zero, ref.yaw, mass=m).rotation
        er = _attitude_error(r_sp, r)
        w_sp = np.clip(-k["att_p"] * er, -k["max_rate"], k["max_rate"])
        # rate PID -> torque
        ew = w_sp - state.body_rate
        if mem["first"]:
            mem["ew"] = ew.copy()
            mem["first"] = False
        mem["dw"] += self._alpha * ((ew - mem["ew"]) / dt - mem["dw"])
        mem["ew"] = ew.copy()
        lim_w = g.integral_limit[1]
        mem["iw"] = np.clip(mem["iw"] + k["rate_i"] * ew * dt, -lim_w, lim_w)
        torque = self._j * (k["rate_p"] * ew + mem["iw"] + k["rate_d"] * mem["dw"])
        return thrust, torque


# ====================================================================== neural tracker I/O
OBSERVATION_LAYOUT = (
    ("desired_position", 0, 3),
    ("desired_velocity", 3, 6),
    ("desired_acceleration", 6, 9),
    ("desired_rotation", 9, 18),
    ("position", 18, 21),
    ("velocity", 21, 24),
    ("acceleration", 24, 27),
    ("rotation", 27, 36),
    ("desired_body_rate", 36, 39),
    ("body_rate", 39, 42),
)
"""Slices of the tracker observation: the first 36 entries are the state of §4.2.1,
sd_t = {pd, vd, dvd, Rd} and s_t = {p, v, dv, R}; the extended state adds 6."""

OUTPUT_NEGATIVE_SLOPE = 0.01  # LeakyReLU negative slope of the actor's output layer


def _heading_frame(rotation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """cos and sin (B,) of the vehicle's ZYX yaw psi = atan2(R_10, R_00)."""
    c, s = rotation[:, 0, 0], rotation[:, 1, 0]
    n = np.maximum(np.hypot(c, s), 1e-12)
    return c / n, s / n


def _to_heading(c, s, v):
    """H^T v for H = Rz(psi): v (B, 3) world -> heading frame."""
    return np.stack([c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1], v[:, 2]], axis=1)


class TrackerObservation:
    """The neural tracker's input vector, (B, 36) or (B, 42) float64, in SI units.

    Layout (OBSERVATION_LAYOUT): [pd, vd, dvd, Rd (row-major), p, v, dv, R (row-major)]
    and, when `extended`, [Omega_d, Omega]. Frame choice (documented, not in the
    dissertation, which leaves the frame open): everything is expressed in the vehicle's
    *heading frame* H = Rz(psi) (world frame rotated about the vertical by the vehicle's
    ZYX yaw psi) and positions are centred at the vehicle, so the `position` slot is
    identically 0 and `desired_position` is H^T (pd - p). The dynamics are invariant to
    translations and to rotations about gravity, so this makes the control law the same
    function everywhere on any trajectory. Rotations are H^T Rd and H^T R; vectors are
    H^T x; body rates (body frame) are unchanged. `acceleration` dv is the velocity's
    backward difference over the last control period (v_t - v_{t-1}) / dt, zero at the
    first call after a reset (what an estimator gives from consecutive velocities).
    """

    def __init__(self, extended: bool = False, dt: float = DEFAULT_DT):
        self.extended = bool(extended)
        self.dt = float(dt)
        self.size = 42 if self.extended else 36
        self._prev_vel: np.ndarray | None = None

    def reset(self, batch: int | None = None, rows: np.ndarray | None = None) -> None:
        """Forget the previous velocity (of all vehicles, or of the boolean mask `rows`)."""
        if rows is None or self._prev_vel is None:
            self._prev_vel = None
        else:
            self._prev_vel[np.asarray(rows, dtype=bool)] = np.nan

    def set_previous_velocity(self, velocity: np.ndarray, rows: np.ndarray | None = None) -> None:
        """Prime the acceleration estimate: the velocity (B, 3) [m/s] (or (n, 3) for the boolean
        mask `rows`) one control period ago, e.g. v - a_d dt when starting mid-trajectory."""
        velocity = np.asarray(velocity, dtype=float)
        if rows is None:
            self._prev_vel = velocity.copy()
        else:
            self._prev_vel[np.asarray(rows, dtype=bool)] = velocity

    def __call__(self, state: QuadState, ref: ReferenceSample) -> np.ndarray:
        b = state.batch_size
        v = state.velocity
        if self._prev_vel is None or self._prev_vel.shape[0] != b:
            self._prev_vel = v.copy()
        fresh = np.isnan(self._prev_vel[:, 0])
        self._prev_vel[fresh] = v[fresh]
        acc = (v - self._prev_vel) / self.dt
        self._prev_vel = v.copy()
        return self.build(state, ref, acc)

    def build(self, state: QuadState, ref: ReferenceSample, acceleration: np.ndarray) -> np.ndarray:
        """Stateless core: the observation for a given acceleration estimate (B, 3) m/s^2."""
        b = state.batch_size
        c, s = _heading_frame(state.rotation)
        ht = np.zeros((b, 3, 3))
        ht[:, 0, 0], ht[:, 0, 1], ht[:, 1, 0], ht[:, 1, 1], ht[:, 2, 2] = c, s, -s, c, 1.0
        out = np.zeros((b, self.size))
        out[:, 0:3] = _to_heading(c, s, ref.pos - state.position)
        out[:, 3:6] = _to_heading(c, s, ref.vel)
        out[:, 6:9] = _to_heading(c, s, ref.acc)
        out[:, 9:18] = (ht @ ref.rotation).reshape(b, 9)
        out[:, 21:24] = _to_heading(c, s, state.velocity)
        out[:, 24:27] = _to_heading(c, s, acceleration)
        out[:, 27:36] = (ht @ state.rotation).reshape(b, 9)
        if self.extended:
            out[:, 36:39] = ref.body_rate
            out[:, 39:42] = state.body_rate
        return out


def output_scaling(params: QuadrotorParams | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(offset (4,), gain (4,)) of the actor's output scaling, command = offset + gain * y.

    y is the actor's LeakyReLU output; y in [0, 1] spans the limits:
    thrust = thrust_max * y0 (y0 = 0 -> 0 N, 1 -> thrust_max), torque_i =
    torque_max_i * (2 y_i - 1) (y_i = 0.5 -> no torque). Values outside [0, 1] (the
    LeakyReLU's negative side, or above 1) saturate at the limits when applied; the
    negative slope keeps gradients alive there during training.
    """
    p = params or QuadrotorParams()
    t = np.asarray(p.torque_max, dtype=float)
    offset = np.concatenate([[0.0], -t])
    gain = np.concatenate([[p.thrust_max], 2.0 * t])
    return offset, gain


def command_from_output(y: np.ndarray, params: QuadrotorParams | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Actor output y (B, 4) -> saturated (thrust (B,) N, torque (B, 3) N m)."""
    p = params or QuadrotorParams()
    offset, gain = output_scaling(p)
    u = offset + gain * np.asarray(y, dtype=float)
    t = np.asarray(p.torque_max, dtype=float)
    return np.clip(u[:, 0], p.thrust_min, p.thrust_max), np.clip(u[:, 1:], -t, t)


def output_from_command(thrust: np.ndarray, torque: np.ndarray, params: QuadrotorParams | None = None) -> np.ndarray:
    """Inverse scaling: (thrust (B,), torque (B, 3)) -> y (B, 4) (labels for pre-training)."""
    offset, gain = output_scaling(params)
    u = np.concatenate([np.asarray(thrust, dtype=float)[:, None], np.asarray(torque, dtype=float)], axis=1)
    return (u - offset) / gain


ACTIONS = ("torque", "rates")
"""Action spaces of the neural tracker: collective thrust + body torques, or collective
thrust + body rates (CTBR) turned into torques by the PX4 rate loop (`uav.rate_control`)."""


class PolicyController(Controller):
    """Any policy y = policy(obs) flown as a Controller (the neural tracker's adapter).

    policy: callable (B, D) float64 observation -> (B, 4) actor outputs y (after the
    output LeakyReLU); observation: a `TrackerObservation` (D = its size). With action
    "torque" the command is `command_from_output(y)`; with "rates" y is collective thrust
    + body rates (`rates_from_output`) and the PX4 rate loop (`uav.rate_control`, once per
    control period, on the observed body rate) makes the torque. The torch actor
    (train/td3.py), the int16 golden model and the RTL simulation all plug in here.
    """

    name = "actor"

    def __init__(self, policy: Callable[[np.ndarray], np.ndarray], observation: TrackerObservation,
                 params: QuadrotorParams | None = None, name: str = "actor", action: str = "torque",
                 rate_params=None):
        super().__init__(params, observation.dt)
        if action not in ACTIONS:
            raise InputError(f"unknown action space {action!r}; choose one of {ACTIONS}")
        self.policy = policy
        self.observation = observation
        self.name = name
        self.action = action
        self.rate_params = dict(rate_params or RATE_DEFAULTS)
        self.rate_loop = BatchRateController(self.params.torque_max, self.rate_params) if action == "rates" else None

    def reset(self, batch: int) -> None:
        super().reset(batch)
        self.observation.reset()
        if self.rate_loop is not None:
            self.rate_loop.reset(batch)

    def _control(self, t, state, ref):
        y = np.asarray(self.policy(self.observation(state, ref)), dtype=float)
        if y.shape != (state.batch_size, 4):
            raise InputError(f"policy must return shape ({state.batch_size}, 4), got {y.shape}")
        if self.action == "torque":
            return command_from_output(y, self.params)
        thrust, rates = rates_from_output(y, self.params, self.rate_params)
        return thrust, self.rate_loop.step(rates, state.body_rate, self.dt)


CONTROLLERS = {"pid": CascadedPID, "geometric": GeometricController}
"""Model-based controllers by CLI name."""
