"""Faults of `edgeflight fly` against the lockstep vehicle (loopback only): the vehicle restarts
mid-flight (the controller reconnects and flies the mission again), the position estimate
goes stale (hold, then land; or resume when it comes back), no vehicle at all."""

from __future__ import annotations

import select
import socket
import threading

import numpy as np
from pymavlink.dialects.v20 import common as M
from test_fly_common import free_udp_port, lockstep_vehicle

from firmware_sim.controller import Flight, FlightConfig, Phase, WorldFrame
from firmware_sim.controller.backends import make_backend
from firmware_sim.sitl import SitlConfig, SitlServer


def _open_world():
    return WorldFrame(np.zeros((10, 10, 10), dtype=bool), np.array([3, 3, 9]), np.array([5, 4, 9]))


def _flight(port, on_phase=None, **kw) -> Flight:
    cfg = FlightConfig(world=_open_world(), connect=f"udpin:127.0.0.1:{port}", lockstep=True, backend="geometric",
                       max_wall_s=150, **kw)
    return Flight(cfg, make_backend("geometric", dt=cfg.control_dt), on_phase=on_phase)


class Relay:
    """A UDP relay between the vehicle and the controller that drops the vehicle's messages
    for which drop(msg, vehicle_time_s) is True (parsed and re-packed with pymavlink, so the
    other messages of a datagram go through unchanged)."""

    def __init__(self, controller_port: int, drop):
        self.vehicle_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.vehicle_side.bind(("127.0.0.1", 0))
        self.port = self.vehicle_side.getsockname()[1]
        self.controller_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.controller_side.bind(("127.0.0.1", 0))
        self.controller = ("127.0.0.1", controller_port)
        self.drop = drop
        self.vehicle = None
        self.t = 0.0
        self.dropped = 0
        self.parser = M.MAVLink(None)
        self.parser.robust_parsing = True
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        while not self._stop.is_set():
            ready, _, _ = select.select([self.vehicle_side, self.controller_side], [], [], 0.05)
            for sock in ready:
                data, addr = sock.recvfrom(65535)
                if sock is self.controller_side:
                    if self.vehicle is not None:
                        self.vehicle_side.sendto(data, self.vehicle)
                    continue
                self.vehicle = addr
                out = b""
                for msg in self.parser.parse_buffer(data) or []:
                    if msg.get_type() == "ATTITUDE_QUATERNION":
                        self.t = msg.time_boot_ms * 1e-3
                    if self.drop(msg, self.t):
                        self.dropped += 1
                        continue
                    out += bytes(msg.get_msgbuf())
                if out:
                    self.controller_side.sendto(out, self.controller)

    def close(self):
        self._stop.set()
        self.thread.join()
        self.vehicle_side.close()
        self.controller_side.close()


def _no_position(after: float, until: float = float("inf")):
    return lambda msg, t: msg.get_type() == "LOCAL_POSITION_NED" and after <= t < until


def test_stale_estimate_holds_then_lands():
    port = free_udp_port()
    relay = Relay(port, _no_position(after=5.0))  # the vehicle's position report stops at 5 s
    try:
        with lockstep_vehicle(port=relay.port) as (server, _):
            flight = _flight(port, estimate_timeout_s=0.5, hold_time_s=2.0)
            m = flight.run()
            status = server.status()
    finally:
        relay.close()
    assert relay.dropped > 100
    assert m["holds"] == 1 and m["outcome"] == "landed_stale_estimate" and m["landed"] and not m["reached"]
    events = "\n".join(m["events"])
    assert "-> hold: estimate stale" in events and "hold -> landing" in events
    t_hold = float(next(e for e in m["events"] if "-> hold" in e).split("]")[0][1:])
    t_land = float(next(e for e in m["events"] if "hold -> landing" in e).split("]")[0][1:])
    assert 5.4 <= t_hold <= 5.7 and t_land - t_hold >= 2.0 - 0.02  # held for hold_time, then handed to LAND
    assert not status["armed"] and status["landed"] and not status["crashed"]
    assert status["position_ned"][2] > -0.05  # on the ground


def test_estimate_back_within_the_hold_time_resumes_the_mission():
    port = free_udp_port()
    relay = Relay(port, _no_position(after=5.0, until=6.2))
    try:
        with lockstep_vehicle(port=relay.port) as (server, _):
            m = _flight(port, estimate_timeout_s=0.5, hold_time_s=3.0).run()
    finally:
        relay.close()
    events = "\n".join(m["events"])
    assert m["holds"] == 1 and "hold -> " in events and "estimate back" in events
    assert m["reached"] and m["landed"] and m["outcome"] == "reached"


class PhaseWatch:
    """The phases a flight running in another thread enters, in order (its on_phase hook),
    and a wait for the next entry into a phase: the test synchronizes on the flight's own
    transitions, never on sleeps or on reading `flight.phase` while it changes."""

    def __init__(self):
        self.entered: list[Phase] = []
        self.finished = False
        self._cond = threading.Condition()

    def __call__(self, previous: Phase, new: Phase) -> None:
        with self._cond:
            self.entered.append(new)
            self._cond.notify_all()

    def finish(self) -> None:
        with self._cond:
            self.finished = True
            self._cond.notify_all()

    def wait_for(self, phase: Phase, after: int = 0, timeout_s: float = 180.0) -> int:
        """Index in `entered` of the first entry into `phase` at or after index `after`
        (AssertionError if the flight ends without one; `timeout_s` only guards a hang)."""
        with self._cond:
            self._cond.wait_for(lambda: phase in self.entered[after:] or self.finished, timeout_s)
            assert phase in self.entered[after:], f"never entered {phase.value}: {[p.value for p in self.entered]}"
            return self.entered.index(phase, after)


def test_vehicle_restart_mid_flight_reconnects_and_flies_the_mission_again():
    port = free_udp_port()
    cfg = dict(offboard_port=port, offboard_local_port=0, gcs_port=None, lockstep=True, integrator="lie_euler", seed=1)
    first = SitlServer(SitlConfig(**cfg)).start()
    watch = PhaseWatch()
    flight = _flight(port, link_timeout_s=1.0, on_phase=watch)
    result = {}

    def fly_it():
        try:
            result.update(flight.run())
        finally:
            watch.finish()

    thread = threading.Thread(target=fly_it, daemon=True)
    thread.start()
    second = None
    try:
        in_mission = watch.wait_for(Phase.MISSION)
        first.stop()  # the vehicle process dies in the air ...
        watch.wait_for(Phase.LINK_LOST, after=in_mission)  # ... the controller notices (link_timeout_s) ...
        second = SitlServer(SitlConfig(**cfg)).start()  # ... and it comes back on the ground, clock at 0
        thread.join()  # the flight ends by itself (landed, or max_wall_s)
        status = second.status()
    finally:
        flight.stop()
        first.stop()
        if second is not None:
            second.stop()
    m = result
    events = "\n".join(m["events"])
    assert "link_lost" in events and "vehicle restart detected" in events
    assert m["restarts"] == 1 and m["reached"] and m["landed"] and not m["collided"]
    assert status["counters"]["lockstep_frames"] > 1000 and not status["armed"]


def test_no_vehicle_gives_up_after_the_connect_timeout():
    cfg = FlightConfig(world=_open_world(), connect=f"udpin:127.0.0.1:{free_udp_port()}", lockstep=True,
                       backend="geometric", connect_timeout_s=0.5)
    m = Flight(cfg, make_backend("geometric")).run()
    assert m["final_phase"] == "aborted" and "no vehicle" in m["outcome"] and m["commands_sent"] == 0
    assert m["wall_s"] >= 0.5  # it waited the connect timeout (wall clock) before giving up
