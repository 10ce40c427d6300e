"""`edgeflight fly`: the ARM-side controller loop against a MAVLink vehicle.

Owns: the options of `edgeflight fly` (they are `firmware_sim.controller.fly.FlightConfig`'s
fields, checked by tests/cli) and the world the flight takes place in (`build_world`).
Must not: import firmware_sim at module level (it loads inside the command); import torch.
"""

from __future__ import annotations

from pathlib import Path

import typer

from artifacts import shipped
from edgeflight_cli.common import InputError, emit_json, input_file, stderr, user_errors

DEFAULT_PLANNER = shipped("planner.ef16")
DEFAULT_TRACKER = shipped("tracker.ef16")
DEFAULT_RATES_TRACKER = shipped("tracker_rates.ef16")


def _int_range(text: str, what: str):
    parts = [p.strip() for p in str(text).split(",")]
    try:
        vals = [int(p) for p in parts]
    except ValueError:  # int() of a malformed number
        raise InputError(f"{what} must be an integer or LO,HI, got {text!r}") from None
    if len(vals) == 1:
        return vals[0]
    if len(vals) != 2 or vals[0] > vals[1] or vals[0] < 0:
        raise InputError(f"{what} must be an integer or LO,HI with 0 <= LO <= HI, got {text!r}")
    return tuple(vals)


def build_world(scenario_file: str | None, scenario_index: int, world_seed: int, grid: int, obstacles: str,
                rooms: bool, min_distance: float, cell_size: float, attempts: int = 200):
    """The (unplaced) WorldFrame of the flight and a description of where it came from.

    A scenario file is used as it is (InputError when the vehicle cannot climb to its start
    or land below its target); generated worlds are drawn from the seed until one is
    flyable (free columns below start and target), and the draw's index is reported.
    """
    import numpy as np

    from firmware_sim.controller.mission import WorldFrame
    from uav.world import generate_scenarios, load_scenario_file, room_world

    if scenario_file:
        sc = load_scenario_file(str(input_file(scenario_file, "scenario file")))
        if not 0 <= scenario_index < len(sc):
            raise InputError(f"--scenario-index {scenario_index} outside the file's {len(sc)} scenarios")
        world = WorldFrame(sc.occupancy[scenario_index], sc.start[scenario_index], sc.target[scenario_index],
                           cell_size)
        world.check_flyable()
        return world, {"source": str(scenario_file), "index": scenario_index}
    if not 3 <= grid <= 32:
        raise InputError(f"--grid must be in 3..32 cells, got {grid}")
    rng = np.random.default_rng(world_seed)
    count = _int_range(obstacles, "--obstacles")
    for draw in range(attempts):
        if rooms:
            sc = room_world(1, rng, size=grid, min_distance=min_distance)
        else:
            sc = generate_scenarios(1, rng, size=grid, obstacles=count, min_distance=min_distance)
        world = WorldFrame(sc.occupancy[0], sc.start[0], sc.target[0], cell_size)
        if not (world.column_blocked(world.start) or world.column_blocked(world.target)):
            return world, {"source": "rooms" if rooms else "random cells", "seed": world_seed, "draw": draw,
                           "obstacles": int(world.occupancy.sum())}
    raise InputError(f"no flyable world (free columns below start and target) in {attempts} draws of seed {world_seed}")


def fly(
    connect: str = typer.Option("udpin://127.0.0.1:14540",
                                help="MAVLink connection: udpin://HOST:PORT, udpout://HOST:PORT, tcp://HOST:PORT, "
                                     "serial:///dev/DEVICE:BAUD (udpin://0.0.0.0:PORT listens on every interface)."),
    signing_key: str = typer.Option(None, help="MAVLink 2 signing: 64 hex digits or a passphrase of 8 characters or "
                                               "more (SHA-256), as the vehicle's; left out: no signing."),
    lockstep: bool = typer.Option(False, "--lockstep/--realtime",
                                  help="Answer the vehicle's lockstep frames (edgeflight sitl --lockstep)."),
    lockstep_hz: float = typer.Option(125.0, help="The vehicle's lockstep frame rate (Hz) (the control period)."),
    rate_hz: float = typer.Option(100.0, help="Real-time control rate (Hz) (>= 100)."),
    backend: str = typer.Option("golden", help="Tracker: golden (int16 bundle), rtl (simulated MAC array), pid, "
                                               "geometric."),
    tracker: Path = typer.Option(None, help=f"Tracker actor bundle .ef16 (default {DEFAULT_TRACKER} if present)."),
    planner: str = typer.Option(None, help=f"Planner bundle .ef16 (default {DEFAULT_PLANNER} if present; "
                                           f"'astar': the classical fallback)."),
    setpoints: bool = typer.Option(False, "--setpoints",
                                   help="Send position/velocity/acceleration setpoints instead of actuator controls."),
    offboard: str = typer.Option("actuator", help="Low-level offboard message: actuator (SET_ACTUATOR_CONTROL_TARGET, "
                                                  "thrust + torques) or rates (SET_ATTITUDE_TARGET, body rates + "
                                                  "thrust, attitude ignored: PX4 v1.14+). rates needs a rates actor "
                                                  f"(default {DEFAULT_RATES_TRACKER.name}) or --backend geometric."),
    scenario_file: Path = typer.Option(None, help="Worlds .npz (uav.world format: grids, starts, targets)."),
    scenario_index: int = typer.Option(0, help="Which scenario of the file."),
    world_seed: int = typer.Option(0, help="Seed of the generated world."),
    grid: int = typer.Option(10, help="Cells per axis of a generated world (the planner bundle's size)."),
    obstacles: str = typer.Option("10,25", help="Obstacle cells of a generated world: N or LO,HI."),
    rooms: bool = typer.Option(False, "--rooms", help="Generate a building (walls with doorways) instead."),
    min_distance: float = typer.Option(4.0, help="Least start-target distance of a generated world (cells)."),
    cell_size: float = typer.Option(1.0, help="Cell edge (m)."),
    floor_clearance: float = typer.Option(0.5, help="Height of the grid's bottom face above the ground (m)."),
    settle: float = typer.Option(1.0, help="Hover at the target before landing (s)."),
    estimate_timeout: float = typer.Option(0.5, help="No position report for this long -> hold (s)."),
    hold_time: float = typer.Option(3.0, help="Hold this long for the estimate to return, then land (s)."),
    link_timeout: float = typer.Option(3.0, help="Nothing from the vehicle for this long -> link lost (wall s)."),
    connect_timeout: float = typer.Option(30.0, help="Give up when no vehicle appears within this (wall s)."),
    max_restarts: int = typer.Option(3, help="Vehicle restarts survived (the mission starts again)."),
    max_duration: float = typer.Option(600.0, help="Land after this long in the air (vehicle s)."),
    rtl_lanes: int = typer.Option(16, help="rtl backend: MAC lanes."),
    rtl_sim: str = typer.Option("verilator", help="rtl backend: verilator or amaranth."),
    seed: int = typer.Option(0, help="Seed of the planner's choices after rejected moves."),
    instances: int = typer.Option(1, help="Vehicles to fly in one world, one loop each (edgeflight sitl --instances "
                                          "N): vehicle i on the connection's port + i, its start and target "
                                          "i x --instance-spacing east of vehicle 0's."),
    instance_spacing: float = typer.Option(3.0, help="Distance between consecutive vehicles' homes, east [m] (as "
                                                     "edgeflight sitl's; a whole number of cells)."),
    out: Path = typer.Option(Path("fly_out"), help="Folder for flight.tlog, flight.csv, plots and metrics.json."),
    no_plots: bool = typer.Option(False, "--no-plots", help="Skip the PNG plots."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object with the metrics."),
) -> None:
    """Fly a planned mission on a MAVLink vehicle: connect, arm, take off, follow the DQN
    planner's waypoints with the int16 tracker (or pid / geometric), land; write a .tlog, a
    CSV, plots and metrics."""
    from firmware_sim.controller.backends import BACKENDS
    from firmware_sim.controller.fly import FlightConfig, prepare
    from firmware_sim.controller.fly import fly as run_flight

    def build():
        if backend not in BACKENDS:
            raise InputError(f"unknown backend {backend!r}; choose one of {', '.join(BACKENDS)}")
        if rtl_sim not in ("verilator", "amaranth"):
            raise InputError(f"--rtl-sim must be verilator or amaranth, got {rtl_sim!r}")
        from firmware_sim.controller.link import parse_connection

        parse_connection(connect)
        from firmware_sim.signing import signing_key_from_text

        key = signing_key_from_text(signing_key) if signing_key is not None else None
        world, origin = build_world(str(scenario_file) if scenario_file else None, scenario_index, world_seed, grid,
                                    obstacles, rooms, min_distance, cell_size)
        planner_path = None
        if planner is None:
            planner_path = str(DEFAULT_PLANNER) if DEFAULT_PLANNER.is_file() else None
        elif planner != "astar":
            input_file(planner, "planner bundle")
            planner_path = planner
        if offboard not in ("actuator", "rates"):
            raise InputError(f"--offboard must be actuator or rates, got {offboard!r}")
        if offboard == "rates" and setpoints:
            raise InputError("--offboard rates and --setpoints exclude each other")
        if offboard == "rates" and backend == "pid":
            raise InputError("the pid backend gives torques; --offboard rates flies a rates actor or "
                             "--backend geometric")
        tracker_path = None
        if backend in ("golden", "rtl") and not setpoints:
            default = DEFAULT_RATES_TRACKER if offboard == "rates" else DEFAULT_TRACKER
            tracker_path = tracker or (default if default.is_file() else None)
            if tracker_path is None:
                raise InputError(f"the {backend} backend needs a tracker bundle: pass --tracker FILE.ef16 "
                                 f"({default} does not exist) or use --backend geometric / pid")
            input_file(tracker_path, "tracker bundle")
        cfg = FlightConfig(world=world, connect=connect, signing_key=key, lockstep=lockstep, lockstep_hz=lockstep_hz,
                           rate_hz=rate_hz,
                           backend=backend, tracker=str(tracker_path) if tracker_path else None, planner=planner_path,
                           setpoints=setpoints, offboard=offboard, floor_clearance=floor_clearance, settle_s=settle,
                           estimate_timeout_s=estimate_timeout, hold_time_s=hold_time, link_timeout_s=link_timeout,
                           connect_timeout_s=connect_timeout, max_restarts=max_restarts, max_duration_s=max_duration,
                           rtl_lanes=rtl_lanes, rtl_sim=rtl_sim, seed=seed, out_dir=str(out), plots=not no_plots,
                           instances=instances, instance_spacing=instance_spacing)
        return cfg, origin

    cfg, origin = build()
    if cfg.instances > 1:
        _fly_several(cfg, origin, json_out)
        return
    flight = prepare(cfg)
    if cfg.planner is None:
        stderr.print("[yellow]planner:[/] no planner bundle, flying the A* fallback (named in the metrics)",
                     highlight=False)
    stderr.print(f"edgeflight fly: {cfg.connect}, {'lockstep' if cfg.lockstep else 'real time'}, "
                 f"{'setpoints' if cfg.setpoints else f'backend {cfg.backend}, offboard {cfg.offboard}'}; "
                 f"world {origin}", highlight=False,
                 soft_wrap=True)
    try:
        metrics = run_flight(cfg, flight)
    except KeyboardInterrupt:
        raise typer.Exit(code=130) from None
    metrics["world"] = origin
    if json_out:
        emit_json({k: v for k, v in metrics.items() if k not in ("events", "plan_cells")})
    else:
        stderr.print(f"{metrics['outcome']}: reached {metrics['reached']}, collided {metrics['collided']}, "
                     f"|p - p_d|_1 mean {_num(metrics['pos_err_l1_mean'])} m, loop p99 "
                     f"{_num(metrics['loop_latency_ms_p99'])} ms, {metrics['commands_sent']} commands, "
                     f"{_num(metrics['duration_s'])} s; files in {cfg.out_dir}", highlight=False, soft_wrap=True)
    if metrics.get("final_phase") == "aborted":
        raise typer.Exit(code=1)


def _fly_several(cfg, origin: dict, json_out: bool) -> None:
    """`edgeflight fly --instances N`: every vehicle's loop in this process (firmware_sim.controller.several)."""
    from firmware_sim.controller.several import fly_several

    stderr.print(f"edgeflight fly: {cfg.instances} vehicles from {cfg.connect} (port + i), "
                 f"{'lockstep' if cfg.lockstep else 'real time'}, backend {cfg.backend}; world {origin}",
                 highlight=False, soft_wrap=True)

    def on_phase(i, previous, new):
        stderr.print(f"vehicle {i}: {previous.value} -> {new.value}", highlight=False)

    try:
        summary = fly_several(cfg, on_phase=on_phase)
    except KeyboardInterrupt:
        raise typer.Exit(code=130) from None
    summary["world"] = origin
    if json_out:
        summary["vehicles"] = [{k: v for k, v in m.items() if k not in ("events", "plan_cells")}
                               for m in summary["vehicles"]]
        emit_json(summary)
    else:
        for m in summary["vehicles"]:
            stderr.print(f"vehicle {m['instance']}: {m['outcome']}, |p - p_d|_1 mean {_num(m['pos_err_l1_mean'])} m",
                         highlight=False)
        stderr.print(f"least separation between vehicles {_num(summary['min_separation_m'])} m; files in "
                     f"{cfg.out_dir}/vehicle_*", highlight=False, soft_wrap=True)
    if summary["final_phase"] == "aborted":
        raise typer.Exit(code=1)


def _num(v) -> str:
    return "n/a" if v is None else f"{v:.3g}"


def register(app: typer.Typer, groups: dict) -> None:
    app.command("fly")(user_errors(fly))
