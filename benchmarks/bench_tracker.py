"""Tracker benchmark: the torque actor, the CTBR (rates) actor, the tuned cascaded PID, the
geometric controller and its CTBR form side by side on the same test trajectories, seeds and
vehicles, nominal and under realistic conditions; the dissertation's protocol row (four shapes,
36-dim and extended state); int16 closed loop vs float; a user-supplied family; Fig. 4.5 / 4.10.

Usage: python benchmarks/bench_tracker.py [--model artifacts/tracker.pt]
       [--rates-model artifacts/tracker_rates.pt] [--basic-model runs/tracker_basic.pt]
       [--seed 0] [--trajectories 800] [--quick] [--no-cache]
       python benchmarks/bench_tracker.py --diagnose [NAME=CKPT ...]   (validation diagnosis only)
Writes benchmarks/results/tracker.{json,md}, tracker_paths.png (Fig. 4.5-like) and
tracker_gusts.png (Fig. 4.10-like). Condition sets: nominal (the §4.3 protocol) and robust
(`--mismatch 0.2 --noise --gust large`: per-flight mass/inertia factors in [0.8, 1.2], 20-50 ms
motor lag, one-step delay, the SITL's estimator noise, a 40 N gust). --quick: 40 trajectories,
into benchmarks/results/quick/. The model-based controllers' results are cached in
runs/bench_cache, keyed by the protocol and a hash of the uav sources that fly them
(--no-cache recomputes). The 36-dim row needs a basic-state actor (left out without one).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from train import eval_tracker as ev  # noqa: E402
from train.tracker_presets import SHAPED_TEACHER  # noqa: E402
from uav.metrics import TRACK_THRESHOLD  # noqa: E402
from uav.mismatch import Conditions  # noqa: E402
from uav.references import SHAPES, from_positions, test_set  # noqa: E402
from uav.rollout import INITIAL_OFFSET, evaluate  # noqa: E402

import _results  # noqa: E402
from _results import write  # noqa: E402

METRIC_COLS = ("pos_err_l1", "vel_err_l1", "steady_pos_err_l1", "steady_vel_err_l1", "track_time", "power", "crashed",
               "yaw_err")
CONDITIONS = {"nominal": Conditions(), "robust": Conditions(mismatch=0.2, noise=True, gust="large"),
              "small_gust": Conditions(gust="small"), "large_gust": Conditions(gust="large")}
BASELINES = ("pid", "geometric", "geometric-rates")
FLIGHT_SOURCES = ("rollout", "mismatch", "sensor_noise", "controllers", "ctbr", "dynamics", "rate_control",
                  "references", "metrics", "disturbances", "power", "so3")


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


def targets(res: dict) -> list[dict]:
    """The issue's and the dissertation's targets, measured (res[condition][controller] = summary)."""
    rows = []
    nom, rob = res["nominal"], res["robust"]

    def best(cond, key):
        return min(cond["pid"]["mean"][key], cond["geometric"]["mean"][key])

    a = nom["actor"]["mean"]
    p = nom["pid"]["mean"]
    rows.append({"target": "nominal: actor pos_err_l1 <= 1.0x the better of PID and geometric",
                 "measured": f"{a['pos_err_l1'] / best(nom, 'pos_err_l1'):.3f}x",
                 "met": bool(a["pos_err_l1"] <= best(nom, "pos_err_l1"))})
    rows.append({"target": "nominal: actor track_time <= PID's", "measured": f"{a['track_time']:.3f} vs "
                 f"{p['track_time']:.3f} s", "met": bool(a["track_time"] <= p["track_time"])})
    rows.append({"target": "nominal: actor power <= 0.9x PID", "measured": f"{a['power'] / p['power']:.3f}x",
                 "met": bool(a["power"] <= 0.9 * p["power"])})
    r = rob["actor"]["mean"]
    rows.append({"target": "robust: actor pos_err_l1 <= 0.8x the better of PID and geometric",
                 "measured": f"{r['pos_err_l1'] / best(rob, 'pos_err_l1'):.3f}x",
                 "met": bool(r["pos_err_l1"] <= 0.8 * best(rob, "pos_err_l1"))})
    fewest = min(rob["pid"]["mean"]["crashed"], rob["geometric"]["mean"]["crashed"])
    rows.append({"target": "robust: actor crashes no more than PID's or geometric's",
                 "measured": f"{r['crashed']:.3f} vs {fewest:.3f}", "met": bool(r["crashed"] <= fewest)})
    rows.append({"target": "robust: actor power <= PID", "measured": f"{r['power']:.0f} vs "
                 f"{rob['pid']['mean']['power']:.0f} W", "met": bool(r["power"] <= rob["pid"]["mean"]["power"])})
    if "actor-rates" in nom:
        for cond_name, cond in (("nominal", nom), ("robust", rob)):
            ar, gr = cond["actor-rates"]["mean"], cond["geometric-rates"]["mean"]
            rows.append({"target": f"(extra) {cond_name}: rates actor pos_err_l1 vs its teacher geometric-rates",
                         "measured": f"{ar['pos_err_l1']:.4f} vs {gr['pos_err_l1']:.4f}",
                         "met": bool(ar["pos_err_l1"] <= gr["pos_err_l1"])})
    for key, want in (("pos_err_l1", 0.58), ("vel_err_l1", 0.80), ("track_time", 0.09), ("power", 0.21)):
        got = (p[key] - a[key]) / p[key]
        rows.append({"target": f"(dissertation) nominal: actor {key} at least {want:.0%} below PID",
                     "measured": f"{got:+.1%}", "met": bool(got >= want)})
    return rows


def source_hash() -> str:
    """Hash of the uav modules that fly and score a controller (the baseline cache key)."""
    h = hashlib.sha256()
    for name in FLIGHT_SOURCES:
        h.update((ROOT / "uav" / f"{name}.py").read_bytes())
    return h.hexdigest()[:16]


def cached_evaluate(name: str, ctrl, refs, seed: int, cond_name: str, use_cache: bool, record: bool = False,
                    model: str | None = None, tag: str = ""):
    """evaluate() through the cache (summaries only; flights recomputed when `record` asks for
    traces); an actor's key includes its checkpoint file's hash, a tuned controller's its `tag`."""
    tag = hashlib.sha256(Path(model).read_bytes()).hexdigest()[:12] if model else tag
    key = f"{name}{tag}_{cond_name}_{seed}_{len(refs)}_{source_hash()}"
    path = ROOT / "runs" / "bench_cache" / f"tracker_{key}.json"
    if use_cache and not record and path.is_file():
        return json.loads(path.read_text()), None
    summary, flight = evaluate(ctrl, refs, seed=seed, conditions=CONDITIONS[cond_name], record=record)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(summary, default=float))
    return summary, flight


def teacher_controller(model: str):
    """The geometric law with the gains the actor's training labelled with (`expert_gains` of its
    training config; None when it used Lee's) and a cache tag for those gains."""
    from train.checkpoint import load_checkpoint
    from train.td3 import TrackerConfig, expert_controller

    gains = tuple(load_checkpoint(model).get("meta", {}).get("config", {}).get("expert_gains") or ())
    if not gains:
        return None, ""
    ctrl = expert_controller(TrackerConfig(expert_gains=gains), ev.make_controller(name="geometric").params)
    ctrl.name = "geometric-teacher"
    key = json.dumps(gains).encode() + (ROOT / "uav" / "joining.py").read_bytes()  # the scheduled law's source too
    return ctrl, hashlib.sha256(key).hexdigest()[:12]


def int16_closed_loop(ckpt: str, bundle: str, refs, seed: int) -> dict:
    """The actor in float32 torch and as its int16 bundle (golden integer model), same flights."""
    from export.golden import GoldenModel
    from train.checkpoint import load_checkpoint
    from train.td3 import build_actor, policy_function
    from uav.controllers import PolicyController, TrackerObservation

    data = load_checkpoint(ckpt, kind="tracker_actor")
    cfg = data["config"]
    model = GoldenModel.load(bundle)
    out = {"model": ckpt, "bundle": bundle, "flights": len(refs)}
    for label, policy in (("float", policy_function(build_actor(cfg, data["state_dict"]))),
                          ("int16", lambda obs: model.predict_raw({"state": obs})["action"])):
        ctrl = PolicyController(policy, TrackerObservation(extended=cfg["input"]["extended"], dt=cfg["input"]["dt"]),
                                action=cfg.get("action", "torque"))
        m = evaluate(ctrl, refs, seed=seed)[0]["mean"]
        out[label] = {k: m[k] for k in ("pos_err_l1", "vel_err_l1", "track_time", "power", "crashed")}
    out["pos_err_rel_diff"] = abs(out["int16"]["pos_err_l1"] - out["float"]["pos_err_l1"]) / out["float"]["pos_err_l1"]
    out["within_1pct"] = bool(out["pos_err_rel_diff"] <= 0.01)
    return out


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


PHASES = (("0-1 s", 0, 100), ("1-3 s", 100, 300), ("3-10 s", 300, None))
"""Phases of a validation flight: joining the trajectory, settling, steady state (control steps)."""
GAIN_VARIANTS = (("geometric, Lee's gains", {}),
                 ("geometric, stiffer position (k_x 36 m, k_v 9 m, feedback <= 1.5 g)",
                  {"kx": 36.0, "kv": 9.0, "max_feedback_acc": 1.5 * 9.81}),
                 ("geometric, softer attitude (k_R 4.4)", {"kr": 4.4}),
                 ("geometric, more attitude damping (k_W 5.0)", {"kw": 5.0}),
                 ("geometric, the polish teacher (k_x 25 m, k_v 7 m, k_R 6)", {"kx": 25.0, "kv": 7.0, "kr": 6.0}),
                 ("geometric, polish teacher with stiffer attitude (k_R 12)", {"kx": 25.0, "kv": 7.0, "kr": 12.0}),
                 ("geometric, the joining teacher (polish teacher, k_R 6 -> 15 from 0.3 to 0.5 m away)",
                  {"kx": 25.0, "kv": 7.0, "kr": 6.0, "kr_far": 15.0, "near": 0.3, "far": 0.5}),
                 ("geometric, the joining teacher with a soft yaw axis (k_R 0.05, k_W 0.127, no feed-forward)",
                  {"vector": (25, 7, 6, 2.54, 0.8, 15, 0.3, 0.5, 25, 7, 1e6, 0.8, 0.05, 0.127)}),
                 ("geometric, the shaped teacher (uav.joining.ShapedJoining, SHAPED_TEACHER)",
                  {"vector": SHAPED_TEACHER}))
"""Gain variants of the geometric law flown in the diagnosis (k_x, k_v per unit mass; with kr_far:
`uav.joining.JoiningGeometric`, k_R scheduled on the distance to the reference; "vector": a teacher
gain vector of `uav.joining.joining_teacher`, 14 numbers for `ShapedJoining`)."""


class _PowerParts:
    """Accumulates, per control step, the rotor power of the command's thrust alone, of thrust +
    roll/pitch torque and of the whole command (`uav.power.rotor_power`): where the power goes."""

    def __init__(self):
        self.sums, self.n = np.zeros(3), 0

    def add(self, f, tau, params):
        from uav.power import rotor_power

        f = np.clip(f, params.thrust_min, params.thrust_max)
        parts = (np.zeros_like(tau), tau * np.array([1.0, 1.0, 0.0]), tau)
        self.sums += [rotor_power(f, t, params).mean() for t in parts]
        self.n += 1


class _TeacherGap:
    """Wraps a controller; from 3 s on, accumulates |command - Lee's geometric command| on the
    states it is flown on (thrust [N], roll/pitch torque [N m]): the copy's output precision."""

    def __init__(self, ctrl):
        from uav.controllers import GeometricController

        self.ctrl, self.lee = ctrl, GeometricController(ctrl.params)
        self.params, self.dt, self.name = ctrl.params, ctrl.dt, ctrl.name
        self.sums, self.n = np.zeros(2), 0
        self.power = _PowerParts()

    def reset(self, batch: int) -> None:
        self.ctrl.reset(batch)
        self.lee.reset(batch)

    def update(self, t, state, ref):
        f, tau = self.ctrl.update(t, state, ref)
        fl, taul = self.lee.update(t, state, ref)
        self.power.add(f, tau, self.params)
        if t >= 3.0 - 1e-9:
            self.sums += [np.abs(f - fl).mean(), np.abs(tau[:, :2] - taul[:, :2]).mean()]
            self.n += 1
        return f, tau


def diagnose(models: dict, seed: int) -> None:
    """Where the errors come from, on the validation references of training (never the test set):
    per-phase position error and per-axis steady-state error, nominal and robust, for PID, the
    geometric law (with gain variants) and the given actors. Writes tracker_diagnosis.{json,md}."""
    from dataclasses import replace

    from train.tracker_validation import ROBUST, split_references
    from uav.controllers import CascadedPID, GeometricController, PIDGains
    from uav.joining import JoiningGeometric, joining_teacher
    from uav.metrics import flight_metrics
    from uav.rollout import fly

    _, val = split_references(seed, 8)
    seed_val = seed + 12345  # the training run's validation flights
    mass = ev.make_controller(name="geometric").params.mass
    ctrls = {"pid": ev.make_controller(name="pid")}
    tuned = PIDGains()  # the PID with its yaw gains (att_p, rate_p) at a quarter: what a soft heading saves it
    ctrls["pid, yaw gains x 0.25"] = CascadedPID(gains=replace(tuned, att_p=(tuned.att_p[0], tuned.att_p[1] / 4),
                                                                 rate_p=(tuned.rate_p[0], tuned.rate_p[1] / 4)))
    for label, gains in GAIN_VARIANTS:
        if "vector" in gains:
            ctrls[label] = joining_teacher(ctrls["pid"].params, gains["vector"])
            continue
        g = {k: v * mass if k in ("kx", "kv") else v for k, v in gains.items()}
        ctrls[label] = (JoiningGeometric if "kr_far" in g else GeometricController)(**g)
    ctrls.update({name: ev.make_controller(model=path) for name, path in models.items()})
    rows = []
    for cond_name, cond in (("nominal", None), ("robust", ROBUST)):
        for name, c in ctrls.items():
            gap = _TeacherGap(c) if cond is None else None
            f = fly(gap or c, val, seed=seed_val, conditions=cond, record=True)
            ok = ~f.crashed
            e = np.abs(f.positions[ok, 300:] - val.pos[ok, 300:]).mean(axis=(0, 1))
            row = {"conditions": cond_name, "controller": name, "flights": len(val), "crashed": float(f.crashed.mean()),
                   "pos_err_l1": float(f.pos_err_l1[ok].mean())}
            row |= {f"pos_err_l1 {label}": float(f.pos_err_l1[ok, a:b].mean()) for label, a, b in PHASES}
            row |= {f"steady |e_{ax}|": float(v) for ax, v in zip("xyz", e)}
            m = flight_metrics(f)
            row |= {"track_time": float(np.nanmean(m["track_time"])),
                    "yaw_err_deg": float(np.degrees(np.nanmean(m["yaw_err"])))}
            if gap is not None:
                row |= dict(zip(("steady thrust gap", "steady torque gap"), map(float, gap.sums / gap.n)))
                row |= dict(zip(("power thrust", "power xy", "power"), map(float, gap.power.sums / gap.power.n)))
            rows.append(row)
            print(f"diagnosis {cond_name} {name}: {row}", file=sys.stderr, flush=True)
    cols = [("conditions", "conditions"), ("controller", "controller"), ("pos_err_l1", "pos_err_l1 [m]")]
    cols += [(f"pos_err_l1 {label}", f"{label} [m]") for label, _, _ in PHASES]
    cols += [(f"steady |e_{ax}|", f"3-10 s |e_{ax}| [m]") for ax in "xyz"] + [("crashed", "crashed")]
    cols += [("steady thrust gap", "3-10 s thrust gap to Lee [N]"), ("steady torque gap", "torque_xy gap [N m]")]
    cols += [("track_time", "track_time [s]"), ("yaw_err_deg", "yaw err [deg]"), ("power", "power [W]"),
             ("power thrust", "power of the thrust alone [W]"), ("power xy", "+ roll/pitch torque [W]")]
    notes = f"""
Validation references: the last 8 per shape of `uav.references.training_set({seed})` (the ones the
training run holds out; never the test set), flown with the evaluation protocol (seed {seed_val}).
pos_err_l1 per phase: time mean of |p - p_d|_1 over 0-1 s (joining the trajectory from rest, 0.5 m
away), 1-3 s (settling) and 3-10 s (steady state); |e_x| etc.: per-axis mean |p - p_d| (world frame)
over 3-10 s; thrust / torque_xy gap (nominal only): mean |difference| over 3-10 s between the command
flown and what Lee's geometric controller commands on the same states (thrust; roll and pitch torque),
i.e. how precisely a copy of that teacher reproduces it where the errors are small; power (nominal
only): the mean rotor power of the command flown (`uav.power`), of its thrust alone and of its thrust
with the roll/pitch torque (the rest is the yaw torque's share); yaw err: time mean of |psi - psi_d|.
robust = {ROBUST.label()}. Gains per unit mass (k_x = 16 m etc.); the geometric rows with
other gains are diagnosis only: the comparison tables use Lee's gains.
Models: {", ".join(f"{k} = `{v}`" for k, v in models.items())}.
"""
    write("tracker_diagnosis", "Tracker diagnosis on validation references: error by flight phase and axis",
          rows, cols, notes=notes, extra={"models": models, "seed": seed, "gain_variants": dict(GAIN_VARIANTS)})
    print((_results.results_dir() / "tracker_diagnosis.md").read_text())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--model", default="artifacts/tracker.pt")
    ap.add_argument("--rates-model", default="artifacts/tracker_rates.pt", help="CTBR actor (if present)")
    ap.add_argument("--basic-model", default="runs/tracker_basic.pt", help="36-dim actor to compare (if present)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--trajectories", type=int, default=800)
    ap.add_argument("--quick", action="store_true", help="40 trajectories, 10 figure eights, into results/quick/")
    ap.add_argument("--no-cache", action="store_true", help="recompute the model-based controllers too")
    ap.add_argument("--fill", default=None, help="only fill the cache for this controller (pid, geometric, "
                                                 "geometric-rates, actor, actor-rates) and stop: parallel runs")
    ap.add_argument("--fill-conditions", default=",".join(CONDITIONS), help="with --fill: these condition sets")
    ap.add_argument("--diagnose", nargs="*", metavar="NAME=CKPT", default=None,
                    help="only the validation diagnosis (tracker_diagnosis.*) of these actors (default: --model)")
    args = ap.parse_args()
    if args.diagnose is not None:
        import torch

        torch.set_num_threads(1)
        pairs = [a.split("=", 1) for a in args.diagnose] or [["actor", args.model]]
        diagnose({k: v for k, v in pairs}, args.seed)
        return
    if args.quick:
        _results.use_quick()
        args.trajectories = 40
    import torch

    from train.checkpoint import load_checkpoint

    torch.set_num_threads(1)
    full = test_set(args.seed)
    per = args.trajectories // 4
    refs = full[np.concatenate([np.flatnonzero(full.shape == s)[:per] for s in SHAPES])]
    few = full[np.concatenate([np.flatnonzero(full.shape == s)[:max(1, min(per, 10))] for s in SHAPES])]
    # gust-only condition sets fly a quarter of the trajectories (the gust figures need no more)
    gust_refs = full[np.concatenate([np.flatnonzero(full.shape == s)[:max(1, per // 4)] for s in SHAPES])]
    use_cache = not args.no_cache
    ctrls = {name: ev.make_controller(name=name) for name in BASELINES if args.fill in (None, name)}
    models = {"actor": args.model}
    if args.rates_model and Path(args.rates_model).is_file():
        models["actor-rates"] = args.rates_model
    models = {k: v for k, v in models.items() if args.fill in (None, k)}
    ctrls = {**{k: ev.make_controller(model=v) for k, v in models.items()}, **ctrls}
    teacher, teacher_tag = teacher_controller(args.model)
    if teacher is not None and args.fill in (None, "geometric-teacher"):
        ctrls["geometric-teacher"] = teacher
    res, wall = {}, {}
    for cond_name in CONDITIONS:
        if args.fill and cond_name not in args.fill_conditions.split(","):
            continue
        res[cond_name] = {}
        cond_refs = gust_refs if cond_name.endswith("_gust") else refs
        for name, c in ctrls.items():
            t0 = time.time()
            res[cond_name][name], _ = cached_evaluate(name, c, cond_refs, args.seed, cond_name, use_cache,
                                                      model=models.get(name),
                                                      tag=teacher_tag if name == "geometric-teacher" else "")
            wall[f"{cond_name}/{name}"] = time.time() - t0
            print(f"{cond_name} {name}: {res[cond_name][name]['mean']}", file=sys.stderr, flush=True)
    if args.fill:
        return
    # figures from a subset (10 per shape): paths (cf. Fig. 4.5) and gust responses (cf. Fig. 4.10)
    shown = ("actor", "pid", "geometric")
    paths = {n: evaluate(ctrls[n], few, seed=args.seed, record=True)[1] for n in shown}
    gust_flights = {size: {n: evaluate(ctrls[n], few, seed=args.seed, conditions=CONDITIONS[f"{size}_gust"])[1]
                           for n in shown} for size in ("small", "large")}
    eights = figure_eights(10 if args.quick else 40, args.seed + 99)
    user = {n: evaluate(ctrls[n], eights, seed=args.seed)[0]["mean"] for n in ctrls}
    variants = {}
    for label, path in (("extended", args.model), ("basic", args.basic_model)):
        if path and Path(path).is_file():
            c = ev.make_controller(model=path)
            summary = res["nominal"]["actor"] if path == args.model else evaluate(c, refs, seed=args.seed)[0]
            variants[label] = {"model": path, "input_dim": load_checkpoint(path)["config"]["input_dim"],
                               "per_shape": summary}
    closed = {}
    cl_refs = full[np.concatenate([np.flatnonzero(full.shape == s)[:min(per, 25)] for s in SHAPES])]
    for label, path in (("actor", args.model), ("actor-rates", args.rates_model)):
        bundle = Path(path).with_suffix(".ef16") if path else None
        if bundle is not None and bundle.is_file() and Path(path).is_file():
            closed[label] = int16_closed_loop(path, str(bundle), cl_refs, args.seed)
            print(f"int16 {label}: {closed[label]}", file=sys.stderr)
    cfg = load_checkpoint(args.model)["config"]
    training = {}
    for label, path in (("actor", args.model), ("actor-rates", args.rates_model)):
        if path and Path(path).is_file():
            meta = load_checkpoint(path).get("meta", {})
            training[label] = {k: meta.get(k) for k in ("config", "validation_best", "validation_pretrained",
                                                        "trained_for_s")}
    actor = ctrls["actor"]
    obs = np.zeros((1, actor.observation.size))
    t0 = time.perf_counter()
    for _ in range(2000):
        actor.policy(obs)
    per_decision_us = (time.perf_counter() - t0) / 2000 * 1e6

    rows = []
    for cond_name in ("nominal", "robust"):
        for name in ctrls:
            for shape, row in res[cond_name][name].items():
                rows.append({"conditions": cond_name, "controller": name, "shape": shape,
                             **{k: row[k] for k in METRIC_COLS}, "yaw_err_deg": np.degrees(row["yaw_err"])})
    tg = targets(res)
    gust_lines = ["| gust | controller | peak deviation [m] | recovery time [s] | recovered | pos_err_l1 [m] "
                  "| crashed |",
                  "|---|---|---|---|---|---|---|"]
    for size in ("small", "large"):
        for name in ctrls:
            m = res[f"{size}_gust"][name]["mean"]
            gust_lines.append(f"| {size} | {name} | {m['peak_deviation']:.4f} | {m['recovery_time']:.3f} | "
                              f"{m['recovered']:.3f} | {m['pos_err_l1']:.4f} | {m['crashed']:.3f} |")
    target_lines = ["| target | measured | met |", "|---|---|---|"] + [
        f"| {r['target']} | {r['measured']} | {'yes' if r['met'] else 'no'} |" for r in tg]
    var_lines = ["| state | input dim | shape | pos_err_l1 [m] | vel_err_l1 [m/s] | track_time [s] | power [W] "
                 "| crashed |",
                 "|---|---|---|---|---|---|---|---|"]
    for k, v in variants.items():
        for shape in (*SHAPES, "mean"):
            m = v["per_shape"][shape]
            var_lines.append(f"| {k} | {v['input_dim']} | {shape} | {m['pos_err_l1']:.4f} | {m['vel_err_l1']:.4f} | "
                             f"{m['track_time']:.3f} | {m['power']:.1f} | {m['crashed']:.3f} |")
    user_lines = ["| controller | pos_err_l1 [m] | vel_err_l1 [m/s] | track_time [s] | power [W] | crashed |",
                  "|---|---|---|---|---|---|"] + [
        f"| {k} | {v['pos_err_l1']:.4f} | {v['vel_err_l1']:.4f} | {v['track_time']:.3f} | {v['power']:.1f} | "
        f"{v['crashed']:.3f} |" for k, v in user.items()]
    cl_lines = ["| actor | flights | float pos_err_l1 [m] | int16 pos_err_l1 [m] | relative difference | within 1 % |",
                "|---|---|---|---|---|---|"] + [
        f"| {k} | {v['flights']} | {v['float']['pos_err_l1']:.5f} | {v['int16']['pos_err_l1']:.5f} | "
        f"{v['pos_err_rel_diff']:.2%} | {'yes' if v['within_1pct'] else 'no'} |" for k, v in closed.items()]
    teacher_note = ""
    if "geometric-teacher" in ctrls:
        t = ctrls["geometric-teacher"]
        m = t.params.mass
        schedule = (f", k_R {t.kr:g} -> {t.kr_far:g} from {t.near:g} to {t.far:g} m away" if hasattr(t, "kr_far")
                    else "")
        if hasattr(t, "sqrt_acc"):  # uav.joining.ShapedJoining
            schedule += (f", position loop -> k_x {t.kx_far / m:g} m, k_v {t.kv_far / m:g} m there with a square-root"
                         f" profile of {t.sqrt_acc:g} m/s^2, vertical feedback <= {t.max_vertical_fb / 9.81:g} g, yaw"
                         f" k_R {t.kr_yaw:g}, k_W {t.kw_yaw:g} without feed-forward")
        teacher_note = (f" geometric-teacher: the geometric law with the gains the actor was last trained to"
                        f" imitate (k_x {t.kx / m:g} m, k_v {t.kv / m:g} m, k_R {t.kr:g}, k_W {t.kw:g}, feedback <="
                        f" {t.max_feedback_acc / 9.81:g} g{schedule}), chosen on validation flights; not a baseline"
                        f" of the targets, which use Lee's gains.")
    notes = f"""
Protocol: {len(refs)} test trajectories (`uav.references.test_set({args.seed})`, {per} per shape, 10 s at
100 Hz), each flight starting at rest {INITIAL_OFFSET} m from p_d(0) (seeded direction), RKMK4
dynamics, the same seeds (start offsets, vehicles, noise, gusts) for every controller. pos/vel errors
are time means of L1 norms; track_time is the time until |p - p_d| stays below {TRACK_THRESHOLD} m;
power is momentum-theory rotor power of the applied command (`uav.power`); crashed is the fraction of
flights that crashed (left out of the other means); yaw err is the time mean of |psi - psi_d| (the heading,
which no other column sees). Conditions: nominal = the §4.3 protocol; robust =
`--mismatch 0.2 --noise --gust large` ({CONDITIONS['robust'].label()}). actor: `{args.model}`
({cfg['input_dim']}-dim input, thrust + torques, {cfg['macs_per_decision']:,} MACs per decision,
{per_decision_us:.0f} us per decision in torch on one core); actor-rates: `{args.rates_model}` (thrust +
body rates through the PX4 rate loop); geometric-rates: the geometric controller's CTBR form through the
same rate loop (the rates actor's teacher).{teacher_note}

Targets (the issue's, then the dissertation's, measured on the means above):

{chr(10).join(target_lines)}

Gusts alone (`uav.disturbances.GustSchedule`, 10 N / 40 N horizontal for 5 steps, onset after 3 s; the
first {len(gust_refs)} trajectories, {len(gust_refs) // 4} per shape):

{chr(10).join(gust_lines)}

Dissertation protocol row, both states (nominal, per shape; the 36-dim state of §4.2.1 has no body rate;
a row is missing when no such actor was given):

{chr(10).join(var_lines)}

int16 closed loop: the same {len(cl_refs)} nominal flights with the float32 actor and its int16 bundle
(`edgeflight export`, golden integer model):

{chr(10).join(cl_lines)}

Generalization: {eights.pos.shape[0]} random figure eights (not a training shape) given as positions only
(`uav.references.from_positions`, what `--reference-file` does):

{chr(10).join(user_lines)}

Plots (from {len(few)} of the trajectories): tracker_paths.png (cf. Fig. 4.5), tracker_gusts.png (cf. Fig. 4.10).
"""
    write("tracker", "Trajectory tracker: actors vs cascaded PID vs geometric, nominal and robust (per shape and mean)",
          rows, [("conditions", "conditions"), ("controller", "controller"), ("shape", "shape"),
                 ("pos_err_l1", "pos_err_l1 [m]"), ("vel_err_l1", "vel_err_l1 [m/s]"),
                 ("steady_pos_err_l1", "from 3 s: pos [m]"), ("steady_vel_err_l1", "from 3 s: vel [m/s]"),
                 ("track_time", "track_time [s]"), ("power", "power [W]"), ("crashed", "crashed"),
                 ("yaw_err_deg", "yaw err [deg]")], notes=notes,
          extra={"results": res, "conditions": {k: c.as_dict() for k, c in CONDITIONS.items()}, "targets": tg,
                 "state_variants": variants, "figure_eights": user, "int16_closed_loop": closed, "training": training,
                 "macs_per_decision": cfg["macs_per_decision"], "actor_us_per_decision": per_decision_us,
                 "model": args.model, "rates_model": args.rates_model if "actor-rates" in ctrls else None,
                 "seed": args.seed, "trajectories": len(refs), "eval_wall_s": wall})
    out = _results.results_dir()
    plot_paths(paths, few, out / "tracker_paths.png")
    plot_gusts(gust_flights, out / "tracker_gusts.png")
    print((out / "tracker.md").read_text())


if __name__ == "__main__":
    main()
