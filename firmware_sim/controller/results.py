"""The results of one flight of `edgeflight fly`: its metrics and the files it leaves behind.

Owns `flight_results` (the metrics dict of `edgeflight fly --json`: the flight's outcome,
plan, counters and events on top of `flight_log.flight_metrics` of its record) and
`write_outputs` (flight.csv, the plots and metrics.json next to the flight's .tlog).
Must not: talk MAVLink or change the flight; import torch.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from firmware_sim.controller.flight_log import TRACKING_PHASES, flight_metrics, write_csv, write_plots
from firmware_sim.controller.phases import Phase
from uav.plain import to_plain

__all__ = ["flight_results", "write_outputs"]


def flight_results(flight) -> dict:
    """The metrics of `flight` (a `fly.Flight`, finished or not)."""
    v = flight.vehicle
    m = flight_metrics(flight.record, flight.world, "HIL_STATE_QUATERNION")
    t_end = flight.t_disarmed if flight.t_disarmed is not None else v.vt
    info = flight.backend.info() if flight.backend is not None else {"backend": "setpoints"}
    plan = flight.plan
    out = {
        "reached": bool(flight.reached),
        "collided": bool(m.get("collided", False)),
        "pos_err_l1_mean": m.get("pos_err_l1_mean"),
        "loop_latency_ms_p99": m.get("loop_latency_ms_p99"),
        "commands_sent": int(flight.commands_sent),
        "duration_s": (t_end - flight.t_armed) if (flight.t_armed is not None and t_end is not None) else None,
        "outcome": flight.outcome or flight.phase.value,
        "landed": flight.phase == Phase.LANDED,
        "final_phase": flight.phase.value,
        "final_error_m": flight.final_error,
        "crashed": v.crashed,
        "mode": "setpoints" if flight.cfg.setpoints else flight.cfg.offboard,
        "lockstep": flight.cfg.lockstep,
        "backend": info.pop("backend"),
        "backend_info": info,
        "planner": plan.planner,
        "planner_source": flight.planner_source,
        "plan_outcome": plan.outcome,
        "waypoints": plan.waypoints,
        "plan_cells": plan.cells.tolist(),
        "plan_decisions": plan.decisions,
        "plan_rejected_collisions": plan.rejected_collisions,
        "plan_loops": plan.loops,
        "planner_decision_ms_p50": float(np.median(plan.decision_ms)) if plan.decision_ms else None,
        "restarts": flight.restarts,
        "holds": flight.holds,
        "bad_messages": flight.bad_messages,
        "rx_messages": flight.link.rx_messages,
        "tx_messages": flight.link.tx_messages,
        "wall_s": time.monotonic() - flight.wall_start,
        "loop_cpu_s": flight.loop_cpu_s,  # CPU of the loop's thread over run(): no start-up, no files
    }
    out.update({k: val for k, val in m.items() if k not in out})
    if out["duration_s"] is not None and out["wall_s"] > 0:
        out["real_time_factor"] = out["duration_s"] / out["wall_s"]
    record = flight.record
    steps = m.get("tracking_steps") or 0
    track_t = record.column("t")[np.isin(record.column("phase"), TRACKING_PHASES)] if len(record) else np.zeros(0)
    out["control_rate_hz"] = (float((steps - 1) / (track_t[-1] - track_t[0])) if steps > 1 and
                              track_t[-1] > track_t[0] else None)
    out["events"] = flight.events[-60:]
    out["statustext"] = v.statustext[-15:]
    return out


def write_outputs(flight, metrics: dict, out_dir, plots: bool = True) -> None:
    """flight.csv, path_3d.png and tracking.png (with `plots` and a non-empty record) and
    metrics.json in `out_dir` (where the flight wrote flight.tlog); `metrics["files"]` lists them."""
    out = Path(out_dir)
    write_csv(flight.record, out / "flight.csv")
    files = [str(out / "flight.tlog"), str(out / "flight.csv")]
    if plots and len(flight.record):
        planned = flight.traj.positions() if flight.traj is not None else None
        files += write_plots(flight.record, flight.world, planned, str(out),
                             title=f"{metrics['backend']} / {metrics['planner']}: {metrics['outcome']}")
    metrics["files"] = files + [str(out / "metrics.json")]
    (out / "metrics.json").write_text(json.dumps(to_plain(metrics), indent=2))
