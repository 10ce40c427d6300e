"""World families of the waypoint planner: seeded generators with a difficulty knob and a
solvability guarantee, one per kind of structure.

Owns: the family names (`FAMILIES`), each family's generator and what its difficulty knob
scales, and `family_scenarios`, the one entry point (`--tier NAME` evaluates a family at
difficulty 1).
Must not: plan, fly or import anything but numpy, scipy and `uav` (the grid convention, the
scenario container, the random-cell generator and the component labelling are `uav.world`'s).

Families (N = cells per axis; z points down, k = N - 1 is the floor; difficulty d in [0, 1])
--------------------------------------------------------------------------------------------
- thesis:  uniformly random obstacle cells, 0..round(25 d) per world. d = 1 is exactly
           `uav.world.tier_scenarios('thesis')` (the same scenarios for the same seed).
- dense:   random cells at a density drawn from [0.10 d, 0.20 d]; d = 1 is exactly
           `tier_scenarios('dense')`.
- rooms:   full-height walls (planes x = c or y = c) with doorways standing on the floor
           (`uav.world.wall_planes`, the walls of `uav.world.room_world`);
           1..1 + round(2 d) walls, max(1, round(3 - 2 d)) doorways per wall, doorways
           narrower (3 -> 1-2 cells) and lower (N - 2 -> 2-3 cells) as d grows. Start and
           target lie on opposite sides of the first wall.
- maze:    a perfect maze of one-cell corridors (randomized Kruskal on a grid of
           ceil(N / 2) x ceil(N / 2) corridor cells, walls full height), with each wall not on
           the spanning tree removed with probability 0.5 (1 - d) (loops, shorter detours).
           Start in the x < N/2, y < N/2 quarter, target in the opposite quarter.
- forest:  full-height pillars of 1 x 1 or 2 x 2 cells, round(8 d) .. round(12 d) of them
           (they may touch and merge) in the band
           2 <= x < N - 2 between the start side (x < 2) and the target side (x >= N - 2).
- gaps:    1 + round(2 d) parallel full walls (planes x = c, spread over [2, N - 3]), each with
           one rectangular gap anywhere in the plane, of side 4 (d = 0) down to 1-2 (d = 1).
           Start before the first wall, target behind the last.
- bugtrap: a cup (a U-shape in 3-D: back plate, four side walls, open towards -x) facing the
           start; inner opening 2 + round(2 d) cells square, depth 1 + round(3 d) cells. The
           start lies inside the cup or in front of its mouth and the target behind the back
           plate, both within the opening's y-z span, so the straight line start -> target is
           blocked by the back plate.
Difficulty measure: the expected number of obstacle cells grows with d in every family (the
tests check it on seeded batches); for the structured families the openings also narrow.

Solvability guarantee: thesis and dense keep `generate_scenarios`' guarantee (start and target
26-connected). The structured families guarantee more: start and target are connected through
face-adjacent (6-connected) free cells, which is exactly reachability under the planner's
legal-move rule (`uav.moves`' no-corner-cutting rule: a diagonal move is legal only when its
whole bounding box is free, so it splits into axis moves through free cells). Start and target
are distinct free cells; start is drawn uniformly from its region's free cells and the target
uniformly from the free cells of its region in the start's component; a world without such a
pair is drawn again.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

from uav.errors import InputError
from uav.world import DEFAULT_SIZE, TIERS, Scenarios, check_occupancy, generate_scenarios, wall_planes

__all__ = ["FAMILIES", "MIN_SIZE", "family_scenarios", "face_labels", "is_face_connected"]

FAMILIES = ("thesis", "dense", "rooms", "maze", "forest", "gaps", "bugtrap")
MIN_SIZE = {"thesis": 4, "dense": 4, "rooms": 6, "maze": 5, "forest": 6, "gaps": 9, "bugtrap": 8}
CONNECTIVITY_6 = ndimage.generate_binary_structure(3, 1)  # face neighbours only


def face_labels(occupancy: np.ndarray) -> np.ndarray:
    """(B, N, N, N) int labels of the 6-connected (face-adjacent) free components (0 = obstacle),
    unique across the batch."""
    occ = check_occupancy(occupancy)
    structure = np.zeros((3, 3, 3, 3), dtype=bool)
    structure[1] = CONNECTIVITY_6
    labels, _ = ndimage.label(~occ, structure=structure)
    return labels


def is_face_connected(occupancy: np.ndarray, start: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(B,) bool: start and target are free and joined by face-adjacent free cells (reachable by
    legal moves without corner cutting)."""
    labels = face_labels(occupancy)
    rows = np.arange(labels.shape[0])
    s, t = np.asarray(start, dtype=np.int64), np.asarray(target, dtype=np.int64)
    ls = labels[rows, s[:, 0], s[:, 1], s[:, 2]]
    lt = labels[rows, t[:, 0], t[:, 1], t[:, 2]]
    return (ls > 0) & (ls == lt)


# --- endpoint placement -----------------------------------------------------------------
def _pick(rng, allowed: np.ndarray):
    """One uniformly random True entry per row of `allowed` (n, M) -> (index (n,), any (n,))."""
    keys = np.where(allowed, rng.random(allowed.shape), 2.0)
    return np.argmin(keys, axis=1), allowed.any(axis=1)


def _place(rng, make, batch: int, size: int, tries: int = 50) -> Scenarios:
    """Worlds from `make(rng, n) -> (occupancy, start_region, target_region)` (each (n, N, N, N)
    bool) with start and target in their regions, distinct, free and 6-connected."""
    n3 = size**3
    coords = np.stack(np.unravel_index(np.arange(n3), (size,) * 3), axis=-1)
    occupancy = np.zeros((batch, size, size, size), dtype=bool)
    start = np.zeros((batch, 3), dtype=np.int64)
    target = np.zeros((batch, 3), dtype=np.int64)
    pending = np.arange(batch)
    for _ in range(tries):
        if pending.size == 0:
            break
        n = pending.size
        occ, s_region, t_region = make(rng, n)
        labels = face_labels(occ).reshape(n, n3)
        s_ok = s_region.reshape(n, n3) & (labels > 0)
        t_ok = t_region.reshape(n, n3) & (labels > 0)
        # a start is usable when its component holds a target-region cell (labels are batch-unique)
        has_target = np.zeros(int(labels.max()) + 1, dtype=bool)
        has_target[labels[t_ok]] = True
        reach = s_ok & has_target[labels]
        s, has_s = _pick(rng, reach)
        rows = np.arange(n)
        same = labels == labels[rows, s][:, None]
        same[rows, s] = False
        t, has_t = _pick(rng, t_ok & same)
        ok = has_s & has_t
        dest = pending[ok]
        occupancy[dest], start[dest], target[dest] = occ[ok], coords[s[ok]], coords[t[ok]]
        pending = pending[~ok]
    if pending.size:
        raise InputError(f"could not place start/target in {pending.size} of {batch} worlds")
    return Scenarios(occupancy, start, target)


def _axis(size: int) -> np.ndarray:
    return np.arange(size)


def _interval(lo: np.ndarray, hi: np.ndarray, size: int) -> np.ndarray:
    """(n, N) bool: lo[b] <= i < hi[b]."""
    i = _axis(size)
    return (i[None, :] >= np.asarray(lo)[:, None]) & (i[None, :] < np.asarray(hi)[:, None])


def _ints(rng, lo, hi, n: int) -> np.ndarray:
    """n integers uniform in the inclusive [lo, hi] (lo, hi scalars or (n,) arrays)."""
    return rng.integers(lo, np.asarray(hi) + 1, size=n)


# --- families -----------------------------------------------------------------------------
def _rooms(d: float, size: int):
    n_walls_hi = 1 + round(2 * d)
    n_doors = max(1, round(3 - 2 * d))
    width = (round(3 - 2 * d), round(3 - d))
    height = (round(2 + (1 - d) * (size - 4)), round(3 + (1 - d) * (size - 5)))

    def make(rng, n):
        n_walls = _ints(rng, 1, n_walls_hi, n)
        occ, axes, positions = wall_planes(rng, n, size, n_walls, n_doors, width, height, margin=2)
        first_axis, first_pos = axes[0], positions[0]  # every world has this wall
        before = _axis(size)[None, :] < first_pos[:, None]  # (b, u): the side u < pos of the first wall
        after = _axis(size)[None, :] > first_pos[:, None]
        x_side = (first_axis == 0)[:, None, None, None]
        s_region = np.where(x_side, before[:, :, None, None], before[:, None, :, None])
        t_region = np.where(x_side, after[:, :, None, None], after[:, None, :, None])
        shape = (n, size, size, size)
        return occ, np.broadcast_to(s_region, shape), np.broadcast_to(t_region, shape)

    return make


def _root(parent: list, x: int) -> int:
    """Union-find root with path halving."""
    while parent[x] != x:
        parent[x] = parent[parent[x]]
        x = parent[x]
    return x


def _maze(d: float, size: int):
    m = (size + 1) // 2  # corridor cells per axis (at even indices)
    p_open = 0.5 * (1 - d)
    edges = [((a, b), (a + 1, b)) for a in range(m - 1) for b in range(m)]
    edges += [((a, b), (a, b + 1)) for a in range(m) for b in range(m - 1)]
    wall_cell = np.array([(p[0] + q[0], p[1] + q[1]) for p, q in edges])  # (E, 2) grid (i, j) of the wall
    ends = np.array([(p[0] * m + p[1], q[0] * m + q[1]) for p, q in edges])

    def make(rng, n):
        plan = np.ones((n, size, size), dtype=bool)  # (b, i, j), full-height extrusion
        plan[:, 0:2 * m - 1:2, 0:2 * m - 1:2] = False  # corridor cells
        order = np.argsort(rng.random((n, len(edges))), axis=1)
        extra = rng.random((n, len(edges))) < p_open
        for b in range(n):  # randomized Kruskal: union-find over m^2 corridor cells
            parent = list(range(m * m))
            for e in order[b]:
                ra, rb = _root(parent, ends[e, 0]), _root(parent, ends[e, 1])
                if ra != rb:
                    parent[ra] = rb
                    extra[b, e] = True
        bb, ee = np.nonzero(extra)
        plan[bb, wall_cell[ee, 0], wall_cell[ee, 1]] = False
        occ = np.broadcast_to(plan[:, :, :, None], (n, size, size, size)).copy()
        i = _axis(size)
        low = i < size // 2
        s_region = np.broadcast_to((low[:, None] & low[None, :])[None, :, :, None], occ.shape)
        t_region = np.broadcast_to((~low[:, None] & ~low[None, :])[None, :, :, None], occ.shape)
        return occ, s_region, t_region

    return make


def _forest(d: float, size: int):
    count = (round(8 * d), round(12 * d))

    def make(rng, n):
        k = _ints(rng, *count, n)
        kmax = int(count[1])
        plan = np.zeros((n, size, size), dtype=bool)
        for p in range(kmax):
            side = rng.integers(1, 3, size=n)
            x0 = rng.integers(2, size - 2, size=n)
            y0 = np.floor(rng.random(n) * (size - side + 1)).astype(np.int64)
            fx = _interval(x0, np.minimum(x0 + side, size - 2), size)
            fy = _interval(y0, y0 + side, size)
            plan |= (p < k)[:, None, None] & fx[:, :, None] & fy[:, None, :]
        occ = np.broadcast_to(plan[:, :, :, None], (n, size, size, size)).copy()
        i = _axis(size)
        s_region = np.broadcast_to((i < 2)[None, :, None, None], occ.shape)
        t_region = np.broadcast_to((i >= size - 2)[None, :, None, None], occ.shape)
        return occ, s_region, t_region

    return make


def _gaps(d: float, size: int):
    walls = 1 + round(2 * d)
    gap = (round(4 - 3 * d), round(4 - 2 * d))
    pos = np.round(np.linspace(2, size - 3, walls)).astype(np.int64) if walls > 1 else np.array([size // 2])

    def make(rng, n):
        occ = np.zeros((n, size, size, size), dtype=bool)
        for c in pos:
            gw, gh = _ints(rng, *gap, n), _ints(rng, *gap, n)
            v0 = np.floor(rng.random(n) * (size - gw + 1)).astype(np.int64)
            k0 = np.floor(rng.random(n) * (size - gh + 1)).astype(np.int64)
            hole = _interval(v0, v0 + gw, size)[:, :, None] & _interval(k0, k0 + gh, size)[:, None, :]
            occ[:, c] = ~hole
        i = _axis(size)
        s_region = np.broadcast_to((i < pos[0])[None, :, None, None], occ.shape)
        t_region = np.broadcast_to((i > pos[-1])[None, :, None, None], occ.shape)
        return occ, s_region, t_region

    return make


def _bugtrap(d: float, size: int):
    inner = min(2 + round(2 * d), size - 4)
    depth = min(1 + round(3 * d), size - 4)

    def make(rng, n):
        outer = inner + 2
        xb = rng.integers(depth + 1, size - 1, size=n)  # back plate at x = xb, target region x > xb
        y0 = rng.integers(0, size - outer + 1, size=n)
        z0 = rng.integers(0, size - outer + 1, size=n)
        fx_cup = _interval(xb - depth, xb + 1, size)  # side walls' x extent (the back plate included)
        fy_out, fz_out = _interval(y0, y0 + outer, size), _interval(z0, z0 + outer, size)
        fy_in, fz_in = _interval(y0 + 1, y0 + outer - 1, size), _interval(z0 + 1, z0 + outer - 1, size)
        i = _axis(size)
        back = (i[None, :] == xb[:, None])
        square = fy_out[:, None, :, None] & fz_out[:, None, None, :]  # (b, 1, y, z) the cup's cross-section
        span = fy_in[:, None, :, None] & fz_in[:, None, None, :]  # its opening
        occ = (fx_cup[:, :, None, None] & square & ~span) | (back[:, :, None, None] & square)
        s_x = (i[None, :] >= (xb - depth - 2)[:, None]) & (i[None, :] < xb[:, None])
        s_region = s_x[:, :, None, None] & span
        t_region = (i[None, :] > xb[:, None])[:, :, None, None] & span
        return occ, s_region, t_region

    return make


_MAKERS = {"rooms": _rooms, "maze": _maze, "forest": _forest, "gaps": _gaps, "bugtrap": _bugtrap}


def family_scenarios(family: str, batch: int, seed, size: int = DEFAULT_SIZE, difficulty: float = 1.0) -> Scenarios:
    """`batch` seeded, solvable scenarios of a world family (FAMILIES) on `size`^3 grids.

    seed: anything np.random.default_rng accepts (the same seed, size and difficulty give the
    same scenarios). difficulty in [0, 1]: 0 = the family's easiest worlds, 1 = its evaluation
    worlds (what `--tier FAMILY` evaluates); the module docstring says what it scales.
    Unknown family, difficulty outside [0, 1], a negative batch or a grid too small for the
    family raise InputError.
    """
    if family not in FAMILIES:
        raise InputError(f"unknown world family {family!r}; choose one of {', '.join(FAMILIES)}")
    try:
        d = float(difficulty)
    except (TypeError, ValueError):
        raise InputError(f"difficulty must be a number in [0, 1], got {difficulty!r}") from None
    if not (math.isfinite(d) and 0.0 <= d <= 1.0):
        raise InputError(f"difficulty must lie in [0, 1], got {difficulty!r}")
    if int(batch) != batch or batch < 0:
        raise InputError(f"batch must be an integer >= 0, got {batch}")
    if int(size) != size or size < MIN_SIZE[family]:
        raise InputError(f"family {family!r} needs a grid of at least {MIN_SIZE[family]} cells per axis, got {size}")
    batch, size = int(batch), int(size)
    if family == "thesis":
        return generate_scenarios(batch, seed, size=size, obstacles=(0, round(TIERS["thesis"]["obstacles"][1] * d)))
    if family == "dense":
        lo, hi = TIERS["dense"]["density"]
        return generate_scenarios(batch, seed, size=size, obstacles=0, density=(lo * d, hi * d))
    rng = np.random.default_rng(seed)
    return _place(rng, _MAKERS[family](d, size), batch, size)

