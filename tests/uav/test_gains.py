"""Tests of uav.gains: the GA improves on its initial population, reproducibly, with a fair fitness."""

import random

import numpy as np
import pytest

from uav.errors import InputError
from uav.gains import fitness, sample_moves, select_gains
from uav.trajectory import DEFAULT_Q, DEFAULT_R, DEFAULT_S, REACH_TOLERANCE, TrajectoryGenerator, thrust_cost


@pytest.fixture(scope="module")
def run_seed0():
    return select_gains(seed=0)


def test_ga_improves_strictly_over_initial_population(run_seed0):
    history = run_seed0.history
    assert [h["generation"] for h in history] == list(range(11))
    assert history[0]["evaluations"] == 10
    assert run_seed0.best_fitness > history[0]["best"]
    assert run_seed0.best_fitness >= max(h["best"] for h in history)


def test_ga_is_reproducible_and_leaves_global_random_alone(run_seed0):
    state = random.getstate()
    again = select_gains(seed=0)
    assert random.getstate() == state
    np.testing.assert_array_equal(again.scales, run_seed0.scales)
    assert again.history == run_seed0.history
    other = select_gains(seed=1)
    assert not np.array_equal(other.scales, run_seed0.scales)


def test_result_generator_uses_scaled_weights_and_reproduces_fitness(run_seed0):
    r = run_seed0
    c_q, c_r, c_s = r.scales
    np.testing.assert_allclose(r.generator.Q, c_q * DEFAULT_Q)
    np.testing.assert_allclose(r.generator.R, c_r * DEFAULT_R)
    np.testing.assert_allclose(r.generator.S, c_s * DEFAULT_S)
    moves = sample_moves(np.random.default_rng(0))
    assert fitness(r.generator, *moves) == pytest.approx(r.best_fitness, rel=1e-12)
    # the winner still reaches every sample waypoint within the tolerance
    seg = r.generator.generate(*moves)
    assert np.all(np.linalg.norm(seg.positions[:, -1] - moves[1], axis=1) < REACH_TOLERANCE)


def test_fitness_is_minus_thrust_cost_within_tolerance_and_penalizes_misses():
    x0, targets = sample_moves(np.random.default_rng(3), n_chains=4, moves_per_chain=2)
    gen = TrajectoryGenerator()
    assert fitness(gen, x0, targets) == pytest.approx(-np.mean(thrust_cost(gen.generate(x0, targets))))
    lazy = TrajectoryGenerator(S=1e-3 * DEFAULT_S)  # barely pulled to the target: misses
    seg = lazy.generate(x0, targets)
    miss = np.linalg.norm(seg.positions[:, -1] - targets, axis=1)
    assert np.mean(thrust_cost(seg)) < np.mean(thrust_cost(gen.generate(x0, targets)))  # cheaper...
    assert np.all(miss > REACH_TOLERANCE)
    expected = -np.mean(thrust_cost(seg) + 1000.0 * (miss / REACH_TOLERANCE - 1.0))
    assert fitness(lazy, x0, targets) == pytest.approx(expected)
    assert fitness(lazy, x0, targets) < fitness(gen, x0, targets)  # ...but loses


def test_sample_moves_are_one_cell_moves_from_previous_end_states():
    x0, targets = sample_moves(np.random.default_rng(4), n_chains=3, moves_per_chain=3)
    assert x0.shape == (9, 9) and targets.shape == (9, 3)
    step = np.abs(np.rint(targets - x0[:, :3]))
    assert np.all(step <= 1) and np.all(step.sum(axis=1) >= 1)
    np.testing.assert_array_equal(x0[:3, 3:], 0.0)  # chains start at rest
    assert np.all(np.abs(x0[3:, 3:]).max(axis=1) > 0)  # later moves start moving


@pytest.mark.parametrize("kwargs", [{"population": 1}, {"generations": 0}, {"cx_prob": 1.5},
                                    {"tol": 0.0}, {"penalty": -1.0}])
def test_bad_arguments_raise_value_error(kwargs):
    with pytest.raises(InputError):
        select_gains(**kwargs)
