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
- uniformly random legal moves (`random_legal`, training's exploration).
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

__all__ = ["NEG", "ReinitPolicy", "masked_argmax", "random_legal", "random_top_m", "reinit_choice"]

NEG = -1e9  # Q of illegal actions under the mask


def masked_argmax(q: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """(B,) best legal action; an all-illegal row (boxed in) falls back to the plain argmax."""
    has = mask.any(axis=1, keepdims=True)
    return np.argmax(np.where(mask | ~has, q, NEG), axis=1)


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
