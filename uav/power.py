"""Rotor power model: electrical-side power of a quadrotor command, from momentum theory.

Owns `rotor_power` (and its constants): the power [W] the four rotors draw to produce a
total thrust f and body torque tau. The tracker evaluation reports its mean over a flight.
Input checks raise `uav.errors.InputError`.
Must not: simulate the vehicle or import anything but numpy and `uav`.

Model (ideal momentum theory with a figure of merit, hover-like inflow for every rotor):
    f_i   = per-rotor thrust from the mixer inverse, [f1..f4] = A^-1 [f, tau]   (N)
    f_i  <- max(f_i, 0)                    (a rotor cannot push; the negative part is dropped)
    P_i   = f_i^(3/2) / (FM * sqrt(2 rho pi r^2))                             (W)
    P     = sum_i P_i
with rho = 1.225 kg/m^3 (sea-level ISA air), FM = 0.7 (figure of merit of a good small
propeller) and r = params.rotor_radius. It ignores profile power changes with rotor speed,
motor/ESC losses beyond the figure of merit, and the reduced induced power in forward
flight, so it is a comparison metric between controllers on the same trajectories (the
same flight needs the same ideal power), not a flight-time predictor. At hover the default
4.34 kg vehicle needs 4 x 10.65 N and draws about 376 W.

Because power grows like f^1.5 per rotor, torque costs power even at constant total
thrust: a yaw torque is made by speeding up one rotor pair and slowing the other, so
aggressive or oscillating torque commands show up here.
"""

from __future__ import annotations

import numpy as np

from uav.dynamics import QuadrotorParams
from uav.errors import InputError

__all__ = ["AIR_DENSITY", "FIGURE_OF_MERIT", "rotor_power", "hover_power"]

AIR_DENSITY = 1.225  # kg/m^3, ISA sea level
FIGURE_OF_MERIT = 0.7  # ideal induced power / actual rotor power (dimensionless)


def rotor_power(thrust, torque, params: QuadrotorParams | None = None, air_density: float = AIR_DENSITY,
                figure_of_merit: float = FIGURE_OF_MERIT) -> np.ndarray:
    """Power [W] of commands thrust (B,) [N] and torque (B, 3) [N m]; returns (B,).

    Commands are used as given (pass the saturated command that the vehicle applies).
    Raises InputError on mismatched shapes, NaN/inf, or non-positive air density / FM.
    """
    params = params or QuadrotorParams()
    thrust = np.atleast_1d(np.asarray(thrust, dtype=float))
    torque = np.asarray(torque, dtype=float)
    if thrust.ndim != 1 or torque.shape != (thrust.shape[0], 3):
        raise InputError(f"need thrust (B,) and torque (B, 3), got {thrust.shape} and {torque.shape}")
    if not (np.isfinite(thrust).all() and np.isfinite(torque).all()):
        raise InputError("thrust or torque contains NaN or inf")
    if not (air_density > 0 and 0 < figure_of_merit <= 1):
        raise InputError(f"need air_density > 0 and 0 < figure_of_merit <= 1, got {air_density}, {figure_of_merit}")
    per_rotor = np.maximum(params.rotor_thrusts(thrust, torque), 0.0)  # (B, 4) N
    disk = np.pi * params.rotor_radius**2  # m^2
    return (per_rotor**1.5).sum(axis=1) / (figure_of_merit * np.sqrt(2.0 * air_density * disk))


def hover_power(params: QuadrotorParams | None = None) -> float:
    """Power [W] to hover (thrust m g shared equally, no torque)."""
    params = params or QuadrotorParams()
    return float(rotor_power(np.array([params.hover_thrust]), np.zeros((1, 3)), params)[0])
