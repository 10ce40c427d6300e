"""One sweep end to end: run the spec's trials (runner), summarize them over seeds (stats) and
write the table and plot (report). `edgeflight sweep` and the tests call `run_sweep`.

Owns: the `--json` object of `edgeflight sweep` (engine, trials, summary, counts, timing).
Must not: parse the command line or print (the command does).
"""

from __future__ import annotations

from collections.abc import Callable

from edgeflight_cli.sweep import stats
from edgeflight_cli.sweep.report import write_report
from edgeflight_cli.sweep.runner import run_trials
from edgeflight_cli.sweep.spec import SweepSpec

__all__ = ["run_sweep"]


def run_sweep(spec: SweepSpec, address: str | None = None, num_cpus: int | None = None, show_progress: bool = True,
              on_result: Callable[[dict], None] | None = None) -> dict:
    """Run (or resume) the sweep and write its table into spec.out; returns the `--json` object."""
    records, timing = run_trials(spec, address=address, num_cpus=num_cpus, show_progress=show_progress,
                                 on_result=on_result)
    varied = []
    for variant in spec.variants:
        varied += [k for k in variant if k not in varied]
    trials = [{"trial": r["trial"], "settings": r["settings"], "seed": r["seed"], "status": r["status"],
               "result": r.get("result"), "error": r.get("error"), "wall_s": r.get("wall_s"),
               "resumed": bool(r.get("resumed")), "folder": f"trials/{r['trial']}"} for r in records]
    obj = {
        "engine": "ray",
        "command": spec.command_name,
        "args": spec.args,
        "varied": varied,
        "seeds": spec.seeds,
        "out": str(spec.out),
        "counts": {"trials": len(trials), "ok": sum(t["status"] == "ok" for t in trials),
                   "failed": sum(t["status"] != "ok" for t in trials), "resumed": sum(t["resumed"] for t in trials)},
        "trials": trials,
        "summary": stats.summarize(records, varied),
        "statistics": stats.method(),
        "timing": timing,
    }
    write_report(obj, spec.out, spec.metric)
    return obj
