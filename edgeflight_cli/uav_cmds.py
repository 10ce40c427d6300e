"""Commands of the domain core: GA gain selection for the trajectory layer, scenario files.

Owns: the options of `edgeflight gains` and `edgeflight world`, and the voxel picture of a
scenario (`plot_world`, `check_plot_path`). Every output path is checked before any work
(suffix, folder, name length) and written atomically (edgeflight_cli.common.atomic_write):
a refused or failed run leaves existing files as they were.
Must not: import torch or a stage (train, export, hdl, firmware_sim); uav loads inside the commands.
"""

from __future__ import annotations

from pathlib import Path

import typer

from edgeflight_cli.common import InputError, atomic_write, count_option, emit_json, output_path, stderr, user_errors
from uav import limits


def gains(
    seed: int = typer.Option(0, min=0, help="Seed of the GA and of its sample moves."),
    population: int = count_option(10, limit="population", min=2, help="GA population (the dissertation uses 10)."),
    generations: int = count_option(10, limit="generations", help="GA generations (the dissertation uses 10)."),
    out: Path = typer.Option(None, help="Write the selected Q, R, S and scales to this .npz."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object."),
) -> None:
    """Select the trajectory layer's Q, R, S scale factors by the genetic algorithm of §3.4.2."""
    from uav.gains import select_gains

    limits.check("ga_evaluations", population * generations, "GA evaluations (--population x --generations)")
    if out is not None:
        output_path(out, "--out", (".npz",))
    result = select_gains(seed=seed, population=population, generations=generations)
    initial = result.history[0]["best"]
    info = {
        "seed": seed,
        "scales": {"Q": result.scales[0], "R": result.scales[1], "S": result.scales[2]},
        "best_fitness": result.best_fitness,
        "initial_best_fitness": initial,
        "improvement": result.best_fitness - initial,
        "history": result.history,
    }
    if out is not None:
        import numpy as np

        with atomic_write(out) as tmp:
            np.savez(tmp, Q=result.Q, R=result.R, S=result.S, scales=result.scales)
    if json_out:
        emit_json(info)
    else:
        from rich.table import Table

        table = Table(title="GA gain selection (fitness = -thrust cost, N, with miss penalty)")
        for col in ("generation", "best", "mean", "evaluations"):
            table.add_column(col, justify="right")
        for row in result.history:
            table.add_row(str(row["generation"]), f"{row['best']:.3f}", f"{row['mean']:.3f}", str(row["evaluations"]))
        stderr.print(table)
        typer.echo(f"scales Q={result.scales[0]:.4g} R={result.scales[1]:.4g} S={result.scales[2]:.4g}  "
                   f"fitness {result.best_fitness:.3f} (initial best {initial:.3f})")


def _range(text: str, name: str):
    """'7' -> 7, '0-25' -> (0, 25); anything else is a one-line error."""
    try:
        if "-" in text:
            lo, hi = (int(v) for v in text.split("-", 1))
            if lo > hi:
                raise ValueError
            return (lo, hi)
        return int(text)
    except ValueError:  # int() of a malformed number, or LO > HI
        raise InputError(f"--{name} must be an integer or a range LO-HI, got {text!r}") from None


def check_plot_path(path: Path, what: str = "--plot") -> Path:
    """The picture path's checks before anything is computed: a format matplotlib writes (by the
    suffix), a writable folder, names that fit. InputError (one line) otherwise."""
    from matplotlib.backend_bases import FigureCanvasBase

    formats = tuple(f".{k}" for k in FigureCanvasBase.get_supported_filetypes())
    return output_path(path, what, formats)


def plot_world(scenarios, index: int, path: Path, title: str = "") -> None:
    """Voxel view of one scenario: obstacles grey, start green, target red (z down)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    occ = scenarios.occupancy[index]
    fig = plt.figure(figsize=(5, 5))
    ax = fig.add_subplot(projection="3d")
    ax.voxels(occ, facecolors="#8899aa80", edgecolor="#44556680")
    for cell, color, label in ((scenarios.start[index], "green", "start"), (scenarios.target[index], "red", "target")):
        mark = np.zeros_like(occ)
        mark[tuple(cell)] = True
        ax.voxels(mark, facecolors=color, label=label)
    n = occ.shape[0]
    ax.set(xlim=(0, n), ylim=(0, n), zlim=(n, 0), xlabel="x (cell)", ylabel="y (cell)", zlabel="z (cell, down)")
    ax.set_title(title or f"scenario {index}: start green, target red")
    fig.tight_layout()
    with atomic_write(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def world(
    scenarios: int = count_option(100, limit="scenarios", help="Number of scenarios to generate."),
    seed: int = typer.Option(0, min=0, help="Scenario seed (the same seed gives the same worlds)."),
    size: int = count_option(10, limit="world_size", min=2, help="Cells per axis N of the N^3 grid."),
    tier: str = typer.Option(None, help="A world family instead of the options below: thesis, dense, rooms, maze, "
                                        "forest, gaps or bugtrap (docs/worlds.md)."),
    difficulty: float = typer.Option(1.0, help="With --tier: the family's difficulty in [0, 1] (1 = the worlds "
                                               "`eval planner --tier` uses)."),
    obstacles: str = typer.Option(None,
                                  help="Random obstacle cells per world: N or LO-HI "
                                       "[default: 0-25, or 0 with --rooms]."),
    boxes: str = typer.Option("0", help="Random boxes per world: N or LO-HI."),
    rooms: bool = typer.Option(False, help="Buildings with walls and doorways (Fig. 3.13) instead of random cells."),
    solvable: bool = typer.Option(True, help="Only worlds where start and target are 26-connected."),
    out: Path = typer.Option(None, help="Write a scenario file (.npz: grids, starts, targets)."),
    plot: Path = typer.Option(None, help="Write a PNG of the first scenario."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object."),
) -> None:
    """Generate seeded planning scenarios (occupancy grid, start, target) and their statistics."""
    _world(scenarios, seed, size, tier, difficulty, obstacles, boxes, rooms, solvable, out, plot, json_out)


def _world(n, seed, size, tier, difficulty, obstacles, boxes, rooms, solvable, out, plot, json_out):
    limits.check("world_cells", n * size ** 3, f"grid cells of {n} scenarios of {size}^3")
    if out is not None:
        output_path(out, "--out", (".npz",))
    if plot is not None:
        check_plot_path(plot)
        if out is not None and Path(plot).resolve() == Path(out).resolve():
            raise InputError("--plot and --out name the same file")
    import numpy as np

    from uav import world as w
    from uav.world_families import family_scenarios

    if tier is not None:
        if obstacles is not None or boxes != "0" or rooms or not solvable:
            raise InputError("--tier sets the worlds itself; leave out --obstacles, --boxes, --rooms, --no-solvable")
        sc = family_scenarios(tier, n, seed, size=size, difficulty=difficulty)
    elif rooms:
        sc = w.room_world(n, seed, size=size, obstacles=_range(obstacles or "0", "obstacles"),
                          guarantee_path=solvable)
    else:
        sc = w.generate_scenarios(n, seed, size=size, obstacles=_range(obstacles or "0-25", "obstacles"),
                                  boxes=_range(boxes, "boxes"), guarantee_path=solvable)
    occupied = sc.occupancy.reshape(len(sc), -1).sum(axis=1)
    info = {
        "scenarios": len(sc),
        "size": sc.size,
        "seed": seed,
        "tier": tier,
        "difficulty": difficulty if tier is not None else None,
        "obstacle_cells_mean": float(occupied.mean()),
        "obstacle_cells_max": int(occupied.max()),
        "distance_mean": float(sc.distance.mean()),
        "solvable_fraction": float(np.mean(w.is_solvable(sc.occupancy, sc.start, sc.target))),
        "files": [],
    }
    if out is not None:
        with atomic_write(out) as tmp:
            w.save_scenario_file(tmp, sc)
        info["files"].append(str(out))
    if plot is not None:
        plot_world(sc, 0, plot, title=f"{tier} (difficulty {difficulty:g}): start green, target red" if tier else "")
        info["files"].append(str(plot))
    if json_out:
        emit_json(info)
    else:
        typer.echo(f"{info['scenarios']} scenarios on {size}^3: {info['obstacle_cells_mean']:.1f} obstacle cells "
                   f"on average (max {info['obstacle_cells_max']}), start-target distance "
                   f"{info['distance_mean']:.2f} cells, solvable {100 * info['solvable_fraction']:.0f} %")
        for f in info["files"]:
            stderr.print(f"wrote {f}")


def register(app: typer.Typer, groups: dict) -> None:
    app.command("gains")(user_errors(gains))
    app.command("world")(user_errors(world))
