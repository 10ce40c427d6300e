"""The simulated MAVLink vehicle: physics + autopilot behind PX4-style MAVLink 2 links.

Owns `SitlConfig` (every option of `edgeflight sitl`) and `SitlServer`, a single-threaded
event loop that
- steps `Vehicle` + `Autopilot` in real time (sim clock follows the wall clock, or a
  multiple of it) or in lockstep (see below);
- streams telemetry at per-link rates (PX4 "onboard" rates on the offboard link, "normal"
  rates on the GCS link, both changeable with MAV_CMD_SET_MESSAGE_INTERVAL);
- answers the command, parameter and mission protocols and takes offboard setpoints,
  refusing (COMMAND_ACK DENIED, or dropping and counting a setpoint) anything NaN/inf or
  out of range before it can reach the controller.

Lockstep (PX4 lockstep, `lockstep=True`): the sim clock stops until the controller has
answered. Every frame (1 / lockstep_hz of sim time, an integer number of physics steps)
the vehicle sends, on the offboard link, ATTITUDE_QUATERNION, LOCAL_POSITION_NED and then
HIGHRES_IMU, all stamped with the frame time; the frame is answered by any offboard
setpoint stamped within the frame, i.e. frame time <= stamp < next frame time
(SET_ACTUATOR_CONTROL_TARGET.time_usec, or SET_ATTITUDE_TARGET /
SET_POSITION_TARGET_LOCAL_NED.time_boot_ms); other stamps do not count. Commands and
parameter or mission traffic are served while the clock stands still. Everything random
is seeded, so a seed and the same controller give the same flight bit for bit.
While waiting, HEARTBEAT goes out once a wall-clock second and the frame is repeated.

Must not: import torch/train; address anything but 127.0.0.1.
"""

from __future__ import annotations

import math
import select
import threading
import time
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from firmware_sim.sitl import autopilot as ap_mod
from firmware_sim.sitl.autopilot import Autopilot, OffboardSetpoint
from firmware_sim.sitl.geodesy import Home
from firmware_sim.sitl.mavlink_link import PtyLink, UdpLink
from firmware_sim.sitl.mission import MissionServer
from uav.px4 import MAIN, FlightMode, mode_from_px4
from firmware_sim.sitl.params import ParamStore, decode_param_value
from firmware_sim.sitl.sensors import SensorNoise
from firmware_sim.sitl.vehicle import MIN_RATE_HZ, Vehicle, WindConfig
from uav.dynamics import QuadrotorParams

__all__ = ["SitlConfig", "SitlServer", "STREAMS", "AUTOPILOT_CAPABILITIES", "FLIGHT_SW_VERSION"]

M = mavlink
# PX4-compatible protocol level this vehicle emulates (1.15.0 release), encoded as PX4 does.
FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255
AUTOPILOT_CAPABILITIES = (
    M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE | M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
)
# message -> (default rate on the offboard link, on the GCS / serial link) [Hz]; 0 = off
STREAMS = {
    "HEARTBEAT": (1.0, 1.0),
    "SYS_STATUS": (2.0, 1.0),
    "EXTENDED_SYS_STATE": (5.0, 1.0),
    "ATTITUDE": (50.0, 20.0),
    "ATTITUDE_QUATERNION": (50.0, 10.0),
    "LOCAL_POSITION_NED": (50.0, 30.0),
    "GLOBAL_POSITION_INT": (50.0, 10.0),
    "HOME_POSITION": (0.5, 0.5),
    "HIGHRES_IMU": (50.0, 5.0),
    "GPS_RAW_INT": (10.0, 5.0),
    "BATTERY_STATUS": (1.0, 0.5),
    "MISSION_CURRENT": (1.0, 1.0),
    "VFR_HUD": (4.0, 4.0),
    "ALTITUDE": (10.0, 1.0),
    "ATTITUDE_TARGET": (10.0, 2.0),
    "POSITION_TARGET_LOCAL_NED": (10.0, 2.0),
    "SYSTEM_TIME": (1.0, 1.0),
    "HIL_STATE_QUATERNION": (0.0, 0.0),  # ground truth, on request (SET_MESSAGE_INTERVAL)
}
_STREAM_IDS = {getattr(M, f"MAVLINK_MSG_ID_{name}"): name for name in STREAMS}
_FRAME_MESSAGES = ("ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "HIGHRES_IMU")
_SENSORS = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL | M.MAV_SYS_STATUS_SENSOR_3D_MAG
            | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | M.MAV_SYS_STATUS_SENSOR_GPS
            | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
            | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
            | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
            | M.MAV_SYS_STATUS_AHRS | M.MAV_SYS_STATUS_SENSOR_BATTERY | M.MAV_SYS_STATUS_PREARM_CHECK)
_RC_MODES = {MAIN.MANUAL, MAIN.ALTCTL, MAIN.STABILIZED, MAIN.ACRO, MAIN.RATTITUDE}
_UINT16_MAX = 65535
# offboard setpoint limits (anything outside is refused, never applied)
_SP_MAX_HORIZONTAL = 10_000.0  # m
_SP_Z_RANGE = (-1000.0, 50.0)  # m (down)
_SP_MAX_VELOCITY = 20.0  # m/s
_SP_MAX_ACCEL = 20.0  # m/s^2
_SP_MAX_RATE = 20.0  # rad/s
_SP_MAX_YAW_RATE = 10.0  # rad/s


@dataclass
class SitlConfig:
    """Options of the simulated vehicle (the flags of `edgeflight sitl`)."""

    offboard_port: int = 14540
    """Port of the offboard API the vehicle sends to (PX4: 14540)."""
    offboard_local_port: int = 14580
    """Local port of the offboard link (PX4: 14580); 0 picks a free one."""
    gcs_port: int | None = 14550
    """Port of the ground station the vehicle sends to (PX4: 14550); None: no GCS link."""
    gcs_local_port: int = 18570
    """Local port of the GCS link (PX4: 18570); 0 picks a free one."""
    serial_baud: int | None = None
    """Also serve MAVLink on a pseudo-terminal at this baud rate (None: no serial link)."""
    rate_hz: float = 250.0
    """Physics and control rate [Hz], >= 250."""
    integrator: str = "rkmk4"
    """uav.dynamics integrator: rkmk4 (order 4) or lie_euler (order 1, ~2x faster)."""
    seed: int = 0
    """Seed of everything random (sensor noise, turbulence, gusts)."""
    lockstep: bool = False
    """Advance physics only when the controller answered the frame (see module docstring)."""
    lockstep_hz: float = 125.0
    """Frame rate of lockstep (the controller's loop rate); rate_hz must be a multiple."""
    lockstep_timeout_s: float = 0.0
    """Advance anyway after this much wall time without an answer (0: wait forever, PX4)."""
    speed: float = 1.0
    """Real-time mode: sim seconds per wall second."""
    home: Home = field(default_factory=Home)
    wind: WindConfig = field(default_factory=WindConfig)
    noise: SensorNoise = field(default_factory=SensorNoise)
    signing_key: bytes | None = None
    """32-byte MAVLink 2 signing key: sign everything, accept only signed messages."""
    system_id: int = 1
    component_id: int = 1
    params: dict = field(default_factory=dict)
    """Parameter overrides {name: value} applied at start."""
    quad: QuadrotorParams = field(default_factory=QuadrotorParams)

    def __post_init__(self):
        if not (isinstance(self.rate_hz, (int, float)) and math.isfinite(self.rate_hz)
                and MIN_RATE_HZ <= self.rate_hz <= 5000):
            raise ValueError(f"physics rate must be in [{MIN_RATE_HZ:g}, 5000] Hz, got {self.rate_hz!r}")
        if not (1 <= self.system_id <= 250 and 1 <= self.component_id <= 250):
            raise ValueError("system and component ids must be in 1..250")
        if not (math.isfinite(self.speed) and 0.05 <= self.speed <= 100.0):
            raise ValueError(f"speed must be in [0.05, 100] sim s per wall s, got {self.speed!r}")
        if not (math.isfinite(self.lockstep_hz) and 10.0 <= self.lockstep_hz <= self.rate_hz):
            raise ValueError(f"lockstep rate must be in [10, {self.rate_hz:g}] Hz, got {self.lockstep_hz!r}")
        ratio = self.rate_hz / self.lockstep_hz
        if abs(ratio - round(ratio)) > 1e-9:
            raise ValueError(f"physics rate {self.rate_hz:g} Hz must be a multiple of the lockstep rate "
                             f"{self.lockstep_hz:g} Hz")
        if not (math.isfinite(self.lockstep_timeout_s) and self.lockstep_timeout_s >= 0):
            raise ValueError("lockstep timeout must be a finite number of seconds >= 0")


def _euler(r) -> tuple[float, float, float]:
    """ZYX roll, pitch, yaw [rad] of a rotation (rows, body -> world)."""
    pitch = -math.asin(max(-1.0, min(1.0, r[2][0])))
    return math.atan2(r[2][1], r[2][2]), pitch, math.atan2(r[1][0], r[0][0])


def _quaternion(r) -> list[float]:
    """Unit quaternion [w, x, y, z] of a rotation matrix (rows)."""
    tr = r[0][0] + r[1][1] + r[2][2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = [0.25 * s, (r[2][1] - r[1][2]) / s, (r[0][2] - r[2][0]) / s, (r[1][0] - r[0][1]) / s]
    elif r[0][0] > r[1][1] and r[0][0] > r[2][2]:
        s = math.sqrt(1.0 + r[0][0] - r[1][1] - r[2][2]) * 2
        q = [(r[2][1] - r[1][2]) / s, 0.25 * s, (r[0][1] + r[1][0]) / s, (r[0][2] + r[2][0]) / s]
    elif r[1][1] > r[2][2]:
        s = math.sqrt(1.0 + r[1][1] - r[0][0] - r[2][2]) * 2
        q = [(r[0][2] - r[2][0]) / s, (r[0][1] + r[1][0]) / s, 0.25 * s, (r[1][2] + r[2][1]) / s]
    else:
        s = math.sqrt(1.0 + r[2][2] - r[0][0] - r[1][1]) * 2
        q = [(r[1][0] - r[0][1]) / s, (r[0][2] + r[2][0]) / s, (r[1][2] + r[2][1]) / s, 0.25 * s]
    if q[0] < 0:
        q = [-x for x in q]
    return q


def _rotation_from_quaternion(q) -> tuple:
    w, x, y, z = q
    return ((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
            (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
            (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)))


def _finite(*values) -> bool:
    return all(math.isfinite(v) for v in values)


class _Stream:
    __slots__ = ("interval", "default", "next_due")

    def __init__(self, rate_hz: float):
        self.default = 1.0 / rate_hz if rate_hz > 0 else 0.0
        self.interval = self.default
        self.next_due = 0.0


class SitlServer:
    """The simulated vehicle and its MAVLink links. `run()` blocks; `start()` runs it in a
    thread (tests); `stop()` ends it; `status()` is a dict of everything counted."""

    def __init__(self, config: SitlConfig | None = None):
        self.config = cfg = config or SitlConfig()
        self.params = ParamStore(cfg.params)
        self.system_id, self.component_id = cfg.system_id, cfg.component_id
        self.home = cfg.home
        self._build_vehicle()
        self.counters = {
            "commands": 0, "commands_accepted": 0, "commands_denied": 0, "commands_unsupported": 0,
            "setpoints": 0, "setpoints_rejected": 0, "params_set": 0, "params_rejected": 0, "param_unknown": 0,
            "messages_ignored": 0, "not_for_us": 0, "lockstep_frames": 0, "lockstep_timeouts": 0,
            "realtime_overruns": 0, "reboots": 0, "statustext": 0,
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
        self._streams = {}
        for link in self.links:
            col = 0 if link is self.offboard_link else 1
            self._streams[link] = {name: _Stream(rates[col]) for name, rates in STREAMS.items()}
        self.missions = MissionServer(self.system_id, self.component_id, self.home, self._mission_reply,
                                      self._mission_commit, lambda: self.params["MIS_DIST_WPS"])
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._frame_steps = round(cfg.rate_hz / cfg.lockstep_hz)
        self._frame_stamp_us = -1
        self._frame_period_us = int(round(1e6 / cfg.lockstep_hz))
        self._frame_answered = False
        self._last_wall_heartbeat = 0.0
        self._text_throttle: dict[str, float] = {}
        self._wall_start = time.time()
        self._mono_start = time.monotonic()
        self._busy_s = 0.0
        self._load = 0.0
        self.wall_elapsed = 0.0
        self.cpu_time_s = 0.0  # CPU time of the event loop's thread (load-independent cost)
        self.error: BaseException | None = None

    def _build_vehicle(self) -> None:
        cfg = self.config
        self.vehicle = Vehicle(cfg.quad, self.params, cfg.rate_hz, cfg.integrator, cfg.seed, cfg.wind, cfg.noise,
                               self.home.altitude_m)
        self.autopilot = Autopilot(cfg.quad, self.params, self.home)
        self.autopilot.observe(self.vehicle.sensors.estimate)
        if hasattr(self, "missions"):
            self.autopilot.set_mission(self.missions.plans[0])
        self._battery_note_due = 0.0

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> "SitlServer":
        """Run the event loop in a daemon thread."""
        def target():
            try:
                self.run()
            except BaseException as exc:  # surfaced by status() and stop()
                self.error = exc
        self._thread = threading.Thread(target=target, name="edgeflight-sitl", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
        self.close()

    def close(self) -> None:
        for link in self.links:
            link.close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    @property
    def t(self) -> float:
        return self.vehicle.t

    def run(self, duration: float | None = None) -> None:
        """Run until stop() (or `duration` sim seconds)."""
        cpu0 = time.thread_time()
        try:
            if self.config.lockstep:
                self._run_lockstep(duration)
            else:
                self._run_realtime(duration)
        finally:
            self.cpu_time_s += time.thread_time() - cpu0

    # ------------------------------------------------------------------ loops
    def _physics_step(self) -> None:
        v, ap = self.vehicle, self.autopilot
        thrust, torque = ap.update(v.t, v.dt, v.sensors.estimate, v.contact)
        v.armed = ap.armed
        v.step(thrust, torque)
        if v.crash_speed_seen is not None and not ap.crashed:
            ap.note_crash(v.crash_speed_seen)
        if v.t >= self._battery_note_due:
            ap.note_battery(v.battery.remaining)
            self._battery_note_due = v.t + 1.0
        if ap.events:
            self._drain_events()

    def _run_realtime(self, duration) -> None:
        cfg = self.config
        v = self.vehicle
        dt = v.dt
        speed = cfg.speed
        t0 = time.monotonic() - v.t / speed
        load_window = time.monotonic()
        busy = 0.0
        while not self._stop.is_set():
            if duration is not None and v.t >= duration - 1e-9:
                break
            tick = time.monotonic()
            target = (tick - t0) * speed
            n = 0
            while self.vehicle.t + dt <= target + 1e-9 and n < 50:
                self._physics_step()
                n += 1
            v = self.vehicle
            if n == 50 and target - v.t > 0.1:  # far behind (machine too slow): drop the backlog
                self.counters["realtime_overruns"] += 1
                t0 = time.monotonic() - v.t / speed
            self._telemetry()
            self._housekeeping()
            busy += time.monotonic() - tick
            wait = max(0.0, (v.t + dt - (time.monotonic() - t0) * speed) / speed)
            self._poll(wait)
            now = time.monotonic()
            if now - load_window >= 1.0:
                self._load = min(1.0, busy / (now - load_window))
                busy, load_window = 0.0, now
        self.wall_elapsed = time.monotonic() - self._mono_start

    def _run_lockstep(self, duration) -> None:
        cfg = self.config
        timeout = cfg.lockstep_timeout_s
        while not self._stop.is_set():
            v = self.vehicle
            if duration is not None and v.t >= duration - 1e-9:
                break
            self._frame_answered = False
            self._send_frame()
            waited_from = time.monotonic()
            resend_at = waited_from + 0.5
            while not self._frame_answered and not self._stop.is_set():
                now = time.monotonic()
                if now >= resend_at:
                    self._wall_heartbeat(force=True)
                    self._send_frame()
                    resend_at = now + 0.5
                if timeout and now - waited_from >= timeout:
                    self.counters["lockstep_timeouts"] += 1
                    break
                self._poll(min(0.05, max(0.0, resend_at - now)))
                self._housekeeping()
            if self._stop.is_set():
                break
            self.counters["lockstep_frames"] += 1
            for _ in range(self._frame_steps):
                self._physics_step()
                self._telemetry()
            self._housekeeping()
        self.wall_elapsed = time.monotonic() - self._mono_start

    def _send_frame(self) -> None:
        """The lockstep frame: state for the controller, stamped with the sim time."""
        self._frame_stamp_us = int(round(self.vehicle.t * 1e6))
        self.offboard_link.send_many([self._build(name) for name in _FRAME_MESSAGES])

    def _poll(self, timeout: float) -> None:
        """Wait up to `timeout` s for input and handle everything that is there."""
        try:
            ready, _, _ = select.select(self.links, [], [], timeout)
        except (OSError, ValueError):
            return
        for link in ready:
            # Bounded batches: under a flood the rest waits in the socket buffer (or is
            # dropped by the kernel), and the physics loop gets the CPU back within ~ms.
            for msg, addr in link.receive(64):
                try:
                    self._handle(link, addr, msg)
                except Exception:  # a handler must never take the vehicle down
                    self.counters["messages_ignored"] += 1

    def _housekeeping(self) -> None:
        self.missions.poll()
        self._wall_heartbeat()

    def _wall_heartbeat(self, force: bool = False) -> None:
        now = time.monotonic()
        if force or now - self._last_wall_heartbeat >= 1.0:
            self._broadcast(self._build("HEARTBEAT"))
            self._last_wall_heartbeat = now

    # ------------------------------------------------------------------ sending
    def _broadcast(self, msg, essential: bool = True) -> None:
        for link in self.links:
            if isinstance(link, PtyLink):
                link.send(msg, essential=essential)
            else:
                link.send(msg)

    def _send(self, link, addr, msg) -> None:
        if isinstance(link, PtyLink):
            link.send(msg, essential=True)
        else:
            link.send(msg, to=addr)

    def _telemetry(self) -> None:
        t = self.vehicle.t
        cache = {}
        lockstep = self.config.lockstep
        for link in self.links:
            due = []
            for name, stream in self._streams[link].items():
                if stream.interval <= 0 or t < stream.next_due:
                    continue
                stream.next_due = max(stream.next_due + stream.interval, t)
                if lockstep and link is self.offboard_link and name in _FRAME_MESSAGES:
                    continue  # sent once per frame instead
                msg = cache.get(name)
                if msg is None:
                    msg = cache[name] = self._build(name)
                if name == "HEARTBEAT":
                    self._last_wall_heartbeat = time.monotonic()
                due.append(msg)
            if due:
                link.send_many(due)

    def _text(self, severity: int, text: str, key: str | None = None) -> None:
        """STATUSTEXT to every link (throttled to 1/s per key)."""
        if key is not None:
            now = time.monotonic()
            if now - self._text_throttle.get(key, -10.0) < 1.0:
                return
            self._text_throttle[key] = now
        self.counters["statustext"] += 1
        self._broadcast(M.MAVLink_statustext_message(severity, text.encode()[:50], 0, 0))

    def _drain_events(self) -> None:
        ap = self.autopilot
        events, ap.events = ap.events, []
        for event in events:
            kind = event[0]
            if kind == "text":
                self._text(event[1], event[2])
            elif kind == "mission_current":
                self._broadcast(self._build("MISSION_CURRENT"))
            elif kind == "mission_reached":
                self._broadcast(M.MAVLink_mission_item_reached_message(event[1]))

    # ------------------------------------------------------------------ message builders
    def _build(self, name: str):
        return getattr(self, f"_msg_{name.lower()}")()

    def _time_ms(self) -> int:
        return int(self.vehicle.t * 1000.0) & 0xFFFFFFFF

    def _time_us(self) -> int:
        return int(round(self.vehicle.t * 1e6))

    def _msg_heartbeat(self):
        ap = self.autopilot
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if ap.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        if ap.mode.is_auto or ap.mode is FlightMode.OFFBOARD:
            base |= M.MAV_MODE_FLAG_AUTO_ENABLED | M.MAV_MODE_FLAG_GUIDED_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
        else:
            base |= M.MAV_MODE_FLAG_STABILIZE_ENABLED | M.MAV_MODE_FLAG_GUIDED_ENABLED
        if ap.crashed:
            status = M.MAV_STATE_EMERGENCY
        elif ap.failsafe and ap.armed:
            status = M.MAV_STATE_CRITICAL
        else:
            status = M.MAV_STATE_ACTIVE if ap.armed else M.MAV_STATE_STANDBY
        return M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, base, ap.mode.custom_mode,
                                           status, 3)

    def _msg_sys_status(self):
        ap, bat = self.autopilot, self.vehicle.battery
        health = _SENSORS
        if not ap.prearm_ok()[0]:
            health &= ~M.MAV_SYS_STATUS_PREARM_CHECK
        enabled = _SENSORS if ap.armed else _SENSORS & ~M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
        errors = sum(link.counters.rx_bad_crc + link.counters.rx_bad_data for link in self.links)
        return M.MAVLink_sys_status_message(
            _SENSORS, enabled, health, int(self._load * 1000), int(bat.voltage * 1000), int(bat.current_a * 100),
            int(round(bat.remaining * 100)), 0, min(errors, _UINT16_MAX), 0, 0, 0, 0, 0, 0, 0)

    def _msg_extended_sys_state(self):
        return M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_UNDEFINED, self.autopilot.landed_state)

    def _msg_attitude(self):
        est = self.vehicle.sensors.estimate
        roll, pitch, yaw = _euler(est.rotation)
        w = est.body_rate
        return M.MAVLink_attitude_message(self._time_ms(), roll, pitch, yaw, w[0], w[1], w[2])

    def _msg_attitude_quaternion(self):
        est = self.vehicle.sensors.estimate
        q = _quaternion(est.rotation)
        w = est.body_rate
        return M.MAVLink_attitude_quaternion_message(self._time_ms(), q[0], q[1], q[2], q[3], w[0], w[1], w[2],
                                                     [0.0, 0.0, 0.0, 0.0])

    def _msg_local_position_ned(self):
        est = self.vehicle.sensors.estimate
        p, v = est.position, est.velocity
        return M.MAVLink_local_position_ned_message(self._time_ms(), p[0], p[1], p[2], v[0], v[1], v[2])

    def _msg_global_position_int(self):
        est = self.vehicle.sensors.estimate
        p, v = est.position, est.velocity
        lat, lon, alt = self.home.to_geodetic(*p)
        hdg = int(round(math.degrees(_euler(est.rotation)[2]) * 100)) % 36000
        return M.MAVLink_global_position_int_message(
            self._time_ms(), int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
            int(round(-p[2] * 1000)), int(round(v[0] * 100)), int(round(v[1] * 100)), int(round(v[2] * 100)), hdg)

    def _msg_home_position(self):
        h = self.home
        return M.MAVLink_home_position_message(int(round(h.latitude_deg * 1e7)), int(round(h.longitude_deg * 1e7)),
                                               int(round(h.altitude_m * 1000)), 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0],
                                               0.0, 0.0, 0.0, self._time_us())

    def _msg_highres_imu(self):
        imu = self.vehicle.sensors.imu
        a, g, m = imu.accel, imu.gyro, imu.mag
        return M.MAVLink_highres_imu_message(self._time_us(), a[0], a[1], a[2], g[0], g[1], g[2], m[0], m[1], m[2],
                                             imu.pressure_hpa, 0.0, imu.pressure_alt, imu.temperature, 0x1FFF, 0)

    def _msg_gps_raw_int(self):
        gps = self.vehicle.sensors.gps
        lat, lon, alt = self.home.to_geodetic(*gps.position)
        vel = math.hypot(gps.velocity[0], gps.velocity[1])
        cog = int(round(math.degrees(math.atan2(gps.velocity[1], gps.velocity[0])) * 100)) % 36000
        n = self.config.noise
        return M.MAVLink_gps_raw_int_message(
            self._time_us(), M.GPS_FIX_TYPE_3D_FIX, int(round(lat * 1e7)), int(round(lon * 1e7)),
            int(round(alt * 1000)), int(gps.eph * 100), int(gps.epv * 100), int(round(vel * 100)), cog,
            gps.satellites, int(round(alt * 1000)), int(n.gps_horizontal_std * 1000), int(n.gps_vertical_std * 1000),
            int(n.gps_velocity_std * 1000), 0, 0)

    def _msg_battery_status(self):
        bat = self.vehicle.battery
        volts = [min(int(bat.voltage * 1000), _UINT16_MAX - 1)] + [_UINT16_MAX] * 9
        return M.MAVLink_battery_status_message(
            0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, 32767, volts, int(bat.current_a * 100),
            int(bat.consumed_mah), -1, int(round(bat.remaining * 100)), 0, M.MAV_BATTERY_CHARGE_STATE_OK,
            [0, 0, 0, 0], 0, 0)

    def _msg_mission_current(self):
        ap = self.autopilot
        total = len(ap.mission) if ap.mission else _UINT16_MAX
        mode = 1 if ap.mode is FlightMode.MISSION else 2
        return M.MAVLink_mission_current_message(ap.mission_seq, total, ap.mission_state, mode)

    def _msg_vfr_hud(self):
        est = self.vehicle.sensors.estimate
        v = est.velocity
        wind = self.vehicle.wind_now
        air = math.hypot(v[0] - wind[0], v[1] - wind[1])
        heading = int(round(math.degrees(_euler(est.rotation)[2]))) % 360
        throttle = int(round(100 * self.vehicle.last_thrust / self.config.quad.thrust_max))
        return M.MAVLink_vfr_hud_message(air, math.hypot(v[0], v[1]), heading, throttle,
                                         self.home.altitude_m - est.position[2], -v[2])

    def _msg_altitude(self):
        est = self.vehicle.sensors.estimate
        h = -est.position[2]
        return M.MAVLink_altitude_message(self._time_us(), self.vehicle.sensors.imu.pressure_alt,
                                          self.home.altitude_m + h, h, h, h, h)

    def _msg_attitude_target(self):
        ap = self.autopilot
        q = _quaternion(ap.target_rotation)
        w = ap.target_rate
        return M.MAVLink_attitude_target_message(self._time_ms(), 0, q, w[0], w[1], w[2],
                                                 ap.last_thrust / self.config.quad.thrust_max)

    def _msg_position_target_local_ned(self):
        ap = self.autopilot
        p, v = ap.target_position, ap.target_velocity
        mask = (M.POSITION_TARGET_TYPEMASK_AX_IGNORE | M.POSITION_TARGET_TYPEMASK_AY_IGNORE
                | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE | M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
        return M.MAVLink_position_target_local_ned_message(self._time_ms(), M.MAV_FRAME_LOCAL_NED, mask, p[0], p[1],
                                                           p[2], v[0], v[1], v[2], 0.0, 0.0, 0.0,
                                                           ap._yaw_sp, 0.0)

    def _msg_system_time(self):
        return M.MAVLink_system_time_message(int((self._wall_start + self.vehicle.t) * 1e6), self._time_ms())

    def _msg_hil_state_quaternion(self):
        v = self.vehicle
        p, vel = v.position, v.velocity
        lat, lon, alt = self.home.to_geodetic(*p)
        w = v.body_rate
        return M.MAVLink_hil_state_quaternion_message(
            self._time_us(), _quaternion(v.rotation), w[0], w[1], w[2], int(round(lat * 1e7)), int(round(lon * 1e7)),
            int(round(alt * 1000)), int(round(vel[0] * 100)), int(round(vel[1] * 100)), int(round(vel[2] * 100)),
            0, 0, 0, 0, 0)

    def _msg_autopilot_version(self):
        uid = (0xEDF1 << 32) | (self.config.seed & 0xFFFFFFFF)
        return M.MAVLink_autopilot_version_message(
            AUTOPILOT_CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, b"edgeflt\x00", bytes(8), bytes(8), 0, 0, uid,
            [0] * 18)

    # ------------------------------------------------------------------ receiving
    def _handle(self, link, addr, msg) -> None:
        target = getattr(msg, "target_system", 0)
        if target not in (0, self.system_id) and msg.get_type() != "HEARTBEAT":
            self.counters["not_for_us"] += 1
            return
        handler = getattr(self, f"_on_{msg.get_type().lower()}", None)
        if handler is None:
            self.counters["messages_ignored"] += 1
            return
        handler(link, addr, msg)

    def _on_heartbeat(self, link, addr, msg) -> None:
        if msg.type == M.MAV_TYPE_GCS:
            self.autopilot.note_gcs_heartbeat(self.vehicle.t)

    def _on_ping(self, link, addr, msg) -> None:
        if msg.target_system == 0:
            self._send(link, addr, M.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(),
                                                          msg.get_srcComponent()))

    def _on_timesync(self, link, addr, msg) -> None:
        if msg.tc1 == 0:
            self._send(link, addr, M.MAVLink_timesync_message(int(self.vehicle.t * 1e9), msg.ts1))

    # --- parameters
    def _param_value(self, name: str):
        value, kind = self.params.wire(name)
        return M.MAVLink_param_value_message(name.encode(), value, kind, len(self.params), self.params.index_of(name))

    def _on_param_request_list(self, link, addr, msg) -> None:
        for spec in self.params.specs:
            self._send(link, addr, self._param_value(spec.name))

    def _on_param_request_read(self, link, addr, msg) -> None:
        if msg.param_index >= 0:
            if msg.param_index >= len(self.params):
                self.counters["param_unknown"] += 1
                return
            name = self.params.specs[msg.param_index].name
        else:
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
            name = name.rstrip("\x00")
            if name not in self.params.values:
                self.counters["param_unknown"] += 1
                return
        self._send(link, addr, self._param_value(name))

    def _on_param_set(self, link, addr, msg) -> None:
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="replace")
        name = name.rstrip("\x00")
        if name not in self.params.values:
            self.counters["param_unknown"] += 1
            return
        try:
            self.params.set(name, decode_param_value(msg.param_value, msg.param_type))
        except (ValueError, OverflowError) as exc:
            self.counters["params_rejected"] += 1
            self._text(M.MAV_SEVERITY_WARNING, f"Param {name} rejected: {exc}"[:50], key="param")
            self._send(link, addr, self._param_value(name))  # the unchanged value, as MAVLink asks
            return
        self.counters["params_set"] += 1
        self._broadcast(self._param_value(name))

    # --- missions
    def _mission_reply(self, msg, peer) -> None:
        link, addr = peer
        self._send(link, addr, msg)

    def _mission_commit(self, mission_type: int, items) -> None:
        if mission_type == 0:
            self.autopilot.set_mission(items)
            self._drain_events()

    def _on_mission(self, link, addr, msg) -> None:
        self.missions.handle(msg, (link, addr))

    _on_mission_count = _on_mission_item_int = _on_mission_item = _on_mission
    _on_mission_request_list = _on_mission_request_int = _on_mission_request = _on_mission
    _on_mission_clear_all = _on_mission_ack = _on_mission

    def _on_mission_set_current(self, link, addr, msg) -> None:
        result, _ = self.autopilot.set_mission_current(int(msg.seq))
        self._drain_events()
        self._send(link, addr, self._build("MISSION_CURRENT"))

    # --- commands
    def _ack(self, link, addr, msg, command: int, result: int, text: str | None = None) -> None:
        self.counters["commands"] += 1
        if result == M.MAV_RESULT_ACCEPTED:
            self.counters["commands_accepted"] += 1
        elif result == M.MAV_RESULT_UNSUPPORTED:
            self.counters["commands_unsupported"] += 1
        else:
            self.counters["commands_denied"] += 1
        self._send(link, addr, M.MAVLink_command_ack_message(command, result, 0, 0, msg.get_srcSystem(),
                                                             msg.get_srcComponent()))
        if text:
            self._text(M.MAV_SEVERITY_WARNING if result else M.MAV_SEVERITY_INFO, text, key=f"cmd{command}")

    def _on_command_long(self, link, addr, msg) -> None:
        if msg.target_component not in (0, self.component_id):
            self.counters["not_for_us"] += 1
            return
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._command(link, addr, msg, msg.command, params, M.MAV_FRAME_GLOBAL)

    def _on_command_int(self, link, addr, msg) -> None:
        if msg.target_component not in (0, self.component_id):
            self.counters["not_for_us"] += 1
            return
        scale = 1e-7 if msg.frame in (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                      M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT) else 1e-4
        x = msg.x * scale if msg.x != 0x7FFFFFFF else math.nan
        y = msg.y * scale if msg.y != 0x7FFFFFFF else math.nan
        params = (msg.param1, msg.param2, msg.param3, msg.param4, x, y, msg.z)
        self._command(link, addr, msg, msg.command, params, msg.frame)

    def _command(self, link, addr, msg, command: int, p: tuple, frame: int) -> None:
        if any(math.isinf(v) for v in p):
            self._ack(link, addr, msg, command, M.MAV_RESULT_DENIED, "Command rejected: infinite parameter")
            return
        handler = self._COMMANDS.get(command)
        if handler is None:
            self._ack(link, addr, msg, command, M.MAV_RESULT_UNSUPPORTED)
            return
        out = handler(self, link, addr, msg, p, frame)
        if out is None:  # the handler sent its own ack
            return
        result, text = out
        self._ack(link, addr, msg, command, result, text)
        if self.autopilot.events:
            self._drain_events()

    def _global_to_local(self, lat: float, lon: float, alt: float, frame: int):
        """Command lat/lon/alt (NaN or 0/0 lat/lon: 'here') -> local (n, e, d) with NaN = keep."""
        n = e = d = math.nan
        if _finite(lat, lon) and not (lat == 0 and lon == 0):
            if not (-90 <= lat <= 90 and -180 <= lon <= 180):
                raise ValueError("latitude/longitude out of range")
            n, e, _ = self.home.to_local(lat, lon, self.home.altitude_m)
            if math.hypot(n, e) > self.params["MIS_DIST_WPS"]:
                raise ValueError("position too far from home")
        if math.isfinite(alt):
            relative = frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
            d = -alt if relative else self.home.altitude_m - alt
            if not (_SP_Z_RANGE[0] <= d <= _SP_Z_RANGE[1]):
                raise ValueError("altitude out of range")
        return n, e, d

    def _cmd_arm(self, link, addr, msg, p, frame):
        if p[0] not in (0.0, 1.0):
            return M.MAV_RESULT_DENIED, "Arm/disarm rejected: param1 must be 0 or 1"
        force = p[1] == ap_mod.ARM_FORCE_MAGIC
        return self.autopilot.arm(force) if p[0] == 1.0 else self.autopilot.disarm(force)

    def _cmd_takeoff(self, link, addr, msg, p, frame):
        alt = p[6]
        if math.isfinite(alt) and not (self.home.altitude_m < alt <= self.home.altitude_m + 500.0):
            return M.MAV_RESULT_DENIED, "Takeoff rejected: altitude out of range"
        try:
            n, e, _ = self._global_to_local(p[4], p[5], math.nan, frame)
        except ValueError as exc:
            return M.MAV_RESULT_DENIED, f"Takeoff rejected: {exc}"
        yaw = math.radians(p[3]) if math.isfinite(p[3]) else math.nan
        return self.autopilot.takeoff(alt, n, e, yaw)

    def _cmd_land(self, link, addr, msg, p, frame):
        try:
            n, e, _ = self._global_to_local(p[4], p[5], math.nan, frame)
        except ValueError as exc:
            return M.MAV_RESULT_DENIED, f"Land rejected: {exc}"
        return self.autopilot.land(n, e)

    def _cmd_rtl(self, link, addr, msg, p, frame):
        return self.autopilot.return_to_launch()

    def _cmd_set_mode(self, link, addr, msg, p, frame):
        return self._set_mode(p[0], p[1], p[2])

    def _set_mode(self, base, main, sub):
        if not _finite(base, main, sub if math.isfinite(sub) else 0.0):
            return M.MAV_RESULT_DENIED, "Mode change rejected: NaN mode"
        if not (int(base) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
            return M.MAV_RESULT_UNSUPPORTED, "Mode change rejected: only PX4 custom modes"
        main_i, sub_i = int(main), int(sub) if math.isfinite(sub) else 0
        if main_i in _RC_MODES:
            return M.MAV_RESULT_DENIED, "Mode change rejected: no RC for manual modes"
        mode = mode_from_px4(main_i, sub_i)
        if mode is None:
            return M.MAV_RESULT_DENIED, f"Mode change rejected: unknown mode {main_i}/{sub_i}"
        return self.autopilot.set_mode(mode)

    def _cmd_mission_start(self, link, addr, msg, p, frame):
        ap = self.autopilot
        if not ap.mission:
            return M.MAV_RESULT_DENIED, "Mission start rejected: no mission"
        if math.isfinite(p[0]) and p[0] >= 0 and int(p[0]) != ap.mission_seq:
            result = ap.set_mission_current(int(p[0]))
            if result[0] != M.MAV_RESULT_ACCEPTED:
                return result
        return ap.set_mode(FlightMode.MISSION)

    def _cmd_set_mission_current(self, link, addr, msg, p, frame):
        if not (math.isfinite(p[0]) and p[0] >= 0):
            return M.MAV_RESULT_DENIED, "Set current rejected: bad item"
        return self.autopilot.set_mission_current(int(p[0]))

    def _cmd_reposition(self, link, addr, msg, p, frame):
        try:
            n, e, d = self._global_to_local(p[4], p[5], p[6], frame)
        except ValueError as exc:
            return M.MAV_RESULT_DENIED, f"Reposition rejected: {exc}"
        if math.isfinite(p[0]) and p[0] > 0:
            if p[0] > _SP_MAX_VELOCITY:
                return M.MAV_RESULT_DENIED, "Reposition rejected: speed out of range"
            self.autopilot.change_speed(p[0])
        return self.autopilot.reposition(n, e, d, p[3] if math.isfinite(p[3]) else math.nan)

    def _cmd_change_speed(self, link, addr, msg, p, frame):
        if not (math.isfinite(p[1]) and (p[1] == -1 or 0 < p[1] <= _SP_MAX_VELOCITY)):
            return M.MAV_RESULT_DENIED, "Change speed rejected: speed out of range"
        return self.autopilot.change_speed(p[1])

    def _cmd_loiter(self, link, addr, msg, p, frame):
        return self.autopilot.set_mode(FlightMode.HOLD)

    def _cmd_pause_continue(self, link, addr, msg, p, frame):
        if p[0] == 0:
            return self.autopilot.set_mode(FlightMode.HOLD)
        if p[0] == 1:
            return self.autopilot.set_mode(FlightMode.MISSION)
        return M.MAV_RESULT_DENIED, "Pause/continue rejected: param1 must be 0 or 1"

    def _cmd_terminate(self, link, addr, msg, p, frame):
        if not math.isfinite(p[0]):
            return M.MAV_RESULT_DENIED, None
        if p[0] > 0.5:
            return self.autopilot.disarm(force=True, reason="flight termination")
        return M.MAV_RESULT_ACCEPTED, None

    def _stream_for(self, msg_id) -> str | None:
        if not math.isfinite(msg_id) or msg_id != int(msg_id):
            return None
        return _STREAM_IDS.get(int(msg_id))

    def _cmd_set_message_interval(self, link, addr, msg, p, frame):
        interval_us = p[1]
        if not (math.isfinite(p[0]) and math.isfinite(interval_us) and interval_us >= -1 and interval_us <= 1e8):
            return M.MAV_RESULT_DENIED, "Set message interval rejected: bad parameters"
        name = self._stream_for(p[0])
        if name is None:
            return M.MAV_RESULT_UNSUPPORTED, None
        stream = self._streams[link][name]
        if interval_us == -1:
            stream.interval = 0.0
        elif interval_us == 0:
            stream.interval = stream.default
        else:
            stream.interval = max(interval_us * 1e-6, self.vehicle.dt)
        stream.next_due = self.vehicle.t
        return M.MAV_RESULT_ACCEPTED, None

    def _cmd_get_message_interval(self, link, addr, msg, p, frame):
        name = self._stream_for(p[0])
        if name is None:
            return M.MAV_RESULT_UNSUPPORTED, None
        interval = self._streams[link][name].interval
        self._ack(link, addr, msg, msg.command, M.MAV_RESULT_ACCEPTED)
        interval_us = int(round(interval * 1e6)) if interval else -1
        self._send(link, addr, M.MAVLink_message_interval_message(int(p[0]), interval_us))
        return None

    _REQUESTABLE = {M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: "AUTOPILOT_VERSION"}

    def _cmd_request_message(self, link, addr, msg, p, frame):
        if not (math.isfinite(p[0]) and p[0] == int(p[0])):
            return M.MAV_RESULT_DENIED, None
        name = self._REQUESTABLE.get(int(p[0])) or _STREAM_IDS.get(int(p[0]))
        if name is None:
            return M.MAV_RESULT_UNSUPPORTED, None
        self._ack(link, addr, msg, msg.command, M.MAV_RESULT_ACCEPTED)
        self._send(link, addr, self._build(name))
        return None

    def _cmd_autopilot_capabilities(self, link, addr, msg, p, frame):
        self._ack(link, addr, msg, msg.command, M.MAV_RESULT_ACCEPTED)
        self._send(link, addr, self._build("AUTOPILOT_VERSION"))
        return None

    def _cmd_home_position(self, link, addr, msg, p, frame):
        self._ack(link, addr, msg, msg.command, M.MAV_RESULT_ACCEPTED)
        self._send(link, addr, self._build("HOME_POSITION"))
        return None

    def _cmd_reboot(self, link, addr, msg, p, frame):
        if p[0] != 1.0:
            return M.MAV_RESULT_UNSUPPORTED, None
        if self.autopilot.armed:
            return M.MAV_RESULT_DENIED, "Reboot rejected: armed"
        self._ack(link, addr, msg, msg.command, M.MAV_RESULT_ACCEPTED)
        self.counters["reboots"] += 1
        self._build_vehicle()
        for streams in self._streams.values():
            for stream in streams.values():
                stream.next_due = 0.0
        return None

    _COMMANDS = {
        M.MAV_CMD_COMPONENT_ARM_DISARM: _cmd_arm,
        M.MAV_CMD_NAV_TAKEOFF: _cmd_takeoff,
        M.MAV_CMD_NAV_LAND: _cmd_land,
        M.MAV_CMD_NAV_RETURN_TO_LAUNCH: _cmd_rtl,
        M.MAV_CMD_DO_SET_MODE: _cmd_set_mode,
        M.MAV_CMD_MISSION_START: _cmd_mission_start,
        M.MAV_CMD_DO_SET_MISSION_CURRENT: _cmd_set_mission_current,
        M.MAV_CMD_DO_REPOSITION: _cmd_reposition,
        M.MAV_CMD_DO_CHANGE_SPEED: _cmd_change_speed,
        M.MAV_CMD_NAV_LOITER_UNLIM: _cmd_loiter,
        M.MAV_CMD_DO_PAUSE_CONTINUE: _cmd_pause_continue,
        M.MAV_CMD_DO_FLIGHTTERMINATION: _cmd_terminate,
        M.MAV_CMD_SET_MESSAGE_INTERVAL: _cmd_set_message_interval,
        M.MAV_CMD_GET_MESSAGE_INTERVAL: _cmd_get_message_interval,
        M.MAV_CMD_REQUEST_MESSAGE: _cmd_request_message,
        M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _cmd_autopilot_capabilities,
        M.MAV_CMD_GET_HOME_POSITION: _cmd_home_position,
        M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: _cmd_reboot,
    }

    def _on_set_mode(self, link, addr, msg) -> None:
        """Legacy SET_MODE message (no ack in the protocol; answered with COMMAND_ACK as PX4 does)."""
        main, sub = (msg.custom_mode >> 16) & 0xFF, (msg.custom_mode >> 24) & 0xFF
        result, text = self._set_mode(float(msg.base_mode), float(main), float(sub))
        self._ack(link, addr, msg, M.MAV_CMD_DO_SET_MODE, result, text)

    # --- offboard setpoints
    def _lockstep_answer(self, stamp_us: int) -> None:
        """A setpoint answers the frame if it is stamped within it (a client on its own clock,
        e.g. MAVSDK's boot time, neither answers nor skips frames)."""
        if self._frame_stamp_us <= stamp_us < self._frame_stamp_us + self._frame_period_us:
            self._frame_answered = True

    def _reject_setpoint(self, why: str) -> None:
        self.counters["setpoints_rejected"] += 1
        self._text(M.MAV_SEVERITY_WARNING, f"Offboard setpoint rejected: {why}"[:50], key="setpoint")

    def _accept_setpoint(self, sp: OffboardSetpoint) -> None:
        self.counters["setpoints"] += 1
        self.autopilot.offboard_setpoint(sp)

    def _on_set_position_target_local_ned(self, link, addr, msg) -> None:
        self._lockstep_answer(int(msg.time_boot_ms) * 1000)
        mask = msg.type_mask
        frame = msg.coordinate_frame
        if frame not in (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_OFFSET_NED, M.MAV_FRAME_BODY_NED,
                         M.MAV_FRAME_BODY_OFFSET_NED, M.MAV_FRAME_BODY_FRD):
            return self._reject_setpoint(f"unsupported frame {frame}")
        raw_p, raw_v, raw_a = (msg.x, msg.y, msg.z), (msg.vx, msg.vy, msg.vz), (msg.afx, msg.afy, msg.afz)
        use_p = [not mask & (1 << i) for i in range(3)]
        use_v = [not mask & (8 << i) for i in range(3)]
        use_a = [not mask & (64 << i) for i in range(3)]
        use_yaw = not mask & 1024
        use_rate = not mask & 2048
        values = [raw_p[i] for i in range(3) if use_p[i]] + [raw_v[i] for i in range(3) if use_v[i]]
        values += [raw_a[i] for i in range(3) if use_a[i]]
        values += ([msg.yaw] if use_yaw else []) + ([msg.yaw_rate] if use_rate else [])
        if not _finite(*values):
            return self._reject_setpoint("NaN or inf")
        if not any(use_p + use_v + use_a):
            return self._reject_setpoint("nothing to control")
        if any(use_v[i] and abs(raw_v[i]) > _SP_MAX_VELOCITY for i in range(3)):
            return self._reject_setpoint("velocity out of range")
        if any(use_a[i] and abs(raw_a[i]) > _SP_MAX_ACCEL for i in range(3)):
            return self._reject_setpoint("acceleration out of range")
        if use_yaw and abs(msg.yaw) > 2 * math.pi or use_rate and abs(msg.yaw_rate) > _SP_MAX_YAW_RATE:
            return self._reject_setpoint("yaw out of range")
        est = self.vehicle.sensors.estimate
        yaw_now = _euler(est.rotation)[2]
        body = frame in (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED, M.MAV_FRAME_BODY_FRD)
        offset = frame in (M.MAV_FRAME_LOCAL_OFFSET_NED, M.MAV_FRAME_BODY_OFFSET_NED, M.MAV_FRAME_BODY_FRD)
        c, s = math.cos(yaw_now), math.sin(yaw_now)

        def rotate(vec, mask3):
            x, y, z = (vec[i] if mask3[i] else 0.0 for i in range(3))
            return (c * x - s * y, s * x + c * y, z) if body else (x, y, z)

        pos, vel, acc = rotate(raw_p, use_p), rotate(raw_v, use_v), rotate(raw_a, use_a)
        if offset:
            pos = tuple(pos[i] + est.position[i] for i in range(3))
        if body and (use_p[0] != use_p[1] or use_v[0] != use_v[1] or use_a[0] != use_a[1]):
            return self._reject_setpoint("body frame needs both x and y")
        if any(use_p[i] and abs(pos[i]) > _SP_MAX_HORIZONTAL for i in range(2)) or (
                use_p[2] and not _SP_Z_RANGE[0] <= pos[2] <= _SP_Z_RANGE[1]):
            return self._reject_setpoint("position out of range")
        sp = OffboardSetpoint(
            "position", self.vehicle.t,
            position=tuple(pos[i] if use_p[i] else None for i in range(3)),
            velocity=tuple(vel[i] if use_v[i] else None for i in range(3)),
            acceleration=tuple(acc[i] if use_a[i] else None for i in range(3)),
            yaw=msg.yaw if use_yaw else None, yaw_rate=msg.yaw_rate if use_rate else None)
        self._accept_setpoint(sp)

    def _on_set_attitude_target(self, link, addr, msg) -> None:
        self._lockstep_answer(int(msg.time_boot_ms) * 1000)
        mask = msg.type_mask
        use_rates = [not mask & (1 << i) for i in range(3)]
        use_thrust = not mask & 64
        use_att = not mask & 128
        rates = (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate)
        values = [rates[i] for i in range(3) if use_rates[i]] + ([msg.thrust] if use_thrust else [])
        values += list(msg.q) if use_att else []
        if not _finite(*values):
            return self._reject_setpoint("NaN or inf")
        if not use_att and not any(use_rates):
            return self._reject_setpoint("nothing to control")
        if any(use_rates[i] and abs(rates[i]) > _SP_MAX_RATE for i in range(3)):
            return self._reject_setpoint("body rate out of range")
        if use_thrust and not 0.0 <= msg.thrust <= 1.0:
            return self._reject_setpoint("thrust outside [0, 1]")
        rotation = None
        if use_att:
            norm = math.sqrt(sum(q * q for q in msg.q))
            if not 0.9 <= norm <= 1.1:
                return self._reject_setpoint("quaternion not normalized")
            rotation = _rotation_from_quaternion([q / norm for q in msg.q])
        self._accept_setpoint(OffboardSetpoint(
            "attitude", self.vehicle.t, rotation=rotation,
            body_rate=tuple(rates[i] if use_rates[i] else None for i in range(3)),
            thrust=msg.thrust if use_thrust else None))

    def _on_set_actuator_control_target(self, link, addr, msg) -> None:
        self._lockstep_answer(int(msg.time_usec))
        c = list(msg.controls)
        if msg.group_mlx != 0:
            return self._reject_setpoint(f"control group {msg.group_mlx} not supported")
        if not _finite(*c):
            return self._reject_setpoint("NaN or inf")
        if any(abs(x) > 1.0 for x in c[:3]) or not 0.0 <= c[3] <= 1.0:
            return self._reject_setpoint("controls outside [-1, 1] / thrust outside [0, 1]")
        self._accept_setpoint(OffboardSetpoint("actuator", self.vehicle.t, controls=(c[0], c[1], c[2], c[3])))

    # ------------------------------------------------------------------ status
    def status(self) -> dict:
        """Everything counted, plus where the vehicle is (truth) and what it is doing."""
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
            "links": {link.name: {"port": getattr(link, "local_port", None),
                                  "path": getattr(link, "slave_path", None),
                                  **link.counters.as_dict()} for link in self.links},
            "error": repr(self.error) if self.error else None,
        }
