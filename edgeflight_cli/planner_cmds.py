"""`edgeflight eval planner`: evaluation of the waypoint planners (DQN and baselines).

Owns: the options of this command and the evaluation tables (`edgeflight train planner` lives
in planner_train_cmds).
Must not: import torch or train at module level (they load inside the commands; DESIGN.md:
`edgeflight version` and the flight side never import torch).
"""

from __future__ import annotations

from pathlib import Path

import typer

from artifacts import shipped
from edgeflight_cli.common import InputError, count_option, emit_json, input_file, stderr, user_errors

DEFAULT_MODEL = shipped("planner.pt")


def eval_planner(
    model: Path | None = typer.Option(None,
                                      help=f"DQN checkpoint (default when no --planner: {DEFAULT_MODEL.name} "
                                           "in artifacts/)."),
    planner: str | None = typer.Option(None, help="A baseline instead: astar, heading (no learning: Q = minus the "
                                                  "angle to the target, flown like the DQN), theta, maze, dstar, "
                                                  "voronoi."),
    policy: str = typer.Option("masked", help="Decision rule of the DQN and heading: masked (legal-move mask, "
                                              "collided or looping moves rejected and redrawn from the top M) or "
                                              "raw (argmax of Q over all 26 moves; a collision ends the flight)."),
    scenarios: int = count_option(1000, limit="scenarios", help="Number of seeded scenarios."),
    seed: int = typer.Option(0, help="Scenario seed (never used in training)."),
    tier: str = typer.Option("thesis", help="World family: thesis (10^3, 0-25 obstacle cells), dense (10-20 % "
                                            "occupied), rooms, maze, forest, gaps or bugtrap (docs/worlds.md)."),
    scenario_file: Path | None = typer.Option(None, help="Evaluate on user worlds (.npz: grids, starts, targets)."),
    w_max: int = count_option(100, limit="decisions", help="Decisions before an episode counts as a timeout."),
    max_failures: int = typer.Option(5, min=0,
                                     help="DQN: collided moves tolerated (rejected and replaced) per episode."),
    top_m: int = typer.Option(3, min=1, help="DQN: after a failure, choose randomly among the top-M moves."),
    workers: int = typer.Option(1, min=1, max=1024, help="Classical planners: split the scenarios over this many "
                                                         "Ray workers (same results as one process)."),
    address: str | None = typer.Option(None, help="With --workers: a Ray cluster to join (auto or ray://HOST:PORT)."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object."),
) -> None:
    """Evaluate the DQN planner or a classical baseline: success, waypoints, thrust cost, latency."""

    def run():
        from uav import limits
        from uav.planner_policy import POLICIES
        from uav.world_families import DEFAULT_SIZE, FAMILIES

        if scenario_file is None:  # the generated worlds are held together, N^3 cells each
            limits.check("world_cells", scenarios * DEFAULT_SIZE ** 3,
                         f"grid cells of {scenarios} scenarios of {DEFAULT_SIZE}^3")

        if tier not in FAMILIES:
            raise InputError(f"unknown tier {tier!r}; choose one of {', '.join(FAMILIES)}")
        if policy not in POLICIES:
            raise InputError(f"unknown policy {policy!r}; choose one of {', '.join(POLICIES)}")
        if workers > 1 or address:
            if planner is None or planner == "heading" or model is not None or scenario_file is not None:
                raise InputError("--workers and --address shard the classical planners (--planner astar, theta, "
                                 "maze, dstar, voronoi) on generated worlds; the DQN and heading rules draw their "
                                 "redraws from one random stream over all scenarios")
            from edgeflight_cli.sweep.shard import evaluate_planner

            return evaluate_planner(planner, scenarios=scenarios, seed=seed, tier=tier, w_max=w_max,
                                    workers=workers, address=address)
        from train.eval_planner import evaluate

        m = model
        if m is None and planner is None:
            m = DEFAULT_MODEL
        if m is not None:
            input_file(m, "model")
        if scenario_file is not None:
            input_file(scenario_file, "scenario file")
        return evaluate(model=str(m) if m is not None else None, planner=planner, scenarios=scenarios, seed=seed,
                        tier=tier, scenario_file=str(scenario_file) if scenario_file else None, w_max=w_max,
                        max_failures=max_failures, top_m=top_m, policy=policy)

    with stderr.status("evaluating planner ..."):
        result = run()
    if json_out:
        emit_json(result)
        return
    from rich.table import Table

    rule = f" ({result['policy']})" if result.get("policy") else ""
    table = Table(title=f"planner {result['planner']}{rule} on {result['scenarios']} scenarios")
    table.add_column("metric")
    table.add_column("value", justify="right")
    keys = ("success_rate", "achieve_rate", "avg_waypoints", "avg_thrust_cost", "latency_ms_p50", "latency_ms_p99",
            "params", "flops")
    for key in keys:
        v = result.get(key)
        table.add_row(key, "-" if v is None else (f"{v:.4g}" if isinstance(v, float) else str(v)))
    table.add_row("outcomes", ", ".join(f"{k} {v}" for k, v in result["outcomes"].items()))
    stderr.print(table)
    bins = Table(title="by start-target distance (cells)")
    for col in ("bin", "scenarios", "success_rate", "avg_waypoints", "avg_thrust_cost"):
        bins.add_column(col, justify="right")
    for b in result["by_distance"]:
        bins.add_row(*["-" if b[c] is None else (f"{b[c]:.4g}" if isinstance(b[c], float) else str(b[c]))
                       for c in ("bin", "scenarios", "success_rate", "avg_waypoints", "avg_thrust_cost")])
    stderr.print(bins)
    typer.echo(f"success {result['success_rate']:.3f}  achieve {result['achieve_rate']:.3f}")


def register(app: typer.Typer, groups) -> None:
    groups["eval"].command("planner")(user_errors(eval_planner))


__all__ = ["register"]
