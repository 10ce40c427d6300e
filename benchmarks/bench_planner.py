"""Benchmark of the waypoint planners: the shipped DQN (artifacts/planner.pt) under both decision
rules (masked and raw), the no-learning heading rule under the same two rules, and A*, Theta*,
Lee's maze routing, D* Lite and the Voronoi roadmap, on the same seeded tier-'thesis' scenarios,
the same lower level and the same thrust cost; then the DQN (masked, raw), heading (masked, raw)
and A* on every world family (uav.world_families, difficulty 1); plus, with --ablation,
reduced-budget trainings of the curriculum/refactoring variants.

Writes benchmarks/results/planner_eval.{json,md}, planner_families.{json,md},
planner_by_distance.png, planner_training.png and (with --ablation) planner_ablation.{json,md,png}.
--quick: 50 thesis scenarios, 20 per family (and, with --ablation, 60 episodes or 0.5 min per
variant, 20 scenarios, trained under runs/ablation_quick/), written to benchmarks/results/quick/.

    python benchmarks/bench_planner.py [--scenarios 1000] [--family-scenarios 200] [--seed 2026]
                                       [--model artifacts/planner.pt] [--skip-families]
    python benchmarks/bench_planner.py --ablation --ablation-minutes 5 --ablation-episodes 3000 --skip-eval
    python benchmarks/bench_planner.py --quick [--ablation]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from train.eval_planner import (  # noqa: E402
    BINS,
    RECOVERED,
    SUCCESS,
    decision_latency_ms,
    env_config_of,
    heading_q_fn,
    load_planner,
    policy_env_config,
    rollout,
    rollout_dqn,
    summarize,
)
from train.planner_env import COLLISION, TIMEOUT, PlannerEnvConfig  # noqa: E402
from train.planning_baselines import PLANNERS, fly_paths, plan_all  # noqa: E402
from uav.world import tier_scenarios  # noqa: E402
from uav.world_families import FAMILIES, family_scenarios  # noqa: E402

import _results  # noqa: E402
from _results import write  # noqa: E402

# Table labels; a planner added to PLANNERS without one is shown by its name.
NAMES = {"dqn": "DQN (shipped), masked", "dqn_raw": "DQN (shipped), raw", "heading": "heading, masked",
         "heading_raw": "heading, raw", "astar": "A*", "theta": "Theta*", "maze": "Lee maze", "dstar": "D* Lite",
         "voronoi": "Voronoi"}
Q_RULES = ("dqn", "dqn_raw", "heading", "heading_raw")  # flown by the rollout: (rule, policy) below
RULE_POLICY = {"dqn": "masked", "dqn_raw": "raw", "heading": "masked", "heading_raw": "raw"}
LATENCY_REPEATS = 500


def _repo_relative(path) -> str:
    """A path inside the repository as written from its root (results name no machine paths)."""
    p = Path(path).resolve()
    return str(p.relative_to(ROOT)) if p.is_relative_to(ROOT) else str(path)


def run_baselines(scenarios, cache: Path | None = None, planners=PLANNERS) -> dict:
    """Per-scenario results of the classical planners (cached in runs/ keyed by the scenarios'
    hash, so the slow pure-Python planners run once per scenario set)."""
    import hashlib

    from train.threads import single_threaded

    raw = scenarios.occupancy.tobytes() + scenarios.start.tobytes() + scenarios.target.tobytes()
    key = hashlib.sha1(raw).hexdigest()[:12]
    path = (cache or ROOT / "runs" / "bench_cache") / f"baselines_{key}.json"
    per = {}
    if path.is_file():
        raw = json.loads(path.read_text())
        per = {k: {kk: (np.array(vv) if isinstance(vv, list) else vv) for kk, vv in v.items()} for k, v in raw.items()}
    todo = [name for name in planners if name not in per]
    with single_threaded():
        for name in todo:
            paths, times = plan_all(name, scenarios)
            res = fly_paths(scenarios.occupancy, paths, w_max=100)
            outcome = np.where(res.reached, SUCCESS, np.where(res.collided, COLLISION, TIMEOUT))
            per[name] = {"outcome": outcome, "waypoints": res.waypoints, "thrust": res.thrust_cost,
                         "latency_ms_p50": float(np.median(times) * 1e3),
                         "latency_ms_p99": float(np.percentile(times, 99) * 1e3),
                         "plan_ms_p50": float(np.median(times) * 1e3), "params": None, "flops": None}
    if todo:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({k: {kk: (vv.tolist() if isinstance(vv, np.ndarray) else vv)
                                        for kk, vv in v.items()} for k, v in per.items()}))
    return {name: per[name] for name in planners}


def run_rules(net, ck, scenarios, seed: int, latency: bool = True) -> dict:
    """Per-scenario results of the DQN and the heading rule under both policies, one rollout each
    (the same scenarios, seeds and lower level), with batch-1 one-thread decision latencies."""
    from train.dqn import count_flops, count_params
    from train.threads import single_threaded

    per = {}
    with single_threaded():
        base = env_config_of(ck, size=scenarios.size, w_max=100, max_failures=5)
        heading_base = PlannerEnvConfig(size=scenarios.size, w_max=100, max_failures=5)
        for name in Q_RULES:
            policy = RULE_POLICY[name]
            is_dqn = name.startswith("dqn")
            cfg = policy_env_config(base if is_dqn else heading_base, policy)
            t0 = time.perf_counter()
            if is_dqn:
                roll = rollout_dqn(net, scenarios, cfg, top_m=3, seed=seed, policy=policy)
            else:
                roll = rollout(heading_q_fn, scenarios, cfg, policy=policy, top_m=3, seed=seed)
            wall = time.perf_counter() - t0
            r = {"outcome": roll["outcome"], "waypoints": roll["waypoints"], "thrust": roll["thrust_cost"],
                 "decisions": roll["decisions"], "batched_wall_s": wall, "policy": policy,
                 "params": count_params(ck["config"]) if is_dqn else 0,
                 "flops": count_flops(ck["config"]) if is_dqn else None}
            if latency:
                lat, cpu = (decision_latency_ms(net if is_dqn else None, scenarios, cfg, repeats=LATENCY_REPEATS,
                                                policy=policy, clock=clock) for clock in ("wall", "cpu"))
                r.update({"latency_ms_p50": float(np.median(lat)), "latency_ms_p99": float(np.percentile(lat, 99)),
                          "cpu_ms_p50": float(np.median(cpu)), "cpu_ms_p99": float(np.percentile(cpu, 99)),
                          "plan_ms_p50": float(np.median(roll["decisions"]) * np.median(lat))})
            per[name] = r
    return per


def run_all(loaded, scenarios, seed: int) -> dict:
    net, ck = loaded
    per = run_rules(net, ck, scenarios, seed)
    per["dqn"]["meta"] = ck["meta"]
    per.update(run_baselines(scenarios))
    return per


def ratio_vs_astar(per: dict) -> dict:
    """Per planner: mean waypoints / mean A* waypoints on the scenarios both reached (and their count)."""
    a = per["astar"]
    a_ok = a["outcome"] == SUCCESS
    out = {}
    for name, r in per.items():
        both = a_ok & ((r["outcome"] == SUCCESS) | (r["outcome"] == RECOVERED))
        out[name] = {"waypoint_ratio_vs_astar": float(r["waypoints"][both].mean() / a["waypoints"][both].mean())
                     if both.any() else None, "both_reached": int(both.sum())}
    return out


def compare(per: dict, distance: np.ndarray) -> list[dict]:
    """DQN vs each baseline on the scenarios both reached, per distance bin (relative differences)."""
    rows = []
    d = per["dqn"]
    dqn_ok = (d["outcome"] == SUCCESS) | (d["outcome"] == RECOVERED)
    for name in ("heading",) + PLANNERS:
        b = per[name]
        both = dqn_ok & (b["outcome"] == SUCCESS)
        for lo, hi in [(0, 16)] + list(BINS):
            sel = both & (distance > lo) & (distance <= hi)
            if not sel.any():
                continue
            wd, wb = d["waypoints"][sel].mean(), b["waypoints"][sel].mean()
            td, tb = d["thrust"][sel].mean(), b["thrust"][sel].mean()
            rows.append({"baseline": NAMES.get(name, name), "bin": "all" if (lo, hi) == (0, 16) else f"({lo},{hi}]",
                         "scenarios": int(sel.sum()), "dqn_waypoints": float(wd), "baseline_waypoints": float(wb),
                         "waypoints_diff_pct": float(100 * (wd - wb) / wb), "dqn_thrust": float(td),
                         "baseline_thrust": float(tb), "thrust_diff_pct": float(100 * (td - tb) / tb)})
    return rows


def plot_by_distance(summaries: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    names = list(summaries)
    width = 0.8 / len(names)
    for k, name in enumerate(names):
        bins = summaries[name]["by_distance"]
        x = np.arange(len(bins)) + k * width
        axes[0].bar(x, [b["avg_waypoints"] or 0 for b in bins], width, label=NAMES.get(name, name))
        axes[1].bar(x, [(b["avg_thrust_cost"] or 0) / 1e3 for b in bins], width, label=NAMES.get(name, name))
    for ax, label in zip(axes, ("average waypoints (moves flown)", "average thrust cost (kN, L1 over samples)")):
        ax.set_xticks(np.arange(len(BINS)) + 0.4 - width / 2)
        ax.set_xticklabels([f"({lo},{hi}]" for lo, hi in BINS])
        ax.set_xlabel("start-target distance (cells)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3, axis="y")
    axes[0].legend(fontsize=8)
    fig.suptitle("Planners on tier 'thesis' (reached scenarios)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _table_row(name: str, s: dict, ratio: dict) -> dict:
    return {"planner": NAMES.get(name, name), "success_rate": s["success_rate"], "achieve_rate": s["achieve_rate"],
            "collision": s["outcomes"]["collision"], "timeout": s["outcomes"]["timeout"],
            "avg_waypoints": s["avg_waypoints"], "waypoint_ratio_vs_astar": ratio["waypoint_ratio_vs_astar"],
            "both_reached": ratio["both_reached"], "avg_thrust_cost": s["avg_thrust_cost"]}


def _summaries(per: dict, sc) -> dict:
    out = {}
    for name, r in per.items():
        s = summarize(r["outcome"], r["waypoints"], r["thrust"], sc.distance)
        s.update({k: r.get(k) for k in ("policy", "latency_ms_p50", "latency_ms_p99", "cpu_ms_p50", "cpu_ms_p99",
                                        "plan_ms_p50", "params", "flops")})
        out[name] = s
    return out


RULES_NOTE = ("masked: greedy over the no-corner-cutting legal-move mask, collided or looping moves rejected and "
              "replaced by a random top-3 choice (stochastic action reinitialization), at most 5 collided moves. "
              "raw: argmax of Q over all 26 moves, no mask, no rejection, no redraw; the first collision ends the "
              "flight. heading: no learning, Q = minus the angle between the move and the direction to the target, "
              "flown by the same rollout under the same rule. W_max 100 decisions for all. "
              "waypoints / A*: mean waypoints over mean A* waypoints on the scenarios both reached (n).")


def bench_eval(args, loaded) -> dict:
    """The tier-thesis comparison (planner_eval); returns the per-scenario results."""
    sc = tier_scenarios("thesis", args.scenarios, args.seed)
    per = run_all(loaded, sc, args.seed)
    summaries = _summaries(per, sc)
    ratios = ratio_vs_astar(per)
    rows = []
    for name, s in summaries.items():
        row = _table_row(name, s, ratios[name])
        row.update({"latency_ms_p50": s["latency_ms_p50"], "latency_ms_p99": s["latency_ms_p99"],
                    "cpu_ms_p50": s["cpu_ms_p50"] if s["cpu_ms_p50"] is not None else "-",
                    "cpu_ms_p99": s["cpu_ms_p99"] if s["cpu_ms_p99"] is not None else "-",
                    "plan_ms_p50": s["plan_ms_p50"], "params": s["params"] if s["params"] is not None else "-",
                    "flops": s["flops"] if s["flops"] is not None else "-"})
        rows.append(row)
    cmp_rows = compare(per, sc.distance)
    meta = per["dqn"]["meta"]
    counters = meta.get("counters", {})
    training = {"episodes": counters.get("episode"), "updates": counters.get("updates"),
                "env_steps": counters.get("env_steps"), "wall_s": counters.get("wall_s"),
                "training_flops": meta.get("training_flops"), "train_config": meta.get("train_config")}
    bins_md = ["", "By distance bin (reached scenarios of each planner; waypoints / thrust cost N):", "",
               "| planner | " + " | ".join(f"({lo},{hi}]" for lo, hi in BINS) + " |",
               "|---|" + "---|" * len(BINS)]
    for name, s in summaries.items():
        cells = [f"{b['avg_waypoints']:.2f} / {b['avg_thrust_cost']:.0f} (n={b['reached']})" if b["avg_waypoints"]
                 else "-" for b in s["by_distance"]]
        bins_md.append(f"| {NAMES.get(name, name)} | " + " | ".join(cells) + " |")
    cmp_md = ["", "DQN (masked) vs baseline on the scenarios both reached (negative = DQN uses less):", "",
              "| baseline | bin | n | DQN wp | base wp | wp diff % | DQN thrust | base thrust | thrust diff % |",
              "|---|---|---|---|---|---|---|---|---|"]
    for r in cmp_rows:
        cmp_md.append(f"| {r['baseline']} | {r['bin']} | {r['scenarios']} | {r['dqn_waypoints']:.2f} | "
                      f"{r['baseline_waypoints']:.2f} | {r['waypoints_diff_pct']:+.1f} | {r['dqn_thrust']:.0f} | "
                      f"{r['baseline_thrust']:.0f} | {r['thrust_diff_pct']:+.1f} |")
    wall = training["wall_s"] or 0.0
    notes = "\n".join([
        f"{args.scenarios} solvable tier-'thesis' scenarios (10^3, 0-25 obstacle cells), evaluation seed {args.seed} "
        "(np.random.default_rng(seed); training worlds come from a SeedSequence spawn stream no integer seed gives).",
        "Every planner is flown by the same lower level (2 s LQR segment per move, chained states), with the same "
        "exact collision test and thrust cost (L1 norm of the thrust samples, hover included: 894 N per hover "
        "segment). "
        "Theta*'s any-angle legs are split into sub-moves of at most sqrt(3) m (one segment each).",
        RULES_NOTE,
        "latency: DQN and heading = one decision (batch 1, 1 torch thread, p50 / p99 of "
        f"{LATENCY_REPEATS - 10} timed decisions), wall time and (CPU columns) the thread's CPU time, which other "
        "processes sharing the 2 cores (see the load average above) do not inflate; baselines = wall time of one "
        "full plan. "
        "full plan p50: full plan for all (DQN, heading: median decisions x decision latency p50).",
        "The classical planners' per-scenario results are cached per scenario set (runs/bench_cache); their "
        "timings come from the run that filled the cache.",
        f"Shipped model: {training['episodes']} episodes, {training['updates']} updates, {wall / 60:.1f} min wall on "
        "this machine (2 shared cores), training FLOPs "
        + (f"~{training['training_flops']:.3g}." if training["training_flops"] else "not recorded in the checkpoint."),
    ] + bins_md + cmp_md)
    cols = [("planner", "planner"), ("success_rate", "success"), ("achieve_rate", "achieve"),
            ("collision", "collision"), ("timeout", "timeout"), ("avg_waypoints", "waypoints"),
            ("waypoint_ratio_vs_astar", "waypoints / A*"), ("both_reached", "n"),
            ("avg_thrust_cost", "thrust cost (N)"),
            ("latency_ms_p50", "latency p50 (ms)"), ("latency_ms_p99", "latency p99 (ms)"),
            ("cpu_ms_p50", "CPU p50 (ms)"), ("cpu_ms_p99", "CPU p99 (ms)"),
            ("plan_ms_p50", "full plan p50 (ms)"), ("params", "params"), ("flops", "FLOPs/decision")]
    write("planner_eval", "Waypoint planners on tier 'thesis'", rows, cols, notes=notes,
          extra={"summaries": summaries, "waypoints_vs_astar": ratios, "dqn_vs_baselines": cmp_rows,
                 "training": training, "scenarios": args.scenarios, "seed": args.seed,
                 "model": _repo_relative(args.model), "model_sha256": args.model_sha256})
    out = _results.results_dir()
    plot_by_distance(summaries, out / "planner_by_distance.png")
    from train.dqn import plot_curves

    plot_curves(meta.get("curves", []), out / "planner_training.png", title="Shipped DQN planner: training curves")
    print((out / "planner_eval.md").read_text())
    return per


def bench_families(args, loaded, thesis: dict | None = None) -> None:
    """DQN (masked, raw), heading (masked, raw) and A* on every world family at difficulty 1
    (`thesis`: bench_eval's per-scenario results on the same thesis scenarios, reused)."""
    net, ck = loaded
    rows, results = [], {}
    families = args.families
    counts = {f: (args.scenarios if f == "thesis" else args.family_scenarios) for f in families}
    for k, family in enumerate(families):
        t0 = time.perf_counter()
        sc = family_scenarios(family, counts[family], args.seed)
        if family == "thesis" and thesis is not None:  # the same scenarios and seeds as planner_eval
            per = {name: thesis[name] for name in Q_RULES + ("astar",)}
        else:
            per = run_rules(net, ck, sc, args.seed, latency=False)
            per.update(run_baselines(sc, planners=("astar",)))
        summaries, ratios = _summaries(per, sc), ratio_vs_astar(per)
        results[family] = {"scenarios": len(sc), "summaries": summaries, "waypoints_vs_astar": ratios}
        for name in per:
            rows.append({"family": family, "scenarios": len(sc), **_table_row(name, summaries[name], ratios[name])})
        print(f"[{k + 1}/{len(families)}] {family}: {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    notes = "\n".join([
        f"Every family of uav.world_families at difficulty 1 (what `edgeflight eval planner --tier FAMILY` "
        f"evaluates), {args.family_scenarios} scenarios each ({args.scenarios} for 'thesis'), evaluation seed "
        f"{args.seed}; all planners on the same scenarios. Family definitions: docs/worlds.md.",
        RULES_NOTE,
        "A* plans on the known grid (no corner cutting; the corner-cutting fallback when no other path exists) "
        "and flies its plan with the same lower level; its collisions are lower-level misses of a planned move.",
    ])
    cols = [("family", "family"), ("scenarios", "scenarios"), ("planner", "planner"), ("success_rate", "success"),
            ("achieve_rate", "achieve"), ("collision", "collision"), ("timeout", "timeout"),
            ("avg_waypoints", "waypoints"), ("waypoint_ratio_vs_astar", "waypoints / A*"), ("both_reached", "n"),
            ("avg_thrust_cost", "thrust cost (N)")]
    write("planner_families", "Waypoint planners per world family", rows, cols, notes=notes,
          extra={"families": results, "seed": args.seed, "model": _repo_relative(args.model),
                 "model_sha256": args.model_sha256,
                 "family_scenarios": args.family_scenarios, "thesis_scenarios": args.scenarios})
    print((_results.results_dir() / "planner_families.md").read_text())


def _rollout_per(roll: dict, exact: np.ndarray | None = None) -> dict:
    """A rollout's per-scenario arrays under the names `ratio_vs_astar` and the tables read;
    with the exact distance fields (K, N, N, N), also the shares of its flown moves that shorten
    the exact distance by one (the most a legal move can) and that keep it ('sidesteps')."""
    out = {"outcome": roll["outcome"], "waypoints": roll["waypoints"], "thrust": roll["thrust_cost"]}
    if exact is not None:
        steps = np.array([(exact[(i, *a)], exact[(i, *b)]) for i, path in enumerate(roll["paths"])
                          for a, b in zip(path[:-1], path[1:])]).reshape(-1, 2)
        out["shortening_moves"] = float(np.mean(steps[:, 1] == steps[:, 0] - 1)) if len(steps) else None
        out["sidestep_moves"] = float(np.mean(steps[:, 1] == steps[:, 0])) if len(steps) else None
    return out


def _field_q(dist: np.ndarray):
    """Q function for `rollout`: minus the distance (moves) of each move's destination in the
    per-scenario fields dist (K, N, N, N) (-1 = unreachable: Q -1000; outside the grid: -1e6)."""
    from uav.world import ACTIONS

    def q(obs, env, rows):
        c = env.cell[rows][:, None, :] + ACTIONS[None]
        n = dist.shape[1]
        inside = np.all((c >= 0) & (c < n), axis=-1)
        c = np.clip(c, 0, n - 1)
        d = dist[rows[:, None], c[..., 0], c[..., 1], c[..., 2]]
        return np.where(inside, np.where(d >= 0, -d, -1000), -1e6).astype(np.float32)
    return q


def bench_field(args, loaded) -> None:
    """Why the DQN's paths are longer than A*'s (validation worlds, never the test seed): the
    masked rule flown greedily on the exact no-corner-cutting distance (what A* minimizes), on
    the network's own wave field (its arrival times), and the DQN itself; with how far the wave's
    arrival times are from the two distances at the start cells."""
    from train.planning_baselines import distance_field
    from uav.world import encode

    net, ck = loaded
    seed = args.field_seed
    rows = []
    for family in args.field_families:
        sc = family_scenarios(family, args.family_scenarios, seed)
        env_cfg = policy_env_config(env_config_of(ck, size=sc.size, w_max=100, max_failures=5), "masked")
        exact = np.stack([distance_field(sc.occupancy[i], sc.target[i]) for i in range(len(sc))])
        cut = np.stack([distance_field(sc.occupancy[i], sc.target[i], corner_cutting=True) for i in range(len(sc))])
        import torch

        with torch.no_grad():
            d = np.concatenate([net.plan_field(torch.from_numpy(encode(sc.occupancy[i:i + 64], sc.target[i:i + 64],
                                                                          sc.start[i:i + 64])))[:, 2].numpy()
                                for i in range(0, len(sc), 64)])
        k = int(net.config["steps"])
        wave = np.where(d > 0, k + 1 - d, -1).astype(np.int64)
        astar = run_baselines(sc, planners=("astar",))["astar"]
        per = {"astar": astar,
               "exact_field": _rollout_per(rollout(_field_q(exact), sc, env_cfg, seed=seed), exact),
               "wave_field": _rollout_per(rollout(_field_q(wave), sc, env_cfg, seed=seed), exact),
               "dqn": _rollout_per(rollout_dqn(net, sc, env_cfg, seed=seed), exact)}
        ratios = ratio_vs_astar(per)
        e, c, w = (f[np.arange(len(sc)), sc.start[:, 0], sc.start[:, 1], sc.start[:, 2]] for f in (exact, cut, wave))
        ok = (e >= 0) & (c >= 0)
        for name in ("astar", "exact_field", "wave_field", "dqn"):
            sm = summarize(np.asarray(per[name]["outcome"]), np.asarray(per[name]["waypoints"]),
                           np.asarray(per[name]["thrust"]), sc.distance)
            rows.append({"family": family, "scenarios": len(sc), "rule": FIELD_RULES[name],
                         "success_rate": sm["success_rate"], "avg_waypoints": sm["avg_waypoints"],
                         **ratios[name], "shortening_moves": per[name].get("shortening_moves"),
                         "sidestep_moves": per[name].get("sidestep_moves"),
                         "start_moves_exact": float(e[ok].mean()), "start_moves_corner_cutting": float(c[ok].mean()),
                         "wave_equals_corner_cutting": float(np.mean(w[ok] == c[ok])),
                         "wave_equals_exact": float(np.mean(w[ok] == e[ok]))})
        print(f"field diagnosis {family}: done", file=sys.stderr, flush=True)
    notes = "\n".join([
        f"Model: {_repo_relative(args.model)} (preset '{ck['config'].get('preset')}'). "
        f"Validation worlds (seed {seed}, not the test seed {args.seed}), {args.family_scenarios} per family, "
        "difficulty 1. Every rule is flown by the masked rollout of the DQN (legal-move mask, loop rejection, "
        "top-3 redraw); Q of a move = minus its destination's distance to the target in the named field.",
        "exact field: fewest moves without corner cutting (the legal-move rule; what A* minimizes); wave field: "
        "the shipped network's arrival times (K + 1 - D); start moves: the mean of both distances at the start "
        "cells; 'wave = corner cutting': share of start cells where the wave's arrival time equals the fewest "
        "moves when diagonals may cut corners. Moves shortening / keeping the distance: shares of the flown moves "
        "whose destination is one legal move nearer the target than their origin (the most a move can gain) / "
        "as far (exact field); A*'s paths are not recorded per move here.",
    ])
    cols = [("family", "family"), ("rule", "rule"), ("success_rate", "success"), ("avg_waypoints", "waypoints"),
            ("waypoint_ratio_vs_astar", "waypoints / A*"), ("both_reached", "n"),
            ("shortening_moves", "moves shortening the distance"), ("sidestep_moves", "moves keeping it"),
            ("start_moves_exact", "start moves, exact"), ("start_moves_corner_cutting", "start moves, corner cutting"),
            ("wave_equals_corner_cutting", "wave = corner cutting"), ("wave_equals_exact", "wave = exact")]
    write(args.field_name, "Planner diagnosis: the wave's arrival times vs the legal moves' distances", rows, cols,
          notes=notes, extra={"seed": seed, "model": _repo_relative(args.model), "model_sha256": args.model_sha256,
                              "preset": ck["config"].get("preset")})
    print((_results.results_dir() / f"{args.field_name}.md").read_text())


FIELD_RULES = {"astar": "A*", "exact_field": "greedy on the exact field", "wave_field": "greedy on the wave field",
               "dqn": "DQN, masked"}

ABLATION = {
    "traditional": dict(progressive=False, controlled=False, reward="thrust", reinit=False),
    "progressive": dict(progressive=True, controlled=False, reward="thrust", reinit=False),
    "progressive+controlled": dict(progressive=True, controlled=True, reward="thrust", reinit=False),
    "progressive+controlled+refactored": dict(progressive=True, controlled=True, reward="navigation_gain", reinit=True),
}


def bench_ablation(args) -> None:
    from train.dqn import preset_config, train
    from train.eval_planner import evaluate_model

    runs_dir = ROOT / "runs" / ("ablation_quick" if args.quick else "ablation")  # resumed: keep them apart
    rows, curves = [], {}
    sc = tier_scenarios("thesis", args.ablation_scenarios, args.seed + 1)
    for name, over in ABLATION.items():
        cfg = preset_config("default", episodes=args.ablation_episodes, max_minutes=args.ablation_minutes, **over)
        out = train(cfg, runs_dir / name.replace("+", "_"), resume=True)
        res = evaluate_model(runs_dir / name.replace("+", "_") / "checkpoint.pt", sc)
        cv = out.get("last") and json.loads((runs_dir / name.replace("+", "_") / "curves.json").read_text()) or []
        curves[name] = cv
        conv = next((c["episode"] for c in cv if c["success"] >= 0.8), None)
        rows.append({"variant": name, "episodes": out["episodes"], "updates": out["updates"],
                     "wall_min": out["wall_s"] / 60, "episodes_to_80pct": conv if conv is not None else "not reached",
                     "success_rate": res["success_rate"], "achieve_rate": res["achieve_rate"],
                     "avg_thrust_cost": res["avg_thrust_cost"], "avg_waypoints": res["avg_waypoints"]})
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for name, cv in curves.items():
        ax.plot([c["episode"] for c in cv], [c["success"] for c in cv], label=name)
    ax.set_xlabel("episode")
    ax.set_ylabel("training success rate (per window, with exploration)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(_results.results_dir() / "planner_ablation.png", dpi=110)
    plt.close(fig)
    notes = (f"Reduced budget: each variant trains the 'default' preset for at most {args.ablation_episodes} "
             f"episodes or {args.ablation_minutes} min wall (whichever first; the curriculum is scaled to the "
             "episode budget), "
             f"then is evaluated greedily on {args.ablation_scenarios} tier-'thesis' scenarios (seed {args.seed + 1}). "
             "'episodes_to_80pct': first curve point with training success >= 0.8 (with exploration). "
             "'refactored' = §5.2.2 truncated navigation-gain reward + stochastic action reinitialization in training.")
    cols = [("variant", "variant"), ("episodes", "episodes"), ("updates", "updates"), ("wall_min", "wall (min)"),
            ("episodes_to_80pct", "episodes to 80 %"), ("success_rate", "success"), ("achieve_rate", "achieve"),
            ("avg_waypoints", "waypoints"), ("avg_thrust_cost", "thrust cost (N)")]
    write("planner_ablation", "Planner training ablation (reduced budget)", rows, cols, notes=notes,
          extra={"curves": curves})
    print((_results.results_dir() / "planner_ablation.md").read_text())


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", default=str(ROOT / "artifacts" / "planner.pt"))
    p.add_argument("--scenarios", type=int, default=1000)
    p.add_argument("--seed", type=int, default=2026)
    p.add_argument("--family-scenarios", type=int, default=200, help="scenarios per world family")
    p.add_argument("--families", default=",".join(FAMILIES), help="comma-separated world families (--tier names)")
    p.add_argument("--skip-eval", action="store_true", help="skip the tier-thesis comparison (planner_eval)")
    p.add_argument("--skip-families", action="store_true", help="skip the per-family table (planner_families)")
    p.add_argument("--baselines-only", action="store_true", help="only run (and cache) the classical planners")
    p.add_argument("--ablation", action="store_true")
    p.add_argument("--ablation-episodes", type=int, default=6000)
    p.add_argument("--ablation-minutes", type=float, default=8.0)
    p.add_argument("--ablation-scenarios", type=int, default=300)
    p.add_argument("--quick", action="store_true", help="reduced sizes (see the module docstring) into results/quick/")
    p.add_argument("--field", action="store_true",
                   help="only the wave-field diagnosis (planner_field), on validation worlds")
    p.add_argument("--field-seed", type=int, default=11, help="validation seed of the field diagnosis")
    p.add_argument("--field-families", default="thesis,rooms,dense,maze")
    p.add_argument("--field-name", default="planner_field", help="results name of the field diagnosis")
    args = p.parse_args()
    args.families = [f.strip() for f in args.families.split(",") if f.strip()]
    unknown = [f for f in args.families if f not in FAMILIES]
    if unknown:
        p.error(f"unknown world families {', '.join(unknown)}; choose among {', '.join(FAMILIES)}")
    if args.quick:
        _results.use_quick()
        args.scenarios, args.family_scenarios = 50, 20
        args.ablation_episodes, args.ablation_minutes, args.ablation_scenarios = 60, 0.5, 20
    if args.baselines_only:
        run_baselines(tier_scenarios("thesis", args.scenarios, args.seed))
        return
    import hashlib

    # one model for the whole run (the file may be replaced while a long run goes on)
    args.model_sha256 = hashlib.sha256(Path(args.model).read_bytes()).hexdigest()
    if args.field:
        if args.field_seed == args.seed:
            p.error("--field-seed must differ from the test seed --seed")
        args.field_families = [f.strip() for f in args.field_families.split(",") if f.strip()]
        bench_field(args, load_planner(Path(args.model)))
        return
    loaded = load_planner(Path(args.model)) if not (args.skip_eval and args.skip_families) else None
    thesis = None if args.skip_eval else bench_eval(args, loaded)
    if not args.skip_families:
        bench_families(args, loaded, thesis)
    if args.ablation:
        bench_ablation(args)


if __name__ == "__main__":
    main()
