"""Trajectory weights as plain data: a round trip gives the same generator, malformed data is
an InputError."""

from __future__ import annotations

import json

import numpy as np
import pytest

from uav.errors import InputError
from uav.trajectory import DEFAULT_Q, DEFAULT_R, DEFAULT_S, gains_data, generator_from_gains, rest_state


def test_round_trip_gives_the_same_segments():
    data = json.loads(json.dumps(gains_data(3 * DEFAULT_Q, 0.5 * DEFAULT_R, 2 * DEFAULT_S, source="test")))
    gen = generator_from_gains(data)
    assert np.array_equal(gen.Q, 3 * DEFAULT_Q) and np.array_equal(gen.R, 0.5 * DEFAULT_R)
    x0 = rest_state(np.zeros((1, 3)))
    a = gen.generate(x0, np.array([[1.0, 1.0, 0.0]]))
    b = generator_from_gains(gains_data(3 * DEFAULT_Q, 0.5 * DEFAULT_R, 2 * DEFAULT_S)).generate(
        x0, np.array([[1.0, 1.0, 0.0]]))
    assert np.array_equal(a.positions, b.positions)
    assert np.array_equal(generator_from_gains(None).Q, DEFAULT_Q)


@pytest.mark.parametrize("bad", [{"Q": 1}, {"Q": "x", "R": "y", "S": "z"}, [1, 2, 3]])
def test_malformed_gains_are_input_errors(bad):
    with pytest.raises(InputError):
        generator_from_gains(bad)
