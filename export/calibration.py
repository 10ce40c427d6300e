"""Calibration inputs for quantization: recorded states from a file or the checkpoint, or a
documented synthetic stand-in when none were recorded.

Owns: reading `--calib FILE.npz` (one array per graph input, named like the input; the
planner's grid may be (B, N, N, N) or (B, 1, N, N, N)), the checkpoint's
`extra["calibration"]`, and stand-ins per kind when none were recorded: for the tracker,
states recorded by flying `uav.controllers.GeometricController` (the model-based controller
the actor is pre-trained to imitate) along seeded `uav.references` trajectories; for the
planner, seeded `uav.world` scenarios with the §3.2.1 encoding and a plausible 9-vector.
The export report says which source was used. Input checks raise `uav.errors.InputError`.
Must not: import torch or train.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from export.graph import Graph
from uav.errors import InputError


def _fit(name: str, arr: np.ndarray, shape: tuple) -> np.ndarray:
    arr = np.asarray(arr, dtype=np.float64)
    if arr.ndim < 1 or arr.shape[0] == 0:
        raise InputError(f"calibration array {name!r} is empty")
    if arr.shape[1:] != shape:
        if int(np.prod(arr.shape[1:])) == int(np.prod(shape)):
            arr = arr.reshape((arr.shape[0], *shape))
        else:
            expected = ", ".join(map(str, shape))
            raise InputError(f"calibration array {name!r} has shape {arr.shape}, expected (B, {expected})")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"calibration array {name!r} contains NaN or inf")
    return arr


def check_feeds(graph: Graph, feeds: dict, source: str) -> dict:
    """Select and reshape the arrays of `feeds` that `graph` needs; InputError naming gaps."""
    out = {}
    for name, shape in graph.inputs.items():
        if name not in feeds:
            raise InputError(f"{source} has no array {name!r} (has {sorted(feeds)}); the model's inputs are "
                             f"{list(graph.inputs)}")
        out[name] = _fit(name, feeds[name], tuple(shape))
    sizes = {v.shape[0] for v in out.values()}
    if len(sizes) != 1:
        raise InputError(f"{source}: inputs have different numbers of samples {sorted(sizes)}")
    return out


def load_npz(path, graph: Graph) -> dict:
    """Calibration states from an .npz file (arrays named after the graph inputs)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"calibration file {path} does not exist")
    try:
        with np.load(path, allow_pickle=False) as data:
            feeds = {k: data[k] for k in data.files}
    except Exception as exc:  # noqa: BLE001 - numpy raises many types for bad files
        raise InputError(f"{path} is not a readable .npz file ({type(exc).__name__})") from None
    return check_feeds(graph, feeds, str(path))


def _small_rotations(rng: np.random.Generator, n: int, max_angle: float) -> np.ndarray:
    from uav.so3 import expm_so3

    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    return expm_so3(axis * rng.uniform(0.0, max_angle, (n, 1)))


def synthetic_planner(graph: Graph, n: int, seed: int) -> dict:
    """Planner states: seeded worlds (0-25 obstacle cells), the UAV at the start cell, the
    9-vector [b = start - target (m, cells of 1 m), v ~ N(0, 0.7) m/s, a ~ N(0, 1.5) m/s^2]."""
    from uav.world import encode, generate_scenarios

    shape = graph.inputs["grid"]
    size = int(shape[-1])
    sc = generate_scenarios(n, seed, size=size, obstacles=(0, min(25, size**3 // 4)))
    rng = np.random.default_rng(seed + 1)
    grid = encode(sc.occupancy, sc.target, sc.start).astype(np.float64).reshape((n, *shape))
    state = np.concatenate([(sc.start - sc.target).astype(np.float64), rng.normal(0, 0.7, (n, 3)),
                            rng.normal(0, 1.5, (n, 3))], axis=1)
    return {"grid": grid, "state": state}


def synthetic_tracker(graph: Graph, n: int, seed: int) -> dict:
    """Tracker observations (uav.controllers.TrackerObservation layout) near hover: desired
    position offset N(0, 0.5) m, velocities N(0, 1) m/s, accelerations N(0, 2) m/s^2,
    attitudes tilted by up to 0.35 rad, body rates N(0, 0.5) rad/s (extended state)."""
    dim = int(graph.inputs["state"][0])
    rng = np.random.default_rng(seed)
    obs = np.zeros((n, dim))
    obs[:, 0:3] = rng.normal(0, 0.5, (n, 3))
    obs[:, 3:6] = rng.normal(0, 1.0, (n, 3))
    obs[:, 6:9] = rng.normal(0, 2.0, (n, 3))
    obs[:, 9:18] = _small_rotations(rng, n, 0.35).reshape(n, 9)
    obs[:, 21:24] = obs[:, 3:6] + rng.normal(0, 0.3, (n, 3))
    obs[:, 24:27] = obs[:, 6:9] + rng.normal(0, 0.5, (n, 3))
    obs[:, 27:36] = _small_rotations(rng, n, 0.35).reshape(n, 9)
    if dim > 36:
        obs[:, 36:dim] = rng.normal(0, 0.5, (n, dim - 36))
    return {"state": obs}


def flown_tracker(graph: Graph, n: int, seed: int, per_shape: int = 6, steps: int = 400,
                  start_offset: float = 0.5) -> dict:
    """Tracker observations recorded in closed loop: the geometric controller flies
    `per_shape` seeded references of each shape from `start_offset` m off the start, and the
    `TrackerObservation` (36 or 42 entries, as the graph's input) of every step is kept;
    `n` of them are drawn (seeded). Numpy only: the start states and control periods of
    `uav.rollout` (without its crash rules: no vehicle is frozen, non-finite rows are dropped)."""
    from uav.controllers import GeometricController, ReferenceSample, TrackerObservation
    from uav.dynamics import Quadrotor
    from uav.references import SHAPES, References, sample_family
    from uav.rollout import control_step, initial_state

    dim = int(graph.inputs["state"][0])
    if dim not in (36, 42):
        return synthetic_generic(graph, n, seed)
    refs = References.concatenate(sample_family(shape, per_shape, np.random.SeedSequence(seed, spawn_key=(9, i)))
                                  for i, shape in enumerate(SHAPES))
    steps = min(steps, refs.pos.shape[1])
    k = len(refs)
    rng = np.random.default_rng(seed)
    state = initial_state(refs, rng, start_offset)  # draws the start directions from rng
    ctrl = GeometricController(dt=refs.dt)
    obs_fn = TrackerObservation(extended=dim == 42, dt=refs.dt)
    quad = Quadrotor(ctrl.params)
    ctrl.reset(k)
    obs = np.zeros((steps, k, dim))
    for t in range(steps):
        ref = ReferenceSample.at(refs, t)
        obs[t] = obs_fn(state, ref)
        state, _, _ = control_step(ctrl, quad, t, refs.dt, state, ref)
    flat = obs.reshape(-1, dim)
    flat = flat[np.all(np.isfinite(flat), axis=1)]
    pick = rng.choice(flat.shape[0], size=min(n, flat.shape[0]), replace=False)
    return {"state": flat[pick]}  # random order, so the 80/20 calibration split mixes flight phases


def synthetic_generic(graph: Graph, n: int, seed: int) -> dict:
    """Standard normal inputs (for test graphs of no known kind)."""
    rng = np.random.default_rng(seed)
    return {k: rng.normal(0, 1, (n, *shape)) for k, shape in graph.inputs.items()}


def synthetic(graph: Graph, n: int = 512, seed: int = 0) -> tuple[dict, str]:
    """Stand-in calibration inputs for the graph's kind and a label of their source."""
    if graph.kind == "planner_dqn" and set(graph.inputs) == {"grid", "state"}:
        return synthetic_planner(graph, n, seed), "synthetic:uav.world scenarios"
    if graph.kind == "tracker_actor" and list(graph.inputs) == ["state"] and graph.inputs["state"][0] in (36, 42):
        return flown_tracker(graph, n, seed), "flown:geometric controller on uav.references"
    return synthetic_generic(graph, n, seed), "synthetic:standard normal"
