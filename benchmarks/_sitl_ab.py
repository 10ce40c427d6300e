"""bench_sitl.py --parts fly_ab --baseline REV: the int16-actor lockstep flight on the code of an earlier git revision
and on this tree, alternated on the same machine (sitl_fly_ab)."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

from _results import write

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    """A free local UDP port."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _fly_pair_in_processes(tree: str) -> dict:
    """`edgeflight sitl --lockstep` and `edgeflight fly --lockstep` (int16 actor, golden, the
    default mission) as two processes running the code of the source tree `tree`; the CPU
    time of the vehicle's loop thread (its --json) and of the flight loop's thread."""
    import json
    import signal
    import tempfile

    env = dict(os.environ, PYTHONPATH=tree, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    port = free_port()
    vehicle = subprocess.Popen([sys.executable, "-m", "edgeflight_cli.main", "sitl", "--lockstep", "--no-gcs",
                                "--offboard-port", str(port), "--offboard-local-port", "0", "--json"],
                               cwd=tree, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        with tempfile.TemporaryDirectory() as out:
            proc = subprocess.run([sys.executable, "-m", "edgeflight_cli.main", "fly", "--lockstep", "--backend",
                                   "golden", "--connect", f"udpin://127.0.0.1:{port}", "--out", out, "--no-plots",
                                   "--tracker", str(ROOT / "artifacts" / "tracker.ef16"), "--planner",
                                   str(ROOT / "artifacts" / "planner.ef16"), "--json"],
                                  cwd=tree, env=env, capture_output=True, text=True, timeout=570)
        if proc.returncode != 0:
            raise RuntimeError(f"edgeflight fly failed: {proc.stderr.strip()[-300:]}")
        flight = json.loads(proc.stdout)
    finally:
        vehicle.send_signal(signal.SIGTERM)  # ends the run as Ctrl-C: the vehicle prints its counters
        v_out, v_err = vehicle.communicate(timeout=60)
    status = json.loads(v_out)
    return {"sim_s": flight["duration_s"], "vehicle_cpu_s": status["cpu_time_s"],
            "controller_cpu_s": flight["loop_cpu_s"], "wall_s": flight["wall_s"], "outcome": flight["outcome"],
            "pos_err_l1_mean": flight["pos_err_l1_mean"]}


def bench_fly_ab(baseline: str, pairs: int) -> list[dict]:
    """The int16-actor lockstep flight, both processes on the code of git revision `baseline`
    and on this tree, alternated `pairs` times on the same machine (the machine's speed drifts
    between runs: only rows of one run compare)."""
    import tempfile

    base = tempfile.mkdtemp(prefix="bench_sitl_base_")
    archive = subprocess.run(["git", "archive", baseline], cwd=ROOT, capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", base], input=archive, check=True)
    commit = subprocess.run(["git", "rev-parse", "--short", baseline], cwd=ROOT, capture_output=True,
                            text=True).stdout.strip()
    rows = []
    for k in range(pairs):
        for label, tree in ((f"previous ({commit})", base), ("this commit", str(ROOT))):
            r = _fly_pair_in_processes(tree)
            cpu = r["vehicle_cpu_s"] + r["controller_cpu_s"]
            rows.append({"what": f"edgeflight fly --lockstep (int16 actor) + edgeflight sitl --lockstep, {label}",
                         "run": k + 1, **r, "cpu_s": cpu, "x_per_cpu": r["sim_s"] / cpu,
                         "x_real_time": r["sim_s"] / r["wall_s"]})
            print(f"{rows[-1]['what']}: vehicle {r['vehicle_cpu_s']:.2f} s, flight loop {r['controller_cpu_s']:.2f} s",
                  file=sys.stderr)
    shutil.rmtree(base, ignore_errors=True)
    return rows


def write_fly_ab(rows: list, start_load) -> None:
    load = os.getloadavg()
    write("sitl_fly_ab", "SITL lockstep with the int16 actor: previous code against this commit, alternated", rows,
          [("what", "what"), ("run", "run"), ("sim_s", "sim s"), ("wall_s", "wall s"),
           ("x_real_time", "x real time (wall)"), ("vehicle_cpu_s", "vehicle CPU s"),
           ("controller_cpu_s", "flight loop CPU s"), ("x_per_cpu", "sim s per CPU s"),
           ("pos_err_l1_mean", "|p-p_d|_1 mean [m]"), ("outcome", "outcome")],
          notes="Both sides in their own processes on the code of one source tree each (git archive of the "
                "previous revision, and this tree): `edgeflight sitl --lockstep --no-gcs` (rkmk4) and `edgeflight fly "
                "--lockstep --backend golden --no-plots` on the default world, both with this tree's shipped bundles. "
                "CPU: the "
                "vehicle's loop thread (sitl --json cpu_time_s) + the flight loop's thread (fly --json loop_cpu_s). "
                "Runs alternate so that the machine's drift hits both alike. Target >= 40x sim s per CPU s. "
                f"Load average at the start {start_load[0]:.1f}, when done {load[0]:.1f} / {load[1]:.1f} / "
                f"{load[2]:.1f} (1/5/15 min) on {os.cpu_count()} cores.",
          extra={"load_average": load, "load_average_at_start": start_load, "target_x_per_cpu": 40.0})
