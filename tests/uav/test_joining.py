"""Tests of uav.joining: the geometric controller whose attitude gain is scheduled on the
position error, and the teacher built from a training config's gain vector."""

import numpy as np
import pytest

from uav.constants import GRAVITY
from uav.controllers import GeometricController, ReferenceSample
from uav.dynamics import QuadrotorParams, QuadState
from uav.errors import InputError
from uav.joining import JoiningGeometric, joining_teacher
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
