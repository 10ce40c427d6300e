"""The waypoint planner's decision rule: which of the 26 moves to take, given its Q values.

Owns the rule that the evaluation measures and the vehicle flies (and that training acts with):
- greedy: the legal move of largest Q (`masked_argmax`; ties go to the lower action index; a
  cell without any legal move falls back to the plain argmax, which the lower level's
  collision test then rejects or flies);
- after a failed move, the stochastic action reinitialization of §5.2.2 (`random_top_m`): a
  uniform choice among the M legal moves of largest Q, never the move to avoid unless it is
  the only legal one;
- what a failed move is and which move the next decision avoids (`ReinitPolicy`): a move the
  collision test rejected (avoid that move again), and, with loops_are_failures, a flown move
  back to a cell already visited in the episode (avoid the reverse move, which would undo it);
- uniformly random legal moves (`random_legal`, training's exploration);
- the raw rule (`raw_argmax`, `RawPolicy`): the argmax of Q over all 26 moves, with no mask,
  no rejection and no redraw; a collided move ends the episode (`ends_on_collision`). It shows
  what the Q values alone do, without the safety mask built from the true occupancy grid;
- `POLICIES` / `make_policy`: the two rules by name ('masked' = `ReinitPolicy`, 'raw');
- `heading_q`: the no-learning rule's Q values (minus the angle between each move and the
  direction to the target), run under either policy like a network's Q values.
Everything is batched over B episodes ((B, 26) Q values and masks) and draws from the numpy
Generator it is given, in a fixed order, so a seeded run repeats exactly.
Must not: compute Q values, build masks (`uav.moves`), check collisions or fly moves (the
caller does, and reports the result to `ReinitPolicy.observe`), import anything but numpy and
`uav`.
"""

from __future__ import annotations

import numpy as np

from uav.errors import InputError
from uav.moves import N_ACTIONS, REVERSE
from uav.world import ACTIONS

__all__ = ["NEG", "POLICIES", "RawPolicy", "ReinitPolicy", "heading_q", "make_policy", "masked_argmax", "random_legal",
           "random_top_m", "raw_argmax", "reinit_choice"]

POLICIES = ("masked", "raw")  # the decision rules by name; 'masked' is the one that flies
_UNIT_MOVES = ACTIONS / np.linalg.norm(ACTIONS, axis=1, keepdims=True)

NEG = -1e9  # Q of illegal actions under the mask


def masked_argmax(q: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """(B,) best legal action; an all-illegal row (boxed in) falls back to the plain argmax."""
    has = mask.any(axis=1, keepdims=True)
    return np.argmax(np.where(mask | ~has, q, NEG), axis=1)


def raw_argmax(q: np.ndarray) -> np.ndarray:
    """(B,) the action of largest Q over all 26 (ties: lower index); no mask."""
    return np.argmax(np.asarray(q), axis=1)


def heading_q(cell: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(B, 26) Q of the no-learning heading rule: minus the angle (rad) between each move and
    the direction from `cell` (B, 3) to `target` (B, 3); 0 for every move where cell == target."""
    d = np.asarray(target, dtype=float) - np.asarray(cell, dtype=float)
    norm = np.linalg.norm(d, axis=1, keepdims=True)
    u = np.divide(d, norm, out=np.zeros_like(d), where=norm > 0)
    cos = np.clip(u @ _UNIT_MOVES.T, -1.0, 1.0)
    return np.where(norm > 0, -np.arccos(cos), 0.0)


def random_top_m(q: np.ndarray, mask: np.ndarray, m: int, rng: np.random.Generator,
                 exclude: np.ndarray | None = None) -> np.ndarray:
    """(B,) an action drawn uniformly among the top-m legal actions (stochastic reinitialization).

    exclude (B,) optional: an action to leave out (the move that just failed) when others exist.
    Draws rng.random(B) once, for every row.
    """
    allowed = mask.copy()
    if exclude is not None:
        alt = allowed.copy()
        alt[np.arange(len(q)), exclude] = False
        allowed = np.where(alt.any(axis=1, keepdims=True), alt, allowed)
    allowed |= ~allowed.any(axis=1, keepdims=True)
    order = np.argsort(-np.where(allowed, q, -np.inf), axis=1, kind="stable")
    count = np.minimum(allowed.sum(axis=1), m)
    pick = np.floor(rng.random(len(q)) * count).astype(np.int64)
    return order[np.arange(len(q)), pick]


def random_legal(mask: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(B,) a uniformly random legal action per row (any action when none is legal)."""
    keys = np.where(mask | ~mask.any(axis=1, keepdims=True), rng.random(mask.shape), -1.0)
    return np.argmax(keys, axis=1)


def reinit_choice(q: np.ndarray, mask: np.ndarray, failed: np.ndarray, exclude: np.ndarray, top_m: int,
                  rng: np.random.Generator, base: np.ndarray | None = None) -> np.ndarray:
    """(B,) the decision: `base` (default the greedy `masked_argmax`) where the last move did not
    fail, `random_top_m` avoiding `exclude` (B,) where it did (`failed` (B,) bool). The random
    draw happens only when some row failed."""
    action = masked_argmax(q, mask) if base is None else base
    if failed.any():
        alt = random_top_m(q, mask, top_m, rng, exclude=exclude)
        action = np.where(failed, alt, action)
    return action


class ReinitPolicy:
    """The decision rule over B episodes, with the failure bookkeeping between decisions.

    start (B, 3) int: the episodes' start cells; size: cells per grid axis N; top_m: M;
    rng: the numpy Generator of the random choices; loops_are_failures: a flown move back to
    a visited cell is a failure (evaluation and flight) or not (training).
    Per decision: `decide(q, mask)`, then the caller flies or rejects the moves and calls
    `observe`. `reset(index, start)` starts new episodes in some slots.
    """

    ends_on_collision = False  # collided moves are rejected and replaced (up to the caller's limit)

    def __init__(self, start: np.ndarray, size: int, top_m: int, rng: np.random.Generator,
                 loops_are_failures: bool = True):
        start = np.asarray(start, dtype=np.int64)
        if start.ndim != 2 or start.shape[1] != 3:
            raise InputError(f"start cells must have shape (B, 3), got {start.shape}")
        if int(top_m) < 1:
            raise InputError(f"top_m must be >= 1, got {top_m}")
        b = start.shape[0]
        self.top_m, self.rng, self.loops_are_failures = int(top_m), rng, bool(loops_are_failures)
        self.failed = np.zeros(b, dtype=bool)
        self.exclude = np.zeros(b, dtype=np.int64)
        self.visited = np.zeros((b, size, size, size), dtype=bool) if self.loops_are_failures else None
        self.reset(np.arange(b), start)

    def reset(self, index, start: np.ndarray) -> None:
        """New episodes in slots `index` (int array) starting at `start` (len(index), 3)."""
        index = np.asarray(index, dtype=np.int64).reshape(-1)
        self.failed[index] = False
        if self.visited is not None:
            start = np.asarray(start, dtype=np.int64).reshape(-1, 3)
            self.visited[index] = False
            self.visited[index, start[:, 0], start[:, 1], start[:, 2]] = True

    def decide(self, q: np.ndarray, mask: np.ndarray, base: np.ndarray | None = None) -> np.ndarray:
        """(B,) actions for Q values q (B, 26) under the legal-move mask (B, 26) bool (see
        `reinit_choice`; `base` replaces the greedy choice, e.g. by an epsilon-greedy one)."""
        q, mask = np.asarray(q), np.asarray(mask, dtype=bool)
        if q.shape != (len(self.failed), N_ACTIONS) or mask.shape != q.shape:
            raise InputError(f"q and mask must have shape ({len(self.failed)}, {N_ACTIONS}), "
                             f"got {q.shape} and {mask.shape}")
        return reinit_choice(q, mask, self.failed, self.exclude, self.top_m, self.rng, base)

    def observe(self, action: np.ndarray, before: np.ndarray, after: np.ndarray, collided: np.ndarray,
                going_on: np.ndarray) -> np.ndarray:
        """Record the outcome of the moves `action` (B,): cells before and after (B, 3) (equal
        where the move was not flown), collided (B,) bool: rejected by the collision test,
        going_on (B,) bool: the episode continues. Returns (B,) bool: the move flew back to a
        cell visited before (always False without loops_are_failures)."""
        action = np.asarray(action, dtype=np.int64)
        moved = ~np.all(after - before == 0, axis=1)
        revisit = np.zeros(len(action), dtype=bool)
        if self.visited is not None:
            rows = np.arange(len(action))
            revisit = moved & self.visited[rows, after[:, 0], after[:, 1], after[:, 2]] & going_on
            self.visited[rows[moved], after[moved, 0], after[moved, 1], after[moved, 2]] = True
        self.failed = going_on & (collided | revisit)
        # after a loop, do not immediately undo the move back: avoid its reverse
        self.exclude = np.where(collided | ~moved, action, REVERSE[action])
        return revisit


class RawPolicy:
    """The raw rule over B episodes: `raw_argmax` of Q, nothing else. The mask passed to
    `decide` is ignored, nothing is rejected or redrawn, and the caller ends an episode on its
    first collided move (`ends_on_collision`). Same interface as `ReinitPolicy`."""

    ends_on_collision = True

    def __init__(self, start: np.ndarray, size: int | None = None):
        start = np.asarray(start, dtype=np.int64)
        if start.ndim != 2 or start.shape[1] != 3:
            raise InputError(f"start cells must have shape (B, 3), got {start.shape}")
        self.batch = start.shape[0]

    def reset(self, index, start: np.ndarray) -> None:
        """Nothing to forget (the rule keeps no state)."""

    def decide(self, q: np.ndarray, mask: np.ndarray | None = None, base: np.ndarray | None = None) -> np.ndarray:
        """(B,) argmax of q (B, 26) over all actions (`mask` and `base` are not used)."""
        q = np.asarray(q)
        if q.shape != (self.batch, N_ACTIONS):
            raise InputError(f"q must have shape ({self.batch}, {N_ACTIONS}), got {q.shape}")
        return raw_argmax(q)

    def observe(self, action, before, after, collided, going_on) -> np.ndarray:
        """Nothing is a failure to react to: returns (B,) False."""
        return np.zeros(self.batch, dtype=bool)


def make_policy(name: str, start: np.ndarray, size: int, top_m: int, rng: np.random.Generator,
                loops_are_failures: bool = True):
    """The decision rule `name` (POLICIES) over the episodes starting at `start` (B, 3):
    'masked' -> `ReinitPolicy(start, size, top_m, rng, loops_are_failures)`, 'raw' -> `RawPolicy`."""
    if name == "masked":
        return ReinitPolicy(start, size, top_m, rng, loops_are_failures=loops_are_failures)
    if name == "raw":
        return RawPolicy(start, size)
    raise InputError(f"unknown policy {name!r}; choose one of {', '.join(POLICIES)}")
