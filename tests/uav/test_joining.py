"""Tests of uav.joining: the geometric controller whose attitude gain is scheduled on the
position error, and the teacher built from a training config's gain vector."""

import numpy as np
import pytest

from uav.constants import GRAVITY
from uav.controllers import GeometricController, ReferenceSample
from uav.dynamics import QuadrotorParams, QuadState
from uav.errors import InputError
from uav.joining import JoiningGeometric, ShapedJoining, joining_teacher
from uav.references import sample_family
from uav.so3 import rotation_from_euler

PARAMS = QuadrotorParams()
GAINS = dict(kx=25.0 * PARAMS.mass, kv=7.0 * PARAMS.mass, kr=6.0, kw=2.54, max_feedback_acc=0.8 * GRAVITY)


def states_at(distances):
    """Tilted, rotating vehicles displaced `distances` metres (along a fixed direction) from the
    first sample of a reference, with that sample."""
    refs = sample_family("circle", len(distances), 3, n_samples=50)
    ref = ReferenceSample.at(refs, 10)
    direction = np.array([0.6, -0.8, 0.0])
    s = QuadState.hover(len(distances), ref.pos + np.asarray(distances)[:, None] * direction)
    s.rotation[:] = rotation_from_euler(0.1, -0.05, 0.2)
    s.body_rate[:] = [0.3, -0.2, 0.1]
    s.velocity[:] = ref.vel + 0.2
    return s, ref


def test_attitude_gain_is_the_near_one_near_and_the_far_one_far():
    ctrl = JoiningGeometric(PARAMS, kr_far=15.0, near=0.3, far=0.5, **GAINS)
    s, ref = states_at([0.0, 0.1, 0.29, 0.6, 1.0])
    f, tau = ctrl.update(0.0, s, ref)
    f_near, tau_near = GeometricController(PARAMS, **GAINS).update(0.0, s, ref)
    f_far, tau_far = GeometricController(PARAMS, **{**GAINS, "kr": 15.0}).update(0.0, s, ref)
    np.testing.assert_array_equal(f, f_near)  # the schedule changes the attitude loop only
    np.testing.assert_allclose(tau[:3], tau_near[:3], rtol=0, atol=1e-12)
    np.testing.assert_allclose(tau[3:], tau_far[3:], rtol=0, atol=1e-12)
    assert not np.allclose(tau_near[3:], tau_far[3:])  # the two gains do command differently there


def test_attitude_gain_ramps_linearly_between_near_and_far():
    ctrl = JoiningGeometric(PARAMS, kr_far=15.0, near=0.3, far=0.5, **GAINS)
    s, ref = states_at([0.4])
    np.testing.assert_allclose(ctrl._attitude_gain(s, ref), [[10.5]])


def test_teacher_from_gain_vectors():
    assert type(joining_teacher(PARAMS, ())) is GeometricController
    five = joining_teacher(PARAMS, (25, 7, 6, 2.54, 0.8))
    assert type(five) is GeometricController and five.kr == 6.0 and five.kx == pytest.approx(25 * PARAMS.mass)
    eight = joining_teacher(PARAMS, (25, 7, 6, 2.54, 0.8, 15, 0.3, 0.5))
    assert isinstance(eight, JoiningGeometric) and (eight.kr_far, eight.near, eight.far) == (15.0, 0.3, 0.5)
    with pytest.raises(InputError):
        joining_teacher(PARAMS, (25, 7, 6))


@pytest.mark.parametrize("kw", [dict(kr_far=-1.0, near=0.3, far=0.5), dict(kr_far=15.0, near=0.5, far=0.3),
                                dict(kr_far=15.0, near=-0.1, far=0.3), dict(kr_far=float("nan"), near=0.3, far=0.5)])
def test_bad_schedules_are_refused(kw):
    with pytest.raises(InputError):
        JoiningGeometric(PARAMS, **kw, **GAINS)


SHAPED = (25, 7, 5, 2.54, 1.0, 12, 0.3, 0.5, 48, 8, 6, 0.5, 0.05, 0.127)


def test_shaped_law_is_lees_near_the_reference_except_for_yaw():
    """Within `near` metres (and inside the square-root profile's linear zone) the position loop
    is Lee's with (k_x, k_v): same thrust; roll/pitch torques differ only through the yaw terms."""
    shaped = joining_teacher(PARAMS, SHAPED)
    assert isinstance(shaped, ShapedJoining)
    lee = GeometricController(PARAMS, kx=25 * PARAMS.mass, kv=7 * PARAMS.mass, kr=5.0, kw=2.54,
                              max_feedback_acc=1.0 * GRAVITY)
    s, ref = states_at([0.0, 0.05, 0.1])
    f, tau = shaped.update(0.0, s, ref)
    f_lee, tau_lee = lee.update(0.0, s, ref)
    np.testing.assert_allclose(f, f_lee, rtol=1e-12)
    np.testing.assert_allclose(tau[:, :2], tau_lee[:, :2], rtol=0, atol=1e-9)
    # the soft yaw axis commands less (Lee's saturates at the yaw torque limit on these rotating vehicles)
    assert np.all(np.abs(tau[:, 2]) <= np.abs(tau_lee[:, 2])) and np.abs(tau[:, 2]).sum() < np.abs(tau_lee[:, 2]).sum()


def test_shaped_feedback_follows_the_square_root_profile_far_away():
    """At rest far from the reference the correction speed is sqrt(2 a (d - l/2)) with the far
    gains, not k_p d: the feedback grows like sqrt(d)."""
    shaped = joining_teacher(PARAMS, SHAPED)
    kp, a = 48 / 8, 6.0
    ex = np.array([[0.6, 0.0, 0.0], [2.4, 0.0, 0.0]])
    fb, _ = shaped._position_feedback(ex, np.zeros((2, 3)))
    expected = 8 * np.sqrt(2 * a * (ex[:, 0] - 0.5 * a / kp**2))
    # both saturate at the horizontal limit of 1 g unless below it
    np.testing.assert_allclose(fb[:, 0], np.minimum(expected, GRAVITY), rtol=1e-12)


def test_shaped_vertical_feedback_is_limited_separately():
    shaped = joining_teacher(PARAMS, SHAPED)
    fb, _ = shaped._position_feedback(np.array([[0.0, 0.0, 0.45]]), np.array([[0.0, 0.0, 1.0]]))
    assert abs(fb[0, 2]) == pytest.approx(0.5 * GRAVITY)


def test_shaped_rates_match_a_finite_difference():
    """The jerk feed-forward term is the time derivative of the feedback along e_v, e_a."""
    shaped = joining_teacher(PARAMS, SHAPED)
    rng = np.random.default_rng(3)
    ex = rng.normal(0, 0.05, (4, 3))  # inside the linear zone and the near ramp: s = 0, no limit
    ev, ea = rng.normal(0, 0.05, (4, 3)), rng.normal(0, 0.05, (4, 3))
    fb, rates = shaped._position_feedback(ex, ev)
    h = 1e-6
    fb2, _ = shaped._position_feedback(ex + h * ev, ev + h * ea)
    np.testing.assert_allclose(rates(ev, ea)[0] / PARAMS.mass, (fb2 - fb) / h, rtol=1e-4, atol=1e-8)


def test_shaped_gains_are_checked():
    with pytest.raises(InputError):
        joining_teacher(PARAMS, SHAPED[:13] + (-1.0,))
    with pytest.raises(InputError):
        joining_teacher(PARAMS, SHAPED[:10])
