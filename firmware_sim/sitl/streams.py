"""Telemetry stream scheduling: which message is due on which link, on the sim clock.

Owns `Streams`: per link one `Stream` (interval and next due time, sim seconds) per name
of `telemetry.STREAMS`, with the default rates of the offboard link (PX4 "onboard") or of
a GCS / serial link (PX4 "normal"); MAV_CMD_SET_MESSAGE_INTERVAL changes them per link
(-1 off, 0 default, else an interval of at least one physics step). `send_due` sends
what is due, each message built once per step whatever the number of links, batched per
link; in lockstep the frame messages are left out on the offboard link (the frame
carries them), and while `hold` is set (the lockstep loop) the offboard link's other due
messages wait for the next frame's datagram instead of waking the controller in between.
Must not: build messages itself (that is `telemetry.py`) or step the vehicle.
"""

from __future__ import annotations

import math
import time

from firmware_sim.sitl.telemetry import FRAME_MESSAGES, STREAMS, build

__all__ = ["Stream", "Streams"]


class Stream:
    """One message on one link: interval [s] (0: off) and the sim time it is next due."""

    __slots__ = ("interval", "default", "next_due")

    def __init__(self, rate_hz: float):
        self.default = 1.0 / rate_hz if rate_hz > 0 else 0.0
        self.interval = self.default
        self.next_due = 0.0


class Streams:
    """The streams of every link. links: the vehicle's links; offboard: the one that gets
    the offboard (first column) rates and, in lockstep, the frames."""

    def __init__(self, links, offboard, lockstep: bool):
        self.offboard, self.lockstep = offboard, lockstep
        self.hold = False  # lockstep: keep the offboard link's messages for the next frame
        self._held: list = []
        self.by_link = {}
        for link in links:
            col = 0 if link is offboard else 1
            self.by_link[link] = {name: Stream(rates[col]) for name, rates in STREAMS.items()}
        # The schedule: per link the streams send_due looks at (in lockstep the offboard
        # link's frame messages never go out as streams), and the earliest sim time any of
        # them is due; a step before it costs one comparison.
        self._schedule: list | None = None
        self._earliest = 0.0

    def take_held(self) -> list:
        """The offboard messages held since the last call (lockstep frames carry them)."""
        held, self._held = self._held, []
        return held

    def __getitem__(self, link) -> dict:
        return self.by_link[link]

    def _changed(self) -> None:
        self._schedule, self._earliest = None, 0.0

    def restart(self) -> None:
        """Everything due now (after a reboot: the sim clock starts again at 0)."""
        for streams in self.by_link.values():
            for stream in streams.values():
                stream.next_due = 0.0
        self._changed()

    def set_interval(self, link, name: str, interval_us: float, t: float, dt: float) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL semantics (already validated): -1 off, 0 default."""
        stream = self.by_link[link][name]
        if interval_us == -1:
            stream.interval = 0.0
        elif interval_us == 0:
            stream.interval = stream.default
        else:
            stream.interval = max(interval_us * 1e-6, dt)
        stream.next_due = t
        self._changed()

    def _build_schedule(self) -> list:
        schedule = []
        for link, streams in self.by_link.items():
            framed = self.lockstep and link is self.offboard
            schedule.append((link, [(name, stream) for name, stream in streams.items()
                                    if stream.interval > 0 and not (framed and name in FRAME_MESSAGES)]))
        self._schedule = schedule
        return schedule

    def send_due(self, s) -> None:
        """Send every message due at the vehicle's sim time; s: the state for the builders."""
        t = s.vehicle.t
        if t < self._earliest:
            return
        schedule = self._schedule if self._schedule is not None else self._build_schedule()
        cache = {}
        earliest = math.inf
        for link, streams in schedule:
            due = []
            for name, stream in streams:
                if t >= stream.next_due:
                    stream.next_due = max(stream.next_due + stream.interval, t)
                    msg = cache.get(name)
                    if msg is None:
                        msg = cache[name] = build(name, s)
                    if name == "HEARTBEAT":
                        s.last_wall_heartbeat = time.monotonic()
                    due.append(msg)
                if stream.next_due < earliest:
                    earliest = stream.next_due
            if due:
                if self.hold and link is self.offboard:
                    self._held.extend(due)
                else:
                    link.send_many(due)
        self._earliest = earliest
