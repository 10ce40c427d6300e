"""The waypoint planner's environment (§3.2, §5.2): a batch of grid worlds stepped at once.

Owns the upper level's Markov decision process: the state (the §3.2.1 grid encoding plus the
9-vector [b, v, a] of the vehicle; by default b is given relative to the target cell's centre,
which the grid shows too, so the network need not locate the target to know where it lies),
the 26 neighbour-cell actions with the legal-move mask of `uav.moves` that the info reports,
the lower level that turns each action into an optimal 2 s trajectory segment
(`uav.trajectory`), the collision test (`uav.world.trajectory_collides`), the rewards (eq. 3.4
and the truncated navigation gain of §5.2.2), termination, and the curriculum knobs (obstacle
count, W_max) that the trainer turns. Input checks raise `uav.errors.InputError`.
Must not: know about networks, torch or training schedules (train/dqn.py owns them); plan;
keep its own copy of a legal-move rule (`uav.moves` is their one home).

Batched and single form
-----------------------
`BatchedPlannerEnv` holds B scenarios and steps them together with numpy (no subprocesses,
no Python loop over scenarios). `PlannerEnv` is the gymnasium form (B = 1) and passes
`gymnasium.utils.env_checker.check_env`. Both draw identical episodes for identical scenarios;
a step of scenario b in a batch equals the single env's step on that scenario alone.

Rewards (per decision, alpha = beta = 0.5 by default)
------------------------------------------------------
'thrust' (eq. 3.4):  r = alpha R_p + beta R_c
    R_p = +10 on reaching the target, -10 on a collision, 0 otherwise.
    R_c = -||f||_1 / (m g (H + 1)): the segment's thrust cost (`uav.trajectory.thrust_cost`,
    the L1 norm of the thrust over the H + 1 samples, hover included) divided by the cost of
    hovering for one segment (894.1 N for the default 4.34 kg and H = 20). So R_c is about -1
    per move (the structure of eq. 3.4 is kept: every move costs, fewer and gentler moves cost
    less) and its motion-dependent part is the excess over hover (diagonal and climbing moves
    cost a few percent more).
'navigation_gain' (§5.2.2, our reading of eq. 5.1-5.13):  r = alpha R_p + beta (-1 + R_n)
    R_d = exp(-theta^2 / (2 sigma^2)) - 1 for theta <= theta_max, -1 beyond (a Gaussian over
        the angle theta between the move and the direction to the target, truncated at
        theta_max = 90 deg: every move that does not approach the target is equally bad).
    R_e = -(||f||_1 - m g (H + 1)) / e_max: the navigation effort, the excess thrust cost over
        hover, scaled by the largest excess e_max among the legal candidate moves (so R_e lies
        in [-1, 0], comparable with R_d).
    R_n = g R_d + (1 - g) R_e with g = var(R_e) / (var(R_d) + var(R_e)), the variances taken
        over the legal candidate moves of the current state: the gain that minimizes the
        variance of the fused estimate (eq. 5.11 form). Computing it needs all 26 candidate
        segments of every state (one matrix product, batched).
    The constant -1 keeps eq. 3.4's per-move cost of hovering, so shorter plans still pay off.

Termination
-----------
terminated: the target cell was reached, or the move's trajectory collided (passes an obstacle
cell or leaves the grid) while on_collision='terminate'. truncated: W_max decisions were made.
With on_collision='stay' (used by the trainer for the stochastic action reinitialization of
§5.2.2) a colliding move is not flown: the vehicle stays where it was, the step still gets the
collision reward, `info['collided']` is True, and the episode goes on; the trainer stores that
transition as terminal (a collision ends the flight in the MDP) and picks a random action next.
More than `max_failures` collided moves end the episode as a COLLISION (evaluation uses this).

Outcome codes (`info['outcome']`, §3.5.1's four types as used by train/eval_planner.py):
RUNNING 0, SUCCESS 1 (target reached, no collision on the way), RECOVERED 2 (reached after at
least one collided move that was rejected and replaced), COLLISION 3 (ended by a collision),
TIMEOUT 4 (W_max decisions without reaching the target: wandering or loops).

Units: cells are 1 m (cell_size), positions m, velocities m/s, accelerations m/s^2, thrust N.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np

from uav.constants import GRAVITY
from uav.errors import InputError
from uav.moves import N_ACTIONS, action_mask, legal_moves, safe_action_mask
from uav.trajectory import TrajectoryGenerator, dense_positions, generator_from_gains, rest_state, thrust_cost
from uav.world import (
    ACTIONS,
    DEFAULT_SIZE,
    Scenarios,
    component_labels,
    encode,
    generate_scenarios,
    trajectory_collides,
)

STATE_DIM = 9  # [b (m), v (m/s), a (m/s^2)]
STATE_BOUND = 1e3  # declared bound of the state's entries in the gymnasium space (never reached)

RUNNING, SUCCESS, RECOVERED, COLLISION, TIMEOUT = 0, 1, 2, 3, 4
OUTCOME_NAMES = {SUCCESS: "success", RECOVERED: "recovered", COLLISION: "collision", TIMEOUT: "timeout"}

REWARDS = ("thrust", "navigation_gain")


@dataclass
class PlannerEnvConfig:
    """Everything that defines the planner's MDP (plain data, stored in checkpoints)."""

    size: int = DEFAULT_SIZE
    """Cells per grid axis N."""
    obstacles: tuple = (0, 25)
    """Random obstacle cells per world: an int or an inclusive (lo, hi) range (curriculum knob)."""
    w_max: int = 100
    """Decisions per episode before truncation (W_max; progressive learning grows it)."""
    reward: str = "thrust"
    """'thrust' (eq. 3.4) or 'navigation_gain' (§5.2.2); see the module docstring."""
    alpha: float = 0.5
    """Weight of the reach/collision term R_p."""
    beta: float = 0.5
    """Weight of the effort term (R_c, or -1 + R_n)."""
    reach_reward: float = 10.0
    """R_p on reaching the target."""
    collide_reward: float = -10.0
    """R_p on a collision."""
    sigma_deg: float = 30.0
    """Width sigma of the truncated Gaussian over the heading error (degrees)."""
    theta_max_deg: float = 90.0
    """Truncation angle theta_max of that Gaussian (degrees)."""
    on_collision: str = "terminate"
    """'terminate' ends the episode on a collision; 'stay' rejects the move and goes on."""
    state_frame: str = "target"
    """Frame of the 9-vector's position: 'target' (b - b_target, the default: the network reads
    the direction to the target directly) or 'world' (b itself). Velocity and acceleration are
    the same in both frames."""
    mask: str = "safe"
    """Legal-move rule reported in info['action_mask']: 'safe' (no corner cutting) or 'cells'."""
    max_failures: int = 1_000_000
    """With on_collision='stay': collided moves tolerated; one more ends the episode (COLLISION)."""
    substeps: int = 4
    """Samples per 0.1 s step for the exact-traversal collision test of each segment."""
    cell_size: float = 1.0
    """Cell edge length in m."""
    min_distance: float = 1.0
    """Least start-target distance (cells) of generated scenarios."""
    max_distance: float = 0.0
    """Largest start-target distance (cells) of generated scenarios; 0 = no cap (progressive
    learning caps it early in training, see train/dqn.py `curriculum`)."""
    gains: dict | None = None
    """Weights Q, R, S of the lower level's trajectory generator as plain data
    (`uav.trajectory.gains_data`; e.g. the GA's of `uav.gains`); None = the defaults."""

    def __post_init__(self):
        if self.reward not in REWARDS:
            raise InputError(f"reward must be one of {REWARDS}, got {self.reward!r}")
        if self.on_collision not in ("terminate", "stay"):
            raise InputError(f"on_collision must be 'terminate' or 'stay', got {self.on_collision!r}")
        if self.mask not in ("safe", "cells"):
            raise InputError(f"mask must be 'safe' or 'cells', got {self.mask!r}")
        if self.state_frame not in ("target", "world"):
            raise InputError(f"state_frame must be 'target' or 'world', got {self.state_frame!r}")
        if int(self.w_max) < 1:
            raise InputError(f"w_max must be >= 1, got {self.w_max}")
        if not np.isscalar(self.obstacles):
            self.obstacles = tuple(int(v) for v in self.obstacles)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["obstacles"] = list(self.obstacles) if not np.isscalar(self.obstacles) else int(self.obstacles)
        return d


def heading_error(cells: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """(B, 26) angle (rad) between each action's move and the direction cell -> target."""
    to_target = (targets - cells).astype(float)  # (B, 3)
    moves = ACTIONS.astype(float)  # (26, 3)
    num = to_target @ moves.T
    den = np.linalg.norm(to_target, axis=1, keepdims=True) * np.linalg.norm(moves, axis=1)[None, :]
    cos = np.where(den > 0, num / np.where(den > 0, den, 1.0), 1.0)
    return np.arccos(np.clip(cos, -1.0, 1.0))


def truncated_gaussian_heading(theta: np.ndarray, sigma: float, theta_max: float) -> np.ndarray:
    """R_d in [-1, 0]: exp(-theta^2 / 2 sigma^2) - 1 for theta <= theta_max, else -1."""
    return np.where(theta <= theta_max + 1e-12, np.exp(-0.5 * (theta / sigma) ** 2), 0.0) - 1.0


def variance_minimizing_gain(var_d: np.ndarray, var_e: np.ndarray) -> np.ndarray:
    """g = var_e / (var_d + var_e): the weight on R_d that minimizes var(g R_d + (1-g) R_e)
    for independent terms (eq. 5.11 form); 0.5 where both variances vanish."""
    total = var_d + var_e
    return np.where(total > 1e-12, var_e / np.where(total > 1e-12, total, 1.0), 0.5)


def cap_distance(sc: Scenarios, max_distance: float, min_distance: float, rng: np.random.Generator) -> Scenarios:
    """Scenarios whose target lies farther than max_distance (cells) from the start get a new
    target drawn uniformly among the free cells of the start's 26-connected component at
    distance in [min_distance, max_distance]; worlds without such a cell keep their target."""
    k, n = len(sc), sc.size
    far = sc.distance > max_distance + 1e-9
    if not far.any():
        return sc
    labels = component_labels(sc.occupancy).reshape(k, -1)
    coords = np.stack(np.unravel_index(np.arange(n ** 3), (n,) * 3), axis=-1)
    d2 = np.sum((coords[None, :, :] - sc.start[:, None, :]) ** 2, axis=-1)
    rows = np.arange(k)
    own = labels[rows, np.ravel_multi_index(sc.start.T, (n,) * 3)]
    allowed = (labels == own[:, None]) & (d2 <= max_distance ** 2 + 1e-9) & (d2 >= min_distance ** 2 - 1e-9)
    keys = np.where(allowed, rng.random(allowed.shape), -1.0)
    pick = np.argmax(keys, axis=1)
    change = far & allowed.any(axis=1)
    target = sc.target.copy()
    target[change] = coords[pick[change]]
    return Scenarios(sc.occupancy, sc.start, target)


class BatchedPlannerEnv:
    """B planning scenarios stepped together (numpy).

    num_envs: B. config: `PlannerEnvConfig`. seed: seeds the scenario stream used by `reset`
    and `reset_done` when no scenarios are given (training streams; evaluation passes its own
    `Scenarios`). generator: the lower level (default: the generator of config.gains).
    Observations are dicts {'grid': (B, N, N, N) float32 (§3.2.1 encoding), 'state': (B, 9)
    float32 [b, v, a]} (b in the frame config.state_frame names, see `observation`).
    """

    def __init__(self, num_envs: int, config: PlannerEnvConfig | None = None, seed=None,
                 generator: TrajectoryGenerator | None = None,
                 scenario_source: Callable[[int, np.random.Generator], Scenarios] | None = None):
        if int(num_envs) < 1:
            raise InputError(f"num_envs must be >= 1, got {num_envs}")
        self.num_envs = int(num_envs)
        self.config = config or PlannerEnvConfig()
        self.generator = generator or generator_from_gains(self.config.gains)
        self.rng = np.random.default_rng(seed)
        self.scenario_source = scenario_source
        self.hover_cost = self.generator.mass * GRAVITY * (self.generator.horizon + 1)  # N
        n = self.config.size
        b = self.num_envs
        self.occupancy = np.zeros((b, n, n, n), dtype=bool)
        self.target = np.zeros((b, 3), dtype=np.int64)
        self.start = np.zeros((b, 3), dtype=np.int64)
        self.cell = np.zeros((b, 3), dtype=np.int64)
        self.x = np.zeros((b, STATE_DIM))
        self.steps = np.zeros(b, dtype=np.int64)
        self.failures = np.zeros(b, dtype=np.int64)
        self.done = np.ones(b, dtype=bool)

    # -- scenarios ------------------------------------------------------------------
    def _draw(self, k: int) -> Scenarios:
        if self.scenario_source is not None:
            return self.scenario_source(k, self.rng)
        c = self.config
        sc = generate_scenarios(k, self.rng, size=c.size, obstacles=c.obstacles, guarantee_path=True,
                                min_distance=c.min_distance)
        if c.max_distance > 0:
            sc = cap_distance(sc, c.max_distance, c.min_distance, self.rng)
        return sc

    def reset(self, seed=None, scenarios: Scenarios | None = None):
        """Start B new episodes (from `scenarios` if given, else drawn); returns (obs, info)."""
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.reset_envs(np.arange(self.num_envs), scenarios)
        return self.observation(), {"action_mask": self.action_mask()}

    def reset_envs(self, index, scenarios: Scenarios | None = None) -> None:
        """Start new episodes in the slots `index` (int array), from `scenarios` or drawn."""
        index = np.asarray(index, dtype=np.int64).reshape(-1)
        if index.size == 0:
            return
        sc = scenarios if scenarios is not None else self._draw(index.size)
        if len(sc) != index.size:
            raise InputError(f"need {index.size} scenarios, got {len(sc)}")
        if sc.size != self.config.size:
            raise InputError(f"scenarios are {sc.size}^3 grids, the env is configured for {self.config.size}^3")
        self.occupancy[index] = sc.occupancy
        self.start[index] = sc.start
        self.target[index] = sc.target
        self.cell[index] = sc.start
        self.x[index] = rest_state(sc.start * self.config.cell_size)
        self.steps[index] = 0
        self.failures[index] = 0
        self.done[index] = False

    def set_curriculum(self, obstacles=None, w_max=None, max_distance=None) -> None:
        """Controlled environment / progressive learning knobs for episodes started from now on."""
        if max_distance is not None:
            self.config.max_distance = float(max_distance)
        if obstacles is not None:
            self.config.obstacles = obstacles if np.isscalar(obstacles) else tuple(int(v) for v in obstacles)
        if w_max is not None:
            if int(w_max) < 1:
                raise InputError(f"w_max must be >= 1, got {w_max}")
            self.config.w_max = int(w_max)

    # -- observation ----------------------------------------------------------------
    def observation(self) -> dict:
        """{'grid': (B, N, N, N) float32 §3.2.1 encoding, 'state': (B, 9) float32 [b, v, a]}
        with b relative to the target's centre when config.state_frame == 'target'."""
        state = self.x.copy()
        if self.config.state_frame == "target":
            state[:, 0:3] -= self.target * self.config.cell_size
        return {"grid": encode(self.occupancy, self.target, self.cell), "state": state.astype(np.float32)}

    def action_mask(self) -> np.ndarray:
        """(B, 26) bool legal moves: `uav.moves.safe_action_mask` (config.mask = 'safe', no
        corner cutting) or `uav.moves.action_mask` ('cells': destination in the grid and free)."""
        if self.config.mask == "safe" and len(self.cell) == 1:  # one cell: the rule's plain-Python form is faster
            mask = np.zeros((1, N_ACTIONS), dtype=bool)
            mask[0, [a for a, _ in legal_moves(self.occupancy[0], self.cell[0])]] = True
            return mask
        if self.config.mask == "safe":
            return safe_action_mask(self.occupancy, self.cell)
        return action_mask(self.occupancy, self.cell)

    # -- lower level ------------------------------------------------------------------
    def segments(self, x: np.ndarray, cells: np.ndarray):
        """Optimal segments from states x (M, 9) to cell centres `cells` (M, 3)."""
        return self.generator.generate(x, cells * self.config.cell_size)

    def _effort_terms(self, rows: np.ndarray):
        """Navigation-gain pieces for the scenarios `rows`: R_d (k, 26), excess cost (k, 26) N,
        e_max (k,), g (k,). Candidates outside the grid/obstacles are excluded from statistics."""
        c = self.config
        cells, x = self.cell[rows], self.x[rows]
        k = rows.size
        nb = cells[:, None, :] + ACTIONS[None]
        seg = self.segments(np.repeat(x, N_ACTIONS, axis=0), nb.reshape(-1, 3))
        excess = (thrust_cost(seg) - self.hover_cost).reshape(k, N_ACTIONS)
        legal = action_mask(self.occupancy[rows], cells)  # statistics over all free destinations
        legal_any = legal.any(axis=1, keepdims=True)
        legal = np.where(legal_any, legal, True)
        e_max = np.max(np.where(legal, excess, -np.inf), axis=1)
        e_max = np.maximum(e_max, 1e-9)
        r_e = -excess / e_max[:, None]
        r_d = truncated_gaussian_heading(heading_error(cells, self.target[rows]), np.deg2rad(c.sigma_deg),
                                         np.deg2rad(c.theta_max_deg))
        cnt = legal.sum(axis=1)

        def var(v):
            m = np.sum(np.where(legal, v, 0.0), axis=1) / cnt
            return np.sum(np.where(legal, (v - m[:, None]) ** 2, 0.0), axis=1) / cnt

        g = variance_minimizing_gain(var(r_d), var(r_e))
        return r_d, r_e, g

    # -- step -------------------------------------------------------------------------
    def step(self, actions):
        """Apply one action per scenario; returns (obs, reward, terminated, truncated, info).

        actions: (B,) ints in [0, 26). Scenarios already finished (done) are left untouched
        and get reward 0 (call `reset_envs` on them). info holds (B,) arrays: 'outcome'
        (module codes, RUNNING while going on), 'collided', 'reached', 'thrust_cost' (N, 0 for
        untouched slots), 'steps', 'failures', 'g' (navigation gain, 0 for 'thrust'), and
        'action_mask' (B, 26) for the new state.
        """
        c = self.config
        a = np.asarray(actions)
        if a.shape != (self.num_envs,) or not np.issubdtype(a.dtype, np.integer):
            raise InputError(f"actions must be {self.num_envs} integers, got shape {a.shape} dtype {a.dtype}")
        if np.any((a < 0) | (a >= N_ACTIONS)):
            raise InputError(f"actions must lie in [0, {N_ACTIONS})")
        b = self.num_envs
        live = np.flatnonzero(~self.done)
        reward = np.zeros(b)
        terminated = np.zeros(b, dtype=bool)
        truncated = np.zeros(b, dtype=bool)
        collided = np.zeros(b, dtype=bool)
        reached = np.zeros(b, dtype=bool)
        cost = np.zeros(b)
        gain = np.zeros(b)
        outcome = np.zeros(b, dtype=np.int64)
        if live.size:
            move = ACTIONS[a[live]]
            nxt = self.cell[live] + move
            seg = self.segments(self.x[live], nxt)
            cost_live = thrust_cost(seg)
            pos = dense_positions(seg, c.substeps)
            hit = trajectory_collides(self.occupancy[live], pos, cell_size=c.cell_size)
            arrive = ~hit & np.all(nxt == self.target[live], axis=1)
            r_p = np.where(hit, c.collide_reward, np.where(arrive, c.reach_reward, 0.0))
            if c.reward == "thrust":
                r_eff = -cost_live / self.hover_cost
            else:
                r_d, r_e, g = self._effort_terms(live)
                al = a[live]
                rows = np.arange(live.size)
                r_eff = -1.0 + g * r_d[rows, al] + (1.0 - g) * r_e[rows, al]
                gain[live] = g
            reward[live] = c.alpha * r_p + c.beta * r_eff
            cost[live] = cost_live
            collided[live] = hit
            reached[live] = arrive
            # fly the moves that did not collide; with 'terminate' collisions end the episode
            fly = live[~hit]
            self.cell[fly] = nxt[~hit]
            self.x[fly] = seg.final_states[~hit]
            self.steps[live] += 1
            self.failures[live[hit]] += 1
            if c.on_collision == "terminate":
                stop_on_hit = hit
            else:
                stop_on_hit = hit & (self.failures[live] > c.max_failures)
            term = arrive | stop_on_hit
            trunc = ~term & (self.steps[live] >= c.w_max)
            terminated[live], truncated[live] = term, trunc
            out = np.full(live.size, RUNNING)
            out[arrive] = np.where(self.failures[live[arrive]] > 0, RECOVERED, SUCCESS)
            out[stop_on_hit] = COLLISION
            out[trunc] = TIMEOUT
            outcome[live] = out
            self.done[live] = term | trunc
        info = {
            "outcome": outcome, "collided": collided, "reached": reached, "thrust_cost": cost,
            "steps": self.steps.copy(), "failures": self.failures.copy(), "g": gain,
            "action_mask": self.action_mask(),
        }
        return self.observation(), reward, terminated, truncated, info


try:  # gymnasium is a train-side dependency; the batched env works without it
    import gymnasium as _gymnasium

    _EnvBase = _gymnasium.Env
except ImportError:  # pragma: no cover
    _gymnasium = None
    _EnvBase = object


class PlannerEnv(_EnvBase):
    """Gymnasium form of the planner environment: one scenario (a `BatchedPlannerEnv` of B = 1).

    Observation space Dict(grid: Box(-10, 10, (N, N, N)), state: Box(-1e3, 1e3, (9,))), action
    space Discrete(26). `reset(seed=..., options={'scenario': Scenarios of length 1})` plays a
    given scenario; otherwise one is drawn from the seeded stream.
    """

    metadata = {"render_modes": []}

    def __init__(self, config: PlannerEnvConfig | None = None, generator: TrajectoryGenerator | None = None):
        if _gymnasium is None:  # pragma: no cover
            raise ImportError("PlannerEnv needs gymnasium (pip install gymnasium)")
        self.batch = BatchedPlannerEnv(1, config, generator=generator)
        n = self.batch.config.size
        spaces = _gymnasium.spaces
        self.observation_space = spaces.Dict({
            "grid": spaces.Box(low=-10.0, high=10.0, shape=(n, n, n), dtype=np.float32),
            "state": spaces.Box(low=-STATE_BOUND, high=STATE_BOUND, shape=(STATE_DIM,), dtype=np.float32),
        })
        self.action_space = spaces.Discrete(N_ACTIONS)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if seed is not None:
            self.batch.rng = np.random.default_rng(seed)
        scenario = (options or {}).get("scenario")
        self.batch.reset_envs(np.arange(1), scenario)
        obs = {k: v[0] for k, v in self.batch.observation().items()}
        return obs, {"action_mask": self.batch.action_mask()[0]}

    def step(self, action):
        if self.batch.done[0]:
            raise RuntimeError("step() called on a finished episode; call reset()")
        obs, r, term, trunc, info = self.batch.step(np.array([int(action)]))
        info1 = {k: v[0] for k, v in info.items()}
        return {k: v[0] for k, v in obs.items()}, float(r[0]), bool(term[0]), bool(trunc[0]), info1
