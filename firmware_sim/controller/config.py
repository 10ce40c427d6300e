"""The options of one flight of `edgeflight fly`.

Owns `FlightConfig`: every option of `edgeflight fly` as plain data, each range-checked on
construction (`uav.errors.InputError` names the option as the command line spells it).
Must not: open a link, load a bundle or fly; import torch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from firmware_sim.controller.mission import WorldFrame
from uav.dynamics import QuadrotorParams
from uav.errors import InputError

__all__ = ["FlightConfig"]


@dataclass
class FlightConfig:
    """Options of `edgeflight fly` (plain data)."""

    world: WorldFrame
    """The planner's grid, start and target (not yet placed: the start cell goes above the
    vehicle's position when it is first seen)."""
    connect: str = "udpin://127.0.0.1:14540"
    """MAVLink connection (firmware_sim.controller.link.parse_connection); loopback by default."""
    signing_key: bytes | None = None
    """32-byte MAVLink 2 signing key (firmware_sim.signing): sign everything sent, accept only
    messages signed with it; None: no signing."""
    lockstep: bool = False
    """Answer the vehicle's lockstep frames (edgeflight sitl --lockstep, PX4 lockstep SITL)."""
    backend: str = "golden"
    """Tracker: golden (int16 bundle, numpy), rtl (the bundle on the simulated MAC array), pid, geometric."""
    tracker: str | None = None
    """Tracker actor bundle (.ef16) for golden and rtl."""
    planner: str | None = None
    """Planner bundle (.ef16); None: the A* fallback, named as such in the metrics."""
    setpoints: bool = False
    """Send SET_POSITION_TARGET_LOCAL_NED (position, velocity, acceleration, yaw) instead of
    actuator controls; the vehicle's own controller tracks them."""
    offboard: str = "actuator"
    """Low-level offboard message of the tracker: 'actuator' (SET_ACTUATOR_CONTROL_TARGET,
    thrust + torques; PX4 before v1.14 and this SITL) or 'rates' (SET_ATTITUDE_TARGET with
    body rates + collective thrust, attitude ignored: what PX4 v1.14+ and ArduPilot accept)."""
    rate_hz: float = 100.0
    """Control rate in real-time mode [Hz]."""
    lockstep_hz: float = 125.0
    """The vehicle's lockstep frame rate [Hz] (edgeflight sitl --lockstep-hz): the control
    period the trackers assume in lockstep (the measured rate is in the metrics)."""
    floor_clearance: float = 0.5
    """Height of the grid's bottom face above the ground at the start [m]."""
    settle_s: float = 1.0
    """Hover at the target before landing [s]."""
    reach_tolerance: float = 0.3
    """The target counts as reached within this distance of its cell centre [m]."""
    estimate_timeout_s: float = 0.5
    """No position report for this long -> hold [s]."""
    hold_time_s: float = 3.0
    """Hold this long waiting for the estimate before landing [s]."""
    link_timeout_s: float = 3.0
    """Nothing from the vehicle for this many wall seconds -> link lost."""
    connect_timeout_s: float = 30.0
    """Give up when no vehicle shows up for this many wall seconds."""
    max_restarts: int = 3
    """Vehicle restarts survived (the mission starts again each time)."""
    max_duration_s: float = 600.0
    """Land and stop after this many vehicle seconds in the air."""
    max_wall_s: float = 1800.0
    """Stop after this many wall seconds whatever happens."""
    truth: bool = True
    """Ask the vehicle for ground truth (HIL_STATE_QUATERNION) for the metrics, if it has any."""
    seed: int = 0
    """Seed of the planner's tie-breaking after rejected moves."""
    rtl_lanes: int = 16
    rtl_sim: str = "verilator"
    instances: int = 1
    """Vehicles flown at once, one loop each (`firmware_sim.controller.several`): vehicle i on
    the connection's port + i (PX4 multi-instance, `edgeflight sitl --instances`)."""
    instance_spacing: float = 3.0
    """Distance between consecutive vehicles' homes, east [m] (as the vehicles'; whole cells)."""
    params: QuadrotorParams = field(default_factory=QuadrotorParams)
    out_dir: str | None = None
    """Where flight.tlog, flight.csv, path_3d.png, tracking.png and metrics.json go (None: nowhere)."""
    plots: bool = True

    @property
    def control_dt(self) -> float:
        """Control period the trackers assume [s]."""
        return 1.0 / (self.lockstep_hz if self.lockstep else self.rate_hz)

    def __post_init__(self):
        checks = {"rate_hz": (100.0, 1000.0), "lockstep_hz": (10.0, 5000.0), "floor_clearance": (0.0, 100.0),
                  "settle_s": (0.0, 60.0),
                  "reach_tolerance": (0.01, 10.0), "estimate_timeout_s": (0.01, 60.0), "hold_time_s": (0.0, 600.0),
                  "link_timeout_s": (0.1, 600.0), "connect_timeout_s": (0.1, 3600.0),
                  "max_duration_s": (1.0, 86400.0), "max_wall_s": (1.0, 86400.0)}
        for name, (lo, hi) in checks.items():
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
                raise InputError(f"{name.replace('_', '-')} must be in [{lo:g}, {hi:g}], got {v!r}")
        if self.offboard not in ("actuator", "rates"):
            raise InputError(f"offboard must be actuator or rates, got {self.offboard!r}")
        if self.signing_key is not None and (not isinstance(self.signing_key, bytes) or len(self.signing_key) != 32):
            raise InputError("signing-key must be 32 bytes")
        if not (isinstance(self.instances, int) and 1 <= self.instances <= 100):
            raise InputError(f"instances must be in 1..100, got {self.instances!r}")
        if not (isinstance(self.instance_spacing, (int, float)) and math.isfinite(self.instance_spacing)
                and self.instance_spacing >= 1.5):
            raise InputError(f"instance-spacing must be >= 1.5 m, got {self.instance_spacing!r}")
        if int(self.max_restarts) < 0:
            raise InputError("max-restarts must be >= 0")
