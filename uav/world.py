"""Occupancy-grid worlds of the waypoint planner (§3.2.1) and the trajectory collision test.

Owns: the N x N x N grid convention, the state encoding of §3.2.1, the 26 neighbour actions
(which are legal is `uav.moves`), grid and cell input checks, seeded scenario generators
(random cells, boxes, the 'thesis' and 'dense' tiers, walls with doorways; the world families
built on them are `uav.world_families`), the 26-connected solvability check, the scenario file
format (.npz) and which cells a trajectory passes through (G(W_i, W_j) in eq. 3.3).
Input checks raise `uav.errors.InputError`.
Must not: plan, generate trajectories (that is `uav.trajectory`) or import anything but
numpy, scipy and `uav.errors`.

Grid convention
---------------
- A world is a boolean occupancy array ``(N, N, N)`` indexed ``[i, j, k]`` along the world
  axes ``(x, y, z)``; z points **down** like the rest of the project, so ``k = N - 1`` is the
  lowest layer (the floor in `room_world`). Batched arrays carry a leading axis B.
- Cell ``(i, j, k)`` has its centre at position ``(i, j, k) * cell_size`` (m) and covers the
  closed box centre +- 0.5 cell_size along each axis. The grid therefore spans
  ``[-0.5, N - 0.5] * cell_size`` per axis; waypoints are cell centres.
- A point exactly on a face between two cells is assigned to the cell on the + side
  (``floor(p / cell_size + 0.5)``).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from uav.errors import InputError

# --- state encoding of §3.2.1 ----------------------------------------------------------
OBSTACLE = -10.0  # value of an obstacle cell in the encoded grid
TARGET = 10.0  # value of the target cell
UAV = 1.0  # value of the cell the UAV occupies
FREE = 0.0  # value of a free cell

DEFAULT_SIZE = 10  # cells per axis (the dissertation's 10^3 grid)
DEFAULT_TOL = 1e-6  # cell units; path length inside a cell below which it is not "entered"

# The 26 neighbour actions: every offset in {-1, 0, 1}^3 except (0, 0, 0), in lexicographic
# order of (dx, dy, dz) with -1 < 0 < 1. Action a moves the UAV from cell c to c + ACTIONS[a].
# Index 0 is (-1, -1, -1), index 12 is (0, 0, -1), index 13 is (0, 0, 1), index 25 is (1, 1, 1).
ACTIONS = np.array(
    [(dx, dy, dz) for dx in (-1, 0, 1) for dy in (-1, 0, 1) for dz in (-1, 0, 1) if (dx, dy, dz) != (0, 0, 0)],
    dtype=np.int64,
)
ACTIONS.setflags(write=False)

# 26-connectivity of free cells, as a structuring element for scipy.ndimage.label.
CONNECTIVITY_26 = np.ones((3, 3, 3), dtype=bool)


# --- scenarios -------------------------------------------------------------------------
@dataclass
class Scenarios:
    """A batch of planning problems on N^3 grids.

    occupancy: (B, N, N, N) bool, True = obstacle cell.
    start:     (B, 3) int, the UAV's start cell (i, j, k).
    target:    (B, 3) int, the target cell.
    Indexing (int, slice, index array or bool mask) returns a `Scenarios` that keeps the batch
    axis (an int index gives a batch of one).
    """

    occupancy: np.ndarray
    start: np.ndarray
    target: np.ndarray

    def __post_init__(self):
        self.occupancy = np.asarray(self.occupancy, dtype=bool)
        self.start = np.asarray(self.start, dtype=np.int64)
        self.target = np.asarray(self.target, dtype=np.int64)
        occ = self.occupancy
        if occ.ndim != 4 or not (occ.shape[1] == occ.shape[2] == occ.shape[3]):
            raise InputError(f"occupancy must have shape (B, N, N, N), got {occ.shape}")
        for name, arr in (("start", self.start), ("target", self.target)):
            if arr.shape != (occ.shape[0], 3):
                raise InputError(f"{name} must have shape ({occ.shape[0]}, 3), got {arr.shape}")

    @property
    def size(self) -> int:
        """Cells per axis N."""
        return self.occupancy.shape[1]

    @property
    def distance(self) -> np.ndarray:
        """(B,) Euclidean start-target distance in cells (the planner's distance bins)."""
        return np.linalg.norm((self.target - self.start).astype(float), axis=-1)

    def __len__(self) -> int:
        return self.occupancy.shape[0]

    def __getitem__(self, index) -> Scenarios:
        if isinstance(index, (int, np.integer)):
            index = slice(int(index), int(index) + 1) if index != -1 else slice(-1, None)
        return Scenarios(self.occupancy[index], self.start[index], self.target[index])

    def encode(self, uav_cell: np.ndarray | None = None) -> np.ndarray:
        """(B, N, N, N) float32 grid encoding with the UAV at `uav_cell` (default: start)."""
        return encode(self.occupancy, self.target, self.start if uav_cell is None else uav_cell)

    @staticmethod
    def concatenate(parts) -> Scenarios:
        """Join several `Scenarios` of the same grid size along the batch axis."""
        parts = list(parts)
        return Scenarios(
            np.concatenate([p.occupancy for p in parts]),
            np.concatenate([p.start for p in parts]),
            np.concatenate([p.target for p in parts]),
        )


def check_cells(name: str, cells: np.ndarray, batch: int, size: int) -> np.ndarray:
    """`cells` as (batch, 3) int64 cell indices inside the size^3 grid (InputError otherwise)."""
    cells = np.asarray(cells)
    if cells.shape != (batch, 3):
        raise InputError(f"{name} must have shape ({batch}, 3), got {cells.shape}")
    if not np.issubdtype(cells.dtype, np.integer):
        raise InputError(f"{name} must be integer cell indices, got dtype {cells.dtype}")
    if np.any(cells < 0) or np.any(cells >= size):
        raise InputError(f"{name} has cells outside the {size}^3 grid")
    return cells.astype(np.int64)


def check_occupancy(occupancy: np.ndarray) -> np.ndarray:
    """`occupancy` as a (B, N, N, N) bool array (InputError for another shape)."""
    occ = np.asarray(occupancy)
    if occ.ndim != 4 or not (occ.shape[1] == occ.shape[2] == occ.shape[3]):
        raise InputError(f"occupancy must have shape (B, N, N, N), got {occ.shape}")
    return occ.astype(bool, copy=False)


def encode(occupancy: np.ndarray, target: np.ndarray, uav_cell: np.ndarray) -> np.ndarray:
    """Encode worlds as in §3.2.1: obstacle -10, target 10, UAV 1, free 0.

    occupancy (B, N, N, N) bool, target (B, 3) int, uav_cell (B, 3) int -> (B, N, N, N)
    float32. Written in the order obstacles, target, UAV, so a UAV standing on the target
    shows as 1 (the episode has ended there anyway).
    """
    occ = check_occupancy(occupancy)
    b, n = occ.shape[0], occ.shape[1]
    target = check_cells("target", target, b, n)
    uav_cell = check_cells("uav_cell", uav_cell, b, n)
    out = np.where(occ, np.float32(OBSTACLE), np.float32(FREE)).astype(np.float32)
    rows = np.arange(b)
    out[rows, target[:, 0], target[:, 1], target[:, 2]] = TARGET
    out[rows, uav_cell[:, 0], uav_cell[:, 1], uav_cell[:, 2]] = UAV
    return out


def component_labels(occupancy: np.ndarray) -> np.ndarray:
    """(B, N, N, N) int labels of the 26-connected free components (0 = obstacle).

    Labels are unique across the whole batch (one scipy.ndimage.label call with a structure
    that connects cells only inside one world).
    """
    occ = check_occupancy(occupancy)
    structure = np.zeros((3, 3, 3, 3), dtype=bool)
    structure[1] = CONNECTIVITY_26  # no connection along the batch axis
    labels, _ = ndimage.label(~occ, structure=structure)
    return labels


def is_solvable(occupancy: np.ndarray, start: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(B,) bool: start and target are free and in the same 26-connected free component."""
    occ = check_occupancy(occupancy)
    b, n = occ.shape[0], occ.shape[1]
    start = check_cells("start", start, b, n)
    target = check_cells("target", target, b, n)
    labels = component_labels(occ)
    rows = np.arange(b)
    ls = labels[rows, start[:, 0], start[:, 1], start[:, 2]]
    lt = labels[rows, target[:, 0], target[:, 1], target[:, 2]]
    return (ls > 0) & (ls == lt)


# --- generators ------------------------------------------------------------------------
def _draw_range(rng, spec, batch: int, name: str, integer: bool = True) -> np.ndarray:
    """A per-scenario value: a scalar (fixed) or a (lo, hi) range, inclusive for integers."""
    if np.ndim(spec) == 0:
        vals = np.full(batch, spec)
    else:
        if len(spec) != 2 or spec[0] > spec[1]:
            raise InputError(f"{name} must be a number or a (lo, hi) range with lo <= hi, got {spec}")
        lo, hi = spec
        vals = rng.integers(lo, hi, size=batch, endpoint=True) if integer else rng.uniform(lo, hi, size=batch)
    if np.any(vals < 0):
        raise InputError(f"{name} must be >= 0, got {spec}")
    return vals.astype(np.int64) if integer else vals.astype(float)


def _random_cells(rng, counts: np.ndarray, size: int) -> np.ndarray:
    """(B, N, N, N) bool with exactly counts[b] uniformly random occupied cells in world b."""
    n3 = size**3
    counts = np.asarray(counts, dtype=np.int64)
    if np.any(counts > n3):
        raise InputError(f"cannot place {counts.max()} obstacle cells in a {size}^3 grid")
    keys = rng.random((counts.size, n3))
    kmax = int(counts.max()) if counts.size else 0
    if kmax == 0:
        return np.zeros((counts.size, size, size, size), dtype=bool)
    # the counts[b] smallest keys of world b are its obstacle cells (keys are distinct a.s.)
    smallest = np.sort(np.partition(keys, kmax - 1, axis=1)[:, :kmax], axis=1)
    threshold = np.where(counts > 0, smallest[np.arange(counts.size), np.maximum(counts - 1, 0)], -1.0)
    return (keys <= threshold[:, None]).reshape(-1, size, size, size)


def _random_boxes(rng, counts: np.ndarray, size: int, box_size) -> np.ndarray:
    """(B, N, N, N) bool union of counts[b] random axis-aligned boxes per world."""
    b = counts.size
    m = int(counts.max()) if b else 0
    occ = np.zeros((b, size, size, size), dtype=bool)
    if m == 0:
        return occ
    lo, hi = (box_size, box_size) if np.ndim(box_size) == 0 else box_size
    if not (1 <= lo <= hi <= size):
        raise InputError(f"box_size must lie in [1, {size}], got {box_size}")
    sides = rng.integers(lo, hi, size=(b, m, 3), endpoint=True)
    corner = np.floor(rng.random((b, m, 3)) * (size - sides + 1)).astype(np.int64)
    idx = np.arange(size)
    # inside[b, m, axis, i]: cell index i along `axis` lies in box m of world b
    inside = (idx >= corner[..., None]) & (idx < (corner + sides)[..., None])
    inside &= (np.arange(m)[None, :] < counts[:, None])[..., None, None]
    boxes = inside[:, :, 0, :, None, None] & inside[:, :, 1, None, :, None] & inside[:, :, 2, None, None, :]
    return boxes.any(axis=1)


def _random_free_cell(rng, allowed: np.ndarray):
    """One uniformly random True cell per world of `allowed` (B, N^3) -> (flat idx, any)."""
    keys = np.where(allowed, rng.random(allowed.shape), 2.0)
    idx = np.argmin(keys, axis=1)
    return idx, allowed.any(axis=1)


def _place_endpoints(rng, make_occupancy, batch: int, size: int, guarantee_path: bool,
                     min_distance: float, pair_tries: int = 20, grid_tries: int = 50) -> Scenarios:
    """Draw worlds with `make_occupancy(rng, n)` and random start/target pairs.

    Start and target are distinct free cells at Euclidean distance >= min_distance (cells).
    With guarantee_path, pairs are redrawn (rejection sampling, so the pair is uniform among
    connected pairs) until they share a 26-connected free component; a world that yields no
    such pair in `pair_tries` draws is replaced by a fresh one.
    """
    if batch < 0:
        raise InputError(f"batch must be >= 0, got {batch}")
    if min_distance < 1:
        raise InputError(f"min_distance must be >= 1 cell (start != target), got {min_distance}")
    if min_distance > np.sqrt(3) * (size - 1):
        raise InputError(f"min_distance {min_distance} exceeds the {size}^3 grid's diagonal")
    n3 = size**3
    coords = np.stack(np.unravel_index(np.arange(n3), (size,) * 3), axis=-1)  # (N^3, 3)
    axis_idx = np.arange(size)
    occupancy = np.zeros((batch, size, size, size), dtype=bool)
    start = np.zeros((batch, 3), dtype=np.int64)
    target = np.zeros((batch, 3), dtype=np.int64)
    pending = np.arange(batch)
    for _ in range(grid_tries):
        if pending.size == 0:
            break
        occ = make_occupancy(rng, pending.size)
        free = ~occ.reshape(pending.size, n3)
        labels = component_labels(occ).reshape(pending.size, n3) if guarantee_path else None
        ok = np.zeros(pending.size, dtype=bool)
        s_idx = np.zeros(pending.size, dtype=np.int64)
        t_idx = np.zeros(pending.size, dtype=np.int64)
        todo = np.arange(pending.size)
        for _ in range(pair_tries):
            if todo.size == 0:
                break
            s, has_s = _random_free_cell(rng, free[todo])
            sq = (axis_idx[None, None, :] - coords[s][:, :, None]) ** 2  # (n, 3, N)
            dist2 = sq[:, 0, :, None, None] + sq[:, 1, None, :, None] + sq[:, 2, None, None, :]
            far = dist2.reshape(todo.size, n3) >= min_distance**2 - 1e-9
            allowed = free[todo] & far
            t, has_t = _random_free_cell(rng, allowed)
            good = has_s & has_t
            if guarantee_path:
                rows = np.arange(todo.size)
                good &= labels[todo][rows, s] == labels[todo][rows, t]
            s_idx[todo[good]], t_idx[todo[good]] = s[good], t[good]
            ok[todo[good]] = True
            todo = todo[~good]
        dest = pending[ok]
        occupancy[dest] = occ[ok]
        start[dest] = coords[s_idx[ok]]
        target[dest] = coords[t_idx[ok]]
        pending = pending[~ok]
    if pending.size:
        raise InputError(
            f"could not place start/target in {pending.size} of {batch} worlds "
            f"(too many obstacles or min_distance too large)"
        )
    return Scenarios(occupancy, start, target)


def generate_scenarios(batch: int, seed, size: int = DEFAULT_SIZE, obstacles=(0, 25), boxes=0,
                       box_size=(1, 3), density=None, guarantee_path: bool = True,
                       min_distance: float = 1.0) -> Scenarios:
    """Seeded random planning problems on `size`^3 grids.

    batch: number of scenarios B. seed: anything np.random.default_rng accepts; the same
    seed gives the same scenarios.
    obstacles: number of random obstacle cells per world, an int or an inclusive (lo, hi)
        range drawn uniformly per world (default (0, 25): the dissertation's 'thesis' tier).
    boxes: number of random axis-aligned boxes per world, int or inclusive range; each side
        is drawn from the inclusive `box_size` range (cells). Boxes add to the random cells.
    density: fraction of occupied cells, a float or a (lo, hi) range drawn uniformly per
        world (the 'dense' tier uses (0.10, 0.20)); when given it sets the number of random
        cells (round(density * N^3)) and `obstacles` must be 0.
    guarantee_path: start and target share a 26-connected free component.
    min_distance: least Euclidean start-target distance in cells (>= 1, so start != target).
    Returns `Scenarios`.
    """
    if size < 2:
        raise InputError(f"size must be >= 2, got {size}")
    rng = np.random.default_rng(seed)
    if density is not None and np.any(np.asarray(obstacles) != 0):
        raise InputError("give either obstacles or density, not both (set obstacles=0)")
    if density is not None and np.any((np.asarray(density) < 0) | (np.asarray(density) > 1)):
        raise InputError(f"density must lie in [0, 1], got {density}")

    def make(rng, n):
        if density is not None:
            counts = np.round(_draw_range(rng, density, n, "density", integer=False) * size**3).astype(np.int64)
        else:
            counts = _draw_range(rng, obstacles, n, "obstacles")
        occ = _random_cells(rng, counts, size)
        n_boxes = _draw_range(rng, boxes, n, "boxes")
        return occ | _random_boxes(rng, n_boxes, size, box_size)

    return _place_endpoints(rng, make, batch, size, guarantee_path, min_distance)


TIERS = {
    "thesis": dict(obstacles=(0, 25)),  # §3.2.4: obstacles grow to about 25 cells
    "dense": dict(obstacles=0, density=(0.10, 0.20)),  # 10-20 % of the cells occupied
}


def tier_scenarios(tier: str, batch: int, seed, size: int = DEFAULT_SIZE) -> Scenarios:
    """Solvable scenarios of a tier of TIERS (every family: `uav.world_families.family_scenarios`)."""
    if tier not in TIERS:
        raise InputError(f"unknown tier {tier!r}; choose one of {sorted(TIERS)}")
    return generate_scenarios(batch, seed, size=size, guarantee_path=True, **TIERS[tier])


def room_world(batch: int, seed, size: int = DEFAULT_SIZE, walls=(1, 3), doors_per_wall=(1, 2),
               door_width=(1, 2), door_height=(2, 3), obstacles=0, guarantee_path: bool = True,
               min_distance: float = 1.0) -> Scenarios:
    """Buildings (Fig. 3.13): `walls` (int or inclusive range) `wall_planes` at c in [1, N - 2]
    (parallel walls two cells apart form a one-cell corridor) with their doorways, plus
    `obstacles` random cells (int or range) as furniture. Other arguments as in
    `generate_scenarios`. Crossing walls can seal rooms; with guarantee_path the start and
    target are still connected."""
    if size < 4:
        raise InputError(f"room worlds need size >= 4, got {size}")

    def make(rng, n):
        n_walls = _draw_range(rng, walls, n, "walls")
        occ, _, _ = wall_planes(rng, n, size, n_walls, doors_per_wall, door_width, door_height, margin=1)
        counts = _draw_range(rng, obstacles, n, "obstacles")
        return occ | _random_cells(rng, counts, size)

    return _place_endpoints(np.random.default_rng(seed), make, batch, size, guarantee_path, min_distance)


def wall_planes(rng, n: int, size: int, n_walls: np.ndarray, doors_per_wall, door_width, door_height,
                margin: int = 1):
    """Full-height walls with floor doorways for n worlds (`room_world`, the 'rooms' family).

    World b gets n_walls[b] walls, each at a random axis (0: plane x = c, 1: y = c) and c in
    [margin, N - 1 - margin], pierced by `doors_per_wall` doorways (int or inclusive range) of
    `door_width` cells along the wall by `door_height` cells up from the floor (k = N - 1).
    Returns (occupancy (n, N, N, N) bool, axes (W, n), positions (W, n)), W = max n_walls."""
    idx = np.arange(size)
    occ = np.zeros((n, size, size, size), dtype=bool)
    n_doors_max = int(np.max(doors_per_wall))
    axes, positions = [], []
    for w in range(int(n_walls.max()) if n else 0):
        active = w < n_walls
        axis = rng.integers(0, 2, size=n)  # 0: plane x = c, 1: plane y = c
        pos = rng.integers(margin, size - margin, size=n)
        n_doors = _draw_range(rng, doors_per_wall, n, "doors_per_wall")
        # wall[b, u, v]: u along the wall's normal, v along the wall; doorways are cut below
        wall = np.broadcast_to((idx[None, :] == pos[:, None])[:, :, None], (n, size, size)).copy()
        hole = np.zeros((n, size, size), dtype=bool)  # (b, v, k)
        for d in range(n_doors_max):
            wd = _draw_range(rng, door_width, n, "door_width")
            hd = _draw_range(rng, door_height, n, "door_height")
            v0 = np.floor(rng.random(n) * (size - wd + 1)).astype(np.int64)
            in_v = (idx[None, :] >= v0[:, None]) & (idx[None, :] < (v0 + wd)[:, None])
            in_k = idx[None, :] >= (size - hd)[:, None]
            hole |= (d < n_doors)[:, None, None] & in_v[:, :, None] & in_k[:, None, :]
        plane = wall[:, :, :, None] & ~hole[:, None, :, :]  # (b, u, v, k)
        plane &= active[:, None, None, None]
        occ |= np.where((axis == 0)[:, None, None, None], plane, plane.transpose(0, 2, 1, 3))
        axes.append(axis)
        positions.append(pos)
    return occ, np.array(axes).reshape(-1, n), np.array(positions).reshape(-1, n)


# --- scenario files --------------------------------------------------------------------
def save_scenario_file(path, scenarios: Scenarios) -> None:
    """Write `scenarios` as .npz: grids (K,N,N,N) int8 (1 = obstacle), starts, targets (K,3)."""
    np.savez_compressed(
        path,
        grids=scenarios.occupancy.astype(np.int8),
        starts=scenarios.start.astype(np.int64),
        targets=scenarios.target.astype(np.int64),
    )


def _file_int_array(arrays: dict, key: str, path) -> np.ndarray:
    arr = arrays[key]
    if arr.dtype.kind == "f" and np.isnan(arr).any():
        raise InputError(f"{path}: '{key}' contains NaN")
    if arr.dtype.kind not in "iub":
        raise InputError(f"{path}: '{key}' must be an integer array, got {arr.dtype}")
    return arr


def load_scenario_file(path) -> Scenarios:
    """Read user worlds from .npz: `grids` (K, N, N, N) int8 with 1 = obstacle, 0 = free;
    `starts` and `targets` (K, 3) integer cell indices (i, j, k). Any integer dtype is accepted;
    every problem (unreadable file, missing key, float/object dtype, NaN, wrong shape, grid
    values other than 0/1, start or target outside the grid, inside an obstacle, or start ==
    target) raises InputError with one line naming the file and what is wrong. Unsolvable
    scenarios are allowed (see `is_solvable`)."""
    if not os.path.isfile(path):
        raise InputError(f"{path}: no such file")
    try:
        data = np.load(path, allow_pickle=False)
    except Exception as exc:  # corrupt zip, pickled objects, not an npz at all
        raise InputError(f"{path}: not a readable .npz file ({type(exc).__name__})") from None
    if not hasattr(data, "files"):
        raise InputError(f"{path}: expected an .npz archive with grids, starts, targets")
    for key in ("grids", "starts", "targets"):
        if key not in data.files:
            raise InputError(f"{path}: missing array '{key}' (need grids, starts, targets)")
    try:
        arrays = {key: data[key] for key in ("grids", "starts", "targets")}
    except Exception as exc:  # e.g. object arrays refused without pickle
        raise InputError(f"{path}: cannot read arrays ({exc})") from None
    grids = _file_int_array(arrays, "grids", path)
    starts = _file_int_array(arrays, "starts", path)
    targets = _file_int_array(arrays, "targets", path)
    if grids.ndim != 4 or not (grids.shape[1] == grids.shape[2] == grids.shape[3]) or grids.shape[0] == 0:
        raise InputError(f"{path}: 'grids' must have shape (K, N, N, N) with K >= 1, got {grids.shape}")
    k, n = grids.shape[0], grids.shape[1]
    if n < 2:
        raise InputError(f"{path}: grids must be at least 2 cells per axis, got {n}")
    if not np.isin(grids, (0, 1)).all():
        raise InputError(f"{path}: 'grids' values must be 0 (free) or 1 (obstacle)")
    for key, arr in (("starts", starts), ("targets", targets)):
        if arr.shape != (k, 3):
            raise InputError(f"{path}: '{key}' must have shape ({k}, 3), got {arr.shape}")
        bad = np.flatnonzero(np.any((arr < 0) | (arr >= n), axis=1))
        if bad.size:
            raise InputError(f"{path}: '{key}' of scenario {bad[0]} is outside the {n}^3 grid: {arr[bad[0]].tolist()}")
    occ = grids.astype(bool)
    starts = starts.astype(np.int64)
    targets = targets.astype(np.int64)
    rows = np.arange(k)
    for key, arr in (("starts", starts), ("targets", targets)):
        bad = np.flatnonzero(occ[rows, arr[:, 0], arr[:, 1], arr[:, 2]])
        if bad.size:
            raise InputError(f"{path}: '{key}' of scenario {bad[0]} lies in an obstacle cell {arr[bad[0]].tolist()}")
    same = np.flatnonzero(np.all(starts == targets, axis=1))
    if same.size:
        raise InputError(f"{path}: start equals target in scenario {same[0]}")
    return Scenarios(occ, starts, targets)


# --- collision test G(W_i, W_j) --------------------------------------------------------
def _segment_cells(p0: np.ndarray, p1: np.ndarray, n_planes: int, touching: bool, tol: float):
    """Cells met by segments p0 -> p1 (S, 3), in *shifted* cell units (cell i is [i, i+1)).

    Exact traversal: the parameters where a segment crosses an integer plane split it into
    pieces that each lie in one cell; the midpoint of a piece names that cell. `n_planes`
    must be >= the number of plane crossings per axis of every segment.
    touching=False: a piece counts when its length exceeds tol (cells).
    touching=True: every piece counts, plus every cell whose closed box contains a piece end
    within tol of its faces (so grazed faces, edges and corners count).
    Returns flat arrays (seg (Q,) int, t (Q,) float, cells (Q, 3) int): segment index, the
    segment parameter in [0, 1] where the cell was met (for ordering) and the cell.
    """
    s = p0.shape[0]
    d = p1 - p0
    length = np.linalg.norm(d, axis=-1)
    if n_planes > 0:
        f0, f1 = np.floor(p0), np.floor(p1)
        count = np.abs(f1 - f0)  # (S, 3) crossings per axis
        first = np.minimum(f0, f1) + 1.0
        j = np.arange(n_planes, dtype=float)
        planes = first[:, :, None] + j  # (S, 3, n_planes)
        valid = j < count[:, :, None]
        safe_d = np.where(d == 0.0, 1.0, d)
        tc = np.where(valid, (planes - p0[:, :, None]) / safe_d[:, :, None], 1.0)
        ts = np.concatenate([np.zeros((s, 1)), tc.reshape(s, -1), np.ones((s, 1))], axis=1)
        ts = np.clip(np.sort(ts, axis=1), 0.0, 1.0)
    else:
        ts = np.tile(np.array([0.0, 1.0]), (s, 1))
    mids = 0.5 * (ts[:, 1:] + ts[:, :-1])
    if touching:
        keep = np.ones(mids.shape, dtype=bool)
    else:
        keep = ((ts[:, 1:] - ts[:, :-1]) * length[:, None] > tol) | (length <= tol)[:, None]
    seg, col = np.nonzero(keep)
    t = mids[seg, col]
    cells = np.floor(p0[seg] + t[:, None] * d[seg]).astype(np.int64)
    if not touching:
        return seg, t, cells
    # piece ends lying (within tol) on a cell face touch the cells on both sides of it
    ends = p0[:, None, :] + ts[..., None] * d[:, None, :]  # (S, P + 1, 3)
    near = np.abs(ends - np.round(ends)) <= tol
    es, ec = np.nonzero(near.any(axis=-1))
    pts, nr = ends[es, ec], near[es, ec]
    lo = np.where(nr, np.round(pts) - 1.0, np.floor(pts))
    hi = np.where(nr, np.round(pts), np.floor(pts))
    corners = np.array([(a, b, c) for a in (0, 1) for b in (0, 1) for c in (0, 1)], dtype=bool)
    extra = np.where(corners[None], hi[:, None, :], lo[:, None, :]).reshape(-1, 3).astype(np.int64)
    seg = np.concatenate([seg, np.repeat(es, 8)])
    t = np.concatenate([t, np.repeat(ts[es, ec], 8)])
    return seg, t, np.concatenate([cells, extra])


def _to_cell_units(positions: np.ndarray, cell_size: float) -> np.ndarray:
    if not cell_size > 0:
        raise InputError(f"cell_size must be > 0, got {cell_size}")
    if not np.all(np.isfinite(positions)):
        raise InputError("positions contain NaN or inf")
    return positions / cell_size + 0.5


def cells_visited(positions: np.ndarray, cell_size: float = 1.0, touching: bool = False,
                  tol: float = DEFAULT_TOL) -> np.ndarray:
    """Cells (M, 3) int that the polyline through `positions` (T, 3) m passes, in order.

    Exact voxel traversal (no sampling). Cells are those of the grid convention in the module
    docstring; indices outside [0, N) mean the path left the grid (N is not needed here).
    touching=False (default): a cell counts when the path runs inside it for more than `tol`
    cells of length; merely grazing a face, edge or corner does not count, nor does a sliver
    shorter than tol (float noise). touching=True: every cell whose closed box the path
    touches (within tol) counts, so a diagonal through a shared edge visits both side cells.
    A single point (T = 1) or a path that stays put visits the cell containing it.
    """
    p = np.asarray(positions, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 1:
        raise InputError(f"positions must have shape (T, 3) with T >= 1, got {p.shape}")
    u = _to_cell_units(p, cell_size)
    if u.shape[0] == 1:
        u = np.concatenate([u, u])
    p0, p1 = u[:-1], u[1:]
    n_planes = int(np.abs(np.floor(p1) - np.floor(p0)).max())
    seg, t, cells = _segment_cells(p0, p1, n_planes, touching, tol)
    cells = cells[np.lexsort((t, seg))]
    _, first = np.unique(cells, axis=0, return_index=True)
    return cells[np.sort(first)]


def trajectory_collides(occupancy: np.ndarray, positions: np.ndarray, cell_size: float = 1.0,
                        touching: bool = False, tol: float = DEFAULT_TOL) -> np.ndarray:
    """(B,) bool: the polyline through positions[b] (B, T, 3) m enters an obstacle cell of
    occupancy[b] (B, N, N, N) or leaves the grid [-0.5, N - 0.5] * cell_size.

    Exact traversal as in `cells_visited` (same `touching`/`tol` semantics): nothing between
    samples is missed, and the default does not count a diagonal that only grazes an
    obstacle's edge or corner. A path lying exactly in a face plane is assigned to the cell
    on its + side (module docstring), so running along the grid's upper boundary face counts
    as leaving the grid while running along the lower one does not. Batched: segments are
    grouped by their number of plane crossings (a few groups, not a loop over segments)."""
    occ = check_occupancy(occupancy)
    b, n = occ.shape[0], occ.shape[1]
    pos = np.asarray(positions, dtype=float)
    if pos.ndim != 3 or pos.shape[0] != b or pos.shape[2] != 3 or pos.shape[1] < 1:
        raise InputError(f"positions must have shape ({b}, T, 3) with T >= 1, got {pos.shape}")
    u = _to_cell_units(pos, cell_size)
    if u.shape[1] == 1:
        u = np.concatenate([u, u], axis=1)
    p0 = u[:, :-1].reshape(-1, 3)
    p1 = u[:, 1:].reshape(-1, 3)
    seg_world = np.repeat(np.arange(b), u.shape[1] - 1)
    crossings = np.abs(np.floor(p1) - np.floor(p0)).max(axis=1).astype(np.int64)
    # group: 0 crossings, 1, 2, 3-4, 5-8, ... (pad each group to its largest member)
    group = np.where(crossings == 0, 0, np.ceil(np.log2(np.maximum(crossings, 1))).astype(np.int64) + 1)
    collides = np.zeros(b, dtype=bool)
    for g in np.unique(group):
        sel = np.flatnonzero(group == g)
        n_planes = 0 if g == 0 else int(2 ** (g - 1))
        seg, _, cells = _segment_cells(p0[sel], p1[sel], n_planes, touching, tol)
        world = seg_world[sel][seg]
        outside = np.any((cells < 0) | (cells >= n), axis=-1)
        c = np.clip(cells, 0, n - 1)
        hit = outside | occ[world, c[:, 0], c[:, 1], c[:, 2]]
        collides[world[hit]] = True
    return collides
