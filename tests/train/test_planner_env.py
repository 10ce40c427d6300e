"""The planner environment: rewards (eq. 3.4, navigation gain), termination, collision through the
lower level, batched == single, gymnasium's env checker."""

import numpy as np
import pytest

from train.planner_env import (
    COLLISION,
    RECOVERED,
    RUNNING,
    SUCCESS,
    TIMEOUT,
    BatchedPlannerEnv,
    PlannerEnv,
    PlannerEnvConfig,
    heading_error,
    truncated_gaussian_heading,
    variance_minimizing_gain,
)
from uav.constants import GRAVITY
from uav.errors import InputError
from uav.trajectory import TrajectoryGenerator, rest_state, thrust_cost
from uav.world import ACTIONS, Scenarios, generate_scenarios

N = 6


def action_of(move):
    return int(np.flatnonzero(np.all(ACTIONS == np.asarray(move), axis=1))[0])


def one(start, target, obstacles=(), n=N):
    occ = np.zeros((1, n, n, n), dtype=bool)
    for c in obstacles:
        occ[(0, *c)] = True
    return Scenarios(occ, np.array([start]), np.array([target]))


def make_env(sc, **kw):
    env = BatchedPlannerEnv(len(sc), PlannerEnvConfig(size=sc.size, **kw))
    env.reset(scenarios=sc)
    return env


def test_thrust_reward_is_eq_3_4_normalized_by_hover():
    env = make_env(one((2, 2, 2), (5, 5, 5)))
    gen = TrajectoryGenerator()
    _, r, term, trunc, info = env.step(np.array([action_of((1, 0, 0))]))
    seg = gen.generate(rest_state(np.array([[2.0, 2, 2]])), np.array([[3.0, 2, 2]]))
    hover = gen.mass * GRAVITY * (gen.horizon + 1)
    assert hover == pytest.approx(894.08, abs=0.01)
    expected = 0.5 * 0.0 + 0.5 * (-thrust_cost(seg)[0] / hover)
    assert r[0] == pytest.approx(expected, rel=1e-12)
    assert info["thrust_cost"][0] == pytest.approx(thrust_cost(seg)[0])
    assert not term[0] and not trunc[0] and info["outcome"][0] == RUNNING
    assert -1.05 < r[0] / 0.5 < -1.0  # a one-cell move costs a few percent more than hovering


def test_reaching_the_target_terminates_with_the_reach_reward():
    env = make_env(one((2, 2, 2), (3, 3, 2)))
    obs, r, term, trunc, info = env.step(np.array([action_of((1, 1, 0))]))
    assert term[0] and not trunc[0] and info["reached"][0] and info["outcome"][0] == SUCCESS
    assert r[0] == pytest.approx(0.5 * 10.0 - 0.5 * info["thrust_cost"][0] / env.hover_cost)
    # state follows the lower level: the vehicle ends (almost) at rest on the target centre
    rel = obs["state"][0, 0:3]  # target frame
    assert np.linalg.norm(rel) < 0.02 and np.linalg.norm(obs["state"][0, 3:6]) < 0.05
    # a finished slot is left untouched
    _, r2, term2, _, info2 = env.step(np.array([0]))
    assert r2[0] == 0.0 and not term2[0] and info2["thrust_cost"][0] == 0.0


def test_collision_with_an_obstacle_and_leaving_the_grid():
    sc = Scenarios.concatenate([one((2, 2, 2), (5, 5, 5), obstacles=[(3, 2, 2)]), one((0, 0, 0), (5, 5, 5))])
    env = make_env(sc)
    _, r, term, _, info = env.step(np.array([action_of((1, 0, 0)), action_of((-1, 0, 0))]))
    assert info["collided"].tolist() == [True, True]
    assert term.tolist() == [True, True]
    assert (info["outcome"] == COLLISION).all()
    np.testing.assert_allclose(r, 0.5 * -10.0 - 0.5 * info["thrust_cost"] / env.hover_cost)


def test_free_move_does_not_collide_next_to_obstacles():
    # obstacles beside the straight move (not on it): the rest-to-rest segment is a straight line
    env = make_env(one((2, 2, 2), (5, 5, 5), obstacles=[(3, 3, 2), (3, 1, 2), (2, 3, 2)]))
    _, _, term, _, info = env.step(np.array([action_of((1, 0, 0))]))
    assert not info["collided"][0] and not term[0]


def test_stay_mode_rejects_the_move_and_counts_failures():
    env = make_env(one((2, 2, 2), (2, 2, 4), obstacles=[(2, 2, 3)]), on_collision="stay", max_failures=1)
    before = env.observation()
    obs, r, term, trunc, info = env.step(np.array([action_of((0, 0, 1))]))
    assert info["collided"][0] and not term[0] and info["failures"][0] == 1
    np.testing.assert_array_equal(obs["grid"], before["grid"])
    np.testing.assert_array_equal(obs["state"], before["state"])
    # go around: (1,0,1) then (-1,0,1) reaches (2,2,4) -> RECOVERED (there was a failure)
    env.step(np.array([action_of((1, 0, 1))]))
    _, _, term, _, info = env.step(np.array([action_of((-1, 0, 1))]))
    assert term[0] and info["outcome"][0] == RECOVERED
    # a second failure beyond max_failures ends the episode as a collision
    env2 = make_env(one((2, 2, 2), (2, 2, 4), obstacles=[(2, 2, 3)]), on_collision="stay", max_failures=1)
    env2.step(np.array([action_of((0, 0, 1))]))
    _, _, term, _, info = env2.step(np.array([action_of((0, 0, 1))]))
    assert term[0] and info["outcome"][0] == COLLISION


def test_truncation_after_w_max_decisions():
    env = make_env(one((0, 0, 0), (5, 5, 5)), w_max=3)
    up, down = action_of((1, 0, 0)), action_of((-1, 0, 0))
    for k, a in enumerate([up, down, up]):
        _, _, term, trunc, info = env.step(np.array([a]))
        assert not term[0]
        assert trunc[0] == (k == 2)
    assert info["outcome"][0] == TIMEOUT and info["steps"][0] == 3


def test_navigation_gain_pieces():
    assert truncated_gaussian_heading(np.array([0.0]), 0.5, np.pi / 2)[0] == 0.0
    assert truncated_gaussian_heading(np.array([np.pi / 2 + 0.01]), 0.5, np.pi / 2)[0] == -1.0
    th = np.array([0.3])
    assert truncated_gaussian_heading(th, 0.5, np.pi / 2)[0] == pytest.approx(np.exp(-0.18) - 1)
    # the gain minimizes the variance of g X + (1 - g) Y for independent X, Y (brute force)
    rng = np.random.default_rng(0)
    vx, vy = 0.7, 0.2
    gs = np.linspace(0, 1, 1001)
    best = gs[np.argmin(gs ** 2 * vx + (1 - gs) ** 2 * vy)]
    assert variance_minimizing_gain(np.array([vx]), np.array([vy]))[0] == pytest.approx(best, abs=1e-3)
    # heading error: moving straight at the target is 0, straight away is pi
    th = heading_error(np.array([[1, 1, 1]]), np.array([[3, 1, 1]]))[0]
    assert th[action_of((1, 0, 0))] == pytest.approx(0.0, abs=1e-7)
    assert th[action_of((-1, 0, 0))] == pytest.approx(np.pi)
    assert th[action_of((1, 1, 0))] == pytest.approx(np.pi / 4)
    del rng


def test_navigation_gain_reward_matches_its_definition():
    sc = one((2, 2, 2), (5, 2, 2), obstacles=[(3, 3, 3)])
    env = make_env(sc, reward="navigation_gain")
    gen = TrajectoryGenerator()
    hover = env.hover_cost
    x0 = rest_state(np.array([[2.0, 2, 2]]))
    nb = np.array([2, 2, 2]) + ACTIONS
    costs = thrust_cost(gen.generate(np.repeat(x0, 26, axis=0), nb.astype(float)))
    legal = np.all((nb >= 0) & (nb < N), axis=1) & ~np.all(nb == (3, 3, 3), axis=1)
    excess = costs - hover
    r_e = -excess / excess[legal].max()
    th = heading_error(np.array([[2, 2, 2]]), np.array([[5, 2, 2]]))[0]
    r_d = truncated_gaussian_heading(th, np.deg2rad(30.0), np.deg2rad(90.0))
    g = r_e[legal].var() / (r_d[legal].var() + r_e[legal].var())
    a = action_of((1, 1, 0))
    _, r, _, _, info = env.step(np.array([a]))
    assert info["g"][0] == pytest.approx(g)
    assert r[0] == pytest.approx(0.5 * (-1.0 + g * r_d[a] + (1 - g) * r_e[a]))
    assert 0.0 < g < 1.0


@pytest.mark.parametrize("reward", ["thrust", "navigation_gain"])
def test_batched_equals_single(reward):
    sc = generate_scenarios(6, seed=3, size=N, obstacles=(0, 20))
    cfg = dict(size=N, reward=reward, w_max=12)
    batch = BatchedPlannerEnv(6, PlannerEnvConfig(**cfg))
    obs_b, _ = batch.reset(scenarios=sc)
    singles = [PlannerEnv(PlannerEnvConfig(**cfg)) for _ in range(6)]
    obs_s = [env.reset(options={"scenario": sc[i]})[0] for i, env in enumerate(singles)]
    rng = np.random.default_rng(7)
    alive = np.ones(6, dtype=bool)
    for _ in range(12):
        for i in range(6):
            np.testing.assert_array_equal(obs_b["grid"][i], obs_s[i]["grid"])
            np.testing.assert_allclose(obs_b["state"][i], obs_s[i]["state"], rtol=0, atol=1e-6)
        actions = rng.integers(0, 26, size=6)
        obs_b, r_b, te_b, tr_b, info_b = batch.step(actions)
        for i in range(6):
            if not alive[i]:
                continue
            o, r, te, tr, info = singles[i].step(int(actions[i]))
            obs_s[i] = o
            assert r == pytest.approx(r_b[i], rel=1e-9, abs=1e-12)
            assert (te, tr) == (bool(te_b[i]), bool(tr_b[i]))
            assert info["outcome"] == info_b["outcome"][i]
            alive[i] = not (te or tr)
        if not alive.any():
            break


def test_gymnasium_env_checker_passes():
    from gymnasium.utils.env_checker import check_env

    env = PlannerEnv(PlannerEnvConfig(size=N))
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert info["action_mask"].shape == (26,)


def test_bad_input_raises_input_error():
    env = make_env(one((2, 2, 2), (5, 5, 5)))
    with pytest.raises(InputError):
        env.step(np.array([26]))
    with pytest.raises(InputError):
        env.step(np.array([0, 1]))
    with pytest.raises(InputError):
        PlannerEnvConfig(reward="bogus")
    with pytest.raises(InputError):
        env.reset(scenarios=generate_scenarios(1, seed=0, size=4))


def test_one_world_mask_equals_the_batched_mask():
    """The one-world action mask (the rule's plain-Python form) equals `safe_action_mask` at
    free cells of dense worlds (next to obstacles and the grid's faces)."""
    from uav.moves import safe_action_mask
    from uav.world_families import family_scenarios

    sc = family_scenarios("dense", 3, 4, size=7)
    rng = np.random.default_rng(0)
    env = BatchedPlannerEnv(1, PlannerEnvConfig(size=7))
    for b in range(len(sc)):
        free = np.argwhere(~sc.occupancy[b])
        for cell in free[rng.choice(len(free), 25, replace=False)]:
            env.reset_envs(np.arange(1), Scenarios(sc.occupancy[b:b + 1], cell[None], sc.target[b:b + 1]))
            assert np.array_equal(env.action_mask(), safe_action_mask(sc.occupancy[b:b + 1], cell[None]))
