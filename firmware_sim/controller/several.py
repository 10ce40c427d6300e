"""`edgeflight fly --instances N`: several vehicles flying one world, one controller loop each.

Owns `vehicle_world` (vehicle i's mission in the shared world), `vehicle_config` (vehicle
i's FlightConfig: its PX4 multi-instance port, world, seed and output folder) and
`fly_several` (prepare every flight, run each `Flight` loop in its own thread of this
process, then write the outputs and a summary with the vehicles' least separation).
Must not: fly a vehicle itself (that is `fly.Flight`'s), import torch.

The fleet convention is `edgeflight sitl --instances N`'s (PX4's): vehicle i sends its
offboard telemetry to port 14540 + i, and its home is `instance_spacing` x i metres east of
vehicle 0's. One world: the obstacle grid is placed once in that shared frame; vehicle i's
start and target are vehicle 0's moved by the same i x spacing east (a whole number of
cells), so its start cell is again above its own home and the grids of all vehicles coincide
(up to each vehicle's own estimate of its home, a few cm). The loops share nothing but the
process: each waits on its own socket, so one vehicle's frame never waits for another's
controller beyond the interpreter's lock. A lockstep fleet advances only when every vehicle
has answered its frame, so a vehicle whose flight is over keeps answering with idle controls
(`Flight.run(linger=...)`) until the last flight has ended.
"""

from __future__ import annotations

import dataclasses
import threading
from pathlib import Path

import numpy as np

from firmware_sim.controller.config import FlightConfig
from firmware_sim.controller.link import parse_connection
from firmware_sim.controller.mission import WorldFrame
from firmware_sim.controller.phases import TERMINAL
from uav.errors import InputError

__all__ = ["vehicle_world", "vehicle_config", "fly_several", "min_separation"]


def _cells(spacing: float, cell_size: float) -> int:
    cells = spacing / cell_size
    if abs(cells - round(cells)) > 1e-9 or round(cells) < 1:
        raise InputError(f"instance-spacing {spacing:g} m must be a whole number of cells of {cell_size:g} m "
                         f"(so that every vehicle's start cell is above its home)")
    return int(round(cells))


def vehicle_world(world: WorldFrame, index: int, spacing: float) -> WorldFrame:
    """Vehicle `index`'s unplaced world: the same grid, start and target `index` x spacing east
    (InputError when they leave the grid, hit an obstacle or lose their free column)."""
    shift = np.array([0, _cells(spacing, world.cell_size) * index, 0])
    try:
        out = WorldFrame(world.occupancy, world.start + shift, world.target + shift, world.cell_size)
        out.check_flyable()
    except InputError as exc:
        raise InputError(f"vehicle {index} ({index * spacing:g} m east of vehicle 0) cannot fly this world: "
                         f"{exc}") from None
    return out


def vehicle_config(config: FlightConfig, index: int) -> FlightConfig:
    """Vehicle `index`'s FlightConfig (one vehicle): port + index, its world, seed + index, out_dir/vehicle_<index>."""
    device, _ = parse_connection(config.connect)
    scheme, host, port = device.split(":")
    if scheme not in ("udpin", "udpout") or int(port) + index > 65535:
        raise InputError(f"--instances needs a UDP connection (vehicle i on port + i), got {config.connect!r}")
    out = str(Path(config.out_dir) / f"vehicle_{index}") if config.out_dir else None
    return dataclasses.replace(config, world=vehicle_world(config.world, index, config.instance_spacing),
                               connect=f"{scheme}:{host}:{int(port) + index}", seed=config.seed + index,
                               out_dir=out, instances=1)


def min_separation(records, spacing: float):
    """(least distance [m], vehicle time [s], (i, j)) between any two vehicles at a common
    vehicle time (ground truth where the vehicle sent it, else the estimate; vehicle i's
    local frame is i x spacing east of vehicle 0's), or None with fewer than two tracks."""
    tracks = []
    for i, rec in enumerate(records):
        t = rec.column("t") if len(rec) else np.zeros(0)
        p = rec.array("truth_x", "truth_y", "truth_z") if len(rec) else np.zeros((0, 3))
        est = rec.array("x", "y", "z") if len(rec) else np.zeros((0, 3))
        p = np.where(np.isfinite(p), p, est) + np.array([0.0, spacing * i, 0.0])
        tracks.append({int(round(1e3 * ti)): row for ti, row in zip(t, p)})
    best = None
    for i in range(len(tracks)):
        for j in range(i + 1, len(tracks)):
            common = sorted(tracks[i].keys() & tracks[j].keys())
            if not common:
                continue
            d = np.linalg.norm(np.array([tracks[i][k] for k in common]) - np.array([tracks[j][k] for k in common]),
                               axis=1)
            k = int(np.argmin(d))
            if best is None or d[k] < best[0]:
                best = (float(d[k]), common[k] * 1e-3, (i, j))
    return best


def fly_several(config: FlightConfig, on_phase=None) -> dict:
    """Fly `config.instances` vehicles (module docstring); returns {"vehicles": [metrics of
    each], "reached", "outcome", "min_separation_m", ...}. on_phase(index, previous, new)."""
    from firmware_sim.controller.fly import prepare
    from firmware_sim.controller.results import write_outputs

    n = config.instances
    configs = [vehicle_config(config, i) for i in range(n)]  # every world checked before anything opens
    flights = []
    try:
        for i, cfg in enumerate(configs):
            hook = (lambda prev, new, i=i: on_phase(i, prev, new)) if on_phase is not None else None
            flights.append(prepare(cfg, on_phase=hook))
    except BaseException:
        for f in flights:
            f.link.close()
        raise
    results: list = [None] * n
    errors: list = []

    def others_flying() -> bool:  # a lockstep fleet's clock waits for every vehicle's answer
        return any(f.phase not in TERMINAL for f in flights)

    def run(i):
        try:
            results[i] = flights[i].run(linger=others_flying)
        except BaseException as exc:  # reported after the others have finished
            errors.append(exc)
            for f in flights:
                f.stop()

    threads = [threading.Thread(target=run, args=(i,), name=f"flight-{i}", daemon=True) for i in range(n)]
    for th in threads:
        th.start()
    try:
        for th in threads:
            while th.is_alive():
                th.join(0.2)
    except KeyboardInterrupt:
        for f in flights:
            f.stop()
        for th in threads:
            th.join(5.0)
        raise
    if errors:
        raise errors[0]
    for i, (cfg, flight, metrics) in enumerate(zip(configs, flights, results)):
        metrics["instance"] = i
        metrics["connect"] = cfg.connect
        if cfg.out_dir:
            write_outputs(flight, metrics, cfg.out_dir, cfg.plots)
    sep = min_separation([f.record for f in flights], config.instance_spacing)
    reached = all(m.get("reached") for m in results)
    return {"instances": n, "instance_spacing_m": config.instance_spacing, "reached": reached,
            "outcome": "reached" if reached else "; ".join(f"vehicle {i}: {m['outcome']}" for i, m in
                                                           enumerate(results) if not m.get("reached")),
            "collided": any(m.get("collided") for m in results),
            "min_separation_m": sep[0] if sep else None, "min_separation_t_s": sep[1] if sep else None,
            "min_separation_pair": list(sep[2]) if sep else None,
            "duration_s": max((m.get("duration_s") or 0.0) for m in results),
            "wall_s": max((m.get("wall_s") or 0.0) for m in results),
            "loop_cpu_s": sum((m.get("loop_cpu_s") or 0.0) for m in results),
            "vehicles": results, "final_phase": "aborted" if any(m.get("final_phase") == "aborted" for m in results)
            else "landed"}

