"""Closed-loop flights of trajectory trackers on the quadrotor: the evaluation protocol of §4.3.

Owns the protocol (start offset, crash rules, gust timing), `initial_state` (the protocol's
start states), `control_step` (one control period: command, saturation, one dynamics step),
`fly` (batched flights of any `uav.controllers.Controller` over K references, optional
gusts, optionally one shard of a bigger batch) and `evaluate` (fly + `uav.metrics`).
Input checks raise `uav.errors.InputError`.
Must not: define metrics (`uav.metrics`), load networks, import torch or anything beyond
numpy, scipy and `uav`.

Protocol (the same for every controller, trajectory and seed):
- Dynamics `uav.dynamics.Quadrotor` (RKMK4) stepped at the reference sampling dt (0.01 s),
  the command held constant over each step.
- Start: at rest, attitude R_d(0), at p_d(0) + an offset of INITIAL_OFFSET m in a random
  direction (seeded per flight): every flight begins by joining its trajectory, which is
  what `track_time` measures.
- Crash: distance to the reference > CRASH_DISTANCE, below the ground (z > 0), upside
  down (b3 pointing up) or a non-finite state. A crashed vehicle is frozen; its flight
  counts in `crashed` and is left out of the error/power/time means.
- Gusts (`gust="small"|"large"` or a force in N, `uav.disturbances.GustSchedule`, 5 steps,
  horizontal, onset uniform in [GUST_EARLIEST, T - 100]); the metrics they feed are in
  `uav.metrics`.
- Conditions (`uav.mismatch.Conditions`): model mismatch (per-flight mass and inertia
  factors, motor lag, one-step control delay: `uav.mismatch.Plant`, drawn from
  np.random.default_rng([seed, 11])) and estimator noise (`uav.sensor_noise.EstimatorNoise`,
  from np.random.default_rng([seed, 13])): the controller computes its command from the
  noisy estimate, while errors, crashes and power are measured on the true state and the
  applied command. The streams depend on the seed only, so every controller flown with one
  seed meets the same vehicles, noise and gusts.
"""

from __future__ import annotations

import numpy as np

from uav.controllers import Controller, ReferenceSample
from uav.disturbances import GustSchedule
from uav.dynamics import Quadrotor, QuadrotorParams, QuadState
from uav.errors import InputError
from uav.metrics import Flight, flight_metrics, summarize
from uav.mismatch import Conditions, Plant
from uav.power import rotor_power
from uav.references import References
from uav.sensor_noise import EstimatorNoise
from uav.so3 import yaw_from_rotation

__all__ = ["INITIAL_OFFSET", "CRASH_DISTANCE", "GUST_EARLIEST", "initial_state", "control_step", "fly", "evaluate"]

INITIAL_OFFSET = 0.5  # m, distance of the start from p_d(0)
CRASH_DISTANCE = 3.0  # m, farther than this from the reference counts as a crash
GUST_EARLIEST = 300  # step (3 s): gusts hit after the joining transient


def initial_state(refs: References, seed: int | np.random.Generator,
                  offset: float = INITIAL_OFFSET, part: tuple[int, int] | None = None) -> QuadState:
    """Start states of the protocol: at rest, R_d(0), p_d(0) + `offset` m in a seeded random
    direction (one draw per trajectory from np.random.default_rng(seed); a Generator passed
    as `seed` is drawn from and goes on from there). `part` = (first, total): `refs` are rows
    first .. of a batch of `total` trajectories, and get those rows' directions."""
    first, total = _part(refs, part)
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(total, 3))[first:first + len(refs)]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    state = QuadState.hover(len(refs), refs.pos[:, 0] + offset * d)
    state.rotation[:] = refs.rotation[:, 0]
    return state


def _part(refs: References, part: tuple[int, int] | None) -> tuple[int, int]:
    """(first row, batch size) of `refs` within the batch they were cut from (see `fly`)."""
    if part is None:
        return 0, len(refs)
    first, total = (int(v) for v in part)
    if not (0 <= first and first + len(refs) <= total):
        raise InputError(f"part {part}: {len(refs)} trajectories from row {first} do not fit a batch of {total}")
    return first, total


def control_step(controller: Controller, quad: Quadrotor, n: int, dt: float, state: QuadState,
                 ref: ReferenceSample, force: np.ndarray | None = None) -> tuple[QuadState, np.ndarray, np.ndarray]:
    """One control period at t = n dt: the controller's command for `state` and `ref`,
    saturated to the vehicle's limits and held over one dynamics step of dt (external
    `force` in N, world frame, optional). Returns (next state, thrust (B,) N, torque (B, 3)
    N m), the command as applied."""
    thrust, torque = controller.update(n * dt, state, ref)
    thrust, torque, _ = quad.saturate(thrust, torque)
    return quad.step(state, thrust, torque, dt, force=force), thrust, torque


def fly(controller: Controller, refs: References, seed: int = 0, gust: str | float | None = None,
        offset: float = INITIAL_OFFSET, record: bool = False, params: QuadrotorParams | None = None,
        conditions: Conditions | None = None, part: tuple[int, int] | None = None) -> Flight:
    """Fly `controller` along all K references at once (see the module docstring).

    `conditions` adds mismatch and noise (and a gust, if `gust` is not given). `part` =
    (first, total): `refs` are rows first .. first + K - 1 of a batch of `total` trajectories
    (a shard of a sharded evaluation); every random stream is drawn for the whole batch and
    these rows keep their share, so the flights are those rows of the whole batch's flight."""
    params = params or controller.params
    cond = conditions or Conditions()
    if gust is None:
        gust = cond.gust
    first, total = _part(refs, part)
    k = len(refs)
    plant = Plant(total, params, cond.mismatch, rng=np.random.default_rng([seed, 11]))
    noise = EstimatorNoise(total, refs.dt, np.random.default_rng([seed, 13])) if cond.noise else None
    if part is not None:
        plant = plant.rows(first, k)
        noise = noise.rows(first, k) if noise is not None else None
    k, t_len = refs.pos.shape[:2]
    dt = refs.dt
    if abs(dt - controller.dt) > 1e-12:
        raise InputError(f"reference dt {dt} s differs from the controller period {controller.dt} s")
    state = initial_state(refs, seed, offset, part=(first, total))
    schedule = None
    if gust is not None:
        if t_len < GUST_EARLIEST + 100:
            raise InputError(f"gust evaluation needs references of at least {GUST_EARLIEST + 100} samples")
        schedule = GustSchedule.sample(total, t_len - 100 + 5, gust, np.random.default_rng([seed, 7]),
                                       earliest=GUST_EARLIEST)
        if part is not None:
            rows = slice(first, first + k)
            schedule = GustSchedule(schedule.onset_steps[rows].copy(), schedule.forces[rows].copy(), schedule.duration)
    out = {name: np.zeros((k, t_len)) for name in ("pos_err_l1", "vel_err_l1", "distance", "power", "yaw_err")}
    positions = np.zeros((k, t_len, 3)) if record else None
    alive = np.ones(k, dtype=bool)
    crash_step = np.full(k, t_len)
    controller.reset(k)
    for n in range(t_len):
        ref = ReferenceSample.at(refs, n)
        dp = state.position - ref.pos
        out["pos_err_l1"][:, n] = np.abs(dp).sum(axis=1)
        out["vel_err_l1"][:, n] = np.abs(state.velocity - ref.vel).sum(axis=1)
        out["distance"][:, n] = np.linalg.norm(dp, axis=1)
        out["yaw_err"][:, n] = np.abs((yaw_from_rotation(state.rotation) - ref.yaw + np.pi) % (2 * np.pi) - np.pi)
        if record:
            positions[:, n] = state.position
        bad = (~state.is_finite()) | (out["distance"][:, n] > CRASH_DISTANCE) | (state.position[:, 2] > 0.0) \
            | (state.rotation[:, 2, 2] < 0.0)
        newly = bad & alive
        crash_step[newly] = n
        alive &= ~bad
        if newly.any():  # freeze crashed vehicles at a harmless state so numbers stay finite
            state.position[newly] = ref.pos[newly]
            state.velocity[newly] = ref.vel[newly]
            state.rotation[newly] = ref.rotation[newly]
            state.body_rate[newly] = ref.body_rate[newly]
        force = schedule.force_at(n) if schedule is not None else None
        seen = noise.observe(state) if noise is not None else state
        thrust, torque = controller.update(n * dt, seen, ref)
        state, thrust, torque = plant.step(state, thrust, torque, dt, force=force)
        out["power"][:, n] = rotor_power(thrust, torque, params)
    return Flight(**out, crashed=~alive, crash_step=crash_step, dt=dt, positions=positions,
                  gust_onset=None if schedule is None else schedule.onset_steps,
                  gust_force=None if schedule is None else schedule.forces)


def evaluate(controller: Controller, refs: References, seed: int = 0, gust: str | float | None = None,
             record: bool = False, conditions: Conditions | None = None, mismatch: float = 0.0,
             noise: bool = False) -> tuple[dict, Flight]:
    """Fly and summarize: (summary dict per shape + mean, the Flight). The conditions are
    `conditions`, or else those of `mismatch` and `noise` (with `gust`)."""
    if conditions is None and (mismatch or noise):
        conditions = Conditions(mismatch=mismatch, noise=noise)
    flight = fly(controller, refs, seed=seed, gust=gust, record=record, conditions=conditions)
    return summarize(flight_metrics(flight), np.asarray(refs.shape)), flight
