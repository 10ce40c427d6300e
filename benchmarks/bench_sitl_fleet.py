"""Benchmark of several simulated vehicles in one process (`edgeflight sitl --instances N`).

Measures (targets in brackets):
- physics alone per vehicle step: the batched `uav.dynamics.Quadrotor.step` over N vehicles
  against N scalar `uav.quad_scalar` steps (which path the fleet should use);
- real time [10 vehicles at 1x, 250 Hz physics, 50 Hz telemetry each, MAVSDK connected to
  each]: the real-time factor kept, overruns, telemetry messages/s per vehicle and the CPU
  of the vehicles' thread;
- lockstep [100 vehicles at >= 1x]: one controller process answering every vehicle's
  frames (hover controls); sim s per wall s and per CPU s.

Writes benchmarks/results/sitl_fleet.{json,md}.

    .venv/bin/python benchmarks/bench_sitl_fleet.py [--quick]
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _results  # noqa: E402
from _results import write  # noqa: E402

os.environ.setdefault("MAVLINK20", "1")
import numpy as np  # noqa: E402

from firmware_sim.sitl import SitlConfig  # noqa: E402
from firmware_sim.sitl.fleet import Fleet  # noqa: E402

# One process answers the lockstep frames of N vehicles (instance i sends to base + i).
_CONTROLLER = textwrap.dedent("""
    import select, socket, sys, time
    from pymavlink.dialects.v20 import common as M
    from firmware_sim.mavlink_datagram import decode_datagram, encode_message
    base, n, frames = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
    socks = []
    for i in range(n):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(('127.0.0.1', base + i))
        s.setblocking(False)
        socks.append(s)
    print('ready', flush=True)
    mav = M.MAVLink(None, 200, 1)
    answered = [0] * n
    t0 = c0 = None
    while min(answered) < frames:
        ready, _, _ = select.select(socks, [], [], 10)
        if not ready:
            sys.exit('no frame for 10 s')
        for s in ready:
            k = socks.index(s)
            while True:
                try:
                    data, peer = s.recvfrom(65535)
                except BlockingIOError:
                    break
                msgs = decode_datagram(data)  # a frame datagram decoded whole (pymavlink parses anything else)
                for msg in (msgs if msgs is not None else mav.parse_buffer(data) or []):
                    if msg.get_type() != 'HIGHRES_IMU':
                        continue
                    if t0 is None:
                        t0, c0 = time.perf_counter(), time.process_time()
                    u = [0.0, 0.0, 0.0, 0.05, 0, 0, 0, 0]
                    sp = M.MAVLink_set_actuator_control_target_message(msg.time_usec, 0, msg.get_srcSystem(), 1, u)
                    s.sendto(encode_message(mav, sp), peer)
                    mav.seq = (mav.seq + 1) % 256
                    answered[k] += 1
    print(time.perf_counter() - t0, time.process_time() - c0)
""")


def _port_run(n: int) -> int:
    """A base port with base .. base + n - 1 free on loopback."""
    for _ in range(500):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            base = s.getsockname()[1]
        if base + n > 65535:
            continue
        socks = []
        try:
            for i in range(n):
                t = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(t)
                t.bind(("127.0.0.1", base + i))
            return base
        except OSError:
            continue
        finally:
            for t in socks:
                t.close()
    raise RuntimeError("no run of free ports")


def bench_physics(n: int, steps: int) -> dict:
    from firmware_sim.compiled import compiled_integrate
    from uav.dynamics import Quadrotor, QuadState
    from uav.quad_scalar import ScalarQuadrotor, ScalarState

    batched = Quadrotor()
    state = QuadState.hover(n)
    thrust, torque, force = np.full(n, 43.0), np.full((n, 3), 0.01), np.full((n, 3), 0.1)
    c0 = time.thread_time()
    for _ in range(steps):
        batched.step(state, thrust, torque, 0.004, force=force, out=state)
    cb = time.thread_time() - c0
    row = {"what": f"physics alone, {n} vehicles", "vehicles": n, "batched_us_per_vehicle_step": 1e6 * cb / (n * steps)}
    kernel = compiled_integrate()
    for key, scalar in (("scalar_us_per_vehicle_step", ScalarQuadrotor()),
                        ("compiled_us_per_vehicle_step", ScalarQuadrotor(kernel=kernel) if kernel else None)):
        if scalar is None:
            continue
        states = [ScalarState() for _ in range(n)]
        c0 = time.thread_time()
        for _ in range(steps):
            for s in states:
                scalar.step(s, 43.0, (0.01, 0.01, 0.01), 0.004, force=(0.1, 0.1, 0.1))
        row[key] = 1e6 * (time.thread_time() - c0) / (n * steps)
    return row


def bench_fly_instances(n: int, timeout_s: float = 900.0) -> dict:
    """`edgeflight fly --instances n --lockstep` (int16 actor, golden; the generated world of
    --world-seed 2, the first seed from 0 whose start and target, moved 3 m east for vehicle 1,
    stay in the grid) against a lockstep fleet of n in this process."""
    import json

    base = _port_run(n)
    fleet = Fleet(SitlConfig(offboard_port=base, offboard_local_port=0, gcs_port=None, lockstep=True), n).start()
    try:
        with tempfile.TemporaryDirectory() as out:
            fly = str(Path(sys.executable).with_name("edgeflight"))
            proc = subprocess.run([fly, "fly", "--lockstep", "--backend", "golden", "--connect",
                                   f"udpin://127.0.0.1:{base}", "--instances", str(n), "--world-seed", "2",
                                   "--out", out, "--no-plots", "--json"], capture_output=True, text=True,
                                  timeout=timeout_s)
        cpu = _thread_cpu(fleet)
    finally:
        fleet.stop()
    if proc.returncode != 0:
        raise RuntimeError(f"edgeflight fly --instances failed: {proc.stderr.strip()[-300:]}")
    m = json.loads(proc.stdout)
    sim, wall = m["duration_s"], m["wall_s"]
    return {"what": f"edgeflight fly --instances {n} --lockstep (int16 actor, golden), {n} vehicles", "vehicles": n,
            "sim_s": sim, "wall_s": wall, "x_real_time": sim / wall, "vehicle_cpu_s": cpu,
            "controller_cpu_s": m["loop_cpu_s"], "cpu_s": cpu + m["loop_cpu_s"],
            "x_per_cpu": sim / (cpu + m["loop_cpu_s"]), "outcome": m["outcome"], "collided": m["collided"],
            "min_separation_m": m["min_separation_m"], "collisions": len(fleet.collisions)}


def bench_fleet_step(n: int, steps: int, batched: bool) -> dict:
    """A whole fleet step by hand (autopilots, sensors, physics, no MAVLink), vehicles flying."""
    fleet = Fleet(SitlConfig(offboard_port=_port_run(n), offboard_local_port=0, gcs_port=None), n,
                  batched_physics=batched)
    try:
        for s in fleet.servers:
            s.autopilot.arm()
            s.autopilot.takeoff()
        c0 = time.thread_time()
        for _ in range(steps):
            fleet.step_all()
        cpu = time.thread_time() - c0
    finally:
        fleet.close()
    path = "batched" if batched else "scalar"
    return {"what": f"fleet step (autopilot + sensors + physics), {n} vehicles, {path} rigid body", "vehicles": n,
            "us_per_vehicle_step": 1e6 * cpu / (n * steps), "x_per_cpu": steps / 250.0 / cpu}


def bench_realtime(n: int, seconds: float, with_mavsdk: bool) -> dict:
    base = _port_run(n)
    fleet = Fleet(SitlConfig(offboard_port=base, offboard_local_port=0, gcs_port=None), n).start()
    sdks = []
    try:
        if with_mavsdk:
            from mavsdk import ComponentType, Configuration, Mavsdk

            for i in range(n):
                sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
                sdk.add_any_connection(f"udpin://127.0.0.1:{base + i}")
                sdks.append(sdk)
            connected = sum(1 for sdk in sdks if sdk.first_autopilot(60.0) is not None)
        else:
            connected = 0
        s0 = [srv.status() for srv in fleet.servers]
        sim0, wall0, cpu0 = fleet.t, time.monotonic(), _thread_cpu(fleet)
        time.sleep(seconds)
        sim, wall, cpu = fleet.t - sim0, time.monotonic() - wall0, _thread_cpu(fleet) - cpu0
        s1 = [srv.status() for srv in fleet.servers]
    finally:
        for sdk in sdks:
            sdk.destroy()
        fleet.stop()
    tx = [sum(b["links"][k]["tx_messages"] - a["links"][k]["tx_messages"] for k in b["links"]) for a, b in zip(s0, s1)]
    overruns = sum(b["counters"]["realtime_overruns"] - a["counters"]["realtime_overruns"] for a, b in zip(s0, s1))
    att = [srv.streams[srv.offboard_link]["ATTITUDE"].interval for srv in fleet.servers]
    return {"what": f"real time, {n} vehicles" + (", MAVSDK connected to each" if with_mavsdk else ""),
            "vehicles": n, "mavsdk_connected": connected, "sim_s": sim, "wall_s": wall,
            "x_real_time": sim / wall, "realtime_overruns": overruns,
            "tx_messages_per_vehicle_per_sim_s": float(np.mean(tx)) / sim if sim > 0 else None,
            "attitude_hz": 1.0 / att[0],
            "cpu_s": cpu, "x_per_cpu": sim / cpu if cpu > 0 else None, "target_x": 1.0}


def _thread_cpu(fleet) -> float:
    return time.clock_gettime(time.pthread_getcpuclockid(fleet._thread.ident))


def bench_lockstep(n: int, sim_seconds: float) -> dict:
    base = _port_run(n)
    frames = int(sim_seconds * 125)
    proc = subprocess.Popen([sys.executable, "-c", _CONTROLLER, str(base), str(n), str(frames)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "ready"
    fleet = Fleet(SitlConfig(offboard_port=base, offboard_local_port=0, gcs_port=None, lockstep=True), n).start()
    try:
        out, err = proc.communicate(timeout=1200)
        if proc.returncode != 0:
            raise RuntimeError(f"controller failed: {err.strip()[-300:]}")
        wall, controller_cpu = (float(x) for x in out.split())
        cpu = _thread_cpu(fleet)
    finally:
        fleet.stop()
    sim = (frames - 1) / 125
    return {"what": f"lockstep, {n} vehicles, one controller process for all", "vehicles": n, "sim_s": sim,
            "wall_s": wall, "x_real_time": sim / wall, "vehicle_cpu_s": cpu, "controller_cpu_s": controller_cpu,
            "cpu_s": cpu + controller_cpu, "x_per_cpu": sim / (cpu + controller_cpu), "target_x": 1.0,
            "collisions": len(fleet.collisions)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="short runs (smoke test of the script)")
    args = parser.parse_args()
    if args.quick:
        _results.use_quick()
    rows = [bench_physics(n, 200 if args.quick else 1000) for n in (10, 100)]
    rows += [bench_fleet_step(n, 50 if args.quick else 250, batched) for n in (10, 100) for batched in (False, True)]
    for r in rows:
        print(r, file=sys.stderr)
    seconds = 4.0 if args.quick else 15.0
    try:
        import mavsdk  # noqa: F401
        have_mavsdk = True
    except ImportError:
        have_mavsdk = False
    for n, sdk in ((10, False), (10, have_mavsdk)):
        rows.append(bench_realtime(n, seconds, sdk))
        print(rows[-1], file=sys.stderr)
    for n, sim in ((10, 4.0), (100, 2.0)):
        rows.append(bench_lockstep(n, 1.0 if args.quick else sim))
        print(rows[-1], file=sys.stderr)
    rows.append(bench_fly_instances(2))
    print(rows[-1], file=sys.stderr)
    load = os.getloadavg()
    write("sitl_fleet", "SITL: several vehicles in one process", rows,
          [("what", "what"), ("batched_us_per_vehicle_step", "batched physics us/vehicle-step"),
           ("scalar_us_per_vehicle_step", "scalar physics (Python) us/vehicle-step"),
           ("compiled_us_per_vehicle_step", "scalar physics (numba) us/vehicle-step"),
           ("us_per_vehicle_step", "fleet step us/vehicle-step"), ("sim_s", "sim s"),
           ("wall_s", "wall s"), ("x_real_time", "x real time (wall)"), ("cpu_s", "CPU s"),
           ("x_per_cpu", "sim s per CPU s"), ("realtime_overruns", "overruns"),
           ("tx_messages_per_vehicle_per_sim_s", "msgs per sim s per vehicle"), ("outcome", "outcome"),
           ("min_separation_m", "least separation [m]")],
          notes="Physics 250 Hz. Fleet step: every vehicle's autopilot, sensors and rigid body, stepped by hand "
                "while flying (the fleet batches the rigid body from 32 vehicles on only when the integrator runs as "
                "Python; with numba, as in the lockstep and real-time rows, every vehicle takes its compiled scalar "
                "step). Real time: every vehicle at "
                "the default stream rates (ATTITUDE, "
                "LOCAL_POSITION_NED ... at 50 Hz on the offboard link); CPU s is the vehicles' thread only "
                "(MAVSDK's servers run in their own processes); msgs per sim s counts what each vehicle sent (a pass "
                "that falls behind sends each stream once, so below 1x real time fewer than the nominal ~305 per "
                "sim s). Lockstep: frames at 125 Hz, the world advances "
                "when every vehicle's frame is answered (the controller process decodes each frame datagram with "
                "firmware_sim.mavlink_datagram.decode_datagram and packs its answer with encode_message); CPU s = "
                "vehicles' thread + controller process. fly --instances: two flight loops (threads of one "
                "`edgeflight fly` process, generated world of seed 2) against a lockstep fleet, CPU s = vehicles' "
                "thread + both flight loops' threads (start-up and files excluded). Scalar physics: the same "
                "integrator as Python and compiled "
                "by numba (firmware_sim.compiled, the vehicles' default where numba is installed). Targets: "
                "10 vehicles at 1x real time, 100 vehicles in lockstep at >= 1x. "
                f"Load average when done: {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} (1/5/15 min) on "
                f"{os.cpu_count()} cores: the machine was shared with other work, which slows every wall-clock "
                "number here.",
          extra={"load_average": load})


if __name__ == "__main__":
    main()
