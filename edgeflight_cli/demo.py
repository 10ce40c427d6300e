"""`edgeflight demo`: the main job end to end on what ships, with a short summary.

Runs the stages that exist in order, each writing its files under the output folder, and
prints one summary table (and `--json`: one object). A stage reports what it measured, not
what it expects. Later stages (export -> RTL check -> SITL flight) are appended here as they
land; stages whose shipped artifacts are missing say so and are skipped.

Owns: the demo's stages, their order and the summary.
Must not: import torch or a stage at module level; redo a command's work (the export, RTL and
flight stages run `edgeflight` commands as a user would, and a failed one stops the demo).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

import typer

import artifacts
from edgeflight_cli.common import atomic_write, emit_json, output_dir, stderr, user_errors


def _stage_trajectory_layer(out: Path) -> dict:
    """GA gain selection (§3.4.2) and one batch of planner moves through the Riccati layer."""
    import numpy as np

    from uav.gains import select_gains
    from uav.trajectory import rest_state, thrust_cost
    from uav.world import ACTIONS

    gains = select_gains(seed=0)
    start = rest_state(np.zeros((len(ACTIONS), 3)))
    seg = gains.generator.generate(start, ACTIONS.astype(float))
    miss = np.linalg.norm(seg.positions[:, -1] - ACTIONS, axis=1)
    return {
        "ga_scales_QRS": [round(float(s), 4) for s in gains.scales],
        "ga_fitness_initial_best": round(gains.history[0]["best"], 3),
        "ga_fitness_final": round(gains.best_fitness, 3),
        "moves_26_max_miss_m": float(miss.max()),
        "moves_26_thrust_cost_mean_N": float(thrust_cost(seg).mean()),
    }


def _stage_worlds(out: Path) -> dict:
    """Seeded thesis-tier scenarios and a picture of one."""
    import numpy as np

    from edgeflight_cli.uav_cmds import plot_world
    from uav.world import is_solvable, tier_scenarios

    sc = tier_scenarios("thesis", 200, seed=2026)
    plot_world(sc, 0, out / "world.png", "thesis-tier scenario (seed 2026)")
    return {
        "scenarios": len(sc),
        "solvable_fraction": float(np.mean(is_solvable(sc.occupancy, sc.start, sc.target))),
        "obstacle_cells_mean": float(sc.occupancy.reshape(len(sc), -1).sum(1).mean()),
        "plot": str(out / "world.png"),
    }


def _stage_references(out: Path) -> dict:
    """The 800 test references of §4.3.1 and a plot of one per shape."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from uav.references import test_set
    from uav.so3 import orthonormality_error

    refs = test_set(seed=0)
    fig = plt.figure(figsize=(10, 3))
    for i, shape in enumerate(("line", "zshape", "spiral", "circle")):
        k = int(np.flatnonzero(refs.shape == shape)[0])
        ax = fig.add_subplot(1, 4, i + 1, projection="3d")
        ax.plot(*refs.pos[k].T)
        ax.set_title(shape)
        ax.invert_zaxis()
    fig.tight_layout()
    with atomic_write(out / "references.png") as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)
    return {
        "trajectories": len(refs),
        "samples_each": int(refs.pos.shape[1]),
        "max_accel_m_s2": float(np.linalg.norm(refs.acc, axis=-1).max()),
        "max_Rd_orthonormality_error": float(orthonormality_error(refs.rotation).max()),
        "plot": str(out / "references.png"),
    }


def _stage_dynamics(out: Path) -> dict:
    """4096 vehicles, open-loop hover for 2 s at 250 Hz with a §4.3.4 'large' gust each."""
    import numpy as np

    from uav.disturbances import GustSchedule
    from uav.dynamics import Quadrotor, QuadState
    from uav.so3 import orthonormality_error

    model = Quadrotor()
    b, steps, dt = 4096, 500, 0.004
    state = QuadState.hover(b)
    gust = GustSchedule.sample(b, steps, "large", rng=0)
    thrust = np.full(b, model.params.hover_thrust)
    torque = np.zeros((b, 3))
    t0 = time.perf_counter()
    for k in range(steps):
        state = model.step(state, thrust, torque, dt, force=gust.force_at(k))
    wall = time.perf_counter() - t0
    drift = np.linalg.norm(state.position, axis=1)
    return {
        "vehicles": b,
        "steps": steps,
        "vehicle_steps_per_s": b * steps / wall,
        "uncontrolled_drift_after_gust_m_mean": float(drift.mean()),
        "max_R_orthonormality_error": float(orthonormality_error(state.rotation).max()),
    }


ARTIFACTS = artifacts.HERE


class Skipped(Exception):
    """A stage that cannot run because what it needs does not ship yet (said, never hidden)."""


def _cli(*args: str, timeout: float = 900) -> dict:
    """Run `edgeflight ARGS --json` as a user would and return its JSON object."""
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-m", "edgeflight_cli.main", *args, "--json"], capture_output=True,
                          text=True, timeout=timeout)
    if proc.returncode != 0:
        last = (proc.stderr.strip().splitlines() or ["no message"])[-1]
        raise RuntimeError(f"`edgeflight {' '.join(args)}` failed (exit {proc.returncode}): {last}")
    return json.loads(proc.stdout)


def _need(path: Path) -> Path:
    if not path.is_file():
        raise Skipped(f"{path.relative_to(ARTIFACTS.parent)} is not shipped yet")
    return path


def _pick(d: dict, *keys: str) -> dict:
    return {k: d[k] for k in keys if k in d}


def _stage_export_tracker(out: Path) -> dict:
    """Quantize the shipped tracker actor to an int16 bundle (+ ONNX, C, memory images)."""
    res = _cli("export", str(_need(ARTIFACTS / "tracker.pt")), "--out", str(out / "tracker"))
    return {"bundle": str(out / "tracker" / "tracker.ef16"), **_flat(res)}


def _stage_rtl_tracker(out: Path) -> dict:
    """Cycle-accurate simulation of the MAC array running the tracker bundle vs the golden model."""
    bundle = out / "tracker" / "tracker.ef16"
    if not bundle.is_file():
        raise Skipped("no tracker bundle (the export stage did not run)")
    res = _cli("rtl", "verify", str(bundle), "--lanes", "16", "--vectors", "8")
    return _pick(res, "vectors", "mismatches", "cycles_per_inference", "predicted_cycles", "ideal_cycles",
                 "utilization", "sim_cycles_per_s")


def _stage_sitl_flight(out: Path) -> dict:
    """Lockstep SITL mission: the int16 planner (or A* when it does not ship) picks waypoints
    through an obstacle world, the int16 tracker actor flies them via MAVLink, then lands."""
    import socket

    from firmware_sim.sitl import SitlConfig, SitlServer

    tracker = out / "tracker" / "tracker.ef16"
    if not tracker.is_file():
        raise Skipped("no tracker bundle (the export stage did not run)")
    planner_bundle = ARTIFACTS / "planner.ef16"
    planner = str(planner_bundle) if planner_bundle.is_file() else "astar"
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = SitlServer(SitlConfig(offboard_port=port, offboard_local_port=0, gcs_port=None, lockstep=True,
                                   integrator="lie_euler", seed=1)).start()
    try:
        res = _cli("fly", "--connect", f"udpin://127.0.0.1:{port}", "--lockstep", "--backend", "golden",
                   "--tracker", str(tracker), "--planner", planner, "--world-seed", "3", "--out", str(out / "flight"),
                   timeout=600)
    finally:
        server.stop()
    return {"planner": planner if planner == "astar" else "dqn (int16 bundle)",
            **_pick(res, "reached", "collided", "landed", "waypoints", "pos_err_l1_mean", "final_error_m",
                    "loop_latency_ms_p99", "commands_sent", "duration_s"),
            "files": str(out / "flight")}


def _flat(res: dict) -> dict:
    """The scalar numbers of a command's JSON (nested objects are left to its own output)."""
    return {k: v for k, v in res.items() if isinstance(v, (int, float, str, bool)) and not isinstance(v, dict)}


STAGES: list[tuple[str, Callable[[Path], dict]]] = [
    ("trajectory layer", _stage_trajectory_layer),
    ("worlds", _stage_worlds),
    ("references", _stage_references),
    ("dynamics", _stage_dynamics),
    ("export tracker", _stage_export_tracker),
    ("rtl verify tracker", _stage_rtl_tracker),
    ("sitl flight", _stage_sitl_flight),
]


def demo(
    out: Path = typer.Option(Path("demo_out"), help="Folder for the demo's files (plots, summary.json)."),
    json_out: bool = typer.Option(False, "--json", help="Print the summary as one JSON object."),
) -> None:
    """Run the main job end to end on the shipped artifacts and print a short summary."""
    _demo(out, json_out)


def _demo(out: Path, json_out: bool) -> None:
    from rich.table import Table

    output_dir(out, "--out")
    out.mkdir(parents=True, exist_ok=True)
    summary: dict[str, dict] = {}
    for name, stage in STAGES:
        t0 = time.perf_counter()
        try:
            with stderr.status(f"demo: {name} ..."):
                result = stage(out)
        except Skipped as why:
            summary[name] = {"skipped": str(why)}
            stderr.print(f"[yellow]skipped[/] {name}: {why}")
            continue
        result["wall_s"] = round(time.perf_counter() - t0, 2)
        summary[name] = result
        stderr.print(f"[green]done[/] {name} ({result['wall_s']} s)")
    with atomic_write(out / "summary.json") as tmp:
        tmp.write_text(json.dumps(summary, indent=2) + "\n")
    if json_out:
        emit_json(summary)
        return
    table = Table(title=f"edgeflight demo (files in {out}/)")
    table.add_column("stage")
    table.add_column("result")
    for name, result in summary.items():
        table.add_row(name, ", ".join(f"{k}={_fmt(v)}" for k, v in result.items() if k != "plot"))
    stderr.print(table)
    typer.echo(f"demo finished: {len(summary)} stages, summary in {out / 'summary.json'}")


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def register(app: typer.Typer, groups: dict) -> None:
    app.command("demo")(user_errors(demo))
