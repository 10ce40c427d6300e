"""`edgeflight sitl`: a simulated quadrotor that real MAVLink clients (MAVSDK, pymavlink,
QGroundControl) and the ARM-side controller loop can fly.

Modules, each owning one thing:
- `params`: the PX4-named parameter table and its wire encoding;
- `geodesy`: local NED <-> latitude/longitude around home;
- `modes`: PX4 flight modes and their custom_mode encoding;
- `sensors`: seeded IMU, GPS, barometer, magnetometer and state-estimate models;
- `vehicle`: physics from `uav.dynamics`, ground contact, wind from `uav.disturbances`,
  battery;
- `autopilot`: modes, missions, failsafes and the cascaded PX4-like controller;
- `mission`: mission storage, validation and the transfer protocol;
- `mavlink_link`: UDP (loopback only) and serial-pty transports, signing, counters;
- `server`: the event loop (real time or lockstep), telemetry and message handling.

numpy + pymavlink only: never imports torch, train or hwr.
"""

from firmware_sim.sitl.geodesy import Home
from uav.px4 import FlightMode, custom_mode, decode_custom_mode
from firmware_sim.sitl.sensors import SensorNoise
from firmware_sim.sitl.server import SitlConfig, SitlServer
from firmware_sim.sitl.vehicle import WindConfig

__all__ = ["SitlConfig", "SitlServer", "Home", "FlightMode", "SensorNoise", "WindConfig", "custom_mode",
           "decode_custom_mode"]
