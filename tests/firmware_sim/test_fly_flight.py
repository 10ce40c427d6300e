"""Full lockstep SITL flights of `edgeflight fly`: take off, follow the planner's waypoints
through an obstacle world, land; no collision; error, latency and commands reported; the
telemetry log replays with pymavlink. The CI flight runs the CLI in a subprocess against the
vehicle in a thread (loopback only)."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import numpy as np
import pytest
from pymavlink import mavutil
from test_fly_common import (
    SHIPPED_PLANNER,
    SHIPPED_TRACKER,
    column_world,
    heading_planner_bundle,
    lockstep_vehicle,
    untrained_tracker_bundle,
    vehicle_drained,
    write_world,
)

from firmware_sim.controller import FlightConfig, WorldFrame, fly

METRIC_KEYS = ("reached", "collided", "pos_err_l1_mean", "loop_latency_ms_p99", "commands_sent", "duration_s")


def _fly_cli(port, *args, timeout=240):
    return subprocess.run([sys.executable, "-m", "edgeflight_cli.main", "fly", "--connect", f"udpin://127.0.0.1:{port}",
                           "--lockstep", "--json", *args], capture_output=True, text=True, timeout=timeout)


def test_ci_flight_geometric_through_an_obstacle_world(tmp_path):
    planner = SHIPPED_PLANNER if SHIPPED_PLANNER.is_file() else heading_planner_bundle(tmp_path / "planner.ef16")
    world_file = write_world(column_world(), tmp_path / "world.npz")
    out = tmp_path / "out"
    with lockstep_vehicle() as (server, port):
        proc = _fly_cli(port, "--backend", "geometric", "--planner", str(planner), "--scenario-file", world_file,
                        "--out", str(out))
        status = vehicle_drained(server)  # every setpoint of the finished flight handled
    assert proc.returncode == 0, proc.stderr[-2000:]
    m = json.loads(proc.stdout)
    assert all(k in m for k in METRIC_KEYS)
    assert m["reached"] and not m["collided"] and m["landed"] and m["outcome"] == "reached"
    assert m["planner"] == "dqn" and m["planner_source"] == "bundle" and m["waypoints"] >= 5
    assert m["truth_source"] == "HIL_STATE_QUATERNION"  # the error is measured against ground truth
    assert 0.0 < m["pos_err_l1_mean"] < 0.3 and m["final_error_m"] < 0.3 and m["min_clearance_m"] > 0.0
    assert m["control_rate_hz"] == pytest.approx(125.0, rel=0.01)  # every lockstep frame answered
    assert m["loop_latency_ms_p99"] > 0 and m["duration_s"] > 10
    # the vehicle agrees: it took every command, landed and disarmed, never crashed
    assert status["counters"]["setpoints"] == m["commands_sent"] and status["counters"]["setpoints_rejected"] == 0
    assert not status["armed"] and status["landed"] and not status["crashed"]
    # outputs: a .tlog that pymavlink replays, a CSV, plots, metrics.json
    log = mavutil.mavlink_connection(str(out / "flight.tlog"), dialect="common")
    counts = {}
    while (msg := log.recv_match()) is not None:
        counts[msg.get_type()] = counts.get(msg.get_type(), 0) + 1
    assert counts["SET_ACTUATOR_CONTROL_TARGET"] == m["commands_sent"]
    assert counts["HIGHRES_IMU"] >= m["commands_sent"] and counts["HEARTBEAT"] > 5 and counts["COMMAND_ACK"] >= 2
    with open(out / "flight.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) >= m["tracking_steps"] and {"t", "phase", "ref_x", "thrust_n", "latency_ms"} <= set(rows[0])
    assert {r["phase"] for r in rows} >= {"takeoff", "mission", "settle", "landing"}
    for name in ("path_3d.png", "tracking.png"):
        assert (out / name).stat().st_size > 10_000
    assert json.loads((out / "metrics.json").read_text())["commands_sent"] == m["commands_sent"]


def test_setpoint_mode_flies_the_same_mission_with_the_vehicle_controller(tmp_path):
    world = WorldFrame(np.zeros((10, 10, 10), dtype=bool), np.array([3, 3, 9]), np.array([5, 4, 9]))
    with lockstep_vehicle() as (server, port):
        m = fly(FlightConfig(world=world, connect=f"udpin:127.0.0.1:{port}", lockstep=True, setpoints=True,
                             settle_s=2.0, out_dir=str(tmp_path), plots=False))
        status = vehicle_drained(server)
    assert m["mode"] == "setpoints" and m["backend"] == "setpoints"
    assert m["planner"] == "astar" and m["planner_source"].startswith("fallback")  # said, never silent
    assert m["reached"] and m["landed"] and not m["collided"]
    assert status["counters"]["setpoints"] == m["commands_sent"] and not status["armed"]
    log = mavutil.mavlink_connection(str(tmp_path / "flight.tlog"), dialect="common")
    n = 0
    while log.recv_match(type="SET_POSITION_TARGET_LOCAL_NED") is not None:
        n += 1
    assert n == m["commands_sent"]


def test_untrained_int16_actor_does_not_fly_and_the_flight_says_so(tmp_path):
    """An untrained actor in the loop (golden backend): the vehicle goes down, the controller
    reports the crash and stops instead of hanging or claiming success."""
    tracker = untrained_tracker_bundle(tmp_path / "tracker.ef16")
    world = WorldFrame(np.zeros((10, 10, 10), dtype=bool), np.array([3, 3, 7]), np.array([5, 4, 7]))
    with lockstep_vehicle() as (server, port):
        m = fly(FlightConfig(world=world, connect=f"udpin:127.0.0.1:{port}", lockstep=True, backend="golden",
                             tracker=tracker, max_wall_s=120))
    assert m["backend"] == "golden" and m["backend_info"]["inferences"] > 10
    assert not m["reached"]
    assert m["crashed"] or m["outcome"].startswith("not reached") or m["outcome"].startswith("aborted")


@pytest.mark.skipif(not SHIPPED_TRACKER.is_file(),
                    reason="the shipped tracker bundle artifacts/tracker.ef16 does not exist yet")
def test_shipped_int16_actor_flies_the_obstacle_mission(tmp_path):
    planner = SHIPPED_PLANNER if SHIPPED_PLANNER.is_file() else heading_planner_bundle(tmp_path / "planner.ef16")
    with lockstep_vehicle() as (server, port):
        m = fly(FlightConfig(world=column_world(), connect=f"udpin:127.0.0.1:{port}", lockstep=True, backend="golden",
                             tracker=str(SHIPPED_TRACKER), planner=str(planner), out_dir=str(tmp_path)))
    print({k: m[k] for k in METRIC_KEYS})
    assert m["backend"] == "golden" and m["landed"]
    assert m["reached"] and not m["collided"], m["outcome"]


def _rows(path):
    """The CSV without its timing columns (wall clock and CPU time of each step)."""
    from firmware_sim.controller.flight_log import TIMING_COLUMNS

    with open(path) as f:
        rows = list(csv.reader(f))
    keep = [i for i, name in enumerate(rows[0]) if name not in TIMING_COLUMNS]
    return [[row[i] for i in keep] for row in rows]


def test_lockstep_flights_are_reproducible(tmp_path):
    """One seed, one flight: the same mission flown twice gives the same CSV bit for bit
    (what makes backends comparable on the same mission)."""
    world = WorldFrame(np.zeros((10, 10, 10), dtype=bool), np.array([3, 3, 9]), np.array([4, 4, 9]))
    for run in ("a", "b"):
        with lockstep_vehicle(seed=7) as (server, port):
            fly(FlightConfig(world=world, connect=f"udpin:127.0.0.1:{port}", lockstep=True, backend="pid",
                             settle_s=0.5, out_dir=str(tmp_path / run), plots=False))
    a, b = _rows(tmp_path / "a" / "flight.csv"), _rows(tmp_path / "b" / "flight.csv")
    assert len(a) > 500 and a == b


def test_rtl_backend_in_the_loop_matches_golden(tmp_path):
    """The rtl backend (Amaranth simulation of the MAC array) on a small actor: the same codes,
    hence the same command, as the golden model; cycles counted."""
    from firmware_sim.controller.backends import make_backend
    from uav.controllers import ReferenceSample
    from uav.dynamics import QuadState

    path = untrained_tracker_bundle(tmp_path / "small.ef16", sizes=(36, 8, 4))
    rtl = make_backend("rtl", path, dt=0.008, rtl_lanes=4, rtl_sim="amaranth")
    golden = make_backend("golden", path, dt=0.008)
    state = QuadState.hover(1, [0.0, 0.0, -1.0])
    for target in ([0.2, 0.0, -1.0], [0.0, -0.3, -1.4]):
        ref = ReferenceSample.hover(1, target)
        a, b = rtl.command(0.0, state, ref, np.zeros(3)), golden.command(0.0, state, ref, np.zeros(3))
        assert a[0] == b[0] and np.array_equal(a[1], b[1])
    info = rtl.info()
    assert info["rtl_mismatched_codes"] == 0 and info["rtl_cycles_per_inference"] > 0


@pytest.mark.slow
def test_rtl_flight_is_the_golden_flight_bit_for_bit(tmp_path):
    """The whole lockstep mission with the Verilator-simulated array in the loop equals the
    golden flight row for row (minutes: Verilator builds the array for the bundle once)."""
    from hdl import verilator

    if not verilator.available():
        pytest.skip("verilator is not installed")
    tracker = str(SHIPPED_TRACKER) if SHIPPED_TRACKER.is_file() else untrained_tracker_bundle(tmp_path / "t.ef16")
    world = WorldFrame(np.zeros((10, 10, 10), dtype=bool), np.array([3, 3, 9]), np.array([4, 4, 9]))
    results = {}
    for backend in ("golden", "rtl"):
        with lockstep_vehicle(seed=3) as (server, port):
            results[backend] = fly(FlightConfig(world=world, connect=f"udpin:127.0.0.1:{port}", lockstep=True,
                                                backend=backend, tracker=tracker, out_dir=str(tmp_path / backend),
                                                plots=False, max_wall_s=1200))
    assert results["rtl"]["backend_info"]["rtl_mismatched_codes"] == 0
    assert _rows(tmp_path / "golden" / "flight.csv") == _rows(tmp_path / "rtl" / "flight.csv")


def test_real_time_flight_against_the_real_time_vehicle(tmp_path):
    """No lockstep: the vehicle runs on the wall clock (as PX4 does), the loop runs on each
    fresh IMU sample (>= rate_hz with a wall-clock fallback) and stamps nothing.

    The vehicle runs at a tenth of real time (`speed=0.1`, sim seconds per wall second), so
    that the loop keeps up with it by a wide margin on a machine shared with other work (at a
    quarter, with a load average of 11 on 2 cores, the starved loop answered 20 ms of sim time
    late at p99 and the vehicle crashed while taking off);
    the code paths are those of real time (nothing stamped, wall-clock timers). Seed 3: the
    vehicle's own position error is small at the target (final error ~7 cm, against 18-28 cm
    with seed 2), so `reached` (within 0.3 m) holds with a wide margin."""
    from test_fly_common import free_udp_port

    from firmware_sim.sitl import SitlConfig, SitlServer

    port = free_udp_port()
    server = SitlServer(SitlConfig(offboard_port=port, offboard_local_port=0, gcs_port=None, integrator="lie_euler",
                                   seed=3, speed=0.1)).start()
    world = WorldFrame(np.zeros((10, 10, 10), dtype=bool), np.array([3, 3, 9]), np.array([4, 4, 9]))
    try:
        m = fly(FlightConfig(world=world, connect=f"udpin:127.0.0.1:{port}", backend="geometric", max_wall_s=300,
                             out_dir=str(tmp_path), plots=False))
        status = vehicle_drained(server)
    finally:
        server.stop()
    assert not m["lockstep"] and m["reached"] and m["landed"] and not m["collided"]
    assert m["pos_err_l1_mean"] < 0.4 and m["control_rate_hz"] > 0  # the rate is the machine's: no claim here
    assert not status["armed"] and status["counters"]["setpoints_rejected"] == 0


def test_udpout_connection_to_the_vehicles_own_port(tmp_path):
    """`--connect udpout://127.0.0.1:PORT`: the controller talks first (its 1 Hz HEARTBEAT)
    and the vehicle streams to it, as MAVSDK's udpout or a companion computer would."""
    from test_fly_common import free_udp_port

    vehicle_port = free_udp_port()
    world = WorldFrame(np.zeros((10, 10, 10), dtype=bool), np.array([3, 3, 9]), np.array([4, 3, 9]))
    with lockstep_vehicle(offboard_local_port=vehicle_port) as (server, _):
        m = fly(FlightConfig(world=world, connect=f"udpout://127.0.0.1:{vehicle_port}", lockstep=True,
                             setpoints=True, settle_s=0.5))
    assert m["reached"] and m["landed"]
