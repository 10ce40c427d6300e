"""Tests of uav.disturbances: gust schedule, Dryden turbulence statistics, linear drag."""

import numpy as np
import pytest

from uav.disturbances import (
    GUST_DURATION_STEPS,
    GUST_MAGNITUDES,
    DrydenTurbulence,
    GustSchedule,
    LinearDrag,
    dryden_scales,
)
from uav.dynamics import Quadrotor, QuadrotorParams, QuadState
from uav.errors import InputError
from uav.so3 import rotation_from_euler


# ---------------------------------------------------------------- gusts
def test_gust_same_seed_same_gust_different_seed_differs():
    a = GustSchedule.sample(64, 1000, "small", rng=123)
    b = GustSchedule.sample(64, 1000, "small", rng=np.random.default_rng(123))
    c = GustSchedule.sample(64, 1000, "small", rng=124)
    np.testing.assert_array_equal(a.onset_steps, b.onset_steps)
    np.testing.assert_array_equal(a.forces, b.forces)
    assert not np.array_equal(a.onset_steps, c.onset_steps)
    assert not np.array_equal(a.forces, c.forces)


@pytest.mark.parametrize("magnitude", ["small", "large"])
def test_gust_lasts_exactly_five_steps_with_named_force(magnitude):
    n_steps = 200
    gust = GustSchedule.sample(50, n_steps, magnitude, rng=7)
    assert GUST_DURATION_STEPS == 5 and gust.duration == 5
    active = np.stack([gust.active(k) for k in range(n_steps)])  # (n_steps, B)
    np.testing.assert_array_equal(active.sum(axis=0), 5)
    for b in range(gust.batch_size):
        np.testing.assert_array_equal(np.flatnonzero(active[:, b]), gust.onset_steps[b] + np.arange(5))
    newtons = GUST_MAGNITUDES[magnitude]
    for k in range(n_steps):
        f = gust.force_at(k)
        norms = np.linalg.norm(f, axis=1)
        np.testing.assert_allclose(norms[active[k]], newtons, rtol=1e-12)
        assert not f[~active[k]].any()
        assert not f[:, 2].any()  # horizontal by default


def test_gust_onsets_spread_over_episode_and_fit_inside():
    gust = GustSchedule.sample(4000, 100, 3.0, rng=1, earliest=10)
    assert gust.onset_steps.min() == 10
    assert gust.onset_steps.max() == 100 - 5  # the last gust ends on the last step
    assert len(np.unique(gust.onset_steps)) == 86  # every allowed onset occurs
    headings = np.arctan2(gust.forces[:, 1], gust.forces[:, 0])
    assert np.histogram(headings, bins=4, range=(-np.pi, np.pi))[0].min() > 900  # uniform-ish


def test_gust_in_3d_is_unit_sphere():
    gust = GustSchedule.sample(2000, 10, 1.0, rng=3, horizontal=False)
    np.testing.assert_allclose(np.linalg.norm(gust.forces, axis=1), 1.0, rtol=1e-12)
    assert abs(gust.forces[:, 2].mean()) < 0.05 and gust.forces[:, 2].std() > 0.5


def test_gust_pushes_hovering_vehicle_off_its_path_only_after_onset():
    params = QuadrotorParams()
    model = Quadrotor(params)
    gust = GustSchedule.sample(8, 60, "large", rng=5, earliest=20)
    state = QuadState.hover(8)
    before = None
    for k in range(60):
        if k == gust.onset_steps.min():
            before = state.position.copy()
        state = model.step(state, params.hover_thrust, np.zeros(3), 0.01, force=gust.force_at(k))
    np.testing.assert_allclose(before, 0.0, atol=1e-12)  # nothing moved before any gust
    drift = state.position[:, :2]
    # Impulse 40 N * 0.05 s on 4.34 kg: 0.46 m/s along the gust direction.
    np.testing.assert_allclose(
        np.linalg.norm(state.velocity[:, :2], axis=1), 40.0 * 0.05 / params.mass, rtol=1e-9
    )
    cos = np.sum(drift * gust.forces[:, :2], axis=1) / (
        np.linalg.norm(drift, axis=1) * np.linalg.norm(gust.forces[:, :2], axis=1)
    )
    np.testing.assert_allclose(cos, 1.0, atol=1e-9)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"batch": 0, "n_steps": 10, "magnitude": "small"},
        {"batch": 2, "n_steps": 4, "magnitude": "small"},
        {"batch": 2, "n_steps": 10, "magnitude": "medium"},
        {"batch": 2, "n_steps": 10, "magnitude": -1.0},
        {"batch": 2, "n_steps": 10, "magnitude": float("nan")},
        {"batch": 2, "n_steps": 10, "magnitude": "small", "earliest": 6},
        {"batch": 2, "n_steps": 10, "magnitude": "small", "rng": None},
    ],
)
def test_gust_bad_inputs_raise(kwargs):
    kwargs.setdefault("rng", 0)
    with pytest.raises(InputError):
        GustSchedule.sample(**kwargs)


def test_gust_step_must_be_integer():
    gust = GustSchedule.sample(2, 10, "small", rng=0)
    with pytest.raises(ValueError, match="step"):
        gust.force_at(1.5)


# ---------------------------------------------------------------- Dryden
def test_dryden_scales_match_mil_f_8785c():
    # At h = 1000 ft the low-altitude formulas meet the medium-altitude ones: L = h, sigma_u = sigma_w.
    sigma, length = dryden_scales(304.8, 10.0)
    np.testing.assert_allclose(length, 304.8, rtol=1e-12)
    np.testing.assert_allclose(sigma, 1.0, rtol=1e-12)
    # At 10 m (32.8 ft): L_w = 10 m, L_u = h / (0.177 + 0.000823 h)^1.2.
    sigma, length = dryden_scales(10.0, 7.716)
    h = 10.0 / 0.3048
    k = 0.177 + 0.000823 * h
    np.testing.assert_allclose(length, [h / k**1.2 * 0.3048] * 2 + [10.0], rtol=1e-12)
    np.testing.assert_allclose(sigma, [0.7716 / k**0.4] * 2 + [0.7716], rtol=1e-12)
    # Below 10 ft the model is clamped to 10 ft.
    np.testing.assert_allclose(dryden_scales(1.0, 5.0)[1], dryden_scales(3.048, 5.0)[1])


def _long_run(seed, heading=0.0):
    turbulence = DrydenTurbulence(256, 0.1, rng=seed, intensity="moderate", airspeed=5.0, heading=heading)
    return turbulence, turbulence.sample(6000)  # 600 s per vehicle


def test_dryden_standard_deviation_and_correlation():
    turbulence, wind = _long_run(42)
    sigma, length = turbulence.sigma, turbulence.length_scale
    # ~256 vehicles x 44 correlation times of u: relative error of the std ~1-2%; allow 6%.
    np.testing.assert_allclose(wind.std(axis=(0, 1)), sigma, rtol=0.06)
    assert np.abs(wind.mean(axis=(0, 1))).max() < 0.1 * sigma.max()

    def autocorrelation(x, lag):
        return np.mean(x[lag:] * x[:-lag]) / np.mean(x * x)

    # Dryden correlations: u: exp(-r), v and w: exp(-r) (1 - r / 2), r = V tau / L.
    lag = 20  # 2 s
    r = 5.0 * 2.0 / length
    assert autocorrelation(wind[:, :, 0], lag) == pytest.approx(np.exp(-r[0]), abs=0.04)
    assert autocorrelation(wind[:, :, 1], lag) == pytest.approx(np.exp(-r[1]) * (1 - r[1] / 2), abs=0.04)
    assert autocorrelation(wind[:, :, 2], lag) == pytest.approx(np.exp(-r[2]) * (1 - r[2] / 2), abs=0.04)


def test_dryden_heading_rotates_components_and_mean_wind_adds():
    _, along_x = _long_run(9)
    _, along_y = _long_run(9, heading=np.pi / 2)
    np.testing.assert_allclose(along_y[:, :, 1], along_x[:, :, 0], atol=1e-12)
    np.testing.assert_allclose(along_y[:, :, 0], -along_x[:, :, 1], atol=1e-12)
    calm = DrydenTurbulence(4, 0.01, rng=1, intensity=0.0, mean_wind=(3.0, -1.0, 0.0)).sample(10)
    np.testing.assert_allclose(calm, np.broadcast_to([3.0, -1.0, 0.0], calm.shape))


def test_dryden_reproducible_per_seed():
    a = DrydenTurbulence(8, 0.01, rng=5).sample(50)
    b = DrydenTurbulence(8, 0.01, rng=np.random.default_rng(5)).sample(50)
    c = DrydenTurbulence(8, 0.01, rng=6).sample(50)
    np.testing.assert_array_equal(a, b)
    assert a.shape == (50, 8, 3)
    assert np.abs(a - c).max() > 0.1
    assert np.abs(a[:, 0] - a[:, 1]).max() > 0.1  # vehicles get independent turbulence


@pytest.mark.parametrize(
    "kwargs",
    [
        {"dt": 0.0},
        {"intensity": "gale"},
        {"altitude": 500.0},
        {"altitude": -1.0},
        {"airspeed": 0.0},
        {"mean_wind": (1.0, 2.0)},
        {"rng": 1.5},
    ],
)
def test_dryden_bad_inputs_raise(kwargs):
    args = {"batch": 2, "dt": 0.01, "rng": 0} | kwargs
    with pytest.raises(InputError):
        DrydenTurbulence(**args)


# ---------------------------------------------------------------- drag
def test_drag_opposes_relative_air_velocity():
    drag = LinearDrag()
    rng = np.random.default_rng(0)
    v = rng.normal(0.0, 3.0, (10, 3))
    wind = rng.normal(0.0, 3.0, (10, 3))
    rot = rotation_from_euler(*rng.uniform(-1.0, 1.0, (3, 10)))
    force = drag.force(v, wind, rot)
    assert (np.sum(force * (v - wind), axis=1) < 0).all()
    np.testing.assert_allclose(drag.force(v, v, rot), 0.0, atol=1e-15)
    # Isotropic coefficients: attitude does not matter.
    iso = LinearDrag((1.0, 1.0, 1.0))
    np.testing.assert_allclose(iso.force(v, wind, rot), -(v - wind), atol=1e-12)


def test_drag_coefficients_act_in_body_frame():
    drag = LinearDrag((2.0, 0.5, 1.0))
    yaw90 = rotation_from_euler(0.0, 0.0, np.pi / 2)[None]  # body x = world y
    force = drag.force(np.array([[0.0, 1.0, 0.0]]), np.zeros(3), yaw90)
    np.testing.assert_allclose(force, [[0.0, -2.0, 0.0]], atol=1e-12)
    force = drag.force(np.array([[1.0, 0.0, 0.0]]), np.zeros(3), yaw90)
    np.testing.assert_allclose(force, [[-0.5, 0.0, 0.0]], atol=1e-12)
    np.testing.assert_allclose(drag.force(np.array([[1.0, 1.0, 1.0]]), np.zeros(3)), [[-2.0, -0.5, -1.0]])


def test_wind_acts_through_force_input():
    # A hovering vehicle in a steady 4 m/s wind accelerates downwind until drag vanishes.
    params = QuadrotorParams()
    model, drag = Quadrotor(params), LinearDrag()
    wind = np.array([4.0, 0.0, 0.0])
    state = QuadState.hover(1)
    for _ in range(3000):  # 30 s, time constant m / d_x = 3.3 s
        force = drag.force(state.velocity, wind, state.rotation)
        state = model.step(state, params.hover_thrust, np.zeros(3), 0.01, force=force)
    np.testing.assert_allclose(state.velocity[0], wind, atol=0.01)


def test_drag_bad_inputs_raise():
    drag = LinearDrag()
    with pytest.raises(InputError):
        drag.force(np.zeros(3), np.zeros(3))
    with pytest.raises(InputError):
        drag.force(np.zeros((2, 3)), np.zeros((3, 3)))
    with pytest.raises(InputError):
        drag.force(np.full((1, 3), np.nan), np.zeros(3))
    with pytest.raises(InputError):
        drag.force(np.zeros((2, 3)), np.zeros(3), np.zeros((3, 3, 3)))
    with pytest.raises(InputError):
        LinearDrag((1.0, -1.0, 1.0))
