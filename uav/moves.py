"""Legal moves of the waypoint planner: the one home of the legal-move masks.

Owns the two legality rules of the 26 neighbour actions (`uav.world.ACTIONS`) and their forms:
- the plain rule (`action_mask`, `free_neighbours`): the destination cell lies in the grid and
  is free. Corner cutting between diagonal neighbours is not checked; the trajectory collision
  test (`uav.world.trajectory_collides`) decides that;
- the safe rule (`safe_action_mask`, `safe_moves`): the move's whole bounding box (the
  destination and, for a diagonal, every cell its corners touch: the offsets b != 0 with each
  b_i between 0 and a_i, `BOX_OWNER` / `BOX_OFFSETS`) lies in the grid and is free, so a
  diagonal never squeezes between obstacles (no corner cutting). It is the rule of the DQN's
  action mask, of the classical planners' graph and of the planner that flies;
- `legal_moves`: either rule for one cell in plain Python (graph searches expand thousands of
  cells one at a time, where numpy's per-call overhead dominates), equal to the masks;
- `REVERSE`: the index of the opposite move of each action.
Batched forms take occupancy (B, N, N, N) bool and cells (B, 3) int and return (B, 26) bool;
`safe_moves` is the one-cell form ((N, N, N), (3,) -> (26,)).
Must not: plan, fly moves or import anything but numpy and `uav`.
"""

from __future__ import annotations

import numpy as np

from uav.errors import InputError
from uav.world import ACTIONS, check_cells, check_occupancy

__all__ = [
    "BOX_OFFSETS", "BOX_OWNER", "MOVE_BOXES", "N_ACTIONS", "REVERSE", "action_mask", "free_neighbours",
    "legal_moves", "safe_action_mask", "safe_moves",
]

N_ACTIONS = len(ACTIONS)  # 26

# REVERSE[a]: the action that undoes action a (ACTIONS[REVERSE[a]] == -ACTIONS[a])
REVERSE = np.array([int(np.flatnonzero(np.all(ACTIONS == -a, axis=1))[0]) for a in ACTIONS], dtype=np.int64)
REVERSE.setflags(write=False)


def _box_offsets() -> tuple[np.ndarray, np.ndarray]:
    """For each action a: the offsets b != 0 with every b_i between 0 and a_i (the cells of the
    move's bounding box); returns (owner action (K,), offsets (K, 3))."""
    owner, offs = [], []
    for i, a in enumerate(ACTIONS):
        ranges = [sorted({0, int(v)}) for v in a]
        for bx in ranges[0]:
            for by in ranges[1]:
                for bz in ranges[2]:
                    if (bx, by, bz) != (0, 0, 0):
                        owner.append(i)
                        offs.append((bx, by, bz))
    return np.array(owner, dtype=np.int64), np.array(offs, dtype=np.int64)


BOX_OWNER, BOX_OFFSETS = _box_offsets()
BOX_OWNER.setflags(write=False)
BOX_OFFSETS.setflags(write=False)
# MOVE_BOXES[a]: the bounding-box offsets of action a as tuples (the destination offset included)
MOVE_BOXES = tuple(tuple(tuple(int(v) for v in o) for o, w in zip(BOX_OFFSETS, BOX_OWNER) if w == i)
                   for i in range(N_ACTIONS))

_TABLE = tuple((a, tuple(int(v) for v in ACTIONS[a]), MOVE_BOXES[a]) for a in range(N_ACTIONS))


def free_neighbours(occupancy: np.ndarray, cell: np.ndarray):
    """The 26 neighbour cells of `cell` and which of them are legal under the plain rule.

    occupancy (B, N, N, N) bool, cell (B, 3) int -> (neighbours (B, 26, 3) int,
    mask (B, 26) bool). A move is legal when the neighbour lies in the grid and is not an
    obstacle cell (corner cutting is not checked, see the module docstring).
    """
    occ = check_occupancy(occupancy)
    b, n = occ.shape[0], occ.shape[1]
    cell = check_cells("cell", cell, b, n)
    nb = cell[:, None, :] + ACTIONS[None, :, :]
    inside = np.all((nb >= 0) & (nb < n), axis=-1)
    c = np.clip(nb, 0, n - 1)
    rows = np.arange(b)[:, None]
    mask = inside & ~occ[rows, c[..., 0], c[..., 1], c[..., 2]]
    return nb, mask


def action_mask(occupancy: np.ndarray, cell: np.ndarray) -> np.ndarray:
    """(B, 26) bool: True where ACTIONS[a] keeps the UAV in the grid and out of obstacles."""
    return free_neighbours(occupancy, cell)[1]


def safe_action_mask(occupancy: np.ndarray, cell: np.ndarray) -> np.ndarray:
    """(B, 26) bool: moves whose whole bounding box (the destination and, for diagonal moves,
    every cell the diagonal's corners touch) lies in the grid and is free: no corner cutting."""
    occ = check_occupancy(occupancy)
    b, n = occ.shape[0], occ.shape[1]
    cell = check_cells("cell", cell, b, n)
    pts = cell[:, None, :] + BOX_OFFSETS[None]  # (B, K, 3)
    inside = np.all((pts >= 0) & (pts < n), axis=-1)
    c = np.clip(pts, 0, n - 1)
    ok = inside & ~occ[np.arange(b)[:, None], c[..., 0], c[..., 1], c[..., 2]]
    bad = np.zeros((b, N_ACTIONS), dtype=bool)
    np.logical_or.at(bad, (np.repeat(np.arange(b), len(BOX_OWNER)), np.tile(BOX_OWNER, b)), ~ok.reshape(-1))
    return ~bad


def safe_moves(occupancy: np.ndarray, cell) -> np.ndarray:
    """(26,) bool: `safe_action_mask` of one grid (N, N, N) and one cell (3,)."""
    occ = np.asarray(occupancy)
    if occ.ndim != 3:
        raise InputError(f"occupancy must be one (N, N, N) grid, got shape {occ.shape}")
    return safe_action_mask(occ[None], np.asarray(cell)[None])[0]


def legal_moves(occupancy: np.ndarray, cell, corner_cutting: bool = False) -> list:
    """[(action, neighbour cell tuple)] of the moves legal from one `cell` (3 ints) of one grid
    (N, N, N) bool, in action order: the safe rule, or the plain rule with corner_cutting=True.

    Plain Python for graph searches; the same sets as `safe_action_mask` / `action_mask`.
    The caller passes a valid grid and an in-grid cell (not checked here: this runs per
    expanded node).
    """
    n = occupancy.shape[0]
    x0, y0, z0 = int(cell[0]), int(cell[1]), int(cell[2])
    out = []
    for a, (dx, dy, dz), box in _TABLE:
        if corner_cutting:
            box = ((dx, dy, dz),)
        for ox, oy, oz in box:
            x, y, z = x0 + ox, y0 + oy, z0 + oz
            if not (0 <= x < n and 0 <= y < n and 0 <= z < n) or occupancy[x, y, z]:
                break
        else:
            out.append((a, (x0 + dx, y0 + dy, z0 + dz)))
    return out
