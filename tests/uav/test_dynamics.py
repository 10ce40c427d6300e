"""Tests of uav.dynamics against closed forms, conservation laws and a scipy reference."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from uav.constants import E3, GRAVITY
from uav.dynamics import INTEGRATORS, Quadrotor, QuadrotorParams, QuadState
from uav.errors import InputError
from uav.so3 import expm_so3, hat, orthonormality_error, rotation_from_euler

PARAMS = QuadrotorParams()
J = np.array(PARAMS.inertia)


def random_state(batch, rng, rate_scale=1.0):
    state = QuadState.hover(batch, position=rng.normal(0.0, 5.0, (batch, 3)))
    state.velocity[:] = rng.normal(0.0, 2.0, (batch, 3))
    state.rotation[:] = rotation_from_euler(*rng.uniform(-1.0, 1.0, (3, batch)))
    state.body_rate[:] = rng.normal(0.0, rate_scale, (batch, 3))
    return state


def run(model, state, thrust, torque, dt, n, **kw):
    for _ in range(n):
        state = model.step(state, thrust, torque, dt, **kw)
    return state


# ---------------------------------------------------------------- parameters and state
def test_params_defaults_and_hover_thrust():
    assert PARAMS.mass == 4.34
    assert PARAMS.inertia == (0.0820, 0.0845, 0.1377)  # not the dissertation's 0.820 typo
    assert PARAMS.hover_thrust == pytest.approx(4.34 * GRAVITY)
    assert PARAMS.thrust_min >= 0.0
    assert PARAMS.thrust_max > PARAMS.hover_thrust
    np.testing.assert_array_equal(PARAMS.inertia_matrix, np.diag(J))


@pytest.mark.parametrize(
    "kwargs",
    [
        {"mass": 0.0},
        {"inertia": (0.1, -0.1, 0.1)},
        {"thrust_min": -1.0},
        {"thrust_max": 0.0},
        {"torque_max": (1.0, 1.0)},
        {"arm_length": float("nan")},
    ],
)
def test_params_reject_bad_values(kwargs):
    with pytest.raises(InputError):
        QuadrotorParams(**kwargs)


def test_mixer_round_trip_and_hover_split():
    rng = np.random.default_rng(3)
    thrust = rng.uniform(10.0, 80.0, 6)
    torque = rng.normal(0.0, 0.5, (6, 3))
    rotors = PARAMS.rotor_thrusts(thrust, torque)
    wrench = rotors @ PARAMS.mixer.T
    np.testing.assert_allclose(wrench[:, 0], thrust, rtol=1e-12)
    np.testing.assert_allclose(wrench[:, 1:], torque, atol=1e-12)
    hover = PARAMS.rotor_thrusts(np.array([PARAMS.hover_thrust]), np.zeros((1, 3)))
    np.testing.assert_allclose(hover, PARAMS.hover_thrust / 4.0, rtol=1e-12)


def test_state_vector_round_trip_and_layout():
    rng = np.random.default_rng(0)
    state = random_state(4, rng)
    vec = state.to_vector()
    assert vec.shape == (4, 18)
    np.testing.assert_array_equal(vec[:, 0:3], state.position)
    np.testing.assert_array_equal(vec[:, 3:6], state.velocity)
    np.testing.assert_array_equal(vec[:, 6:9], state.rotation[:, 0, :])  # row-major R
    np.testing.assert_array_equal(vec[:, 15:18], state.body_rate)
    back = QuadState.from_vector(vec)
    for name in ("position", "velocity", "rotation", "body_rate"):
        np.testing.assert_array_equal(getattr(back, name), getattr(state, name))
    copy = state.copy()
    copy.position[0, 0] += 1.0
    assert copy.position[0, 0] != state.position[0, 0]
    assert state.batch_size == 4


def test_state_rejects_bad_shapes_and_values():
    with pytest.raises(InputError, match="rotation"):
        QuadState(np.zeros((2, 3)), np.zeros((2, 3)), np.zeros((3, 3, 3)), np.zeros((2, 3)))
    with pytest.raises(InputError, match="shape"):
        QuadState.from_vector(np.zeros((2, 17)))
    with pytest.raises(InputError, match="NaN"):
        QuadState.from_vector(np.full((1, 18), np.nan))
    with pytest.raises(InputError):
        QuadState.hover(0)
    with pytest.raises(InputError):
        QuadState.hover(2, position=np.zeros((3, 3)))


def test_hover_constructor():
    state = QuadState.hover(3, position=[1.0, 2.0, -10.0])
    np.testing.assert_array_equal(state.position, np.tile([1.0, 2.0, -10.0], (3, 1)))
    np.testing.assert_array_equal(state.rotation, np.broadcast_to(np.eye(3), (3, 3, 3)))
    assert not state.velocity.any() and not state.body_rate.any()
    assert state.is_finite().all()


# ---------------------------------------------------------------- closed forms
@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_hover_keeps_vehicle_still(integrator):
    model = Quadrotor(PARAMS, integrator=integrator)
    start = QuadState.hover(3, position=[1.0, -2.0, -5.0])
    state = run(model, start, np.full(3, PARAMS.hover_thrust), np.zeros((3, 3)), 0.01, 2000)
    np.testing.assert_allclose(state.position, start.position, rtol=0, atol=1e-12)
    np.testing.assert_allclose(state.velocity, 0.0, atol=1e-12)
    np.testing.assert_allclose(state.rotation, start.rotation, atol=1e-14)
    np.testing.assert_allclose(state.body_rate, 0.0, atol=1e-14)
    assert not model.last_saturated.any()


def test_hover_needs_exactly_mg():
    model = Quadrotor(PARAMS)
    state = run(model, QuadState.hover(1), PARAMS.hover_thrust * 1.01, np.zeros(3), 0.01, 100)
    assert state.position[0, 2] < -1e-2  # 1% more thrust climbs (z down)


@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_free_fall_matches_closed_form(integrator):
    rng = np.random.default_rng(1)
    start = random_state(4, rng)
    dt, n = 0.01, 300
    state = run(Quadrotor(PARAMS, integrator=integrator), start, 0.0, np.zeros(3), dt, n)
    t = dt * n
    expected_p = start.position + start.velocity * t + 0.5 * GRAVITY * E3 * t**2
    expected_v = start.velocity + GRAVITY * E3 * t
    if integrator == "rkmk4":  # exact for quadratic motion up to rounding
        np.testing.assert_allclose(state.position, expected_p, rtol=0, atol=1e-10)
    else:  # explicit Euler: position lags by g t dt / 2
        np.testing.assert_allclose(state.position, expected_p, rtol=0, atol=0.5 * GRAVITY * t * dt + 1e-9)
    np.testing.assert_allclose(state.velocity, expected_v, rtol=0, atol=1e-10)


def test_external_force_adds_to_gravity():
    force = np.array([[4.34, -8.68, 0.0], [0.0, 0.0, -2 * PARAMS.hover_thrust]])
    dt, n = 0.01, 200
    state = run(Quadrotor(PARAMS), QuadState.hover(2), 0.0, np.zeros(3), dt, n, force=force)
    t = dt * n
    expected = 0.5 * (GRAVITY * E3 + force / PARAMS.mass) * t**2
    np.testing.assert_allclose(state.position, expected, atol=1e-10)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_constant_torque_about_principal_axis(axis):
    torque = np.zeros((1, 3))
    torque[0, axis] = 0.02  # N m, inside every axis limit
    dt, n = 0.01, 250
    state = run(Quadrotor(PARAMS), QuadState.hover(1), PARAMS.hover_thrust, torque, dt, n)
    t = dt * n
    accel = 0.02 / J[axis]
    rate = np.zeros(3)
    rate[axis] = accel * t
    rotvec = np.zeros(3)
    rotvec[axis] = 0.5 * accel * t**2
    np.testing.assert_allclose(state.body_rate[0], rate, atol=1e-12)
    np.testing.assert_allclose(state.rotation[0], expm_so3(rotvec), atol=1e-12)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_torque_free_principal_spin_is_constant(axis):
    start = QuadState.hover(1)
    start.body_rate[0, axis] = 3.0  # rad/s
    dt, n = 0.01, 500
    state = run(Quadrotor(PARAMS), start, PARAMS.hover_thrust, np.zeros(3), dt, n)
    np.testing.assert_allclose(state.body_rate[0], start.body_rate[0], atol=1e-13)
    rotvec = start.body_rate[0] * dt * n
    np.testing.assert_allclose(state.rotation[0], expm_so3(rotvec), atol=1e-11)


def test_torque_free_tumble_conserves_energy_and_world_momentum():
    rng = np.random.default_rng(7)
    start = random_state(3, rng, rate_scale=2.0)
    model = Quadrotor(PARAMS)

    def invariants(s):
        energy = 0.5 * np.sum(J * s.body_rate**2, axis=1)
        momentum = np.einsum("bij,bj->bi", s.rotation, J * s.body_rate)  # R J Omega
        return energy, momentum

    e0, m0 = invariants(start)
    state = run(model, start, 0.0, np.zeros(3), 0.002, 2500)  # 5 s of tumbling
    e1, m1 = invariants(state)
    # Stated tolerances (|Omega| ~ 3 rad/s, dt = 2 ms, 2500 steps): energy 1e-11 relative,
    # world angular momentum 1e-10 of |R J Omega|; measured 4e-15 and 3e-12.
    np.testing.assert_allclose(e1, e0, rtol=1e-11)
    np.testing.assert_allclose(m1, m0, rtol=0, atol=1e-10 * np.linalg.norm(m0, axis=1).max())
    assert np.abs(state.body_rate - start.body_rate).max() > 0.1  # it really tumbled


def _reference_solution(start, thrust, torque, t_end):
    """High-accuracy scipy solution of eq. 3.5 for one vehicle (R as 9 free components)."""

    def rhs(_, x):
        rot = x[6:15].reshape(3, 3)
        w = x[15:18]
        acc = GRAVITY * E3 - thrust / PARAMS.mass * rot[:, 2]
        rdot = rot @ hat(w)
        wdot = (torque - np.cross(w, J * w)) / J
        return np.concatenate([x[3:6], acc, rdot.ravel(), wdot])

    sol = solve_ivp(rhs, (0.0, t_end), start.to_vector()[0], method="DOP853", rtol=1e-13, atol=1e-13)
    return sol.y[:, -1]


@pytest.mark.parametrize("integrator, order", [("rkmk4", 4), ("lie_euler", 1)])
def test_convergence_order_against_scipy(integrator, order):
    rng = np.random.default_rng(11)
    start = random_state(1, rng, rate_scale=1.5)
    thrust, torque, t_end = 45.0, np.array([0.3, -0.2, 0.02]), 0.8
    ref = _reference_solution(start, thrust, torque, t_end)
    model = Quadrotor(PARAMS, integrator=integrator)
    errors = []
    for n in (40, 80):
        s = run(model, start, thrust, torque[None], t_end / n, n)
        errors.append(np.abs(s.to_vector()[0] - ref).max())
    observed = np.log2(errors[0] / errors[1])
    assert abs(observed - order) < 0.3, (errors, observed)


# ---------------------------------------------------------------- SO(3) drift
def _orthonormality_after(n_steps, integrator):
    rng = np.random.default_rng(5)
    state = random_state(2, rng, rate_scale=1.0)
    model = Quadrotor(PARAMS, integrator=integrator)
    torque = np.zeros((2, 3))  # torque-free tumbling: R keeps turning, rates stay bounded
    for _ in range(n_steps):
        model.step(state, 30.0, torque, 0.01, out=state)
    return orthonormality_error(state.rotation).max()


# Stated bound: ||R^T R - I||_F <= 1e-15 per step (measured ~1e-13 after 1e5 steps).
@pytest.mark.slow
@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_rotation_stays_orthonormal_1e5_steps(integrator):
    assert _orthonormality_after(100_000, integrator) < 1e-10


@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_rotation_stays_orthonormal_1e4_steps(integrator):
    assert _orthonormality_after(10_000, integrator) < 1e-11


def test_additive_update_would_fail_the_drift_bound():
    # The bound is meaningful: a naive R += dt R hat(Omega) update leaves SO(3) at once.
    rot, w = np.eye(3), np.array([1.0, -2.0, 0.5])
    for _ in range(100):
        rot = rot + 0.01 * rot @ hat(w)
    assert orthonormality_error(rot) > 1e-3


# ---------------------------------------------------------------- batching, in-place
@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_batched_equals_per_vehicle(integrator):
    rng = np.random.default_rng(2)
    batch = 6
    start = random_state(batch, rng, rate_scale=2.0)
    thrust = rng.uniform(0.0, 80.0, batch)
    torque = rng.normal(0.0, 0.5, (batch, 3))
    force = rng.normal(0.0, 5.0, (batch, 3))
    model = Quadrotor(PARAMS, integrator=integrator)
    together = run(model, start, thrust, torque, 0.01, 20, force=force).to_vector()
    for i in range(batch):
        one = QuadState.from_vector(start.to_vector()[i : i + 1])
        alone = run(model, one, thrust[i : i + 1], torque[i : i + 1], 0.01, 20, force=force[i : i + 1])
        np.testing.assert_allclose(alone.to_vector()[0], together[i], rtol=1e-13, atol=1e-13)


def test_in_place_step_matches_new_state():
    rng = np.random.default_rng(4)
    start = random_state(5, rng)
    model = Quadrotor(PARAMS)
    fresh = model.step(start, 40.0, np.full(3, 0.01), 0.02)
    buf = start.copy()
    result = model.step(buf, 40.0, np.full(3, 0.01), 0.02, out=buf)
    assert result is buf
    np.testing.assert_array_equal(buf.to_vector(), fresh.to_vector())
    assert not np.array_equal(start.to_vector(), fresh.to_vector())  # input left untouched


def test_external_torque_matches_commanded_torque():
    rng = np.random.default_rng(6)
    start = random_state(3, rng)
    model = Quadrotor(PARAMS)
    tau = np.array([0.1, -0.2, 0.01])
    a = model.step(start, 40.0, tau, 0.01)
    b = model.step(start, 40.0, np.zeros(3), 0.01, torque_ext=tau)
    np.testing.assert_allclose(a.to_vector(), b.to_vector(), atol=1e-15)


# ---------------------------------------------------------------- saturation, validation
def test_saturation_honours_limits():
    model = Quadrotor(PARAMS)
    limits = np.array(PARAMS.torque_max)
    thrust = np.array([-5.0, 1e3, 40.0, 40.0])
    torque = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [100.0, -100.0, 1.0], [0.01, 0.01, 0.01]])
    f, tau, saturated = model.saturate(thrust, torque)
    np.testing.assert_array_equal(f, [PARAMS.thrust_min, PARAMS.thrust_max, 40.0, 40.0])
    np.testing.assert_array_equal(tau[2], [limits[0], -limits[1], limits[2]])
    np.testing.assert_array_equal(tau[3], torque[3])
    np.testing.assert_array_equal(saturated, [True, True, True, False])
    # Stepping with out-of-range commands equals stepping with the clipped ones.
    start = QuadState.hover(4)
    clipped = model.step(start, f, tau, 0.01)
    assert not model.last_saturated.any()
    raw = model.step(start, thrust, torque, 0.01)
    np.testing.assert_array_equal(model.last_saturated, [True, True, True, False])
    np.testing.assert_array_equal(raw.to_vector(), clipped.to_vector())


@pytest.mark.parametrize(
    "thrust, torque, dt, kwargs, match",
    [
        (np.array([np.nan, 40.0]), np.zeros((2, 3)), 0.01, {}, "thrust"),
        (np.full(3, 40.0), np.zeros((2, 3)), 0.01, {}, "thrust"),
        (np.full(2, 40.0), np.zeros((2, 2)), 0.01, {}, "torque"),
        (np.full(2, 40.0), np.array([[0.0, np.inf, 0.0]] * 2), 0.01, {}, "torque"),
        (np.full(2, 40.0), np.zeros((2, 3)), 0.0, {}, "dt"),
        (np.full(2, 40.0), np.zeros((2, 3)), float("nan"), {}, "dt"),
        (np.full(2, 40.0), np.zeros((2, 3)), 0.01, {"force": np.zeros((3, 3))}, "force"),
        (np.full(2, 40.0), np.zeros((2, 3)), 0.01, {"torque_ext": [np.nan] * 3}, "torque_ext"),
        (np.full(2, 40.0), np.zeros((2, 3)), 0.01, {"out": QuadState.hover(3)}, "out"),
    ],
)
def test_bad_inputs_raise_value_error(thrust, torque, dt, kwargs, match):
    with pytest.raises(ValueError, match=match):
        Quadrotor(PARAMS).step(QuadState.hover(2), thrust, torque, dt, **kwargs)


def test_unknown_integrator_rejected():
    with pytest.raises(InputError, match="integrator"):
        Quadrotor(PARAMS, integrator="rk45")
