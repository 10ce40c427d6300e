"""The ARM-side controller loop of `edgeflight fly`: connect, wait, arm, take off, fly the
planned mission, land -- against any MAVLink vehicle (`edgeflight sitl`, PX4, ...).

Owns `Flight` (the single-threaded loop: receiving, the link events, the control step) and
`prepare` / `fly` (build everything from a `FlightConfig`, run, write the outputs).
Must not: import torch or train; know how the vehicle is simulated. The phases and their
transitions are `phase_machine.PhaseMachine`'s (Flight's base), what is known of the vehicle
`vehicle_state.VehicleState`'s, the metrics and files `results`'.

Loop
----
One thread, no blocking waits: every pass reads all waiting MAVLink messages into the
vehicle state (estimator: IMU prediction, position update; attitude and body rate from
ATTITUDE_QUATERNION), then runs a control step
- lockstep (`lockstep=True`, PX4 / `edgeflight sitl --lockstep`): on every HIGHRES_IMU, the
  last message of the vehicle's frame, answered with a setpoint stamped with the frame time
  (SET_ACTUATOR_CONTROL_TARGET.time_usec = the IMU's time_usec, or SET_ATTITUDE_TARGET /
  SET_POSITION_TARGET_LOCAL_NED.time_boot_ms); a repeated frame gets the same answer again;
- real time: every 1 / rate_hz wall seconds on the latest estimate,
and then advances the phase machine. takeoff/mission/settle/hold run the tracker (or send
position/velocity/acceleration setpoints with `setpoints=True`; with `offboard="rates"` the
tracker's collective thrust and body rates go out as SET_ATTITUDE_TARGET with the attitude
ignored, as PX4 v1.14+ offboard takes them); the other phases send an
idle setpoint (zero controls or zero rates and thrust, or the current position) to keep the lockstep clock going and
the offboard stream fresh.

Link faults
-----------
Link loss (nothing from the vehicle for `link_timeout_s` wall seconds) -> phase link_lost,
nothing is sent. When the vehicle talks again: if its clock went back or it is disarmed while
we were flying, it restarted -> everything is reset and the mission starts again from the
ground (at most `max_restarts` times); otherwise the previous phase resumes. A vehicle that
reports an emergency, or disarms in flight, aborts the flight.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from firmware_sim.controller.backends import TrackerBackend, make_backend, normalized_controls
from firmware_sim.controller.config import FlightConfig
from firmware_sim.controller.flight_log import FlightRecord
from firmware_sim.controller.link import VehicleLink, mavlink
from firmware_sim.controller.mission import AStarPlanner, load_planner
from firmware_sim.controller.phase_machine import PhaseMachine
from firmware_sim.controller.phases import HOLDING, OFFLINE, TERMINAL, TRACKING, Phase
from firmware_sim.controller.results import flight_results, write_outputs
from firmware_sim.controller.vehicle_state import VehicleState
from uav.errors import InputError
from uav.px4 import MAIN
from uav.trajectory import TrajectoryGenerator

__all__ = ["FlightConfig", "Flight", "Phase", "prepare", "fly"]

M = mavlink
_RATES_MASK = M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE  # body rates + thrust (CTBR), attitude ignored
_SETPOINT_MASK = M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE  # position + velocity + acceleration + yaw
_HOLD_MASK = (M.POSITION_TARGET_TYPEMASK_VX_IGNORE | M.POSITION_TARGET_TYPEMASK_VY_IGNORE
              | M.POSITION_TARGET_TYPEMASK_VZ_IGNORE | M.POSITION_TARGET_TYPEMASK_AX_IGNORE
              | M.POSITION_TARGET_TYPEMASK_AY_IGNORE | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE
              | M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
# telemetry streams the controller never reads (VehicleState.read): switched off in lockstep
_UNREAD_STREAMS = (M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                   M.MAVLINK_MSG_ID_GPS_RAW_INT, M.MAVLINK_MSG_ID_BATTERY_STATUS, M.MAVLINK_MSG_ID_MISSION_CURRENT,
                   M.MAVLINK_MSG_ID_VFR_HUD, M.MAVLINK_MSG_ID_ALTITUDE, M.MAVLINK_MSG_ID_ATTITUDE_TARGET,
                   M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED, M.MAVLINK_MSG_ID_SYSTEM_TIME)
_FLYING = frozenset(TRACKING) | {Phase.LANDING}  # a restart in these starts the mission again


class Flight(PhaseMachine):
    """The controller loop (module docstring). `run()` blocks until landed/aborted or
    `stop()` and returns the metrics dict. on_phase(previous, new): called on every phase
    change, in the loop's thread."""

    def __init__(self, config: FlightConfig, backend: TrackerBackend | None = None, planner=None,
                 tlog: str | None = None, on_phase: Callable[[Phase, Phase], None] | None = None):
        self.cfg = cfg = config
        self.params = cfg.params
        self.generator = TrajectoryGenerator(mass=self.params.mass)
        self.backend = backend
        if not cfg.setpoints and backend is None:
            raise InputError("a backend is needed unless flying with --setpoints")
        cfg.world.check_flyable()
        self.planner_source = "bundle" if planner is not None else "fallback: no planner bundle"
        self.planner = planner if planner is not None else AStarPlanner(generator=self.generator, seed=cfg.seed)
        self.plan = self.planner.plan(cfg.world)
        self.link = VehicleLink(cfg.connect, tlog=tlog, signing_key=cfg.signing_key)
        self.record = FlightRecord()
        self.vehicle = VehicleState(on_clock=self._vehicle_time, on_note=self._event)
        self.on_phase = on_phase
        self._stop = False
        self.restarts = 0
        self.commands_sent = 0
        self.bad_messages = 0
        self.link_phase: Phase | None = None  # the phase the link was lost in
        self._init_phase_machine()
        self._reset_control()
        self.wall_start = time.monotonic()
        self.loop_cpu_s = 0.0  # CPU time of run()'s thread (receiving, estimating, control, log)

    def _reset_control(self) -> None:
        self.last_answer_us = None
        self.last_answer_msg = None
        self.idle_sent = 0
        if self.backend is not None:
            self.backend.reset()

    def _reset(self) -> None:
        """The vehicle restarted: forget it, the mission's progress and the tracker's memory."""
        self.vehicle.reset()
        self._reset_mission()
        self._reset_control()

    def stop(self) -> None:
        self._stop = True

    # ------------------------------------------------------------------ receiving
    def _vehicle_time(self, t: float) -> None:
        """Before the vehicle clock moves to t: a jump back of more than 1 s is a restart.
        After a link loss the first stamped message decides: restarted, or the same vehicle goes on."""
        vt = self.vehicle.vt
        if vt is not None and t < vt - (0.05 if self.phase == Phase.LINK_LOST else 1.0):
            self._restarted("vehicle clock went back")
        elif self.phase == Phase.LINK_LOST:
            self._link_back()

    def _handle(self, msg) -> bool:
        """Process one message; True if it completes a lockstep frame (HIGHRES_IMU)."""
        v = self.vehicle
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            if not self.link.is_vehicle(msg):
                return False
            v.last_wall = time.monotonic()
            armed, emergency = v.read_heartbeat(msg)
            if emergency and not v.crashed:
                v.crashed = True
                if self.phase not in TERMINAL:
                    self.outcome = "aborted: the vehicle reports an emergency (crash)"
                    self._set_phase(Phase.ABORTED, self.outcome)
                    return False
            if v.armed and not armed and self.phase in TRACKING:
                last = v.statustext[-1] if v.statustext else "no reason given"
                self.outcome = f"aborted: the vehicle disarmed in flight ({last})"
                self._set_phase(Phase.ABORTED, self.outcome)
            v.armed = armed
            if self.phase == Phase.CONNECTING:
                self._connected()
            return False
        if not self.link.from_vehicle(msg):
            return False
        v.last_wall = time.monotonic()
        try:
            return v.read(kind, msg)
        except ValueError:  # NaN/inf or malformed content: never applied
            self.bad_messages += 1
            return False

    # ------------------------------------------------------------------ link events
    def _connected(self) -> None:
        self._event(f"vehicle {self.link.target_system}/{self.link.target_component} found")
        period_us = 1e6 / self.cfg.rate_hz
        if self.cfg.truth:
            self.link.command_long(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION,
                                   1e6 / self.cfg.lockstep_hz if self.cfg.lockstep else period_us)
        self.link.command_long(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION)
        if self.cfg.lockstep:
            # lockstep: every stream the loop does not read costs both sides per frame (the vehicle
            # packs it, we parse it), so switch them off, as a lean MAVSDK plugin set would
            for msg_id in _UNREAD_STREAMS:
                self.link.command_long(M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, -1)
        else:
            # real time: the estimate 25 % faster than the control rate (PX4 may cap it), so that
            # a step on every fresh sample keeps rate_hz through the vehicle's jitter
            for msg_id in (M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                           M.MAVLINK_MSG_ID_HIGHRES_IMU):
                self.link.command_long(M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, period_us / 1.25)
        self._set_phase(Phase.WAITING_ESTIMATE)

    def _restarted(self, why: str) -> None:
        if self.phase in TERMINAL:
            return
        self.restarts += 1
        self._event(f"vehicle restart detected ({why}), restart {self.restarts}")
        phase = self.link_phase if self.phase == Phase.LINK_LOST else self.phase
        was_flying = phase in _FLYING
        self._reset()
        if self.restarts > self.cfg.max_restarts:
            self.outcome = "aborted: too many vehicle restarts"
            self._set_phase(Phase.ABORTED, self.outcome)
            return
        if was_flying:
            self._event("mission starts again from the ground")
        self._enter(Phase.CONNECTING)
        self._connected()

    def _link_lost(self) -> None:
        self.link_phase = self.phase
        self._set_phase(Phase.LINK_LOST, f"nothing from the vehicle for {self.cfg.link_timeout_s:g} s")

    def _link_back(self) -> None:
        previous = self.link_phase if self.link_phase is not None else Phase.WAITING_ESTIMATE
        if not self.vehicle.armed and previous in TRACKING:
            self.outcome = "aborted: the vehicle disarmed while the link was down"
            self._set_phase(Phase.ABORTED, self.outcome)
            return
        self._set_phase(previous, "link back, same vehicle")

    def _advance_link(self) -> None:
        """Wall-clock checks: no vehicle at all, link lost."""
        cfg, now, last = self.cfg, time.monotonic(), self.vehicle.last_wall
        if self.phase == Phase.CONNECTING:
            if now - self.wall_start > cfg.connect_timeout_s:
                self.outcome = f"aborted: no vehicle on {cfg.connect} within {cfg.connect_timeout_s:g} s"
                self._set_phase(Phase.ABORTED, self.outcome)
        elif (self.phase not in TERMINAL and self.phase != Phase.LINK_LOST and last is not None
              and now - last > cfg.link_timeout_s):
            self._link_lost()

    # ------------------------------------------------------------------ control
    def _send_setpoint(self, kind: str, stamp_us: int, controls=None, pos=None, vel=None, acc=None, yaw=0.0):
        if kind == "rates":  # controls = [roll, pitch, yaw rate rad/s, thrust 0..1]; attitude ignored
            msg = M.MAVLink_set_attitude_target_message(
                (stamp_us // 1000) & 0xFFFFFFFF, self.link.target_system or 1, self.link.target_component or 1,
                _RATES_MASK, [1.0, 0.0, 0.0, 0.0], float(controls[0]), float(controls[1]), float(controls[2]),
                float(controls[3]))
        elif kind == "actuator":
            msg = M.MAVLink_set_actuator_control_target_message(stamp_us, 0, self.link.target_system or 1,
                                                                self.link.target_component or 1, controls)
        else:
            mask = _SETPOINT_MASK if vel is not None else _HOLD_MASK
            v = vel if vel is not None else np.zeros(3)
            a = acc if acc is not None else np.zeros(3)
            msg = M.MAVLink_set_position_target_local_ned_message(
                (stamp_us // 1000) & 0xFFFFFFFF, self.link.target_system or 1, self.link.target_component or 1,
                M.MAV_FRAME_LOCAL_NED, mask, float(pos[0]), float(pos[1]), float(pos[2]), float(v[0]), float(v[1]),
                float(v[2]), float(a[0]), float(a[1]), float(a[2]), float(yaw), 0.0)
        self.link.send(msg)
        self.commands_sent += 1
        return msg

    def _control_step(self, stamp_us: int, t_in: float, cpu_in: float | None = None) -> None:
        """One command for the current phase, stamped `stamp_us`, logged with its latency."""
        v = self.vehicle
        if self.cfg.lockstep and stamp_us == self.last_answer_us and self.last_answer_msg is not None:
            self.link.send(self.last_answer_msg)  # the vehicle repeated the frame: same answer
            self.commands_sent += 1
            return
        handing_over = (self.phase == Phase.LANDING and v.armed and v.in_mode(MAIN.OFFBOARD)
                        and v.acks.get(M.MAV_CMD_NAV_LAND) != M.MAV_RESULT_ACCEPTED)
        tracking = (self.phase in TRACKING or handing_over) and self.traj is not None and v.rotation is not None
        truth = v.fresh_truth()
        if tracking:
            t = self._trajectory_time()
            hold = self.hold_at if self.phase in HOLDING else None
            ref = None
            if hold is None:
                row = self.ref_table.row(t) if self.ref_table is not None else None
                if row is not None:
                    pos, vel, acc, ref = row
                else:
                    pos, vel, acc, _ = self.traj.sample(t)
            else:
                pos, vel, acc = np.asarray(hold, dtype=float), np.zeros(3), np.zeros(3)
            if self.cfg.setpoints:
                thrust, torque = float("nan"), np.full(3, np.nan)
                controls = [float("nan")] * 4
                msg = self._send_setpoint("position", stamp_us, pos=pos, vel=vel, acc=acc, yaw=self.traj.yaw)
            elif self.cfg.offboard == "rates":
                ref = ref if ref is not None else self.traj.reference(t, hold=hold)
                thrust, rates = self.backend.rates_command(v.vt, v.quad_state(), ref, v.nav.acceleration)
                torque = np.full(3, np.nan)  # the vehicle's rate loop makes the torque
                controls = [float(rates[0]), float(rates[1]), float(rates[2]),
                            float(np.clip(thrust / self.params.thrust_max, 0.0, 1.0))]
                msg = self._send_setpoint("rates", stamp_us, controls=controls)
            else:
                ref = ref if ref is not None else self.traj.reference(t, hold=hold)
                thrust, torque = self.backend.command(v.vt, v.quad_state(), ref, v.nav.acceleration)
                controls = normalized_controls(thrust, torque, self.params)
                msg = self._send_setpoint("actuator", stamp_us, controls=controls)
            latency = 1e3 * (self.link.sent_at - t_in)
            cpu = 1e3 * (time.thread_time() - cpu_in) if cpu_in is not None else math.nan
            self.record.add(v.vt, self.phase.value, v.nav.position, v.nav.velocity, truth, pos, vel, acc, thrust,
                            torque, controls, latency, cpu)
        else:
            msg = self._idle(stamp_us)
            if v.nav.initialized and v.vt is not None and v.rotation is not None:
                self.record.add(v.vt, self.phase.value, v.nav.position, v.nav.velocity, truth, None, None, None,
                                0.0, np.zeros(3), [0.0] * 4, math.nan)
        self.last_answer_us, self.last_answer_msg = stamp_us, msg

    def _idle(self, stamp_us: int):
        v = self.vehicle
        self.idle_sent += 1
        if self.cfg.setpoints and v.nav.initialized and v.rotation is not None:
            return self._send_setpoint("position", stamp_us, pos=v.nav.position, yaw=v.yaw())
        if v.armed and self.phase not in (Phase.LANDING, Phase.LANDED, Phase.ABORTED):
            return None  # zero thrust is never an idle command for a vehicle in the air
        if self.cfg.offboard == "rates":
            return self._send_setpoint("rates", stamp_us, controls=[0.0] * 4)
        return self._send_setpoint("actuator", stamp_us, controls=[0.0] * 8)

    # ------------------------------------------------------------------ the loop
    def _land_if_flying(self, why: str) -> None:
        """Leave a vehicle that is still in the air landing (NAV_LAND), once."""
        v = self.vehicle
        if (v.armed and self.phase not in (Phase.LANDING, Phase.LANDED) and self.link.target_system is not None
                and not self._told_to_land):
            self._told_to_land = True
            try:
                self.link.command_long(M.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
                self._event(why)
            except OSError:
                pass

    def run(self, linger: Callable[[], bool] | None = None) -> dict:
        """The loop, until landed/aborted or stop(). linger (lockstep, several vehicles of one
        lockstep world): after the flight has ended, keep answering the vehicle's frames with
        idle controls while linger() is true, so that the shared clock keeps going for the
        others (a vehicle still in the air is first told to land)."""
        cfg, v = self.cfg, self.vehicle
        period = 1.0 / cfg.rate_hz
        cpu0 = time.thread_time()
        last_step = time.monotonic()
        next_heartbeat = 0.0
        self._told_to_land = False
        lingering = linger is not None and cfg.lockstep
        try:
            while not self._stop and (self.phase not in TERMINAL or (lingering and linger())):
                if self.phase in TERMINAL:
                    self._land_if_flying("flight over, the others fly on: told the vehicle to land")
                if time.monotonic() >= next_heartbeat:  # our own 1 Hz HEARTBEAT: a udpout peer learns of us
                    next_heartbeat = time.monotonic() + 1.0
                    self.link.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_ONBOARD_CONTROLLER,
                                                               M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE, 3))
                if time.monotonic() - self.wall_start > cfg.max_wall_s:
                    self.outcome = self.outcome or "aborted: wall-clock limit"
                    self._set_phase(Phase.ABORTED, self.outcome)
                    break
                wait = 0.05 if cfg.lockstep else max(0.0, min(0.05, last_step + 1.5 * period - time.monotonic()))
                self.link.wait_readable(wait)
                for msg in self.link.receive():
                    # the step's CPU clock starts at the frame's last message, the only one a step
                    # follows (time.thread_time is a system call: not for every message)
                    t_in = time.perf_counter()
                    cpu_in = time.thread_time() if msg.get_type() == "HIGHRES_IMU" else None
                    frame = self._handle(msg)
                    if self.phase in TERMINAL:
                        if not lingering:
                            break
                        if frame and v.frame_us != self.last_answer_us:  # idle answer, not recorded
                            self.last_answer_us, self.last_answer_msg = v.frame_us, self._idle(v.frame_us)
                        elif frame and self.last_answer_msg is not None:
                            self.link.send(self.last_answer_msg)
                        continue
                    if not frame or self.phase in OFFLINE:
                        continue
                    if cfg.lockstep:
                        self.advance()
                        if self.phase in TERMINAL:
                            break
                        self._control_step(v.frame_us, t_in, cpu_in)
                    elif time.monotonic() - last_step >= 0.5 * period:
                        # real time: run on each fresh IMU sample (least delay), at most 2x rate_hz
                        last_step = time.monotonic()
                        self._control_step(v.frame_us, t_in, cpu_in)
                if not cfg.lockstep and time.monotonic() - last_step >= 1.5 * period:
                    # no IMU sample for 1.5 periods: run on the latest estimate, so rate_hz holds
                    last_step = time.monotonic()
                    if self.phase not in OFFLINE and v.t_imu is not None:
                        self._control_step(int(round(v.t_imu * 1e6)), time.perf_counter(), time.thread_time())
                self._advance_link()
                if not cfg.lockstep:
                    self.advance()
        finally:
            # stopped in the air (Ctrl-C, wall-clock limit): leave the vehicle landing, not drifting
            self._land_if_flying("stopped in the air: told the vehicle to land")
            self.link.close()
            self.loop_cpu_s += time.thread_time() - cpu0
        return self.metrics()

    def metrics(self) -> dict:
        """The metrics dict (`results.flight_results`)."""
        return flight_results(self)


def prepare(config: FlightConfig, on_phase: Callable[[Phase, Phase], None] | None = None) -> Flight:
    """Load the bundles, build the backend and the planner, plan, open the link: a Flight
    ready to `run` (InputError on any bad input, before anything is sent)."""
    backend = None
    if not config.setpoints:
        backend = make_backend(config.backend, config.tracker, config.params, dt=config.control_dt,
                               rtl_lanes=config.rtl_lanes, rtl_sim=config.rtl_sim)
        if backend.action == "rates" and config.offboard != "rates":
            raise InputError(f"{config.tracker} is a rates (CTBR) actor: fly it with --offboard rates")
        if config.offboard == "rates" and backend.action != "rates" and config.backend != "geometric":
            raise InputError(f"--offboard rates needs a rates actor bundle or --backend geometric; the "
                             f"{config.backend} tracker gives torques")
    planner = load_planner(config.planner, seed=config.seed) if config.planner else None
    out = Path(config.out_dir) if config.out_dir else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    return Flight(config, backend, planner, tlog=str(out / "flight.tlog") if out is not None else None,
                  on_phase=on_phase)


def fly(config: FlightConfig, flight: Flight | None = None) -> dict:
    """Fly `config` (or the prepared `flight`), write the outputs; returns the metrics."""
    flight = flight or prepare(config)
    metrics = flight.run()
    if config.out_dir:
        write_outputs(flight, metrics, config.out_dir, config.plots)
    return metrics
