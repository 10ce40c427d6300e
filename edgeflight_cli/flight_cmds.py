"""Flight-side commands: `edgeflight sitl` (the simulated MAVLink vehicle, or several).

Owns: the options of `edgeflight sitl` (they are `firmware_sim.sitl.SitlConfig`'s fields,
checked by tests/cli), parsing them into that config, and the progress shown on stderr
for a run longer than 5 s (the --json object on stdout is the same with or without it).
Must not: import firmware_sim at module level (it loads inside the command); import torch.
"""

from __future__ import annotations

import contextlib
import math
import signal
import threading
import time

import typer

from edgeflight_cli.common import InputError, emit_json, stderr, user_errors


def _parse_triplet(text: str, what: str) -> tuple[float, float, float]:
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) != 3:
        raise InputError(f"{what} must be three comma-separated numbers, got {text!r}")
    try:
        return tuple(float(p) for p in parts)  # type: ignore[return-value]
    except ValueError:  # float() of a malformed number
        raise InputError(f"{what} must be three comma-separated numbers, got {text!r}") from None


def _parse_params(items: list[str]) -> dict:
    out = {}
    for item in items or []:
        name, sep, value = str(item).partition("=")
        if not sep or not name.strip():
            raise InputError(f"--param needs NAME=VALUE, got {item!r}")
        try:
            out[name.strip()] = float(value)
        except ValueError:  # float() of a malformed number
            raise InputError(f"--param {name.strip()} needs a number, got {value!r}") from None
    return out


def _size(text: str | None):
    """'small' / 'light' ... stay names; numbers become floats; '' / None -> None."""
    if text is None or text == "":
        return None
    try:
        return float(text)
    except ValueError:  # not a number: a name, checked by WindConfig
        return text


def sitl(
    offboard_port: int = typer.Option(14540, help="Port the vehicle sends to for an offboard API (PX4: 14540)."),
    offboard_local_port: int = typer.Option(14580, help="Local port of the offboard link (PX4: 14580; 0: any)."),
    gcs_port: int = typer.Option(14550, help="Port the vehicle sends to for a ground station (PX4: 14550)."),
    gcs_local_port: int = typer.Option(18570, help="Local port of the GCS link (PX4: 18570; 0: any)."),
    no_gcs: bool = typer.Option(False, "--no-gcs", help="No ground-station link."),
    serial_baud: int = typer.Option(0, help="Also serve MAVLink on a serial pseudo-terminal at this baud (0: off)."),
    rate_hz: float = typer.Option(250.0, help="Physics and control rate [Hz] (>= 250)."),
    integrator: str = typer.Option("rkmk4", help="uav.dynamics integrator: rkmk4 or lie_euler."),
    seed: int = typer.Option(0, help="Seed of sensor noise, turbulence and gusts."),
    lockstep: bool = typer.Option(False, "--lockstep/--realtime",
                                  help="Lockstep: physics waits for the controller's answer each frame."),
    lockstep_hz: float = typer.Option(125.0, help="Lockstep frame rate [Hz] (rate-hz must be a multiple)."),
    lockstep_timeout: float = typer.Option(0.0,
                                           help="Advance after this many wall seconds without an answer (0: never)."),
    speed: float = typer.Option(1.0, help="Real-time mode: sim seconds per wall second."),
    home: str = typer.Option("47.397742,8.545594,488.0", help="Home 'lat,lon,alt' (deg, deg, m AMSL)."),
    wind: str = typer.Option("0,0,0", help="Mean wind 'n,e,d' [m/s] (where the air goes)."),
    turbulence: str = typer.Option("", help="Dryden turbulence: light, moderate, severe or W20 in m/s (empty: off)."),
    gusts: str = typer.Option("", help="Gusts: small (10 N), large (40 N) or newtons (empty: off)."),
    gust_period: float = typer.Option(8.0, help="Seconds between gusts."),
    gust_duration: float = typer.Option(0.5, help="Seconds a gust lasts."),
    no_drag: bool = typer.Option(False, "--no-drag", help="No aerodynamic drag."),
    noise_scale: float = typer.Option(1.0, help="Multiply every sensor noise level (0: perfect sensors)."),
    signing_key: str = typer.Option(None, help="MAVLink 2 signing: 64 hex digits or a passphrase of 8 characters "
                                               "or more (SHA-256); left out: no signing."),
    system_id: int = typer.Option(1, help="MAVLink system id (of the first instance)."),
    instances: int = typer.Option(1, help="Vehicles in this process, PX4 multi-instance: instance i has system id "
                                          "+i and every port +i (docs/sitl.md)."),
    instance_spacing: float = typer.Option(3.0, help="Distance between consecutive instances' homes, east [m]."),
    param: list[str] = typer.Option(None, "--param", help="Parameter override NAME=VALUE (repeatable)."),
    duration: float = typer.Option(0.0, help="Stop after this many sim seconds (0: run until Ctrl-C)."),
    json_out: bool = typer.Option(False, "--json", help="At exit print one JSON object with the counters."),
) -> None:
    """Run the simulated PX4-style quadrotor that MAVSDK, pymavlink, QGroundControl and
    `edgeflight fly` can fly (MAVLink 2 over UDP on 127.0.0.1, optionally a serial pty)."""
    from firmware_sim.signing import signing_key_from_text
    from firmware_sim.sitl import Home, SensorNoise, SitlConfig, SitlServer, WindConfig

    def build() -> SitlServer:
        if not (math.isfinite(duration) and duration >= 0):  # NaN would never stop the run
            raise InputError(f"--duration must be a finite number of sim seconds >= 0 (0: until Ctrl-C), "
                             f"got {duration}")
        cfg = SitlConfig(
            offboard_port=offboard_port, offboard_local_port=offboard_local_port,
            gcs_port=None if no_gcs else gcs_port, gcs_local_port=gcs_local_port,
            serial_baud=serial_baud or None, rate_hz=rate_hz, integrator=integrator, seed=seed,
            lockstep=lockstep, lockstep_hz=lockstep_hz, lockstep_timeout_s=lockstep_timeout, speed=speed,
            home=Home.parse(home),
            wind=WindConfig(mean_wind=_parse_triplet(wind, "wind"), turbulence=_size(turbulence), gusts=_size(gusts),
                            gust_period_s=gust_period, gust_duration_s=gust_duration, drag=not no_drag),
            noise=SensorNoise().scaled(noise_scale),
            signing_key=signing_key_from_text(signing_key) if signing_key is not None else None,
            system_id=system_id, params=_parse_params(param), instances=instances,
            instance_spacing=instance_spacing)
        if cfg.instances > 1:
            from firmware_sim.sitl.fleet import Fleet

            return Fleet(cfg)
        return SitlServer(cfg)

    runner = build()
    servers = getattr(runner, "servers", [runner])
    with _sigterm_as_sigint():  # from here on SIGTERM ends the run as Ctrl-C does, counters and all
        try:
            _announce(servers, lockstep, lockstep_hz, speed, rate_hz, integrator, seed)
            with _progress_after(5.0, servers[0], duration or None):
                runner.run(duration=duration or None)
        except KeyboardInterrupt:
            pass
        finally:
            runner.close()
    info = runner.status()
    if json_out:
        emit_json(info)
        return
    for server in servers:
        s = server.status()
        c = s["counters"]
        stderr.print(f"system {server.system_id} stopped after {s['sim_time_s']:.1f} sim s in {s['wall_time_s']:.1f} "
                     f"wall s; commands {c['commands']}, setpoints {c['setpoints']} ({c['setpoints_rejected']} "
                     f"rejected)", highlight=False)
    for hit in info.get("collisions", []) if len(servers) > 1 else []:
        stderr.print(f"collision at {hit['t']:.2f} s: systems {hit['systems'][0]} and {hit['systems'][1]}, "
                     f"{hit['distance_m']:.2f} m apart", highlight=False)


def _announce(servers, lockstep, lockstep_hz, speed, rate_hz, integrator, seed) -> None:
    """What runs where, on stderr."""
    mode = f"lockstep at {lockstep_hz:g} Hz frames" if lockstep else f"real time x{speed:g}"
    stderr.print(f"edgeflight sitl: {mode}, physics {rate_hz:g} Hz ({integrator}), seed {seed}"
                 + (f", {len(servers)} vehicles" if len(servers) > 1 else ""), highlight=False, soft_wrap=True)
    for server in servers:
        links = ", ".join(
            f"{link.name}: {link.slave_path} @ {link.baud} baud" if link.kind == "pty"
            else f"{link.name}: 127.0.0.1:{link.local_port} -> "
                 + (f"127.0.0.1:{link.remote[1]}" if link.remote else "whoever talks to it (port 0)")
            for link in server.links)
        stderr.print(f"  system {server.system_id}: {links}", highlight=False, soft_wrap=True)


@contextlib.contextmanager
def _sigterm_as_sigint():
    """SIGTERM (a service manager, `kill`) ends the run as Ctrl-C does: the vehicle stops at
    the next bytecode, and the counters (--json) are printed all the same."""
    def interrupt(signum, frame):
        raise KeyboardInterrupt

    try:
        previous = signal.signal(signal.SIGTERM, interrupt)
    except ValueError:  # not the main thread (the command called from a test's thread)
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextlib.contextmanager
def _progress_after(delay_s: float, server, duration: float | None):
    """Progress on stderr for a run longer than `delay_s` wall seconds: sim seconds of
    `duration` (a bar), or, for a run until Ctrl-C, the sim time and real-time factor."""
    from edgeflight_cli.common import progress

    done = threading.Event()

    def show():
        if done.wait(delay_s):
            return
        t0, sim0 = time.monotonic(), server.t
        with progress() as bar:
            task = bar.add_task("sitl (sim s)", total=duration)
            while not done.wait(0.5):
                t, wall = server.t, time.monotonic() - t0
                rate = (t - sim0) / wall if wall > 0 else 0.0
                label = f"sitl (sim s, {rate:.1f}x real time)"
                bar.update(task, completed=round(t, 1) if duration is None else min(t, duration), description=label)

    thread = threading.Thread(target=show, name="sitl-progress", daemon=True)
    thread.start()
    try:
        yield
    finally:
        done.set()
        thread.join(2.0)


def register(app: typer.Typer, groups: dict) -> None:
    app.command("sitl")(user_errors(sitl))
