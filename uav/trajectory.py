"""Discrete-time optimal trajectory generator of the lower planning level (§3.3-3.4).

Owns the triple-integrator model of the vehicle's translational motion, its exact
discretization, the solution of Problem 2 (eq. 3.14-3.17) by the backward Riccati /
co-state recursion (the time-varying affine control of eq. 3.19), the thrust that a
trajectory needs (eq. 3.21), the segment thrust cost used by the planner's reward, and
the exact in-step positions used for collision checking (input checks raise
`uav.errors.InputError`). It must not know about grids,
obstacles, rewards or rigid-body attitude (those live in `uav.world`, `train/` and
`uav.dynamics`), and it never loops in Python over segments.

Model
-----
State x = [b, v, a] in R^9 (position m, velocity m/s, acceleration m/s^2, each 3-D,
world frame, z down), input u = jerk in R^3 (m/s^3), held constant over each step of
length h (s)::

    x' = A x + B u,   A = [[0, I, 0], [0, 0, I], [0, 0, 0]],   B = [0; 0; I]

A is nilpotent (A^3 = 0), so the exact zero-order-hold discretization is
A_d = I + A h + A^2 h^2/2 and B_d = B h + A B h^2/2 + A^2 B h^3/6.

Cost minimized (Problem 2)
--------------------------
Waypoints w_1..w_K (m) are given with integer steps 0 < t_1 < ... < t_K <= H; the last
waypoint w_K is the terminal position. At step i the *active* waypoint is
p_i = w_k with k the smallest index such that t_k >= i (p_i = w_K for i > t_K), and the
reference state is r_i = [p_i, 0, 0] (the waypoint, at rest). The generator minimizes
over u_0..u_{H-1}, for the given initial state x_0::

    J = sum_{i=0}^{H-1} [ (x_i - r_i)^T Q (x_i - r_i) + u_i^T R u_i ]
      + sum_{k: t_k < H} (b_{t_k} - w_k)^T S_bb (b_{t_k} - w_k)
      + (x_H - r_H)^T S (x_H - r_H)

subject to x_{i+1} = A_d x_i + B_d u_i. Blocks of the 9x9 weights (state order b, v, a):
Q_bb penalizes position relative to the active waypoint, Q_vv velocity and Q_aa
acceleration at every step (smoothness and a gentle pull toward the waypoint);
S_bb penalizes missing a waypoint at its step (intermediate waypoints use only this
position block) and, at the final step H, S also penalizes the terminal velocity (S_vv)
and acceleration (S_aa), so that each segment ends nearly at rest and the next one
starts from a benign state. R (3x3) penalizes jerk. Sums are plain sums over steps
(no factor h): the weights are tied to the step length h. The i = 0 state term is a
constant (x_0 is given) and does not affect the optimum.

Solution: the cost-to-go is V_i(x) = x^T P_i x - 2 x^T s_i + const with s_i = G_i w
linear in the stacked waypoints w (3K); the optimal control is
u_i = -K_i x_i + L_i w (eq. 3.19), K_i = M_i^{-1} B_d^T P_{i+1} A_d,
L_i = M_i^{-1} B_d^T G_{i+1}, M_i = R + B_d^T P_{i+1} B_d. Everything that depends only
on (Q, R, S, h, H, waypoint steps) is precomputed once: the closed loop is linear in
(x_0, w), so all states and jerks of a batch of segments are one matrix product
[x_0, w] @ T with a precomputed T.

Defaults (and why)
------------------
h = 0.1 s, H = 20 (a 2 s segment per planner move). A rest-to-rest minimum-jerk move of
sqrt(3) m in 2 s peaks near 2.5 m/s^2, i.e. thrust within about 4 % of hover
(m g = 42.6 N); a 1 s segment would need about 10 m/s^2 (1 g), which is not moderate.
Q = diag(0.1, 0.1, 0.1) (x I3), R = 0.01 I3, S = diag(1e4, 1e3, 1e3) (x I3): the terminal
position weight dominates the jerk weight by six orders of magnitude, which puts the
end point within REACH_TOLERANCE = 0.02 m of the target for every one-cell move (up to
sqrt(3) m), starting from rest or from the state a previous default segment left, with
terminal speed below 0.05 m/s and thrust within 20 % of hover (measured: worst miss
0.0009 m from rest or chained states, 0.002 m from arbitrary states with |v| <= 1.7 m/s,
|a| <= 5.2 m/s^2; thrust 36-50 N). The small Q keeps a gentle pull toward the waypoint
without rushing there in the first steps. In the multi-waypoint form the tolerance holds
when consecutive waypoints are one cell apart and at least 20 steps (2 s) apart; closer
spacing needs larger weights. `uav.gains` rescales Q, R and S by a genetic algorithm.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from uav.constants import GRAVITY
from uav.errors import InputError

__all__ = [
    "DEFAULT_HORIZON",
    "DEFAULT_MASS",
    "DEFAULT_Q",
    "DEFAULT_R",
    "DEFAULT_S",
    "DEFAULT_STEP",
    "REACH_TOLERANCE",
    "RiccatiSolution",
    "Segment",
    "TrajectoryGenerator",
    "continuous_model",
    "dense_positions",
    "diagonal_weights",
    "discretize",
    "gains_data",
    "generator_from_gains",
    "rest_state",
    "thrust",
    "thrust_cost",
]

STATE_DIM = 9
INPUT_DIM = 3


def diagonal_weights(position: float, velocity: float, acceleration: float) -> np.ndarray:
    """9x9 diagonal weight diag(position I3, velocity I3, acceleration I3) for Q or S."""
    w = np.array([position, velocity, acceleration], dtype=float)
    if w.shape != (3,) or not np.all(np.isfinite(w)) or np.any(w < 0):
        raise InputError("diagonal weights must be three finite non-negative numbers")
    return np.diag(np.repeat(w, 3))


DEFAULT_STEP = 0.1  # s, step length h
DEFAULT_HORIZON = 20  # steps per segment (2 s)
DEFAULT_MASS = 4.34  # kg (Lee, Leok & McClamroch 2010)
DEFAULT_Q = diagonal_weights(0.1, 0.1, 0.1)
DEFAULT_R = 0.01 * np.eye(3)
DEFAULT_S = diagonal_weights(1e4, 1e3, 1e3)
REACH_TOLERANCE = 0.02  # m, guaranteed end-point error of a default one-cell move


def continuous_model() -> tuple[np.ndarray, np.ndarray]:
    """Continuous triple integrator (A (9, 9), B (9, 3)) for x = [b, v, a], u = jerk."""
    a = np.zeros((STATE_DIM, STATE_DIM))
    a[0:3, 3:6] = np.eye(3)
    a[3:6, 6:9] = np.eye(3)
    b = np.zeros((STATE_DIM, INPUT_DIM))
    b[6:9, :] = np.eye(3)
    return a, b


def _check_step(h) -> float:
    h = float(h)
    if not np.isfinite(h) or h <= 0:
        raise InputError(f"step h must be a positive finite number of seconds, got {h}")
    return h


def discretize(h: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretization of the triple integrator for step h (s).

    Returns A_d = I + A h + A^2 h^2/2 (9, 9) and B_d = B h + A B h^2/2 + A^2 B h^3/6 (9, 3);
    both are exact because A^3 = 0.
    """
    h = _check_step(h)
    a, b = continuous_model()
    a2 = a @ a
    a_d = np.eye(STATE_DIM) + a * h + a2 * (h * h / 2.0)
    b_d = b * h + (a @ b) * (h * h / 2.0) + (a2 @ b) * (h ** 3 / 6.0)
    return a_d, b_d


def rest_state(positions: np.ndarray) -> np.ndarray:
    """States (B, 9) at rest (v = a = 0) at the given positions (B, 3) in m."""
    p = np.asarray(positions, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"positions must have shape (B, 3), got {p.shape}")
    return np.concatenate([p, np.zeros((p.shape[0], 6))], axis=1)


def thrust(acc: np.ndarray, mass: float = DEFAULT_MASS) -> np.ndarray:
    """Thrust magnitude f = m ||a - g e3|| (N) for accelerations acc (..., 3) in m/s^2 (eq. 3.21).

    z points down, so hovering (a = 0) needs f = m g and climbing (a_z < 0) needs more.
    """
    acc = np.asarray(acc, dtype=float)
    if acc.ndim < 1 or acc.shape[-1] != 3:
        raise InputError(f"accelerations must have shape (..., 3), got {acc.shape}")
    mass = float(mass)
    if not np.isfinite(mass) or mass <= 0:
        raise InputError(f"mass must be a positive finite number of kg, got {mass}")
    d = acc.copy()
    d[..., 2] -= GRAVITY
    return mass * np.sqrt(np.einsum("...i,...i->...", d, d))


@dataclass(frozen=True)
class Segment:
    """A batch of B generated trajectory segments.

    states: (B, H+1, 9) [b (m), v (m/s), a (m/s^2)] at steps 0..H;
    jerks: (B, H, 3) m/s^3, constant over each step; h: step length (s); mass: kg.
    """

    states: np.ndarray
    jerks: np.ndarray
    h: float
    mass: float

    @property
    def positions(self) -> np.ndarray:
        """(B, H+1, 3) positions in m."""
        return self.states[..., 0:3]

    @property
    def velocities(self) -> np.ndarray:
        """(B, H+1, 3) velocities in m/s."""
        return self.states[..., 3:6]

    @property
    def accelerations(self) -> np.ndarray:
        """(B, H+1, 3) accelerations in m/s^2."""
        return self.states[..., 6:9]

    @property
    def final_states(self) -> np.ndarray:
        """(B, 9) state at step H: the initial state of the next segment."""
        return self.states[:, -1, :]

    @property
    def times(self) -> np.ndarray:
        """(H+1,) sample times in s from the segment start."""
        return self.h * np.arange(self.states.shape[1])

    @cached_property
    def thrust(self) -> np.ndarray:
        """(B, H+1) thrust magnitude in N at every step (eq. 3.21)."""
        return thrust(self.accelerations, self.mass)


def thrust_cost(segment: Segment) -> np.ndarray:
    """(B,) L1 norm of each segment's thrust sequence, sum_i |f_i| over steps 0..H (N).

    This is the planner's R_c (up to sign). It is dominated by hover, m g (H+1) = 894.5 N
    for the default mass and horizon; only the excess over that depends on the motion.
    """
    return np.sum(np.abs(segment.thrust), axis=1)


def dense_positions(segment: Segment, substeps: int) -> np.ndarray:
    """Exact positions inside every step, for collision checking: (B, H*substeps + 1, 3) m.

    Jerk is constant within a step, so b(t_i + tau) = b_i + v_i tau + a_i tau^2/2 +
    u_i tau^3/6 for tau = j h / substeps, j = 0..substeps-1; the last sample is b_H.
    """
    if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or substeps < 1:
        raise InputError(f"substeps must be a positive integer, got {substeps!r}")
    tau = segment.h * np.arange(substeps) / substeps
    powers = np.stack([np.ones_like(tau), tau, tau ** 2 / 2.0, tau ** 3 / 6.0], axis=1)  # (s, 4)
    s = segment.states[:, :-1, :]
    coeffs = np.stack([s[..., 0:3], s[..., 3:6], s[..., 6:9], segment.jerks], axis=2)  # (B,H,4,3)
    inner = np.einsum("jc,bhcd->bhjd", powers, coeffs)
    n = segment.states.shape[0]
    return np.concatenate([inner.reshape(n, -1, 3), segment.states[:, -1:, 0:3]], axis=1)


@dataclass(frozen=True)
class RiccatiSolution:
    """Precomputed solution of Problem 2 for one set of waypoint steps.

    steps: (K,) waypoint steps; P: (H+1, 9, 9) cost-to-go Hessians;
    feedback: (H, 3, 9) gains K_i; feedforward: (H, 3, 3K) gains L_i, so that
    u_i = -K_i x_i + L_i w with w the stacked waypoints (3K,);
    transfer: (9 + 3K, (H+1)*9 + H*3) map from [x_0, w] to the stacked states and jerks.
    """

    steps: tuple
    P: np.ndarray
    feedback: np.ndarray
    feedforward: np.ndarray
    transfer: np.ndarray


def _check_weight(name: str, m, shape, definite: bool) -> np.ndarray:
    m = np.asarray(m, dtype=float)
    if m.shape != shape:
        raise InputError(f"{name} must have shape {shape}, got {m.shape}")
    if not np.all(np.isfinite(m)):
        raise InputError(f"{name} must be finite")
    scale = max(1.0, float(np.max(np.abs(m))))
    if not np.allclose(m, m.T, rtol=0.0, atol=1e-12 * scale):
        raise InputError(f"{name} must be symmetric")
    low = float(np.min(np.linalg.eigvalsh(m)))
    if definite and low <= 0:
        raise InputError(f"{name} must be positive definite")
    if low < -1e-12 * scale:
        raise InputError(f"{name} must be positive semidefinite")
    return 0.5 * (m + m.T)


class TrajectoryGenerator:
    """Batched optimal trajectory generator (Problem 2, solved by the Riccati recursion).

    h: step length (s); horizon: steps per segment H; Q (9, 9), S (9, 9) PSD state and
    terminal weights and R (3, 3) PD jerk weight as defined in the module docstring;
    mass (kg) for the thrust. The single-target solution is precomputed here; solutions
    for other waypoint steps are computed on first use and cached.
    """

    def __init__(self, h: float = DEFAULT_STEP, horizon: int = DEFAULT_HORIZON,
                 Q=DEFAULT_Q, R=DEFAULT_R, S=DEFAULT_S, mass: float = DEFAULT_MASS):
        self.h = _check_step(h)
        if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 1:
            raise InputError(f"horizon must be a positive integer number of steps, got {horizon!r}")
        self.horizon = int(horizon)
        self.Q = _check_weight("Q", Q, (9, 9), definite=False)
        self.R = _check_weight("R", R, (3, 3), definite=True)
        self.S = _check_weight("S", S, (9, 9), definite=False)
        mass = float(mass)
        if not np.isfinite(mass) or mass <= 0:
            raise InputError(f"mass must be a positive finite number of kg, got {mass}")
        self.mass = mass
        self.A_d, self.B_d = discretize(self.h)
        self._solutions: dict[tuple, RiccatiSolution] = {}
        self.solution((self.horizon,))

    # -- precomputation -------------------------------------------------------------

    def _check_steps(self, steps) -> tuple:
        arr = np.asarray(steps)
        if arr.ndim != 1 or arr.size == 0 or not np.issubdtype(arr.dtype, np.integer):
            raise InputError("waypoint steps must be a non-empty 1-D integer array")
        if np.any(np.diff(arr) <= 0) or arr[0] < 1 or arr[-1] > self.horizon:
            raise InputError(f"waypoint steps must increase strictly within [1, {self.horizon}]")
        return tuple(int(t) for t in arr)

    def solution(self, steps) -> RiccatiSolution:
        """Riccati solution for waypoint steps (K,) (cached; see RiccatiSolution)."""
        key = self._check_steps(steps)
        if key not in self._solutions:
            self._solutions[key] = self._solve(key)
        return self._solutions[key]

    def _solve(self, steps: tuple) -> RiccatiSolution:
        H, n_w = self.horizon, 3 * len(steps)
        A, B, Q, R, S = self.A_d, self.B_d, self.Q, self.R, self.S
        E = np.zeros((3, STATE_DIM))  # position selector: b = E x
        E[:, 0:3] = np.eye(3)

        def select(k):  # (3, 3K): w -> w_k
            out = np.zeros((3, n_w))
            out[:, 3 * k:3 * k + 3] = np.eye(3)
            return out

        # Stage weights and linear terms: the state cost at step i is
        # x^T Qi x - 2 x^T (Ci w) + const with Ci linear in the stacked waypoints w.
        active = np.searchsorted(np.asarray(steps), np.arange(H + 1))  # k with t_k >= i
        active = np.minimum(active, len(steps) - 1)
        Qi = np.broadcast_to(Q, (H, 9, 9)).copy()
        Ci = np.stack([Q @ E.T @ select(active[i]) for i in range(H)])
        S_bb = S[0:3, 0:3]
        for k, t in enumerate(steps):
            if t < H:  # intermediate waypoint: position block of S at its step
                Qi[t] += E.T @ S_bb @ E
                Ci[t] += E.T @ S_bb @ select(k)

        P = np.empty((H + 1, 9, 9))
        G = np.empty((H + 1, 9, n_w))
        P[H] = S
        G[H] = S @ E.T @ select(len(steps) - 1)
        K = np.empty((H, 3, 9))
        L = np.empty((H, 3, n_w))
        for i in range(H - 1, -1, -1):
            Pn = P[i + 1]
            M = R + B.T @ Pn @ B
            K[i] = np.linalg.solve(M, B.T @ Pn @ A)
            L[i] = np.linalg.solve(M, B.T @ G[i + 1])
            F = A - B @ K[i]
            P[i] = Qi[i] + A.T @ Pn @ F  # = Qi + A'PA - A'PB M^-1 B'PA
            P[i] = 0.5 * (P[i] + P[i].T)
            G[i] = Ci[i] + F.T @ G[i + 1]

        # Closed loop is linear in z = [x0, w]: x_i = Phi_i z, u_i = U_i z.
        nz = STATE_DIM + n_w
        Phi = np.empty((H + 1, 9, nz))
        U = np.empty((H, 3, nz))
        Phi[0] = np.concatenate([np.eye(9), np.zeros((9, n_w))], axis=1)
        for i in range(H):
            U[i] = -K[i] @ Phi[i]
            U[i][:, STATE_DIM:] += L[i]
            Phi[i + 1] = A @ Phi[i] + B @ U[i]
        transfer = np.concatenate([Phi.reshape(-1, nz), U.reshape(-1, nz)], axis=0).T
        return RiccatiSolution(steps, P, K, L, np.ascontiguousarray(transfer))

    # -- generation -----------------------------------------------------------------

    def _check_x0(self, x0) -> np.ndarray:
        x0 = np.asarray(x0, dtype=float)
        if x0.ndim != 2 or x0.shape[1] != STATE_DIM:
            raise InputError(f"x0 must have shape (B, 9) = [b, v, a], got {x0.shape}")
        if not np.all(np.isfinite(x0)):
            raise InputError("x0 must be finite")
        return x0

    def generate(self, x0, target) -> Segment:
        """Optimal segments from states x0 (B, 9) to terminal positions target (B, 3) m at step H."""
        target = np.asarray(target, dtype=float)
        if target.ndim != 2 or target.shape[1] != 3:
            raise InputError(f"target must have shape (B, 3), got {target.shape}")
        return self.generate_through(x0, target[:, None, :], (self.horizon,))

    def generate_through(self, x0, waypoints, steps) -> Segment:
        """Optimal segments from x0 (B, 9) through waypoints (B, K, 3) m at steps (K,).

        Steps increase strictly within [1, H]; the last waypoint is the terminal position.
        """
        x0 = self._check_x0(x0)
        sol = self.solution(steps)
        w = np.asarray(waypoints, dtype=float)
        if w.shape != (x0.shape[0], len(sol.steps), 3):
            raise InputError(f"waypoints must have shape (B, K, 3) = {(x0.shape[0], len(sol.steps), 3)}, "
                             f"got {w.shape}")
        if not np.all(np.isfinite(w)):
            raise InputError("waypoints must be finite")
        n, H = x0.shape[0], self.horizon
        z = np.concatenate([x0, w.reshape(n, -1)], axis=1)
        out = z @ sol.transfer
        split = (H + 1) * STATE_DIM
        states = out[:, :split].reshape(n, H + 1, STATE_DIM)
        jerks = out[:, split:].reshape(n, H, INPUT_DIM)
        return Segment(states, jerks, self.h, self.mass)


def gains_data(Q=DEFAULT_Q, R=DEFAULT_R, S=DEFAULT_S, source: str = "default", **extra) -> dict:
    """The weights Q (9, 9), R (3, 3), S (9, 9) as plain data (nested lists, JSON-able) for a
    checkpoint or bundle, with `source` (where they come from) and any `extra` plain fields."""
    out = {"Q": np.asarray(Q, dtype=float).tolist(), "R": np.asarray(R, dtype=float).tolist(),
           "S": np.asarray(S, dtype=float).tolist(), "source": str(source)}
    out.update(extra)
    return out


def generator_from_gains(gains: dict | None, **kwargs) -> TrajectoryGenerator:
    """`TrajectoryGenerator` with the weights of `gains_data` plain data (None: the defaults);
    kwargs (h, horizon, mass) go to the generator. A malformed entry raises InputError."""
    if gains is None:
        return TrajectoryGenerator(**kwargs)
    if not isinstance(gains, dict) or not all(k in gains for k in ("Q", "R", "S")):
        raise InputError("trajectory gains must be a dict with 'Q', 'R' and 'S'")
    try:
        Q, R, S = (np.asarray(gains[k], dtype=float) for k in ("Q", "R", "S"))
    except (TypeError, ValueError):
        raise InputError("trajectory gains Q, R, S must be numeric matrices") from None
    return TrajectoryGenerator(Q=Q, R=R, S=S, **kwargs)
