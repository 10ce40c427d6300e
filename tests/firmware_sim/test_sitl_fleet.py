"""Several vehicles in one process (`edgeflight sitl --instances N`): PX4's multi-instance
ports and ids, collisions between vehicles, lockstep across the fleet, and the MAVSDK job
and the malformed-packet flood on every instance (2 instances by default)."""

from __future__ import annotations

import contextlib
import math
import socket

import pytest
from pymavlink.dialects.v20 import common as M
from test_sitl_common import gcs_for

from firmware_sim.sitl import SitlConfig
from firmware_sim.sitl.fleet import Fleet, instance_config
from uav.errors import InputError


def _free_port_run(n: int) -> int:
    """A port p with p .. p + n - 1 all free on loopback (the instances send to p + i)."""
    for _ in range(200):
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


@contextlib.contextmanager
def running_fleet(n: int, **overrides):
    """n vehicles in a thread; yields (fleet, base port): instance i sends to base + i."""
    base = _free_port_run(n)
    cfg = dict(offboard_port=base, offboard_local_port=0, gcs_port=None)
    cfg.update(overrides)
    fleet = Fleet(SitlConfig(**cfg), n).start()
    try:
        yield fleet, base
    finally:
        fleet.stop()
        assert fleet.error is None, fleet.error


def test_instances_follow_px4s_multi_instance_convention():
    base = SitlConfig()
    cfgs = [instance_config(base, i) for i in range(3)]
    assert [c.system_id for c in cfgs] == [1, 2, 3]
    assert [c.offboard_port for c in cfgs] == [14540, 14541, 14542]
    assert [c.offboard_local_port for c in cfgs] == [14580, 14581, 14582]
    assert [c.gcs_local_port for c in cfgs] == [18570, 18571, 18572]
    assert {c.gcs_port for c in cfgs} == {14550}  # one ground station sees them all
    assert [c.seed for c in cfgs] == [0, 1, 2]
    east = [cfgs[i].home.to_local(cfgs[i + 1].home.latitude_deg, cfgs[i + 1].home.longitude_deg,
                                  cfgs[i + 1].home.altitude_m) for i in range(2)]
    assert all(e == pytest.approx((0.0, 3.0, 0.0), abs=1e-6) for e in east)
    free = instance_config(SitlConfig(offboard_local_port=0, gcs_local_port=0), 2)
    assert free.offboard_local_port == 0 and free.gcs_local_port == 0
    for bad in (0, 251, 2.5, True):
        with pytest.raises(InputError):
            Fleet(SitlConfig(offboard_local_port=0, gcs_port=None), bad)
    with pytest.raises(InputError):
        Fleet(SitlConfig(offboard_local_port=0, gcs_port=None, system_id=249), 3)


def test_collisions_between_vehicles_are_reported_once_per_contact():
    fleet = Fleet(SitlConfig(offboard_port=_free_port_run(2), offboard_local_port=0, gcs_port=None), 2)
    try:
        a, b = fleet.servers
        assert fleet.collision_distance == pytest.approx(2 * (0.315 + 0.19))
        fleet.check_collisions()
        assert fleet.collisions == []  # 3 m apart on the ground
        b.vehicle.physics.position[1] = -2.4  # world east 0.6 m: rotor tips overlap
        fleet.check_collisions()
        fleet.check_collisions()  # the same contact is one collision
        assert len(fleet.collisions) == 1 and fleet.collisions[0]["systems"] == [1, 2]
        assert fleet.collisions[0]["distance_m"] == pytest.approx(0.6)
        assert a.counters["collisions"] == b.counters["collisions"] == 1
        b.vehicle.physics.position[1] = 0.0
        fleet.check_collisions()
        b.vehicle.physics.position[1] = -2.5
        fleet.check_collisions()
        assert len(fleet.collisions) == 2
    finally:
        fleet.close()


def _answer_frames(socks, frames: int) -> int:
    """Answer `frames` lockstep frames of every vehicle (zero controls, stamped with the
    frame); returns the frames answered."""
    mav = M.MAVLink(None, 200, 1)
    peers = [None] * len(socks)
    answered = 0
    for _ in range(frames):
        for k, sock in enumerate(socks):
            while True:
                data, peers[k] = sock.recvfrom(65535)
                msgs = mav.parse_buffer(data) or []
                imu = [m for m in msgs if m.get_type() == "HIGHRES_IMU"]
                if imu:
                    break
            sp = M.MAVLink_set_actuator_control_target_message(imu[-1].time_usec, 0, imu[-1].get_srcSystem(), 1,
                                                               [0.0] * 8)
            sock.sendto(sp.pack(mav), peers[k])
        answered += 1
    return answered


def test_lockstep_fleet_advances_when_every_vehicle_answered():
    n = 2
    base = _free_port_run(n)
    socks = []
    for i in range(n):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", base + i))
        s.settimeout(30)
        socks.append(s)
    try:
        with running_fleet(n, offboard_port=base, lockstep=True) as (fleet, _):
            assert _answer_frames(socks, 25) == 25
            assert fleet.servers[0].wait_for(lambda: fleet.servers[0].counters["lockstep_frames"] >= 24, 30)
            frames = [s.counters["lockstep_frames"] for s in fleet.servers]
            assert max(frames) - min(frames) <= 1 and min(frames) >= 24  # in step
            assert math.isclose(fleet.servers[0].vehicle.t, fleet.servers[1].vehicle.t)
    finally:
        for s in socks:
            s.close()


def test_mavsdk_job_and_malformed_flood_on_every_instance():
    pytest.importorskip("mavsdk")
    from test_sitl_faults import flood_while_flying
    from test_sitl_mavsdk import mavsdk_scenario

    with running_fleet(2, speed=2.0) as (fleet, base):
        for i, server in enumerate(fleet.servers):
            with gcs_for(base + i) as gcs:
                hb = gcs.heartbeat(timeout=30)
                assert hb.get_srcSystem() == server.system_id == 1 + i
            mavsdk_scenario(server, base + i)
        for i, server in enumerate(fleet.servers):
            flood_while_flying(server, base + i, 1.0)
        assert fleet.collisions == []


def _fleet_flight(batched: bool):
    """Three vehicles take off and hold, stepped by hand; their true states after each step."""
    import numpy as np

    from firmware_sim.sitl import WindConfig

    fleet = Fleet(SitlConfig(offboard_port=_free_port_run(3), offboard_local_port=0, gcs_port=None,
                             wind=WindConfig(mean_wind=(1.0, 2.0, 0.0), gusts="small", gust_period_s=1.0)), 3,
                  batched_physics=batched)
    try:
        trace = []
        for k in range(900):
            if k == 5:
                for s in fleet.servers:
                    s.autopilot.arm()
                    s.autopilot.takeoff()
            fleet.step_all()
            trace.append([s.vehicle.physics.to_vector() for s in fleet.servers])
        return np.array(trace)
    finally:
        fleet.close()


def test_batched_fleet_physics_flies_as_the_scalar_path():
    import numpy as np

    batched, scalar = _fleet_flight(True), _fleet_flight(False)
    assert (scalar[-1, :, 2] < -2.0).all()  # all three took off
    assert np.abs(batched - scalar).max() < 1e-9
