"""Options of the simulated vehicle.

Owns `SitlConfig`, every option of `edgeflight sitl`, checked when it is built: an
out-of-range rate, id, speed, lockstep rate or timeout raises `InputError`.
Must not: open sockets, build the vehicle, or import the event loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from firmware_sim.sitl.geodesy import Home
from firmware_sim.sitl.sensors import SensorNoise
from firmware_sim.sitl.vehicle import MIN_RATE_HZ, WindConfig
from uav.dynamics import QuadrotorParams
from uav.errors import InputError

__all__ = ["SitlConfig"]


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
    """Advance physics only when the controller answered the frame (see `loop.py`)."""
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
    instances: int = 1
    """Vehicles in this process (PX4 multi-instance: instance i has system id system_id + i and
    ports + i; see `fleet.py`)."""
    instance_spacing: float = 3.0
    """Distance between the homes of consecutive instances, east [m] (>= 1.5)."""

    def __post_init__(self):
        if not (isinstance(self.rate_hz, (int, float)) and math.isfinite(self.rate_hz)
                and MIN_RATE_HZ <= self.rate_hz <= 5000):
            raise InputError(f"physics rate must be in [{MIN_RATE_HZ:g}, 5000] Hz, got {self.rate_hz!r}")
        if not (1 <= self.system_id <= 250 and 1 <= self.component_id <= 250):
            raise InputError("system and component ids must be in 1..250")
        if not (math.isfinite(self.speed) and 0.05 <= self.speed <= 100.0):
            raise InputError(f"speed must be in [0.05, 100] sim s per wall s, got {self.speed!r}")
        if not (math.isfinite(self.lockstep_hz) and 10.0 <= self.lockstep_hz <= self.rate_hz):
            raise InputError(f"lockstep rate must be in [10, {self.rate_hz:g}] Hz, got {self.lockstep_hz!r}")
        ratio = self.rate_hz / self.lockstep_hz
        if abs(ratio - round(ratio)) > 1e-9:
            raise InputError(f"physics rate {self.rate_hz:g} Hz must be a multiple of the lockstep rate "
                             f"{self.lockstep_hz:g} Hz")
        if isinstance(self.instances, bool) or not isinstance(self.instances, int) or not 1 <= self.instances <= 250:
            raise InputError(f"instances must be an integer in 1..250, got {self.instances!r}")
        if self.system_id + self.instances - 1 > 250:
            raise InputError(f"system ids {self.system_id}..{self.system_id + self.instances - 1} exceed 250")
        if not (math.isfinite(self.instance_spacing) and self.instance_spacing >= 1.5):
            raise InputError(f"spacing between vehicles must be >= 1.5 m, got {self.instance_spacing!r}")
        if not (math.isfinite(self.lockstep_timeout_s) and self.lockstep_timeout_s >= 0):
            raise InputError("lockstep timeout must be a finite number of seconds >= 0")
