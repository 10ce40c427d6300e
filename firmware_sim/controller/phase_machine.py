"""The phase machine of `edgeflight fly`: when a flight moves from one phase to the next.

Owns `PhaseMachine`, the base of `firmware_sim.controller.fly.Flight`: the current phase and
outcome, the event log, the mission's progress (placed world, desired trajectory, trajectory
clock and its pauses, hover point, settle and hold timers, final error) and the vehicle
commands it re-sends until they take effect (OFFBOARD, arm, land, disarm). `advance()` runs
the handler of the current phase, one method per `Phase`, found in one table.
Must not: read messages, run the control loop or send setpoints (that is `fly`); import torch.

Phases
------
connecting -> waiting_estimate -> offboard -> arming -> takeoff -> mission -> settle ->
landing -> landed. The machine runs in waiting_estimate and later (connecting and link_lost
are left by the link events of `fly`). It waits for a complete, fresh estimate, places the
world above it and builds the trajectory, requests OFFBOARD (after 5 idle setpoints) and
arms; takeoff and mission follow the trajectory's clock, settle hovers `settle_s` at the
target and measures the final error, landing hands over to the vehicle (MAV_CMD_NAV_LAND)
and disarms it on the ground. A command is re-sent every 0.5-1 s (vehicle time in
lockstep, wall time otherwise) until the vehicle's HEARTBEAT or COMMAND_ACK shows its
effect, 20 times at most; OFFBOARD or arming refused 20 times aborts the flight.

In every tracking phase: a stale estimate (no position report or attitude for
`estimate_timeout_s`) -> hold, hovering at the desired position of that instant with the
trajectory clock paused; a fresh estimate within `hold_time_s` resumes the phase it left,
otherwise the vehicle is told to land (outcome 'landed_stale_estimate'). More than
`max_duration_s` in the air -> landing.

The subclass provides `cfg` (FlightConfig), `vehicle` (VehicleState), `link` (VehicleLink),
`plan`, `generator`, `params` and `idle_sent` (idle setpoints sent so far), and calls
`_init_phase_machine()` before the first advance. In lockstep `advance()` runs once per
frame and every timer in it is vehicle time, so one seed gives one flight whatever the wall
clock does.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np

from firmware_sim.controller.link import mavlink as M
from firmware_sim.controller.mission import DesiredTrajectory, WorldFrame, mission_trajectory
from firmware_sim.controller.phases import TRACKED, TRACKING, Phase
from firmware_sim.controller.reference_table import ReferenceTable
from uav.px4 import MAIN, SUB

__all__ = ["PhaseMachine"]


class PhaseMachine:
    """Phases, mission progress and vehicle commands of one flight (module docstring)."""

    on_phase: Callable[[Phase, Phase], None] | None = None
    """Called with (previous, new) on every phase change, in the flight's thread."""

    def _init_phase_machine(self) -> None:
        self.phase = Phase.CONNECTING
        self.outcome: str | None = None
        self.events: list[str] = []
        self.holds = 0
        self._reset_mission()

    def _reset_mission(self) -> None:
        """Forget the mission's progress (the vehicle restarted: it starts again from the ground)."""
        self.world: WorldFrame | None = None
        self.traj: DesiredTrajectory | None = None
        self.ref_table: ReferenceTable | None = None
        self.t0 = None  # vehicle time the trajectory started
        self.paused_s = 0.0  # vehicle seconds the trajectory clock stood still (holds)
        self.hold_at = None  # hover point (hold, settle, landing)
        self.hold_started = None
        self.hold_wall = None
        self.hold_from: Phase | None = None
        self.settle_started = None
        self.reached = False
        self.final_error = None
        self.t_armed = self.t_disarmed = None
        self._retry_at: dict = {}
        self._tries: dict = {}

    # ------------------------------------------------------------------ events, phase changes
    def _event(self, text: str) -> None:
        vt = self.vehicle.vt
        t = f"{vt:.2f}" if vt is not None else "-"
        self.events.append(f"[{t}] {text}")

    def _enter(self, phase: Phase) -> None:
        previous, self.phase = self.phase, phase
        if self.on_phase is not None and phase != previous:
            self.on_phase(previous, phase)

    def _set_phase(self, phase: Phase, why: str = "") -> None:
        if phase == Phase.LANDING and self.hold_at is None:  # hover where we are until LAND takes over
            self.hold_at = (self.traj.sample(self._trajectory_time())[0] if self.traj is not None and
                            self.t0 is not None else self.vehicle.nav.position)
        if phase != self.phase:
            why = why[len("aborted: "):] if why.startswith("aborted: ") else why
            self._event(f"{self.phase.value} -> {phase.value}{': ' + why if why else ''}")
            self._enter(phase)

    def _abort(self, why: str) -> None:
        self.outcome = f"aborted: {why}"
        if self.vehicle.armed:
            self._set_phase(Phase.LANDING, why)
        else:
            self._set_phase(Phase.ABORTED, why)

    # ------------------------------------------------------------------ commands
    def _retry(self, key: str, period: float, send) -> bool:
        """Call send() now and then every `period` seconds (vehicle time in lockstep, wall
        time otherwise); False after 20 tries."""
        vt = self.vehicle.vt
        now = vt if (self.cfg.lockstep and vt is not None) else time.monotonic()
        if now >= self._retry_at.get(key, 0.0):
            tries = self._tries.get(key, 0)
            if tries >= 20:
                return False
            send()
            self._tries[key] = tries + 1
            self._retry_at[key] = now + period
        return True

    def _command(self, command: int, *params) -> None:
        """COMMAND_LONG to the vehicle; its previous answer is forgotten (ARM and DISARM share an id)."""
        self.vehicle.acks.pop(command, None)
        self.link.command_long(command, *params)

    def _request_offboard(self) -> None:
        self._command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MAIN.OFFBOARD, 0)

    def _ensure_offboard(self) -> None:
        if not self.vehicle.in_mode(MAIN.OFFBOARD):
            self._retry("reoffboard", 1.0, self._request_offboard)

    # ------------------------------------------------------------------ mission progress
    def _trajectory_time(self) -> float:
        return self.vehicle.vt - self.t0 - self.paused_s

    def _estimate_stale(self) -> bool:
        return self.vehicle.estimate_stale(self.cfg.estimate_timeout_s, self.cfg.lockstep)

    def _begin_mission(self) -> None:
        home = self.vehicle.nav.position
        self.world = self.cfg.world.placed(home, self.cfg.floor_clearance)
        self.traj = mission_trajectory(self.world, self.plan, home, self.vehicle.yaw(), self.generator, self.params)
        # lockstep: every frame's reference from one batched pass over the frame times
        self.ref_table = ReferenceTable(self.traj, self.cfg.control_dt) if self.cfg.lockstep else None
        self._event(f"home {np.round(home, 2).tolist()}, trajectory {self.traj.duration:.1f} s, "
                    f"{self.plan.waypoints} waypoints ({self.plan.outcome})")

    def _enter_hold(self) -> None:
        """The estimate went stale in a tracking phase: hover, the trajectory clock paused."""
        self.holds += 1
        self.hold_from = self.phase
        self.hold_started = self.vehicle.vt
        self.hold_wall = time.monotonic()
        if self.phase != Phase.SETTLE:  # settle already hovers at its point
            self.hold_at = self.traj.sample(self._trajectory_time())[0]
        self._set_phase(Phase.HOLD, "estimate stale")

    # ------------------------------------------------------------------ the machine
    def advance(self) -> None:
        """One step of the phase machine: the checks every tracking phase shares (stale
        estimate -> hold, too long in the air -> landing), then the current phase's handler."""
        handler = self._HANDLERS[self.phase]
        if handler is None:
            return
        if self.phase in TRACKED and self._estimate_stale():
            self._enter_hold()
            return
        if self.phase in TRACKING and self.vehicle.vt - self.t_armed > self.cfg.max_duration_s:
            self.outcome = "max duration: landing"
            self._set_phase(Phase.LANDING, self.outcome)
            return
        handler(self)

    def _waiting_estimate(self) -> None:
        v = self.vehicle
        if v.nav.initialized and v.rotation is not None and v.t_imu is not None and not self._estimate_stale():
            if v.armed:
                self.outcome = "aborted: the vehicle is already armed (the mission starts on the ground)"
                self._set_phase(Phase.ABORTED, self.outcome)
                return
            self._begin_mission()
            self._set_phase(Phase.OFFBOARD)

    def _offboard(self) -> None:
        v = self.vehicle
        if v.in_mode(MAIN.OFFBOARD) or v.acks.get(M.MAV_CMD_DO_SET_MODE) == M.MAV_RESULT_ACCEPTED:
            self._set_phase(Phase.ARMING)
        elif self.idle_sent >= 5 and not self._retry("mode", 0.5, self._request_offboard):
            self._abort("the vehicle refused OFFBOARD mode")

    def _arming(self) -> None:
        v = self.vehicle
        if v.armed or v.acks.get(M.MAV_CMD_COMPONENT_ARM_DISARM) == M.MAV_RESULT_ACCEPTED:
            v.armed = True
            v.acks.pop(M.MAV_CMD_COMPONENT_ARM_DISARM, None)  # its id is DISARM's too
            self.t0, self.t_armed, self.paused_s = v.vt, v.vt, 0.0
            self._set_phase(Phase.TAKEOFF)
        elif not self._retry("arm", 0.5, lambda: self._command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)):
            self._abort("the vehicle refused to arm")

    def _takeoff(self) -> None:
        if self._trajectory_time() >= self.traj.phase_ends["takeoff"]:
            self._set_phase(Phase.MISSION)
        self._ensure_offboard()

    def _mission(self) -> None:
        if self._trajectory_time() >= self.traj.duration:
            self.settle_started = self.vehicle.vt
            self.hold_at = self.traj.sample(self.traj.duration)[0]
            self._set_phase(Phase.SETTLE)
        self._ensure_offboard()

    def _settle(self) -> None:
        cfg, v = self.cfg, self.vehicle
        if v.vt - self.settle_started >= cfg.settle_s:
            target = self.world.cell_centre_ned(self.world.target)
            here = v.truth[1] if v.truth is not None else v.nav.position
            self.final_error = float(np.linalg.norm(here - target))
            self.reached = bool(self.plan.reached and self.final_error <= cfg.reach_tolerance)
            self.outcome = self.outcome or ("reached" if self.reached else
                                            f"not reached ({self.plan.outcome}, {self.final_error:.2f} m off)")
            self._set_phase(Phase.LANDING)
        self._ensure_offboard()

    def _hold(self) -> None:
        cfg, v = self.cfg, self.vehicle
        elapsed = v.vt - self.hold_started if v.vt is not None else 0.0
        if not cfg.lockstep and v.no_messages():  # real time and nothing arrives: wall clock
            elapsed = max(elapsed, time.monotonic() - self.hold_wall)
        if not self._estimate_stale():
            self.paused_s += v.vt - self.hold_started
            if self.hold_from == Phase.SETTLE:
                self.settle_started += v.vt - self.hold_started
            else:
                self.hold_at = None
            self._set_phase(self.hold_from, "estimate back")
        elif elapsed >= cfg.hold_time_s:
            self.outcome = "landed_stale_estimate"
            self._set_phase(Phase.LANDING, "estimate still stale")

    def _landing(self) -> None:
        v = self.vehicle
        if not v.armed or v.acks.get(M.MAV_CMD_COMPONENT_ARM_DISARM) == M.MAV_RESULT_ACCEPTED:
            v.armed = False
            self.t_disarmed = v.vt
            self._set_phase(Phase.LANDED)
            return
        if not (v.in_mode(MAIN.AUTO, SUB.LAND) or v.acks.get(M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED):
            self._retry("land", 0.5, lambda: self._command(M.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan,
                                                           math.nan, math.nan))
        elif v.landed_state == M.MAV_LANDED_STATE_ON_GROUND:
            self._retry("disarm", 1.0, lambda: self._command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0))

    _HANDLERS = {
        Phase.CONNECTING: None,  # left by the link events (vehicle found)
        Phase.LINK_LOST: None,  # left by the link events (vehicle back, or restarted)
        Phase.WAITING_ESTIMATE: _waiting_estimate,
        Phase.OFFBOARD: _offboard,
        Phase.ARMING: _arming,
        Phase.TAKEOFF: _takeoff,
        Phase.MISSION: _mission,
        Phase.SETTLE: _settle,
        Phase.HOLD: _hold,
        Phase.LANDING: _landing,
        Phase.LANDED: None,
        Phase.ABORTED: None,
    }


assert set(PhaseMachine._HANDLERS) == set(Phase), "every phase needs an entry in the table"
