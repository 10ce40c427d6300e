"""Sharded evaluation: split a batch of scenarios over N Ray workers and merge the per-scenario
results so that the metrics are identical to one process evaluating the whole batch.

Owns: the split (contiguous, near-equal, in order), running one function per shard as Ray
tasks (in this process when N is 1), concatenating per-scenario arrays in scenario order, the
sharded classical-planner evaluation (`evaluate_planner`) and the sharded tracker evaluation
(`evaluate_trackers`).
Must not: change the evaluation protocol: the scenarios, the planners, the lower level and the
metrics (`summarize`) are train.eval_planner's; this module only decides where each scenario
is computed.

Why the merge is exact: the scenarios are drawn once, in the driver, from the evaluation seed
(the same `scenarios_for` call as one process), each shard computes the per-scenario arrays
of its slice (a classical planner's plan and flight depend on its own scenario only), and the
metrics are computed once, from the concatenated arrays, by the same function. Timings
(latency_ms_*, plan_ms_p50) are measured, never identical between runs.
Trackers: a shard flies its rows of the trajectory batch with `uav.rollout.fly(part=...)`,
which draws every random stream (start offsets, vehicles, noise, gusts) for the whole batch
and keeps the shard's rows; a vehicle's flight does not depend on the other vehicles of its
batch, so the per-flight metrics are those of one process, bit for bit.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from uav.errors import InputError

__all__ = ["TIMING_KEYS", "concat", "evaluate_planner", "evaluate_trackers", "map_shards", "shard_bounds"]

TIMING_KEYS = ("latency_ms_p50", "latency_ms_p99", "plan_ms_p50", "eval_wall_s")


def shard_bounds(total: int, workers: int) -> list[tuple[int, int]]:
    """[start, stop) ranges covering range(total) in order, as equal as can be (sizes differ by <= 1)."""
    if total < 1:
        raise InputError(f"nothing to split: {total} scenarios")
    if workers < 1:
        raise InputError(f"--workers must be >= 1, got {workers}")
    n = min(workers, total)
    edges = [total * i // n for i in range(n + 1)]
    return [(edges[i], edges[i + 1]) for i in range(n)]


def map_shards(fn: Callable, shards: Sequence, address: str | None = None, num_cpus: int | None = None) -> list:
    """[fn(shard) for shard in shards], each call a Ray task (one CPU, one thread each), results
    in shard order. One shard runs in this process (no Ray). A Ray that is already initialized
    is used; else a local one is started (or `address` joined) and shut down afterwards."""
    if len(shards) == 1:
        return [fn(shards[0])]
    import ray

    from edgeflight_cli.sweep.runner import start_ray

    started = start_ray(address, num_cpus or len(shards))
    try:
        task = ray.remote(fn).options(num_cpus=1, max_retries=3)  # Ray sets OMP_NUM_THREADS=1 for a 1-CPU task
        return ray.get([task.remote(ray.put(s)) for s in shards])
    finally:
        if started:
            ray.shutdown()


def concat(parts: Sequence[dict]) -> dict:
    """Join per-scenario results of consecutive shards: arrays are concatenated, lists extended."""
    out = {}
    for key in parts[0]:
        values = [p[key] for p in parts]
        out[key] = np.concatenate(values) if isinstance(values[0], np.ndarray) else [x for v in values for x in v]
    return out


def baseline_arrays(job: tuple) -> dict:
    """Per-scenario results of a classical planner on one shard: job = (name, Scenarios, w_max)
    (train.eval_planner.baseline_arrays, the one-process evaluation's own calls)."""
    from train.eval_planner import baseline_arrays as arrays

    return arrays(*job)


def evaluate_planner(planner: str, scenarios: int = 1000, seed: int = 0, tier: str = "thesis", w_max: int = 100,
                     workers: int = 1, address: str | None = None) -> dict:
    """`edgeflight eval planner --planner NAME --json` with the scenarios split over `workers`
    Ray tasks; the same object as train.eval_planner.evaluate (plus `workers`)."""
    from train.eval_planner import baseline_metrics, scenarios_for
    from train.planning_baselines import PLANNERS

    if planner not in PLANNERS:
        raise InputError(f"sharded evaluation runs the classical planners ({', '.join(PLANNERS)}), not {planner!r}")
    sc = scenarios_for(tier, scenarios, seed)
    parts = map_shards(baseline_arrays, [(planner, sc[a:b], w_max) for a, b in shard_bounds(len(sc), workers)],
                       address=address)
    out = baseline_metrics(planner, concat(parts), sc.distance)
    out.update({"tier": tier, "seed": seed, "scenario_file": None, "grid_size": sc.size, "workers": len(parts)})
    return out


def tracker_metrics(job: tuple) -> dict:
    """Per-flight metrics of one controller on one shard: job = ((controller name, checkpoint
    path), References of the shard's rows, seed, Conditions, (first row, batch size))."""
    from train.eval_tracker import make_controller
    from uav.metrics import flight_metrics
    from uav.rollout import fly

    (name, model), refs, seed, conditions, part = job
    controller = make_controller(name=name, model=model, dt=refs.dt)
    return flight_metrics(fly(controller, refs, seed=seed, conditions=conditions, part=part))


def evaluate_trackers(controllers: Sequence[tuple[str | None, str | None]], refs, seed: int, conditions,
                      workers: int = 1, address: str | None = None) -> list[dict]:
    """`uav.rollout.evaluate`'s summaries (per shape + mean) of each (name, checkpoint path)
    controller, the trajectories split over `workers` Ray tasks per controller, all tasks in one
    Ray session; the same numbers as one process. A checkpoint path must be readable by every
    worker (on a cluster: a shared file system)."""
    from uav.metrics import summarize

    bounds = shard_bounds(len(refs), workers)
    jobs = [(spec, refs[np.arange(a, b)], seed, conditions, (a, len(refs))) for spec in controllers for a, b in bounds]
    parts = map_shards(tracker_metrics, jobs, address=address, num_cpus=workers)
    n = len(bounds)
    shapes = np.asarray(refs.shape)
    return [summarize(concat(parts[i * n:(i + 1) * n]), shapes) for i in range(len(controllers))]
