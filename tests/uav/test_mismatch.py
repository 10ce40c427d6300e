"""Tests of uav/mismatch.py (model mismatch plant, conditions) and uav/sensor_noise.py
(estimator noise), and of their use in uav/rollout.py."""

import numpy as np
import pytest

from uav.constants import GRAVITY
from uav.controllers import GeometricController
from uav.dynamics import Quadrotor, QuadrotorParams, QuadState
from uav.errors import InputError
from uav.mismatch import DELAY_STEPS, LAG_RANGE, Conditions, Plant
from uav.references import References, sample_family
from uav.rollout import evaluate, fly
from uav.sensor_noise import EstimatorNoise, SensorNoise


@pytest.fixture(scope="module")
def refs():
    return References.concatenate([sample_family("circle", 2, seed=11, n_samples=400),
                                   sample_family("line", 2, seed=12, n_samples=400)])


def test_nominal_plant_is_the_quadrotor_bit_for_bit():
    rng = np.random.default_rng(0)
    state = QuadState.hover(5, rng.normal(size=(5, 3)))
    f, tau = rng.uniform(0, 100, 5), rng.normal(size=(5, 3)) * 8
    plant = Plant(5, mismatch=0.0)
    quad = Quadrotor()
    got, f_app, tau_app = plant.step(state, f, tau, 0.01)
    f_sat, tau_sat, _ = quad.saturate(f, tau)
    want = quad.step(state, f_sat, tau_sat, 0.01)
    np.testing.assert_array_equal(got.to_vector(), want.to_vector())
    np.testing.assert_array_equal(f_app, f_sat)
    np.testing.assert_array_equal(tau_app, tau_sat)


def test_factors_are_in_range_and_scale_mass_and_inertia_exactly():
    plant = Plant(400, mismatch=0.2, rng=3)
    for k in (plant.mass_factor, plant.inertia_factor):
        assert k.min() >= 0.8 and k.max() <= 1.2 and k.std() > 0.05
    assert LAG_RANGE[0] <= plant.motor_tau.min() and plant.motor_tau.max() <= LAG_RANGE[1]
    # with the lag settled (constant command) the vehicle is the nominal model of mass k_m m, inertia k_J J
    plant = Plant(1, mismatch=0.2, rng=4)
    p = QuadrotorParams()
    km, kj = plant.mass_factor[0], plant.inertia_factor[0]
    truth = Quadrotor(QuadrotorParams(mass=km * p.mass, inertia=tuple(kj * np.asarray(p.inertia)),
                                      thrust_max=1e9, torque_max=(1e9, 1e9, 1e9)))
    f, tau = np.array([30.0]), np.array([[0.3, -0.2, 0.01]])
    state = QuadState.hover(1)
    for _ in range(400):  # lag state converges to the command (tau <= 50 ms, 4 s)
        plant.step(state, f, tau, 0.01)
    s_plant, f_app, tau_app = plant.step(state, f, tau, 0.01)
    np.testing.assert_allclose(f_app, f, rtol=1e-12)
    np.testing.assert_allclose(s_plant.to_vector(), truth.step(state, f, tau, 0.01).to_vector(), rtol=1e-9, atol=1e-12)


def test_delay_is_one_step_and_the_lag_is_first_order():
    plant = Plant(1, mismatch=0.1, rng=1)
    tau_m = plant.motor_tau[0]
    hover = QuadrotorParams().hover_thrust
    state = QuadState.hover(1)
    _, f0, _ = plant.step(state, np.array([60.0]), np.zeros((1, 3)), 0.01)
    assert DELAY_STEPS == 1
    np.testing.assert_allclose(f0, hover)  # the new command does not act yet
    _, f1, _ = plant.step(state, np.array([60.0]), np.zeros((1, 3)), 0.01)
    # period mean of hover + (60 - hover)(1 - exp(-t / tau)) over [0, dt]
    want = 60.0 + (hover - 60.0) * tau_m / 0.01 * (1 - np.exp(-0.01 / tau_m))
    np.testing.assert_allclose(f1, want, rtol=1e-12)
    assert hover < f1[0] < 60.0


def test_estimator_noise_has_the_sitl_figures():
    n = SensorNoise()
    assert (n.position_std, n.velocity_std, n.attitude_std, n.gyro_std, n.estimate_tau) == (0.05, 0.03, 0.002,
                                                                                          0.003, 1.0)
    est = EstimatorNoise(4000, 0.01, 7)
    state = QuadState.hover(4000)
    for _ in range(50):
        seen = est.observe(state)
    err = seen.position - state.position
    assert abs(err.std() - n.position_std) < 0.005  # stationary from the start
    assert abs((seen.velocity - state.velocity).std() - n.velocity_std) < 0.003
    assert seen.rotation[:, 0, 1].std() == pytest.approx(n.attitude_std, rel=0.15)
    np.testing.assert_array_equal(state.position, 0.0)  # the truth is untouched
    assert EstimatorNoise(3, 0.01, 7).observe(QuadState.hover(3)).position.tolist() == \
        EstimatorNoise(3, 0.01, 7).observe(QuadState.hover(3)).position.tolist()


def test_sitl_sensors_use_the_same_noise_figures():
    from firmware_sim.sitl import sensors

    assert sensors.SensorNoise is SensorNoise


def test_conditions_degrade_flights_reproducibly_and_equally_for_every_controller(refs):
    cond = Conditions(mismatch=0.2, noise=True, gust="large")
    a, fa = evaluate(GeometricController(), refs, seed=2, conditions=cond)
    b, fb = evaluate(GeometricController(), refs, seed=2, conditions=cond)
    np.testing.assert_array_equal(fa.distance, fb.distance)
    nominal, _ = evaluate(GeometricController(), refs, seed=2)
    assert a["mean"]["pos_err_l1"] > 1.5 * nominal["mean"]["pos_err_l1"]
    # the gust schedule and the vehicles depend on the seed only
    other = fly(GeometricController(kx=40.0), refs, seed=2, conditions=cond)
    np.testing.assert_array_equal(other.gust_onset, fa.gust_onset)
    np.testing.assert_array_equal(other.gust_force, fa.gust_force)
    assert cond.label() == "mismatch 0.2, noise, large gust" and Conditions().nominal


@pytest.mark.parametrize("kwargs", [{"mismatch": -0.1}, {"mismatch": 0.95}, {"mismatch": float("nan")},
                                    {"gust": "medium"}])
def test_bad_conditions_are_input_errors(kwargs):
    with pytest.raises(InputError):
        Conditions(**kwargs)


def test_hover_is_held_under_mismatch_at_the_scaled_weight():
    """A hovering command of the nominal weight makes a heavier vehicle sink, a lighter one climb."""
    plant = Plant(200, mismatch=0.2, rng=9)
    state = QuadState.hover(200)
    for _ in range(20):
        state, _, _ = plant.step(state, np.full(200, QuadrotorParams().hover_thrust), np.zeros((200, 3)), 0.01)
    acc = state.velocity[:, 2] / 0.2
    np.testing.assert_allclose(acc[plant.mass_factor > 1.05] > 0, True)
    np.testing.assert_allclose(acc[plant.mass_factor < 0.95] < 0, True)
    assert np.abs(acc).max() < GRAVITY


def test_restart_nominal_rows_fly_the_nominal_vehicle_bit_for_bit():
    """Rows in restart's `nominal` mask: factors 1, no lag, no delay (the command of this period
    acts now, as on the nominal Quadrotor); the other rows keep their mismatch."""
    rng = np.random.default_rng(4)
    state = QuadState.hover(6, rng.normal(size=(6, 3)))
    plant = Plant(6, mismatch=0.2, rng=1)
    nominal = np.array([True, False, True, False, False, True])
    plant.restart(np.ones(6, dtype=bool), np.random.default_rng(2), nominal=nominal)
    np.testing.assert_array_equal(plant.mass_factor[nominal], 1.0)
    np.testing.assert_array_equal(plant.inertia_factor[nominal], 1.0)
    assert np.all(plant.mass_factor[~nominal] != 1.0)
    quad = Quadrotor()
    for _ in range(3):
        f, tau = rng.uniform(20, 70, 6), rng.normal(size=(6, 3))
        got, f_app, _ = plant.step(state, f, tau, 0.01)
        f_sat, tau_sat, _ = quad.saturate(f, tau)
        want = quad.step(state, f_sat, tau_sat, 0.01)
        np.testing.assert_array_equal(got.to_vector()[nominal], want.to_vector()[nominal])
        np.testing.assert_array_equal(f_app[nominal], f_sat[nominal])
        assert np.abs(f_app[~nominal] - f_sat[~nominal]).min() > 1e-6  # delayed and lagged
        state = got
    # the same seeds draw the same factors for the mismatched rows with or without the mask
    other = Plant(6, mismatch=0.2, rng=1)
    other.restart(np.ones(6, dtype=bool), np.random.default_rng(2))
    np.testing.assert_array_equal(other.mass_factor[~nominal], plant.mass_factor[~nominal])
