"""The mission of the ARM-side controller: the world, the waypoint planner and the desired trajectory.

Owns
- `WorldFrame`: where the planner's occupancy grid lies in the vehicle's local NED frame
  (the start cell stands above the vehicle's home, the grid's bottom face `floor_clearance`
  above the ground) and the precondition that the vehicle can climb to the start cell and
  land below the target;
- `DqnPlanner` (the int16 planner bundle through `export.golden`) and `AStarPlanner` (the
  classical fallback, used only when no planner bundle is given and then named as such in
  the metrics): both pick one neighbour cell per decision, the lower level
  (`uav.trajectory.TrajectoryGenerator`) turns each move into an optimal 2 s segment, and a
  move whose segment would enter an obstacle cell (`uav.world.trajectory_collides`) is
  rejected before it is flown;
- `DesiredTrajectory`: the chained segments (takeoff climb, then the planned moves) as
  position/velocity/acceleration/jerk at any time, exactly (jerk is constant over each 0.1 s
  step of the lower level), and the `ReferenceSample` (desired attitude and body rate by
  `uav.references.differential_flatness`) that the trackers take.
Must not: talk MAVLink, control the vehicle, import torch or train.

The planner's decisions are `uav.planner_policy.ReinitPolicy`'s, the rule `train/eval_planner.py`
evaluates: greedy over the legal-move mask (`uav.moves.safe_action_mask`, no corner cutting);
after a rejected move (its segment would collide) or a move back to a cell already visited (a
loop, flown), a seeded random choice among the top-M legal moves that avoids the rejected
move (after a loop: the move that would undo it). Every decision counts towards W_max, and
more than `max_failures` rejected moves end the plan ('stuck', the evaluation's collision).
Input checks raise `uav.errors.InputError`.
"""

from __future__ import annotations

import heapq
import math
import time
from dataclasses import dataclass, field

import numpy as np

from uav.controllers import ReferenceSample
from uav.dynamics import QuadrotorParams
from uav.errors import InputError
from uav.moves import N_ACTIONS, legal_moves, safe_action_mask, safe_moves  # safe_moves: re-exported
from uav.planner_policy import ReinitPolicy
from uav.trajectory import TrajectoryGenerator, dense_positions, rest_state
from uav.world import ACTIONS, encode, trajectory_collides

__all__ = ["WorldFrame", "Plan", "DqnPlanner", "AStarPlanner", "DesiredTrajectory", "safe_moves", "load_planner"]

# ====================================================================== world frame
@dataclass
class WorldFrame:
    """An occupancy grid placed in the local NED frame.

    occupancy (N, N, N) bool ([i, j, k] along x, y, z; z down, k = N - 1 the lowest layer,
    `uav.world`), start and target (3,) cells, cell_size [m]. Grid coordinates g (cell
    (i, j, k) has its centre at (i, j, k) * cell_size) map to NED as ned = origin + g.
    """

    occupancy: np.ndarray
    start: np.ndarray
    target: np.ndarray
    cell_size: float = 1.0
    origin: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self):
        occ = np.asarray(self.occupancy)
        if occ.ndim != 3 or len(set(occ.shape)) != 1 or occ.shape[0] < 2:
            raise InputError(f"occupancy must be an (N, N, N) grid with N >= 2, got shape {occ.shape}")
        self.occupancy = occ.astype(bool)
        n = self.size
        for name in ("start", "target"):
            c = np.asarray(getattr(self, name))
            if c.shape != (3,) or not np.issubdtype(c.dtype, np.integer):
                raise InputError(f"{name} must be 3 integer cell indices, got {getattr(self, name)!r}")
            if np.any(c < 0) or np.any(c >= n):
                raise InputError(f"{name} cell {c.tolist()} is outside the {n}^3 grid")
            if self.occupancy[tuple(c)]:
                raise InputError(f"{name} cell {c.tolist()} is an obstacle")
            setattr(self, name, c.astype(np.int64))
        if np.array_equal(self.start, self.target):
            raise InputError("start and target are the same cell")
        if not (math.isfinite(self.cell_size) and self.cell_size > 0):
            raise InputError(f"cell size must be a positive number of metres, got {self.cell_size!r}")
        self.origin = np.asarray(self.origin, dtype=float)

    @property
    def size(self) -> int:
        return self.occupancy.shape[0]

    def placed(self, home_ned, floor_clearance: float = 0.5) -> WorldFrame:
        """This world with the start cell above `home_ned` (3,) [m] (the vehicle on the ground)
        and the grid's bottom face `floor_clearance` [m] above the ground there."""
        if not (math.isfinite(floor_clearance) and floor_clearance >= 0):
            raise InputError(f"floor clearance must be >= 0 m, got {floor_clearance!r}")
        home = np.asarray(home_ned, dtype=float)
        c = self.cell_size
        origin = np.array([home[0] - self.start[0] * c, home[1] - self.start[1] * c,
                           home[2] - floor_clearance - (self.size - 0.5) * c])
        return WorldFrame(self.occupancy, self.start, self.target, c, origin)

    def to_ned(self, grid_positions) -> np.ndarray:
        return np.asarray(grid_positions, dtype=float) + self.origin

    def to_grid(self, ned_positions) -> np.ndarray:
        return np.asarray(ned_positions, dtype=float) - self.origin

    def cell_centre_ned(self, cell) -> np.ndarray:
        return self.to_ned(np.asarray(cell, dtype=float) * self.cell_size)

    def column_blocked(self, cell) -> bool:
        """True when an obstacle lies in the grid column below `cell` (the vertical climb
        from the ground to the start cell, or the landing below the target, would hit it)."""
        i, j, k = (int(v) for v in cell)
        return bool(self.occupancy[i, j, k + 1:].any())

    def check_flyable(self) -> None:
        """InputError when the vehicle cannot climb to the start cell or land below the target."""
        if self.column_blocked(self.start):
            raise InputError(f"an obstacle lies below the start cell {self.start.tolist()}: "
                             f"the vehicle cannot climb to it")
        if self.column_blocked(self.target):
            raise InputError(f"an obstacle lies below the target cell {self.target.tolist()}: the vehicle cannot land")

    def obstacle_clearance(self, ned_positions) -> np.ndarray:
        """(T,) distance [m] from each NED point to the nearest obstacle cell's box (0 inside
        one; inf without obstacles)."""
        g = self.to_grid(np.asarray(ned_positions, dtype=float).reshape(-1, 3))
        cells = np.argwhere(self.occupancy).astype(float) * self.cell_size
        if cells.size == 0:
            return np.full(g.shape[0], np.inf)
        half = 0.5 * self.cell_size
        out = np.full(g.shape[0], np.inf)
        for lo in range(0, cells.shape[0], 256):  # chunks keep (T, 256, 3) small
            d = np.maximum(np.abs(g[:, None, :] - cells[None, lo:lo + 256, :]) - half, 0.0)
            out = np.minimum(out, np.linalg.norm(d, axis=2).min(axis=1))
        return out

    def obstacle_cells_entered(self, ned_positions) -> np.ndarray:
        """(M, 3) obstacle cells that the polyline through the NED points passes (exact
        traversal, `uav.world.cells_visited`); points outside the grid are not obstacles."""
        from uav.world import cells_visited

        p = np.asarray(ned_positions, dtype=float).reshape(-1, 3)
        if p.shape[0] == 0:
            return np.zeros((0, 3), dtype=np.int64)
        cells = cells_visited(self.to_grid(p), self.cell_size)
        n = self.size
        inside = np.all((cells >= 0) & (cells < n), axis=1)
        cells = cells[inside]
        return cells[self.occupancy[cells[:, 0], cells[:, 1], cells[:, 2]]]


# ====================================================================== planners
@dataclass
class Plan:
    """A planner's result: cells (W + 1, 3) from start to the last cell reached, the segments
    flown between them (grid coordinates), the outcome ('reached', 'timeout': W_max decisions,
    'stuck': more than max_failures moves rejected), decisions made, moves rejected by the
    collision test (not flown), loops (moves flown back to a visited cell) and per-decision
    times [ms]."""

    planner: str
    cells: np.ndarray
    segments: list
    outcome: str
    decisions: int
    rejected_collisions: int
    loops: int
    decision_ms: list
    notes: list = field(default_factory=list)

    @property
    def reached(self) -> bool:
        return self.outcome == "reached"

    @property
    def waypoints(self) -> int:
        return len(self.cells) - 1


class _MovePlanner:
    """The shared rollout: one move per decision (`uav.planner_policy.ReinitPolicy`), each
    checked by the lower level before it is flown."""

    name = "planner"

    def __init__(self, generator: TrajectoryGenerator | None = None, w_max: int = 100, top_m: int = 3,
                 seed: int = 0, substeps: int = 4, max_failures: int = 5):
        if int(w_max) < 1 or int(top_m) < 1 or int(max_failures) < 0:
            raise InputError("w_max and top_m must be >= 1, max_failures >= 0")
        self.generator = generator or TrajectoryGenerator()
        self.w_max, self.top_m, self.substeps = int(w_max), int(top_m), int(substeps)
        self.max_failures = int(max_failures)
        self.seed = seed

    def scores(self, world: WorldFrame, cell: np.ndarray, x: np.ndarray) -> np.ndarray:
        """(26,) preference of each move (higher is better)."""
        raise NotImplementedError

    def plan(self, world: WorldFrame) -> Plan:
        occ, c = world.occupancy, world.cell_size
        cell = world.start.copy()
        x = rest_state(cell[None] * c)[0]
        cells, segments, times = [cell.copy()], [], []
        policy = ReinitPolicy(cell[None], world.size, self.top_m, np.random.default_rng(self.seed))
        loops = collisions = decisions = 0
        outcome = "timeout"
        while decisions < self.w_max:
            mask = safe_action_mask(occ[None], cell[None])
            t0 = time.perf_counter()
            q = self.scores(world, cell, x)
            times.append(1e3 * (time.perf_counter() - t0))
            action = int(policy.decide(np.asarray(q, dtype=float)[None], mask)[0])
            decisions += 1
            before, nxt = cell, cell + ACTIONS[action]
            seg = self.generator.generate(x[None], nxt[None] * c)
            collided = bool(trajectory_collides(occ[None], dense_positions(seg, self.substeps), cell_size=c)[0])
            if collided:  # rejected before it is flown
                collisions += 1
            else:
                x = seg.final_states[0]
                cell = nxt
                cells.append(cell.copy())
                segments.append(seg)
            reached = not collided and np.array_equal(cell, world.target)
            stuck = collisions > self.max_failures
            going_on = not (reached or stuck or decisions >= self.w_max)
            loops += int(policy.observe(np.array([action]), before[None], cell[None], np.array([collided]),
                                        np.array([going_on]))[0])
            if reached or stuck:
                outcome = "reached" if reached else "stuck"
                break
        return Plan(self.name, np.array(cells), segments, outcome, decisions, collisions, loops, times)


class DqnPlanner(_MovePlanner):
    """The DQN waypoint planner from an int16 bundle (`export.golden.GoldenModel`).

    The bundle takes `grid` (1, N, N, N), the §3.2.1 encoding with the UAV at its cell, and
    `state` (9,) = [b, v, a] of the planner's own model of the vehicle (the lower level's
    state at the end of the last move), b relative to the target cell's centre when
    state_frame = 'target' (training's default) or absolute grid coordinates for 'world';
    it returns `q` (26,) in `uav.world.ACTIONS` order.
    """

    name = "dqn"

    def __init__(self, model, state_frame: str = "target", **kw):
        super().__init__(**kw)
        if state_frame not in ("target", "world"):
            raise InputError(f"planner state frame must be 'target' or 'world', got {state_frame!r}")
        self.model = model
        self.state_frame = state_frame
        shapes = model.shapes
        if set(model.input_names) != {"grid", "state"} or tuple(shapes["state"]) != (9,):
            raise InputError(f"planner bundle must take inputs grid and state (9,), got {model.input_names}")
        grid = tuple(shapes["grid"])
        if len(grid) != 4 or grid[0] != 1 or len(set(grid[1:])) != 1:
            raise InputError(f"planner bundle grid input must be (1, N, N, N), got {grid}")
        self.grid_size = grid[1]
        out = model.output_names[0]
        if int(np.prod(model.shapes[out])) != N_ACTIONS:
            raise InputError(f"planner bundle must output {N_ACTIONS} Q values, got shape {model.shapes[out]}")
        self.output = out

    def plan(self, world: WorldFrame) -> Plan:
        if world.size != self.grid_size:
            raise InputError(f"the planner bundle plans on {self.grid_size}^3 grids, the world is {world.size}^3")
        return super().plan(world)

    def scores(self, world, cell, x):
        grid = encode(world.occupancy[None], world.target[None], cell[None])[:, None]
        state = np.array(x, dtype=float)
        if self.state_frame == "target":
            state[0:3] -= world.target * world.cell_size
        q = self.model.predict({"grid": grid, "state": state[None].astype(np.float32).astype(float)})[self.output]
        return np.asarray(q, dtype=float).reshape(-1)


class AStarPlanner(_MovePlanner):
    """Classical fallback: A* over the legal-move graph (26-connected, no corner cutting,
    edge cost = move length), then flown move by move like the DQN's choices."""

    name = "astar"

    def plan(self, world: WorldFrame) -> Plan:
        self._path = self._astar(world)
        plan = super().plan(world)
        if self._path is None:
            plan.notes.append("A*: no path from start to target")
        return plan

    def _astar(self, world):
        occ, start, goal = world.occupancy, tuple(world.start), tuple(world.target)
        lengths = np.linalg.norm(ACTIONS, axis=1)
        dist = {start: 0.0}
        parent = {start: None}
        heap = [(0.0, start)]
        g_target = np.asarray(goal, dtype=float)
        while heap:
            _, cur = heapq.heappop(heap)
            if cur == goal:
                path = [cur]
                while parent[path[-1]] is not None:
                    path.append(parent[path[-1]])
                return path[::-1]
            for a, nb in legal_moves(occ, cur):
                d = dist[cur] + lengths[a]
                if d < dist.get(nb, math.inf) - 1e-12:
                    dist[nb] = d
                    parent[nb] = cur
                    heapq.heappush(heap, (d + float(np.linalg.norm(g_target - nb)), nb))
        return None

    def scores(self, world, cell, x):
        q = np.zeros(N_ACTIONS)
        if self._path is None:
            return q
        here = tuple(int(v) for v in cell)
        if here in self._path:
            i = self._path.index(here)
            if i + 1 < len(self._path):
                move = np.asarray(self._path[i + 1]) - cell
                q[int(np.flatnonzero(np.all(ACTIONS == move, axis=1))[0])] = 1.0
        return q


def load_planner(path, **kw) -> DqnPlanner:
    """A DqnPlanner from a `.ef16` planner bundle (InputError if it is not one)."""
    from export.golden import GoldenModel

    model = GoldenModel.load(path)
    if model.bundle.kind != "planner_dqn":
        raise InputError(f"{path}: a {model.bundle.kind!r} bundle, not a planner (planner_dqn)")
    meta = model.bundle.meta or {}
    frame = kw.pop("state_frame", None) or _meta_state_frame(meta)
    return DqnPlanner(model, state_frame=frame, **kw)


def _meta_state_frame(meta: dict) -> str:
    for key in ("source_config", "checkpoint_meta"):
        value = (meta.get(key) or {}).get("state_frame")
        if value in ("target", "world"):
            return value
    return "target"


# ====================================================================== desired trajectory
class DesiredTrajectory:
    """Chained lower-level segments as one desired trajectory in NED (exact in-step values).

    steps: (M + 1, 9) states [p, v, a] at t_i = i h and jerks (M, 3) held over each step.
    Before 0 and after the end the trajectory holds its first / last position at rest.
    phase_ends: sim-relative times [s] where named parts end (e.g. {'takeoff': 6.0}).
    """

    def __init__(self, states: np.ndarray, jerks: np.ndarray, h: float, yaw: float = 0.0,
                 phase_ends: dict | None = None, params: QuadrotorParams | None = None):
        self.states = np.asarray(states, dtype=float)
        self.jerks = np.asarray(jerks, dtype=float)
        if self.states.ndim != 2 or self.states.shape[1] != 9 or self.jerks.shape != (self.states.shape[0] - 1, 3):
            raise InputError("desired trajectory needs states (M + 1, 9) and jerks (M, 3)")
        self.h = float(h)
        self.yaw = float(yaw)
        self.phase_ends = dict(phase_ends or {})
        self.params = params or QuadrotorParams()

    @property
    def duration(self) -> float:
        return self.h * self.jerks.shape[0]

    @classmethod
    def from_segments(cls, segments, offset=None, **kw) -> DesiredTrajectory:
        """Concatenate batch-1 `uav.trajectory.Segment`s (each starts where the last ended),
        shifting positions by `offset` (3,) [m] (grid -> NED)."""
        if not segments:
            raise InputError("need at least one segment")
        states = [s.states[0, :-1] for s in segments] + [segments[-1].states[0, -1:]]
        states = np.concatenate(states).copy()
        if offset is not None:
            states[:, 0:3] += np.asarray(offset, dtype=float)
        jerks = np.concatenate([s.jerks[0] for s in segments])
        return cls(states, jerks, segments[0].h, **kw)

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(pos, vel, acc, jerk) (3,) each [m, m/s, m/s^2, m/s^3] at time t [s]."""
        m = self.jerks.shape[0]
        if t <= 0.0:
            s = self.states[0]
            return s[0:3].copy(), np.zeros(3), np.zeros(3), np.zeros(3)
        if t >= self.duration:
            s = self.states[-1]
            return s[0:3].copy(), np.zeros(3), np.zeros(3), np.zeros(3)
        i = min(int(t / self.h), m - 1)
        tau = t - i * self.h
        b, v, a = self.states[i, 0:3], self.states[i, 3:6], self.states[i, 6:9]
        j = self.jerks[i]
        pos = b + v * tau + a * (tau * tau / 2.0) + j * (tau**3 / 6.0)
        vel = v + a * tau + j * (tau * tau / 2.0)
        acc = a + j * tau
        return pos, vel, acc, j.copy()

    def positions(self, substeps: int = 4) -> np.ndarray:
        """Dense positions (for plots and collision checks)."""
        t = np.linspace(0.0, self.duration, self.jerks.shape[0] * substeps + 1)
        return np.array([self.sample(float(x))[0] for x in t])

    def reference(self, t: float, hold=None) -> ReferenceSample:
        """The trackers' `ReferenceSample` (batch 1) at time t; hold (3,) [m]: hover there instead."""
        if hold is not None:
            pos, vel, acc, jerk = np.asarray(hold, dtype=float), np.zeros(3), np.zeros(3), np.zeros(3)
        else:
            pos, vel, acc, jerk = self.sample(t)
        return reference_sample(pos, vel, acc, jerk, self.yaw, self.params.mass)


def reference_sample(pos, vel, acc, jerk, yaw: float, mass: float) -> ReferenceSample:
    """A batch-1 `ReferenceSample` with the flat attitude of (acc, jerk, snap = 0, constant yaw)."""
    acc = [float(v) for v in acc]
    jerk = [float(v) for v in jerk]
    rotation, body_rate, body_acc, thrust = flat_attitude(acc, jerk, float(yaw), mass)
    zero = np.zeros(1)
    return ReferenceSample(np.asarray(pos, dtype=float).reshape(1, 3), np.asarray(vel, dtype=float).reshape(1, 3),
                           np.array([acc]), np.array([jerk]), np.zeros((1, 3)), np.array([float(yaw)]), zero,
                           zero.copy(), np.array([rotation]), np.array([body_rate]), np.array([body_acc]),
                           np.array([thrust]))


# --- the flat attitude of one vehicle in plain floats: `uav.references.differential_flatness`
# for snap = 0 and a constant yaw, ~50x faster than the batched numpy version at batch 1
# (numpy's per-call overhead dominates 3-vectors); tests compare the two.
def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _unit_d(w, w1, w2):
    rho = math.sqrt(_dot(w, w))
    n = tuple(x / rho for x in w)
    rho1 = _dot(n, w1)
    n1 = tuple((w1[i] - n[i] * rho1) / rho for i in range(3))
    rho2 = (_dot(w1, w1) + _dot(w, w2) - rho1 * rho1) / rho
    n2 = tuple((w2[i] - 2.0 * n1[i] * rho1 - n[i] * rho2) / rho for i in range(3))
    return n, n1, n2, rho


def flat_attitude(acc, jerk, yaw: float, mass: float):
    """(rotation 3x3 rows, body_rate (3,), body_acc (3,), thrust N) of a flat output with
    acceleration acc, jerk (3,) [m/s^2, m/s^3], snap 0, constant yaw [rad] (z down)."""
    from uav.constants import GRAVITY

    w = (-acc[0], -acc[1], GRAVITY - acc[2])
    if _dot(w, w) < 1e-12:
        raise ValueError("desired acceleration reaches free fall (g e3 - acc = 0): thrust and attitude undefined")
    zero = (0.0, 0.0, 0.0)
    b3, b3d, b3dd, rho = _unit_d(w, (-jerk[0], -jerk[1], -jerk[2]), zero)
    y_c = (-math.sin(yaw), math.cos(yaw), 0.0)
    v = _cross(y_c, b3)
    if _dot(v, v) < 1e-12:
        raise ValueError("desired thrust direction is horizontal along the yaw axis: yaw undefined")
    b1, b1d, b1dd, _ = _unit_d(v, _cross(y_c, b3d), _cross(y_c, b3dd))
    b2 = _cross(b3, b1)
    b2d = tuple(p + q for p, q in zip(_cross(b3d, b1), _cross(b3, b1d)))
    b2dd = tuple(p + 2.0 * q + r for p, q, r in zip(_cross(b3dd, b1), _cross(b3d, b1d), _cross(b3, b1dd)))
    rotation = [[b1[i], b2[i], b3[i]] for i in range(3)]
    cols, d1, d2 = (b1, b2, b3), (b1d, b2d, b3d), (b1dd, b2dd, b3dd)

    def vee_rt(d):  # vee(R^T D) with (R^T D)_ij = b_i . d_j, skew part as uav.so3.vee
        m = [[_dot(cols[i], d[j]) for j in range(3)] for i in range(3)]
        return [0.5 * (m[2][1] - m[1][2]), 0.5 * (m[0][2] - m[2][0]), 0.5 * (m[1][0] - m[0][1])]

    return rotation, vee_rt(d1), vee_rt(d2), mass * rho


def climb_segments(generator: TrajectoryGenerator, ground, top, step: float = 1.0) -> list:
    """Segments from rest at `ground` (3,) up to rest at `top` (3,) [m], moves of at most
    `step` [m] (the lower level's tolerance holds for one-cell moves)."""
    ground, top = np.asarray(ground, dtype=float), np.asarray(top, dtype=float)
    n = max(1, int(math.ceil(np.linalg.norm(top - ground) / step - 1e-9)))
    x = rest_state(ground[None])
    out = []
    for k in range(1, n + 1):
        seg = generator.generate(x, (ground + (top - ground) * k / n)[None])
        out.append(seg)
        x = seg.final_states
    return out


def mission_trajectory(world: WorldFrame, plan: Plan, home_ned, yaw: float,
                       generator: TrajectoryGenerator | None = None,
                       params: QuadrotorParams | None = None) -> DesiredTrajectory:
    """Takeoff climb from `home_ned` to the start cell, then the plan's moves regenerated by
    the lower level from the state the climb ends in (so the reference is continuous)."""
    gen = generator or TrajectoryGenerator()
    start_ned = world.cell_centre_ned(world.start)
    climb = climb_segments(gen, home_ned, start_ned, step=world.cell_size)
    segments = list(climb)
    x = climb[-1].final_states.copy()
    x[:, 0:3] = world.to_grid(x[:, 0:3])
    for cell in plan.cells[1:]:
        seg = gen.generate(x, cell[None] * world.cell_size)
        shifted = seg.states.copy()
        shifted[..., 0:3] = world.to_ned(shifted[..., 0:3])
        segments.append(type(seg)(shifted, seg.jerks, seg.h, seg.mass))
        x = seg.final_states
    takeoff_end = sum(s.jerks.shape[1] for s in climb) * gen.h
    traj = DesiredTrajectory.from_segments(segments, yaw=yaw, params=params,
                                           phase_ends={"takeoff": takeoff_end})
    traj.phase_ends["mission"] = traj.duration
    return traj
