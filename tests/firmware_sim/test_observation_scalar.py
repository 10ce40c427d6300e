"""uav.observation_scalar gives uav.controllers.TrackerObservation's vector (batch 1) to
1e-12 on random states and references, both layouts (36 and 42), and at the heading-frame
edge cases (yaw near +-pi, a vehicle pitched to the vertical)."""

from __future__ import annotations

import numpy as np
import pytest

from uav.controllers import ReferenceSample, TrackerObservation
from uav.dynamics import QuadState
from uav.observation_scalar import ScalarTrackerObservation
from uav.so3 import rotation_from_euler


def _random_case(rng, euler=None):
    eul = rng.uniform(-np.pi, np.pi, 3) * np.array([0.5, 0.5, 1.0]) if euler is None else np.asarray(euler)
    rot = rotation_from_euler(*eul)[None]
    state = QuadState(rng.normal(0, 5, (1, 3)), rng.normal(0, 2, (1, 3)), rot, rng.normal(0, 1, (1, 3)))
    ref_rot = rotation_from_euler(*rng.uniform(-1, 1, 3))[None]
    z = np.zeros(1)
    ref = ReferenceSample(rng.normal(0, 5, (1, 3)), rng.normal(0, 2, (1, 3)), rng.normal(0, 3, (1, 3)),
                          rng.normal(0, 3, (1, 3)), np.zeros((1, 3)), rng.uniform(-3, 3, 1), z, z, ref_rot,
                          rng.normal(0, 1, (1, 3)), np.zeros((1, 3)), rng.uniform(10, 80, 1))
    return state, ref, rng.normal(0, 3, 3)


@pytest.mark.parametrize("extended", [False, True])
def test_scalar_observation_equals_the_batched_one(extended):
    rng = np.random.default_rng(7)
    batched, scalar = TrackerObservation(extended=extended), ScalarTrackerObservation(extended=extended)
    assert scalar.size == batched.size
    cases = [_random_case(rng) for _ in range(500)]
    cases += [_random_case(rng, euler) for euler in ([0.1, 0.2, np.pi - 1e-9], [0.0, 0.0, -np.pi],
                                                     [0.3, np.pi / 2, 1.0], [0.0, 0.0, 0.0])]
    for state, ref, acc in cases:
        want = batched.build(state, ref, acc[None])
        got = scalar.build(state, ref, acc)
        assert got.shape == want.shape == (1, batched.size)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
