"""Tracker benchmark: the actor, the tuned cascaded PID and the geometric controller side by
side on the same 800 test trajectories, seeds and dynamics; gusts; a user-supplied family;
36-dim vs extended state; MACs per decision; the dissertation's targets; Fig. 4.5 / 4.10.

Usage: python benchmarks/bench_tracker.py [--model artifacts/tracker.pt]
       [--basic-model runs/tracker_basic.pt] [--seed 0] [--trajectories 800] [--quick]
Writes benchmarks/results/tracker.{json,md}, tracker_paths.png (Fig. 4.5-like),
tracker_gusts.png (Fig. 4.10-like). --quick: 40 test trajectories (10 per shape) and 10
figure eights, written to benchmarks/results/quick/. The 36-dim row needs a basic-state
actor (`edgeflight train tracker --state basic --out runs/tracker_basic.pt`); without one it
is left out.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from train import eval_tracker as ev  # noqa: E402
from uav.metrics import TRACK_THRESHOLD, relative_change  # noqa: E402
from uav.references import SHAPES, from_positions, test_set  # noqa: E402
from uav.rollout import INITIAL_OFFSET, evaluate  # noqa: E402

import _results  # noqa: E402
from _results import write  # noqa: E402

METRIC_COLS = ("pos_err_l1", "vel_err_l1", "steady_pos_err_l1", "steady_vel_err_l1", "track_time", "power", "crashed")


def figure_eights(n: int, seed: int):
    """A family that is none of the four training shapes: smooth figure eights (1000 samples)."""
    rng = np.random.default_rng(seed)
    t = np.arange(1000) * 0.01
    u = np.clip(t / 3.0, 0, 1)
    a = u**3 * (10 - 15 * u + 6 * u**2)
    pd = []
    for _ in range(n):
        w, ax, ay, z0 = rng.uniform(0.4, 0.8), rng.uniform(1, 2.5), rng.uniform(0.5, 1.5), rng.uniform(-3, -1.5)
        c, s = np.cos(rng.uniform(0, 2 * np.pi)), np.sin(rng.uniform(0, 2 * np.pi))
        x, y = ax * a * np.sin(w * t), ay * a * np.sin(2 * w * t)
        pd.append(np.stack([c * x - s * y, s * x + c * y, z0 - 0.3 * a * np.sin(w * t)], axis=-1))
    return from_positions(t, np.stack(pd), shape="figure8")


def targets(res: dict, gust: dict) -> list[dict]:
    """The dissertation's targets, measured."""
    a, p, g = res["actor"]["mean"], res["pid"]["mean"], res["geometric"]["mean"]
    rows = []
    for key, want in (("pos_err_l1", 0.58), ("vel_err_l1", 0.80), ("track_time", 0.09), ("power", 0.21)):
        got = relative_change(a[key], p[key])
        rows.append({"target": f"actor vs PID: {key} at least {want:.0%} lower", "measured": f"{got:+.1%}",
                     "met": bool(got >= want)})
    for key in ("steady_pos_err_l1", "steady_vel_err_l1"):  # not a target: tracking once joined
        got = relative_change(a[key], p[key])
        rows.append({"target": f"(extra) actor vs PID: {key} lower", "measured": f"{got:+.1%}", "met": bool(got > 0)})
    ratio = a["pos_err_l1"] / g["pos_err_l1"]
    rows.append({"target": "actor pos_err_l1 within 1.2x of geometric", "measured": f"{ratio:.3f}x",
                 "met": bool(ratio <= 1.2)})
    for size in ("small", "large"):
        ga, gg = gust[size]["actor"]["mean"], gust[size]["geometric"]["mean"]
        for key in ("peak_deviation", "recovery_time"):
            rows.append({"target": f"{size} gust: actor {key} below geometric",
                         "measured": f"{ga[key]:.4f} vs {gg[key]:.4f}", "met": bool(ga[key] < gg[key])})
    return rows


def plot_paths(flights: dict, refs, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(15, 4.2))
    for i, shape in enumerate(SHAPES):
        k = int(np.flatnonzero(refs.shape == shape)[0])
        ax = fig.add_subplot(1, 4, i + 1, projection="3d")
        ax.plot(*refs.pos[k].T, "k--", lw=1.2, label="desired")
        for name, style in (("actor", "C0"), ("pid", "C1"), ("geometric", "C2")):
            ax.plot(*flights[name].positions[k].T, style, lw=0.9, label=name)
        ax.set_title(shape)
        lo, hi = refs.pos[k].min(axis=0) - 0.6, refs.pos[k].max(axis=0) + 0.6  # equal scale on all axes
        half = (hi - lo).max() / 2
        for setter, mid in zip((ax.set_xlim, ax.set_ylim), (lo + hi)[:2] / 2):
            setter(mid - half, mid + half)
        mid = (lo[2] + hi[2]) / 2
        ax.set_zlim(mid + half, mid - half)  # z down: show altitude upwards
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_zlabel("z [m] (down)")
        if i == 0:
            ax.legend(fontsize=7)
    fig.suptitle("Desired vs achieved paths, one test trajectory per shape (cf. Fig. 4.5); start 0.5 m off")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_gusts(gust_flights: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    for ax, size in zip(axes, ("small", "large")):
        for name, style in (("actor", "C0"), ("pid", "C1"), ("geometric", "C2")):
            f = gust_flights[size][name]
            win = np.arange(-50, 300)
            idx = f.gust_onset[:, None] + win[None, :]
            ok = (idx.max(axis=1) < f.distance.shape[1]) & ~f.crashed
            d = np.take_along_axis(f.distance[ok], idx[ok], axis=1)
            ax.plot(win * f.dt, d.mean(axis=0), style, label=f"{name} (mean of {ok.sum()})")
            ax.fill_between(win * f.dt, np.percentile(d, 10, axis=0), np.percentile(d, 90, axis=0), color=style,
                            alpha=0.15)
        ax.axvspan(0, 0.05, color="grey", alpha=0.3, label="gust (5 steps)")
        ax.set(title=f"{size} gust", xlabel="time since gust onset [s]", ylabel="|p - p_d| [m]")
        ax.legend(fontsize=8)
    fig.suptitle("Distance to the reference around a gust, 10-90 % band (cf. Fig. 4.10)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--model", default="artifacts/tracker.pt")
    ap.add_argument("--basic-model", default="runs/tracker_basic.pt", help="36-dim actor to compare (if present)")
    ap.add_argument("--extended-model", default=None, help="extended actor if --model is not it")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--trajectories", type=int, default=800)
    ap.add_argument("--quick", action="store_true", help="40 trajectories, 10 figure eights, into results/quick/")
    args = ap.parse_args()
    if args.quick:
        _results.use_quick()
        args.trajectories = 40
    import torch

    from train.checkpoint import load_checkpoint

    torch.set_num_threads(1)
    full = test_set(args.seed)
    per = args.trajectories // 4
    refs = full[np.concatenate([np.flatnonzero(full.shape == s)[:per] for s in SHAPES])]
    ctrls = {"actor": ev.make_controller(model=args.model), "pid": ev.make_controller("pid"),
             "geometric": ev.make_controller("geometric")}
    res, flights, wall = {}, {}, {}
    for name, c in ctrls.items():
        t0 = time.time()
        res[name], flights[name] = evaluate(c, refs, seed=args.seed, record=True)
        wall[name] = time.time() - t0
        print(f"{name}: {res[name]['mean']}", file=sys.stderr)
    gust, gust_flights = {}, {}
    for size in ("small", "large"):
        gust[size], gust_flights[size] = {}, {}
        for name, c in ctrls.items():
            gust[size][name], gust_flights[size][name] = evaluate(c, refs, seed=args.seed, gust=size)
            print(f"{size} gust {name}: {gust[size][name]['mean']}", file=sys.stderr)
    eights = figure_eights(10 if args.quick else 100, args.seed + 99)
    user = {name: evaluate(c, eights, seed=args.seed)[0]["mean"] for name, c in ctrls.items()}
    variants = {}
    for label, path in (("extended", args.extended_model or args.model), ("basic", args.basic_model)):
        if path and Path(path).is_file():
            c = ev.make_controller(model=path)
            variants[label] = {"model": path, "input_dim": load_checkpoint(path)["config"]["input_dim"],
                               **evaluate(c, refs, seed=args.seed)[0]["mean"]}
            print(f"variant {label}: {variants[label]}", file=sys.stderr)
    cfg = load_checkpoint(args.model)["config"]
    actor = ctrls["actor"]
    obs = np.zeros((1, actor.observation.size))
    t0 = time.perf_counter()
    for _ in range(2000):
        actor.policy(obs)
    per_decision_us = (time.perf_counter() - t0) / 2000 * 1e6

    rows = []
    for name in ctrls:
        for shape, row in res[name].items():
            rows.append({"controller": name, "shape": shape, **{k: row[k] for k in METRIC_COLS}})
    tg = targets(res, gust)
    gust_lines = ["| gust | controller | peak deviation [m] | recovery time [s] | recovered | pos_err_l1 [m] |",
                  "|---|---|---|---|---|---|"]
    for size in ("small", "large"):
        for name in ctrls:
            m = gust[size][name]["mean"]
            gust_lines.append(f"| {size} | {name} | {m['peak_deviation']:.4f} | {m['recovery_time']:.3f} | "
                              f"{m['recovered']:.3f} | {m['pos_err_l1']:.4f} |")
    target_lines = ["| target | measured | met |", "|---|---|---|"] + [
        f"| {r['target']} | {r['measured']} | {'yes' if r['met'] else 'no'} |" for r in tg]
    var_lines = ["| state | input dim | pos_err_l1 [m] | vel_err_l1 [m/s] | track_time [s] | power [W] | crashed |",
                 "|---|---|---|---|---|---|---|"] + [
        f"| {k} | {v['input_dim']} | {v['pos_err_l1']:.4f} | {v['vel_err_l1']:.4f} | {v['track_time']:.3f} | "
        f"{v['power']:.1f} | {v['crashed']:.3f} |" for k, v in variants.items()]
    user_lines = ["| controller | pos_err_l1 [m] | vel_err_l1 [m/s] | track_time [s] | power [W] | crashed |",
                  "|---|---|---|---|---|---|"] + [
        f"| {k} | {v['pos_err_l1']:.4f} | {v['vel_err_l1']:.4f} | {v['track_time']:.3f} | {v['power']:.1f} | "
        f"{v['crashed']:.3f} |" for k, v in user.items()]
    notes = f"""
Protocol: {len(refs)} test trajectories (`uav.references.test_set({args.seed})`, {per} per shape, 10 s at
100 Hz), each flight starting at rest {INITIAL_OFFSET} m from p_d(0) (seeded direction), RKMK4
dynamics, the same seeds for every controller. pos/vel errors are time means of L1 norms; track_time is
the time until |p - p_d| stays below {TRACK_THRESHOLD} m; power is momentum-theory rotor power
(`uav.power`). Actor: `{args.model}`, {cfg['input_dim']}-dim input, {cfg['macs_per_decision']:,} MACs
per decision (weights; {sum(l['out'] for l in cfg['layers'])} bias adds), {per_decision_us:.0f} us per
decision in torch on one core (batch 1).

Gusts (`uav.disturbances.GustSchedule`, 10 N / 40 N horizontal for 5 steps, onset after 3 s):

{chr(10).join(gust_lines)}

Targets of the dissertation (actor vs PID and geometric on the means above; "measured" for the PID
rows is the fraction by which the actor's value is lower than the PID's, negative = higher):

{chr(10).join(target_lines)}

State variants (the 36-dim state of §4.2.1 has no body rate):

{chr(10).join(var_lines)}

Generalization: {eights.pos.shape[0]} random figure eights (not a training shape) given as positions only
(`uav.references.from_positions`, what `--reference-file` does):

{chr(10).join(user_lines)}

Plots: tracker_paths.png (cf. Fig. 4.5), tracker_gusts.png (cf. Fig. 4.10).
"""
    write("tracker", "Trajectory tracker: actor vs cascaded PID vs geometric (per shape and mean)", rows,
          [("controller", "controller"), ("shape", "shape"), ("pos_err_l1", "pos_err_l1 [m]"),
           ("vel_err_l1", "vel_err_l1 [m/s]"), ("steady_pos_err_l1", "from 3 s: pos [m]"),
           ("steady_vel_err_l1", "from 3 s: vel [m/s]"), ("track_time", "track_time [s]"), ("power", "power [W]"),
           ("crashed", "crashed")], notes=notes,
          extra={"nominal": res, "gusts": gust, "targets": tg, "state_variants": variants, "figure_eights": user,
                 "macs_per_decision": cfg["macs_per_decision"], "actor_us_per_decision": per_decision_us,
                 "model": args.model, "seed": args.seed, "eval_wall_s": wall})
    out = _results.results_dir()
    plot_paths(flights, refs, out / "tracker_paths.png")
    plot_gusts(gust_flights, out / "tracker_gusts.png")
    print((out / "tracker.md").read_text())


if __name__ == "__main__":
    main()
