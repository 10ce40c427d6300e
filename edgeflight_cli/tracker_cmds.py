"""Commands of the trajectory tracker: `edgeflight train tracker`, `edgeflight eval tracker`.

Owns: the options of these commands (training options are `train.td3.TrackerConfig`'s fields,
checked by tests/cli) and the per-shape result table.
Must not: import torch or train at module level (they load inside the commands; the flight
side never needs them).
"""

from __future__ import annotations

import math
from pathlib import Path

import typer

from edgeflight_cli.common import InputError, emit_json, input_file, output_path, progress, stderr, user_errors

SHAPE_ORDER = ("line", "zshape", "spiral", "circle")
INIT_PRESET_NAMES = ("finetune", "polish", "join", "refine", "shaped")
"""The presets that start from --init-from: the keys of train.tracker_presets.INIT_PRESETS, named here
so that bad options are refused before torch is imported (a test keeps the two equal)."""


def _summary_table(title: str, results: dict) -> None:
    from rich.table import Table

    table = Table(title=title)
    cols = ["controller", "shape", "pos_err_l1 m", "vel_err_l1 m/s", "track_time s", "power W", "crashed"]
    gust = any("peak_deviation" in row for res in results.values() for row in res.values() if isinstance(row, dict))
    if gust:
        cols += ["peak dev m", "recovery s", "recovered"]
    for c in cols:
        table.add_column(c, justify="right")
    for name, res in results.items():
        for shape, row in res.items():
            if not isinstance(row, dict):
                continue
            cells = [name, shape] + [f"{row[k]:.4f}" if row[k] == row[k] else "-" for k in
                                     ("pos_err_l1", "vel_err_l1", "track_time")]
            cells += [f"{row['power']:.1f}", f"{row['crashed']:.3f}"]
            if gust:
                cells += [f"{row.get(k, float('nan')):.4f}" for k in ("peak_deviation", "recovery_time", "recovered")]
            table.add_row(*cells)
    stderr.print(table)


def eval_tracker(
    model: Path | None = typer.Option(None, "--model", help="Tracker checkpoint (.pt) to evaluate."),
    controller: list[str] | None = typer.Option(None, "--controller",
                                                help="pid, geometric or geometric-rates (repeatable)."),
    trajectories: int = typer.Option(800, min=1, help="Test trajectories (a multiple of 4, at most 800; "
                                                      "with --reference-file: the first N of the file)."),
    seed: int = typer.Option(0, help="Seed of the test set, the start offsets and the gusts."),
    gust: str | None = typer.Option(None, help="Gust of §4.3.4: small (10 N) or large (40 N), 5 steps."),
    mismatch: float = typer.Option(0.0, help="Model error F: per-flight mass and inertia factors in [1-F, 1+F], "
                                             "a 20-50 ms motor lag and a one-step control delay (0: none)."),
    noise: bool = typer.Option(False, "--noise", help="Fly on the state estimate with the SITL's estimator noise "
                                                      "(position, velocity, attitude, gyro)."),
    reference_file: Path | None = typer.Option(None, "--reference-file",
                                                  help=".npz with t (T,) s and pd (K, T, 3) m (yaw optional)."),
    workers: int = typer.Option(1, min=1, max=1024, help="Split the trajectories over this many Ray workers "
                                                         "(same results as one process)."),
    address: str | None = typer.Option(None, help="With --workers: a Ray cluster to join (auto or ray://HOST:PORT)."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object."),
) -> None:
    """Fly trackers on the 800 test trajectories (or your own) and report per-shape metrics.

    Metrics per shape and mean: pos_err_l1 (m) and vel_err_l1 (m/s), time-mean L1 errors;
    track_time (s) until the distance stays below 0.1 m; power (W), momentum-theory rotor
    power; crashed (fraction); with --gust also peak_deviation (m) and recovery_time (s).
    Give --model and/or --controller (repeat for a side-by-side run).
    """
    import numpy as np

    from train import eval_tracker as ev
    from uav import metrics, rollout
    from uav.mismatch import Conditions
    from uav.references import load_reference_file, test_set

    names = list(controller or [])
    if model is None and not names:
        raise InputError("give --model PATH and/or --controller pid|geometric")
    if gust is not None and gust not in ("small", "large"):
        raise InputError(f"--gust must be small or large, got {gust!r}")
    if not (0.0 <= mismatch < 0.9):
        raise InputError(f"--mismatch must be a fraction in [0, 0.9), got {mismatch!r}")
    conditions = Conditions(mismatch=mismatch, noise=noise, gust=gust)
    if model is not None:
        from train.checkpoint import load_checkpoint
        from train.td3 import KIND

        load_checkpoint(str(input_file(model, "model")), kind=KIND)  # a bad checkpoint is refused before any work
    if reference_file is not None:
        refs = load_reference_file(str(input_file(reference_file, "reference file")))
        if refs.dt <= 0 or not np.allclose(np.diff(refs.t), refs.dt, rtol=1e-6):
            raise InputError(f"{reference_file}: t must be uniformly sampled (the controller runs at a fixed rate)")
        refs = refs[np.arange(min(trajectories, len(refs)))]
    else:
        if trajectories % 4 or trajectories > 800:
            raise InputError(f"--trajectories must be a multiple of 4 and at most 800, got {trajectories}")
        full = test_set(seed)
        per = trajectories // 4
        refs = full[np.concatenate([np.flatnonzero(full.shape == s)[:per] for s in SHAPE_ORDER])]
    specs = ([(None, str(model))] if model is not None else []) + [(name, None) for name in names]
    controllers = [ev.make_controller(name=name, model=path, dt=refs.dt) for name, path in specs]
    labels = []
    for ctrl in controllers:
        labels.append(ctrl.name if ctrl.name not in labels else f"{ctrl.name}#{len(labels)}")
    if workers > 1 or address:
        from edgeflight_cli.sweep.shard import evaluate_trackers

        stderr.print(f"flying {len(controllers)} controller(s) on {min(workers, len(refs))} Ray workers")
        results = dict(zip(labels, evaluate_trackers(specs, refs, seed, conditions, workers, address=address)))
    else:
        results = {}
        with progress() as bar:
            task = bar.add_task("flying", total=len(controllers))
            for label, ctrl in zip(labels, controllers):
                results[label], _ = rollout.evaluate(ctrl, refs, seed=seed, conditions=conditions)
                bar.advance(task)
    info = {"trajectories": len(refs), "seed": seed, "gust": gust, "conditions": conditions.as_dict(),
            "workers": min(workers, len(refs)),
            "samples": int(refs.t.size), "dt": refs.dt,
            "reference_file": str(reference_file) if reference_file else None,
            "track_threshold_m": metrics.TRACK_THRESHOLD, "initial_offset_m": rollout.INITIAL_OFFSET}
    if len(results) == 1:
        (label, res), = results.items()
        payload = {"controller": label, **info, **res}
    else:
        payload = {**info, "controllers": results}
        if "pid" in results:
            base = results["pid"]["mean"]
            payload["reduction_vs_pid"] = {
                name: {k: metrics.relative_change(res["mean"][k], base[k]) for k in
                       ("pos_err_l1", "vel_err_l1", "track_time", "power")}
                for name, res in results.items() if name != "pid"}
    if json_out:
        emit_json(payload)
    else:
        _summary_table(f"tracker evaluation ({len(refs)} trajectories, seed {seed}, {conditions.label()})", results)


def train_tracker_cmd(
    out: Path = typer.Option(Path("runs/tracker.pt"), help="Checkpoint to write (resume state included)."),
    state: str = typer.Option("extended", help="Observation: 'extended' (42-dim, with body rates) or "
                                               "'basic' (the 36-dim state of §4.2.1)."),
    seed: int = typer.Option(0, help="Seed of references, environments, networks and noise."),
    minutes: float = typer.Option(55.0, min=0.1, help="Wall-clock budget; fine-tuning stops when spent."),
    preset: str = typer.Option("default", help="'default' (the nominal recipe), 'robust' (domain randomization, "
                                               "shaping, curriculum: docs/tracker.md), 'finetune' (TD3 from "
                                               "--init-from), 'polish' (imitation from --init-from, settled "
                                               "starts weighted up), 'join' (polish towards the joining "
                                               "teacher), 'refine' (join with smaller steps), 'shaped' (join "
                                               "towards the shaped teacher) or 'ci' (about a minute)."),
    init_from: Path | None = typer.Option(None, help="Start from this tracker checkpoint's actor (no "
                                                     "pre-training); needed by --preset finetune, polish, join, "
                                                     "refine, shaped."),
    expert_gains: tuple[float, float, float, float, float] | None = typer.Option(
        None, help="Teacher gains KX KV KR KW FB: k_x/m, k_v/m [1/s^2, 1/s], k_R [N m/rad], k_W [N m s/rad], "
                   "feedback limit [g] (default: Lee's)."),
    pretrain_rounds: int | None = typer.Option(None, min=1, help="Override: DAgger rounds."),
    td3_steps: int | None = typer.Option(None, min=0, help="Override: TD3 environment steps."),
    action: str = typer.Option("torque", help="Action space: torque (thrust + body torques) or rates (thrust + "
                                              "body rates through the PX4 rate loop)."),
    mismatch: float = typer.Option(0.0, help="Domain randomization of the model error F (0: the preset's)."),
    noise: bool = typer.Option(False, "--noise", help="Train on the noisy estimate (default: the preset's)."),
    gust_rate: float = typer.Option(0.0, help="Per-step probability of a training gust (0: the preset's)."),
    resume: Path | None = typer.Option(None, help="Continue from this checkpoint's training state."),
    curves: Path | None = typer.Option(None, help="Write training curves to this PNG."),
    strip: Path | None = typer.Option(None, help="Also write a small artifact without the training state."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object."),
) -> None:
    """Train the actor-critic tracker: DAgger pre-training from the geometric controller, then TD3."""
    if state not in ("extended", "basic"):
        raise InputError(f"--state must be 'extended' or 'basic', got {state!r}")
    if action not in ("torque", "rates"):
        raise InputError(f"--action must be torque or rates, got {action!r}")
    if not (0.0 <= mismatch < 0.9):
        raise InputError(f"--mismatch must be a fraction in [0, 0.9), got {mismatch!r}")
    if not (0.0 <= gust_rate <= 1.0):
        raise InputError(f"--gust-rate must be a probability, got {gust_rate!r}")
    if preset not in ("default", "robust", "ci", *INIT_PRESET_NAMES):
        raise InputError(f"--preset must be one of default, robust, ci, {', '.join(INIT_PRESET_NAMES)}; "
                         f"got {preset!r}")
    if (preset in INIT_PRESET_NAMES) != (init_from is not None):
        raise InputError(f"--init-from goes with --preset {', '.join(INIT_PRESET_NAMES)}, and they need it")
    if expert_gains is not None and not all(math.isfinite(g) and g > 0 for g in expert_gains):
        raise InputError(f"--expert-gains must be five positive numbers, got {expert_gains}")
    if resume is not None:
        input_file(resume, "checkpoint")
    if init_from is not None:
        input_file(init_from, "checkpoint")
    output_path(out, "--out")  # every output is checked before any training
    if curves is not None:
        output_path(curves, "--curves", suffixes=(".png",))
    if strip is not None:
        output_path(strip, "--strip")
    from dataclasses import replace

    from train import tracker_presets as tp
    from train.td3 import TrackerConfig, strip_checkpoint, train_tracker

    if preset in INIT_PRESET_NAMES:
        cfg = tp.INIT_PRESETS[preset](str(init_from))
    else:
        cfg = {"ci": tp.ci_config, "robust": tp.robust_config, "default": TrackerConfig}[preset]()
    cfg = replace(cfg, seed=seed, extended=state == "extended", time_budget_s=minutes * 60.0, action=action)
    for name, value in (("mismatch", mismatch), ("noise", noise), ("gust_rate", gust_rate)):
        if value:  # an option left at its default keeps the preset's value
            cfg = replace(cfg, **{name: value})
    if pretrain_rounds is not None:
        cfg = replace(cfg, pretrain_rounds=pretrain_rounds)
    if td3_steps is not None:
        cfg = replace(cfg, td3_steps=td3_steps)
    if expert_gains is not None:
        cfg = replace(cfg, expert_gains=tuple(expert_gains))
    with progress(transient=False) as bar:
        t_pre = bar.add_task("pre-training rounds", total=cfg.pretrain_rounds)
        t_td3 = bar.add_task("TD3 steps", total=cfg.td3_steps)

        def log(event: str, row: dict) -> None:
            if event == "pretrain":
                bar.update(t_pre, completed=row["round"] + 1)
            elif event == "td3":
                bar.update(t_td3, completed=row["td3_step"])
            elif event == "validation":
                bar.console.print(f"validation ({row['phase']}): pos_err_l1 {row['pos_err_l1']:.4f} m, "
                                  f"crashed {row['crashed']:.2f}", highlight=False)

        result = train_tracker(cfg, out_path=out, resume=str(resume) if resume else None, log=log)
    if curves is not None:
        from train.td3 import plot_curves

        plot_curves(result["curves"], curves)
    if strip is not None:
        strip_checkpoint(out, strip)
    st = result["state"]
    payload = {"checkpoint": str(out), "state": state, "seed": seed, "phase": st["phase"],
               "pretrain_rounds": st["round"], "td3_steps": st["td3_step"], "updates": st["updates"],
               "validation_untrained": result["curves"]["validation"][0] if result["curves"]["validation"] else None,
               "validation_pretrained": st.get("pretrained_val"), "validation_best": st.get("best_val"),
               "trained_for_s": st.get("elapsed"), "stripped": str(strip) if strip else None}
    if json_out:
        emit_json(payload)
    else:
        best = st.get("best_val") or {}
        typer.echo(f"wrote {out}: best validation pos_err_l1 {best.get('pos_err_l1', float('nan')):.4f} m "
                   f"({best.get('phase')}), crashed {best.get('crashed', float('nan')):.2f}")


def register(app: typer.Typer, groups) -> None:
    groups["eval"].command("tracker")(user_errors(eval_tracker))
    groups["train"].command("tracker")(user_errors(train_tracker_cmd))
