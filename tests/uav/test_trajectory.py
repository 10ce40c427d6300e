"""Tests of uav.trajectory: discretization, dynamics, optimality, reaching, thrust, dense positions."""

import itertools

import numpy as np
import pytest
from scipy.linalg import expm, sqrtm

from uav.constants import GRAVITY
from uav.errors import InputError
from uav.trajectory import (
    DEFAULT_MASS,
    REACH_TOLERANCE,
    Segment,
    TrajectoryGenerator,
    continuous_model,
    dense_positions,
    diagonal_weights,
    discretize,
    rest_state,
    thrust,
    thrust_cost,
)

NEIGHBOURS = np.array([d for d in itertools.product((-1, 0, 1), repeat=3) if any(d)], dtype=float)


def random_moving_states(rng, n):
    return np.concatenate([rng.uniform(0, 10, (n, 3)), rng.uniform(-1, 1, (n, 3)),
                           rng.uniform(-3, 3, (n, 3))], axis=1)


def random_psd(rng, n, rank=None):
    m = rng.normal(size=(n, rank or n))
    return m @ m.T


@pytest.mark.parametrize("h", [0.01, 0.1, 0.73])
def test_discretization_equals_expm_of_augmented_matrix(h):
    a, b = continuous_model()
    aug = np.zeros((12, 12))
    aug[:9, :9] = a
    aug[:9, 9:] = b
    e = expm(aug * h)
    a_d, b_d = discretize(h)
    np.testing.assert_allclose(a_d, e[:9, :9], rtol=0, atol=1e-13)
    np.testing.assert_allclose(b_d, e[:9, 9:], rtol=0, atol=1e-13)


def test_states_obey_discrete_dynamics_exactly():
    rng = np.random.default_rng(0)
    gen = TrajectoryGenerator()
    x0 = random_moving_states(rng, 64)
    segs = [gen.generate(x0, x0[:, :3] + NEIGHBOURS[rng.integers(0, 26, 64)]),
            gen.generate_through(x0, rng.uniform(0, 10, (64, 2, 3)), np.array([8, 20]))]
    for seg in segs:
        np.testing.assert_array_equal(seg.states[:, 0], x0)
        pred = seg.states[:, :-1] @ gen.A_d.T + seg.jerks @ gen.B_d.T
        assert np.max(np.abs(seg.states[:, 1:] - pred)) < 1e-9


def test_reaches_every_neighbour_from_rest_and_stops():
    rng = np.random.default_rng(1)
    gen = TrajectoryGenerator()
    start = rng.uniform(0, 10, (26, 3))
    seg = gen.generate(rest_state(start), start + NEIGHBOURS)
    miss = np.linalg.norm(seg.positions[:, -1] - (start + NEIGHBOURS), axis=1)
    assert np.all(miss < REACH_TOLERANCE)
    assert np.all(np.linalg.norm(seg.velocities[:, -1], axis=1) < 0.05)
    # moderate thrust: within 20 % of hover for every sample
    mg = DEFAULT_MASS * GRAVITY
    assert np.all(np.abs(seg.thrust - mg) < 0.2 * mg)


def test_reaches_target_from_states_left_by_previous_segments():
    rng = np.random.default_rng(2)
    gen = TrajectoryGenerator()
    x = rest_state(np.zeros((26, 3)))
    target = NEIGHBOURS.copy()
    for _ in range(12):  # chains of planner moves, each starting where the last one ended
        seg = gen.generate(x, target)
        assert np.all(np.linalg.norm(seg.positions[:, -1] - target, axis=1) < REACH_TOLERANCE)
        x = seg.final_states
        target = target + NEIGHBOURS[rng.integers(0, 26, 26)]


def test_reaches_target_from_arbitrary_moving_state():
    rng = np.random.default_rng(3)
    gen = TrajectoryGenerator()
    x0 = random_moving_states(rng, 500)  # |v| up to 1.7 m/s, |a| up to 5.2 m/s^2
    target = x0[:, :3] + NEIGHBOURS[rng.integers(0, 26, 500)]
    seg = gen.generate(x0, target)
    assert np.all(np.linalg.norm(seg.positions[:, -1] - target, axis=1) < REACH_TOLERANCE)


def test_multi_waypoint_passes_each_waypoint_at_its_step():
    rng = np.random.default_rng(4)
    gen = TrajectoryGenerator(horizon=60)
    x0 = rest_state(rng.uniform(0, 10, (100, 3)))
    moves = NEIGHBOURS[rng.integers(0, 26, (100, 3))]
    waypoints = x0[:, None, :3] + np.cumsum(moves, axis=1)
    steps = np.array([20, 40, 60])
    seg = gen.generate_through(x0, waypoints, steps)
    miss = np.linalg.norm(seg.positions[:, steps] - waypoints, axis=2)
    assert np.all(miss < REACH_TOLERANCE)
    # and it does not stop at the intermediate waypoints when the path goes straight on
    straight = np.all(moves[:, 0] == moves[:, 1], axis=1)
    assert np.all(np.linalg.norm(seg.velocities[straight, 20], axis=1) > 0.2)


def reference_lstsq_jerks(gen, x0, waypoints, steps):
    """Problem 2 of the module docstring as one least-squares problem in u (3H)."""
    H, A, B = gen.horizon, gen.A_d, gen.B_d
    # lifted dynamics: x_i = A^i x0 + sum_j A^(i-1-j) B u_j
    lift_x0 = [np.linalg.matrix_power(A, i) for i in range(H + 1)]
    lift_u = np.zeros((H + 1, 9, 3 * H))
    for i in range(1, H + 1):
        for j in range(i):
            lift_u[i, :, 3 * j:3 * j + 3] = np.linalg.matrix_power(A, i - 1 - j) @ B
    rows, rhs = [], []

    def add(weight, sel, i, ref):  # residual weight^(1/2) (sel x_i - ref)
        root = np.real(sqrtm(weight))
        rows.append(root @ sel @ lift_u[i])
        rhs.append(root @ (ref - sel @ lift_x0[i] @ x0))

    def active(i):
        for k, t in enumerate(steps):
            if t >= i:
                return waypoints[k]
        return waypoints[-1]

    state_ref = lambda p: np.concatenate([p, np.zeros(6)])  # noqa: E731
    for i in range(1, H):
        add(gen.Q, np.eye(9), i, state_ref(active(i)))
    for k, t in enumerate(steps):
        if t < H:
            add(gen.S[:3, :3], np.eye(9)[:3], t, waypoints[k])
    add(gen.S, np.eye(9), H, state_ref(waypoints[-1]))
    for j in range(H):
        sel = np.zeros((3, 3 * H))
        sel[:, 3 * j:3 * j + 3] = np.eye(3)
        root = np.real(sqrtm(gen.R))
        rows.append(root @ sel)
        rhs.append(np.zeros(3))
    u, *_ = np.linalg.lstsq(np.concatenate(rows), np.concatenate(rhs), rcond=None)
    return u.reshape(H, 3)


@pytest.mark.parametrize("steps", [(6,), (2, 4, 6), (1, 3), (5,)])
def test_riccati_solution_equals_direct_least_squares(steps):
    rng = np.random.default_rng(5)
    gen = TrajectoryGenerator(h=0.3, horizon=6, Q=random_psd(rng, 9, rank=5),
                              R=random_psd(rng, 3) + 0.1 * np.eye(3), S=random_psd(rng, 9) * 10)
    x0 = rng.normal(size=(3, 9))
    waypoints = rng.normal(size=(3, len(steps), 3)) * 2
    seg = gen.generate_through(x0, waypoints, np.array(steps))
    for n in range(3):
        u_ref = reference_lstsq_jerks(gen, x0[n], waypoints[n], steps)
        np.testing.assert_allclose(seg.jerks[n], u_ref, rtol=1e-7, atol=1e-8 * np.max(np.abs(u_ref)))


def test_lifted_maps_equal_feedback_law_of_eq_3_19():
    rng = np.random.default_rng(6)
    gen = TrajectoryGenerator()
    steps = np.array([5, 12, 20])
    sol = gen.solution(steps)
    x0 = random_moving_states(rng, 8)
    w = rng.uniform(0, 10, (8, 3, 3))
    seg = gen.generate_through(x0, w, steps)
    x = x0
    for i in range(gen.horizon):
        u = -x @ sol.feedback[i].T + w.reshape(8, -1) @ sol.feedforward[i].T
        np.testing.assert_allclose(u, seg.jerks[:, i], rtol=1e-9, atol=1e-9)
        x = x @ gen.A_d.T + u @ gen.B_d.T
        np.testing.assert_allclose(x, seg.states[:, i + 1], rtol=1e-9, atol=1e-9)


def test_hover_segment_needs_mg_at_every_step():
    gen = TrajectoryGenerator()
    p = np.array([[1.0, 2.0, -3.0], [0.0, 0.0, 0.0]])
    seg = gen.generate(rest_state(p), p)
    np.testing.assert_allclose(seg.jerks, 0.0, atol=1e-12)
    np.testing.assert_allclose(seg.positions, np.broadcast_to(p[:, None], seg.positions.shape), atol=1e-12)
    np.testing.assert_allclose(seg.thrust, DEFAULT_MASS * GRAVITY, rtol=1e-12)
    np.testing.assert_allclose(thrust_cost(seg), (gen.horizon + 1) * DEFAULT_MASS * GRAVITY, rtol=1e-12)


def test_thrust_hand_values():
    m, g = 2.0, GRAVITY
    acc = np.array([[0, 0, 0], [0, 0, -g], [0, 0, g], [3, 4, g], [3, 0, g - 4], [0, 0, 1.0]])
    np.testing.assert_allclose(thrust(acc, m), [m * g, 2 * m * g, 0.0, 5 * m, 5 * m, m * (g - 1)],
                               atol=1e-12)


def test_thrust_cost_is_l1_norm_of_thrust_sequence():
    rng = np.random.default_rng(7)
    gen = TrajectoryGenerator()
    x0 = random_moving_states(rng, 4)
    seg = gen.generate(x0, x0[:, :3] + 1.0)
    expected = [sum(DEFAULT_MASS * np.linalg.norm(a - [0, 0, GRAVITY]) for a in s[:, 6:9]) for s in seg.states]
    np.testing.assert_allclose(thrust_cost(seg), expected, rtol=1e-12)
    assert seg.thrust.shape == (4, gen.horizon + 1)


def test_batched_equals_one_at_a_time():
    rng = np.random.default_rng(8)
    gen = TrajectoryGenerator()
    x0 = random_moving_states(rng, 7)
    w = rng.uniform(0, 10, (7, 2, 3))
    steps = np.array([10, 20])
    batch = gen.generate_through(x0, w, steps)
    for n in range(7):
        one = gen.generate_through(x0[n:n + 1], w[n:n + 1], steps)
        np.testing.assert_allclose(one.states[0], batch.states[n], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(one.jerks[0], batch.jerks[n], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(one.thrust[0], batch.thrust[n], rtol=1e-12)


def test_dense_positions_match_steps_and_continuous_flow():
    rng = np.random.default_rng(9)
    gen = TrajectoryGenerator()
    x0 = random_moving_states(rng, 5)
    seg = gen.generate(x0, x0[:, :3] + NEIGHBOURS[:5])
    s = 4
    dense = dense_positions(seg, s)
    assert dense.shape == (5, gen.horizon * s + 1, 3)
    np.testing.assert_allclose(dense[:, ::s], seg.positions, rtol=0, atol=1e-12)
    a, b = continuous_model()
    aug = np.zeros((12, 12))
    aug[:9, :9] = a
    aug[:9, 9:] = b
    for j in range(1, s):  # exact flow over a fraction of the step, from scipy's expm
        e = expm(aug * gen.h * j / s)
        flow = seg.states[:, :-1] @ e[:9, :9].T + seg.jerks @ e[:9, 9:].T
        np.testing.assert_allclose(dense[:, j:-1:s], flow[..., :3], rtol=0, atol=1e-12)
    np.testing.assert_allclose(dense_positions(seg, 1), seg.positions)


@pytest.mark.parametrize("call", [
    lambda g: g.generate(np.zeros((2, 6)), np.zeros((2, 3))),
    lambda g: g.generate(np.zeros(9), np.zeros(3)),
    lambda g: g.generate(np.zeros((2, 9)), np.zeros((3, 3))),
    lambda g: g.generate(np.full((2, 9), np.nan), np.zeros((2, 3))),
    lambda g: g.generate(np.zeros((2, 9)), np.array([[0, 0, np.inf]] * 2)),
    lambda g: g.generate_through(np.zeros((2, 9)), np.zeros((2, 2, 3)), np.array([10])),
    lambda g: g.generate_through(np.zeros((2, 9)), np.zeros((2, 2, 3)), np.array([10, 5])),
    lambda g: g.generate_through(np.zeros((2, 9)), np.zeros((2, 1, 3)), np.array([99])),
    lambda g: g.generate_through(np.zeros((2, 9)), np.zeros((2, 1, 3)), np.array([2.5])),
    lambda g: dense_positions(g.generate(np.zeros((1, 9)), np.zeros((1, 3))), 0),
    lambda g: thrust(np.zeros((4, 2))),
    lambda g: thrust(np.zeros((4, 3)), mass=-1.0),
    lambda g: TrajectoryGenerator(h=0.0),
    lambda g: TrajectoryGenerator(horizon=0),
    lambda g: TrajectoryGenerator(Q=np.eye(8)),
    lambda g: TrajectoryGenerator(Q=np.triu(np.ones((9, 9)))),
    lambda g: TrajectoryGenerator(S=-np.eye(9)),
    lambda g: TrajectoryGenerator(R=np.zeros((3, 3))),
    lambda g: TrajectoryGenerator(mass=np.nan),
    lambda g: diagonal_weights(1.0, -1.0, 0.0),
])
def test_bad_input_raises_value_error(call):
    gen = TrajectoryGenerator()
    with pytest.raises(InputError):
        call(gen)


def test_segment_accessors():
    gen = TrajectoryGenerator()
    seg = gen.generate(rest_state(np.zeros((2, 3))), np.ones((2, 3)))
    assert isinstance(seg, Segment)
    assert seg.states.shape == (2, 21, 9) and seg.jerks.shape == (2, 20, 3)
    np.testing.assert_allclose(seg.times, 0.1 * np.arange(21))
    np.testing.assert_array_equal(seg.final_states, seg.states[:, -1])
