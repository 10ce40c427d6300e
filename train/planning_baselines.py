"""Classical planners on the same grids, flown by the same lower level (§3.5.2 comparison).

Owns: the baseline names (`BASELINES`: the planners below and the heading rule of `Q_RULES`),
26-connected A*, Theta* (any-angle), Lee's maze routing (BFS wavefront), D* Lite (its
initial plan: on a fully known static grid it never has to repair) and a Voronoi roadmap, all
on `uav.world` occupancy grids; `distance_field` (fewest moves to the target from every cell);
and `fly_paths`, which flies any planner's waypoints through
`uav.trajectory` (one 2 s segment per move, chained from the previous segment's final state)
with the same exact collision test and thrust cost as the DQN environment.
Must not: know about networks or torch; change the lower level.

Conventions
-----------
- A move joins 26-neighbour free cells without corner cutting (every cell of the move's
  bounding box free: `uav.moves`' safe rule, the rule of the DQN's action mask);
  its length is the Euclidean cell distance (1, sqrt 2, sqrt 3).
- Paths are lists of cells (k, 3) from start to target inclusive. A planner returns None when
  the target is unreachable. `plan` falls back to the corner-cutting graph (all free
  26-neighbours) when no corner-free path exists: some room worlds (Fig. 3.13) connect only
  through a diagonal gap; the lower level then decides whether that cut can be flown.
- Theta*'s any-angle legs are longer than one cell; `fly_paths` splits a leg of length L into
  ceil(L / sqrt 3) equal sub-moves (no longer than a one-cell diagonal, the move the lower level
  is tuned for), so every planner pays one 2 s segment per <= sqrt(3) m and the waypoint counts
  compare like with like. `path_vertices` keeps Theta*'s own turning points.
- Theta*'s line of sight uses the exact traversal of `uav.world.cells_visited` between cell
  centres counting every touched cell (touching=True: grazing an obstacle's edge or corner
  blocks the view), the any-angle analogue of "no corner cutting".
- Ties are broken deterministically (heap order by f, then g, then insertion counter).

pathfinding3d (a maintained library) implements A* and Theta* too; `astar(..., backend=
'pathfinding3d')` and `theta_star(..., backend='pathfinding3d')` use it, and the tests check our
implementations against it (same optimal A* cost on random small grids; the same straight
Theta* legs on open grids). Our own versions are the default: they are several times faster
(pathfinding3d builds a node object per cell for every query).
"""

from __future__ import annotations

import heapq
import math
import time
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from uav.errors import InputError
from uav.moves import legal_moves
from uav.trajectory import TrajectoryGenerator, dense_positions, rest_state, thrust_cost
from uav.world import ACTIONS, Scenarios, cells_visited, trajectory_collides

PLANNERS = ("astar", "theta", "maze", "dstar", "voronoi")
# The no-learning heading rule is a baseline too, but of the Q-value kind: its Q values are
# `uav.planner_policy.heading_q` (minus the angle between each move and the direction to the
# target) and train.eval_planner flies it with the DQN's rollout and decision rule (masked or raw),
# not as a plan. BASELINES lists every baseline name `edgeflight eval planner --planner` accepts.
Q_RULES = ("heading",)
BASELINES = PLANNERS[:1] + Q_RULES + PLANNERS[1:]
STEP_LEN = np.linalg.norm(ACTIONS.astype(float), axis=1)  # (26,) move lengths in cells
SQRT3 = math.sqrt(3.0)


def _free(occ: np.ndarray, c) -> bool:
    n = occ.shape[0]
    return all(0 <= v < n for v in c) and not occ[c[0], c[1], c[2]]


_STEP = tuple(float(d) for d in STEP_LEN)


def _neighbours(occ: np.ndarray, c):
    """(cell, length) of the 26-neighbours reachable without corner cutting (the move's whole
    bounding box free and inside the grid: `uav.moves`' safe rule, `legal_moves`)."""
    return [(nb, _STEP[a]) for a, nb in legal_moves(occ, c)]


def _neighbours_cut(occ: np.ndarray, c):
    """(cell, length) of all free 26-neighbours (corner cutting allowed: the fallback graph)."""
    return [(nb, _STEP[a]) for a, nb in legal_moves(occ, c, corner_cutting=True)]


def _nbrs(corner_cutting: bool):
    return _neighbours_cut if corner_cutting else _neighbours


def _dist(a, b) -> float:
    return math.sqrt((a[0] - b[0]) ** 2 + (a[1] - b[1]) ** 2 + (a[2] - b[2]) ** 2)


def _check(occ, start, target):
    occ = np.asarray(occ, dtype=bool)
    if occ.ndim != 3 or len(set(occ.shape)) != 1:
        raise InputError(f"occupancy must be one (N, N, N) grid, got shape {occ.shape}")
    s, t = tuple(int(v) for v in start), tuple(int(v) for v in target)
    for name, c in (("start", s), ("target", t)):
        if len(c) != 3 or not _free(occ, c):
            raise InputError(f"{name} {list(c)} is outside the grid or in an obstacle")
    return occ, s, t


def _trace(parent, t):
    path = [t]
    while parent[path[-1]] is not None:
        path.append(parent[path[-1]])
    return np.array(path[::-1], dtype=np.int64)


def path_length(path: np.ndarray) -> float:
    """Euclidean length (cells) of a cell path (k, 3)."""
    p = np.asarray(path, dtype=float)
    return float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1))) if len(p) > 1 else 0.0


def distance_field(occupancy, target, corner_cutting: bool = False) -> np.ndarray:
    """(N, N, N) int64 fewest moves from every cell to `target` (breadth-first over the legal
    moves, which are reversible: a move's box is the reverse move's), -1 where unreachable and
    on obstacles. corner_cutting=True counts on the plain rule's graph (every free 26-neighbour)."""
    occ, t, _ = _check(occupancy, target, target)
    dist = np.full(occ.shape, -1, dtype=np.int64)
    dist[t] = 0
    front = [t]
    while front:
        nxt = []
        for c in front:
            for _, nb in legal_moves(occ, c, corner_cutting=corner_cutting):
                if dist[nb] < 0:
                    dist[nb] = dist[c] + 1
                    nxt.append(nb)
        front = nxt
    return dist


# --- A* ---------------------------------------------------------------------------------
def astar(occupancy, start, target, backend: str = "own", corner_cutting: bool = False):
    """Shortest 26-connected path (Euclidean move lengths, Euclidean heuristic), or None."""
    occ, s, t = _check(occupancy, start, target)
    if backend == "pathfinding3d":
        return _pf3d(occ, s, t, theta=False)
    if backend != "own":
        raise InputError(f"unknown backend {backend!r}; choose 'own' or 'pathfinding3d'")
    g = {s: 0.0}
    parent = {s: None}
    heap = [(_dist(s, t), 0.0, 0, s)]
    closed = set()
    count = 1
    while heap:
        _, gc, _, c = heapq.heappop(heap)
        if c in closed:
            continue
        if c == t:
            return _trace(parent, t)
        closed.add(c)
        for nb, d in _nbrs(corner_cutting)(occ, c):
            ng = gc + d
            if ng < g.get(nb, math.inf) - 1e-12:
                g[nb], parent[nb] = ng, c
                heapq.heappush(heap, (ng + _dist(nb, t), ng, count, nb))
                count += 1
    return None


def line_of_sight(occ: np.ndarray, a, b, touching: bool = True) -> bool:
    """The straight segment between cell centres a and b touches (touching=True) or enters
    (touching=False) no obstacle cell."""
    cells = cells_visited(np.array([a, b], dtype=float), touching=touching)
    n = occ.shape[0]
    if np.any((cells < 0) | (cells >= n)):
        return False
    return not occ[cells[:, 0], cells[:, 1], cells[:, 2]].any()


# --- Theta* -----------------------------------------------------------------------------
def theta_star(occupancy, start, target, backend: str = "own", corner_cutting: bool = False):
    """Any-angle path (Theta*: a node's parent may be any visible ancestor), or None.

    Returns the turning points only (consecutive vertices need not be neighbours)."""
    occ, s, t = _check(occupancy, start, target)
    if backend == "pathfinding3d":
        return _pf3d(occ, s, t, theta=True)
    if backend != "own":
        raise InputError(f"unknown backend {backend!r}; choose 'own' or 'pathfinding3d'")
    g = {s: 0.0}
    parent = {s: None}
    heap = [(_dist(s, t), 0.0, 0, s)]
    closed = set()
    count = 1
    while heap:
        _, gc, _, c = heapq.heappop(heap)
        if c in closed:
            continue
        if c == t:
            return _trace(parent, t)
        closed.add(c)
        pc = parent[c]
        for nb, d in _nbrs(corner_cutting)(occ, c):
            if nb in closed:
                continue
            if pc is not None and line_of_sight(occ, pc, nb, touching=not corner_cutting):
                cand_parent, ng = pc, g[pc] + _dist(pc, nb)
            else:
                cand_parent, ng = c, gc + d
            if ng < g.get(nb, math.inf) - 1e-12:
                g[nb], parent[nb] = ng, cand_parent
                heapq.heappush(heap, (ng + _dist(nb, t), ng, count, nb))
                count += 1
    return None


def _pf3d(occ, s, t, theta: bool):
    from pathfinding3d.core.diagonal_movement import DiagonalMovement
    from pathfinding3d.core.grid import Grid
    from pathfinding3d.finder.a_star import AStarFinder
    from pathfinding3d.finder.theta_star import ThetaStarFinder

    grid = Grid(matrix=(~occ).astype(np.int64))  # pathfinding3d: values >= 1 are walkable
    # only_when_no_obstacle = every cell of the diagonal's box walkable: our no-corner-cutting rule.
    # (pathfinding3d's Theta* forces diagonal movement 'always' and its own line-of-sight test,
    # so it may cut corners that ours refuses.)
    finder = ThetaStarFinder() if theta else AStarFinder(diagonal_movement=DiagonalMovement.only_when_no_obstacle)
    path, _ = finder.find_path(grid.node(*s), grid.node(*t), grid)
    if not path:
        return None
    return np.array([(p.x, p.y, p.z) for p in path], dtype=np.int64)


# --- Lee's maze routing -----------------------------------------------------------------
def maze_route(occupancy, start, target, corner_cutting: bool = False):
    """Lee's algorithm: BFS wavefront from the start (unit cost per move), then backtrace from
    the target along strictly decreasing wave numbers. Fewest moves; among equal-move paths
    the backtrace prefers the shortest move (axis before diagonal), deterministic order."""
    occ, s, t = _check(occupancy, start, target)
    n = occ.shape[0]
    wave = np.full(occ.shape, -1, dtype=np.int64)
    wave[s] = 0
    frontier = [s]
    k = 0
    while frontier and wave[t] < 0:
        k += 1
        nxt = []
        for c in frontier:
            for nb, _ in _nbrs(corner_cutting)(occ, c):
                if wave[nb] < 0:
                    wave[nb] = k
                    nxt.append(nb)
        frontier = nxt
    if wave[t] < 0:
        return None
    order = np.argsort(STEP_LEN, kind="stable")
    path = [t]
    while path[-1] != s:
        c = path[-1]
        for a in ACTIONS[order]:
            nb = (c[0] + a[0], c[1] + a[1], c[2] + a[2])
            if all(0 <= v < n for v in nb) and wave[nb] == wave[c] - 1:
                path.append(tuple(int(v) for v in nb))
                break
    return np.array(path[::-1], dtype=np.int64)


# --- D* Lite ----------------------------------------------------------------------------
def dstar_lite(occupancy, start, target, corner_cutting: bool = False):
    """D* Lite (Koenig & Likhachev 2002) on the known grid: ComputeShortestPath from the goal,
    then the path follows argmin (c + g) from the start. The map never changes here, so no
    edge update (the incremental part) is triggered; the result is an optimal 26-connected path."""
    occ, s, t = _check(occupancy, start, target)
    g: dict = {}
    rhs = {t: 0.0}
    km = 0.0

    def key(u):
        m = min(g.get(u, math.inf), rhs.get(u, math.inf))
        return (m + _dist(s, u) + km, m)

    heap = [(key(t), 0, t)]
    open_keys = {t: key(t)}
    count = 1

    def update(u):
        nonlocal count
        if u != t:
            rhs[u] = min((d + g.get(v, math.inf) for v, d in _nbrs(corner_cutting)(occ, u)), default=math.inf)
        open_keys.pop(u, None)
        if g.get(u, math.inf) != rhs.get(u, math.inf):
            k = key(u)
            open_keys[u] = k
            heapq.heappush(heap, (k, count, u))
            count += 1

    while heap:
        k_old, _, u = heap[0]
        if open_keys.get(u) != k_old:  # stale entry
            heapq.heappop(heap)
            continue
        if not (k_old < key(s) or rhs.get(s, math.inf) != g.get(s, math.inf)):
            break
        heapq.heappop(heap)
        del open_keys[u]
        k_new = key(u)
        if k_old < k_new:
            open_keys[u] = k_new
            heapq.heappush(heap, (k_new, count, u))
            count += 1
        elif g.get(u, math.inf) > rhs.get(u, math.inf):
            g[u] = rhs[u]
            for v, _ in _nbrs(corner_cutting)(occ, u):
                update(v)
        else:
            g[u] = math.inf
            update(u)
            for v, _ in _nbrs(corner_cutting)(occ, u):
                update(v)
    if not math.isfinite(g.get(s, math.inf)):
        return None
    path = [s]
    while path[-1] != t:
        c = path[-1]
        best = min(_nbrs(corner_cutting)(occ, c), key=lambda vd: (vd[1] + g.get(vd[0], math.inf), vd[1]))
        if not math.isfinite(best[1] + g.get(best[0], math.inf)) or len(path) > occ.size:
            return None
        path.append(best[0])
    return np.array(path, dtype=np.int64)


# --- Voronoi roadmap --------------------------------------------------------------------
def voronoi_cells(occupancy) -> np.ndarray:
    """(N, N, N) bool: free cells on the generalized Voronoi diagram of the obstacles.

    Obstacles are the 26-connected obstacle components plus the six grid faces (as outer walls);
    each free cell takes the label of its nearest obstacle (exact Euclidean distance transform);
    a free cell lies on the diagram when a 26-neighbour free cell has another nearest label.
    """
    occ = np.asarray(occupancy, dtype=bool)
    n = occ.shape[0]
    padded = np.ones((n + 2,) * 3, dtype=bool)
    padded[1:-1, 1:-1, 1:-1] = occ
    labels, _ = ndimage.label(padded[1:-1, 1:-1, 1:-1], structure=np.ones((3, 3, 3)))
    full = np.zeros(padded.shape, dtype=np.int64)
    full[1:-1, 1:-1, 1:-1] = labels
    base = labels.max() + 1
    # the six faces of the padding shell are six distinct walls
    full[0, :, :], full[-1, :, :] = base, base + 1
    full[:, 0, :], full[:, -1, :] = base + 2, base + 3
    full[:, :, 0], full[:, :, -1] = base + 4, base + 5
    _, idx = ndimage.distance_transform_edt(~padded, return_indices=True)
    nearest = full[idx[0], idx[1], idx[2]][1:-1, 1:-1, 1:-1]
    on = np.zeros_like(occ)
    free = ~occ
    for a in ACTIONS:
        sl_src = tuple(slice(max(0, -d), n - max(0, d)) for d in a)
        sl_dst = tuple(slice(max(0, d), n - max(0, -d)) for d in a)
        differs = (nearest[sl_src] != nearest[sl_dst]) & free[sl_src] & free[sl_dst]
        on[sl_src] |= differs
    return on & free


def _astar_on(occ, allowed, s, t, corner_cutting=False):
    """A* restricted to `allowed` cells (s and t always allowed)."""
    blocked = occ | ~allowed
    blocked[s] = blocked[t] = False
    return astar(blocked, s, t, corner_cutting=corner_cutting)


def _bfs_to_set(occ, s, targets_mask, corner_cutting=False):
    """Shortest (fewest-move, then deterministic) free path from s to the nearest cell of the set."""
    if targets_mask[s]:
        return np.array([s], dtype=np.int64)
    parent = {s: None}
    frontier = [s]
    while frontier:
        nxt = []
        for c in frontier:
            for nb, _ in _nbrs(corner_cutting)(occ, c):
                if nb not in parent:
                    parent[nb] = c
                    if targets_mask[nb]:
                        return _trace(parent, nb)
                    nxt.append(nb)
        frontier = nxt
    return None


def voronoi_roadmap(occupancy, start, target, corner_cutting: bool = False):
    """Roadmap planner: start -> nearest Voronoi cell -> along the diagram (A* restricted to it)
    -> nearest Voronoi cell of the target -> target. Falls back to plain A* when the diagram does
    not connect the two entry points (then the result is the A* path)."""
    occ, s, t = _check(occupancy, start, target)
    vor = voronoi_cells(occ)
    cc = corner_cutting
    if not vor.any():
        return astar(occ, s, t, corner_cutting=cc)
    a = _bfs_to_set(occ, s, vor, cc)
    b = _bfs_to_set(occ, t, vor, cc)
    if a is None or b is None:
        return astar(occ, s, t, corner_cutting=cc)
    mid = _astar_on(occ, vor, tuple(a[-1]), tuple(b[-1]), cc)
    if mid is None:
        return astar(occ, s, t, corner_cutting=cc)
    path = np.concatenate([a, mid[1:], b[::-1][1:]])
    # the walk can revisit cells where the entry legs overlap the diagram: cut loops
    out, seen = [], {}
    for c in map(tuple, path):
        if c in seen:
            out = out[:seen[c] + 1]
            seen = {cc: i for i, cc in enumerate(out)}
        else:
            seen[c] = len(out)
            out.append(c)
    return np.array(out, dtype=np.int64)


_PLANNER_FUNCS = {"astar": astar, "theta": theta_star, "maze": maze_route, "dstar": dstar_lite,
                  "voronoi": voronoi_roadmap}


def plan(name: str, occupancy, start, target, fallback: bool = True):
    """Dispatch by planner name (PLANNERS). Without a corner-free path and with `fallback`, plan
    again with corner cutting allowed (some room worlds connect only through a diagonal gap);
    the lower level then decides whether the cut is flyable."""
    if name not in _PLANNER_FUNCS:
        raise InputError(f"unknown planner {name!r}; choose one of {', '.join(PLANNERS)}")
    path = _PLANNER_FUNCS[name](occupancy, start, target)
    if path is None and fallback:
        path = _PLANNER_FUNCS[name](occupancy, start, target, corner_cutting=True)
    return path


# --- flying waypoints through the lower level ------------------------------------------------
def densify(path: np.ndarray, max_move: float = SQRT3) -> np.ndarray:
    """Split legs longer than max_move (cells) into equal sub-moves; (k, 3) float positions."""
    p = np.asarray(path, dtype=float)
    out = [p[0]]
    for a, b in zip(p[:-1], p[1:]):
        m = max(1, int(math.ceil(np.linalg.norm(b - a) / max_move - 1e-9)))
        for j in range(1, m + 1):
            out.append(a + (b - a) * j / m)
    return np.array(out)


@dataclass
class FlightResult:
    """Per scenario: reached (bool), collided (bool), waypoints (moves flown, int), thrust_cost (N)."""

    reached: np.ndarray
    collided: np.ndarray
    waypoints: np.ndarray
    thrust_cost: np.ndarray


def fly_paths(occupancy: np.ndarray, paths: list, generator: TrajectoryGenerator | None = None,
              cell_size: float = 1.0, substeps: int = 4, w_max: int | None = None) -> FlightResult:
    """Fly each scenario's waypoints with the lower level, batched over scenarios per move index.

    occupancy (B, N, N, N); paths: B arrays (k_b, 3) of positions in cells from start to target
    (None = no plan: not reached). A scenario stops at its first colliding segment (collided)
    or after w_max moves (not reached). Same generator, collision test and thrust cost as the
    DQN environment.
    """
    gen = generator or TrajectoryGenerator()
    b = len(paths)
    dense = [densify(p) if p is not None else None for p in paths]
    lengths = np.array([len(p) - 1 if p is not None else 0 for p in dense])
    reached = np.array([p is not None for p in dense])
    collided = np.zeros(b, dtype=bool)
    flown = np.zeros(b, dtype=np.int64)
    cost = np.zeros(b)
    x = np.zeros((b, 9))
    for i, p in enumerate(dense):
        if p is not None:
            x[i] = rest_state(p[:1] * cell_size)[0]
    limit = int(lengths.max()) if b else 0
    if w_max is not None:
        limit = min(limit, int(w_max))
        reached &= lengths <= w_max
    for k in range(limit):
        rows = np.flatnonzero((lengths > k) & ~collided & (flown == k))
        if rows.size == 0:
            break
        goal = np.stack([dense[i][k + 1] for i in rows]) * cell_size
        seg = gen.generate(x[rows], goal)
        hit = trajectory_collides(occupancy[rows], dense_positions(seg, substeps), cell_size=cell_size)
        cost[rows] += thrust_cost(seg)
        flown[rows] += 1
        x[rows] = seg.final_states
        collided[rows[hit]] = True
    reached &= ~collided
    return FlightResult(reached, collided, flown, cost)


def plan_all(name: str, scenarios: Scenarios):
    """Plan every scenario; returns (paths list, planning time per scenario (s) array)."""
    paths, times = [], []
    for i in range(len(scenarios)):
        t0 = time.perf_counter()
        p = plan(name, scenarios.occupancy[i], scenarios.start[i], scenarios.target[i])
        times.append(time.perf_counter() - t0)
        paths.append(p)
    return paths, np.array(times)
