"""Training record of the shipped planner ('wave_dist' preset; the other 'plan' presets train alike): the command,
wall time, episodes, updates, the validation curves (raw and masked rule, per world family,
validation seeds) and the chosen checkpoint, from the run folders `edgeflight train planner
--preset wave_dist` writes; plus the network's size and its decision latency (batch 1, one torch thread).

Writes results/planner_train.json, planner_train.md and planner_train.png (training success and
reward per curve point, validation success per family against episodes).

    python benchmarks/bench_planner_train.py [--run runs/planner_wave_dist]
                                             [--nodemo-run runs/planner_wave_dist_nodemos]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _results import results_dir, write  # noqa: E402

COMMAND = "edgeflight train planner --preset {preset} --out {run} --ship artifacts/planner.pt"
NODEMO_COMMAND = "edgeflight train planner --preset {preset} --no-demos --out {run}"


def load_run(run: Path) -> dict:
    from train.checkpoint import load_checkpoint

    ck = load_checkpoint(run / "checkpoint.pt")
    best = load_checkpoint(run / "best.pt") if (run / "best.pt").is_file() else None
    meta = ck["meta"]
    return {"meta": meta, "best_counters": best["meta"]["counters"] if best else None,
            "best_path": run / "best.pt" if best else None}


def latency_ms(path: Path, repeats: int) -> dict:
    import torch

    from train.eval_planner import load_planner
    from train.planner_env import BatchedPlannerEnv, PlannerEnvConfig
    from uav.world_families import family_scenarios

    net, _ = load_planner(path)
    torch.set_num_threads(1)
    sc = family_scenarios("thesis", 20, np.random.default_rng(99), difficulty=1.0)
    env = BatchedPlannerEnv(1, PlannerEnvConfig())
    import time

    times = []
    with torch.no_grad():
        for r in range(repeats):
            env.reset_envs(np.arange(1), sc[r % len(sc)])
            obs = env.observation()
            t0 = time.perf_counter()
            q = net(torch.from_numpy(obs["grid"]), torch.from_numpy(obs["state"])).numpy()
            int(np.argmax(q[0]))
            times.append(1e3 * (time.perf_counter() - t0))
    times = np.array(times[5:])
    return {"p50": float(np.median(times)), "p90": float(np.percentile(times, 90)), "repeats": int(len(times))}


def confirmation(path: Path, meta: dict, count: int) -> dict:
    """Raw and masked success of the chosen checkpoint on `count` worlds per family from the
    validation stream's next seed (never used to choose anything)."""
    from dataclasses import replace

    from train.dqn import config_from_dict
    from train.dqn_plan import validate, validation_sets
    from train.eval_planner import env_config_of, load_planner

    net, ck = load_planner(path)
    tc = {k: v for k, v in meta["train_config"].items()}
    cfg = replace(config_from_dict(tc), val_seed=int(tc["val_seed"]) + 1, val_scenarios=int(count))
    res = validate(net, net.head, validation_sets(cfg), env_config_of(ck))
    return {"worlds_per_family": count, "val_seed": cfg.val_seed, "families": res}


def rows_of(name: str, meta: dict) -> list:
    out = []
    for v in meta["validations"]:
        row = {"run": name, "episode": v["episode"], "updates": v["updates"], "wall_min": v["wall_s"] / 60,
               "score": v["score"]}
        for fam, r in v["families"].items():
            row[f"{fam}_raw"] = r["raw_success"]
            row[f"{fam}_masked"] = r["masked_success"]
        out.append(row)
    return out


def plot(runs: dict, families: list, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    for name, meta in runs.items():
        ep = [c["episode"] for c in meta["curves"]]
        axes[0].plot(ep, [c["success"] for c in meta["curves"]], label=f"{name}: training success (raw acting)")
        axes[0].plot(ep, [c["return"] / 50 for c in meta["curves"]], alpha=0.5, label=f"{name}: reward / 50")
        vep = [v["episode"] for v in meta["validations"]]
        style = "-" if name == "shipped" else "--"
        for k, pol in enumerate(("raw", "masked")):
            for j, fam in enumerate(families):
                axes[1 + k].plot(vep, [v["families"][fam][f"{pol}_success"] for v in meta["validations"]],
                                 style, marker="o", color=f"C{j}", label=f"{fam} ({name})")
    axes[0].set_title("training")
    axes[1].set_title("validation success, raw rule")
    axes[2].set_title("validation success, masked rule")
    for ax in axes:
        ax.set_xlabel("episode")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    axes[2].legend(fontsize=6, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, default=Path("runs/planner_wave_dist"))
    ap.add_argument("--nodemo-run", type=Path, default=Path("runs/planner_wave_dist_nodemos"))
    ap.add_argument("--repeats", type=int, default=200, help="latency repeats")
    ap.add_argument("--confirm", type=int, default=200,
                    help="worlds per family of the confirmation set (validation seed + 1, not used for any choice)")
    args = ap.parse_args(argv)
    from train.planner_net import count_flops, count_params

    shipped = load_run(args.run)
    preset = shipped["meta"]["train_config"]["preset"]
    command = COMMAND.format(preset=preset, run=args.run.as_posix())
    nodemo_command = NODEMO_COMMAND.format(preset=preset, run=args.nodemo_run.as_posix())
    runs = {"shipped": shipped["meta"]}
    extra_runs = {}
    if (args.nodemo_run / "checkpoint.pt").is_file():
        demo = load_run(args.nodemo_run)
        runs["without demonstrations"] = demo["meta"]
        extra_runs["without_demonstrations"] = {
            "command": nodemo_command, "counters": demo["meta"]["counters"],
            "finished": demo["meta"].get("final", False), "best": demo["best_counters"],
            "train_config": demo["meta"]["train_config"]}
    meta = shipped["meta"]
    from train.planner_net import network_config

    net_cfg = network_config(preset, meta["train_config"]["size"])
    families = list(meta["validations"][-1]["families"]) if meta["validations"] else []
    best_ep = shipped["best_counters"]["episode"] if shipped["best_counters"] else None
    chosen = next((v for v in meta["validations"] if v["episode"] == best_ep), None)
    from train.planner_net import TiedPlanHead

    shared = sum(p.numel() for p in TiedPlanHead().parameters())
    lat = latency_ms(shipped["best_path"] or args.run / "checkpoint.pt", args.repeats)
    confirm = confirmation(shipped["best_path"] or args.run / "checkpoint.pt", meta, args.confirm) \
        if args.confirm else None
    rows = [r for name, m in runs.items() for r in rows_of(name, m)]
    cols = [("run", "run"), ("episode", "episode"), ("wall_min", "wall (min)"), ("score", "val score")]
    for fam in families:
        cols += [(f"{fam}_raw", f"{fam} raw"), (f"{fam}_masked", f"{fam} masked")]
    c = meta["counters"]
    notes = (
        f"Command: `{command}` (the shipped model is best.pt, the checkpoint with the best validation score; "
        "the A* demonstration stage is part of the preset).\n"
        f"Training: {c['episode']} episodes, {c['updates']} updates, {c['env_steps']} decisions, "
        f"{c['wall_s'] / 60:.1f} min wall on this machine (2 cores shared with other jobs).\n"
        f"Trained families: {', '.join(meta['families'])}; held out (never trained on): {meta['holdout']}.\n"
        f"Chosen checkpoint: episode {best_ep} (validation score = mean over the trained families of "
        f"(raw + masked success) / 2).\n"
        f"Validation: {meta['train_config']['val_scenarios']} worlds per family at difficulty 1, validation "
        f"seed stream {meta['train_config']['val_seed']} (never the benchmark's test seed); raw = argmax Q over "
        "all 26 moves, a collision ends the flight; masked = the flying rule (legal moves, top-3 redraw after a "
        "failure, up to 5 rejected moves); W_max 100.\n"
        f"Network: {count_params(net_cfg)} parameters in the checkpoint (the head's dense form; {shared} trained "
        f"in its shared form), {count_flops(net_cfg):,} FLOPs per decision; decision latency (batch 1, one "
        f"torch thread, float) p50 {lat['p50']:.2f} ms, p90 {lat['p90']:.2f} ms."
    )
    if extra_runs:
        d = extra_runs["without_demonstrations"]
        notes += (f"\nWithout the A* demonstration stage (`{nodemo_command}`, otherwise the same recipe): "
                  f"{d['counters']['episode']} episodes ({'finished' if d['finished'] else 'not finished'}), "
                  f"{d['counters']['wall_s'] / 60:.1f} min, best validation score {d['best']['best_score']:.3f} "
                  f"at episode {d['best']['episode']}; rows 'without demonstrations'.")
    if confirm:
        notes += (f"\nConfirmation of the chosen checkpoint on {args.confirm} other validation worlds per family "
                  f"(seed {confirm['val_seed']}, used for no choice), raw / masked success: " + ", ".join(
                      f"{f} {r['raw_success']:.3f} / {r['masked_success']:.3f}" for f, r in confirm["families"].items())
                  + ".")
    if "demo_transitions" in c:
        notes += (f"\nDemonstration stage of the shipped run: {c['demo_transitions']} A* transitions from "
                  f"{meta['train_config']['demo_episodes']} worlds, {c.get('demo_updates', 0)} pretraining updates "
                  f"(counted in the updates above).")
    write("planner_train", f"Training of the '{preset}' planner (validation per family)", rows, cols, notes=notes,
          extra={"command": command, "train_config": meta["train_config"], "counters": c,
                 "families": meta["families"], "holdout": meta["holdout"], "chosen_episode": best_ep,
                 "chosen_validation": chosen, "latency_ms": lat, "params": count_params(net_cfg),
                 "trained_params_shared_head": shared,
                 "confirmation": confirm,
                 "flops": count_flops(net_cfg), "curves": meta["curves"], "other_runs": extra_runs})
    plot(runs, families, results_dir() / "planner_train.png")
    print(results_dir() / "planner_train.json")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
