"""Shared helpers for the `edgeflight fly` tests (a lockstep vehicle in a thread, test worlds,
test bundles built with export's numpy path, no torch), plus unit tests of the pure pieces:
the estimator on synthetic data, the flat attitude, connection URLs, world placement, the
planners and the desired trajectory."""

from __future__ import annotations

import contextlib
import math
import os
import select
import socket
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from pymavlink.dialects.v20 import common as M  # noqa: E402
from scipy.sparse import lil_matrix  # noqa: E402
from scipy.sparse.csgraph import dijkstra  # noqa: E402

from firmware_sim.controller.backends import (  # noqa: E402
    ActorBackend,
    load_tracker_model,
    make_backend,
    normalized_controls,
)
from firmware_sim.controller.estimation import NavigationFilter, world_acceleration  # noqa: E402
from firmware_sim.controller.link import parse_connection  # noqa: E402
from firmware_sim.controller.mission import (  # noqa: E402
    AStarPlanner,
    DqnPlanner,
    WorldFrame,
    flat_attitude,
    load_planner,
    mission_trajectory,
    safe_moves,
)
from firmware_sim.sitl import SitlConfig, SitlServer  # noqa: E402
from uav.constants import GRAVITY  # noqa: E402
from uav.controllers import ReferenceSample, TrackerObservation, command_from_output  # noqa: E402
from uav.dynamics import QuadrotorParams, QuadState  # noqa: E402
from uav.references import differential_flatness  # noqa: E402
from uav.so3 import rotation_from_euler, rotation_from_quaternion  # noqa: E402
from uav.trajectory import dense_positions  # noqa: E402
from uav.world import (  # noqa: E402
    ACTIONS,
    Scenarios,
    encode,
    generate_scenarios,
    save_scenario_file,
    trajectory_collides,
)

GRID = 10  # the planner's grid size (the shipped planner is trained on 10^3)
SHIPPED_PLANNER = Path(__file__).resolve().parents[2] / "artifacts" / "planner.ef16"
SHIPPED_TRACKER = Path(__file__).resolve().parents[2] / "artifacts" / "tracker.ef16"


# ---------------------------------------------------------------------- helpers
def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def lockstep_vehicle(port: int | None = None, **overrides):
    """`edgeflight sitl --lockstep` in a thread, sending to a loopback port; yields (server, port)."""
    port = port or free_udp_port()
    cfg = dict(offboard_port=port, offboard_local_port=0, gcs_port=None, lockstep=True, integrator="lie_euler",
               seed=1)
    cfg.update(overrides)
    server = SitlServer(SitlConfig(**cfg)).start()
    try:
        yield server, port
    finally:
        server.stop()
        assert server.error is None, server.error


def vehicle_drained(server: SitlServer, timeout_s: float = 60.0) -> dict:
    """The vehicle's status once it has handled every datagram sent to it before this call.

    A PING (to all systems) goes to the vehicle's offboard port; the vehicle reads that
    socket in arrival order and answers the PING after everything queued before it, so
    its counters then include every setpoint of a flight that has already ended.
    `timeout_s` only guards against a vehicle that never answers."""
    port = server.status()["links"]["offboard"]["port"]
    mav = M.MAVLink(None, srcSystem=250, srcComponent=190)
    parser = M.MAVLink(None)
    parser.robust_parsing = True
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        sock.sendto(M.MAVLink_ping_message(0, 4242, 0, 0).pack(mav), ("127.0.0.1", port))
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            ready, _, _ = select.select([sock], [], [], 0.5)
            if not ready:
                continue
            for msg in parser.parse_buffer(sock.recv(65535)) or []:
                if msg.get_type() == "PING" and msg.seq == 4242 and msg.target_system == 250:
                    return server.status()
    raise AssertionError(f"the vehicle did not answer a PING within {timeout_s:g} s")


def column_world() -> WorldFrame:
    """A 10^3 world whose straight line from start to target is blocked by a column of
    obstacles (and a few more cells around), start and target on the bottom layer."""
    occ = np.zeros((GRID, GRID, GRID), dtype=bool)
    occ[4, 5, 6:10] = True  # the column in the way
    occ[5, 3, 8:10] = True
    occ[2, 7, 7:10] = True
    occ[6, 6, 9] = True
    return WorldFrame(occ, np.array([2, 5, 9]), np.array([7, 5, 9]))


def write_world(world: WorldFrame, path) -> str:
    save_scenario_file(path, Scenarios(world.occupancy[None], world.start[None], world.target[None]))
    return str(path)


def heading_planner_bundle(path, size: int = GRID) -> str:
    """A planner-shaped int16 bundle (conv3d on the grid -> flatten, the 9-vector joined,
    two dense layers, 26 Q values) whose weights are set by hand so that
    Q_a = -(b - b_target) . d_a / |d_a|: it prefers the move best aligned with the direction
    to the target (a greedy heading planner, not a trained DQN; the grid features get zero
    weight). Built with export's numpy path (graph -> quantize -> write), as `edgeflight
    export` builds bundles."""
    from export.bundle import write_bundle
    from export.graph import graph_from_layers
    from export.quantize import quantize_graph

    rng = np.random.default_rng(0)
    layers = [{"op": "conv3d", "param": "conv1", "stride": 2, "padding": 0, "name": "conv1"},
              {"op": "relu", "name": "r1"}, {"op": "flatten", "name": "features"},
              {"op": "concat", "inputs": ["features", "state"], "name": "joined"},
              {"op": "dense", "param": "fc1", "name": "fc1"}, {"op": "relu", "name": "h1"},
              {"op": "dense", "param": "fc2", "name": "q"}]
    side = (size - 2) // 2 + 1
    n_feat = 2 * side**3
    fc1 = np.zeros((6, n_feat + 9))
    for i in range(3):  # relu(+b_i) and relu(-b_i): b_i = h_i - h_{i+3}
        fc1[i, n_feat + i], fc1[3 + i, n_feat + i] = 1.0, -1.0
    d = ACTIONS / np.linalg.norm(ACTIONS, axis=1, keepdims=True)
    fc2 = np.concatenate([-d, d], axis=1)
    state = {"conv1.weight": rng.normal(0, 0.01, (2, 1, 2, 2, 2)), "conv1.bias": np.zeros(2), "fc1.weight": fc1,
             "fc1.bias": np.zeros(6), "fc2.weight": fc2, "fc2.bias": np.zeros(26)}
    g = graph_from_layers("planner", "planner_dqn", {"grid": (1, size, size, size), "state": (9,)}, layers, state,
                          outputs=[{"name": "q"}])
    sc = generate_scenarios(64, 1, size=size, obstacles=(0, 25))
    grids = encode(sc.occupancy, sc.target, sc.start)[:, None].astype(float)
    states = np.concatenate([rng.uniform(-size, size, (64, 3)), rng.uniform(-2, 2, (64, 3)),
                             rng.uniform(-3, 3, (64, 3))], axis=1)
    write_bundle(quantize_graph(g, {"grid": grids, "state": states}), path)
    return str(path)


def untrained_tracker_bundle(path, sizes=(36, 64, 128, 128, 4), seed: int = 0) -> str:
    """An untrained actor of the tracker's shape (random weights, ReLU, LeakyReLU 2^-7 out)."""
    from export.bundle import write_bundle
    from export.graph import graph_from_layers
    from export.quantize import quantize_graph

    rng = np.random.default_rng(seed)
    state, layers = {}, []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        state[f"net.{2 * i}.weight"] = rng.normal(0, 1 / math.sqrt(a), (b, a))
        state[f"net.{2 * i}.bias"] = rng.normal(0, 0.05, b)
        layers.append({"op": "dense", "param": f"net.{2 * i}", "name": f"fc{i + 1}"})
        layers.append({"op": "relu", "name": f"h{i + 1}"} if i < len(sizes) - 2 else
                      {"op": "leaky_relu", "slope": 1 / 128, "name": "action"})
    g = graph_from_layers("tracker", "tracker_actor", {"state": (sizes[0],)}, layers, state)
    write_bundle(quantize_graph(g, {"state": rng.normal(0, 1.5, (256, sizes[0]))}), path)
    return str(path)


# ---------------------------------------------------------------------- estimator
def _synthetic_flight(seed: int, dt: float = 0.008, duration: float = 10.0):
    """Truth of a smooth 3-D path with a turning attitude; the IMU's specific force, and
    noisy position/velocity reports (white noise)."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration, dt)
    w = 0.6
    pos = np.stack([3 * np.sin(w * t), 2 * np.cos(0.5 * w * t), -2 - 0.5 * np.sin(0.3 * t)], axis=1)
    vel = np.stack([3 * w * np.cos(w * t), -w * np.sin(0.5 * w * t), -0.15 * np.cos(0.3 * t)], axis=1)
    acc = np.stack([-3 * w * w * np.sin(w * t), -0.5 * w * w * np.cos(0.5 * w * t), 0.045 * np.sin(0.3 * t)], axis=1)
    rot = [rotation_from_euler(0.2 * np.sin(t_), 0.1 * np.cos(1.3 * t_), 0.4 * t_) for t_ in t]
    f = np.array([np.asarray(r).T @ (a - np.array([0, 0, GRAVITY])) for r, a in zip(rot, acc)])
    return t, pos, vel, rot, f, rng


def _run_filter(nav, t, pos, vel, rot, f, rng, imu_std=0.05, pos_std=0.05, vel_std=0.05, drop=None):
    est_p, est_v, meas_p = [], [], []
    for k in range(len(t)):
        if drop is None or not (drop[0] <= t[k] < drop[1]):
            zp = pos[k] + rng.normal(0, pos_std, 3)
            zv = vel[k] + rng.normal(0, vel_std, 3)
            nav.update_position(t[k], zp, zv)
            meas_p.append(zp - pos[k])
        nav.predict_imu(t[k], np.asarray(rot[k]), f[k] + rng.normal(0, imu_std, 3))
        est_p.append(nav.position)
        est_v.append(nav.velocity)
    return np.array(est_p), np.array(est_v), np.array(meas_p)


def test_world_acceleration_inverts_the_accelerometer_model():
    r = np.asarray(rotation_from_euler(0.3, -0.2, 1.0))
    a = np.array([1.0, -2.0, 0.5])
    f = r.T @ (a - np.array([0.0, 0.0, GRAVITY]))
    assert np.allclose(world_acceleration(r, f), a)
    assert np.allclose(world_acceleration(np.eye(3), [0, 0, -GRAVITY]), 0.0)  # at rest, z down
    q = [math.cos(0.35), 0.0, 0.0, math.sin(0.35)]  # 0.7 rad of yaw
    assert np.allclose(rotation_from_quaternion(q), np.asarray(rotation_from_euler(0.0, 0.0, 0.7)))


def test_filter_beats_its_measurements_and_is_consistent():
    t, pos, vel, rot, f, rng = _synthetic_flight(seed=0)
    nav = NavigationFilter(accel_std=0.1, position_std=0.05, velocity_std=0.05)
    est_p, est_v, meas = _run_filter(nav, t, pos, vel, rot, f, rng)
    skip = 100  # after convergence
    err_p = np.linalg.norm(est_p[skip:] - pos[skip:], axis=1)
    err_v = np.linalg.norm(est_v[skip:] - vel[skip:], axis=1)
    raw = np.linalg.norm(meas[skip:], axis=1)
    assert np.sqrt(np.mean(err_p**2)) < 0.5 * np.sqrt(np.mean(raw**2))  # fusing the IMU halves the error
    assert np.sqrt(np.mean(err_v**2)) < 0.05  # better than one velocity report (0.087 m/s RMS in 3-D)
    # the final covariance describes the final error (white noise: the filter is consistent)
    e = np.concatenate([est_p[-1] - pos[-1], est_v[-1] - vel[-1]])
    assert e @ np.linalg.solve(nav.covariance, e) < 25.0  # chi-square, 6 dof: p(> 25) ~ 3e-4


def test_position_only_filter_estimates_velocity_far_better_than_differences():
    t, pos, vel, rot, f, rng = _synthetic_flight(seed=1)
    nav = NavigationFilter(fuse_velocity=False)
    est_p, est_v, meas = _run_filter(nav, t, pos, vel, rot, f, rng)
    err_v = np.sqrt(np.mean(np.linalg.norm(est_v[100:] - vel[100:], axis=1) ** 2))
    diff_v = np.diff(pos + np.concatenate([meas, meas[-1:]])[: len(pos)], axis=0) / 0.008
    diff_err = np.sqrt(np.mean(np.linalg.norm(diff_v[100:] - vel[101:], axis=1) ** 2))
    assert err_v < 0.15 and err_v < diff_err / 20


def test_filter_dead_reckons_through_a_position_outage_and_reports_its_age():
    t, pos, vel, rot, f, rng = _synthetic_flight(seed=2)
    nav = NavigationFilter()
    est_p, _, _ = _run_filter(nav, t, pos, vel, rot, f, rng, drop=(5.0, 5.5))
    k = np.searchsorted(t, 5.49)
    assert np.linalg.norm(est_p[k] - pos[k]) < 0.1  # IMU-only for 0.5 s stays within 10 cm
    nav2 = NavigationFilter()
    nav2.update_position(0.0, np.zeros(3), np.zeros(3))
    assert nav2.age(0.7) == pytest.approx(0.7) and NavigationFilter().age(1.0) == math.inf
    with pytest.raises(ValueError):
        nav2.update_position(0.1, [math.nan, 0, 0], [0, 0, 0])
    with pytest.raises(ValueError):
        nav2.predict_imu(0.1, np.eye(3), [0, math.inf, 0])


# ---------------------------------------------------------------------- flat attitude, backends
def test_flat_attitude_equals_uav_references_differential_flatness():
    rng = np.random.default_rng(5)
    for _ in range(100):
        a, j, yaw = rng.normal(0, 3, 3), rng.normal(0, 5, 3), rng.uniform(-3, 3)
        r, w, wd, f = flat_attitude(a, j, yaw, 4.34)
        ref = differential_flatness(a[None], j[None], np.zeros((1, 3)), np.array([yaw]), mass=4.34)
        assert np.allclose(r, ref.rotation[0], atol=1e-12) and np.allclose(w, ref.body_rate[0], atol=1e-12)
        assert np.allclose(wd, ref.body_acc[0], atol=1e-12) and f == pytest.approx(ref.thrust[0], abs=1e-12)
    with pytest.raises(ValueError):
        flat_attitude([0.0, 0.0, GRAVITY], [0, 0, 0], 0.0, 4.34)


def test_normalized_controls_follow_the_vehicle_scaling():
    p = QuadrotorParams()
    c = normalized_controls(p.hover_thrust, [3.35, -6.7, 0.017], p)
    assert c[:4] == pytest.approx([0.5, -1.0, 0.5, p.hover_thrust / 85.0]) and len(c) == 8
    assert normalized_controls(200.0, [99, -99, 1], p)[:4] == [1.0, -1.0, 1.0, 1.0]
    assert normalized_controls(-5.0, [0, 0, 0], p)[3] == 0.0


def test_golden_backend_is_the_bundle_through_the_shared_observation(tmp_path):
    path = untrained_tracker_bundle(tmp_path / "tracker.ef16")
    backend = make_backend("golden", path, dt=0.008)
    assert isinstance(backend, ActorBackend) and backend.observation.size == 36
    rng = np.random.default_rng(0)
    model = load_tracker_model(path)
    for _ in range(5):
        state = QuadState(rng.normal(0, 1, (1, 3)), rng.normal(0, 1, (1, 3)),
                          np.asarray(rotation_from_euler(*rng.uniform(-0.3, 0.3, 3)))[None], rng.normal(0, 0.2, (1, 3)))
        ref = ReferenceSample.hover(1, rng.normal(0, 1, 3), yaw=0.3)
        acc = rng.normal(0, 1, 3)
        thrust, torque = backend.command(0.0, state, ref, acc)
        obs = TrackerObservation(dt=0.008).build(state, ref, acc[None])
        y = model.predict_raw({"state": obs})["action"]
        t_ref, tau_ref = command_from_output(y)
        assert thrust == t_ref[0] and np.array_equal(torque, tau_ref[0])
    with pytest.raises(ValueError, match="tracker bundle"):
        make_backend("golden", None)
    with pytest.raises(ValueError, match="not a tracker"):
        load_tracker_model(heading_planner_bundle(tmp_path / "planner.ef16"))


# ---------------------------------------------------------------------- connections
@pytest.mark.parametrize("url, device, baud", [
    ("udpin://0.0.0.0:14540", "udpin:0.0.0.0:14540", 57600),
    ("udp://:14540", "udpin:127.0.0.1:14540", 57600),  # no host: loopback only
    ("udpout://127.0.0.1:14580", "udpout:127.0.0.1:14580", 57600),
    ("tcp://127.0.0.1:5760", "tcp:127.0.0.1:5760", 57600),
    ("serial:///dev/ttyUSB0:921600", "/dev/ttyUSB0", 921600),
    ("serial:///dev/pts/3", "/dev/pts/3", 57600),
    ("udpin:127.0.0.1:14540", "udpin:127.0.0.1:14540", 57600),
    ("/dev/ttyACM0:115200", "/dev/ttyACM0", 115200),
])
def test_connection_urls(url, device, baud):
    assert parse_connection(url) == (device, baud)


@pytest.mark.parametrize("url", ["", "http://x:1", "udpin://0.0.0.0", "udpin://0.0.0.0:99999", "udpin://h:port"])
def test_bad_connection_urls(url):
    with pytest.raises(ValueError):
        parse_connection(url)


# ---------------------------------------------------------------------- world, planners, trajectory
def test_world_placement_puts_the_start_cell_above_home():
    w = column_world().placed(np.array([1.0, -2.0, 0.1]), floor_clearance=0.5)
    start = w.cell_centre_ned(w.start)
    assert start[:2] == pytest.approx([1.0, -2.0]) and start[2] == pytest.approx(0.1 - 1.0)  # bottom layer: 1 m up
    assert np.allclose(w.to_grid(w.to_ned(np.array([1.0, 2.0, 3.0]))), [1.0, 2.0, 3.0])
    occ = np.zeros((4, 4, 4), dtype=bool)
    occ[1, 1, 3] = True
    blocked = WorldFrame(occ, np.array([1, 1, 1]), np.array([3, 3, 3]))
    assert blocked.column_blocked(blocked.start) and not blocked.column_blocked(blocked.target)
    with pytest.raises(ValueError, match="below the start"):
        blocked.check_flyable()
    with pytest.raises(ValueError):
        WorldFrame(occ, np.array([1, 1, 3]), np.array([3, 3, 3]))  # start in an obstacle
    # clearance: distance to the nearest obstacle box, 0 inside
    grid_p = np.array([[1.0, 1.0, 3.0], [1.0, 1.0, 1.0], [3.0, 1.0, 3.0]])
    assert np.allclose(blocked.obstacle_clearance(blocked.to_ned(grid_p)), [0.0, 1.5, 1.5])


def test_safe_moves_forbid_corner_cutting():
    occ = np.zeros((5, 5, 5), dtype=bool)
    occ[3, 2, 2] = True
    legal = safe_moves(occ, np.array([2, 2, 2]))
    move = {tuple(a): ok for a, ok in zip(ACTIONS.tolist(), legal)}
    assert not move[(1, 0, 0)] and not move[(1, 1, 0)] and not move[(1, -1, 1)]  # through / past the corner
    assert move[(0, 1, 0)] and move[(-1, 1, 1)]
    assert not safe_moves(occ, np.array([0, 0, 0]))[0]  # out of the grid


def _dijkstra_cost(world: WorldFrame) -> float:
    n = world.size
    idx = lambda c: (c[0] * n + c[1]) * n + c[2]  # noqa: E731
    graph = lil_matrix((n**3, n**3))
    lengths = np.linalg.norm(ACTIONS, axis=1)
    for c in np.argwhere(~world.occupancy):
        for a in np.flatnonzero(safe_moves(world.occupancy, c)):
            graph[idx(c), idx(c + ACTIONS[a])] = lengths[a]
    return float(dijkstra(graph.tocsr(), indices=idx(world.start))[idx(world.target)])


def test_astar_fallback_finds_a_shortest_legal_path():
    for seed in range(3):
        sc = generate_scenarios(1, seed, size=6, obstacles=(8, 20), min_distance=3)
        world = WorldFrame(sc.occupancy[0], sc.start[0], sc.target[0])
        plan = AStarPlanner().plan(world)
        assert plan.reached
        moves = np.diff(plan.cells, axis=0)
        assert np.linalg.norm(moves, axis=1).sum() == pytest.approx(_dijkstra_cost(world))


def test_dqn_planner_bundle_plans_collision_free_moves(tmp_path):
    planner = load_planner(heading_planner_bundle(tmp_path / "planner.ef16"))
    assert isinstance(planner, DqnPlanner) and planner.state_frame == "target"
    world = column_world()
    plan = planner.plan(world)
    assert plan.reached and plan.planner == "dqn" and np.array_equal(plan.cells[-1], world.target)
    assert np.all(np.abs(np.diff(plan.cells, axis=0)).max(axis=1) == 1)  # one neighbour cell per move
    assert len({tuple(c) for c in plan.cells}) == len(plan.cells)  # no loops flown
    for seg in plan.segments:
        assert not trajectory_collides(world.occupancy[None], dense_positions(seg, 8))[0]
    assert plan.waypoints <= 8 and len(plan.decision_ms) == plan.decisions
    small = WorldFrame(np.zeros((6, 6, 6), dtype=bool), np.array([0, 0, 5]), np.array([4, 4, 5]))
    with pytest.raises(ValueError, match="10\\^3"):
        planner.plan(small)


def test_mission_trajectory_climbs_then_follows_the_plan_continuously():
    world = column_world()
    plan = AStarPlanner().plan(world)
    home = np.array([0.3, -0.2, 0.0])
    placed = world.placed(home)
    traj = mission_trajectory(placed, plan, home, yaw=0.2)
    p0, v0, a0, _ = traj.sample(0.0)
    assert np.allclose(p0, home) and np.allclose(v0, 0) and np.allclose(a0, 0)
    pt, _, _, _ = traj.sample(traj.phase_ends["takeoff"])
    assert np.linalg.norm(pt - placed.cell_centre_ned(world.start)) < 0.02
    pe, ve, _, _ = traj.sample(traj.duration - 1e-9)
    assert np.linalg.norm(pe - placed.cell_centre_ned(world.target)) < 0.03 and np.linalg.norm(ve) < 0.1
    # exact in-step values: velocity is the derivative of position, no jumps anywhere
    ts = np.linspace(0.0, traj.duration, 4001)
    pos = np.array([traj.sample(x)[0] for x in ts])
    vel = np.array([traj.sample(x)[1] for x in ts])
    fd = np.gradient(pos, ts, axis=0)
    assert np.abs(fd[1:-1] - vel[1:-1]).max() < 0.01
    assert np.abs(np.diff(pos, axis=0)).max() < 0.01
    assert not placed.obstacle_cells_entered(traj.positions(8)).size
    ref = traj.reference(3.0)
    assert ref.rotation.shape == (1, 3, 3) and ref.yaw[0] == 0.2


# ---------------------------------------------------------------------- vehicle state, phases
def test_vehicle_state_reads_modes_and_attitude_with_the_shared_rules():
    from firmware_sim.controller.phase_machine import PhaseMachine
    from firmware_sim.controller.phases import Phase
    from firmware_sim.controller.vehicle_state import VehicleState
    from uav.px4 import MAIN, SUB, custom_mode

    clock, notes = [], []
    v = VehicleState(on_clock=clock.append, on_note=notes.append)
    hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, M.MAV_MODE_FLAG_SAFETY_ARMED,
                                     custom_mode(MAIN.AUTO, SUB.LAND), M.MAV_STATE_ACTIVE, 3)
    assert v.read_heartbeat(hb) == (True, False) and v.in_mode(MAIN.AUTO, SUB.LAND) and not v.in_mode(MAIN.OFFBOARD)
    q = np.array([0.9, 0.1, -0.3, 0.2])
    att = M.MAVLink_attitude_quaternion_message(1500, *q, 0.1, 0.2, 0.3)
    assert v.read("ATTITUDE_QUATERNION", att) is False and clock == [1.5] and v.vt == 1.5
    assert np.abs(v.rotation - rotation_from_quaternion(q / np.linalg.norm(q))).max() < 1e-15
    assert v.yaw() == math.atan2(v.rotation[1, 0], v.rotation[0, 0])
    with pytest.raises(ValueError):  # malformed content is never applied
        v.read("ATTITUDE_QUATERNION", M.MAVLink_attitude_quaternion_message(1600, 0, 0, 0, 0, 0, 0, 0))
    assert v.vt == 1.5 and clock == [1.5]
    imu = M.MAVLink_highres_imu_message(1_508_000, 0.0, 0.0, -GRAVITY, *[0.0] * 10, 0)
    assert v.read("HIGHRES_IMU", imu) is True and v.frame_us == 1_508_000
    v.reset()
    assert v.vt is None and v.rotation is None and not v.armed
    assert set(PhaseMachine._HANDLERS) == set(Phase)  # one table entry per phase


def test_a_repeated_position_report_is_fused_once():
    """A lockstep frame the vehicle repeats (its controller was slow) carries the same report
    again: the estimate must not change, or a slow backend would fly a different flight."""
    nav = NavigationFilter()
    nav.update_position(0.0, (0.0, 0.0, -1.0), (0.0, 0.0, 0.0))
    nav.predict_imu(0.008, np.eye(3), (0.0, 0.0, -GRAVITY))
    nav.update_position(0.008, (0.01, 0.0, -1.0), (0.1, 0.0, 0.0))
    once = (nav.x.copy(), nav.P.copy(), nav.updates)
    nav.update_position(0.008, (0.01, 0.0, -1.0), (0.1, 0.0, 0.0))
    np.testing.assert_array_equal(nav.x, once[0])
    np.testing.assert_array_equal(nav.P, once[1])
    assert nav.updates == once[2]
