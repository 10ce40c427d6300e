"""How fast and how small every refusal of bad input is: each case of the hardening corpus
(tests/hardening/hardening_corpus.py: valid-CRC bundles with absurd shapes, lists where names
belong, deep nesting, truncations, bit flips, NaN/inf/0-row/bomb arrays, flipped or digest-less
checkpoints, hostile output paths, huge counts) run as `edgeflight ...` in a fresh process.

Per case: exit status, stderr lines, whether the one line starts with `error:`, a traceback,
whether the outputs the case names were left untouched, wall time and peak resident memory of
the process (GNU time's maximum resident set size; interpreter start and imports included). Targets: every
refusal exit 2 in one line with outputs untouched, < 10 s and < 1 GB. Writes
benchmarks/results/hardening.{json,md}.

    .venv/bin/python benchmarks/bench_hardening.py            # every case
    .venv/bin/python benchmarks/bench_hardening.py --quick    # light cases only, results/quick/
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE.parent / "tests" / "hardening"))
import _results  # noqa: E402

GNU_TIME = "/usr/bin/time"
TIME_TARGET_S = 10.0
MEMORY_TARGET_MB = 1024.0


def peak_rss_mb(args: list, timeout: float) -> tuple[dict, float]:
    """`edgeflight ARGS` in a fresh process: its exit status, stdout, stderr, wall seconds, and
    its own peak resident memory in MB and CPU seconds (user + system). The child is started
    by GNU time (a small process, so the peak is the command's, not this script's address
    space copied at fork), which writes the child's ru_maxrss (KiB) and CPU times to a file."""
    env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    with tempfile.TemporaryDirectory() as d:
        rss = Path(d) / "rss"
        cmd = [GNU_TIME, "-q", "-f", "%M %U %S", "-o", str(rss), sys.executable, "-m", "edgeflight_cli.main",
               *map(str, args)]
        t0 = time.perf_counter()
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=timeout)
            res = {"exit": proc.returncode, "stdout": proc.stdout, "stderr": proc.stderr, "hung": False}
        except subprocess.TimeoutExpired as exc:
            res = {"exit": None, "stdout": str(exc.stdout or ""), "stderr": str(exc.stderr or ""), "hung": True}
        res["wall_s"] = time.perf_counter() - t0
        fields = (rss.read_text().strip().splitlines() or [""])[-1].split() if rss.exists() else []
        peak = float(fields[0]) / 1024.0 if len(fields) == 3 else float("nan")
        res["cpu_s"] = float(fields[1]) + float(fields[2]) if len(fields) == 3 else float("nan")
    return res, peak


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="only the cases that refuse before loading a model")
    ap.add_argument("--timeout", type=float, default=60.0, help="seconds before a case counts as a hang")
    a = ap.parse_args()
    if not Path(GNU_TIME).is_file():
        raise SystemExit(f"{GNU_TIME} (GNU time, Debian package 'time') is needed to measure peak memory")
    if a.quick:
        _results.use_quick()
    import hardening_corpus as corpus

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        cases = corpus.build(Path(tmp))
        if a.quick:
            cases = [c for c in cases if not c.heavy]
        for i, case in enumerate(cases):
            before = corpus.snapshot(case.keep)
            res, peak = peak_rss_mb(case.args, a.timeout)
            lines = res["stderr"].strip().splitlines()
            row = {"case": case.name, "finding": case.finding, "exit": res["exit"], "stderr_lines": len(lines),
                   "one_error_line": len(lines) == 1 and lines[0].startswith("error:"),
                   "traceback": "Traceback" in res["stderr"], "stdout_empty": res["stdout"] == "",
                   "untouched": corpus.snapshot(case.keep) == before, "hung": res["hung"],
                   "wall_s": round(res["wall_s"], 3), "cpu_s": round(res["cpu_s"], 2), "peak_mb": round(peak, 1),
                   "message": lines[-1][:160] if lines else ""}
            row["ok"] = (row["exit"] == 2 and row["one_error_line"] and not row["traceback"] and row["untouched"]
                         and row["stdout_empty"] and row["wall_s"] < TIME_TARGET_S
                         and row["peak_mb"] < MEMORY_TARGET_MB)
            rows.append(row)
            print(f"[{i + 1}/{len(cases)}] {case.name}: exit {row['exit']}, {row['wall_s']:.2f} s "
                  f"({row['cpu_s']:.2f} s CPU), "
                  f"{row['peak_mb']:.0f} MB{'' if row['ok'] else '  <-- FAILS THE CONTRACT'}", file=sys.stderr)
    bad = [r["case"] for r in rows if not r["ok"]]
    walls = sorted(r["wall_s"] for r in rows)
    summary = {"cases": len(rows), "contract_met": len(rows) - len(bad), "failing": bad,
               "tracebacks": sum(r["traceback"] for r in rows), "hangs": sum(r["hung"] for r in rows),
               "accepted_exit_0": sum(r["exit"] == 0 for r in rows),
               "outputs_changed": sum(not r["untouched"] for r in rows),
               "max_wall_s": max(walls), "median_wall_s": walls[len(walls) // 2],
               "max_cpu_s": max(r["cpu_s"] for r in rows),
               "max_peak_mb": max(r["peak_mb"] for r in rows), "time_target_s": TIME_TARGET_S,
               "memory_target_mb": MEMORY_TARGET_MB}
    _results.write("hardening", "Refusing bad input: every corpus case in a fresh process", rows,
                   [("case", "case"), ("finding", "finding"), ("exit", "exit"), ("stderr_lines", "stderr lines"),
                    ("untouched", "outputs untouched"), ("wall_s", "wall s"), ("cpu_s", "CPU s"),
                    ("peak_mb", "peak MB"),
                    ("ok", "contract met")],
                   notes=(f"{summary['contract_met']} of {summary['cases']} cases meet the contract (exit 2, one "
                          f"`error:` line, no traceback, outputs untouched, < {TIME_TARGET_S:g} s, "
                          f"< {MEMORY_TARGET_MB:g} MB); tracebacks {summary['tracebacks']}, hangs {summary['hangs']}, "
                          f"exit 0 {summary['accepted_exit_0']}, outputs changed {summary['outputs_changed']}; "
                          f"wall time per refusal median {summary['median_wall_s']:.2f} s, max "
                          f"{summary['max_wall_s']:.2f} s (CPU max {summary['max_cpu_s']:.2f} s: the machine is "
                          "shared, wall time includes waiting for a core); peak memory max "
                          f"{summary['max_peak_mb']:.0f} MB "
                          "(interpreter start and imports included; 'finding' numbers the findings of the "
                          "hardening review)."),
                   extra={"summary": summary})


if __name__ == "__main__":
    main()
