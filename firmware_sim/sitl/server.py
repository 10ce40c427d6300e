"""The simulated MAVLink vehicle: physics + autopilot behind PX4-style MAVLink 2 links.

Owns `SitlServer`: the vehicle's state (`Vehicle`, `Autopilot`, parameters, missions,
links, telemetry streams, counters), its lifecycle (`run()` blocks, `start()` runs it in a
thread, `stop()`), the ways out (send to a peer, broadcast, STATUSTEXT throttled to 1/s
per key, COMMAND_ACK), `status()` (everything counted) and what other threads may rely on:
- `lock`, a `threading.Condition`: the event loop holds it whenever it changes the
  vehicle, and releases it only at a frame-consistent point (after a lockstep frame, a
  real-time pass, a batch of handled input); code on another thread that reads several
  values of a running vehicle reads them under it;
- `snapshot` (`Snapshot`: sim time, physics steps, lockstep frames advanced and sent),
  replaced at each of those points, and `t`, its sim time: never a half-advanced frame;
- `wait_for(predicate, timeout)`: block until the predicate, evaluated under the lock at
  those points, holds (the synchronization tests use instead of sleeping).
The work itself is done by role: `loop.py` (the real-time and lockstep loops),
`messages.py` and `commands.py` (what comes in), `setpoints.py` (offboard setpoint
validation), `telemetry.py` and `streams.py` (what goes out), `config.py` (the options).

Must not: import torch/train; address anything but 127.0.0.1.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as M

from firmware_sim.sitl.autopilot import Autopilot
from firmware_sim.sitl.config import SitlConfig
from firmware_sim.sitl.ftp import FtpServer
from firmware_sim.sitl.lifecycle import ThreadedRunner
from firmware_sim.sitl.loop import LockstepFrame, physics_step, run_lockstep, run_realtime
from firmware_sim.sitl.mavlink_link import PtyLink, UdpLink
from firmware_sim.sitl.messages import dispatch
from firmware_sim.sitl.mission import MissionServer
from firmware_sim.sitl.params import ParamStore
from firmware_sim.sitl.streams import Streams
from firmware_sim.sitl.telemetry import AUTOPILOT_CAPABILITIES, FLIGHT_SW_VERSION, STREAMS, build
from firmware_sim.sitl.vehicle import Vehicle

__all__ = ["SitlConfig", "SitlServer", "Snapshot", "STREAMS", "AUTOPILOT_CAPABILITIES", "FLIGHT_SW_VERSION"]


@dataclass(frozen=True)
class Snapshot:
    """The vehicle's clock at a frame-consistent point: sim time [s], physics steps,
    lockstep frames advanced, lockstep frames sent (first sends and repeats)."""

    t: float
    steps: int
    lockstep_frames: int
    frames_sent: int


class SitlServer(ThreadedRunner):
    """The simulated vehicle and its MAVLink links. `run()` blocks; `start()` runs it in a
    thread (tests); `stop()` ends it; `status()` is a dict of everything counted; `step()`
    and `handle()` drive a vehicle that is not running, by hand."""

    def __init__(self, config: SitlConfig | None = None):
        self.config = cfg = config or SitlConfig()
        self.params = ParamStore(cfg.params)
        self.system_id, self.component_id = cfg.system_id, cfg.component_id
        self.home = cfg.home
        self.lock = threading.Condition()
        self._build_vehicle()
        self.counters = {
            "commands": 0, "commands_accepted": 0, "commands_denied": 0, "commands_unsupported": 0,
            "setpoints": 0, "setpoints_rejected": 0, "params_set": 0, "params_rejected": 0, "param_unknown": 0,
            "messages_ignored": 0, "not_for_us": 0, "lockstep_frames": 0, "lockstep_timeouts": 0,
            "realtime_overruns": 0, "reboots": 0, "statustext": 0, "collisions": 0,
        }
        self.links: list = []
        key = cfg.signing_key
        try:
            self.offboard_link = UdpLink("offboard", cfg.offboard_local_port, cfg.offboard_port, self.system_id,
                                         self.component_id, key, link_id=0)
            self.links.append(self.offboard_link)
            self.gcs_link = None
            if cfg.gcs_port is not None:
                self.gcs_link = UdpLink("gcs", cfg.gcs_local_port, cfg.gcs_port, self.system_id, self.component_id,
                                        key, link_id=1)
                self.links.append(self.gcs_link)
            self.serial_link = None
            if cfg.serial_baud is not None:
                self.serial_link = PtyLink("serial", cfg.serial_baud, self.system_id, self.component_id, key,
                                           link_id=2)
                self.links.append(self.serial_link)
        except Exception:
            self.close()
            raise
        self.streams = Streams(self.links, self.offboard_link, cfg.lockstep)
        self.missions = MissionServer(self.system_id, self.component_id, self.home, self._mission_reply,
                                      self._mission_commit, lambda: self.params["MIS_DIST_WPS"])
        self.frame = LockstepFrame(cfg.rate_hz, cfg.lockstep_hz)
        self.ftp = FtpServer({"/etc/version.txt": self._version_text, "/fs/params.txt": self._params_text})
        self.stopping = threading.Event()
        self._thread: threading.Thread | None = None
        self._running = False
        self.last_wall_heartbeat = 0.0
        self._text_throttle: dict[str, float] = {}
        self.wall_start = time.time()
        self._mono_start = time.monotonic()
        self.load = 0.0  # CPU load of the real-time loop over the last second, 0..1
        self.wall_elapsed = 0.0
        self.cpu_time_s = 0.0  # CPU time of the event loop's thread (load-independent cost)
        self.error: BaseException | None = None
        self.snapshot = Snapshot(0.0, 0, 0, 0)

    def _build_vehicle(self) -> None:
        cfg = self.config
        self.vehicle = Vehicle(cfg.quad, self.params, cfg.rate_hz, cfg.integrator, cfg.seed, cfg.wind, cfg.noise,
                               self.home.altitude_m)
        self.autopilot = Autopilot(cfg.quad, self.params, self.home)
        self.autopilot.observe(self.vehicle.sensors.estimate)
        if hasattr(self, "missions"):
            self.autopilot.set_mission(self.missions.plans[0])
        self.battery_note_due = 0.0

    def reboot(self) -> None:
        """MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: a new vehicle at home, clock at 0, same links,
        parameters and stored missions."""
        self.counters["reboots"] += 1
        self._build_vehicle()
        self.streams.restart()

    # ------------------------------------------------------------------ lifecycle
    # start() / stop() / with: ThreadedRunner's
    def _mark_running(self) -> None:
        with self.lock:
            self._running = True

    def close(self) -> None:
        for link in self.links:
            link.close()

    def run(self, duration: float | None = None) -> None:
        """Run until stop() (or `duration` sim seconds)."""
        cpu0 = time.thread_time()
        with self.lock:
            self._running = True
        try:
            if self.config.lockstep:
                run_lockstep(self, duration)
            else:
                run_realtime(self, duration)
            self.wall_elapsed = time.monotonic() - self._mono_start
        finally:
            self.cpu_time_s += time.thread_time() - cpu0
            with self.lock:
                self._running = False
                self.lock.notify_all()

    # ------------------------------------------------------------------ other threads
    @property
    def t(self) -> float:
        """Sim time [s] of the last published, frame-consistent point."""
        return self.snapshot.t

    def publish(self) -> None:
        """A frame-consistent point (called with the lock held): new snapshot, wake waiters."""
        v = self.vehicle
        self.snapshot = Snapshot(v.t, v.steps, self.counters["lockstep_frames"], self.frame.sends)
        self.lock.notify_all()

    def wait_for(self, predicate, timeout: float = 30.0):
        """Block until `predicate()` is true, evaluated under the lock at frame-consistent
        points; returns its last value (false: timed out, or the loop is not running)."""
        deadline = time.monotonic() + timeout
        with self.lock:
            while True:
                result = predicate()
                remaining = deadline - time.monotonic()
                if result or not self._running or remaining <= 0:
                    return result
                self.lock.wait(remaining)

    # ------------------------------------------------------------------ by hand
    def step(self) -> None:
        """One physics step of a vehicle that is not running (tests, benchmarks)."""
        with self.lock:
            physics_step(self)
            self.publish()

    def handle(self, link, addr, msg) -> None:
        """Handle one received message as the loop would (`link`/`addr`: where it came
        from, where replies go; None for a vehicle that is not running)."""
        with self.lock:
            dispatch(self, link, addr, msg)
            self.publish()

    # ------------------------------------------------------------------ sending
    def broadcast(self, msg, essential: bool = True) -> None:
        for link in self.links:
            if isinstance(link, PtyLink):
                link.send(msg, essential=essential)
            else:
                link.send(msg)

    def send(self, link, addr, msg) -> None:
        if isinstance(link, PtyLink):
            link.send(msg, essential=True)
        else:
            link.send(msg, to=addr)

    def text(self, severity: int, text: str, key: str | None = None) -> None:
        """STATUSTEXT to every link (throttled to 1/s per key)."""
        if key is not None:
            now = time.monotonic()
            if now - self._text_throttle.get(key, -10.0) < 1.0:
                return
            self._text_throttle[key] = now
        self.counters["statustext"] += 1
        self.broadcast(M.MAVLink_statustext_message(severity, text.encode()[:50], 0, 0))

    def ack(self, link, addr, msg, command: int, result: int, text: str | None = None) -> None:
        """COMMAND_ACK to the sender of `msg` (counted), with a STATUSTEXT when `text`."""
        self.counters["commands"] += 1
        if result == M.MAV_RESULT_ACCEPTED:
            self.counters["commands_accepted"] += 1
        elif result == M.MAV_RESULT_UNSUPPORTED:
            self.counters["commands_unsupported"] += 1
        else:
            self.counters["commands_denied"] += 1
        self.send(link, addr, M.MAVLink_command_ack_message(command, result, 0, 0, msg.get_srcSystem(),
                                                            msg.get_srcComponent()))
        if text:
            self.text(M.MAV_SEVERITY_WARNING if result else M.MAV_SEVERITY_INFO, text, key=f"cmd{command}")

    def drain_events(self) -> None:
        """Send what the autopilot queued: STATUSTEXT, MISSION_CURRENT, MISSION_ITEM_REACHED."""
        ap = self.autopilot
        events, ap.events = ap.events, []
        for event in events:
            kind = event[0]
            if kind == "text":
                self.text(event[1], event[2])
            elif kind == "mission_current":
                self.broadcast(build("MISSION_CURRENT", self))
            elif kind == "mission_reached":
                self.broadcast(M.MAVLink_mission_item_reached_message(event[1]))

    def _version_text(self) -> bytes:
        v = FLIGHT_SW_VERSION
        return f"edgeflight sitl, PX4 protocol {v >> 24}.{(v >> 16) & 0xFF}.{(v >> 8) & 0xFF}\n".encode()

    def _params_text(self) -> bytes:
        return "".join(f"{spec.name}\t{self.params[spec.name]:g}\n" for spec in self.params.specs).encode()

    def _mission_reply(self, msg, peer) -> None:
        link, addr = peer
        self.send(link, addr, msg)

    def _mission_commit(self, mission_type: int, items) -> None:
        if mission_type == 0:
            self.autopilot.set_mission(items)
            self.drain_events()

    # ------------------------------------------------------------------ status
    def status(self) -> dict:
        """Everything counted, plus where the vehicle is (truth) and what it is doing, read
        at a frame-consistent point."""
        with self.lock:
            v, ap = self.vehicle, self.autopilot
            wall = self.wall_elapsed or (time.monotonic() - self._mono_start)
            return {
                "sim_time_s": v.t,
                "wall_time_s": wall,
                "real_time_factor": v.t / wall if wall > 0 else None,
                "steps": v.steps,
                "cpu_time_s": self.cpu_time_s,
                "rate_hz": v.rate_hz,
                "lockstep": self.config.lockstep,
                "mode": ap.mode.name,
                "armed": ap.armed,
                "landed": ap.landed,
                "crashed": ap.crashed,
                "failsafe": ap.failsafe,
                "position_ned": list(v.position),
                "battery_remaining": v.battery.remaining,
                "mission_items": len(ap.mission),
                "mission_seq": ap.mission_seq,
                "counters": dict(self.counters),
                "missions": dict(self.missions.counters),
                "ftp": dict(self.ftp.counters),
                "links": {link.name: {"port": getattr(link, "local_port", None),
                                      "path": getattr(link, "slave_path", None),
                                      **link.counters.as_dict()} for link in self.links},
                "error": repr(self.error) if self.error else None,
            }
