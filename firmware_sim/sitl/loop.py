"""The event loop of the simulated vehicle: real time or lockstep, on one thread.

Owns `physics_step` (autopilot update -> physics step -> crash / battery notes -> events),
`LockstepFrame` and the two loops:
- real time (`run_realtime`): the sim clock follows the wall clock times `speed`; each
  pass steps the physics up to now (at most 50 steps; far behind, the backlog is dropped
  and counted in `realtime_overruns`), sends the telemetry that is due, then waits for
  input until the next step is due;
- lockstep (`run_lockstep`, PX4 lockstep): the sim clock stops until the controller has
  answered. Every frame (1 / lockstep_hz of sim time, an integer number of physics steps)
  the vehicle sends, on the offboard link, ATTITUDE_QUATERNION, LOCAL_POSITION_NED and
  then HIGHRES_IMU, all stamped with the frame time; the frame is answered by any offboard
  setpoint stamped within the frame, i.e. frame time <= stamp < next frame time
  (SET_ACTUATOR_CONTROL_TARGET.time_usec, or SET_ATTITUDE_TARGET /
  SET_POSITION_TARGET_LOCAL_NED.time_boot_ms); other stamps do not count. Commands and
  parameter or mission traffic are served while the clock stands still. While waiting,
  HEARTBEAT goes out once a wall-clock second and the frame is repeated every 0.5 s (a
  lost datagram cannot deadlock it); `lockstep_timeout_s` > 0 advances anyway after that
  much wall time. Everything random is seeded, so a seed and the same controller give the
  same flight bit for bit.
Threads: everything that changes the vehicle runs with `s.lock` held and is published
(`s.publish()`: the frame-consistent snapshot, and a notify for `SitlServer.wait_for`)
before the lock is released: after each lockstep frame, each real-time pass and each
batch of handled input. Waiting for input (select) happens without the lock.
Must not: build messages or interpret them (that is `telemetry.py` / `messages.py`).
"""

from __future__ import annotations

import select
import time

from firmware_sim.sitl.messages import dispatch
from firmware_sim.sitl.telemetry import FRAME_MESSAGES, build

__all__ = ["LockstepFrame", "physics_step", "control_step", "after_step", "run_realtime", "run_lockstep", "poll"]

_RESEND_S = 0.5  # lockstep: repeat an unanswered frame after this much wall time
_MAX_WAIT_S = 0.05  # lockstep: look at the clock at least this often while waiting
_BATCH = 50  # real time: at most this many physics steps per pass


class LockstepFrame:
    """The lockstep frame being waited for: its stamp [us] (-1 before the first), period
    [us], physics steps per frame, whether it was answered, and how often a frame was sent
    (first sends and repeats)."""

    def __init__(self, rate_hz: float, lockstep_hz: float):
        self.steps = round(rate_hz / lockstep_hz)
        self.period_us = int(round(1e6 / lockstep_hz))
        self.stamp_us = -1
        self.answered = False
        self.sends = 0

    def answer(self, stamp_us: int) -> None:
        """A setpoint answers the frame if it is stamped within it (a client on its own clock,
        e.g. MAVSDK's boot time, neither answers nor skips frames)."""
        if self.stamp_us <= stamp_us < self.stamp_us + self.period_us:
            self.answered = True


def physics_step(s) -> None:
    """One physics step of the vehicle `s` (a `SitlServer`), its autopilot first."""
    v = s.vehicle
    v.step(*control_step(s))
    after_step(s)


def control_step(s) -> tuple:
    """The autopilot's part of a physics step: (thrust [N], torque (3,) [N m]) to apply."""
    v, ap = s.vehicle, s.autopilot
    thrust, torque = ap.update(v.t, v.dt, v.sensors.estimate, v.contact)
    v.armed = ap.armed
    return thrust, torque


def after_step(s) -> None:
    """What follows the vehicle's step: crash and battery notes, the autopilot's events."""
    v, ap = s.vehicle, s.autopilot
    if v.crash_speed_seen is not None and not ap.crashed:
        ap.note_crash(v.crash_speed_seen)
    if v.t >= s.battery_note_due:
        ap.note_battery(v.battery.remaining)
        s.battery_note_due = v.t + 1.0
    if ap.events:
        s.drain_events()


def poll(s, timeout: float, advance: LockstepFrame | None = None) -> None:
    """Wait up to `timeout` s for input (without the lock) and handle all that is there.
    advance: the lockstep frame; when the input answered it, the caller advances it right
    after (one lock section less per frame), else housekeeping runs here."""
    try:
        ready, _, _ = select.select(s.links, [], [], timeout)
    except (OSError, ValueError):
        ready = ()
    if not ready:
        if advance is not None:
            with s.lock:
                housekeeping(s)
        return
    with s.lock:
        for link in ready:
            # Bounded batches: under a flood the rest waits in the socket buffer (or is
            # dropped by the kernel), and the physics loop gets the CPU back within ~ms.
            for msg, addr in link.receive(64):
                try:
                    dispatch(s, link, addr, msg)
                except Exception:  # a handler must never take the vehicle down
                    s.counters["messages_ignored"] += 1
        if advance is None or not advance.answered:
            if advance is not None:
                housekeeping(s)
            s.publish()


def housekeeping(s) -> None:
    s.missions.poll()
    wall_heartbeat(s)


def wall_heartbeat(s, force: bool = False) -> None:
    now = time.monotonic()
    if force or now - s.last_wall_heartbeat >= 1.0:
        s.broadcast(build("HEARTBEAT", s))
        s.last_wall_heartbeat = now


def send_frame(s) -> None:
    """The lockstep frame: state for the controller, stamped with the sim time, after the
    offboard telemetry held since the last frame (one datagram when it fits)."""
    frame = s.frame
    frame.stamp_us = int(round(s.vehicle.t * 1e6))
    held = s.streams.take_held()
    held.extend(build(name, s) for name in FRAME_MESSAGES)
    s.offboard_link.send_many(held)
    frame.sends += 1


def run_realtime(s, duration) -> None:
    speed = s.config.speed
    v = s.vehicle
    dt = v.dt
    end = duration - 1e-9 if duration is not None else float("inf")
    t0 = time.monotonic() - v.t / speed
    load_window = time.monotonic()
    busy = 0.0
    while not s.stopping.is_set():
        if v.t >= end:
            break
        tick = time.monotonic()
        with s.lock:
            target = (tick - t0) * speed
            n = 0
            # (a late pass catches up, but never beyond `duration`: a timed run ends on time)
            while s.vehicle.t + dt <= target + 1e-9 and n < _BATCH and s.vehicle.t < end:
                physics_step(s)
                n += 1
            v = s.vehicle
            if n == _BATCH and target - v.t > 0.1:  # far behind (machine too slow): drop the backlog
                s.counters["realtime_overruns"] += 1
                t0 = time.monotonic() - v.t / speed
            s.streams.send_due(s)
            housekeeping(s)
            s.publish()
        busy += time.monotonic() - tick
        wait = max(0.0, (v.t + dt - (time.monotonic() - t0) * speed) / speed)
        poll(s, wait)
        now = time.monotonic()
        if now - load_window >= 1.0:
            s.load = min(1.0, busy / (now - load_window))
            busy, load_window = 0.0, now


def run_lockstep(s, duration) -> None:
    # One lock section per frame on the fast path: the answer is read, the frame advanced,
    # the next frame sent and the snapshot published together. The telemetry that falls
    # due on the offboard link during the frame's steps travels in the next frame's
    # datagram (Streams.hold), so the controller wakes once per frame.
    timeout = s.config.lockstep_timeout_s
    frame = s.frame
    end = duration - 1e-9 if duration is not None else float("inf")
    if s.vehicle.t >= end:
        return
    s.streams.hold = True
    try:
        with s.lock:
            frame.answered = False
            send_frame(s)
            s.publish()
        waited_from = time.monotonic()
        resend_at = waited_from + _RESEND_S
        while not s.stopping.is_set():
            now = time.monotonic()
            if not frame.answered:
                timed_out = bool(timeout) and now - waited_from >= timeout
                if not timed_out:
                    if now >= resend_at:
                        with s.lock:
                            wall_heartbeat(s, force=True)
                            send_frame(s)
                            s.publish()
                        resend_at = now + _RESEND_S
                    poll(s, min(_MAX_WAIT_S, max(0.0, resend_at - now)), advance=frame)
                    continue
            else:
                timed_out = False
            with s.lock:  # the frame advances as one: no reader sees it half done
                _advance(s, frame, timed_out)
                if s.vehicle.t >= end:
                    s.publish()
                    break
                send_frame(s)
                s.publish()
            waited_from = time.monotonic()
            resend_at = waited_from + _RESEND_S
    finally:
        s.streams.hold = False


def _advance(s, frame, timed_out: bool) -> None:
    """Advance the answered (or timed-out) frame: its physics steps and their telemetry."""
    if timed_out:
        s.counters["lockstep_timeouts"] += 1
    s.counters["lockstep_frames"] += 1
    for _ in range(frame.steps):
        physics_step(s)
        s.streams.send_due(s)
    frame.answered = False
    housekeeping(s)
