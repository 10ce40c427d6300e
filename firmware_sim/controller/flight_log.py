"""What a flight of `edgeflight fly` leaves behind: the CSV of states and commands, the plots,
and the metrics computed from the record.

Owns `FlightRecord` (one row per control step: time, phase, estimate, ground truth when the
vehicle sends it, reference, command, loop latency), `flight_metrics` (the numbers of
`edgeflight fly --json`) and the writers `write_csv`, `write_plots` (matplotlib, Agg).
Must not: talk MAVLink or run the control loop, import torch.
"""

from __future__ import annotations

import csv
import math

import numpy as np

from firmware_sim.controller.phases import TRACKING

__all__ = ["FlightRecord", "TRACKING_PHASES", "TIMING_COLUMNS", "flight_metrics", "write_csv", "write_plots"]

TRACKING_PHASES = tuple(p.value for p in TRACKING)  # the names in the record's phase column
COLUMNS = ("t", "phase", "x", "y", "z", "vx", "vy", "vz", "truth_x", "truth_y", "truth_z", "ref_x", "ref_y",
           "ref_z", "ref_vx", "ref_vy", "ref_vz", "ref_ax", "ref_ay", "ref_az", "thrust_n", "torque_x", "torque_y",
           "torque_z", "u_roll", "u_pitch", "u_yaw", "u_thrust", "latency_ms", "cpu_ms")
TIMING_COLUMNS = ("latency_ms", "cpu_ms")  # wall clock and CPU time of a step: the non-deterministic columns
_NAN3 = (math.nan, math.nan, math.nan)


class FlightRecord:
    """Rows of one flight, appended by the control loop (floats; NaN where not applicable)."""

    def __init__(self):
        self.rows: list[tuple] = []

    def add(self, t, phase, position, velocity, truth, ref_pos, ref_vel, ref_acc, thrust, torque, controls,
            latency_ms, cpu_ms=math.nan) -> None:
        self.rows.append((float(t), phase, *map(float, position), *map(float, velocity),
                          *map(float, truth if truth is not None else _NAN3),
                          *map(float, ref_pos if ref_pos is not None else _NAN3),
                          *map(float, ref_vel if ref_vel is not None else _NAN3),
                          *map(float, ref_acc if ref_acc is not None else _NAN3),
                          float(thrust), *map(float, torque), *map(float, controls[:4]), float(latency_ms),
                          float(cpu_ms)))

    def __len__(self) -> int:
        return len(self.rows)

    def column(self, name: str) -> np.ndarray:
        i = COLUMNS.index(name)
        if name == "phase":
            return np.array([r[i] for r in self.rows], dtype=object)
        return np.array([r[i] for r in self.rows], dtype=float)

    def array(self, *names) -> np.ndarray:
        return np.stack([self.column(n) for n in names], axis=-1) if self.rows else np.zeros((0, len(names)))


def _pct(values, q) -> float | None:
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return float(np.percentile(v, q)) if v.size else None


def flight_metrics(record: FlightRecord, world=None, truth_source: str = "estimate") -> dict:
    """Tracking error, latency and collision numbers of a record.

    pos_err_l1_mean: mean over control steps of the tracking phases (takeoff, mission,
    settle, hold) of |p - p_d|_1 [m], p the ground truth when the vehicle sent it, else the
    estimate; tracking_err_l1_mean: the same against the estimate (what the tracker itself
    achieves on the state it is given; the difference is the estimation error). collided:
    the polyline of those positions (all phases) enters an obstacle cell of `world` (exact
    voxel traversal); min_clearance_m: the least distance from it to an obstacle cell's box.
    loop latency: state in (the frame's last message parsed) -> command out (sent), wall
    clock, over the steps where a tracker ran; loop_cpu_ms: the CPU time of the controller's
    thread over the same span (what the step costs without the waits a shared machine adds).
    """
    out: dict = {"control_steps": len(record)}
    if not len(record):
        return {**out, "pos_err_l1_mean": None, "pos_err_max": None, "loop_latency_ms_p50": None,
                "loop_latency_ms_p99": None, "collided": False, "min_clearance_m": None}
    phase = record.column("phase")
    est = record.array("x", "y", "z")
    truth = record.array("truth_x", "truth_y", "truth_z")
    have_truth = np.all(np.isfinite(truth), axis=1)
    pos = np.where(have_truth[:, None], truth, est)
    ref = record.array("ref_x", "ref_y", "ref_z")
    tracking = np.isin(phase, TRACKING_PHASES) & np.all(np.isfinite(ref), axis=1)
    err = np.abs(pos - ref).sum(axis=1)
    err_est = np.abs(est - ref).sum(axis=1)
    mission = tracking & (phase == "mission")
    lat = record.column("latency_ms")[tracking]
    cpu = record.column("cpu_ms")[tracking]
    out.update(
        pos_err_l1_mean=float(err[tracking].mean()) if tracking.any() else None,
        pos_err_l1_mean_mission=float(err[mission].mean()) if mission.any() else None,
        tracking_err_l1_mean=float(err_est[tracking].mean()) if tracking.any() else None,
        pos_err_max=float(np.linalg.norm(pos - ref, axis=1)[tracking].max()) if tracking.any() else None,
        estimate_err_mean=(float(np.linalg.norm(est - truth, axis=1)[have_truth].mean()) if have_truth.any()
                           else None),
        loop_latency_ms_p50=_pct(lat, 50), loop_latency_ms_p99=_pct(lat, 99),
        loop_latency_ms_max=_pct(lat, 100),
        loop_cpu_ms_p50=_pct(cpu, 50), loop_cpu_ms_p99=_pct(cpu, 99),
        tracking_steps=int(tracking.sum()),
        truth_source=truth_source if have_truth.any() else "estimate",
    )
    if world is not None:
        entered = world.obstacle_cells_entered(pos)
        clearance = world.obstacle_clearance(pos)
        out["collided"] = bool(len(entered))
        out["obstacle_cells_entered"] = [list(map(int, c)) for c in entered]
        finite = clearance[np.isfinite(clearance)]
        out["min_clearance_m"] = float(finite.min()) if finite.size else None
    return out


def write_csv(record: FlightRecord, path) -> None:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(COLUMNS)
        for row in record.rows:
            w.writerow([row[0], row[1], *(f"{v:.6g}" for v in row[2:])])


def write_plots(record: FlightRecord, world, planned_ned, out_dir, title: str = "") -> list[str]:
    """path_3d.png (flown and planned path, obstacle cells), tracking.png (position error and
    thrust over time). Returns the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    phase = record.column("phase")
    t = record.column("t")
    est = record.array("x", "y", "z")
    truth = record.array("truth_x", "truth_y", "truth_z")
    have = np.all(np.isfinite(truth), axis=1)
    pos = np.where(have[:, None], truth, est)
    ref = record.array("ref_x", "ref_y", "ref_z")

    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    if world is not None and world.occupancy.any():
        n, c = world.size, world.cell_size
        edges = (np.arange(n + 1) - 0.5) * c
        gx, gy, gz = np.meshgrid(edges + world.origin[0], edges + world.origin[1], edges + world.origin[2],
                                 indexing="ij")
        ax.voxels(gx, gy, -gz, world.occupancy, facecolors=(0.5, 0.5, 0.5, 0.25), edgecolor=(0.3, 0.3, 0.3, 0.3))
        for cell, colour, label in ((world.start, "tab:green", "start"), (world.target, "tab:red", "target")):
            p = world.cell_centre_ned(cell)
            ax.scatter([p[0]], [p[1]], [-p[2]], color=colour, s=40, label=label)
    if planned_ned is not None and len(planned_ned):
        ax.plot(planned_ned[:, 0], planned_ned[:, 1], -planned_ned[:, 2], "--", color="tab:blue", lw=1,
                label="desired")
    if len(pos):
        ax.plot(pos[:, 0], pos[:, 1], -pos[:, 2], color="tab:orange", lw=1.5,
                label="flown (truth)" if have.any() else "flown (estimate)")
    ax.set_xlabel("north [m]")
    ax.set_ylabel("east [m]")
    ax.set_zlabel("up [m]")
    ax.set_title(title or "edgeflight fly")
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    path = f"{out_dir}/path_3d.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    files.append(path)

    fig, axes = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    tracking = np.isin(phase, TRACKING_PHASES)
    err = np.where(tracking, np.abs(pos - ref).sum(axis=1), np.nan)
    axes[0].plot(t, err, lw=1)
    axes[0].set_ylabel("|p - p_d|_1 [m]")
    axes[0].grid(alpha=0.3)
    axes[1].plot(t, record.column("thrust_n"), lw=1)
    axes[1].set_ylabel("thrust [N]")
    axes[1].set_xlabel("vehicle time [s]")
    axes[1].grid(alpha=0.3)
    for a in axes:  # shade the phases
        start = 0
        for i in range(1, len(phase) + 1):
            if i == len(phase) or phase[i] != phase[start]:
                if phase[start] in ("mission", "hold"):
                    a.axvspan(t[start], t[i - 1], color="tab:green" if phase[start] == "mission" else "tab:red",
                              alpha=0.08)
                start = i
    axes[0].set_title(title or "tracking")
    fig.tight_layout()
    path = f"{out_dir}/tracking.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    files.append(path)
    return files
