"""`edgeflight prune planner` and `edgeflight prune tracker`: structured pruning (train/prune.py).

Owns: the options of these commands (the planner's are `train.prune.PruneConfig`'s fields,
checked by tests/cli) and their summaries.
Must not: import torch or train at module level (they load inside the commands, DESIGN.md).
"""

from __future__ import annotations

from pathlib import Path

import typer

from edgeflight_cli.common import emit_json, input_file, output_path, stderr, user_errors


def prune_planner_cmd(
    src: Path = typer.Option(..., "--from", help="Planner checkpoint (early, partially trained) to prune."),
    ratios: str = typer.Option("conv2=0.5,conv3=0.7,fc1=0.5,fc2=0.5",
                               help="Per-layer fraction of filters/rows removed, e.g. conv1=0.3,conv2=0.7,conv3=0.82 "
                                    "(the output layer is kept)."),
    out: Path = typer.Option(..., help="Pruned planner checkpoint to write (physically smaller network)."),
    rounds: int | None = typer.Option(None, min=1, help="Pruning rounds (fraction pruned per round = ratio / rounds)."),
    penalty_episodes: int | None = typer.Option(None, min=1,
                                                help="ADMM penalty episodes per round (rho_t = 10^t rho0)."),
    episodes_per_penalty: int | None = typer.Option(None, min=1, help="DQN training episodes per penalty episode."),
    retrain_episodes: int | None = typer.Option(None, min=0, help="Masked retraining episodes after the last round."),
    rho0: float | None = typer.Option(None, min=0.0, help="Initial ADMM penalty rho_0."),
    admm_update: str | None = typer.Option(None, help="Z/U update: 'minibatch' (Algorithm 2) or 'episode'."),
    bias_l2: float | None = typer.Option(None, min=0.0, help="lambda of the lambda ||b||^2 bias term (0 = off)."),
    loss: str | None = typer.Option(None, help="TD loss: 'huber' or 'mse' (eq. 5.15); default the checkpoint's."),
    seed: int | None = typer.Option(None, help="Seed of the pruning run."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object (the pruning summary)."),
) -> None:
    """ADMM structured pruning of a DQN planner (§5.2.3), masked retraining, physical removal."""

    output_path(out, "--out")  # before minutes of pruning, not after

    def run():
        from train.prune import PruneConfig, prune_planner
        from train.structured_pruning import parse_ratios

        given = dict(rounds=rounds, penalty_episodes=penalty_episodes, episodes_per_penalty=episodes_per_penalty,
                     retrain_episodes=retrain_episodes, rho0=rho0, admm_update=admm_update, bias_l2=bias_l2,
                     loss=loss, seed=seed)
        cfg = PruneConfig(ratios=parse_ratios(ratios), **{k: v for k, v in given.items() if v is not None})

        def show(point):
            if "round" in point:
                stderr.print(f"round {point['round']}: ||W - Z|| {', '.join(f'{r:.3g}' for r in point['residuals'])}"
                             f"  ({point['wall_s']:.0f} s)")
            else:
                stderr.print(f"retrained: training success {point['retrain']['train_success']}")

        summary = prune_planner(input_file(src, "checkpoint"), out, cfg, on_progress=None if json_out else show)
        if json_out:
            emit_json(summary)
        else:
            stderr.print(f"{summary['params_before']} -> {summary['params_after']} parameters "
                         f"({summary['prune_rate']:.2f}x), {summary['flops_before']} -> {summary['flops_after']} FLOPs")
            typer.echo(str(out))

    run()


def prune_tracker_cmd(
    src: Path = typer.Option(..., "--from", help="Tracker actor checkpoint to prune."),
    ratios: str = typer.Option(..., help="Per-layer fraction of rows removed, e.g. net.0=0.5,net.2=0.5 "
                                         "(the output layer is kept)."),
    out: Path = typer.Option(..., help="Pruned actor checkpoint to write."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object (the pruning summary)."),
) -> None:
    """One-shot structured pruning of the tracker's actor (largest group norms kept; no retraining)."""

    output_path(out, "--out")

    def run():
        from train.prune import prune_tracker

        summary = prune_tracker(input_file(src, "checkpoint"), out, ratios)
        if json_out:
            emit_json(summary)
        else:
            stderr.print(f"{summary['params_before']} -> {summary['params_after']} parameters "
                         f"({summary['prune_rate']:.2f}x), widths {summary['widths']}")
            typer.echo(str(out))

    run()


def register(app: typer.Typer, groups) -> None:
    groups["prune"].command("planner")(user_errors(prune_planner_cmd))
    groups["prune"].command("tracker")(user_errors(prune_tracker_cmd))


__all__ = ["register"]
