"""Early-phase ADMM structured pruning of the planner (Tables 5.3-5.5 at a 2-core budget).

Steps (all single-threaded torch):
1. an early, partially trained planner: `train.dqn.train` on the 'default' preset, stopped after
   --pretrain-minutes (reused when runs/prune/pretrain/checkpoint.pt exists);
2. Table 5.3: per-layer ratios -> total sparsity, prune rate and success rate, each ratio set
   pruned one shot (no training) from the early model;
3. the ADMM run (train.prune.prune_planner) for --ratios, and a dense reference that trains the
   same early model on for the same wall time (resume of train/dqn.py);
4. Tables 5.4/5.5: training FLOPs (pretrain + pruning vs the full 25 000-episode run, estimated
   at the pretraining's measured FLOPs per episode), success/achieve/waypoints, inference FLOPs
   and measured CPU inference time (batch 1, one thread, median) of pruned vs unpruned.

--quick: a 0.3-minute early model, 5 episodes per penalty, 10 retraining episodes, 30
scenarios, trained under runs/prune_quick/ and written to benchmarks/results/quick/ (the full
run's cached early model under runs/prune/ is neither used nor touched).

    .venv/bin/python benchmarks/bench_prune.py [--scenarios 500] [--pretrain-minutes 4] [--quick]
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import torch  # noqa: E402

from train.checkpoint import save_checkpoint  # noqa: E402
from train.dqn import KIND, preset_config, train  # noqa: E402
from train.eval_planner import evaluate_model  # noqa: E402
from train.prune import PruneConfig, load_planner_net, prune_planner, prune_planner_oneshot  # noqa: E402
from train.structured_pruning import parse_ratios  # noqa: E402
from uav.world import tier_scenarios  # noqa: E402

import _results  # noqa: E402
from _results import write  # noqa: E402

RUNS = Path(__file__).resolve().parent.parent / "runs" / "prune"
RATIO_SETS = ["conv2=0.5,conv3=0.5", "conv2=0.7,conv3=0.82", "conv2=0.5,conv3=0.7,fc1=0.5,fc2=0.5",
              "conv2=0.7,conv3=0.82,fc1=0.7,fc2=0.7"]
INFERENCE_TITLE = "Pruning: pruned vs unpruned planner (Table 5.5 style)"
INFERENCE_COLUMNS = [("model", "model"), ("prune_rate", "prune rate (x)"), ("sparsity", "sparsity"),
                     ("params", "params"),
                     ("success_rate", "success"), ("achieve_rate", "achieve"), ("avg_waypoints", "waypoints"),
                     ("flops", "inference FLOPs"), ("forward_ms", "forward ms (b=1)"),
                     ("forward_ms_b256", "forward ms (b=256)"), ("decision_ms_p50", "decision ms p50 (eval)")]
FULL_EPISODES = 25_000  # the default preset's full training (train/dqn.py DQNConfig.episodes)


def forward_ms(net, repeats: int = 400, batch: int = 1) -> float:
    """Median wall time (ms) of one forward of `batch` states, one torch thread."""
    n = net.config["grid_size"]
    g, s = torch.zeros(batch, n, n, n), torch.zeros(batch, 9)
    g[:, 2, 3, 4] = 10.0
    times = []
    with torch.no_grad():
        for _ in range(repeats):
            t0 = time.perf_counter()
            net(g, s)
            times.append(1e3 * (time.perf_counter() - t0))
    return statistics.median(times[20:])


def interleaved_ms(nets: dict, rounds: int = 9, batch: int = 1) -> dict:
    """Forward times measured in alternation (the shared machine's load hits both alike); the
    least of the per-round medians, the round least disturbed by other work."""
    out = {k: [] for k in nets}
    for _ in range(rounds):
        for k, net in nets.items():
            out[k].append(forward_ms(net, 200 if batch == 1 else 30, batch))
    return {k: min(v) for k, v in out.items()}


def inference_note(note: str, targets: dict) -> str:
    return note + (" Forward times: interleaved, 9 rounds, the least per-round median (1 thread); batch-1 "
                   "time is mostly per-operator overhead (17 small ops), batch 256 shows the FLOPs. Targets: "
                   f"{json.dumps(targets['met'])}.")


def retime() -> None:
    """Re-measure only the forward times of the saved models and rewrite prune_inference.*."""
    results = _results.results_dir()
    data = json.loads((results / "prune_sparsity.json").read_text())
    rows = json.loads((results / "prune_inference.json").read_text())["rows"]
    netp, _ = load_planner_net(RUNS / "pruned.pt")
    netd, _ = load_planner_net(RUNS / "dense" / "checkpoint.pt")
    t1 = interleaved_ms({"unpruned": netd, "pruned": netp})
    t256 = interleaved_ms({"unpruned": netd, "pruned": netp}, batch=256)
    for row, key in zip(rows, ("unpruned", "pruned")):
        row["forward_ms"], row["forward_ms_b256"] = t1[key], t256[key]
    targets = data["targets"]
    targets["inference_time_reduction"] = 1 - t1["pruned"] / t1["unpruned"]
    targets["inference_time_reduction_b256"] = 1 - t256["pruned"] / t256["unpruned"]
    targets["met"]["inference_time"] = targets["inference_time_reduction"] >= 0.40
    extra = {k: v for k, v in data.items() if k not in ("benchmark", "machine", "rows")}
    write("prune_inference", INFERENCE_TITLE, rows, INFERENCE_COLUMNS, notes=inference_note(data["note"], targets),
          extra=extra)
    (results / "prune_sparsity.json").write_text(json.dumps(data, indent=2) + "\n")  # targets updated
    print(json.dumps(targets, indent=1))


def main() -> None:
    global RUNS
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", type=int, default=500)
    ap.add_argument("--pretrain-minutes", type=float, default=4.0)
    ap.add_argument("--ratios", default="conv2=0.5,conv3=0.7,fc1=0.5,fc2=0.5")
    ap.add_argument("--episodes-per-penalty", type=int, default=60)
    ap.add_argument("--retrain-episodes", type=int, default=200)
    ap.add_argument("--retime", action="store_true", help="only re-measure the forward times of the saved models")
    ap.add_argument("--quick", action="store_true", help="reduced sizes (see the module docstring) into results/quick/")
    args = ap.parse_args()
    if args.quick:
        _results.use_quick()
        RUNS = RUNS.parent / "prune_quick"
        args.scenarios, args.pretrain_minutes, args.episodes_per_penalty, args.retrain_episodes = 30, 0.3, 5, 10
    torch.set_num_threads(1)
    if args.retime:
        return retime()
    RUNS.mkdir(parents=True, exist_ok=True)
    pre_dir = RUNS / "pretrain"
    pre = pre_dir / "checkpoint.pt"
    if not pre.is_file():
        train(preset_config("default", max_minutes=args.pretrain_minutes), pre_dir, resume=False)
    sc = tier_scenarios("thesis", args.scenarios, 0)
    net0, ck0 = load_planner_net(pre)
    meta0 = ck0["meta"]
    pre_eps, pre_flops = meta0["counters"]["episode"], meta0["training_flops"]
    base = evaluate_model(pre, sc)

    # Table 5.3: one-shot ratio sets
    rows53 = [{"ratios": "(unpruned)", "params": base["params"], "sparsity": 0.0, "prune_rate": 1.0,
               "success_rate": base["success_rate"], "achieve_rate": base["achieve_rate"], "method": "early model"}]
    for text in RATIO_SETS:
        net1, _ = prune_planner_oneshot(net0, text)
        path = RUNS / "oneshot.pt"
        save_checkpoint(path, KIND, net1.config, net1.state_dict(), meta=meta0)
        r = evaluate_model(path, sc)
        rows53.append({"ratios": text, "params": r["params"], "sparsity": 1 - r["params"] / base["params"],
                       "prune_rate": base["params"] / r["params"], "success_rate": r["success_rate"],
                       "achieve_rate": r["achieve_rate"], "method": "one-shot, no training"})

    # the ADMM run
    pcfg = PruneConfig(ratios=parse_ratios(args.ratios), episodes_per_penalty=args.episodes_per_penalty,
                       retrain_episodes=args.retrain_episodes)
    t0 = time.perf_counter()
    summary = prune_planner(pre, RUNS / "pruned.pt", pcfg,
                            on_progress=lambda p: print(json.dumps(p)[:300], file=sys.stderr, flush=True))
    prune_wall = time.perf_counter() - t0
    pruned = evaluate_model(RUNS / "pruned.pt", sc)
    rows53.append({"ratios": args.ratios, "params": pruned["params"], "sparsity": summary["sparsity"],
                   "prune_rate": summary["prune_rate"], "success_rate": pruned["success_rate"],
                   "achieve_rate": pruned["achieve_rate"], "method": "ADMM + masked retraining"})

    # dense reference: the same early model trained on for the same wall time
    dense_dir = RUNS / "dense"
    if dense_dir.exists():
        shutil.rmtree(dense_dir)
    shutil.copytree(pre_dir, dense_dir)
    dsum = train(preset_config("default", max_minutes=prune_wall / 60.0), dense_dir, resume=True)
    dense = evaluate_model(dense_dir / "checkpoint.pt", sc)

    # Table 5.4: training FLOPs
    full_est = pre_flops / pre_eps * FULL_EPISODES
    rows54 = [
        {"run": "full training (25 000 episodes, estimated)", "episodes": FULL_EPISODES, "training_flops": full_est,
         "vs_full": 1.0},
        {"run": "pretrain (early model)", "episodes": pre_eps, "training_flops": pre_flops,
         "vs_full": pre_flops / full_est},
        {"run": "pretrain + ADMM pruning + retraining", "episodes": pre_eps + summary["pruning_episodes"],
         "training_flops": summary["total_training_flops"], "vs_full": summary["total_training_flops"] / full_est},
        {"run": "pretrain + dense training, same wall time", "episodes": dsum["episodes"],
         "training_flops": dsum["training_flops"], "vs_full": dsum["training_flops"] / full_est},
    ]

    # Table 5.5: inference
    netp, _ = load_planner_net(RUNS / "pruned.pt")
    netd, _ = load_planner_net(dense_dir / "checkpoint.pt")
    times = interleaved_ms({"unpruned": netd, "pruned": netp})
    times256 = interleaved_ms({"unpruned": netd, "pruned": netp}, batch=256)
    rows55 = []
    for name, r, ms, ms256 in (("unpruned (dense, same wall time)", dense, times["unpruned"], times256["unpruned"]),
                               ("ADMM pruned", pruned, times["pruned"], times256["pruned"])):
        rows55.append({"model": name, "prune_rate": base["params"] / r["params"],
                       "sparsity": 1 - r["params"] / base["params"],
                       "params": r["params"], "success_rate": r["success_rate"], "achieve_rate": r["achieve_rate"],
                       "avg_waypoints": r["avg_waypoints"], "flops": r["flops"], "forward_ms": ms,
                       "forward_ms_b256": ms256, "decision_ms_p50": r["latency_ms_p50"]})
    rows55.append({"model": "early model (before pruning)", "prune_rate": 1.0, "sparsity": 0.0,
                   "params": base["params"], "success_rate": base["success_rate"], "achieve_rate": base["achieve_rate"],
                   "avg_waypoints": base["avg_waypoints"], "flops": base["flops"], "forward_ms": None,
                   "decision_ms_p50": base["latency_ms_p50"]})
    time_reduction = 1 - times["pruned"] / times["unpruned"]
    targets = {
        "prune_rate": summary["prune_rate"], "prune_rate_target": 3.045,
        "success_rate": pruned["success_rate"], "success_target": 0.973,
        "training_flops_vs_full": summary["total_training_flops"] / full_est, "training_flops_target": 0.67,
        "inference_time_reduction": time_reduction, "inference_time_target": 0.40,
        "inference_time_reduction_b256": 1 - times256["pruned"] / times256["unpruned"],
        "tier": "thesis", "scenarios": args.scenarios, "preset": "default (not the thesis preset)",
    }
    targets["met"] = {"prune_rate": targets["prune_rate"] >= 3.045, "success": targets["success_rate"] >= 0.973,
                      "training_flops": targets["training_flops_vs_full"] <= 0.67,
                      "inference_time": time_reduction >= 0.40}
    note = (f"Planner preset 'default', tier 'thesis', {args.scenarios} scenarios (seed 0). Early model: "
            f"{pre_eps} of {FULL_EPISODES} episodes. ADMM: {pcfg.rounds} rounds x {pcfg.penalty_episodes} penalty "
            f"episodes x {pcfg.episodes_per_penalty} DQN episodes, rho0 {pcfg.rho0}, retraining "
            f"{pcfg.retrain_episodes} episodes; one-shot rows prune the early model without any training. The dense "
            f"reference continues train/dqn.py's own schedule (its epsilon is still high), the pruning run acts with "
            f"epsilon {pcfg.eps}.")
    extra = {"note": note, "targets": targets, "prune_summary": summary, "table_5_4": rows54, "table_5_5": rows55,
             "dense_reference": {k: dsum[k] for k in ("episodes", "updates", "training_flops", "wall_s")}}
    write("prune_sparsity", "Pruning: per-layer ratios -> sparsity, prune rate, success (Table 5.3 style)", rows53,
          [("ratios", "per-layer ratios"), ("method", "method"), ("params", "params"), ("sparsity", "sparsity"),
           ("prune_rate", "prune rate (x)"), ("success_rate", "success"), ("achieve_rate", "achieve")],
          notes=note, extra=extra)
    write("prune_training_flops", "Pruning: training FLOPs (Table 5.4 style)", rows54,
          [("run", "run"), ("episodes", "episodes"), ("training_flops", "training FLOPs"), ("vs_full", "vs full")],
          notes=note + " Full training FLOPs = 25 000 x the pretraining's FLOPs per episode (an estimate: "
                       "later curriculum stages have longer episodes, so it is a lower bound).")
    write("prune_inference", INFERENCE_TITLE, rows55, INFERENCE_COLUMNS, notes=inference_note(note, targets),
          extra=extra)
    print(json.dumps(targets, indent=1))


if __name__ == "__main__":
    main()
