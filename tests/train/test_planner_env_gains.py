"""The planner env builds its lower level from the configured trajectory weights."""

from __future__ import annotations

import numpy as np

from train.planner_env import BatchedPlannerEnv, PlannerEnvConfig
from uav.trajectory import DEFAULT_Q, DEFAULT_R, DEFAULT_S, gains_data


def test_the_planner_env_flies_with_the_configured_gains():
    data = gains_data(10 * DEFAULT_Q, DEFAULT_R, DEFAULT_S)
    env = BatchedPlannerEnv(1, PlannerEnvConfig(gains=data))
    assert np.array_equal(env.generator.Q, 10 * DEFAULT_Q)
    assert np.array_equal(BatchedPlannerEnv(1, PlannerEnvConfig()).generator.Q, DEFAULT_Q)
