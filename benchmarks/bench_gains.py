"""Thrust cost of the planner's trajectory layer with the default weights Q, R, S and with the
GA's (`uav.gains.select_gains(seed=0)`, §3.4.2), on the same scenarios and the same plans.

Two planners, each flown by the lower level (2 s LQR segment per move, chained states):
A* (the same path under both weights: the difference is the trajectory layer alone) and the
shipped DQN under the masked rule (its decisions may change with the states the weights give).
Writes results/planner_gains.json, planner_gains.md and planner_gains.png (Figs. 3.10-3.11
style: thrust and speed along one A* path under both weights).

    python benchmarks/bench_gains.py [--scenarios 200] [--seed 2026] [--quick]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _results import results_dir, use_quick, write  # noqa: E402


def fly_paths(paths: list, scenarios, gains) -> dict:
    """Fly fixed move sequences through the planner env; per-scenario thrust cost (N), moves,
    collided, and the state-dependent trajectory of scenario 0 (thrust, speed)."""
    from train.planner_env import BatchedPlannerEnv, PlannerEnvConfig
    from uav.world import ACTIONS

    index = {tuple(int(v) for v in a): j for j, a in enumerate(ACTIONS)}
    moves = [[index[tuple(int(v) for v in d)] for d in np.diff(np.asarray(p), axis=0)] for p in paths]
    k = len(scenarios)
    env = BatchedPlannerEnv(k, PlannerEnvConfig(on_collision="terminate", w_max=200, gains=gains))
    env.reset(scenarios=scenarios)
    thrust = np.zeros(k)
    collided = np.zeros(k, dtype=bool)
    live = np.array([len(m) > 0 for m in moves])
    t = 0
    while live.any():
        action = np.array([m[t] if t < len(m) else 0 for m in moves])
        _, _, term, trunc, info = env.step(action)
        thrust[live] += info["thrust_cost"][live]
        collided |= live & info["collided"]
        live &= ~(term | trunc | info["collided"]) & np.array([t + 1 < len(m) for m in moves])
        t += 1
    return {"thrust": thrust, "moves": np.array([len(m) for m in moves]), "collided": collided}


def profile(path, gains) -> dict:
    """Thrust (N) and speed (m/s) against time along one path, segments chained."""
    from uav.trajectory import generator_from_gains, rest_state

    gen = generator_from_gains(gains)
    x = rest_state(np.asarray(path[:1], dtype=float))
    f, v = [], []
    for cell in path[1:]:
        seg = gen.generate(x, np.asarray([cell], dtype=float))
        f.append(seg.thrust[0, :-1])
        v.append(np.linalg.norm(seg.velocities[0, :-1], axis=1))
        x = seg.final_states
    return {"t": np.arange(sum(len(a) for a in f)) * gen.h, "thrust": np.concatenate(f), "speed": np.concatenate(v)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", type=int, default=200)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--tier", default="thesis")
    ap.add_argument("--model", type=Path, default=None, help="planner checkpoint (default: the shipped one)")
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)
    if args.quick:
        use_quick()
        args.scenarios = min(args.scenarios, 20)
    from artifacts import shipped
    from train.eval_planner import dqn_q, env_config_of, load_planner, rollout
    from train.planning_baselines import astar
    from uav.gains import select_gains
    from uav.world_families import family_scenarios

    sel = select_gains(seed=0)
    ga = sel.to_data(seed=0)
    sc = family_scenarios(args.tier, args.scenarios, args.seed, difficulty=1.0)
    paths = [astar(sc.occupancy[i], sc.start[i], sc.target[i]) for i in range(len(sc))]
    rows, per = [], {}
    for name, gains in (("default", None), ("GA", ga)):
        r = fly_paths(paths, sc, gains)
        ok = ~r["collided"]
        per[("A*", name)] = r
        rows.append({"planner": "A* (same paths)", "gains": name, "scenarios": len(sc), "collided": int((~ok).sum()),
                     "thrust_N": float(r["thrust"][ok].mean()), "thrust_per_move_N": float(
                         (r["thrust"][ok] / np.maximum(r["moves"][ok], 1)).mean())})
    model = args.model or shipped("planner.pt")
    net, ck = load_planner(model)
    for name, gains in (("default", None), ("GA", ga)):
        env_cfg = env_config_of(ck, w_max=100, max_failures=5, gains=gains)
        r = rollout(dqn_q(net), sc, env_cfg, policy="masked", seed=0)
        reached = np.isin(r["outcome"], (1, 2))
        per[("DQN", name)] = {"thrust": r["thrust_cost"], "reached": reached, "moves": r["waypoints"]}
        rows.append({"planner": "DQN (masked rule)", "gains": name, "scenarios": len(sc),
                     "success": float(np.mean(r["outcome"] == 1)), "thrust_N": float(r["thrust_cost"][reached].mean()),
                     "thrust_per_move_N": float((r["thrust_cost"][reached] / np.maximum(r["waypoints"][reached], 1))
                                                .mean())})
    a_def, a_ga = per[("A*", "default")], per[("A*", "GA")]
    both = ~a_def["collided"] & ~a_ga["collided"]
    diff_astar = float(100 * (a_ga["thrust"][both].sum() / a_def["thrust"][both].sum() - 1))
    d_def, d_ga = per[("DQN", "default")], per[("DQN", "GA")]
    both_d = d_def["reached"] & d_ga["reached"]
    diff_dqn = float(100 * (d_ga["thrust"][both_d].sum() / d_def["thrust"][both_d].sum() - 1))
    longest = int(np.argmax([len(p) for p in paths]))
    prof = {name: profile(paths[longest], g) for name, g in (("default", None), ("GA", ga))}
    notes = (f"{len(sc)} tier-'{args.tier}' scenarios (family generator, difficulty 1), seed {args.seed}. "
             f"GA weights: select_gains(seed=0), scale factors c_Q, c_R, c_S = "
             f"{', '.join(f'{v:.3g}' for v in sel.scales)} on the default Q, R, S (fitness {sel.best_fitness:.1f} N "
             f"per sample move).\nThrust cost: the L1 norm of the thrust samples of every flown segment, hover "
             f"included (894 N per hover segment). A* flies the same paths under both weights: total thrust GA vs "
             f"default {diff_astar:+.3f} % on the {int(both.sum())} paths both fly without collision. DQN (masked "
             f"rule): {diff_dqn:+.3f} % on the {int(both_d.sum())} scenarios both reach.")
    write("planner_gains", "Trajectory layer: default vs GA weights (thrust cost)", rows,
          [("planner", "planner"), ("gains", "weights"), ("scenarios", "scenarios"), ("success", "success"),
           ("collided", "collided"), ("thrust_N", "thrust cost (N)"), ("thrust_per_move_N", "per move (N)")],
          notes=notes, extra={"ga_gains": ga, "astar_thrust_diff_percent": diff_astar,
                              "dqn_thrust_diff_percent": diff_dqn, "model": Path(model).name,
                              "profile_path_cells": [list(map(int, c)) for c in paths[longest]]})
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 3.8))
    for name, p in prof.items():
        axes[0].plot(p["t"], p["thrust"], label=f"{name} weights")
        axes[1].plot(p["t"], p["speed"], label=f"{name} weights")
    axes[0].set_ylabel("thrust (N)")
    axes[1].set_ylabel("speed (m/s)")
    for ax in axes:
        ax.set_xlabel("time (s)")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.suptitle(f"One A* path ({len(paths[longest]) - 1} moves), default vs GA trajectory weights")
    fig.tight_layout()
    fig.savefig(results_dir() / "planner_gains.png", dpi=110)
    plt.close(fig)
    print(results_dir() / "planner_gains.json")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
