"""Benchmark of the simulated MAVLink vehicle (`edgeflight sitl`).

Measures (targets in brackets):
- lockstep speed as a multiple of real time [>= 20x]: the vehicle in lockstep, a separate
  controller process answering every frame with SET_ACTUATOR_CONTROL_TARGET (the way
  `edgeflight fly` does), for both integrators; plus the physics+autopilot loop alone
  (no MAVLink), the upper bound;
- the flight loop's batch-1 pieces, reference vs fast path, in CPU microseconds per call
  (export.golden vs export.golden_fast vs its compiled form, the output scaling,
  TrackerObservation vs uav.observation_scalar,
  filterpy vs the estimator's Kalman update, pymavlink's parser vs the datagram decoder);
- messages/s the vehicle sustains: valid setpoints blasted at it from another process
  as fast as loopback allows, while it flies in real time (reports processed messages/s
  and the real-time factor it kept), and COMMAND_LONG -> COMMAND_ACK round trips.

Writes benchmarks/results/sitl_lockstep.{json,md}, sitl_fastpaths.{json,md} and
sitl_messages.{json,md}; `--parts fly_ab --baseline REV` writes sitl_fly_ab.{json,md}: the
int16-actor lockstep flight on the code of REV and of this tree, alternated.

    .venv/bin/python benchmarks/bench_sitl.py [--quick]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _sitl_ab import free_port as _free_port  # noqa: E402

import _results  # noqa: E402
from _results import write  # noqa: E402

os.environ.setdefault("MAVLINK20", "1")
from firmware_sim import compiled as jit_kernels  # noqa: E402
from firmware_sim.sitl import SitlConfig, SitlServer  # noqa: E402
from firmware_sim.sitl.control import Controller  # noqa: E402
from uav.quad_scalar import ScalarQuadrotor  # noqa: E402

LOCKSTEP_TARGET = 20.0  # x real time
ROOT = Path(__file__).resolve().parents[1]

_CONTROLLER = textwrap.dedent("""
    import math, socket, sys, time
    from pymavlink.dialects.v20 import common as M
    port, frames, lean = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3] == 'lean'
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(('127.0.0.1', port))
    sock.settimeout(10)
    mav = M.MAVLink(None, 200, 1)
    m, g, tmax = 4.34, 9.81, 85.0
    vehicle = None

    def send(msg):
        sock.sendto(msg.pack(mav), vehicle)
        mav.seq = (mav.seq + 1) % 256

    frame, answered, t0 = {}, 0, None
    while answered < frames:
        try:
            data, addr = sock.recvfrom(4096)
        except socket.timeout:
            sys.exit('no frame for 10 s')
        if vehicle is None:
            vehicle = addr
            if lean:  # a lean controller switches off the streams it does not read
                for msg_id in (30, 33, 141, 74, 83, 85, 24, 2, 1, 147, 42, 242, 245):
                    send(M.MAVLink_command_long_message(1, 1, 511, 0, msg_id, -1, 0, 0, 0, 0, 0))
        for msg in mav.parse_buffer(data) or []:
            kind = msg.get_type()
            if kind not in ('ATTITUDE_QUATERNION', 'LOCAL_POSITION_NED', 'HIGHRES_IMU'):
                continue
            stamp = msg.time_usec if kind == 'HIGHRES_IMU' else msg.time_boot_ms * 1000
            frame[kind] = (stamp, msg)
        if len(frame) < 3 or len({s for s, _ in frame.values()}) != 1:
            continue
        att, pos = frame['ATTITUDE_QUATERNION'][1], frame['LOCAL_POSITION_NED'][1]
        frame = {}
        if t0 is None:
            t0, c0 = time.perf_counter(), time.process_time()
        if answered == 2:
            send(M.MAVLink_command_long_message(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0))
        if answered == 3:
            send(M.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
        roll = math.atan2(2 * (att.q1 * att.q2 + att.q3 * att.q4), 1 - 2 * (att.q2 ** 2 + att.q3 ** 2))
        pitch = math.asin(max(-1.0, min(1.0, 2 * (att.q1 * att.q3 - att.q4 * att.q2))))
        thrust = m * (g + 4.0 * (pos.z + 2.0) + 3.0 * pos.vz) / tmax
        u = [-(1.2 * roll + 0.17 * att.rollspeed), -(1.2 * pitch + 0.17 * att.pitchspeed), -0.5 * att.yawspeed]
        u = [max(-1.0, min(1.0, x)) for x in u] + [max(0.0, min(1.0, thrust)), 0, 0, 0, 0]
        send(M.MAVLink_set_actuator_control_target_message(stamp, 0, 1, 1, u))
        answered += 1
    print(time.perf_counter() - t0, time.process_time() - c0)
""")

_BLASTER = textwrap.dedent("""
    import os, socket, sys, time
    os.environ['MAVLINK20'] = '1'
    from pymavlink.dialects.v20 import common as M
    port, seconds = int(sys.argv[1]), float(sys.argv[2])
    mav = M.MAVLink(None, 201, 1)
    msg = M.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 0b110111111000, 0.0, 0.0, -3.0,
                                                          0, 0, 0, 0, 0, 0, 0, 0)
    pkt = bytes(msg.pack(mav))
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    n, t0 = 0, time.monotonic()
    while time.monotonic() - t0 < seconds:
        for _ in range(200):
            s.sendto(pkt, ('127.0.0.1', port))
        n += 200
        time.sleep(0.0005)
    print(n)
""")


def bench_physics_only(integrator: str, sim_seconds: float, batched: bool = False, compiled: bool = True) -> dict:
    server = SitlServer(SitlConfig(offboard_port=_free_port(), offboard_local_port=0, gcs_port=None,
                                   integrator=integrator))
    try:
        if batched:  # the batched uav.dynamics path (B = 1) instead of uav.quad_scalar
            _use_batched_physics(server)
        elif not compiled:  # the scalar integrator and the autopilot's cascade as Python (the reference)
            server.vehicle.dynamics = ScalarQuadrotor(server.config.quad, integrator)
            ap = server.autopilot
            ap.control = Controller(server.config.quad, ap.control.params, compiled=False)
        elif not server.vehicle.dynamics.compiled:
            return None  # numba not installed: no compiled row
        server.autopilot.arm()
        server.autopilot.takeoff()
        steps = int(sim_seconds * server.vehicle.rate_hz)
        t0, c0 = time.perf_counter(), time.thread_time()
        for _ in range(steps):
            server.step()
        wall, cpu = time.perf_counter() - t0, time.thread_time() - c0
    finally:
        server.close()
    path = "batched uav.dynamics (B = 1)" if batched else (
        "scalar uav.quad_scalar, integrator + cascade compiled (numba)" if compiled else
        "scalar uav.quad_scalar, as Python")
    return {"what": f"physics + autopilot, no MAVLink, {path}", "integrator": integrator, "sim_s": sim_seconds,
            "wall_s": wall, "x_real_time": sim_seconds / wall, "steps_per_s": steps / wall,
            "cpu_s": cpu, "x_per_cpu": sim_seconds / cpu}


def _use_batched_physics(server) -> None:
    """Replace the vehicle by one on the batched uav.dynamics path (B = 1), for comparison."""
    from firmware_sim.sitl.vehicle import Vehicle

    cfg = server.config
    server.vehicle = Vehicle(cfg.quad, server.params, cfg.rate_hz, cfg.integrator, cfg.seed, cfg.wind, cfg.noise,
                             server.home.altitude_m, batched=True)
    server.autopilot.control = Controller(cfg.quad, server.autopilot.control.params, compiled=False)
    server.autopilot.observe(server.vehicle.sensors.estimate)


def bench_lockstep(integrator: str, sim_seconds: float, lockstep_hz: float = 125.0, lean: bool = False,
                   batched: bool = False) -> dict:
    port = _free_port()
    server = SitlServer(SitlConfig(offboard_port=port, offboard_local_port=0, gcs_port=None, lockstep=True,
                                   lockstep_hz=lockstep_hz, integrator=integrator))
    if batched:
        _use_batched_physics(server)
    server.start()
    frames = int(sim_seconds * lockstep_hz)
    try:
        proc = subprocess.run([sys.executable, "-c", _CONTROLLER, str(port), str(frames), "lean" if lean else "all"],
                              capture_output=True, text=True, timeout=600)
        if proc.returncode != 0:
            raise RuntimeError(f"controller failed: {proc.stderr.strip()[-300:]}")
        wall, controller_cpu = (float(x) for x in proc.stdout.split())  # of the frame loop, not start-up
    finally:
        server.stop()
    status = server.status()
    sim = (frames - 1) / lockstep_hz
    what = "lockstep, controller process" + (" (unread streams off)" if lean else " (default streams)") + \
        (", batched uav.dynamics (B = 1)" if batched else "")
    return {"what": what, "integrator": integrator, "sim_s": sim, "wall_s": wall,
            "x_real_time": sim / wall, "frames_per_s": (frames - 1) / wall, "lockstep_hz": lockstep_hz,
            "z_end_m": status["position_ned"][2], "target_x": LOCKSTEP_TARGET,
            "cpu_s": status["cpu_time_s"] + controller_cpu, "vehicle_cpu_s": status["cpu_time_s"],
            "controller_cpu_s": controller_cpu, "x_per_cpu": sim / (status["cpu_time_s"] + controller_cpu)}


def bench_lockstep_fly(integrator: str, timeout_s: float = 570.0, jit: bool = True) -> dict:
    """Lockstep with `edgeflight fly --lockstep` (the int16 tracker actor, golden backend, the
    shipped bundles) flying its default mission, in its own process. jit False: the numba
    kernels switched off on both sides (EDGEFLIGHT_JIT=0), the pure-Python/numpy reference."""
    import resource
    import tempfile

    env = dict(os.environ, EDGEFLIGHT_JIT="1" if jit else "0")
    old, os.environ["EDGEFLIGHT_JIT"] = os.environ.get("EDGEFLIGHT_JIT"), env["EDGEFLIGHT_JIT"]
    kernels, jit_kernels._KERNELS = jit_kernels._KERNELS, {}  # this process's vehicle follows the switch too
    port = _free_port()
    try:
        server = SitlServer(SitlConfig(offboard_port=port, offboard_local_port=0, gcs_port=None, lockstep=True,
                                       integrator=integrator)).start()
    finally:
        jit_kernels._KERNELS = kernels
        if old is None:
            os.environ.pop("EDGEFLIGHT_JIT")
        else:
            os.environ["EDGEFLIGHT_JIT"] = old
    if jit and not server.vehicle.dynamics.compiled:
        server.stop()
        return None
    try:
        with tempfile.TemporaryDirectory() as out:
            before = resource.getrusage(resource.RUSAGE_CHILDREN)
            fly = str(Path(sys.executable).with_name("edgeflight"))
            proc = subprocess.run([fly, "fly", "--lockstep", "--backend", "golden", "--connect",
                                   f"udpin://127.0.0.1:{port}", "--out", out, "--no-plots", "--json"],
                                  capture_output=True, text=True, timeout=timeout_s, env=env)
            after = resource.getrusage(resource.RUSAGE_CHILDREN)
        if proc.returncode != 0:
            raise RuntimeError(f"edgeflight fly failed: {proc.stderr.strip()[-300:]}")
        import json

        flight = json.loads(proc.stdout)
    finally:
        server.stop()
    status = server.status()
    controller_cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    sim, wall = flight["duration_s"], flight["wall_s"]
    loop_cpu = flight["loop_cpu_s"]  # the flight loop's thread over the flight: no start-up, no files
    vehicle_cpu = status["cpu_time_s"]
    what = "lockstep, edgeflight fly --lockstep (int16 actor, golden)" + (
        ", numba kernels" if jit else ", no numba (EDGEFLIGHT_JIT=0)")
    return {"what": what, "integrator": integrator, "jit": jit,
            "sim_s": sim, "wall_s": wall, "x_real_time": sim / wall, "outcome": flight["outcome"],
            "cpu_s": vehicle_cpu + loop_cpu, "vehicle_cpu_s": vehicle_cpu, "controller_cpu_s": loop_cpu,
            "controller_process_cpu_s": controller_cpu, "x_per_cpu": sim / (vehicle_cpu + loop_cpu),
            "x_per_cpu_with_startup": sim / (vehicle_cpu + controller_cpu),
            "x_per_vehicle_cpu": status["sim_time_s"] / vehicle_cpu, "target_x": LOCKSTEP_TARGET}


def bench_inbound(seconds: float) -> dict:
    port = _free_port()
    server = SitlServer(SitlConfig(offboard_port=port, offboard_local_port=0, gcs_port=None)).start()
    try:
        time.sleep(0.5)
        link = server.offboard_link
        rx0, sp0, sim0, wall0 = link.counters.rx_messages, server.counters["setpoints"], server.t, time.monotonic()
        proc = subprocess.run([sys.executable, "-c", _BLASTER, str(link.local_port), str(seconds)],
                              capture_output=True, text=True, timeout=120)
        wall = time.monotonic() - wall0
        sent = int(proc.stdout.strip())
        rx = link.counters.rx_messages - rx0
        accepted = server.counters["setpoints"] - sp0
        sim = server.t - sim0
    finally:
        server.stop()
    return {"what": "valid setpoints blasted at the vehicle (real-time mode)", "sent": sent, "sent_per_s": sent / wall,
            "processed_per_s": rx / wall, "accepted_per_s": accepted / wall, "real_time_factor": sim / wall,
            "wall_s": wall}


def bench_telemetry(seconds: float) -> dict:
    port = _free_port()
    server = SitlServer(SitlConfig(offboard_port=port, offboard_local_port=0, gcs_port=_free_port(),
                                   gcs_local_port=0)).start()
    try:
        time.sleep(0.5)
        tx0 = sum(link.counters.tx_messages for link in server.links)
        t0 = time.monotonic()
        time.sleep(seconds)
        wall = time.monotonic() - t0
        tx = sum(link.counters.tx_messages for link in server.links) - tx0
    finally:
        server.stop()
    return {"what": "telemetry sent at default rates (offboard + GCS links)", "sent_per_s": tx / wall, "wall_s": wall}


def bench_commands(n: int) -> dict:
    from pymavlink import mavutil
    from pymavlink.dialects.v20 import common as M

    port = _free_port()
    server = SitlServer(SitlConfig(offboard_port=port, offboard_local_port=0, gcs_port=None)).start()
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, dialect="common")
    try:
        conn.wait_heartbeat(timeout=5)
        rtts = []
        t_all = time.perf_counter()
        for _ in range(n):
            t0 = time.perf_counter()
            conn.mav.command_long_send(1, 1, M.MAV_CMD_GET_HOME_POSITION, 0, 0, 0, 0, 0, 0, 0, 0)
            ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=2)
            if ack is not None:
                rtts.append(time.perf_counter() - t0)
        total = time.perf_counter() - t_all
    finally:
        conn.close()
        server.stop()
    rtts.sort()
    return {"what": "COMMAND_LONG -> COMMAND_ACK round trip (pymavlink client)", "acked": len(rtts), "sent": n,
            "p50_ms": 1e3 * rtts[len(rtts) // 2], "p99_ms": 1e3 * rtts[int(0.99 * (len(rtts) - 1))],
            "commands_per_s": len(rtts) / total}


def _cpu_us(fn, n: int) -> float:
    """CPU microseconds per call of fn (this thread), best of 3 runs of n calls."""
    best = float("inf")
    for _ in range(3):
        c0 = time.thread_time()
        for _ in range(n):
            fn()
        best = min(best, (time.thread_time() - c0) / n * 1e6)
    return best


def bench_fastpaths(n: int) -> list[dict]:
    """Reference vs fast path of the flight loop's per-frame pieces, at batch 1, same inputs."""
    import numpy as np
    from filterpy.kalman import update as filterpy_update
    from pymavlink.dialects.v20 import common as M

    from artifacts import shipped
    from export.golden import GoldenModel
    from export.golden_fast import DenseFastPath
    from firmware_sim.controller.estimation import kf_update
    from firmware_sim.controller.reference_table import ReferenceTable
    from firmware_sim.mavlink_datagram import decode_datagram, encode_message
    from uav.controllers import ReferenceSample, TrackerObservation
    from uav.dynamics import QuadState
    from uav.observation_scalar import ScalarTrackerObservation
    from uav.so3 import rotation_from_euler

    rng = np.random.default_rng(0)
    model = GoldenModel.load(shipped("tracker.ef16"))
    fast = DenseFastPath(model)
    name = model.input_names[0]
    x = rng.normal(0, 0.5, fast.size)
    rows = []

    def row(what, ref, new, same):
        a, b = _cpu_us(ref, n), _cpu_us(new, n)
        rows.append({"what": what, "reference_us": a, "fast_us": b, "speedup": a / b, "same_result": same})
        print(f"{what}: {a:.1f} -> {b:.1f} us", file=sys.stderr)

    row("int16 actor inference (quantize, 4 dense layers, dequantize)",
        lambda: model.predict_raw({name: x[None]}), lambda: fast.predict_raw(x),
        bool(np.array_equal(model.predict_raw({name: x[None]})[model.output_names[0]], fast.predict_raw(x))))
    from firmware_sim.controller.actor_kernel import DenseChainKernel

    kernel = DenseChainKernel.build(fast)  # None without numba: no row
    if kernel is not None:
        row("int16 actor inference: golden fast path -> one compiled call (numba)", lambda: fast.predict_raw(x),
            lambda: kernel.predict_raw(x), fast.predict_raw(x).tobytes() == kernel.predict_raw(x).tobytes())
    from firmware_sim.controller.backends import make_backend
    from uav.controllers import command_from_output

    backend, y = make_backend("golden", shipped("tracker.ef16")), fast.predict_raw(x)
    want = command_from_output(y, backend.params)
    got = backend._command_from_output(y)
    row("actor output -> thrust, torques (output scaling, saturation)", lambda: command_from_output(y, backend.params),
        lambda: backend._command_from_output(y),
        got[0] == float(want[0][0]) and got[1].tobytes() == want[1][0].tobytes())
    z = np.zeros(1)
    state = QuadState(rng.normal(size=(1, 3)), rng.normal(size=(1, 3)), rotation_from_euler(0.1, -0.2, 2.0)[None],
                      rng.normal(size=(1, 3)))
    ref = ReferenceSample(rng.normal(size=(1, 3)), rng.normal(size=(1, 3)), rng.normal(size=(1, 3)),
                          np.zeros((1, 3)), np.zeros((1, 3)), z, z, z, rotation_from_euler(0.0, 0.1, 1.0)[None],
                          rng.normal(size=(1, 3)), np.zeros((1, 3)), np.full(1, 42.0))
    acc = rng.normal(size=3)
    obs, sobs = TrackerObservation(extended=fast.size == 42), ScalarTrackerObservation(extended=fast.size == 42)
    row("tracker observation (42 values)", lambda: obs.build(state, ref, acc[None]),
        lambda: sobs.build(state, ref, acc),
        bool(np.max(np.abs(obs.build(state, ref, acc[None]) - sobs.build(state, ref, acc))) <= 1e-12))
    P, xs, zs, r, h = np.eye(6) * 0.01, rng.normal(size=6), rng.normal(size=6), np.eye(6) * 0.0025, np.eye(6)
    row("Kalman update (position + velocity, 6 x 6, Joseph form)", lambda: filterpy_update(xs, P, zs, r, h),
        lambda: kf_update(xs, P, zs, r, h),
        bool(np.allclose(filterpy_update(xs, P, zs, r, h)[1], kf_update(xs, P, zs, r, h)[1], rtol=0, atol=1e-12)))
    mav = M.MAVLink(None, 1, 1)
    frame = b"".join(m.pack(mav) for m in (
        M.MAVLink_attitude_quaternion_message(1000, 1.0, 0.0, 0.0, 0.0, 0.01, 0.02, 0.03, [0.0] * 4),
        M.MAVLink_local_position_ned_message(1000, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3),
        M.MAVLink_highres_imu_message(1000000, 0.1, 0.2, -9.8, 0.01, 0.02, 0.03, 0.2, 0.0, 0.4, 1013.0, 0.0, 0.0,
                                      20.0, 0x1FFF, 0),
        M.MAVLink_hil_state_quaternion_message(1000000, [1.0, 0.0, 0.0, 0.0], 0.01, 0.02, 0.03, 473977000,
                                               85456000, 488000, 1, 2, 3, 100, 100, 0, 0, -1000)))

    def pymavlink_parse():
        parser = M.MAVLink(None, 245, 191)
        parser.robust_parsing = True
        return parser.parse_buffer(frame)

    same = [m.to_dict() for m in pymavlink_parse()] == [m.to_dict() for m in decode_datagram(frame)]
    row("lockstep frame datagram decoded (4 messages)", pymavlink_parse, lambda: decode_datagram(frame), same)
    frame_msgs = decode_datagram(frame)
    packer, encoder = M.MAVLink(None, 1, 1), M.MAVLink(None, 1, 1)
    same = all(m.pack(packer) == encode_message(encoder, m) for m in frame_msgs)
    row("lockstep frame's 4 messages packed", lambda: [m.pack(packer) for m in frame_msgs],
        lambda: [encode_message(encoder, m) for m in frame_msgs], same)
    traj = _mission_trajectory()
    table = ReferenceTable(traj, 1.0 / 125.0)
    ks = iter(range(10**9))

    def ref_time():
        return (next(ks) % (table.size - 1)) / 125.0 + 1e-12

    worst = max(float(np.max(np.abs(table.row(k / 125.0)[3].body_rate - traj.reference(k / 125.0 + 1e-12).body_rate)))
                for k in range(table.size))
    row("reference at a lockstep frame (position ... flat attitude, ReferenceSample)",
        lambda: traj.reference(ref_time()), lambda: table.row(ref_time()), worst <= 1e-9)
    return rows


def _mission_trajectory():
    """The desired trajectory of the fly benchmark's default world (A* plan), for the reference rows."""
    import numpy as np

    from edgeflight_cli.fly_cmds import build_world
    from firmware_sim.controller.mission import AStarPlanner, mission_trajectory
    from uav.trajectory import TrajectoryGenerator

    world, _ = build_world(None, 0, 0, 10, "10,25", False, 4.0, 1.0)
    gen = TrajectoryGenerator()
    home = np.array([0.0, 0.0, -0.05])
    return mission_trajectory(world.placed(home, 0.5), AStarPlanner(generator=gen).plan(world), home, 0.0, gen)


def _write_fastpaths(rows: list, start_load) -> None:
    load = os.getloadavg()
    write("sitl_fastpaths", "Flight loop pieces at batch 1: reference vs fast path (CPU time per call)", rows,
          [("what", "what"), ("reference_us", "reference [us]"), ("fast_us", "fast path [us]"),
           ("speedup", "speed-up"), ("same_result", "same result")],
          notes="CPU time of this thread per call, best of 3 runs. Reference: export.golden.GoldenModel.predict_raw, "
                "uav.controllers.TrackerObservation.build, filterpy.kalman.update, a pymavlink parser "
                "(parse_buffer on a fresh MAVLink object, as one datagram of a lockstep frame), pymavlink's pack, "
                "the trajectory's reference at the frame time (DesiredTrajectory.reference). Fast: "
                "export.golden_fast.DenseFastPath (identical codes), uav.observation_scalar (equal to 1e-12), "
                "firmware_sim.controller.estimation.kf_update (filterpy's operations), "
                "firmware_sim.mavlink_datagram.decode_datagram (the same message objects), encode_message (the same "
                "bytes), firmware_sim.controller.reference_table (the row computed once per flight, equal to 1e-9). "
                "Compiled actor: export.golden_fast as reference, firmware_sim.controller.actor_kernel (one numba "
                "call, identical codes) as fast path; output scaling: uav.controllers.command_from_output against "
                "the golden backend's form on Python floats (identical numbers). Shipped tracker bundle. "
                f"Load average at the start {start_load[0]:.1f}, when done {load[0]:.1f} on {os.cpu_count()} cores.",
          extra={"load_average": load, "load_average_at_start": start_load})


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="short runs (smoke test of the script)")
    parser.add_argument("--parts", default="lockstep,fly,fastpaths,messages",
                        help="comma-separated: lockstep, fly, fastpaths, messages, fly_ab (with --baseline)")
    parser.add_argument("--baseline", help="fly_ab: the git revision to compare this tree's lockstep flight with")
    parser.add_argument("--pairs", type=int, default=2, help="fly_ab: alternated pairs of flights")
    args = parser.parse_args()
    if args.quick:
        _results.use_quick()
    parts = set(args.parts.split(","))
    sim = 4.0 if args.quick else 20.0
    rows = []
    load_before = os.getloadavg()
    if "lockstep" in parts:
        for integrator in ("rkmk4", "lie_euler"):
            for batched, compiled in ((True, False), (False, False), (False, True)):
                row = bench_physics_only(integrator, sim / 2, batched, compiled)
                if row is not None:
                    rows.append(row)
                    print(f"{row['what']} {integrator}: {row['x_per_cpu']:.1f}x per CPU s", file=sys.stderr)
            for lean, batched in ((False, True), (False, False), (True, False)):
                rows.append(bench_lockstep(integrator, sim, lean=lean, batched=batched))
                print(f"{rows[-1]['what']} {integrator}: {rows[-1]['x_real_time']:.1f}x real time", file=sys.stderr)
    if "fly" in parts:
        for jit in (False, True):
            row = bench_lockstep_fly("rkmk4", jit=jit)
            if row is not None:
                rows.append(row)
                print(f"{row['what']}: {row['x_real_time']:.1f}x real time, {row['x_per_cpu']:.1f}x per CPU s",
                      file=sys.stderr)
    if rows:
        _write_lockstep(rows, load_before)
    if "fastpaths" in parts:
        _write_fastpaths(bench_fastpaths(200 if args.quick else 2000), os.getloadavg())
    if "messages" in parts:
        _messages(args.quick)
    if "fly_ab" in parts:
        if not args.baseline:
            parser.error("--parts fly_ab needs --baseline REV")
        from _sitl_ab import bench_fly_ab, write_fly_ab
        write_fly_ab(bench_fly_ab(args.baseline, 1 if args.quick else args.pairs), os.getloadavg())


def _compile_note() -> str:
    secs = jit_kernels.compile_seconds
    return ", ".join(f"{k} {v:.2f} s" for k, v in secs.items()) if secs else "none compiled"


def _write_lockstep(rows: list, start_load) -> None:
    lock = [r for r in rows if r["what"].startswith("lockstep")]
    best = max((r["x_real_time"] for r in lock), default=float("nan"))
    best_cpu = max((r["x_per_cpu"] for r in lock), default=float("nan"))
    fly = [r for r in lock if "int16" in r["what"]][::-1]  # the last: with the numba kernels where installed
    load = os.getloadavg()
    fly_note = (f"With the int16 actor (edgeflight fly --lockstep --no-plots, its own process; CPU s = the vehicle's "
                f"thread + the flight loop's thread, start-up and files excluded): {fly[0]['x_real_time']:.2f}x wall, "
                f"{fly[0]['x_per_cpu']:.2f}x per CPU s (the vehicle {fly[0]['vehicle_cpu_s']:.2f} s, the flight loop "
                f"{fly[0]['controller_cpu_s']:.2f} s; with the fly process's start-up, planning and files "
                f"{fly[0]['controller_process_cpu_s']:.2f} s: {fly[0]['x_per_cpu_with_startup']:.2f}x), the vehicle "
                f"alone {fly[0]['x_per_vehicle_cpu']:.1f}x per vehicle CPU s. " if fly else "")
    write("sitl_lockstep", "SITL lockstep speed (multiple of real time)", rows,
          [("what", "what"), ("integrator", "integrator"), ("sim_s", "sim s"), ("wall_s", "wall s"),
           ("x_real_time", "x real time (wall)"), ("cpu_s", "CPU s"), ("vehicle_cpu_s", "vehicle CPU s"),
           ("controller_cpu_s", "controller CPU s"), ("x_per_cpu", "sim s per CPU s")],
          notes=f"Physics 250 Hz, lockstep frames at 125 Hz (2 physics steps per frame). Controller processes: a "
                f"hover PD answering each frame with SET_ACTUATOR_CONTROL_TARGET, and edgeflight fly. "
                f"Target >= {LOCKSTEP_TARGET:g}x wall on an idle machine, >= 40x sim s per CPU s; "
                f"best lockstep measured {best:.1f}x wall-clock, {best_cpu:.1f}x sim s per CPU s (vehicle thread + "
                f"controller process). {fly_note}"
                f"numba kernels (firmware_sim.compiled: the vehicle's rigid-body integrator and autopilot cascade; "
                f"the flight loop's Kalman steps and int16 actor, controller.actor_kernel) run wherever a row does "
                f"not say otherwise; they are compiled or "
                f"loaded from numba's cache at start-up, outside every timed span (in this process "
                f"{_compile_note()}); 'as Python', batched and EDGEFLIGHT_JIT=0 rows run the same functions "
                f"uncompiled. "
                f"Load average at the start {start_load[0]:.1f}, when done: {load[0]:.1f} / {load[1]:.1f} / "
                f"{load[2]:.1f} (1/5/15 min) on "
                f"{os.cpu_count()} cores: the machine was shared with other work, which slows every wall-clock "
                f"number here; the CPU-time columns are the load-independent cost.",
          extra={"numba_compile_s": dict(jit_kernels.compile_seconds),
                 "target_x_real_time": LOCKSTEP_TARGET, "target_x_per_cpu": 40.0, "best_lockstep_x": best,
                 "best_lockstep_x_per_cpu": best_cpu, "load_average": load,
                 "load_average_at_start": start_load})


def _messages(quick: bool) -> None:
    msg_rows = [bench_inbound(2.0 if quick else 5.0), bench_telemetry(2.0 if quick else 5.0),
                bench_commands(200 if quick else 1000)]
    for r in msg_rows:
        print(r, file=sys.stderr)
    write("sitl_messages", "SITL message handling", msg_rows,
          [("what", "what"), ("sent_per_s", "sent/s"), ("processed_per_s", "processed/s"),
           ("accepted_per_s", "accepted/s"), ("real_time_factor", "real-time factor kept"),
           ("p50_ms", "p50 ms"), ("p99_ms", "p99 ms"), ("commands_per_s", "commands/s")],
          extra={"load_average": os.getloadavg()},
          notes="Inbound: valid SET_POSITION_TARGET_LOCAL_NED messages from a separate process on loopback, "
                "while the vehicle runs in real time (each is parsed, validated and applied). Packets the "
                "kernel drops when the vehicle's socket buffer is full are the difference between sent and "
                "processed.")


if __name__ == "__main__":
    main()
