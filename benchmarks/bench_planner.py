"""Benchmark of the waypoint planners: the shipped DQN (artifacts/planner.pt) against A*, Theta*,
Lee's maze routing, D* Lite and the Voronoi roadmap on the same seeded tier-'thesis' scenarios,
the same lower level and the same thrust cost; plus, with --ablation, reduced-budget trainings
of the curriculum/refactoring variants.

Writes benchmarks/results/planner_eval.{json,md}, planner_by_distance.png, planner_training.png
and (with --ablation) planner_ablation.{json,md,png}. --quick: 50 scenarios (and, with
--ablation, 60 episodes or 0.5 min per variant, 20 scenarios, trained under runs/ablation_quick/),
written to benchmarks/results/quick/.

    python benchmarks/bench_planner.py [--scenarios 1000] [--seed 2026] [--model artifacts/planner.pt]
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
    load_planner,
    rollout_dqn,
    summarize,
)
from train.planner_env import COLLISION, TIMEOUT  # noqa: E402
from train.planning_baselines import PLANNERS, fly_paths, plan_all  # noqa: E402
from uav.world import tier_scenarios  # noqa: E402

import _results  # noqa: E402
from _results import write  # noqa: E402

# Table labels; a planner added to PLANNERS without one is shown by its name.
NAMES = {"dqn": "DQN (shipped)", "astar": "A*", "theta": "Theta*", "maze": "Lee maze", "dstar": "D* Lite",
         "voronoi": "Voronoi"}


def _repo_relative(path) -> str:
    """A path inside the repository as written from its root (results name no machine paths)."""
    p = Path(path).resolve()
    return str(p.relative_to(ROOT)) if p.is_relative_to(ROOT) else str(path)


def run_baselines(scenarios, cache: Path | None = None) -> dict:
    """Per-scenario results of every classical planner (cached in runs/ keyed by the scenarios'
    hash, so the slow pure-Python planners run once per scenario set)."""
    import hashlib

    from train.dqn import single_threaded

    raw = scenarios.occupancy.tobytes() + scenarios.start.tobytes() + scenarios.target.tobytes()
    key = hashlib.sha1(raw).hexdigest()[:12]
    path = (cache or ROOT / "runs" / "bench_cache") / f"baselines_{key}.json"
    if path.is_file():
        raw = json.loads(path.read_text())
        return {k: {kk: (np.array(vv) if isinstance(vv, list) else vv) for kk, vv in v.items()} for k, v in raw.items()}
    per = {}
    with single_threaded():
        for name in PLANNERS:
            paths, times = plan_all(name, scenarios)
            res = fly_paths(scenarios.occupancy, paths, w_max=100)
            outcome = np.where(res.reached, SUCCESS, np.where(res.collided, COLLISION, TIMEOUT))
            per[name] = {"outcome": outcome, "waypoints": res.waypoints, "thrust": res.thrust_cost,
                         "latency_ms_p50": float(np.median(times) * 1e3), "plan_ms_p50": float(np.median(times) * 1e3),
                         "params": None, "flops": None}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({k: {kk: (vv.tolist() if isinstance(vv, np.ndarray) else vv) for kk, vv in v.items()}
                                for k, v in per.items()}))
    return per


def run_all(model: Path, scenarios, seed: int) -> dict:
    from train.dqn import count_flops, count_params, single_threaded

    per = {}
    with single_threaded():
        net, ck = load_planner(model)
        env_cfg = env_config_of(ck, size=scenarios.size, w_max=100, on_collision="stay", max_failures=5)
        t0 = time.perf_counter()
        roll = rollout_dqn(net, scenarios, env_cfg, top_m=3, seed=seed)
        wall = time.perf_counter() - t0
        lat = decision_latency_ms(net, scenarios, env_cfg, repeats=500)
        per["dqn"] = {"outcome": roll["outcome"], "waypoints": roll["waypoints"], "thrust": roll["thrust_cost"],
                      "latency_ms_p50": float(np.median(lat)),
                      "plan_ms_p50": float(np.median(roll["decisions"]) * np.median(lat)),
                      "params": count_params(ck["config"]), "flops": count_flops(ck["config"]),
                      "batched_wall_s": wall, "meta": ck["meta"]}
    per.update(run_baselines(scenarios))
    return per


def compare(per: dict, distance: np.ndarray) -> list[dict]:
    """DQN vs each baseline on the scenarios both reached, per distance bin (relative differences)."""
    rows = []
    d = per["dqn"]
    dqn_ok = (d["outcome"] == SUCCESS) | (d["outcome"] == RECOVERED)
    for name in PLANNERS:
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


def bench_eval(args) -> None:
    sc = tier_scenarios("thesis", args.scenarios, args.seed)
    per = run_all(Path(args.model), sc, args.seed)
    summaries, rows = {}, []
    for name, r in per.items():
        s = summarize(r["outcome"], r["waypoints"], r["thrust"], sc.distance)
        s.update({k: r[k] for k in ("latency_ms_p50", "plan_ms_p50", "params", "flops")})
        summaries[name] = s
        rows.append({"planner": NAMES.get(name, name), "success_rate": s["success_rate"],
                     "achieve_rate": s["achieve_rate"],
                     "collision": s["outcomes"]["collision"], "timeout": s["outcomes"]["timeout"],
                     "avg_waypoints": s["avg_waypoints"], "avg_thrust_cost": s["avg_thrust_cost"],
                     "latency_ms_p50": s["latency_ms_p50"], "plan_ms_p50": s["plan_ms_p50"],
                     "params": s["params"] if s["params"] is not None else "-",
                     "flops": s["flops"] if s["flops"] is not None else "-"})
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
    cmp_md = ["", "DQN vs baseline on the scenarios both reached (negative = DQN uses less):", "",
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
        "DQN: greedy over the no-corner-cutting mask, collided or looping moves rejected and replaced by a random "
        "top-3 choice (stochastic action reinitialization), W_max 100, at most 5 collided moves.",
        "latency_ms_p50: DQN = one decision (batch 1, 1 torch thread); baselines = one full plan. "
        "plan_ms_p50: full plan for all (DQN: median decisions x decision latency).",
        f"Shipped model: {training['episodes']} episodes, {training['updates']} updates, {wall / 60:.1f} min wall on "
        f"this machine (2 shared cores), training FLOPs ~{(training['training_flops'] or 0):.3g}.",
    ] + bins_md + cmp_md)
    cols = [("planner", "planner"), ("success_rate", "success"), ("achieve_rate", "achieve"),
            ("collision", "collision"), ("timeout", "timeout"), ("avg_waypoints", "waypoints"),
            ("avg_thrust_cost", "thrust cost (N)"),
            ("latency_ms_p50", "latency p50 (ms)"), ("plan_ms_p50", "full plan p50 (ms)"), ("params", "params"),
            ("flops", "FLOPs/decision")]
    write("planner_eval", "Waypoint planners on tier 'thesis'", rows, cols, notes=notes,
          extra={"summaries": summaries, "dqn_vs_baselines": cmp_rows, "training": training,
                 "scenarios": args.scenarios, "seed": args.seed, "model": _repo_relative(args.model)})
    out = _results.results_dir()
    plot_by_distance(summaries, out / "planner_by_distance.png")
    from train.dqn import plot_curves

    plot_curves(meta.get("curves", []), out / "planner_training.png", title="Shipped DQN planner: training curves")
    print((out / "planner_eval.md").read_text())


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
    p.add_argument("--skip-eval", action="store_true")
    p.add_argument("--baselines-only", action="store_true", help="only run (and cache) the classical planners")
    p.add_argument("--ablation", action="store_true")
    p.add_argument("--ablation-episodes", type=int, default=6000)
    p.add_argument("--ablation-minutes", type=float, default=8.0)
    p.add_argument("--ablation-scenarios", type=int, default=300)
    p.add_argument("--quick", action="store_true", help="reduced sizes (see the module docstring) into results/quick/")
    args = p.parse_args()
    if args.quick:
        _results.use_quick()
        args.scenarios = 50
        args.ablation_episodes, args.ablation_minutes, args.ablation_scenarios = 60, 0.5, 20
    if args.baselines_only:
        run_baselines(tier_scenarios("thesis", args.scenarios, args.seed))
        return
    if not args.skip_eval:
        bench_eval(args)
    if args.ablation:
        bench_ablation(args)


if __name__ == "__main__":
    main()
