"""Sweeps on Ray: start-up overhead, the README's sweep example end to end, and the sharded
planner evaluation (2 Ray workers vs 1 process, side by side in one run, numbers compared).

Writes benchmarks/results/sweep.json + .md (overhead and the README example) and
sweep_shard.json + .md (the sharded evaluation).

    python benchmarks/bench_sweep.py            # full: the README example, 2,000 scenarios sharded
    python benchmarks/bench_sweep.py --quick    # 200 scenarios, the example with 5 scenarios per trial

Ray start-up overhead is what a sweep pays before and around its trials: ray.init on this
machine's cores (`ray_start_s`), and the sweep's wall time minus the time its trials ran,
packed onto the CPUs (`overhead_s` = wall - sum(trial wall) / CPUs), which also holds the
scheduling of each task and the start of its worker.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import _results

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"


def readme_example() -> str:
    """The YAML block of the README's sweep section: the example the README promises."""
    text = README.read_text(encoding="utf-8")
    section = text.split("## Sweeps", 1)
    if len(section) < 2:
        raise SystemExit("README.md has no '## Sweeps' section")
    match = re.search(r"```yaml\n(.*?)```", section[1], re.S)
    if match is None:
        raise SystemExit("the README's sweep section has no ```yaml block")
    return match.group(1)


def run_cli_sweep(spec_text: str, folder: Path) -> dict:
    """`edgeflight sweep SPEC --json` in `folder`, as a user runs it; wall time of the whole command."""
    spec = folder / "spec.yaml"
    spec.write_text(spec_text)
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "edgeflight_cli.main", "sweep", str(spec), "--json"], cwd=folder,
                          capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"sweep failed ({proc.returncode}): {proc.stderr[-2000:]}")
    obj = json.loads(proc.stdout.strip().splitlines()[-1])
    trial_wall = sum(t["wall_s"] or 0.0 for t in obj["trials"])
    cpus = os.cpu_count() or 1
    inner = obj["timing"]["wall_s"]  # None when every trial was resumed (Ray never started)
    ran = sum(t["wall_s"] or 0.0 for t in obj["trials"] if not t["resumed"])
    return {"command_wall_s": wall, "sweep_wall_s": inner, "ray_start_s": obj["timing"]["ray_start_s"],
            "first_result_s": obj["timing"]["first_result_s"], "trials": obj["counts"]["trials"],
            "ok": obj["counts"]["ok"], "failed": obj["counts"]["failed"], "resumed": obj["counts"]["resumed"],
            "trial_wall_sum_s": trial_wall if inner is not None else None,
            "overhead_s": inner - ran / cpus if inner is not None else None, "summary": obj["summary"]}


def shard_run(scenarios: int, planner: str, seed: int, repeats: int) -> dict:
    """1 process vs 2 Ray workers, alternated `repeats` times on one warm Ray (the machine's
    other load changes from minute to minute; alternating spreads it over both)."""
    import ray

    from edgeflight_cli.sweep.runner import start_ray
    from edgeflight_cli.sweep.shard import TIMING_KEYS, evaluate_planner

    t0 = time.perf_counter()
    start_ray(None, 2)
    start = time.perf_counter() - t0
    drop = set(TIMING_KEYS) | {"workers"}
    one_s, two_s, identical = [], [], True
    try:
        # Warm the two workers (their first task imports the evaluation's modules): 200 scenarios,
        # so that each of the two tasks takes long enough for Ray to give them to two workers.
        t0 = time.perf_counter()
        evaluate_planner(planner, scenarios=200, seed=seed + 1, workers=2)
        warmup = time.perf_counter() - t0
        for _ in range(repeats):
            t0 = time.perf_counter()
            one = evaluate_planner(planner, scenarios=scenarios, seed=seed, workers=1)
            t1 = time.perf_counter()
            two = evaluate_planner(planner, scenarios=scenarios, seed=seed, workers=2)
            t2 = time.perf_counter()
            one_s.append(t1 - t0)
            two_s.append(t2 - t1)
            identical &= {k: v for k, v in one.items() if k not in drop} == {k: v for k, v in two.items()
                                                                             if k not in drop}
    finally:
        ray.shutdown()
    ratios = [a / b for a, b in zip(one_s, two_s, strict=True)]
    mid = int(np.argsort(ratios)[len(ratios) // 2])  # the pair whose speedup is the median
    speedup = ratios[mid]
    ratios = sorted(ratios)
    return {"planner": planner, "scenarios": scenarios, "seed": seed, "repeats": repeats,
            "one_worker_s": one_s[mid], "two_workers_s": two_s[mid],
            "one_worker_runs_s": one_s, "two_workers_runs_s": two_s, "speedups": ratios, "speedup": speedup,
            "speedup_text": f"{speedup:.3f} (runs {', '.join(f'{r:.3f}' for r in ratios)})", "identical": identical,
            "success_rate": one["success_rate"], "ray_start_s": start, "warmup_200_s": warmup}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="reduced size into benchmarks/results/quick/")
    ap.add_argument("--scenarios", type=int, default=2000, help="scenarios of the sharded evaluation")
    ap.add_argument("--planner", default="astar", help="classical planner of the sharded evaluation")
    ap.add_argument("--repeats", type=int, default=5, help="alternated 1-worker / 2-worker runs (median)")
    ap.add_argument("--skip-example", action="store_true", help="only the sharded evaluation")
    ap.add_argument("--skip-shard", action="store_true", help="only the README example (start-up overhead)")
    args = ap.parse_args()
    if args.quick:
        _results.use_quick()
        args.scenarios = min(args.scenarios, 200)
        args.repeats = 1
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")

    if not args.skip_example:
        spec = readme_example()
        if args.quick:
            spec = re.sub(r"scenarios: \d+", "scenarios: 5", spec)
        folder = Path(tempfile.mkdtemp(prefix="bench_sweep_"))
        try:
            first = run_cli_sweep(spec, folder)
            rerun = run_cli_sweep(spec, folder)  # every trial finished: resumed, Ray never starts
        finally:
            shutil.rmtree(folder, ignore_errors=True)
        rows = [{"run": "README example, first run", **{k: v for k, v in first.items() if k != "summary"}},
                {"run": "README example, rerun (all resumed)", **{k: v for k, v in rerun.items() if k != "summary"}}]
        _results.write(
            "sweep", "Sweep on a local Ray: start-up overhead and the README example", rows,
            [("run", "run"), ("trials", "trials"), ("ok", "ok"), ("resumed", "resumed"),
             ("command_wall_s", "whole command s"),
             ("ray_start_s", "ray.init s"), ("first_result_s", "first result s"),
             ("trial_wall_sum_s", "sum of trial walls s"), ("overhead_s", "overhead s")],
            notes="Targets: Ray start-up overhead <= 10 s (ray.init column; overhead = sweep wall minus the trials' "
                  "wall packed onto the cores), README example under 5 minutes (whole command column). The "
                  "machine is shared: see the load average above.",
            extra={"spec": spec, "summary": first["summary"], "targets": {"ray_start_s_max": 10.0,
                                                                          "readme_example_s_max": 300.0}})
    if args.skip_shard:
        return
    shard = shard_run(args.scenarios, args.planner, seed=0, repeats=args.repeats)
    _results.write(
        "sweep_shard", f"Sharded eval planner: {shard['scenarios']} scenarios, 2 Ray workers vs 1 process", [shard],
        [("planner", "planner"), ("scenarios", "scenarios"), ("one_worker_s", "1 worker s (median pair)"),
         ("two_workers_s", "2 workers s (median pair)"), ("speedup_text", "speedup (median of the runs)"),
         ("identical", "identical metrics"),
         ("success_rate", "success rate")],
        notes="Median of alternated runs (1 process, then 2 Ray workers), side by side in one run on one Ray "
              "(started before timing; its start is `ray_start_s` in the JSON, and the first, warming call of 200 "
              "scenarios on the 2 fresh workers, which import the evaluation's modules, is `warmup_200_s`). "
              "Identical: every metric equal except the measured latencies. Target: speedup >= 1.7.",
        extra={"targets": {"speedup_min": 1.7}})
    print(json.dumps({"shard": shard}, indent=1))


if __name__ == "__main__":
    main()
