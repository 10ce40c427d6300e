"""Tests of uav.planner_policy: the greedy choice, the top-M reinitialization, random legal
moves, and `ReinitPolicy` against the bookkeeping the evaluation and the training kept before
the rule had one home (frozen below)."""

import numpy as np
import pytest

from uav.errors import InputError
from uav.moves import REVERSE
from uav.planner_policy import ReinitPolicy, masked_argmax, random_legal, random_top_m, reinit_choice
from uav.world import ACTIONS


def test_action_selection_respects_the_mask():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(50, 26))
    mask = rng.random((50, 26)) < 0.3
    mask[0] = False  # boxed in: falls back to the plain argmax
    a = masked_argmax(q, mask)
    assert a[0] == np.argmax(q[0])
    for i in range(1, 50):
        if mask[i].any():
            assert mask[i, a[i]] and q[i, a[i]] == q[i][mask[i]].max()
    r = random_legal(mask, rng)
    assert all(mask[i, r[i]] for i in range(1, 50) if mask[i].any())
    exclude = masked_argmax(q, mask)
    for _ in range(5):
        t = random_top_m(q, mask, 3, rng, exclude=exclude)
        for i in range(1, 50):
            legal = np.flatnonzero(mask[i])
            if legal.size >= 2:
                assert t[i] != exclude[i] and mask[i, t[i]]
                others = legal[legal != exclude[i]]
                top = others[np.argsort(-q[i, others])][:3]
                assert t[i] in top
            elif legal.size == 1:
                assert t[i] == legal[0]  # the excluded move is taken when it is the only one


def test_ties_go_to_the_lower_action_index():
    q = np.zeros((1, 26))
    mask = np.ones((1, 26), dtype=bool)
    assert masked_argmax(q, mask)[0] == 0
    rng = np.random.default_rng(3)
    picks = {int(random_top_m(q, mask, 3, rng, exclude=np.array([1]))[0]) for _ in range(200)}
    assert picks == {0, 2, 3}


def test_reinit_choice_draws_only_after_a_failure():
    q = np.random.default_rng(1).normal(size=(4, 26))
    mask = np.ones((4, 26), dtype=bool)
    rng = np.random.default_rng(5)
    state = rng.bit_generator.state
    out = reinit_choice(q, mask, np.zeros(4, dtype=bool), np.zeros(4, dtype=np.int64), 3, rng)
    assert rng.bit_generator.state == state and np.array_equal(out, masked_argmax(q, mask))
    base = np.array([7, 7, 7, 7])
    out = reinit_choice(q, mask, np.array([False, True, False, False]), np.zeros(4, dtype=np.int64), 3, rng, base)
    assert out[0] == out[2] == out[3] == 7 and out[1] in np.argsort(-q[1])[:4]


# --- ReinitPolicy against the former bookkeeping -----------------------------------------
class FormerEvalBookkeeping:
    """train/eval_planner.py's rollout_dqn before the rule moved (failed / failed_action / visited)."""

    def __init__(self, start, n, top_m, rng, loops_are_failures):
        k = len(start)
        self.visited = np.zeros((k, n, n, n), dtype=bool)
        self.visited[np.arange(k), start[:, 0], start[:, 1], start[:, 2]] = True
        self.failed = np.zeros(k, dtype=bool)
        self.failed_action = np.zeros(k, dtype=np.int64)
        self.top_m, self.rng, self.loops = top_m, rng, loops_are_failures

    def decide(self, q, mask):
        action = masked_argmax(q, mask)
        if self.failed.any():
            alt = random_top_m(q, mask, self.top_m, self.rng, exclude=self.failed_action)
            action = np.where(self.failed, alt, action)
        return action

    def observe(self, action, before, cells, collided, live, newly):
        rows = np.arange(len(action))
        flown = live & ~collided
        revisit = flown & self.visited[rows, cells[:, 0], cells[:, 1], cells[:, 2]] & ~newly
        self.visited[rows[flown], cells[flown, 0], cells[flown, 1], cells[flown, 2]] = True
        self.failed = live & ~newly & (collided | (revisit if self.loops else False))
        moved_back = np.all(cells - before == 0, axis=1)
        self.failed_action = np.where(collided | moved_back, action, REVERSE[action])


def _random_walk(policy, former, seed, steps=60, k=16, n=6):
    """Drive both with the same Q values, masks and move outcomes; decisions must agree."""
    rng = np.random.default_rng(seed)
    cell = rng.integers(0, n, size=(k, 3))
    live = np.ones(k, dtype=bool)
    for _ in range(steps):
        q = rng.normal(size=(k, 26))
        mask = rng.random((k, 26)) < 0.6
        mask[rng.random(k) < 0.05] = False  # now and then boxed in
        a = policy.decide(q, mask)
        np.testing.assert_array_equal(a, former.decide(q, mask))
        nxt = cell + ACTIONS[a]
        inside = np.all((nxt >= 0) & (nxt < n), axis=1)
        collided = live & (~inside | (rng.random(k) < 0.15))
        before = cell.copy()
        fly = live & ~collided
        cell[fly] = nxt[fly]
        newly = live & (rng.random(k) < 0.03)
        policy.observe(a, before, cell, collided, live & ~newly)
        former.observe(a, before, cell, collided, live, newly)
        np.testing.assert_array_equal(policy.failed, former.failed)
        live &= ~newly
    return policy


@pytest.mark.parametrize("loops", [True, False])
def test_reinit_policy_equals_the_former_evaluation_bookkeeping(loops):
    for seed in range(4):
        start = np.random.default_rng(seed).integers(0, 6, size=(16, 3))
        policy = ReinitPolicy(start, 6, 3, np.random.default_rng(100 + seed), loops_are_failures=loops)
        former = FormerEvalBookkeeping(start, 6, 3, np.random.default_rng(100 + seed), loops)
        _random_walk(policy, former, seed)


def test_training_form_equals_the_former_training_rule():
    """Training: failed = collided and going on, the failed move excluded, epsilon-greedy base."""
    rng_a, rng_b, world = np.random.default_rng(7), np.random.default_rng(7), np.random.default_rng(8)
    k = 8
    policy = ReinitPolicy(np.zeros((k, 3), dtype=int), 4, 3, rng_a, loops_are_failures=False)
    failed, failed_action = np.zeros(k, dtype=bool), np.zeros(k, dtype=np.int64)
    cell = np.ones((k, 3), dtype=int)
    for _ in range(80):
        q, mask = world.normal(size=(k, 26)), world.random((k, 26)) < 0.5
        base = masked_argmax(q, mask)
        explore = rng_b.random(k) < 0.3
        assert np.array_equal(explore, rng_a.random(k) < 0.3)
        old = np.where(explore, random_legal(mask, rng_b), base)
        new = np.where(explore, random_legal(mask, rng_a), base)
        if failed.any():
            old = np.where(failed, random_top_m(q, mask, 3, rng_b, exclude=failed_action), old)
        new = policy.decide(q, mask, base=new)
        np.testing.assert_array_equal(new, old)
        collided, done = world.random(k) < 0.2, world.random(k) < 0.1
        after = np.where(collided[:, None], cell, cell + ACTIONS[new])
        policy.observe(new, cell, after, collided, ~done)
        failed, failed_action = collided & ~done, new
        np.testing.assert_array_equal(policy.failed, failed)
        policy.reset(np.flatnonzero(done), np.zeros((int(done.sum()), 3), dtype=int))


def test_loop_avoids_the_reverse_and_collision_avoids_the_move():
    policy = ReinitPolicy(np.array([[1, 1, 1]]), 4, 1, np.random.default_rng(0))
    plus = ACTIONS.tolist().index([0, 0, 1])
    minus = ACTIONS.tolist().index([0, 0, -1])
    q = np.zeros((1, 26))
    q[0, plus], q[0, minus] = 2.0, 1.0
    mask = np.ones((1, 26), dtype=bool)
    yes, no = np.array([True]), np.array([False])
    # collided: stays, the next choice (top-1 of the rest) avoids the move
    policy.observe(np.array([plus]), np.array([[1, 1, 1]]), np.array([[1, 1, 1]]), yes, yes)
    assert policy.failed[0] and policy.exclude[0] == plus and policy.decide(q, mask)[0] == minus
    # flown to (1, 1, 2), then back to the start: a loop; the next choice avoids 'plus', which would undo it
    policy.observe(np.array([plus]), np.array([[1, 1, 1]]), np.array([[1, 1, 2]]), no, yes)
    assert not policy.failed[0] and policy.decide(q, mask)[0] == plus
    revisit = policy.observe(np.array([minus]), np.array([[1, 1, 2]]), np.array([[1, 1, 1]]), no, yes)
    assert revisit[0] and policy.failed[0] and policy.exclude[0] == plus
    assert policy.decide(q, mask)[0] == minus
    # the last move of an episode is no failure
    policy.observe(np.array([plus]), np.array([[1, 1, 1]]), np.array([[1, 1, 2]]), no, no)
    assert not policy.failed[0]


def test_bad_input_raises_input_error():
    with pytest.raises(InputError):
        ReinitPolicy(np.zeros(3, dtype=int), 4, 3, np.random.default_rng(0))
    with pytest.raises(InputError):
        ReinitPolicy(np.zeros((1, 3), dtype=int), 4, 0, np.random.default_rng(0))
    policy = ReinitPolicy(np.zeros((2, 3), dtype=int), 4, 3, np.random.default_rng(0))
    with pytest.raises(InputError):
        policy.decide(np.zeros((3, 26)), np.ones((3, 26), dtype=bool))


# --- the raw rule and the heading rule ---------------------------------------------------
def test_raw_policy_is_the_plain_argmax_and_ignores_the_mask():
    from uav.planner_policy import RawPolicy, make_policy, raw_argmax

    rng = np.random.default_rng(4)
    q = rng.normal(size=(30, 26))
    mask = rng.random((30, 26)) < 0.3
    raw = make_policy("raw", np.zeros((30, 3), dtype=np.int64), 6, 3, rng)
    assert isinstance(raw, RawPolicy) and raw.ends_on_collision
    state = rng.bit_generator.state
    a = raw.decide(q, mask)
    assert rng.bit_generator.state == state  # no random draw, ever
    np.testing.assert_array_equal(a, np.argmax(q, axis=1))
    np.testing.assert_array_equal(a, raw_argmax(q))
    assert (~mask[np.arange(30), a]).any()  # it does pick illegal moves where Q says so
    collided = np.ones(30, dtype=bool)
    assert not raw.observe(a, np.zeros((30, 3)), np.zeros((30, 3)), collided, collided).any()
    np.testing.assert_array_equal(raw.decide(q, mask), a)  # a collision changes nothing
    masked = make_policy("masked", np.zeros((30, 3), dtype=np.int64), 6, 3, rng)
    assert isinstance(masked, ReinitPolicy) and not masked.ends_on_collision
    with pytest.raises(InputError, match="unknown policy"):
        make_policy("greedy", np.zeros((2, 3), dtype=np.int64), 6, 3, rng)
    with pytest.raises(InputError):
        raw.decide(q[:, :5])


def test_heading_q_is_minus_the_angle_to_the_target():
    from uav.planner_policy import heading_q

    cell = np.array([[0, 0, 0], [2, 2, 2], [3, 1, 4]])
    target = np.array([[4, 0, 0], [0, 0, 0], [3, 1, 4]])
    q = heading_q(cell, target)
    assert q.shape == (3, 26) and np.all(q <= 0) and np.all(q >= -np.pi)
    best = np.argmax(q, axis=1)
    np.testing.assert_array_equal(ACTIONS[best[0]], [1, 0, 0])
    np.testing.assert_array_equal(ACTIONS[best[1]], [-1, -1, -1])
    assert q[0, best[0]] == 0.0 and np.isclose(q[0].min(), -np.pi)
    np.testing.assert_allclose(q[0, np.flatnonzero(np.all(ACTIONS == [0, 1, 0], axis=1))], -np.pi / 2)
    np.testing.assert_array_equal(q[2], np.zeros(26))  # on the target: no preference
    d = np.array([1.0, 2.0, -2.0])  # independent check of one entry
    a = ACTIONS[5].astype(float)
    want = -np.arccos(d @ a / np.linalg.norm(d) / np.linalg.norm(a))
    assert np.isclose(heading_q(np.zeros((1, 3), int), d[None].astype(int))[0, 5], want)
