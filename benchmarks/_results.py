"""What every benchmark script shares: machine description, repeat-timing, and writing one
JSON file plus one markdown table per benchmark into the results folder.

Owns: where results go. Full runs write benchmarks/results/ (committed: the numbers the
README and docs quote). Quick runs (`--quick`, `make bench-quick`) write
benchmarks/results/quick/, a folder that git ignores, so a smoke run never overwrites a
committed result. $EDGEFLIGHT_BENCH_RESULTS, when set, names the folder for every script of
the run (the Makefile sets it for quick runs, so scripts that read `RESULTS` at import time
follow too).
Must not: import the project's packages (scripts import what they measure).
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import time
from collections.abc import Callable, Sequence
from datetime import UTC, datetime
from pathlib import Path

COMMITTED = Path(__file__).resolve().parent / "results"
"""The committed full results."""
QUICK = COMMITTED / "quick"
"""Results of quick (reduced-size) runs; git-ignored."""
RESULTS = Path(os.environ["EDGEFLIGHT_BENCH_RESULTS"]).resolve() if os.environ.get("EDGEFLIGHT_BENCH_RESULTS") \
    else COMMITTED
"""Where this run writes (read at import time by scripts that use the constant)."""


def _ignore_quick(folder: Path) -> None:
    """Make the quick folder ignore itself (no change to the repository's .gitignore needed)."""
    if folder == QUICK or QUICK in folder.parents:
        QUICK.mkdir(parents=True, exist_ok=True)
        marker = QUICK / ".gitignore"
        if not marker.exists():
            marker.write_text("# quick benchmark runs: never committed\n*\n")


def use_quick() -> Path:
    """Send this run's results to the quick folder (call before anything is written)."""
    global RESULTS
    if RESULTS == COMMITTED:
        RESULTS = QUICK
    _ignore_quick(RESULTS)
    return RESULTS


def results_dir() -> Path:
    """The folder this run writes to (created; a quick folder is git-ignored)."""
    RESULTS.mkdir(parents=True, exist_ok=True)
    _ignore_quick(RESULTS)
    return RESULTS


def machine() -> dict:
    """What the numbers were measured on."""
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                                cwd=COMMITTED.parent, check=False).stdout.strip() or None
    except OSError:
        commit = None
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import numpy

    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "commit": commit,
        "date": datetime.now(UTC).strftime("%Y-%m-%dT%H:%MZ"),
        # other work on the machine slows the numbers: record the 1-minute load average
        "load_avg_1min": round(os.getloadavg()[0], 2),
    }


def best_rate(fn: Callable[[], None], work: float, min_time: float = 0.5, repeats: int = 5) -> dict:
    """Run `fn` (which does `work` units) repeatedly; return the best and median units/s.

    Each repeat runs `fn` enough times to last at least `min_time` seconds.
    """
    fn()  # warm-up (allocations, caches)
    t0 = time.perf_counter()
    fn()
    once = max(time.perf_counter() - t0, 1e-9)
    inner = max(1, int(min_time / once))
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(inner):
            fn()
        rates.append(work * inner / (time.perf_counter() - t0))
    rates.sort()
    return {"best_per_s": rates[-1], "median_per_s": rates[len(rates) // 2], "repeats": repeats, "inner": inner}


def write(name: str, title: str, rows: Sequence[dict], columns: Sequence[tuple[str, str]], notes: str = "",
          extra: dict | None = None) -> Path:
    """Write <results>/<name>.json and <name>.md (a table of `columns` = (key, header))."""
    out = results_dir()
    meta = machine()
    payload = {"benchmark": name, "machine": meta, "rows": list(rows), **(extra or {})}
    (out / f"{name}.json").write_text(json.dumps(payload, indent=2) + "\n")
    lines = [f"# {title}", "", f"Measured {meta['date']} on {meta['cpu']} ({meta['cores']} cores), "
             f"Python {meta['python']}, numpy {meta['numpy']}, commit {meta['commit']}, "
             f"1-min load average {meta['load_avg_1min']}.", ""]
    lines.append("| " + " | ".join(h for _, h in columns) + " |")
    lines.append("|" + "|".join("---" for _ in columns) + "|")
    for row in rows:
        cells = []
        for key, _ in columns:
            v = row.get(key, "")
            if v is None:
                cells.append("-")
            elif isinstance(v, bool):
                cells.append("yes" if v else "**no**")
            elif isinstance(v, float):
                cells.append(f"{v:,.0f}" if abs(v) >= 100 else f"{v:.3g}")
            else:
                cells.append(str(v))
        lines.append("| " + " | ".join(cells) + " |")
    if notes:
        lines += ["", notes.strip()]
    path = out / f"{name}.md"
    path.write_text("\n".join(lines) + "\n")
    return path
