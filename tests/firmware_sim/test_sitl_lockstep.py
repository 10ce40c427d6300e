"""Lockstep: physics advances only when the controller answered the frame. A scripted
controller (pymavlink, in a thread) flies the vehicle by SET_ACTUATOR_CONTROL_TARGET, the
way `edgeflight fly` will; two runs with one seed give identical telemetry, and without
answers the sim clock stands still while the vehicle keeps talking. Synchronization is on
the vehicle's own state (`SitlServer.wait_for`), never on the wall clock."""

from __future__ import annotations

import math
import threading

import pytest
from pymavlink.dialects.v20 import common as M
from test_sitl_common import Gcs, running_sitl

from uav.constants import GRAVITY
from uav.dynamics import QuadrotorParams

FRAME = ("ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "HIGHRES_IMU")


class HoverController:
    """Answers every lockstep frame with normalized thrust + torques (PD on height and
    attitude), after putting the vehicle in OFFBOARD and arming it. Deterministic: its
    output depends only on the frame's messages; a repeated frame (the vehicle re-sends an
    unanswered one every 0.5 s) is not answered twice."""

    def __init__(self, port: int, frames: int, z_target: float = -2.0):
        self.gcs = Gcs(port, source_system=200)
        self.frames, self.z_target = frames, z_target
        self.quad = QuadrotorParams()
        self.log: list[tuple] = []
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _controls(self, att, pos):
        q = self.quad
        roll = math.atan2(2 * (att.q1 * att.q2 + att.q3 * att.q4), 1 - 2 * (att.q2**2 + att.q3**2))
        pitch = math.asin(max(-1.0, min(1.0, 2 * (att.q1 * att.q3 - att.q4 * att.q2))))
        thrust = q.mass * (GRAVITY + 4.0 * (pos.z - self.z_target) + 3.0 * pos.vz)
        thrust /= max(0.5, math.cos(roll) * math.cos(pitch))
        u = [-(1.2 * roll + 0.17 * att.rollspeed), -(1.2 * pitch + 0.17 * att.pitchspeed), -0.5 * att.yawspeed]
        return [max(-1.0, min(1.0, x)) for x in u] + [max(0.0, min(1.0, thrust / q.thrust_max)), 0, 0, 0, 0]

    def _run(self):
        try:
            frame = {}
            answered = 0
            last_stamp = -1
            while answered < self.frames:
                msg = self.gcs.conn.recv_match(type=list(FRAME), blocking=True, timeout=30.0)
                if msg is None:
                    raise TimeoutError("no lockstep frame for 30 s")
                stamp = msg.time_usec if msg.get_type() == "HIGHRES_IMU" else msg.time_boot_ms * 1000
                frame[msg.get_type()] = (stamp, msg)
                if len(frame) < 3 or len({s for s, _ in frame.values()}) != 1:
                    continue  # wait until the three messages of one frame are in
                t_us = stamp
                if t_us <= last_stamp:  # a repeat of a frame already answered
                    frame = {}
                    continue
                last_stamp = t_us
                att, pos = frame["ATTITUDE_QUATERNION"][1], frame["LOCAL_POSITION_NED"][1]
                self.log.append((t_us, pos.x, pos.y, pos.z, pos.vz, att.q1, att.q2))
                frame = {}
                if answered == 2:
                    self.gcs.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
                if answered == 3:
                    self.gcs.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
                self.gcs.mav.set_actuator_control_target_send(t_us, 0, 1, 1, self._controls(att, pos))
                answered += 1
        except BaseException as exc:
            self.error = exc

    def fly(self, timeout: float = 300.0):
        self.thread.start()
        self.thread.join(timeout)
        self.gcs.close()
        assert not self.thread.is_alive(), "controller did not finish"
        assert self.error is None, self.error
        return self.log


def _lockstep_flight(seed: int, frames: int = 250):
    with running_sitl(lockstep=True, lockstep_hz=125.0, seed=seed) as (server, port):
        log = HoverController(port, frames).fly()
        # every answer handled, and the frame it answered advanced: the vehicle now waits
        assert server.wait_for(lambda: server.counters["setpoints"] == frames
                               and server.counters["lockstep_frames"] == frames)
        status = server.status()
        return log, status, server


def test_lockstep_controller_flies_and_same_seed_gives_identical_flights():
    log_a, status_a, server = _lockstep_flight(seed=3)
    log_b, _, _ = _lockstep_flight(seed=3)
    log_c, _, _ = _lockstep_flight(seed=4)
    assert log_a == log_b  # bit for bit, whatever the wall clock did
    assert log_a != log_c
    # one frame = 8 ms = 2 physics steps at 250 Hz; the controller saw every frame in order
    stamps = [entry[0] for entry in log_a]
    assert stamps == [8000 * k for k in range(len(stamps))]
    assert status_a["counters"]["lockstep_frames"] == len(stamps) == 250
    assert status_a["armed"] and status_a["mode"] == "OFFBOARD"
    assert status_a["sim_time_s"] == pytest.approx(0.008 * 250) and status_a["steps"] == 500
    # it took off under actuator control and is climbing to / holding 2 m
    assert log_a[-1][3] < -1.0 and not status_a["crashed"]
    assert status_a["counters"]["setpoints"] == 250 and status_a["counters"]["setpoints_rejected"] == 0


def test_without_answers_the_clock_stands_still_but_the_vehicle_answers():
    with running_sitl(lockstep=True) as (server, port):
        gcs = Gcs(port)
        try:
            assert gcs.heartbeat(timeout=30) is not None
            # the frame at t = 0 was sent and then repeated twice: the vehicle is waiting
            assert server.wait_for(lambda: server.snapshot.frames_sent >= 3)
            with server.lock:
                assert server.t == 0.0 and server.snapshot.steps == 0
                assert server.counters["lockstep_frames"] == 0
            assert gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                               timeout=30) == M.MAV_RESULT_ACCEPTED
            assert gcs.heartbeat(timeout=30) is not None  # wall-clock heartbeats while waiting
            frames = [gcs.wait("HIGHRES_IMU", timeout=30) for _ in range(2)]
            assert all(f is not None and f.time_usec == 0 for f in frames)  # the frame is repeated
            assert server.t == 0.0
        finally:
            gcs.close()


def test_lockstep_timeout_lets_the_clock_run_without_a_controller():
    with running_sitl(lockstep=True, lockstep_timeout_s=0.01) as (server, port):
        assert server.wait_for(lambda: server.counters["lockstep_timeouts"] > 10)
        with server.lock:  # every frame was advanced by a timeout, none by an answer
            frames = server.counters["lockstep_frames"]
            assert frames == server.counters["lockstep_timeouts"] and server.counters["setpoints"] == 0
            assert server.t == pytest.approx(0.008 * frames) and server.snapshot.steps == 2 * frames


def test_setpoints_stamped_outside_the_frame_do_not_advance_the_clock():
    with running_sitl(lockstep=True) as (server, port):
        gcs = Gcs(port)
        try:
            assert gcs.heartbeat(timeout=30) is not None
            for stamp_us in (10_000_000, 8_000):  # far ahead (a client's own clock), next frame
                gcs.mav.set_actuator_control_target_send(stamp_us, 0, 1, 1, [0.0] * 8)
            # both handled ...
            assert server.wait_for(lambda: server.counters["setpoints"] == 2)
            sent = server.snapshot.frames_sent
            # ... and afterwards the frame at t = 0 was sent again: still unanswered
            assert server.wait_for(lambda: server.snapshot.frames_sent > sent)
            with server.lock:
                assert server.t == 0.0 and server.counters["lockstep_frames"] == 0
            gcs.mav.set_actuator_control_target_send(0, 0, 1, 1, [0.0] * 8)  # the frame at t = 0
            assert server.wait_for(lambda: server.counters["setpoints"] == 3 and server.t > 0.0)
            # exactly one frame (2 physics steps), published whole; the next one waits
            with server.lock:
                assert server.t == pytest.approx(0.008) and server.snapshot.steps == 2
                assert server.counters["lockstep_frames"] == 1
        finally:
            gcs.close()
