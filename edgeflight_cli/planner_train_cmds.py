"""`edgeflight train planner`: training of the DQN waypoint planner.

Owns: the options of this command (they are `train.dqn.DQNConfig`'s fields, checked by
tests/cli) and its progress display.
Must not: import torch or train at module level (they load inside the command; DESIGN.md:
`edgeflight version` and the flight side never import torch).
"""

from __future__ import annotations

from pathlib import Path

import typer

from edgeflight_cli.common import emit_json, progress, stderr, user_errors


def train_planner(
    out: Path = typer.Option(Path("runs/planner"), help="Run directory: checkpoint.pt, curves.json, curves.png."),
    preset: str = typer.Option("default",
                               help="Network/budget preset: 'default' (2 CPU cores), 'thesis' (Table 5.1), "
                                    "'plan' (value propagation + learned Q head, world families), 'wave' "
                                    "(the same on the cheaper max-pool wave), 'wave_safe' (a wave over the "
                                    "legal moves only: no corner cutting), 'wave_far' (the same with 40 "
                                    "wave steps: the longest paths in reach) or 'wave_dist' ('wave_far' "
                                    "whose head reads the moves left from each destination)."),
    episodes: int | None = typer.Option(None, min=1, help="Training episodes (default: the preset's)."),
    minutes: float = typer.Option(0.0, min=0.0, help="Stop after this wall time with a checkpoint (0 = no limit)."),
    seed: int | None = typer.Option(None, help="Seed of init, exploration and training worlds."),
    reward: str | None = typer.Option(None, help="'thrust' (eq. 3.4) or 'navigation_gain' (§5.2.2)."),
    progressive: bool | None = typer.Option(None, "--progressive/--no-progressive",
                                            help="Progressive learning (W_max x1.5 per stage)."),
    controlled: bool | None = typer.Option(None, "--controlled/--no-controlled",
                                           help="Controlled environment (+5 obstacles per stage)."),
    reinit: bool | None = typer.Option(None, "--reinit/--no-reinit",
                                       help="Stochastic action reinitialization after failures."),
    demos: bool | None = typer.Option(None, "--demos/--no-demos",
                                      help="'plan': the A* demonstration stage (DQfD) on or off "
                                           "(default: the preset's)."),
    gains: str | None = typer.Option(None, help="'plan': trajectory weights while training, 'default' or 'ga' "
                                                "(uav.gains.select_gains(seed=0)); stored with the checkpoint."),
    stop_after: int | None = typer.Option(None, min=1,
                                          help="'plan': stop with a checkpoint after this many episodes "
                                               "(resume later)."),
    resume: bool = typer.Option(True, "--resume/--no-resume", help="Continue from OUT/checkpoint.pt when it exists."),
    ship: Path | None = typer.Option(None,
                                     help="Also write the trained weights as a small model file "
                                          "(e.g. artifacts/planner.pt)."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object (the training summary)."),
) -> None:
    """Train the DQN waypoint planner (checkpoints, resumes, writes curves and their plot)."""

    def run():
        from train.dqn import DEMO_STAGE, preset_config, ship_model
        from train.dqn_plan import train_planner as train

        stage = {} if demos is None else DEMO_STAGE if demos else {"demo_episodes": 0}
        cfg = preset_config(preset, episodes=episodes, seed=seed, reward=reward, progressive=progressive,
                            controlled=controlled, reinit=reinit, max_minutes=minutes or None, gains=gains,
                            **stage)
        with progress(transient=False) as bar:
            task = bar.add_task("episodes", total=cfg.episodes)

            plain = not stderr.is_terminal  # a log file gets one line per curve point instead

            def on_progress(p):
                if "episode" not in p:
                    return
                level = (f"difficulty {p['difficulty_cap']:.2f}" if "difficulty_cap" in p
                         else f"obstacles {p['obstacles'][1]}")
                text = (f"success {p['success']:.2f}  reward {p['return']:.2f}  Q {p['mean_q']:.2f}  "
                        f"eps {p['epsilon']:.2f}  W_max {p['w_max']}  {level}")
                if "validation" in p:
                    text += f"  validation {p['validation']:.3f}"
                bar.update(task, completed=p["episode"], description=f"episodes  {text}")
                if plain:
                    stderr.print(f"episode {p['episode']}  updates {p['updates']}  {p['wall_s']:.0f} s  {text}",
                                 highlight=False)

            summary = train(cfg, out, resume=resume, on_progress=on_progress, stop_after=stop_after)
        if ship is not None:
            best = Path(out) / "best.pt"  # 'plan': the checkpoint chosen on validation
            ship_model(best if summary.get("best") and best.is_file() else Path(out) / "checkpoint.pt", ship)
            summary["shipped"] = str(ship)
        return summary

    summary = run()
    if json_out:
        emit_json(summary)
    else:
        last = summary.get("last") or {}
        typer.echo(f"{summary['episodes']} episodes, {summary['updates']} updates, {summary['wall_s'] / 60:.1f} min; "
                   f"last success {last.get('success', float('nan')):.3f}; checkpoint {summary['checkpoint']}")


def register(app: typer.Typer, groups) -> None:
    groups["train"].command("planner")(user_errors(train_planner))


__all__ = ["register"]
