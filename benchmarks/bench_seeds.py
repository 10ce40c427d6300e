"""Training seeds of the planner and the tracker: each trained over >= 5 seeds through
`edgeflight sweep` (local Ray, at most 2 trials at once), every seed's chosen checkpoint evaluated
on the benchmarks' test scenarios, and per metric the interquartile mean (IQM) with its 95 %
percentile-bootstrap confidence interval over the seeds (Agarwal et al. 2021, rliable; the
sweep's own statistics, `edgeflight_cli.sweep.stats`). The seed that ships is chosen on
validation, never on the test scenarios.

Planner: `edgeflight train planner --preset wave_dist --seed S`, each seed's best.pt (the
checkpoint chosen on validation during training), then `edgeflight eval planner` on the test
seed of bench_planner.py (tier thesis and every world family, raw and masked rule).
Tracker: the last training stage only, `edgeflight train tracker --preset TRACKER_PRESET --init-from
A --seed S` from one starting actor A (the actor of commit START_COMMIT), then `edgeflight eval
tracker` on the test trajectories, nominal and robust (bench_tracker.py's conditions); the seed
chosen on validation is the one docs/tracker.md ships.

Writes benchmarks/results/planner_seeds.{json,md,png} and tracker_seeds.{json,md,png}. Run folders
and the sweeps' own tables go to runs/seeds/ (a rerun resumes every finished trial).

    nice -n 10 python benchmarks/bench_seeds.py --part planner [--thesis-scenarios 1000 --family-scenarios 200]
    nice -n 10 python benchmarks/bench_seeds.py --part tracker [--trajectories 800]
    python benchmarks/bench_seeds.py --quick     # 2 seeds, tiny budgets, into benchmarks/results/quick/
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import _results  # noqa: E402

RUNS = ROOT / "runs" / "seeds"
PLANNER_TEST_SEED = 2026  # bench_planner.py's evaluation seed
TRACKER_TEST_SEED = 0  # bench_tracker.py's test seed
FAMILIES = ("thesis", "dense", "rooms", "maze", "forest", "gaps", "bugtrap")  # uav.world_families, gaps held out
POLICIES = ("raw", "masked")
PLANNER_METRICS = ("success_rate", "achieve_rate", "avg_waypoints", "avg_thrust_cost")
TRACKER_METRICS = ("pos_err_l1", "vel_err_l1", "track_time", "tracked", "power", "crashed")
TRACKER_PRESET = "shaped"  # the last stage of the shipped torque actor's recipe (docs/tracker.md)
START_COMMIT = "8bef98d"  # its artifacts/tracker.pt: the refined actor the 'shaped' stage starts from
START_DESC = "the refined actor of the previous release, which the shaped stage of docs/tracker.md starts from"
ROBUST = {"mismatch": 0.2, "noise": True, "gust": "large"}  # bench_tracker.py's robust conditions


# ---------------------------------------------------------------- pure helpers (tested)
def seed_stats(values: dict) -> dict:
    """{seed: value} -> IQM, 95 % CI (percentile bootstrap, the sweep's), n and the per-seed
    values in seed order. Missing values (None) are left out of the statistics."""
    from edgeflight_cli.sweep.stats import iqm_ci

    pairs = sorted((int(s), float(v)) for s, v in values.items() if v is not None)
    if not pairs:
        return {"iqm": None, "ci95": None, "n": 0, "seeds": [], "values": []}
    point, ci = iqm_ci([v for _, v in pairs])
    return {"iqm": point, "ci95": ci, "n": len(pairs), "seeds": [s for s, _ in pairs], "values": [v for _, v in pairs]}


def choose_seed(scores: dict, higher_is_better: bool = True) -> int:
    """The seed to ship: the best validation score; ties by the second entry of (score, tiebreak)
    (smaller is better), then the lowest seed. `scores` = {seed: (score, tiebreak or None)}."""
    if not scores:
        raise ValueError("no seed has a validation score")

    def key(item):
        seed, (score, tie) = item
        return (-score if higher_is_better else score, float("inf") if tie is None else tie, seed)

    return min(scores.items(), key=key)[0]


def fmt_num(v: float, digits: int = 4) -> str:
    """A table number: thousands as integers with separators, else `digits` significant digits."""
    return f"{v:,.0f}" if abs(v) >= 1000 else f"{v:.{digits}g}"


def fmt_stat(st: dict, digits: int = 4) -> str:
    """'IQM [low, high]' of a seed_stats result ('-' when empty)."""
    if st["iqm"] is None:
        return "-"
    if st["ci95"] is None:
        return fmt_num(st["iqm"], digits)
    lo, hi = st["ci95"]
    return f"{fmt_num(st['iqm'], digits)} [{fmt_num(lo, digits)}, {fmt_num(hi, digits)}]"


def fmt_values(st: dict, digits: int = 4) -> str:
    """The per-seed values as 'seed: value' pairs."""
    return ", ".join(f"{s}: {fmt_num(v, digits)}" for s, v in zip(st["seeds"], st["values"], strict=True)) or "-"


def metric_rows(results: dict, keys: tuple, metrics: tuple) -> list[dict]:
    """results: {(key values...): {seed: result dict}} -> one row per key tuple with, per metric,
    its seed_stats (`<metric>` = the stats, `<metric>_text`, `<metric>_seeds` for the table)."""
    rows = []
    for group, per_seed in results.items():
        row = dict(zip(keys, group, strict=True))
        for m in metrics:
            st = seed_stats({s: r.get(m) for s, r in per_seed.items()})
            row[m] = st
            row[f"{m}_text"] = fmt_stat(st)
            row[f"{m}_seeds"] = fmt_values(st)
        rows.append(row)
    return rows


# ---------------------------------------------------------------- sweeps
def run_sweep(spec: dict, name: str, num_cpus: int) -> dict:
    """Write `spec` to runs/seeds/<name>.yaml and run `edgeflight sweep` on it (local Ray on
    `num_cpus` cores: that many trials at once); returns its --json object. Finished trials of
    an earlier run of the same spec are resumed, not run again."""
    import yaml

    RUNS.mkdir(parents=True, exist_ok=True)
    path = RUNS / f"{name}.yaml"
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    log = RUNS / f"{name}.log"
    with open(log, "w", encoding="utf-8") as err:
        proc = subprocess.run([sys.executable, "-m", "edgeflight_cli.main", "sweep", str(path.relative_to(ROOT)),
                               "--num-cpus", str(num_cpus), "--json"], cwd=ROOT, stdout=subprocess.PIPE,
                              stderr=err, text=True, check=False)
    lines = [ln for ln in proc.stdout.splitlines() if ln.strip()]
    if proc.returncode not in (0, 1) or not lines:
        raise SystemExit(f"sweep {name} failed (exit {proc.returncode}); see {log}")
    obj = json.loads(lines[-1])
    failed = [t for t in obj["trials"] if t["status"] != "ok"]
    for t in failed:
        print(f"trial {t['settings']} seed {t['seed']} failed: {t.get('error')}", file=sys.stderr)
    return obj


def _rel(path: Path) -> str:
    return str(Path(path).resolve().relative_to(ROOT))


def _sweep_info(obj: dict) -> dict:
    return {"counts": obj["counts"], "timing": obj["timing"], "statistics": obj.get("statistics"),
            "trial_wall_s": {str(t["seed"]): t.get("wall_s") for t in obj["trials"]}}


# ---------------------------------------------------------------- planner
def planner_train_spec(seeds: list[int], episodes: int | None) -> dict:
    args = {"preset": "wave_dist", "out": _rel(RUNS / "planner") + "/seed-{seed}"}
    if episodes:
        args["episodes"] = episodes
    return {"command": "train planner", "args": args, "seeds": list(seeds),
            "out": _rel(RUNS / "planner_train_sweep"), "metric": "best_score", "timeout_s": 7200}


def planner_eval_spec(models: dict, thesis: int, family: int) -> dict:
    trials = [{"tier": f, "scenarios": thesis if f == "thesis" else family} for f in FAMILIES]
    return {"command": "eval planner", "grid": {"model": [models[s] for s in sorted(models)],
                                                 "policy": list(POLICIES)},
            "trials": trials, "seeds": [PLANNER_TEST_SEED], "out": _rel(RUNS / "planner_eval_sweep"),
            "metric": "success_rate"}


def planner_validation(run: Path) -> dict:
    """The validation record of a run's best.pt (saved right after the validation that chose it,
    the last in its meta): score, tie-break waypoints, episode, per family."""
    from train.checkpoint import load_checkpoint
    from train.dqn_plan import validation_waypoints

    meta = load_checkpoint(run / "best.pt")["meta"]
    chosen = meta["validations"][-1]
    tc = meta["train_config"]
    trained = tc["families"].split(",")
    return {"episode": chosen["episode"], "score": chosen["score"],
            "raw_waypoints": validation_waypoints(chosen["families"], trained), "families": chosen["families"],
            "trained_families": trained, "holdout": tc["holdout"], "seed": tc["seed"]}


def same_weights(a: Path, b: Path) -> bool:
    """Whether two checkpoints hold the same tensors (the shipped file is compared with a run's best.pt)."""
    import torch

    from train.checkpoint import load_checkpoint

    sa, sb = load_checkpoint(a)["state_dict"], load_checkpoint(b)["state_dict"]
    return sa.keys() == sb.keys() and all(torch.equal(torch.as_tensor(sa[k]), torch.as_tensor(sb[k])) for k in sa)


def bench_planner(args) -> None:
    seeds = list(range(1, args.seeds + 1))
    train = run_sweep(planner_train_spec(seeds, args.episodes), "planner_train", args.num_cpus)
    runs = {t["seed"]: ROOT / t["settings"]["out"].replace("{seed}", str(t["seed"]))
            for t in train["trials"] if t["status"] == "ok"}
    val = {s: planner_validation(r) for s, r in runs.items() if (r / "best.pt").is_file()}
    models = {s: _rel(runs[s] / "best.pt") for s in val}
    ev = run_sweep(planner_eval_spec(models, args.thesis_scenarios, args.family_scenarios), "planner_eval",
                   args.num_cpus)
    seed_of = {m: s for s, m in models.items()}
    results: dict = {}
    for t in ev["trials"]:
        if t["status"] == "ok":
            key = (t["settings"]["tier"], t["settings"]["policy"])
            results.setdefault(key, {})[seed_of[t["settings"]["model"]]] = t["result"]
    order = [(f, p) for f in FAMILIES for p in POLICIES if (f, p) in results]
    rows = metric_rows({k: results[k] for k in order}, ("tier", "policy"), PLANNER_METRICS)
    for row in rows:
        row["scenarios"] = next(iter(results[(row["tier"], row["policy"])].values()))["scenarios"]
    chosen = choose_seed({s: (v["score"], v["raw_waypoints"]) for s, v in val.items()})
    shipped = ROOT / "artifacts" / "planner.pt"
    add_shipped_reference(rows, shipped, args)
    reproduced = {s: same_weights(ROOT / models[s], shipped) for s in models}
    shipped_ck = _shipped_planner_meta(shipped)
    same_command = shipped_ck["preset"] == "wave_dist" and shipped_ck["seed"] in models
    val_rows = [{"seed": s, "episode": v["episode"], "score": v["score"], "raw_waypoints": v["raw_waypoints"],
                 "holdout_raw": (v["families"] or {}).get(v["holdout"], {}).get("raw_success"),
                 "holdout_masked": (v["families"] or {}).get(v["holdout"], {}).get("masked_success"),
                 "train_wall_min": (train["trials"][seeds.index(s)].get("wall_s") or 0) / 60,
                 "chosen": s == chosen, "equals_shipped": reproduced[s]} for s, v in sorted(val.items())]
    write_planner(args, rows, val_rows, chosen, reproduced, shipped_ck, same_command, train, ev, models)


def add_shipped_reference(rows: list[dict], shipped: Path, args) -> None:
    """The shipped planner's and A*'s numbers on the same test scenarios, from bench_planner.py's
    planner_families.json, when that file measured this artifacts/planner.pt with the same counts."""
    import hashlib

    path = _results.COMMITTED / "planner_families.json"
    try:
        ref = json.loads(path.read_text())
    except (OSError, ValueError):
        return
    same = (ref.get("model_sha256") == hashlib.sha256(shipped.read_bytes()).hexdigest()
            and ref.get("seed") == PLANNER_TEST_SEED and ref.get("thesis_scenarios") == args.thesis_scenarios
            and ref.get("family_scenarios") == args.family_scenarios)
    if not same:
        return
    for row in rows:
        summ = ref["families"].get(row["tier"], {}).get("summaries", {})
        dqn = summ.get("dqn_raw" if row["policy"] == "raw" else "dqn")
        if dqn:
            row["shipped_success"], row["shipped_waypoints"] = dqn["success_rate"], dqn["avg_waypoints"]
        if summ.get("astar"):
            row["astar_waypoints"] = summ["astar"]["avg_waypoints"]


def _shipped_planner_meta(path: Path) -> dict:
    from train.checkpoint import load_checkpoint

    tc = load_checkpoint(path)["meta"]["train_config"]
    return {"preset": tc["preset"], "seed": tc["seed"], "episodes": tc["episodes"]}


def write_planner(args, rows, val_rows, chosen, reproduced, shipped_ck, same_command, train, ev, models) -> None:
    n = len(val_rows)
    if any(reproduced.values()):
        which = [s for s, r in reproduced.items() if r]
        ship_text = (f"The shipped artifacts/planner.pt holds the same weights as seed {which[0]}'s best.pt: the "
                     f"shipped run is reproduced by the same command and counts as one of the {n} seeds.")
    elif same_command:
        ship_text = (f"The shipped artifacts/planner.pt was trained by the same command with seed "
                     f"{shipped_ck['seed']}, but its weights differ from this rerun's seed {shipped_ck['seed']} "
                     f"(best.pt): the shipped model is a separate run, not one of the {n} seeds here.")
    else:
        ship_text = (f"The shipped artifacts/planner.pt (preset {shipped_ck['preset']}, seed {shipped_ck['seed']}) is "
                     f"a separate run, not one of the {n} seeds here.")
    verdict = ("it is that seed's run" if reproduced.get(chosen) else
               "the shipped artifact is not that run (see above)")
    cols = [("tier", "tier"), ("policy", "rule"), ("scenarios", "scenarios"),
            ("success_rate_text", "success IQM [95 % CI]"), ("success_rate_seeds", "success per seed"),
            ("avg_waypoints_text", "waypoints IQM [95 % CI]"), ("avg_waypoints_seeds", "waypoints per seed"),
            ("avg_thrust_cost_text", "thrust cost (N) IQM [95 % CI]"), ("shipped_success", "shipped: success"),
            ("shipped_waypoints", "shipped: waypoints"), ("astar_waypoints", "A*: waypoints")]
    val_table = ["| seed | best.pt episode | validation score | validation raw waypoints | held-out gaps raw / "
                 "masked (not used) | training wall (min) | ships by validation | = shipped weights |",
                 "|---|---|---|---|---|---|---|---|"]
    for v in val_rows:
        val_table.append(f"| {v['seed']} | {v['episode']} | {v['score']:.4g} | {v['raw_waypoints']:.4g} | "
                         f"{v['holdout_raw']:.3g} / {v['holdout_masked']:.3g} | {v['train_wall_min']:.1f} | "
                         f"{'**yes**' if v['chosen'] else 'no'} | {'yes' if v['equals_shipped'] else 'no'} |")
    notes = "\n".join([
        f"{n} training seeds ({', '.join(str(v['seed']) for v in val_rows)}) of `edgeflight train planner --preset "
        f"wave_dist --seed S --out runs/seeds/planner/seed-S`{f' --episodes {args.episodes}' if args.episodes else ''}"
        f", run by `edgeflight sweep` (local Ray, {args.num_cpus} trials at once on the 2-core machine shared with "
        f"other jobs); each seed's best.pt (chosen on the validation worlds during training) evaluated by "
        f"`edgeflight eval planner --model runs/seeds/planner/seed-S/best.pt --tier T --policy P --seed "
        f"{PLANNER_TEST_SEED}` (bench_planner.py's test seed; {args.thesis_scenarios} thesis scenarios, "
        f"{args.family_scenarios} per other family; bench_planner.py uses 1000 and 200). 'gaps' is held out of "
        f"training. IQM = interquartile mean over the seeds (rliable's aggregate_iqm); 95 % CI = percentile "
        f"bootstrap over the seeds (2,000 resamples, fixed resampling seed), as `edgeflight sweep` computes them. "
        f"With {n} seeds the interval is coarse; it is [v, v] when every seed gives v. Waypoints and thrust "
        f"cost are means over each seed's successful flights. 'shipped' and 'A*': the shipped artifacts/planner.pt "
        f"and A* on the same scenarios, from planner_families.json (bench_planner.py), shown only when that file "
        f"measured this artifact with the same seed and counts.",
        "", "Validation (the seed choice; never the test scenarios): validation score = mean over the trained "
        "families of (raw + masked success) / 2 on 40 validation worlds per family (validation stream 7), ties "
        "broken by fewer raw waypoints on validation (the rule that picks best.pt inside a run), then by the "
        "lower seed.", "", *val_table, "",
        f"Ships by validation: seed {chosen}; {verdict}. {ship_text}",
    ])
    extra = {"seeds": [v["seed"] for v in val_rows], "chosen_seed": chosen, "validation": val_rows,
             "models": models, "test_seed": PLANNER_TEST_SEED, "thesis_scenarios": args.thesis_scenarios,
             "family_scenarios": args.family_scenarios, "shipped": {**shipped_ck, "path": "artifacts/planner.pt",
                                                                      "equals_seed": reproduced,
                                                                      "same_command": same_command},
             "train_sweep": _sweep_info(train), "eval_sweep": _sweep_info(ev),
             "train_command": "edgeflight train planner --preset wave_dist --seed S --out runs/seeds/planner/seed-S"}
    table_rows = [{k: v for k, v in r.items()} for r in rows]
    _results.write("planner_seeds", f"Planner 'wave_dist' over {n} training seeds: IQM and 95 % bootstrap CI "
                   "(test scenarios)", table_rows, cols, notes=notes, extra=extra)
    plot_seeds(rows, [("success_rate", "success rate"), ("avg_waypoints", "waypoints")],
               _results.results_dir() / "planner_seeds.png", lambda r: f"{r['tier']} {r['policy']}",
               f"planner 'wave_dist': {n} seeds (dots), IQM with 95 % CI", chosen)
    print((_results.results_dir() / "planner_seeds.md").read_text())


def plot_seeds(rows: list[dict], metrics: list[tuple[str, str]], path: Path, label, title: str,
               chosen: int | None, separate: bool = False) -> None:
    """One panel per metric (with `separate`, per metric and row, each on its own scale): each seed
    a dot (the chosen seed outlined), the IQM a square with its CI."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    cols = len(rows) if separate else 1
    width = 4.5 * cols if separate else max(6, 0.6 * len(rows) + 2)
    fig, axes = plt.subplots(len(metrics), cols, figsize=(width, 2.8 * len(metrics)), squeeze=False)
    panels = [(axes[k, j], m, name, [rows[j]] if separate else rows) for k, (m, name) in enumerate(metrics)
              for j in range(cols)]
    for ax, m, name, part in panels:
        x = np.arange(len(part))
        for i, r in enumerate(part):
            st = r[m]
            if st["iqm"] is None:
                continue
            jitter = np.linspace(-0.15, 0.15, max(1, st["n"]))
            for j, (s, v) in enumerate(zip(st["seeds"], st["values"], strict=True)):
                ax.plot(i + jitter[j], v, "o", ms=5, color="tab:orange" if s == chosen else "0.55",
                        mec="k" if s == chosen else "none")
            lo, hi = st["ci95"] if st["ci95"] else (st["iqm"], st["iqm"])
            ax.errorbar(i + 0.3, st["iqm"], yerr=[[st["iqm"] - lo], [hi - st["iqm"]]], fmt="s", color="tab:blue",
                        capsize=3, ms=5)
        ax.set_ylabel(name)
        ax.set_xticks(x, [label(r) for r in part], rotation=0 if separate else 45,
                      ha="center" if separate else "right", fontsize=8)
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle(title + (f" (orange: seed {chosen}, chosen on validation)" if chosen is not None else ""),
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ---------------------------------------------------------------- tracker
def tracker_start_actor() -> Path:
    """The 'previous actor' the last stage starts from: artifacts/tracker.pt of START_COMMIT."""
    path = RUNS / f"tracker_start_{START_COMMIT}.pt"
    if not path.is_file():
        RUNS.mkdir(parents=True, exist_ok=True)
        blob = subprocess.run(["git", "show", f"{START_COMMIT}:artifacts/tracker.pt"], cwd=ROOT, capture_output=True,
                              check=True).stdout
        path.write_bytes(blob)
    return path


def tracker_train_spec(seeds: list[int], start: Path, rounds: int | None) -> dict:
    args = {"preset": TRACKER_PRESET, "init_from": _rel(start), "out": _rel(RUNS / "tracker") + "/seed-{seed}.pt"}
    if rounds:
        args["pretrain_rounds"] = rounds
    return {"command": "train tracker", "args": args, "seeds": list(seeds), "out": _rel(RUNS / "tracker_train_sweep"),
            "timeout_s": 7200}


def tracker_eval_spec(models: list[str], trajectories: int) -> dict:
    return {"command": "eval tracker", "args": {"trajectories": trajectories}, "grid": {"model": models},
            "trials": [{}, dict(ROBUST)], "seeds": [TRACKER_TEST_SEED], "out": _rel(RUNS / "tracker_eval_sweep"),
            "metric": "mean.pos_err_l1"}


def tracker_validation(path: Path) -> dict:
    """The run's validation record: the best (selected) actor's relative score and errors."""
    from train.checkpoint import load_checkpoint

    meta = load_checkpoint(path)["meta"]
    st, best = meta["state"], meta.get("validation_best") or {}
    return {"score": st.get("best_score"), "round": best.get("round"), "phase": best.get("phase"),
            "pos_err_l1": best.get("pos_err_l1"), "robust_pos_err_l1": best.get("robust_pos_err_l1"),
            "crashed": best.get("crashed"), "robust_crashed": best.get("robust_crashed"),
            "rounds": st.get("round"), "trained_for_s": meta.get("trained_for_s"), "seed": meta["config"]["seed"],
            "init_from": meta["config"].get("init_from")}


def bench_tracker(args) -> None:
    seeds = list(range(args.seeds))  # the tracker's default seed is 0
    start = tracker_start_actor()
    train = run_sweep(tracker_train_spec(seeds, start, args.rounds), "tracker_train", args.num_cpus)
    runs = {t["seed"]: ROOT / t["settings"]["out"].replace("{seed}", str(t["seed"]))
            for t in train["trials"] if t["status"] == "ok"}
    val = {s: tracker_validation(p) for s, p in sorted(runs.items())}
    models = {s: _rel(p) for s, p in runs.items()}
    ev = run_sweep(tracker_eval_spec([_rel(start)] + [models[s] for s in sorted(models)], args.trajectories),
                   "tracker_eval", args.num_cpus)
    seed_of = {m: s for s, m in models.items()}
    results: dict = {}
    start_res: dict = {}
    for t in ev["trials"]:
        if t["status"] != "ok":
            continue
        cond = "robust" if t["settings"].get("mismatch") else "nominal"
        mean = t["result"]["mean"]
        if t["settings"]["model"] == _rel(start):
            start_res[cond] = mean
        else:
            results.setdefault((cond,), {})[seed_of[t["settings"]["model"]]] = mean
    rows = metric_rows({k: results[k] for k in (("nominal",), ("robust",)) if k in results}, ("condition",),
                       TRACKER_METRICS)
    for row in rows:
        row["start_pos_err_l1"] = start_res.get(row["condition"], {}).get("pos_err_l1")
        row["start_crashed"] = start_res.get(row["condition"], {}).get("crashed")
        row["trajectories"] = args.trajectories
    chosen = choose_seed({s: (v["score"], None) for s, v in val.items() if v["score"] is not None},
                         higher_is_better=False)
    write_tracker(args, rows, val, chosen, start, start_res, train, ev, models)


def write_tracker(args, rows, val, chosen, start, start_res, train, ev, models) -> None:
    from train.tracker_presets import INIT_PRESETS

    n = len(val)
    preset_rounds = INIT_PRESETS[TRACKER_PRESET]("A").pretrain_rounds
    rounds = (f"{args.rounds} DAgger rounds instead of the preset's {preset_rounds}" if args.rounds
              else f"the preset's {preset_rounds} DAgger rounds")
    val_table = ["| seed | validation relative score (selection) | chosen after round | nominal pos_err_l1 (m) | "
                 "robust pos_err_l1 (m) | training wall (min) | ships by validation |", "|---|---|---|---|---|---|---|"]
    def num(x):
        return "-" if x is None else fmt_num(x)

    for s, v in sorted(val.items()):
        best_round = "0 (the starting actor)" if v["phase"] == "init" else v["round"]
        val_table.append(f"| {s} | {num(v['score'])} | {best_round} | {num(v['pos_err_l1'])} | "
                         f"{num(v['robust_pos_err_l1'])} | {(v['trained_for_s'] or 0) / 60:.1f} | "
                         f"{'**yes**' if s == chosen else 'no'} |")
    start_text = ", ".join(f"{c} {fmt_num(r['pos_err_l1'])} m" for c, r in start_res.items())
    notes = "\n".join([
        f"The seeds vary the last training stage only: {n} runs (seeds {', '.join(map(str, sorted(val)))}) of "
        f"`edgeflight train tracker --preset {TRACKER_PRESET} --init-from A --seed S --out "
        f"runs/seeds/tracker/seed-S.pt` ({rounds}), all from the same starting actor A = artifacts/tracker.pt of "
        f"commit {START_COMMIT} ({START_DESC}), run by `edgeflight sweep` (local Ray, "
        f"{args.num_cpus} trials at once on the 2-core machine shared with other jobs). The stages before it "
        "(robust, finetune, polish, join, refine) are one run each. Each run's actor is the one its own validation "
        "chose (relative score: each condition's position error over the better of PID's and geometric's on the same "
        "validation flights, nominal and robust averaged; the starting actor is a candidate).",
        f"Test: `edgeflight eval tracker --model M --trajectories {args.trajectories} --seed {TRACKER_TEST_SEED}` "
        f"(bench_tracker.py uses 800), nominal and robust (`--mismatch 0.2 --noise --gust large`); the metrics are "
        "the means over the trajectories (crashed flights left out of the other means). IQM = interquartile mean "
        "over the seeds (rliable's aggregate_iqm), 95 % CI = percentile bootstrap over the seeds (2,000 resamples, "
        f"fixed resampling seed). The starting actor A on the same flights: {start_text or '-'}.",
        "", "Validation (the seed choice; never the test trajectories). Each seed's validation flights come from "
        "its own split of the training references (`split_references(seed)`), so the scores are relative to the "
        "baselines on each run's own flights:", "", *val_table, "",
        f"Ships by validation: seed {chosen} (lowest relative score; ties by the lower seed). Whether it is the "
        "artifact in artifacts/tracker.pt is not decided here: this benchmark ships nothing.",
    ])
    cols = [("condition", "condition"), ("trajectories", "trajectories"), ("pos_err_l1_text", "pos_err_l1 (m) IQM "
            "[95 % CI]"), ("pos_err_l1_seeds", "pos_err_l1 per seed"), ("vel_err_l1_text", "vel_err_l1 (m/s) IQM"),
            ("track_time_text", "track_time (s) IQM"), ("power_text", "power (W) IQM"),
            ("crashed_text", "crashed IQM"), ("crashed_seeds", "crashed per seed"),
            ("start_pos_err_l1", "starting actor pos_err_l1 (m)"), ("start_crashed", "starting actor crashed")]
    extra = {"seeds": sorted(val), "chosen_seed": chosen, "validation": {str(s): v for s, v in val.items()},
             "models": models, "start_actor": {"commit": START_COMMIT, "path": "artifacts/tracker.pt",
                                               "test": start_res},
             "test_seed": TRACKER_TEST_SEED, "trajectories": args.trajectories, "rounds": args.rounds or preset_rounds,
             "train_sweep": _sweep_info(train), "eval_sweep": _sweep_info(ev)}
    _results.write("tracker_seeds", f"Tracker '{TRACKER_PRESET}' stage over {n} training seeds: IQM and 95 % "
                   "bootstrap CI (test trajectories)", rows, cols, notes=notes, extra=extra)
    plot_seeds(rows, [("pos_err_l1", "pos_err_l1 (m)"), ("crashed", "crashed (fraction)")],
               _results.results_dir() / "tracker_seeds.png", lambda r: r["condition"],
               f"tracker '{TRACKER_PRESET}' stage: {n} seeds (dots), IQM with 95 % CI", chosen, separate=True)
    print((_results.results_dir() / "tracker_seeds.md").read_text())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", choices=("planner", "tracker", "all"), default="all")
    ap.add_argument("--seeds", type=int, default=5, help="training seeds (planner 1..N, tracker 0..N-1)")
    ap.add_argument("--num-cpus", type=int, default=2, help="Ray CPUs: trials at once")
    ap.add_argument("--episodes", type=int, default=None, help="planner: override the preset's episodes")
    ap.add_argument("--thesis-scenarios", type=int, default=1000)
    ap.add_argument("--family-scenarios", type=int, default=200)
    ap.add_argument("--rounds", type=int, default=None, help="tracker: override the preset's DAgger rounds")
    ap.add_argument("--trajectories", type=int, default=800, help="tracker: test trajectories (multiple of 4)")
    ap.add_argument("--quick", action="store_true", help="2 seeds, tiny budgets, into benchmarks/results/quick/")
    args = ap.parse_args()
    if args.quick:
        global RUNS
        _results.use_quick()
        RUNS = ROOT / "runs" / "seeds_quick"
        args.seeds, args.episodes, args.rounds = 2, 1000, 1
        args.thesis_scenarios, args.family_scenarios, args.trajectories = 20, 10, 8
    if args.seeds < 2:
        ap.error("--seeds must be at least 2 (an interval needs two runs; report >= 5)")
    if args.part in ("planner", "all"):
        bench_planner(args)
    if args.part in ("tracker", "all"):
        bench_tracker(args)


if __name__ == "__main__":
    main()
