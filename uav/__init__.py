"""The UAV domain core: numpy/scipy only, no torch, no I/O beyond numpy arrays and the
user files it validates. The one home of the domain rules that several stages use; a stage
imports a rule from here, it never keeps a copy.

Owns, one module each:
- `uav.constants`: gravity and the third axis e3.
- `uav.errors`: `InputError`, the one error type for bad input (files, shapes, NaN,
  out-of-range options, unknown names); every input check in `uav` raises it.
- `uav.plain`: `to_plain`, JSON-ready plain data (numpy -> Python, NaN -> None).
- `uav.so3`: SO(3) helpers and the one home of rotation conversions (quaternions
  [w, x, y, z], ZYX Euler angles), batched and as scalar twins for one attitude.
- `uav.px4`: PX4 flight modes and their MAVLink custom_mode encoding.
- `uav.dynamics`: the quadrotor rigid-body dynamics (parameters, batched state, RKMK4 and
  Lie-Euler integrators); `uav.quad_scalar`: the same integrators for one vehicle on plain
  floats (the simulated vehicle's fast path, equal to the batched step to 1e-9).
- `uav.mismatch`: evaluation conditions (per-flight mass/inertia factors, motor lag, a
  one-step control delay) and the plant that applies them.
- `uav.sensor_noise`: the estimator's position / velocity / attitude / rate noise figures,
  shared by the simulated vehicle and the tracker's evaluation and training.
- `uav.rate_control`: the PX4-style body-rate loop (rates -> normalized torques);
  `uav.ctbr`: collective-thrust + body-rate (CTBR) controllers built on it.
- `uav.disturbances`: wind disturbances (gusts, Dryden turbulence, linear drag).
- `uav.power`: momentum-theory rotor power of a command.
- `uav.references`: the desired trajectories the tracker follows (four shapes, seeded
  training/test sets, user positions) and the differential-flatness map.
- `uav.controllers`: the shared controller interface, the geometric SE(3) controller, the
  cascaded PID, the neural tracker's observation and output scaling.
- `uav.rollout`: closed-loop flights of any controller on the quadrotor under the
  evaluation protocol (start offset, crash rules, gusts), and the single control period.
- `uav.metrics`: the tracker's flight metrics (L1 position/velocity errors, track time,
  power, gust peak deviation and recovery) and their per-shape summaries.
- `uav.trajectory`: the discrete-time optimal trajectory generator of the lower planning
  level, with GA gain selection in `uav.gains`.
- `uav.world`: occupancy-grid worlds, the state encoding, scenario generators and files,
  and the trajectory collision test; `uav.world_families`: the world families (thesis,
  dense, rooms, maze, forest, gaps, bugtrap) with a difficulty knob each.
- `uav.moves`: the planner's legal moves (the plain and the safe, no-corner-cutting
  legal-move masks, the one-cell form, reverse moves).
- `uav.planner_policy`: the planner's decision rules over its Q values (raw argmax, masked
  greedy choice, stochastic reinitialization after a failed move, random legal moves).
- `uav.integrity`: the digest that checkpoints carry (checked by every loader).

Conventions used everywhere in the project:
- World frame is NED-like with z pointing **down**; gravity is `+GRAVITY * e3`.
- Functions are batched: arrays carry a leading batch axis B (vehicles, segments,
  scenarios); the exceptions are named so (the scalar twins in `uav.so3`, the one-cell
  forms in `uav.moves`). Units are SI (m, s, kg, N, N m, rad).
- This package must not import torch, train, export, hdl, firmware_sim or hwr.
"""

__all__ = ["GRAVITY", "E3"]


def __getattr__(name: str):
    """`uav.GRAVITY` and `uav.E3` on first use: importing the package (e.g. for `uav.limits`
    in a command's start-up) does not import numpy."""
    if name in __all__:
        from uav import constants

        return getattr(constants, name)
    raise AttributeError(f"module 'uav' has no attribute {name!r}")
