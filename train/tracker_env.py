"""Batched tracking environment for the actor-critic tracker (§4.2.1, reward eq. 4.1).

Owns `TrackerEnv`, a gymnasium `VectorEnv` of N vehicles that each follow one of the
training references, and `tracking_reward` (eq. 4.1). Observations are those of
`uav.controllers.TrackerObservation` (36-dim state of §4.2.1, or 42-dim with body rates);
actions are the actor's outputs y (N, 4), turned into saturated thrust/torque by
`uav.controllers.command_from_output`. Input checks raise `uav.errors.InputError`.
Must not: define networks or learning (train/td3.py).

Episodes: each vehicle starts at a random time of a random training reference, near the
reference state (position within `start_offset` m, velocity within `start_velocity` m/s,
attitude within `start_tilt` rad, body rate within `start_rate` rad/s of it; uniform
draws, magnitudes uniform in [0, max]) and flies `episode_steps` control periods (an
episode never runs past the end of its reference). Crash (terminated, no bootstrap): farther than
`crash_distance` from the reference, below the ground (z > 0), upside down, or a
non-finite state.

Domain randomization (all off by default; `EnvConfig` fields): `mismatch` F draws each
episode's mass and inertia factors, motor lag and one-step delay (`uav.mismatch.Plant`);
`noise` makes the observation the noisy state estimate (`uav.sensor_noise.EstimatorNoise`)
while reward, crashes and the expert's labels use the true state (a privileged teacher);
`gust_rate` starts, per step and vehicle, a 5-step horizontal gust of up to `gust_max` N.
`nominal_episodes` is the fraction of episodes that fly the nominal vehicle and observe the
true state even so. `set_difficulty(level)` scales F, the noise levels and the gust force by level in [0, 1]
(the curriculum of train/td3.py). `protocol_starts` is the fraction of episodes that start
like an evaluation flight (at rest, 0.5 m from p_d(0), R_d(0)), so the joining transient
is trained on; `settled_starts` the fraction that start almost on the reference.
Reward: eq. 4.1 plus, with `shaping` w > 0, the potential-based term
w (gamma Phi(s') - Phi(s)), Phi = -|p - p_d|_2 (Ng et al. 1999: it leaves the optimal
policy unchanged and gives the far-from-reference transient, where eq. 4.1 is flat, a
gradient). Autoreset is SAME_STEP: the returned observation of a finished vehicle
is already its next episode's first one; ``info["final_obs"]`` holds the true next
observation of every vehicle (use it for the replay buffer).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv

from uav.controllers import (
    ACTIONS,
    Controller,
    GeometricController,
    ReferenceSample,
    TrackerObservation,
    command_from_output,
    output_from_command,
)
from uav.dynamics import QuadrotorParams, QuadState
from uav.errors import InputError
from uav.mismatch import Plant
from uav.rate_control import BatchRateController, output_from_rates, rate_limits, rates_from_output
from uav.references import References
from uav.sensor_noise import EstimatorNoise, SensorNoise
from uav.so3 import expm_so3

REWARD_PEAK = 1.0 / np.sqrt(2.0 * np.pi)  # eq. 4.1 at zero error


def tracking_delta(state: QuadState, ref: ReferenceSample) -> np.ndarray:
    """Delta_t = |p - pd|_1 + |v - vd|_1 + |R - Rd|_1 (entrywise L1), (B,); m, m/s, - summed."""
    return (np.abs(state.position - ref.pos).sum(axis=1) + np.abs(state.velocity - ref.vel).sum(axis=1)
            + np.abs(state.rotation - ref.rotation).sum(axis=(1, 2)))


def tracking_reward(delta: np.ndarray) -> np.ndarray:
    """Eq. 4.1: exp(-Delta^2 / 2) / sqrt(2 pi), the standard normal density of Delta."""
    delta = np.asarray(delta, dtype=float)
    return np.exp(-0.5 * delta * delta) * REWARD_PEAK


SETTLED_SCALE = 0.05
"""Start errors of `settled_starts` episodes relative to the usual ones (0.5 m -> 2.5 cm etc.)."""

TEACHERS = ("estimate", "truth")
"""What the labelling controller sees: the state estimate the policy observes, or the true state."""


@dataclass
class Randomization:
    """Domain randomization, shaping and labelling of training episodes: the one home of these
    fields (`EnvConfig` and `train.td3.TrackerConfig` both inherit them)."""

    mismatch: float = 0.0
    """Model mismatch F of `uav.mismatch.Plant` (0: the nominal vehicle)."""
    noise: bool = False
    """Observe the noisy state estimate (`uav.sensor_noise`)."""
    gust_rate: float = 0.0
    """Probability per step and vehicle that a 5-step gust starts."""
    gust_max: float = 40.0
    """Largest gust force [N] (uniform in [0, gust_max], horizontal)."""
    protocol_starts: float = 0.0
    """Fraction of episodes that start like an evaluation flight (rest, 0.5 m off, t = 0)."""
    shaping: float = 0.0
    """Weight w of the potential-based shaping term (module docstring)."""
    settled_starts: float = 0.0
    """Fraction of episodes that start almost on the reference (the start errors of `EnvConfig`
    times `SETTLED_SCALE`), so that imitation sees many settled states: their small commands
    are where a copy of the teacher loses precision (steady-state error)."""
    nominal_episodes: float = 0.0
    """Fraction of episodes that fly the nominal vehicle and observe the true state (no mismatch,
    lag, delay or noise; gusts as configured), so that a randomized recipe still sees the nominal
    conditions it is evaluated under too."""
    teacher: str = "estimate"
    """State the expert labels are computed from (`expert_output`): 'estimate', the one the policy
    observes (with `noise` the noisy estimate), or 'truth', the true state (a privileged teacher).
    With noise, truth labels are not a function of the observation: regression then learns their
    conditional mean given the estimate, a feedback gain shrunk towards zero near the reference
    (errors in variables), which is a steady-state error."""

    @classmethod
    def pick(cls, config) -> dict:
        """The randomization fields of any config that has them, as keyword arguments."""
        return {f.name: getattr(config, f.name) for f in fields(cls)}


@dataclass
class EnvConfig(Randomization):
    """Episode and start-state distribution of `TrackerEnv` (plus the `Randomization` fields)."""

    n_envs: int = 64
    """Vehicles simulated at once."""
    extended: bool = False
    """False: the 36-dim state of §4.2.1; True: 42-dim with desired and actual body rate."""
    episode_steps: int = 300
    """Control periods per episode (3 s at dt = 0.01 s)."""
    start_offset: float = 0.5
    """Largest initial position error [m]."""
    start_velocity: float = 0.5
    """Largest initial velocity error [m/s]."""
    start_tilt: float = 0.15
    """Largest initial attitude error [rad] (rotation about a random axis)."""
    start_rate: float = 0.5
    """Largest initial body-rate error [rad/s]."""
    crash_distance: float = 2.0
    """Distance to the reference [m] that ends an episode as a crash."""
    gamma: float = 0.98
    """Discount used by the shaping term (the learner's)."""
    action: str = "torque"
    """'torque': y is thrust + body torques; 'rates': thrust + body rates (CTBR), turned into
    torques by the PX4 rate loop (`uav.rate_control`) on the observed body rate."""


def take(state: QuadState, rows) -> QuadState:
    """Rows of a QuadState (copies)."""
    return QuadState(state.position[rows], state.velocity[rows], state.rotation[rows], state.body_rate[rows])


def _random_vectors(rng: np.random.Generator, n: int, largest: float) -> np.ndarray:
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return d * rng.uniform(0.0, largest, (n, 1))


class TrackerEnv(VectorEnv):
    """N quadrotors tracking training references; see the module docstring."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, refs: References, config: EnvConfig | None = None, params: QuadrotorParams | None = None,
                 seed: int = 0):
        self.refs = refs
        self.config = config or EnvConfig()
        self.params = params or QuadrotorParams()
        self.dt = refs.dt
        self.plant = Plant(int(self.config.n_envs), self.params, self.config.mismatch, rng=seed)
        self.level = 1.0
        self.noise = EstimatorNoise(int(self.config.n_envs), self.dt, [seed, 13]) if self.config.noise else None
        self.gust_left = np.zeros(int(self.config.n_envs), dtype=int)
        self.gust_force = np.zeros((int(self.config.n_envs), 3))
        if self.config.teacher not in TEACHERS:
            raise InputError(f"unknown teacher {self.config.teacher!r}; choose one of {TEACHERS}")
        if self.config.action not in ACTIONS:
            raise InputError(f"unknown action space {self.config.action!r}; choose one of {ACTIONS}")
        self.rate_loop = BatchRateController(self.params.torque_max) if self.config.action == "rates" else None
        self.gyro = np.zeros((int(self.config.n_envs), 3))  # body rate the rate loop sees next step
        self.observation = TrackerObservation(extended=self.config.extended, dt=self.dt)
        self.num_envs = n = int(self.config.n_envs)
        d = self.observation.size
        self.single_observation_space = gym.spaces.Box(-np.inf, np.inf, (d,), np.float64)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (n, d), np.float64)
        # y = 0..1 spans the thrust/torque limits (uav.controllers.output_scaling)
        self.single_action_space = gym.spaces.Box(0.0, 1.0, (4,), np.float64)
        self.action_space = gym.spaces.Box(0.0, 1.0, (n, 4), np.float64)
        self._rng = np.random.default_rng(seed)
        self.rows = np.zeros(n, dtype=int)
        self.steps = np.zeros(n, dtype=int)  # reference time index of each vehicle
        self.age = np.zeros(n, dtype=int)  # steps since the episode started
        self.state = QuadState.hover(n)
        self.clean = np.zeros(n, dtype=bool)  # episodes of the nominal vehicle (`nominal_episodes`)
        self.observed: QuadState | None = None  # the state the latest observation was built from

    # ------------------------------------------------------------------ helpers
    def set_difficulty(self, level: float) -> None:
        """Scale mismatch F, noise levels and gust force by `level` in [0, 1] (new episodes
        draw their vehicles at the current level; noise changes at once)."""
        self.level = float(np.clip(level, 0.0, 1.0))
        self.plant.mismatch = self.config.mismatch * self.level
        if self.noise is not None:
            self.noise.noise = SensorNoise().scaled(self.level)

    def seen(self, state: QuadState | None = None, draw: bool = True) -> QuadState:
        """What the controller observes: the state, or its noisy estimate with `noise`."""
        state = self.state if state is None else state
        if self.noise is None:
            return state
        seen = self.noise.observe(state) if draw else self.noise.peek(state)
        if self.clean.any():  # nominal episodes observe the truth
            for name in ("position", "velocity", "rotation", "body_rate"):
                getattr(seen, name)[self.clean] = getattr(state, name)[self.clean]
        return seen

    def reference(self, offset: int = 0) -> ReferenceSample:
        """Current (offset=0) or next (offset=1) reference sample of every vehicle."""
        return ReferenceSample.at(self.refs, self.steps + offset, self.rows)

    def expert_output(self, controller: Controller) -> np.ndarray:
        """Labels: what a (memoryless) model-based controller commands now, as y (N, 4), from
        the state the last observation was built from (`teacher` 'estimate') or from the true
        state ('truth'). Rates action: the geometric controller's CTBR form (thrust + rates)."""
        state = self.state if self.config.teacher == "truth" or self.observed is None else self.observed
        if self.rate_loop is not None:
            if not isinstance(controller, GeometricController):
                raise InputError("the rates action space takes its labels from a GeometricController")
            f, w = controller.rates_command(state, self.reference())
            lim = np.asarray(rate_limits())
            return output_from_rates(f, np.clip(w, -lim, lim), self.params)
        f, tau = controller.update(0.0, state, self.reference())
        return output_from_command(f, tau, self.params)

    def _start(self, mask: np.ndarray) -> None:
        """Draw new episodes for the vehicles in the boolean mask `mask`."""
        idx = np.flatnonzero(mask)
        m = idx.size
        if m == 0:
            return
        c, rng = self.config, self._rng
        k, t_len = self.refs.pos.shape[:2]
        self.rows[idx] = rng.integers(0, k, m)
        self.steps[idx] = rng.integers(0, max(1, t_len - c.episode_steps), m)  # never past the end
        self.age[idx] = 0
        ref = ReferenceSample.at(self.refs, self.steps[idx], self.rows[idx])
        self.state.position[idx] = ref.pos + _random_vectors(rng, m, c.start_offset)
        self.state.velocity[idx] = ref.vel + _random_vectors(rng, m, c.start_velocity)
        self.state.rotation[idx] = ref.rotation @ expm_so3(_random_vectors(rng, m, c.start_tilt))
        self.state.body_rate[idx] = ref.body_rate + _random_vectors(rng, m, c.start_rate)
        if c.settled_starts > 0:  # some episodes start almost on the reference
            near = rng.uniform(0.0, 1.0, m) < c.settled_starts
            if near.any():
                sub, n_near = idx[near], int(near.sum())
                self.state.position[sub] = ref.pos[near] + _random_vectors(rng, n_near, SETTLED_SCALE * c.start_offset)
                self.state.velocity[sub] = ref.vel[near] + _random_vectors(rng, n_near,
                                                                           SETTLED_SCALE * c.start_velocity)
                self.state.rotation[sub] = ref.rotation[near] @ expm_so3(
                    _random_vectors(rng, n_near, SETTLED_SCALE * c.start_tilt))
                self.state.body_rate[sub] = ref.body_rate[near] + _random_vectors(rng, n_near,
                                                                                  SETTLED_SCALE * c.start_rate)
        if c.protocol_starts > 0:  # some episodes start like an evaluation flight
            proto = idx[rng.uniform(0.0, 1.0, m) < c.protocol_starts]
            if proto.size:
                self.steps[proto] = 0
                r0 = ReferenceSample.at(self.refs, self.steps[proto], self.rows[proto])
                d = rng.normal(size=(proto.size, 3))
                self.state.position[proto] = r0.pos + 0.5 * d / np.linalg.norm(d, axis=1, keepdims=True)
                self.state.velocity[proto] = 0.0
                self.state.rotation[proto] = r0.rotation
                self.state.body_rate[proto] = 0.0
        if c.nominal_episodes > 0:
            self.clean[idx] = rng.uniform(0.0, 1.0, m) < c.nominal_episodes
        self.plant.mismatch = c.mismatch * self.level
        self.plant.restart(mask, rng, nominal=self.clean)
        if self.noise is not None:
            self.noise.restart(mask)
        self.gust_left[idx] = 0

    def _first_observation(self, mask: np.ndarray) -> np.ndarray:
        """Observation of freshly started vehicles. Their acceleration estimate starts as if
        they had been flying the reference (a = a_d); later ones are backward differences."""
        ref = ReferenceSample.at(self.refs, self.steps[mask], self.rows[mask])
        seen = self.seen(draw=False)
        sub = take(seen, mask)
        if self.observed is None:
            self.observed = seen
        else:
            for name in ("position", "velocity", "rotation", "body_rate"):
                getattr(self.observed, name)[mask] = getattr(sub, name)
        self.gyro[mask] = sub.body_rate
        if self.rate_loop is not None:
            self.rate_loop.reset(self.num_envs, rows=mask)
        self.observation.set_previous_velocity(sub.velocity, rows=mask)
        return self.observation.build(sub, ref, ref.acc)

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        everyone = np.ones(self.num_envs, dtype=bool)
        self.observation.set_previous_velocity(np.zeros((self.num_envs, 3)))
        if self.rate_loop is not None:
            self.rate_loop.reset(self.num_envs)
        self._start(everyone)
        return self._first_observation(everyone), {}

    def step(self, actions):
        y = np.asarray(actions, dtype=float)
        if y.shape != (self.num_envs, 4) or not np.isfinite(y).all():
            raise InputError(f"actions must be a finite ({self.num_envs}, 4) array of actor outputs, got {y.shape}")
        c = self.config
        if self.rate_loop is None:
            thrust, torque = command_from_output(y, self.params)
        else:
            thrust, rates = rates_from_output(y, self.params)
            torque = self.rate_loop.step(rates, self.gyro, self.dt)
        force = self._gust_force()
        dist0 = np.linalg.norm(self.state.position - self.reference().pos, axis=1)
        self.state, _, _ = self.plant.step(self.state, thrust, torque, self.dt, force=force)
        self.steps += 1
        self.age += 1
        ref = self.reference()
        seen = self.seen()
        self.observed = seen
        self.gyro = seen.body_rate.copy()
        final_obs = self.observation(seen, ref)
        delta = tracking_delta(self.state, ref)
        dist = np.linalg.norm(self.state.position - ref.pos, axis=1)
        bad = (~self.state.is_finite()) | (dist > c.crash_distance) | (self.state.position[:, 2] > 0) \
            | (self.state.rotation[:, 2, 2] < 0)
        reward = tracking_reward(np.nan_to_num(delta, nan=1e3))
        if c.shaping > 0:  # potential-based: w (gamma Phi(s') - Phi(s)), Phi = -distance
            reward = reward + c.shaping * (dist0 - c.gamma * np.nan_to_num(dist, nan=c.crash_distance))
        reward = np.where(bad, 0.0, reward)
        truncated = (self.age >= self.config.episode_steps) & ~bad
        done = bad | truncated
        obs = final_obs.copy()
        if done.any():
            if bad.any():  # keep the frozen state finite before it is replaced
                self.state.position[bad] = 0.0
                self.state.velocity[bad] = 0.0
                self.state.rotation[bad] = np.eye(3)
                self.state.body_rate[bad] = 0.0
            self._start(done)
            obs[done] = self._first_observation(done)
        info = {"final_obs": np.nan_to_num(final_obs, nan=0.0, posinf=0.0, neginf=0.0), "delta": delta,
                "crashed": bad}
        return obs, reward, bad, truncated, info

    def _gust_force(self) -> np.ndarray | None:
        """World-frame gust forces (N, 3) of this step, or None when gusts are off."""
        c = self.config
        if c.gust_rate <= 0:
            return None
        rng = self._rng
        start = (self.gust_left == 0) & (rng.uniform(0.0, 1.0, self.num_envs) < c.gust_rate)
        if start.any():
            m = int(start.sum())
            ang = rng.uniform(0.0, 2 * np.pi, m)
            mag = rng.uniform(0.0, c.gust_max * self.level, m)
            self.gust_force[start] = np.stack([mag * np.cos(ang), mag * np.sin(ang), np.zeros(m)], axis=1)
            self.gust_left[start] = 5
        force = np.where((self.gust_left > 0)[:, None], self.gust_force, 0.0)
        self.gust_left = np.maximum(self.gust_left - 1, 0)
        return force
