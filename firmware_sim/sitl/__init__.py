"""`edgeflight sitl`: a simulated quadrotor that real MAVLink clients (MAVSDK, pymavlink,
QGroundControl) and the ARM-side controller loop can fly.

Modules, each owning one thing (PX4's roles in brackets):
- `config`: `SitlConfig`, the options, checked;
- `params`: the PX4-named parameter table and its wire encoding;
- `geodesy`: local NED <-> latitude/longitude around home;
- `sensors`: seeded IMU, GPS, barometer, magnetometer and state-estimate models;
- `vehicle`: physics (`uav.quad_scalar`, the scalar twin of `uav.dynamics`), ground
  contact, wind from `uav.disturbances`, battery;
- `autopilot`: arming, the flight-mode state machine and commands (commander);
- `navigator`: what to track in each mode, missions, RTL (navigator);
- `failsafe`: offboard / data-link / battery failsafes, auto-disarm, land detector;
- `control`: the cascaded position -> attitude -> rate control law (mc_*_control);
- `mission`: mission storage, validation and the transfer protocol;
- `mavlink_link`: UDP (loopback only) and serial-pty transports, signing, counters;
- `telemetry`: vehicle state -> MAVLink messages, stream rates (mavlink streams);
- `streams`: which stream is due on which link;
- `messages`, `commands`: incoming messages and commands, one table each
  (mavlink_receiver, commander's command handling);
- `setpoints`: offboard setpoint validation;
- `loop`: the event loop (real time or lockstep);
- `ftp`: the read-only MAVLink FTP server (mavlink_ftp);
- `fleet`: several vehicles in one process on PX4's multi-instance convention, collisions;
- `server`: `SitlServer`, the vehicle's state, lifecycle, sending, status, and the
  lock / snapshot / `wait_for` other threads use.
PX4 flight modes and their custom_mode encoding live in `uav.px4`.

numpy + pymavlink only: never imports torch, train or hwr.
"""

from firmware_sim.sitl.geodesy import Home
from firmware_sim.sitl.sensors import SensorNoise
from firmware_sim.sitl.server import SitlConfig, SitlServer
from firmware_sim.sitl.vehicle import WindConfig
from uav.px4 import FlightMode, custom_mode, decode_custom_mode

__all__ = ["SitlConfig", "SitlServer", "Home", "FlightMode", "SensorNoise", "WindConfig", "custom_mode",
           "decode_custom_mode"]
