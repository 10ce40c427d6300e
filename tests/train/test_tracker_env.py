"""Tests of train/tracker_env.py (reward eq. 4.1, batched episodes); the evaluation metrics are
tested in tests/uav/test_rollout.py."""

import numpy as np
import pytest

from train.tracker_env import REWARD_PEAK, EnvConfig, TrackerEnv, tracking_delta, tracking_reward
from uav.controllers import GeometricController, ReferenceSample, output_from_command
from uav.dynamics import QuadState
from uav.errors import InputError
from uav.references import sample_family


@pytest.fixture(scope="module")
def refs():
    return sample_family("circle", 6, seed=11, n_samples=400)


def test_reward_is_the_standard_normal_density_of_delta():
    d = np.array([0.0, 0.5, 1.0, 2.0, 10.0])
    expected = np.exp(-d**2 / 2) / np.sqrt(2 * np.pi)
    np.testing.assert_allclose(tracking_reward(d), expected, rtol=1e-15)
    assert tracking_reward(0.0) == pytest.approx(0.3989422804014327)
    assert REWARD_PEAK == pytest.approx(1 / np.sqrt(2 * np.pi))
    assert np.all(np.diff(tracking_reward(np.linspace(0, 5, 50))) < 0)


def test_delta_is_the_l1_sum_of_position_velocity_and_rotation_errors():
    ref = ReferenceSample.hover(2, [0.0, 0.0, -1.0])
    state = QuadState.hover(2, [0.0, 0.0, -1.0])
    state.position[1] += [0.1, -0.2, 0.3]
    state.velocity[1] = [0.0, 0.5, -0.5]
    state.rotation[1] = np.diag([1.0, -1.0, -1.0])  # 180 deg about x: |R - I|_1 = 4
    np.testing.assert_allclose(tracking_delta(state, ref), [0.0, 0.6 + 1.0 + 4.0])


def test_env_shapes_expert_flight_and_autoreset(refs):
    env = TrackerEnv(refs, EnvConfig(n_envs=16, extended=True, episode_steps=150), seed=3)
    obs, _ = env.reset(seed=4)
    assert obs.shape == (16, 42) and env.observation_space.shape == (16, 42)
    assert env.action_space.shape == (16, 4)
    expert = GeometricController()
    rewards, dist, truncs = [], [], 0
    for _ in range(300):
        obs, r, term, trunc, info = env.step(env.expert_output(expert))
        rewards.append(r)
        dist.append(np.linalg.norm(env.state.position - env.reference().pos, axis=1).mean())
        truncs += trunc.sum()
        assert not term.any()  # the geometric controller never crashes from these starts
        assert np.isfinite(obs).all() and info["final_obs"].shape == obs.shape
    assert truncs == 16 * 2  # every vehicle truncated at 150 and 300 steps
    early, late = np.mean(rewards[0:5]), np.mean(rewards[135:149])
    # the expert closes the start errors: position within 1.5 s, yaw (weak authority) slower
    assert late <= REWARD_PEAK and late > early + 0.04
    assert np.mean(dist[135:149]) < 0.2 * np.mean(dist[0:5])


def test_env_crash_terminates_and_restarts(refs):
    env = TrackerEnv(refs, EnvConfig(n_envs=8, episode_steps=500, crash_distance=1.0), seed=5)
    env.reset(seed=6)
    zero = output_from_command(np.zeros(8), np.zeros((8, 3)))  # no thrust: free fall
    crashed_at = None
    for n in range(200):
        obs, r, term, trunc, info = env.step(zero)
        if term.any():
            crashed_at = n
            break
    assert crashed_at is not None and crashed_at < 100  # 1 m of free fall takes 0.45 s
    assert np.all(r[term] == 0.0)
    assert np.all(env.age[term] == 0)  # restarted in the same step
    assert not np.allclose(obs[term], info["final_obs"][term])
    with pytest.raises(InputError, match="actions"):
        env.step(np.zeros((3, 4)))



def test_rates_env_flies_the_ctbr_teacher(refs):
    env = TrackerEnv(refs, EnvConfig(n_envs=8, extended=True, episode_steps=150, action="rates"), seed=3)
    env.reset(seed=4)
    expert = GeometricController()
    dist = []
    for _ in range(149):
        _, _, term, _, _ = env.step(env.expert_output(expert))
        assert not term.any()
        dist.append(np.linalg.norm(env.state.position - env.reference().pos, axis=1).mean())
    assert np.mean(dist[-10:]) < 0.3 * np.mean(dist[:5])
    with pytest.raises(InputError):
        TrackerEnv(refs, EnvConfig(n_envs=2, action="wrench"))


def test_domain_randomization_shaping_and_protocol_starts(refs):
    cfg = EnvConfig(n_envs=64, extended=True, episode_steps=100, mismatch=0.2, noise=True, gust_rate=0.05,
                    protocol_starts=1.0, shaping=1.0)
    env = TrackerEnv(refs, cfg, seed=1)
    obs, _ = env.reset(seed=2)
    assert np.all(env.steps == 0)  # every episode starts like an evaluation flight
    ref = env.reference()
    np.testing.assert_allclose(np.linalg.norm(env.state.position - ref.pos, axis=1), 0.5)
    assert env.plant.mass_factor.std() > 0.05 and env.noise is not None
    expert = GeometricController()
    y = env.expert_output(expert)
    _, r, _, _, info = env.step(y)
    # the noisy observation differs from the truth; reward = eq. 4.1 + w (d - gamma d') on the true state
    assert np.all(np.isfinite(r)) and r.max() > 0
    env.set_difficulty(0.0)
    assert env.plant.mismatch == 0.0 and env.noise.noise.position_std == 0.0


def test_labels_come_from_the_state_the_policy_observes(refs):
    """teacher 'estimate': with noise the expert labels the estimate the observation was built
    from (also right after an autoreset), not the hidden truth; 'truth' labels the true state."""
    cfg = EnvConfig(n_envs=12, extended=True, episode_steps=7, noise=True, mismatch=0.2)
    env = TrackerEnv(refs, cfg, seed=4)
    obs, _ = env.reset(seed=5)
    expert = GeometricController()
    slots = np.r_[0:3, 21:24, 27:36, 39:42]  # pd - p, v, R, Omega (not the backward-difference acceleration)
    for _ in range(20):  # several autoresets (7-step episodes)
        y = env.expert_output(expert)
        rebuilt = env.observation.build(env.observed, env.reference(), np.zeros((12, 3)))
        np.testing.assert_allclose(obs[:, slots], rebuilt[:, slots], atol=1e-12)
        f, tau = expert.update(0.0, env.observed, env.reference())
        np.testing.assert_allclose(y, output_from_command(f, tau), atol=1e-12)
        f_true, tau_true = expert.update(0.0, env.state, env.reference())
        assert np.abs(y - output_from_command(f_true, tau_true)).max() > 1e-4  # the noise moved the labels
        obs, *_ = env.step(y)
    truth = TrackerEnv(refs, EnvConfig(n_envs=12, extended=True, noise=True, teacher="truth"), seed=4)
    truth.reset(seed=5)
    f, tau = expert.update(0.0, truth.state, truth.reference())
    np.testing.assert_allclose(truth.expert_output(expert), output_from_command(f, tau), atol=1e-12)
    with pytest.raises(InputError, match="teacher"):
        TrackerEnv(refs, EnvConfig(n_envs=2, teacher="oracle"))


def test_randomization_fields_have_one_home():
    from dataclasses import fields

    from train.td3 import TrackerConfig
    from train.tracker_env import Randomization

    names = {f.name for f in fields(Randomization)}
    assert {"mismatch", "noise", "gust_rate", "gust_max", "protocol_starts", "shaping", "teacher"} <= names
    assert issubclass(EnvConfig, Randomization) and issubclass(TrackerConfig, Randomization)
    cfg = TrackerConfig(mismatch=0.1, noise=True, teacher="truth")
    assert Randomization.pick(cfg) == {**Randomization.pick(Randomization()), "mismatch": 0.1, "noise": True,
                                       "teacher": "truth"}


def test_nominal_episodes_observe_the_truth_on_the_nominal_vehicle(refs):
    """`nominal_episodes`: that fraction of episodes flies the nominal vehicle (plant rows marked
    direct) and observes the true state; the others the noisy estimate of a mismatched vehicle."""
    cfg = EnvConfig(n_envs=64, extended=True, episode_steps=5, noise=True, mismatch=0.2, nominal_episodes=0.4)
    env = TrackerEnv(refs, cfg, seed=3)
    env.reset(seed=1)
    expert = GeometricController()
    fractions = []
    for _ in range(12):  # autoresets redraw the mask
        clean = env.clean.copy()
        fractions.append(clean.mean())
        np.testing.assert_array_equal(env.plant.direct, clean)
        np.testing.assert_array_equal(env.plant.mass_factor[clean], 1.0)
        np.testing.assert_array_equal(env.observed.position[clean], env.state.position[clean])
        assert np.abs(env.observed.position[~clean] - env.state.position[~clean]).min() > 0
        env.step(env.expert_output(expert))
    assert 0.25 < np.mean(fractions) < 0.55
    assert not TrackerEnv(refs, EnvConfig(n_envs=8, noise=True, mismatch=0.2), seed=3).clean.any()


def test_settled_starts_begin_almost_on_the_reference(refs):
    """`settled_starts` 1: every episode starts within SETTLED_SCALE of the usual start errors
    (2.5 cm, 2.5 cm/s); without it the errors reach the usual 0.5 m."""
    from train.tracker_env import SETTLED_SCALE

    near = TrackerEnv(refs, EnvConfig(n_envs=64, extended=True, settled_starts=1.0), seed=2)
    near.reset(seed=3)
    ref = near.reference()
    d = np.linalg.norm(near.state.position - ref.pos, axis=1)
    dv = np.linalg.norm(near.state.velocity - ref.vel, axis=1)
    assert d.max() <= SETTLED_SCALE * 0.5 + 1e-12 and dv.max() <= SETTLED_SCALE * 0.5 + 1e-12 and d.min() >= 0
    assert d.max() > 0.5 * SETTLED_SCALE * 0.5  # drawn, not all zero
    usual = TrackerEnv(refs, EnvConfig(n_envs=64, extended=True), seed=2)
    usual.reset(seed=3)
    assert np.linalg.norm(usual.state.position - usual.reference().pos, axis=1).max() > 0.2
