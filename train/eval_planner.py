"""Evaluation of waypoint planners (§3.5): the DQN checkpoint and the classical baselines on the
same seeded scenarios, the same lower level and the same thrust cost.

Owns the evaluation protocol and its metrics; the JSON object that `edgeflight eval planner`
prints is `evaluate(...)`'s return value. Must not train or change the planners.

Protocol
--------
- Scenarios: `uav.world_families.family_scenarios(tier, K, seed)` for a family name (FAMILIES;
  'thesis' and 'dense' are `uav.world.tier_scenarios`' worlds; all solvable) or a user file
  (`uav.world.load_scenario_file`, which may hold unsolvable worlds). Evaluation seeds are plain
  integers given to np.random.default_rng; training draws from a SeedSequence with a spawn key
  (train/dqn.py TRAIN_STREAM), a stream no such seed reproduces.
- Q-value rules (the DQN, and the no-learning heading rule Q = minus the angle between the move
  and the direction to the target) are flown by one rollout (`rollout`), batched over all
  scenarios, under one of two decision rules of `uav.planner_policy` (`policy`):
  - masked (default; the rule the flying planner in firmware_sim uses, `ReinitPolicy`): greedy
    over the legal-move mask. A move whose trajectory would collide is rejected by the lower
    level before it is flown (a failure); a move back to a cell already visited in this episode
    (a loop) is flown but is a failure too. After a failure the next move is drawn among the
    top-M legal moves, never the one that just failed (stochastic action reinitialization,
    §5.2.2); after a loop it is never the reverse of the move back. Every decision, rejected or
    not, counts towards W_max; more than `max_failures` collided moves end the episode as a
    collision.
  - raw (`RawPolicy`): the argmax of Q over all 26 moves, no mask, no rejection, no redraw; the
    first collided move ends the episode as a collision; loops are flown like any move, and
    W_max decisions end it as a timeout. It measures what the Q values alone do.
- Baselines: one plan per scenario, flown move by move (`train.planning_baselines.fly_paths`).
- Outcomes (§3.5.1): success (reached, no collided move), recovered (reached after rejected
  collided moves), collision, timeout (W_max decisions, or no plan).
  success_rate = success / K; achieve_rate = (success + recovered) / K.
- avg_waypoints (moves flown) and avg_thrust_cost (N, sum of the flown segments' thrust cost
  `uav.trajectory.thrust_cost`) average over the reached scenarios; by_distance splits them by
  the start-target Euclidean distance (cells) into (0,4], (4,8], (8,12], (12,16].
- latency_ms_p50 / _p99: DQN and heading: the median / 99th percentile wall time of one decision
  (Q on one state, batch 1, one torch thread, plus the policy's choice); cpu_ms_p50 / _p99 the
  same decisions' thread CPU time (unaffected by other processes on the cores); baselines: wall
  time of one full plan. plan_ms_p50 is the full plan for all (Q rules: median decisions x p50).
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from train.planner_env import (
    COLLISION,
    OUTCOME_NAMES,
    RECOVERED,
    RUNNING,
    SUCCESS,
    TIMEOUT,
    BatchedPlannerEnv,
    PlannerEnvConfig,
)
from train.planning_baselines import BASELINES, PLANNERS, fly_paths, plan_all
from train.threads import single_threaded
from uav.errors import InputError
from uav.moves import N_ACTIONS
from uav.planner_policy import POLICIES, heading_q, make_policy, masked_argmax, raw_argmax
from uav.world import Scenarios, load_scenario_file
from uav.world_families import FAMILIES, family_scenarios

BINS = ((0, 4), (4, 8), (8, 12), (12, 16))


def scenarios_for(tier: str, count: int, seed: int, scenario_file: str | None = None) -> Scenarios:
    """The evaluation scenarios: a user file when given, else `count` seeded worlds of the family
    `tier` at difficulty 1 (`uav.world_families.family_scenarios`; 'thesis' and 'dense' are
    `uav.world.tier_scenarios`' worlds)."""
    if scenario_file:
        return load_scenario_file(scenario_file)
    if count < 1:
        raise InputError(f"--scenarios must be >= 1, got {count}")
    if tier not in FAMILIES:
        raise InputError(f"unknown tier {tier!r}; choose one of {', '.join(FAMILIES)}")
    return family_scenarios(tier, count, seed)


def summarize(outcome: np.ndarray, waypoints: np.ndarray, thrust: np.ndarray, distance: np.ndarray) -> dict:
    """Metrics of §3.5 from per-scenario arrays (outcome codes of train.planner_env)."""
    k = len(outcome)
    reached = (outcome == SUCCESS) | (outcome == RECOVERED)
    counts = {name: int(np.sum(outcome == code)) for code, name in OUTCOME_NAMES.items()}

    def avg(v, sel):
        return float(np.mean(v[sel])) if np.any(sel) else None

    bins = []
    for lo, hi in BINS:
        sel = (distance > lo) & (distance <= hi)
        bins.append({
            "bin": f"({lo},{hi}]", "scenarios": int(sel.sum()),
            "success_rate": float(np.mean(outcome[sel] == SUCCESS)) if sel.any() else None,
            "reached": int((sel & reached).sum()),
            "avg_waypoints": avg(waypoints, sel & reached), "avg_thrust_cost": avg(thrust, sel & reached),
        })
    return {
        "scenarios": k,
        "success_rate": counts["success"] / k,
        "achieve_rate": (counts["success"] + counts["recovered"]) / k,
        "outcomes": counts,
        "avg_waypoints": avg(waypoints, reached),
        "avg_thrust_cost": avg(thrust, reached),
        "by_distance": bins,
    }


# --- DQN --------------------------------------------------------------------------------
def load_planner(path):
    """(QNetwork in eval mode, checkpoint dict) from a planner checkpoint."""
    import torch

    from train.checkpoint import load_checkpoint
    from train.dqn import KIND
    from train.planner_net import QNetwork

    ck = load_checkpoint(path, kind=KIND)
    net = QNetwork(ck["config"])
    try:
        net.load_state_dict(ck["state_dict"])
    except RuntimeError as exc:
        raise InputError(f"{path}: weights do not match the network config ({str(exc).splitlines()[0]})") from None
    net.eval()
    torch.set_num_threads(1)
    return net, ck


def env_config_of(ck: dict, **overrides) -> PlannerEnvConfig:
    """The env config a checkpoint was trained with (reward, state frame, mask, the trajectory
    layer's weights), for evaluation."""
    base = dict(ck.get("meta", {}).get("env_config", {}))
    keep = {k: base[k] for k in ("reward", "state_frame", "mask", "alpha", "beta", "sigma_deg", "theta_max_deg",
                                 "substeps", "cell_size", "gains") if k in base}
    return PlannerEnvConfig(**{**keep, **overrides})


def dqn_q(net):
    """Q function of a network for `rollout`: (obs, env, rows) -> (len(rows), 26) numpy Q values
    of the episodes `rows` (the network sees only their observations)."""
    from train.dqn import q_values

    return lambda obs, env, rows: q_values(net, {"grid": obs["grid"][rows], "state": obs["state"][rows]})


def heading_q_fn(obs, env, rows) -> np.ndarray:
    """Q function of the no-learning heading rule (`uav.planner_policy.heading_q`) for `rollout`."""
    return heading_q(env.cell[rows], env.target[rows])


def policy_env_config(env_config: PlannerEnvConfig, policy: str) -> PlannerEnvConfig:
    """`env_config` with the collision handling of `policy`: 'masked' rejects collided moves
    (on_collision='stay', up to max_failures), 'raw' ends the episode on the first one."""
    if policy not in POLICIES:
        raise InputError(f"unknown policy {policy!r}; choose one of {', '.join(POLICIES)}")
    return replace(env_config, on_collision="terminate" if policy == "raw" else "stay")


def rollout(q_fn, scenarios: Scenarios, env_config: PlannerEnvConfig, policy: str = "masked", top_m: int = 3,
            seed: int = 0, loops_are_failures: bool = True) -> dict:
    """Fly a Q-value rule on all scenarios under the decision rule `policy` (see the module docstring).

    q_fn(obs, env, rows) -> (len(rows), 26) Q values of the running episodes `rows` (`dqn_q(net)`,
    `heading_q_fn`); finished episodes get no Q values and their (ignored) decisions are made on
    zeros. The decisions are `uav.planner_policy.make_policy(policy, ...)`'s ('masked' is the rule
    the flying planner uses). env_config's collision handling is set from the policy
    (`policy_env_config`); the reward is not computed (reward='thrust', the cheap one: no reward
    changes an outcome, a path or a thrust cost).
    Returns per-scenario arrays: outcome, waypoints (moves flown), thrust_cost (N), decisions,
    failures (collided moves), paths (list of visited cells per scenario).
    """
    rng = np.random.default_rng(seed)
    k = len(scenarios)
    env = BatchedPlannerEnv(k, replace(policy_env_config(env_config, policy), reward="thrust"))
    obs, info = env.reset(scenarios=scenarios)
    mask = info["action_mask"]
    decider = make_policy(policy, scenarios.start, scenarios.size, top_m, rng, loops_are_failures=loops_are_failures)
    outcome = np.zeros(k, dtype=np.int64)
    waypoints = np.zeros(k, dtype=np.int64)
    thrust = np.zeros(k)
    paths = [[tuple(c)] for c in scenarios.start]
    while (outcome == RUNNING).any():
        rows = np.flatnonzero(outcome == RUNNING)
        q = np.zeros((k, N_ACTIONS), dtype=np.float32)
        q[rows] = q_fn(obs, env, rows)
        action = decider.decide(q, mask)
        before = env.cell.copy()
        obs, _, term, trunc, info = env.step(action)
        live = outcome == RUNNING
        flown = live & ~info["collided"]
        waypoints[flown] += 1
        thrust[flown] += info["thrust_cost"][flown]
        newly = live & (info["outcome"] != RUNNING)
        outcome[newly] = info["outcome"][newly]
        cells = env.cell
        for i in np.flatnonzero(flown):
            paths[i].append(tuple(cells[i]))
        decider.observe(action, before, cells, info["collided"], live & ~newly)
        mask = info["action_mask"]
    return {"outcome": outcome, "waypoints": waypoints, "thrust_cost": thrust,
            "decisions": env.steps.copy(), "failures": env.failures.copy(), "paths": paths}


def rollout_dqn(net, scenarios: Scenarios, env_config: PlannerEnvConfig, top_m: int = 3, seed: int = 0,
                loops_are_failures: bool = True, policy: str = "masked") -> dict:
    """`rollout` of the network `net` (its Q values through train.dqn.q_values)."""
    return rollout(dqn_q(net), scenarios, env_config, policy=policy, top_m=top_m, seed=seed,
                   loops_are_failures=loops_are_failures)


def decision_latency_ms(net, scenarios: Scenarios, env_config: PlannerEnvConfig, repeats: int = 200,
                        policy: str = "masked", clock: str = "wall") -> np.ndarray:
    """Times (ms) of single decisions (batch 1): observation -> Q -> the policy's choice
    (masked argmax, or the plain argmax for 'raw'). `net` None times the heading rule.
    clock 'wall': elapsed time (what a flight waits for; inflated when other processes share the
    cores); 'cpu': this thread's CPU time (the decision's own compute, one torch thread)."""
    import torch

    if policy not in POLICIES:
        raise InputError(f"unknown policy {policy!r}; choose one of {', '.join(POLICIES)}")
    if clock not in ("wall", "cpu"):
        raise InputError(f"clock must be 'wall' or 'cpu', got {clock!r}")
    now = time.perf_counter_ns if clock == "wall" else time.thread_time_ns
    env = BatchedPlannerEnv(1, env_config)
    times = []
    with torch.no_grad():
        for r in range(repeats):
            env.reset_envs(np.arange(1), scenarios[r % len(scenarios)])
            t0 = now()
            if net is None:
                q = heading_q(env.cell, env.target)
            else:
                obs = env.observation()
                q = net(torch.from_numpy(obs["grid"]), torch.from_numpy(obs["state"])).numpy()
            if policy == "raw":
                raw_argmax(q)
            else:
                masked_argmax(q, env.action_mask())
            times.append(1e-6 * (now() - t0))
    return np.array(times[10:] if repeats > 20 else times)


def evaluate_model(path, scenarios: Scenarios, w_max: int = 100, max_failures: int = 5, top_m: int = 3,
                   seed: int = 0, policy: str = "masked") -> dict:
    """Metrics of the DQN checkpoint at `path` on `scenarios` under `policy` (module docstring)."""
    from train.planner_net import count_flops, count_params

    with single_threaded():
        net, ck = load_planner(path)
        cfg = ck["config"]
        if cfg.get("grid_size") != scenarios.size:
            raise InputError(f"{path} plans on {cfg.get('grid_size')}^3 grids, the scenarios are {scenarios.size}^3")
        env_cfg = env_config_of(ck, size=scenarios.size, w_max=w_max, max_failures=max_failures)
        env_cfg = policy_env_config(env_cfg, policy)
        t0 = time.perf_counter()
        roll = rollout_dqn(net, scenarios, env_cfg, top_m=top_m, seed=seed, policy=policy)
        wall = time.perf_counter() - t0
        lat = decision_latency_ms(net, scenarios, env_cfg, policy=policy)
        cpu = decision_latency_ms(net, scenarios, env_cfg, policy=policy, clock="cpu")
    out = {"planner": "dqn", "model": str(path)}
    out.update(_rollout_metrics(roll, scenarios, lat, cpu, wall, env_cfg, policy, w_max, max_failures, top_m))
    out.update({"params": count_params(cfg), "flops": count_flops(cfg)})
    return out


def _rollout_metrics(roll, scenarios, lat, cpu, wall, env_cfg, policy, w_max, max_failures, top_m) -> dict:
    out = {"policy": policy}
    out.update(summarize(roll["outcome"], roll["waypoints"], roll["thrust_cost"], scenarios.distance))
    p50 = float(np.median(lat))
    out.update({
        "avg_decisions": float(np.mean(roll["decisions"])), "collided_moves": int(roll["failures"].sum()),
        "latency_ms_p50": p50, "latency_ms_p99": float(np.percentile(lat, 99)),
        "cpu_ms_p50": float(np.median(cpu)), "cpu_ms_p99": float(np.percentile(cpu, 99)),
        "plan_ms_p50": float(np.median(roll["decisions"]) * p50), "eval_wall_s": wall,
        "env": {"reward": env_cfg.reward, "state_frame": env_cfg.state_frame, "mask": env_cfg.mask,
                "on_collision": env_cfg.on_collision, "w_max": w_max,
                "max_failures": max_failures if policy == "masked" else 0,
                "top_m": top_m if policy == "masked" else None},
    })
    return out


def evaluate_heading(scenarios: Scenarios, w_max: int = 100, max_failures: int = 5, top_m: int = 3, seed: int = 0,
                     policy: str = "masked") -> dict:
    """Metrics of the no-learning heading rule (Q = minus the angle between the move and the
    direction to the target) under exactly the DQN's rollout and `policy`."""

    env_cfg = policy_env_config(PlannerEnvConfig(size=scenarios.size, w_max=w_max, max_failures=max_failures),
                                policy)
    with single_threaded():
        t0 = time.perf_counter()
        roll = rollout(heading_q_fn, scenarios, env_cfg, policy=policy, top_m=top_m, seed=seed)
        wall = time.perf_counter() - t0
        lat = decision_latency_ms(None, scenarios, env_cfg, policy=policy)
        cpu = decision_latency_ms(None, scenarios, env_cfg, policy=policy, clock="cpu")
    out = {"planner": "heading"}
    out.update(_rollout_metrics(roll, scenarios, lat, cpu, wall, env_cfg, policy, w_max, max_failures, top_m))
    out.update({"params": 0, "flops": None})
    return out


# --- baselines --------------------------------------------------------------------------
def baseline_arrays(name: str, scenarios: Scenarios, w_max: int = 100) -> dict:
    """Per-scenario results of a classical planner on `scenarios`: outcome codes, waypoints,
    thrust cost, planning time (s) and path vertices (None where it found no path). A
    scenario's results depend on that scenario alone, so slices can run apart (sharded
    evaluation) and be joined."""
    with single_threaded():
        paths, times = plan_all(name, scenarios)
        res = fly_paths(scenarios.occupancy, paths, w_max=w_max)
    outcome = np.where(res.reached, SUCCESS, np.where(res.collided, COLLISION, TIMEOUT))
    return {"outcome": outcome, "waypoints": np.asarray(res.waypoints), "thrust_cost": np.asarray(res.thrust_cost),
            "plan_s": np.asarray(times), "vertices": [len(p) if p is not None else None for p in paths]}


def baseline_metrics(name: str, arrays: dict, distance: np.ndarray) -> dict:
    """The `eval planner` metrics of a classical planner from its per-scenario `baseline_arrays`."""
    out = {"planner": name, "policy": None}
    out.update(summarize(arrays["outcome"], arrays["waypoints"], arrays["thrust_cost"], distance))
    vertices = [v for v in arrays["vertices"] if v is not None]
    out["path_vertices"] = float(np.mean(vertices)) if vertices else None
    p50 = float(np.median(arrays["plan_s"]) * 1e3)
    out.update({"latency_ms_p50": p50, "latency_ms_p99": float(np.percentile(arrays["plan_s"], 99) * 1e3),
                "plan_ms_p50": p50, "params": None, "flops": None})
    return out


def evaluate_baseline(name: str, scenarios: Scenarios, w_max: int = 100) -> dict:
    """Metrics of a classical planner (train.planning_baselines.PLANNERS) on `scenarios`."""
    if name not in PLANNERS:
        raise InputError(f"unknown planner {name!r}; choose one of {', '.join(BASELINES)}")
    return baseline_metrics(name, baseline_arrays(name, scenarios, w_max), scenarios.distance)


def evaluate(model=None, planner=None, scenarios: int = 1000, seed: int = 0, tier: str = "thesis",
             scenario_file: str | None = None, w_max: int = 100, max_failures: int = 5, top_m: int = 3,
             policy: str = "masked") -> dict:
    """The `edgeflight eval planner` JSON object. `policy` ('masked' or 'raw') applies to the
    DQN and to the heading rule; the classical planners fly their own plan (policy None)."""
    if model is not None and planner is not None:
        raise InputError("give either --model or --planner, not both")
    if policy not in POLICIES:
        raise InputError(f"unknown policy {policy!r}; choose one of {', '.join(POLICIES)}")
    if planner is not None and planner not in BASELINES:
        raise InputError(f"unknown planner {planner!r}; choose one of {', '.join(BASELINES)}")
    sc = scenarios_for(tier, scenarios, seed, scenario_file)
    if planner == "heading":
        out = evaluate_heading(sc, w_max=w_max, max_failures=max_failures, top_m=top_m, seed=seed, policy=policy)
    elif planner is not None:
        out = evaluate_baseline(planner, sc, w_max=w_max)
    else:
        if model is None:
            raise InputError("give --model PATH or --planner NAME")
        if not Path(model).is_file():
            raise InputError(f"model {model} does not exist")
        out = evaluate_model(model, sc, w_max=w_max, max_failures=max_failures, top_m=top_m, seed=seed, policy=policy)
    out.update({"tier": None if scenario_file else tier, "seed": None if scenario_file else seed,
                "scenario_file": scenario_file, "grid_size": sc.size})
    return out
