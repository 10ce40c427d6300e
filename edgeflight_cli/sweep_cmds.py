"""`edgeflight sweep SPEC.yaml`: seeds x settings of one edgeflight command as Ray tasks, with a
table of all trials and the interquartile mean and 95 % CI of every numeric result over seeds.

Owns: the options of this command and its human summary on stderr.
Must not: import ray, torch or a stage at module level (edgeflight_cli.sweep loads them when a
sweep runs); know any swept command's options (the spec is checked against the CLI tree).
"""

from __future__ import annotations

from pathlib import Path

import typer

from edgeflight_cli.common import InputError, emit_json, stderr, user_errors


def sweep(
    ctx: typer.Context,
    spec: Path = typer.Argument(..., help="Sweep spec (YAML: command, args, grid or trials, seeds, out)."),
    address: str | None = typer.Option(None, help="Ray cluster to run on: auto, or ray://HOST:PORT "
                                                  "(default: a local Ray on this machine's cores)."),
    out: Path | None = typer.Option(None, help="Output folder (default: the spec's 'out')."),
    num_cpus: int | None = typer.Option(None, min=1, help="Local Ray only: CPUs to use (default: all cores)."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object."),
) -> None:
    """Run a sweep spec on Ray (resumable: finished trials are skipped); write sweep.json, .md and .png.

    Exit status 0 when every trial succeeded, 1 when a trial failed (the others still ran and
    the table holds them all), 2 for a bad spec."""
    from edgeflight_cli.sweep.driver import run_sweep
    from edgeflight_cli.sweep.report import setting_label
    from edgeflight_cli.sweep.spec import load_spec

    if address is not None and num_cpus is not None:
        raise InputError("--num-cpus is for a local Ray; a cluster has its own CPUs (drop --num-cpus or --address)")
    if address is not None and not (address == "auto" or address.startswith("ray://") or ":" in address):
        raise InputError(f"--address must be auto, ray://HOST:PORT or HOST:PORT, got {address!r}")
    parsed = load_spec(spec, ctx.find_root().command, out=out)
    result = run_sweep(parsed, address=address, num_cpus=num_cpus)
    counts = result["counts"]
    stderr.print(f"sweep {result['command']}: {counts['ok']} ok, {counts['failed']} failed "
                 f"({counts['resumed']} from an earlier run) -> {parsed.out}/sweep.md")
    for t in result["trials"]:
        if t["status"] != "ok":
            seed = "" if t["seed"] is None else f", seed {t['seed']}"
            stderr.print(f"  failed: {setting_label(t['settings'])}{seed}: {t['error']}", highlight=False)
    if json_out:
        emit_json(result)
    else:
        metric = result.get("metric")
        for s in result["summary"]:
            m = s["metrics"].get(metric) if metric else None
            if m is not None:
                ci = f" [{m['ci95'][0]:.4g}, {m['ci95'][1]:.4g}]" if m["ci95"] else ""
                runs = f"{m['n']} seed" + ("s" if m["n"] != 1 else "")
                typer.echo(f"{setting_label(s['settings'])}: {metric} IQM {m['iqm']:.4g}{ci} over {runs}")
    if counts["failed"]:
        raise typer.Exit(code=1)  # a trial failed (its error is above); the others' results are written


def register(app: typer.Typer, groups) -> None:
    app.command("sweep")(user_errors(sweep))


__all__ = ["register"]
