"""Benchmark of the ARM-side controller loop (`edgeflight fly`).

Measures (the target in brackets):
- loop latency, state in -> command out (the frame's last message parsed -> the setpoint
  sent), p50 / p99 / max over every tracking step of a full lockstep SITL mission, per
  backend [golden: p99 <= 2 ms]. The vehicle (`edgeflight sitl --lockstep`) runs in its own
  process, as it would on the other side of the UART;
- the compute-only cost of one control step (estimator update + prediction, desired state,
  tracker, actuator message packed; no I/O), timed step by step in this process;
- the flight itself: reached, collided, |p - p_d|_1 mean against ground truth, real-time factor.

Tracker bundle for golden / rtl: --tracker, else artifacts/tracker.ef16, else an untrained
actor of the tracker's shape (then the flight cannot fly -- it never lifts off and the
vehicle disarms it -- but every step still runs the full int16 pipeline, so the latency is
that of the shipped network; the table says which it was).

- CTBR (`--parts rates`): the same lockstep mission with `--offboard rates` (SET_ATTITUDE_TARGET,
  body rates + thrust; the vehicle's PX4 rate loop makes the torques): the rates actor's bundle
  (--rates-tracker, else artifacts/tracker_rates.ef16) on golden and, with --rtl, on the RTL
  (rows compared one for one), and the geometric controller's CTBR form. Targets: reached
  without collision, mean tracking error <= 0.2 m, golden and rtl identical row for row.
  Writes fly_rates.{json,md}.
- real time (`--parts realtime`): the same mission against a real-time vehicle process (no
  lockstep: the loop runs on each fresh IMU sample requested at 100 Hz), golden and
  geometric: the control rate achieved [>= 100 Hz] and the latency.

Writes benchmarks/results/fly_latency.{json,md} and fly_path.png / fly_tracking.png (the golden
flight, or geometric when golden could not fly), and fly_realtime.{json,md}.

    .venv/bin/python benchmarks/bench_fly.py [--tracker FILE.ef16] [--planner FILE.ef16] [--rtl] [--quick]
                                             [--parts lockstep,realtime]
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _sitl_ab import free_port as _free_port  # noqa: E402

from _results import RESULTS, write  # noqa: E402

os.environ.setdefault("MAVLINK20", "1")
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TARGET_P99_MS = 2.0


def _world():
    from firmware_sim.controller.mission import WorldFrame

    occ = np.zeros((10, 10, 10), dtype=bool)
    occ[4, 5, 6:10] = True
    occ[5, 3, 8:10] = True
    occ[2, 7, 7:10] = True
    occ[6, 6, 9] = True
    return WorldFrame(occ, np.array([2, 5, 9]), np.array([7, 5, 9]))


def _untrained_tracker(path: str) -> str:
    from export.bundle import write_bundle
    from export.graph import graph_from_layers
    from export.quantize import quantize_graph

    rng = np.random.default_rng(0)
    sizes = (36, 64, 128, 128, 4)
    state, layers = {}, []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        state[f"net.{2 * i}.weight"] = rng.normal(0, 1 / math.sqrt(a), (b, a))
        state[f"net.{2 * i}.bias"] = rng.normal(0, 0.05, b)
        layers.append({"op": "dense", "param": f"net.{2 * i}", "name": f"fc{i + 1}"})
        layers.append({"op": "relu", "name": f"h{i + 1}"} if i < 3 else
                      {"op": "leaky_relu", "slope": 1 / 128, "name": "action"})
    g = graph_from_layers("tracker", "tracker_actor", {"state": (36,)}, layers, state)
    write_bundle(quantize_graph(g, {"state": rng.normal(0, 1.5, (256, 36))}), path)
    return path


def _flight(backend: str, tracker: str | None, planner: str | None, out: str, setpoints: bool = False,
            lockstep: bool = True, offboard: str = "actuator") -> dict:
    """One mission against a vehicle process (lockstep or real time); returns the metrics."""
    from firmware_sim.controller import FlightConfig, fly

    port = _free_port()
    vehicle = subprocess.Popen([sys.executable, "-m", "edgeflight_cli.main", "sitl",
                                "--lockstep" if lockstep else "--realtime", "--offboard-port",
                                str(port), "--offboard-local-port", "0", "--no-gcs", "--integrator", "lie_euler",
                                "--seed", "0"], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        cfg = FlightConfig(world=_world(), connect=f"udpin:127.0.0.1:{port}", lockstep=lockstep, backend=backend,
                           tracker=tracker, planner=planner, setpoints=setpoints, out_dir=out, max_wall_s=1800,
                           connect_timeout_s=60, offboard=offboard)
        return fly(cfg)
    finally:
        vehicle.terminate()
        try:
            vehicle.wait(10)
        except subprocess.TimeoutExpired:
            vehicle.kill()


def _compute_only(backend_name: str, tracker: str | None, steps: int) -> dict:
    """ms per control step without I/O: estimator, desired state, tracker, message packing."""
    from pymavlink.dialects.v20 import common as M

    from firmware_sim.controller.backends import make_backend, normalized_controls
    from firmware_sim.controller.estimation import NavigationFilter
    from firmware_sim.controller.mission import AStarPlanner, mission_trajectory
    from uav.dynamics import QuadState

    world = _world()
    plan = AStarPlanner().plan(world)
    home = np.zeros(3)
    traj = mission_trajectory(world.placed(home), plan, home, 0.0)
    backend = make_backend(backend_name, tracker, dt=0.008)
    nav = NavigationFilter()
    mav = M.MAVLink(None, 245, 191)
    rng = np.random.default_rng(0)
    rot = np.eye(3)
    times = []
    for k in range(steps + 50):
        t = k * 0.008
        p, v, _, _ = traj.sample(t)
        t0 = time.perf_counter()
        nav.update_position(t, p + rng.normal(0, 0.05, 3), v + rng.normal(0, 0.05, 3))
        nav.predict_imu(t, rot, (0.0, 0.0, -9.81))
        ref = traj.reference(t)
        state = QuadState(nav.position[None], nav.velocity[None], rot[None], np.zeros((1, 3)))
        thrust, torque = backend.command(t, state, ref, nav.acceleration)
        M.MAVLink_set_actuator_control_target_message(int(t * 1e6), 0, 1, 1,
                                                      normalized_controls(thrust, torque, backend.params)).pack(mav)
        if k >= 50:
            times.append(1e3 * (time.perf_counter() - t0))
    return {"compute_ms_p50": float(np.percentile(times, 50)), "compute_ms_p99": float(np.percentile(times, 99))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tracker", help="tracker bundle (.ef16) for golden / rtl")
    ap.add_argument("--planner", help="planner bundle (.ef16); default artifacts/planner.ef16, else A*")
    ap.add_argument("--rtl", action="store_true", help="also fly the rtl backend (Verilator; minutes to build)")
    ap.add_argument("--quick", action="store_true", help="golden and geometric only")
    ap.add_argument("--parts", default="lockstep,realtime,rates", help="lockstep, realtime and/or rates")
    ap.add_argument("--rates-tracker", help="rates (CTBR) actor bundle; default artifacts/tracker_rates.ef16")
    args = ap.parse_args()
    parts = {p.strip() for p in args.parts.split(",")}
    if not parts <= {"lockstep", "realtime", "rates"}:
        ap.error("--parts takes lockstep, realtime and/or rates")
    os.chdir(ROOT)
    tmp = tempfile.mkdtemp(prefix="bench_fly_")
    tracker, tracker_kind = args.tracker, f"given: {args.tracker}"
    if tracker is None and (ROOT / "artifacts" / "tracker.ef16").is_file():
        tracker, tracker_kind = str(ROOT / "artifacts" / "tracker.ef16"), "shipped artifacts/tracker.ef16"
    if tracker is None:
        tracker, tracker_kind = _untrained_tracker(os.path.join(tmp, "tracker.ef16")), "untrained (shape only)"
    planner = args.planner or (str(ROOT / "artifacts" / "planner.ef16")
                               if (ROOT / "artifacts" / "planner.ef16").is_file() else None)
    if "realtime" in parts:
        _realtime(tracker, tracker_kind, planner, tmp)
    if "rates" in parts:
        rates = args.rates_tracker or str(ROOT / "artifacts" / "tracker_rates.ef16")
        _rates(rates if Path(rates).is_file() else None, planner, tmp, args.rtl)
    if "lockstep" not in parts:
        shutil.rmtree(tmp, ignore_errors=True)
        return
    runs = [("golden", False), ("geometric", False)]
    if not args.quick:
        runs += [("pid", False), ("setpoints", True)]
    if args.rtl:
        runs.append(("rtl", False))
    rows, flights = [], {}
    for name, setpoints in runs:
        backend = "geometric" if setpoints else name
        out = os.path.join(tmp, name)
        m = _flight(backend, tracker if name in ("golden", "rtl") else None, planner, out, setpoints)
        flights[name] = (m, out)
        row = {
            "backend": name, "tracker": tracker_kind if name in ("golden", "rtl") else "-",
            "planner": f"{m['planner']} ({m['planner_source']})", "steps": m.get("tracking_steps"),
            "p50": m.get("loop_latency_ms_p50"), "p99": m.get("loop_latency_ms_p99"),
            "max": m.get("loop_latency_ms_max"), "outcome": m["outcome"], "reached": m["reached"],
            "collided": "yes" if m["collided"] else "no", "pos_err_l1_mean": m["pos_err_l1_mean"],
            "tracking_err_l1_mean": m.get("tracking_err_l1_mean"), "cpu_p50": m.get("loop_cpu_ms_p50"),
            "cpu_p99": m.get("loop_cpu_ms_p99"), "estimate_err_mean": m.get("estimate_err_mean"),
            "rtf": m.get("real_time_factor"), "rate_hz": m.get("control_rate_hz"),
        }
        if name in ("golden", "geometric", "pid"):
            row.update(_compute_only(name, tracker if name == "golden" else None, 2000))
        if name == "rtl":
            row["rtl"] = m.get("backend_info")
        rows.append(row)
        print(f"{name}: p50 {row['p50']} ms, p99 {row['p99']} ms, {m['outcome']}", file=sys.stderr, flush=True)
    golden = next(r for r in rows if r["backend"] == "golden")
    met = golden["p99"] is not None and golden["p99"] <= TARGET_P99_MS
    show = "golden" if flights["golden"][0]["reached"] else "geometric"
    for src, dst in (("path_3d.png", "fly_path.png"), ("tracking.png", "fly_tracking.png")):
        f = Path(flights[show][1]) / src
        if f.is_file():
            shutil.copyfile(f, RESULTS / dst)
    notes = (f"Lockstep SITL mission (10^3 world, 4 obstacle groups, start and target on the bottom layer), the "
             f"vehicle in its own process (`edgeflight sitl --lockstep`, lie_euler, 125 Hz frames). Latency: the "
             f"frame's HIGHRES_IMU parsed -> SET_ACTUATOR_CONTROL_TARGET (or SET_POSITION_TARGET_LOCAL_NED) sent, "
             f"over the tracking steps (wall clock; 'loop CPU': the controller thread's CPU time over the same "
             f"span, free of the waits other processes cause); compute: one step without I/O, timed in this "
             f"process. Error against ground truth, against the estimate the tracker is given, and the "
             f"estimate's own error (the vehicle's position report carries ~5 cm of correlated error, which "
             f"bounds the truth error of every backend). Target golden p99 <= "
             f"{TARGET_P99_MS:g} ms: {'met' if met else 'MISSED'} ({golden['p99']:.3g} ms wall, "
             f"{golden['cpu_p99']:.3g} ms CPU). Golden tracker: "
             f"{tracker_kind}. Plots fly_path.png / fly_tracking.png: the {show} flight. The machine is shared "
             f"(see the load average): scheduling delays reach the max column, not the compute.")
    write("fly_latency", "Controller loop latency (state in -> command out), lockstep SITL flight", rows,
          [("backend", "backend"), ("tracker", "tracker bundle"), ("planner", "planner"), ("steps", "steps"),
           ("p50", "latency p50 [ms]"), ("p99", "latency p99 [ms]"), ("max", "max [ms]"),
           ("cpu_p50", "loop CPU p50 [ms]"), ("cpu_p99", "loop CPU p99 [ms]"),
           ("compute_ms_p50", "compute p50 [ms]"), ("compute_ms_p99", "compute p99 [ms]"), ("outcome", "outcome"),
           ("collided", "collided"), ("pos_err_l1_mean", "|p-p_d|_1 truth [m]"),
           ("tracking_err_l1_mean", "|p-p_d|_1 estimate [m]"), ("estimate_err_mean", "|p_est-p| [m]"),
           ("rtf", "x real time"), ("rate_hz", "control [Hz]")],
          notes=notes, extra={"target_p99_ms": TARGET_P99_MS, "target_met": met})
    shutil.rmtree(tmp, ignore_errors=True)


def _csv_rows(path: str) -> list[list[str]]:
    """A flight CSV without its timing columns (wall clock and CPU time differ between runs)."""
    import csv

    from firmware_sim.controller.flight_log import TIMING_COLUMNS

    with open(path) as f:
        rows = list(csv.reader(f))
    keep = [i for i, name in enumerate(rows[0]) if name not in TIMING_COLUMNS]
    return [[row[i] for i in keep] for row in rows]


def _rates(tracker: str | None, planner: str | None, tmp: str, rtl: bool) -> None:
    """The lockstep mission flown with --offboard rates (see the module docstring)."""
    runs = [("geometric", None)] + ([("golden", tracker)] + ([("rtl", tracker)] if rtl else []) if tracker else [])
    rows, outs = [], {}
    for name, bundle in runs:
        out = os.path.join(tmp, f"rates_{name}")
        m = _flight(name, bundle, planner, out, offboard="rates")
        outs[name] = out
        rows.append({"backend": name, "tracker": bundle and os.path.relpath(bundle, ROOT) or "-",
                     "outcome": m["outcome"], "reached": m["reached"], "collided": "yes" if m["collided"] else "no",
                     "pos_err_l1_mean": m["pos_err_l1_mean"], "tracking_err_l1_mean": m.get("tracking_err_l1_mean"),
                     "final_error_m": m.get("final_error_m"), "steps": m.get("tracking_steps"),
                     "p99": m.get("loop_latency_ms_p99"), "rate_hz": m.get("control_rate_hz"),
                     "mode": m.get("mode"), "info": m.get("backend_info")})
        print(f"rates {name}: {m['outcome']}, |p-p_d|_1 {m['pos_err_l1_mean']}", file=sys.stderr, flush=True)
    identical = None
    if "rtl" in outs:
        a, b = _csv_rows(os.path.join(outs["golden"], "flight.csv")), _csv_rows(os.path.join(outs["rtl"], "flight.csv"))
        identical = a == b
        rows[-1]["identical_to_golden"] = identical
        rows[-1]["rows_equal_prefix"] = next((i for i, (x, y) in enumerate(zip(a, b)) if x != y), min(len(a), len(b)))
    for r in rows:
        r["target_met"] = bool(r["reached"] and r["collided"] == "no" and r["pos_err_l1_mean"] is not None
                               and r["pos_err_l1_mean"] <= 0.2)
    shown = os.path.relpath(tracker, ROOT) if tracker else "none (no rates bundle; geometric only)"
    notes = (f"Lockstep SITL mission of fly_latency (10^3 world), flown with `--offboard rates`: SET_ATTITUDE_TARGET "
             f"with type_mask ATTITUDE_IGNORE, body rates [rad/s] and collective thrust / 85 N, at every 125 Hz "
             f"frame; the vehicle's PX4-like rate loop (`uav.rate_control`, 250 Hz) turns the rates into torques. "
             f"Rates actor: {shown}. Target per flight: reached, no "
             f"collision, mean |p - p_d|_1 (ground truth) <= 0.2 m (target_met). rtl vs golden CSV identical "
             f"row for row (timing columns dropped): {identical if identical is not None else 'not run (no --rtl)'}.")
    write("fly_rates", "CTBR offboard (--offboard rates) lockstep SITL flight", rows,
          [("backend", "backend"), ("tracker", "tracker bundle"), ("outcome", "outcome"), ("collided", "collided"),
           ("pos_err_l1_mean", "|p-p_d|_1 truth [m]"), ("tracking_err_l1_mean", "|p-p_d|_1 estimate [m]"),
           ("final_error_m", "final error [m]"), ("steps", "steps"), ("p99", "latency p99 [ms]"),
           ("rate_hz", "control [Hz]"), ("target_met", "target met")],
          notes=notes, extra={"golden_rtl_identical": identical})


def _realtime(tracker: str, tracker_kind: str, planner: str | None, tmp: str) -> None:
    rows = []
    for name in ("golden", "geometric"):
        m = _flight(name, tracker if name == "golden" else None, planner, os.path.join(tmp, f"rt_{name}"),
                    lockstep=False)
        rows.append({"backend": name, "tracker": tracker_kind if name == "golden" else "-",
                     "rate_hz": m.get("control_rate_hz"), "p50": m.get("loop_latency_ms_p50"),
                     "p99": m.get("loop_latency_ms_p99"), "cpu_p50": m.get("loop_cpu_ms_p50"),
                     "cpu_p99": m.get("loop_cpu_ms_p99"), "outcome": m["outcome"],
                     "collided": "yes" if m["collided"] else "no",
                     "pos_err_l1_mean": m["pos_err_l1_mean"], "tracking_err_l1_mean": m.get("tracking_err_l1_mean")})
        print(f"realtime {name}: {rows[-1]['rate_hz']} Hz, p99 {rows[-1]['p99']} ms, {m['outcome']}", file=sys.stderr,
              flush=True)
    met = all(r["rate_hz"] is not None and r["rate_hz"] >= 100.0 for r in rows)
    notes = ("The same mission against `edgeflight sitl --realtime` (its own process, 250 Hz physics, lie_euler): "
             "the controller requests HIGHRES_IMU, ATTITUDE_QUATERNION and LOCAL_POSITION_NED at 125 Hz (1.25 x the "
             "100 Hz control rate) and runs "
             "on each fresh IMU sample, with a wall-clock fallback after 1.5 periods. Latency: from the start of "
             "the step to the datagram sent. Control rate (tracking steps per vehicle second) target >= 100 Hz: "
             f"{'met' if met else 'MISSED'}. The machine is shared (see the load average): in real time every "
             "scheduling delay is a delay of the loop, and of the vehicle process.")
    write("fly_realtime", "Controller loop in real time (no lockstep)", rows,
          [("backend", "backend"), ("tracker", "tracker bundle"), ("rate_hz", "control [Hz]"),
           ("p50", "latency p50 [ms]"), ("p99", "latency p99 [ms]"), ("cpu_p50", "CPU p50 [ms]"),
           ("cpu_p99", "CPU p99 [ms]"), ("outcome", "outcome"), ("collided", "collided"),
           ("pos_err_l1_mean", "|p-p_d|_1 truth [m]"), ("tracking_err_l1_mean", "|p-p_d|_1 estimate [m]")],
          notes=notes, extra={"target_rate_hz": 100.0, "target_met": met})


if __name__ == "__main__":
    main()
