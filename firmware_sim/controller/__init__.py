"""`edgeflight fly`: the ARM-side controller loop that flies a MAVLink vehicle.

Modules, each owning one thing:
- `link`: the MAVLink connection (pymavlink), connection URLs, the .tlog writer;
- `estimation`: position/velocity from IMU + position reports (Kalman filter, filterpy's steps);
- `mission`: the world's grid in the local frame, the DQN planner (int16 bundle) and the A*
  fallback, the lower-level trajectory (takeoff climb + planned moves);
- `backends`: golden (int16 numpy), rtl (simulated MAC array), pid and geometric trackers;
- `config`: `FlightConfig`, every option of a flight;
- `phases`: the `Phase` enum and its groups;
- `vehicle_state`: what the vehicle's MAVLink messages say (clock, mode, armed, estimate, ...);
- `phase_machine`: the phase transitions (arm, take off, mission, settle, hold, land) and the
  commands re-sent until they take effect;
- `flight_log`: the record of a flight, its CSV, plots and tracking metrics;
- `results`: the metrics dict and the output files of a flight;
- `fly`: the loop (receive, link faults, control step) and `fly` / `prepare`.

numpy + pymavlink only: never imports torch, train or hwr.
"""

from firmware_sim.controller.config import FlightConfig
from firmware_sim.controller.fly import Flight, fly
from firmware_sim.controller.mission import WorldFrame
from firmware_sim.controller.phases import Phase

__all__ = ["Flight", "FlightConfig", "Phase", "WorldFrame", "fly"]
